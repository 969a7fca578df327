"""Reading run logs (format in :mod:`pipeline.log_format`), damaged ones included.

:func:`read_run` scans the file with :func:`pipeline.log_salvage.scan_file`, decodes the
``/aoa/step`` messages of every intact chunk with the schema embedded in the file, and
returns the contiguous prefix of steps it holds as the arrays of
:data:`aoa_ipp.trajectory.STEP_FIELDS`, with a one-line ``damage`` note for a truncated or
corrupted file. Input that holds no usable run raises :class:`LogError`.

Decoding has a compiled fast path (:mod:`pipeline.log_wire`, which walks the protobuf wire
format of all steps in one pass) and the protobuf class of the embedded schema as its
fallback: the fast path returns exactly what the class would, or declines (a damaged or
unusual run, a schema it does not handle), and the class then decodes as it always has,
every problem reported.
"""
from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf.message import DecodeError
from mcap.records import Schema
from mcap.well_known import MessageEncoding, SchemaEncoding

from aoa_ipp.trajectory import STEP_FIELDS, StepField
from pipeline import log_wire
from pipeline.log_format import (FORMAT, MAGIC, METADATA_NAME, STEP_MESSAGE, STEP_TOPIC,
                                 TIMING_FIELDS, Step)
from pipeline.log_salvage import ChannelPayloads, describe, scan_file


class LogError(ValueError):
    """A file that holds no usable run log; the message starts with the file's path."""


@dataclass
class RunLog:
    """What :func:`read_run` recovered from one run file.

    ``arrays`` has the keys and shapes of :meth:`Trajectory.run` for the ``n_steps``
    recovered steps k = 0..n_steps-1 (always a contiguous prefix); a declared field that
    the file's schema does not have (a log written before the field existed) is absent. ``expected_steps`` is
    ``round(duration / T) + 1`` from the config (None when the config does not say).
    ``damage`` is None for an intact file, else a one-line description of what is wrong.
    """

    path: Path
    run_index: int
    seed: int
    config: dict
    model: dict
    arrays: dict[str, np.ndarray]
    n_steps: int
    expected_steps: int | None
    damage: str | None = None
    status: str = "ok"
    error: str | None = None
    failed_step: int = -1
    metadata: dict[str, str] = field(default_factory=dict, repr=False)
    #: the code version that wrote the run (``code`` metadata; None for an older log)
    code: dict | None = None


def _own_schema_data() -> bytes:
    from mcap_protobuf.schema import build_file_descriptor_set

    return build_file_descriptor_set(Step).SerializeToString()


# Step classes built from embedded schemas, keyed by the schema bytes: one build per
# distinct schema per process, however many files are read.
_STEP_CLASSES: dict[bytes, Any] = {_own_schema_data(): Step}


def _step_class_for(schema: Schema):
    cls = _STEP_CLASSES.get(schema.data)
    if cls is None:
        from mcap_protobuf.decoder import DecoderFactory

        decoder = DecoderFactory().decoder_for(MessageEncoding.Protobuf, schema)
        if decoder is None:
            raise ValueError("schema is not protobuf")
        cls = type(decoder(b""))
        _STEP_CLASSES[bytes(schema.data)] = cls
    return cls


def _int(text: str | None, default: int | None = None) -> int | None:
    try:
        return int(text)
    except (TypeError, ValueError):
        return default


def _expected_steps(config: Mapping) -> int | None:
    try:
        scenario = config["scenario"]
        steps = float(scenario["duration"]) / float(scenario["T"])
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        return None
    if not math.isfinite(steps) or steps < 0:
        return None
    return int(round(steps)) + 1


def read_run(path, fields: Iterable[StepField] = STEP_FIELDS) -> RunLog:
    """Read one run file written by :func:`pipeline.log_writer.write_run`.

    Returns a :class:`RunLog` whose ``arrays`` hold the contiguous prefix of steps the file
    still holds; ``damage`` describes a truncated or corrupted file in one line. Raises
    :class:`LogError` (message starting with the path) for a file that is empty, not
    MCAP, or has no ``aoa_ipp.run`` metadata, no ``/aoa/step`` channel with an
    ``aoa_ipp.Step`` protobuf schema, or no recoverable step. ``fields`` is the
    declaration the arrays are decoded by (fields the file has beyond it are ignored).
    """
    path = Path(path)

    def fail(what: str):
        raise LogError(f"{path}: {what}")

    try:
        data = path.read_bytes()
    except OSError as exc:
        fail(f"cannot read ({exc.strerror or exc})")
    if not data:
        fail("empty file")
    if not data.startswith(MAGIC):
        fail("not an MCAP file (bad magic)")
    scan = scan_file(data)
    damage_prefix = "; ".join(scan.problems)

    meta = scan.metadata
    if meta is None:
        fail(f"no {METADATA_NAME} metadata record"
             + (f" ({damage_prefix})" if damage_prefix else ""))
    missing = [key for key in ("config", "seed", "run_index", "model") if key not in meta]
    if missing:
        fail(f"{METADATA_NAME} metadata lacks {missing}")
    try:
        config = json.loads(meta["config"])
        model = json.loads(meta["model"])
    except ValueError as exc:
        fail(f"{METADATA_NAME} metadata holds invalid JSON ({exc})")
    if not isinstance(config, dict) or not isinstance(model, dict):
        fail(f"{METADATA_NAME} metadata config/model are not JSON objects")
    seed, run_index = _int(meta.get("seed")), _int(meta.get("run_index"))
    if seed is None or run_index is None:
        fail(f"{METADATA_NAME} metadata seed/run_index are not integers")
    if meta.get("format", FORMAT).split("/")[0] != FORMAT.split("/")[0]:
        fail(f"unknown format {meta.get('format')!r}")

    step_ids = [cid for cid, ch in scan.channels.items() if ch.topic == STEP_TOPIC]
    if not step_ids:
        if damage_prefix:
            fail(f"no {STEP_TOPIC} data recoverable ({damage_prefix})")
        fail(f"no {STEP_TOPIC} channel")
    step_channel = scan.channels[step_ids[0]]
    schema = scan.schemas.get(step_channel.schema_id)
    if (schema is None or schema.name != STEP_MESSAGE
            or schema.encoding != SchemaEncoding.Protobuf
            or step_channel.message_encoding != MessageEncoding.Protobuf):
        fail(f"{STEP_TOPIC} has no {STEP_MESSAGE} protobuf schema")
    try:
        cls = _step_class_for(schema)
    except Exception as exc:  # noqa: BLE001 - a corrupted FileDescriptorSet
        fail(f"{STEP_MESSAGE} schema is unusable ({describe(exc)})")

    written = _int(meta.get("n_steps"))
    expected = _expected_steps(config)
    arrays, n, step_problems = _decode_steps(
        cls, scan.channel_payloads(step_channel.id), tuple(fields))
    problems = scan.problems + step_problems
    if scan.complete and not problems and scan.statistics is not None:
        count = scan.statistics.channel_message_counts.get(step_channel.id)
        if count is not None and count != n:
            problems.append(f"summary counts {count} {STEP_TOPIC} messages, {n} decoded")
    total = written if written is not None else expected
    status = meta.get("status", "ok")
    if problems:
        of = f" of {total}" if total is not None else ""
        where = "" if scan.complete else " from complete chunks"
        summary = "" if scan.complete else "summary unreadable, "
        damage = f"{'; '.join(problems)}: {summary}recovered {n}{of} steps{where}"
    elif written is not None and n != written:
        damage = f"intact file holds {n} steps, its metadata says {written}"
    elif status == "ok" and expected is not None and n != expected:
        damage = f"intact file holds {n} steps, the config expects {expected}"
    else:
        damage = None
    if n == 0:
        fail(f"no step recoverable ({damage or 'no /aoa/step messages'})")
    error = meta.get("error") or None
    try:
        code = json.loads(meta["code"]) if "code" in meta else None
    except ValueError:
        code = None
    return RunLog(code=code if isinstance(code, dict) else None, path=path, run_index=run_index, seed=seed, config=config, model=model,
                  arrays=arrays, n_steps=n, expected_steps=expected, damage=damage,
                  status=status, error=error, failed_step=_int(meta.get("failed_step"), -1),
                  metadata=dict(meta))


def _decode_steps(cls, payloads: list, fields: tuple[StepField, ...]
                  ) -> tuple[dict[str, np.ndarray], int, list[str]]:
    """Decode /aoa/step payloads into the arrays of the contiguous prefix k = 0..n-1:
    ``(arrays, n, problems)``. The compiled decoder when it takes the payloads, else (and
    for every damaged or unusual run) the protobuf class; both give the same result."""
    fast = _decode_steps_compiled(cls, payloads, fields)
    return fast if fast is not None else _decode_steps_protobuf(cls, payloads, fields)


def _logged_fields(cls, fields: tuple[StepField, ...]) -> list[StepField]:
    """The fields of ``fields`` that are arrays and that the file's schema declares."""
    present = cls.DESCRIPTOR.fields_by_name
    return [f for f in fields if f.scope != "index" and f.name in present]


def _decode_steps_protobuf(cls, payloads: list, fields: tuple[StepField, ...]
                           ) -> tuple[dict[str, np.ndarray], int, list[str]]:
    """:func:`_decode_steps` with the protobuf class ``cls``: every payload, damage included."""
    problems: list[str] = []
    by_k: dict[int, Any] = {}
    from_string = cls.FromString
    for payload in payloads:
        try:
            msg = from_string(payload)
        except (DecodeError, ValueError, TypeError) as exc:
            problems.append(f"undecodable {STEP_TOPIC} message ({describe(exc)})")
            continue
        if msg.k in by_k:
            problems.append(f"duplicate step k={msg.k}")
            continue
        by_k[msg.k] = msg
    n = 0
    while n in by_k:
        n += 1
    if len(by_k) > n:
        later = sorted(k for k in by_k if k > n)
        problems.append(f"step {n} missing, {len(later)} later steps ({later[0]}..{later[-1]}) "
                        "dropped")
    if n == 0:
        return {}, 0, problems

    logged = _logged_fields(cls, fields)
    shapes = _step_shapes(lambda name: len(getattr(by_k[0], name)), logged)
    logged = [f for f in logged if f.name in shapes]
    sizes = {f.name: math.prod(shapes[f.name]) for f in logged if not f.scalar}
    values = _values(by_k, n, logged)
    bad = [name for name, size in sizes.items() if len(values[name]) != n * size]
    if bad:
        # Lengths that change from step to step (never written so): keep the prefix of
        # steps whose lengths agree with step 0.
        good = next(k for k in range(n)
                    if any(len(getattr(by_k[k], name)) != sizes[name] for name in bad))
        problems.append(f"step {good} has a different number of {bad[0]} values than step 0")
        n = good
        values = _values(by_k, n, logged)
    arrays = {f.name: np.array(values[f.name], dtype=f.dtype).reshape((n,) + shapes[f.name])
              for f in logged}
    return arrays, n, problems


# Wire tables of the step classes met so far (None: a schema the compiled decoder declines).
_WIRE_TABLES: dict[Any, log_wire.WireTable | None] = {}


def _decode_steps_compiled(cls, payloads: list, fields: tuple[StepField, ...]
                           ) -> tuple[dict[str, np.ndarray], int, list[str]] | None:
    """:func:`_decode_steps_protobuf`'s result by :mod:`pipeline.log_wire`, or None where
    that could differ: an empty run, a schema or a payload the walker declines, a field
    whose schema type or dtype is not the declared one, steps that are not k = 0, 1, ...
    in file order, a repeated field whose length differs from step 0's. Whatever it
    returns has no problems (a run with problems is left to the protobuf class)."""
    if cls not in _WIRE_TABLES:
        _WIRE_TABLES[cls] = log_wire.wire_table(cls.DESCRIPTOR)
    table = _WIRE_TABLES[cls]
    if table is None or not payloads or "k" not in table.names:
        return None
    k = table.row("k")
    logged = _logged_fields(cls, fields)
    rows = {f.name: table.row(f.name) for f in logged}
    if table.repeated[k] or table.dtypes[k].kind not in "iu" or any(
            table.repeated[rows[f.name]] == f.scalar
            or table.dtypes[rows[f.name]] != np.dtype(f.dtype) for f in logged):
        return None
    buf, starts = (payloads.concatenated() if isinstance(payloads, ChannelPayloads)
                   else log_wire.concatenate(payloads))
    first = log_wire.decode(table, buf, starts[:2], np.full(len(table.names), -1))
    if first is None:
        return None
    shapes = _step_shapes(lambda name: int(first[1][0, rows[name]]), logged)
    logged = [f for f in logged if f.name in shapes]
    sizes = np.full(len(table.names), -1)
    sizes[k] = 1
    for f in logged:
        sizes[rows[f.name]] = math.prod(shapes[f.name])
    decoded = log_wire.decode(table, buf, starts, sizes)
    if decoded is None:
        return None
    values, counts, columns = decoded
    n = len(payloads)
    if (log_wire.as_array(values[:, columns[k]], table.dtypes[k]) != np.arange(n)).any():
        return None  # a duplicate, missing or reordered k: the protobuf class reports it
    for f in logged:
        if not f.scalar and (counts[:, rows[f.name]] != sizes[rows[f.name]]).any():
            return None
    arrays = {}
    for f in logged:
        start = columns[rows[f.name]]
        arrays[f.name] = log_wire.as_array(values[:, start:start + sizes[rows[f.name]]],
                                           f.dtype).reshape((n,) + shapes[f.name])
    return arrays, n, []


def _step_shapes(length, fields: list[StepField]) -> dict[str, tuple[int, ...]]:
    """Each field's shape within one step (its dims after ``K+1``), the symbolic sizes
    (B, P, ...) read off ``length(name)``, the number of values of a repeated field in
    step 0; a length that its fixed dimensions do not divide gives a size that step 0
    itself fails."""
    sizes: dict = {}
    for f in fields:
        dims = f.dims[1:]
        unknown = {d for d in dims if isinstance(d, str) and d not in sizes}
        if len(unknown) == 1 and sum(d in unknown for d in dims) == 1:
            fixed = math.prod(sizes.get(d, d) for d in dims if d not in unknown)
            sizes[unknown.pop()] = length(f.name) // fixed if fixed else 0
    shapes = {}
    for f in fields:
        shape = f.shape(sizes)[1:]
        if not any(isinstance(d, str) for d in shape):
            shapes[f.name] = shape
    return shapes


def _values(by_k: dict, n: int, fields: list[StepField]) -> dict[str, list]:
    """Per field the values of steps 0..n-1 in one list (a step's repeated values in turn)."""
    repeated = [f.name for f in fields if not f.scalar]
    scalar = [f.name for f in fields if f.scalar]
    out: dict[str, list] = {name: [] for name in repeated + scalar}
    # Field access is the cost of reading: one extend/append per field per step.
    for k in range(n):
        msg = by_k[k]
        for name in repeated:
            out[name].extend(getattr(msg, name))
        for name in scalar:
            out[name].append(getattr(msg, name))
    return out


def step_arrays(run, ignore=TIMING_FIELDS) -> dict[str, np.ndarray]:
    """The step arrays of a run (a :class:`RunLog` or a path) without the ``ignore`` keys."""
    log = run if isinstance(run, RunLog) else read_run(run)
    return {key: value for key, value in log.arrays.items() if key not in set(ignore)}


def step_differences(a, b, ignore=TIMING_FIELDS) -> list[str]:
    """Names of the step arrays in which runs ``a`` and ``b`` differ, bit for bit.

    NaN equals NaN when the bits agree; -0.0 and 0.0 differ. The step count, dtypes and
    shapes count as part of each array. An empty list means the steps are identical.
    """
    xa, xb = step_arrays(a, ignore), step_arrays(b, ignore)
    diffs = []
    for key in sorted(set(xa) | set(xb)):
        u, v = xa.get(key), xb.get(key)
        if (u is None or v is None or u.dtype != v.dtype or u.shape != v.shape
                or u.tobytes() != v.tobytes()):
            diffs.append(key)
    return diffs


def step_messages_equal(a, b, ignore=TIMING_FIELDS) -> bool:
    """True when runs ``a`` and ``b`` (RunLog or path) log bit-identical steps, timing aside."""
    return not step_differences(a, b, ignore)
