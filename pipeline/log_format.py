"""The run log format ``aoa_ipp.run/1``: names, the ``aoa_ipp.Step`` message, file names.

One run is one MCAP file ``run_NNNN.mcap`` (public description in ``docs/LOG_FORMAT.md``):

- topic ``/aoa/step``: one protobuf ``aoa_ipp.Step`` per time step k = 0..K (k = 0 is the
  initial state) holding the fields of :data:`aoa_ipp.trajectory.STEP_FIELDS` at step k;
- topics ``/aoa/truth_pose``, ``/aoa/estimate_pose`` (``foxglove.PoseInFrame``) and
  ``/aoa/beacons`` (``foxglove.PosesInFrame``), frame ``"map"``, for Foxglove and Rerun;
- a metadata record ``aoa_ipp.run`` (config, seed, run index, model parameters, status,
  code version).

The ``aoa_ipp.Step`` type is built at run time from a ``FileDescriptorProto`` derived from
the field declaration (no protoc step); so are the ``.proto`` text and the field table of
``docs/LOG_FORMAT.md``, which ``python -m pipeline.log_format --update-doc`` rewrites
(``--markdown`` and ``--proto`` print them).
Writing is :mod:`pipeline.log_writer`, reading and salvage :mod:`pipeline.log_reader`.
"""
from __future__ import annotations

import argparse
import functools
import re
from collections.abc import Iterable, Iterator
from pathlib import Path

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from aoa_ipp.trajectory import STEP_FIELDS, StepField, logged_arrays
from pipeline.atomic import atomic_write

FORMAT = "aoa_ipp.run/1"
METADATA_NAME = "aoa_ipp.run"
STEP_TOPIC = "/aoa/step"
TRUTH_POSE_TOPIC = "/aoa/truth_pose"
ESTIMATE_POSE_TOPIC = "/aoa/estimate_pose"
BEACONS_TOPIC = "/aoa/beacons"
FRAME_ID = "map"
STEP_MESSAGE = "aoa_ipp.Step"
STEP_PROTO_FILE = "aoa_ipp/step.proto"

#: Keys of the ``aoa_ipp.run`` metadata record (all values are strings). ``code`` (the
#: :func:`pipeline.provenance.code_version` as JSON) is absent from logs written before it.
METADATA_KEYS = ("format", "config", "seed", "run_index", "model", "status", "error",
                 "n_steps", "failed_step", "code")
#: Keys of the ``model`` JSON object: ModelParams then UKFParams.
MODEL_KEYS = ("V", "T", "q", "sigma2", "sigma2_min", "omega_max", "d_min",
              "alpha", "beta", "kappa", "redraw")
#: Keys of :meth:`Trajectory.run` (and of :attr:`RunLog.arrays`).
ARRAY_KEYS = logged_arrays(STEP_FIELDS)
#: Fields that hold wall-clock timing and so differ between otherwise identical runs.
TIMING_FIELDS = ("decision_time_s",)

# Chunks small enough that a truncated file keeps most of its steps (about 40 steps of a
# 3-beacon run per chunk) yet large enough that zstd still has something to work on.
CHUNK_SIZE = 32 * 1024

MAGIC = b"\x89MCAP0\r\n"

_F = descriptor_pb2.FieldDescriptorProto
_PROTO_TYPES = {"double": _F.TYPE_DOUBLE, "bool": _F.TYPE_BOOL, "uint32": _F.TYPE_UINT32,
                "int32": _F.TYPE_INT32, "int64": _F.TYPE_INT64, "sint64": _F.TYPE_SINT64}


def step_file_descriptor(fields: Iterable[StepField] = STEP_FIELDS
                         ) -> descriptor_pb2.FileDescriptorProto:
    """The proto3 file declaring ``aoa_ipp.Step``: one field per :class:`StepField`,
    singular for a per-step scalar, repeated (packed) otherwise."""
    fdp = descriptor_pb2.FileDescriptorProto(name=STEP_PROTO_FILE, package="aoa_ipp",
                                             syntax="proto3")
    msg = fdp.message_type.add(name=STEP_MESSAGE.split(".")[1])
    for f in fields:
        msg.field.add(name=f.name, number=f.number, type=_PROTO_TYPES[f.proto],
                      json_name=f.name,
                      label=_F.LABEL_OPTIONAL if f.scalar else _F.LABEL_REPEATED)
    return fdp


@functools.lru_cache(maxsize=None)
def step_class(fields: tuple[StepField, ...] = STEP_FIELDS):
    """The protobuf class of ``aoa_ipp.Step`` for the declaration ``fields`` (a tuple)."""
    # A private pool per declaration: re-importing this module (or another declaration)
    # never collides with the default pool.
    pool = descriptor_pool.DescriptorPool()
    pool.Add(step_file_descriptor(fields))
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(STEP_MESSAGE))


#: The protobuf class of ``aoa_ipp.Step`` (proto3; repeated fields are packed).
Step = step_class()


def _proto_comment(f: StepField) -> str:
    parts = ([] if f.scalar else [f"{f.values_per_step()} values"]) + \
        ([] if f.unit == "–" else [f.unit])
    return f"// {', '.join(parts)}" if parts else ""


def step_proto_text(fields: Iterable[StepField] = STEP_FIELDS) -> str:
    """The ``.proto`` source of ``aoa_ipp.Step``: per field its values per step and unit."""
    lines = ['syntax = "proto3";', "", "package aoa_ipp;", "", "message Step {"]
    for f in fields:
        decl = f"{'' if f.scalar else 'repeated '}{f.proto} {f.name} = {f.number};"
        lines.append(f"  {decl:<36}{_proto_comment(f)}".rstrip())
    lines.append("}")
    return "\n".join(lines) + "\n"


def _shape_text(f: StepField) -> str:
    if f.scope == "index":
        return "–"
    return "(" + ", ".join(str(d) for d in f.dims) + ("," if len(f.dims) == 1 else "") + ")"


def field_table_markdown(fields: Iterable[StepField] = STEP_FIELDS) -> str:
    """The field table of ``docs/LOG_FORMAT.md`` (markdown, one row per field)."""
    rows = ["| field | number | type | values | array shape | unit | meaning |",
            "|---|---|---|---|---|---|---|"]
    for f in fields:
        kind = f.proto if f.scalar else f"repeated {f.proto}"
        meaning = f.meaning.replace("|", "\\|")
        rows.append(f"| `{f.name}` | {f.number} | {kind} | {f.values_per_step()} | "
                    f"{_shape_text(f)} | {f.unit} | {meaning} |")
    return "\n".join(rows) + "\n"


#: The document whose ``aoa_ipp.Step`` table and ``.proto`` block are generated.
LOG_FORMAT_DOC = Path(__file__).resolve().parents[1] / "docs" / "LOG_FORMAT.md"
_DOC_SECTION = "## `aoa_ipp.Step`"


def update_document(text: str, fields: Iterable[StepField] = STEP_FIELDS) -> str:
    """``docs/LOG_FORMAT.md`` text with the field table (the first table after the
    ``aoa_ipp.Step`` heading) and the ``proto`` code block regenerated."""
    fields = tuple(fields)
    lines = text.splitlines(keepends=True)
    section = lines.index(_DOC_SECTION + "\n")
    start = next(i for i in range(section, len(lines)) if lines[i].startswith("|"))
    end = next(i for i in range(start, len(lines)) if not lines[i].startswith("|"))
    lines[start:end] = [field_table_markdown(fields)]
    text = "".join(lines)
    head = text.index("```proto\n") + len("```proto\n")
    tail = text.index("```", head)
    return text[:head] + step_proto_text(fields) + text[tail:]


def run_file_name(run_index: int) -> str:
    """File name of run ``run_index`` inside a cell directory: ``run_0007.mcap``."""
    return f"run_{int(run_index):04d}.mcap"


_RUN_FILE = re.compile(r"run_(\d+)\.mcap")


def iter_run_files(directory) -> Iterator[Path]:
    """``run_*.mcap`` files of a cell directory in run order (never ``*.mcap.part``)."""
    directory = Path(directory)
    found = []
    for entry in directory.iterdir():
        match = _RUN_FILE.fullmatch(entry.name)
        if match and entry.is_file():
            found.append((int(match.group(1)), entry.name, entry))
    for _, _, entry in sorted(found):
        yield entry


def main(argv: list[str] | None = None) -> int:
    """``python -m pipeline.log_format --markdown | --proto | --update-doc [PATH]``."""
    parser = argparse.ArgumentParser(
        prog="python -m pipeline.log_format",
        description="Print the aoa_ipp.Step field table or .proto text of docs/LOG_FORMAT.md, "
                    "generated from aoa_ipp.trajectory.STEP_FIELDS.")
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--markdown", action="store_true", help="the aoa_ipp.Step field table")
    what.add_argument("--proto", action="store_true", help="the .proto text of aoa_ipp.Step")
    what.add_argument("--update-doc", nargs="?", const=LOG_FORMAT_DOC, type=Path,
                      metavar="PATH", help="regenerate both in PATH (default: "
                                           "docs/LOG_FORMAT.md of this checkout)")
    args = parser.parse_args(argv)
    if args.update_doc is not None:
        text = args.update_doc.read_text(encoding="utf-8")
        with atomic_write(args.update_doc, "w", encoding="utf-8") as f:
            f.write(update_document(text))
        return 0
    print(field_table_markdown() if args.markdown else step_proto_text(), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
