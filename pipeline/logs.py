"""The MCAP log of one Monte Carlo run: write it atomically, read it back, survive damage.

One run is one file ``run_NNNN.mcap`` (format ``aoa_ipp.run/1``, public description in
``docs/LOG_FORMAT.md``):

- topic ``/aoa/step``: one protobuf ``aoa_ipp.Step`` per time step k = 0..K (k = 0 is the
  initial state) with the arrays of :meth:`aoa_ipp.trajectory.Trajectory.run` at step k;
- topics ``/aoa/truth_pose``, ``/aoa/estimate_pose`` (``foxglove.PoseInFrame``) and
  ``/aoa/beacons`` (``foxglove.PosesInFrame``), frame ``"map"``, for Foxglove and Rerun;
- a metadata record ``aoa_ipp.run`` (config, seed, run index, model parameters, status).

Messages are protobuf (the schema is a serialized ``FileDescriptorSet``, as
``mcap-protobuf-support`` writes it), chunks are zstd-compressed, ``log_time =
publish_time = round(t * 1e9)`` ns. The ``aoa_ipp.Step`` type is built at run time from a
``FileDescriptorProto`` (no protoc step).

Reading (:func:`read_run`) scans the file's records itself (record bodies are parsed with
``mcap.records``), checks every chunk's CRC and the data-section CRC, and keeps the steps
of every intact chunk, so a truncated or corrupted file still yields the contiguous prefix
of steps it holds, with a one-line ``damage`` note. Input that holds no usable run raises
:class:`LogError`.
"""
from __future__ import annotations

import io
import json
import math
import os
import re
import struct
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Metadata, Schema, Statistics
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from aoa_ipp.trajectory import RUN_ARRAYS
from pipeline.atomic import atomic_write

try:
    import zstandard
except ImportError:  # pragma: no cover - mcap's zstd support needs it; reported per chunk
    zstandard = None
try:
    import lz4.frame as lz4_frame
except ImportError:  # pragma: no cover
    lz4_frame = None

__all__ = [
    "FORMAT",
    "METADATA_NAME",
    "METADATA_KEYS",
    "MODEL_KEYS",
    "STEP_TOPIC",
    "TRUTH_POSE_TOPIC",
    "ESTIMATE_POSE_TOPIC",
    "BEACONS_TOPIC",
    "STEP_FIELDS",
    "ARRAY_KEYS",
    "TIMING_FIELDS",
    "LogError",
    "RunLog",
    "Step",
    "step_proto_text",
    "run_file_name",
    "write_run",
    "write_trajectory",
    "read_run",
    "iter_run_files",
    "step_arrays",
    "step_differences",
    "step_messages_equal",
]

FORMAT = "aoa_ipp.run/1"
METADATA_NAME = "aoa_ipp.run"
STEP_TOPIC = "/aoa/step"
TRUTH_POSE_TOPIC = "/aoa/truth_pose"
ESTIMATE_POSE_TOPIC = "/aoa/estimate_pose"
BEACONS_TOPIC = "/aoa/beacons"
FRAME_ID = "map"
STEP_PROTO_FILE = "aoa_ipp/step.proto"

#: Keys of the ``aoa_ipp.run`` metadata record (all values are strings).
METADATA_KEYS = ("format", "config", "seed", "run_index", "model", "status", "error",
                 "n_steps", "failed_step")
#: Keys of the ``model`` JSON object: ModelParams then UKFParams.
MODEL_KEYS = ("V", "T", "q", "sigma2", "sigma2_min", "omega_max", "d_min",
              "alpha", "beta", "kappa", "redraw")
#: Keys of :meth:`Trajectory.run` (and of :attr:`RunLog.arrays`).
ARRAY_KEYS = ("t",) + RUN_ARRAYS
#: Fields that hold wall-clock timing and so differ between otherwise identical runs.
TIMING_FIELDS = ("decision_time_s",)

# Chunks small enough that a truncated file keeps most of its steps (about 40 steps of a
# 3-beacon run per chunk) yet large enough that zstd still has something to work on.
CHUNK_SIZE = 32 * 1024

_MAGIC = b"\x89MCAP0\r\n"

# (name, field number, protobuf type, repeated, unit / meaning) — the aoa_ipp.Step message.
_F = descriptor_pb2.FieldDescriptorProto
STEP_FIELDS: tuple[tuple[str, int, int, bool, str], ...] = (
    ("k", 1, _F.TYPE_UINT32, False, "time step index; k = 0 is the initial state"),
    ("t", 2, _F.TYPE_DOUBLE, False, "time of step k, s (k * T)"),
    ("truth", 3, _F.TYPE_DOUBLE, True, "true state x, y (km), phi (rad); 3 values"),
    ("estimate", 4, _F.TYPE_DOUBLE, True, "xhat k|k: x, y (km), phi (rad); 3 values"),
    ("covariance", 5, _F.TYPE_DOUBLE, True, "P k|k row-major, 9 values (km^2, km rad, rad^2)"),
    ("omega", 6, _F.TYPE_DOUBLE, False, "turn rate applied from k to k+1, rad/s"),
    ("bearings", 7, _F.TYPE_DOUBLE, True,
     "bearing per beacon, rad, relative to heading; NaN if not heard"),
    ("heard", 8, _F.TYPE_BOOL, True, "whether each beacon was heard at step k"),
    ("beacons", 9, _F.TYPE_DOUBLE, True, "beacon positions at k, km: x0, y0, x1, y1, ..."),
    ("objective", 10, _F.TYPE_DOUBLE, False, "cost of the branch the planner chose at k"),
    ("decision_time_s", 11, _F.TYPE_DOUBLE, False, "wall time of the decision at k, s"),
    ("plan", 12, _F.TYPE_DOUBLE, True,
     "chosen branch's predicted waypoints, km: x0, y0, x1, ..."),
)
_REPEATED = tuple(name for name, _, _, rep, _ in STEP_FIELDS if rep)
_SINGULAR = tuple(name for name, _, _, rep, _ in STEP_FIELDS if not rep)


class LogError(ValueError):
    """A file that holds no usable run log; the message starts with the file's path."""


def _step_file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(name=STEP_PROTO_FILE, package="aoa_ipp",
                                             syntax="proto3")
    msg = fdp.message_type.add(name="Step")
    for name, number, ftype, repeated, _ in STEP_FIELDS:
        msg.field.add(name=name, number=number, type=ftype, json_name=name,
                      label=_F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL)
    return fdp


def _build_step_class():
    # A private pool: re-importing this module (or a second copy of it) never collides
    # with the default pool.
    pool = descriptor_pool.DescriptorPool()
    pool.Add(_step_file_descriptor())
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("aoa_ipp.Step"))


#: The protobuf class of ``aoa_ipp.Step`` (proto3; repeated doubles are packed).
Step = _build_step_class()


def step_proto_text() -> str:
    """The ``.proto`` source of ``aoa_ipp.Step``, rendered from the runtime descriptor."""
    type_names = {_F.TYPE_UINT32: "uint32", _F.TYPE_DOUBLE: "double", _F.TYPE_BOOL: "bool"}
    lines = ['syntax = "proto3";', "", "package aoa_ipp;", "", "message Step {"]
    for name, number, ftype, repeated, doc in STEP_FIELDS:
        decl = f"{'repeated ' if repeated else ''}{type_names[ftype]} {name} = {number};"
        lines.append(f"  {decl:<40}// {doc}")
    lines.append("}")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- writing


def run_file_name(run_index: int) -> str:
    """File name of run ``run_index`` inside a cell directory: ``run_0007.mcap``."""
    return f"run_{int(run_index):04d}.mcap"


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (tuple, set, frozenset)):
        return list(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"config value of type {type(obj).__name__} is not JSON serializable")


def _model_json(model, ukf) -> str:
    values = {
        "V": float(model.V), "T": float(model.T), "q": [float(v) for v in model.q],
        "sigma2": float(model.sigma2), "sigma2_min": float(model.sigma2_min),
        "omega_max": float(model.omega_max), "d_min": float(model.d_min),
        "alpha": float(ukf.alpha), "beta": float(ukf.beta), "kappa": float(ukf.kappa),
        "redraw": bool(ukf.redraw),
    }
    return json.dumps({key: values[key] for key in MODEL_KEYS})


def _checked_arrays(arrays: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The run's arrays as contiguous numpy arrays, shapes checked against Trajectory.run."""
    missing = [key for key in ARRAY_KEYS if key not in arrays]
    if missing:
        raise ValueError(f"write_run: arrays lack {missing}")
    out = {key: np.asarray(arrays[key]) for key in ARRAY_KEYS}
    n = out["t"].shape[0] if out["t"].ndim == 1 else -1
    if n < 1:
        raise ValueError(f"write_run: t must have shape (K+1,) with K+1 >= 1, got {out['t'].shape}")
    n_beacons = out["heard"].shape[1] if out["heard"].ndim == 2 else -1
    n_plan = out["plan"].shape[1] if out["plan"].ndim == 3 else -1
    expected = {
        "truth": (n, 3), "estimate": (n, 3), "covariance": (n, 3, 3), "omega": (n,),
        "bearings": (n, n_beacons), "heard": (n, n_beacons), "beacons": (n, n_beacons, 2),
        "objective": (n,), "decision_time_s": (n,), "plan": (n, n_plan, 2),
    }
    for key, shape in expected.items():
        if out[key].shape != shape or min(shape) < 0:
            raise ValueError(f"write_run: {key} has shape {out[key].shape}, expected {shape}")
    for key in ARRAY_KEYS:
        out[key] = np.ascontiguousarray(out[key], dtype=bool if key == "heard" else np.float64)
    return out


def _time_ns(t: float) -> int:
    if not math.isfinite(t) or t < 0:
        raise ValueError(f"write_run: step time must be finite and >= 0, got {t!r}")
    return int(round(t * 1e9))


def _yaw_quaternion(yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(z, w) of the unit quaternion of a rotation by ``yaw`` about z."""
    return np.sin(0.5 * yaw), np.cos(0.5 * yaw)


def write_run(path, arrays: Mapping[str, Any], *, config: Mapping, seed: int, run_index: int,
              model, ukf, status: str = "ok", error: str | None = None,
              failed_step: int = -1, extras: bool = True) -> Path:
    """Write one run's log to ``path`` (``run_NNNN.mcap``) atomically; return the path.

    ``arrays`` is :meth:`Trajectory.run` of the run: t (K+1,), truth and estimate (K+1, 3),
    covariance (K+1, 3, 3), omega, objective, decision_time_s (K+1,), bearings and heard
    (K+1, B), beacons (K+1, B, 2), plan (K+1, P, 2). ``model`` is a ModelParams and ``ukf``
    a UKFParams (any objects with their attributes). ``status``/``error``/``failed_step``
    record how the run ended. ``extras=False`` leaves out the Foxglove topics.

    The file is written as ``<name>.mcap.part``, flushed, fsynced and renamed over
    ``path``, so a crash never leaves a complete-looking ``run_NNNN.mcap``.
    """
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
    from mcap_protobuf.schema import register_schema

    path = Path(path)
    if path.suffix != ".mcap":
        raise ValueError(f"write_run: {path} must end in .mcap")
    a = _checked_arrays(arrays)
    n = a["t"].shape[0]
    metadata = {
        "format": FORMAT,
        "config": json.dumps(config, sort_keys=True, default=_json_default),
        "seed": str(int(seed)),
        "run_index": str(int(run_index)),
        "model": _model_json(model, ukf),
        "status": str(status),
        "error": "" if error is None else str(error),
        "n_steps": str(n),
        "failed_step": str(int(failed_step)),
    }
    times = [_time_ns(t) for t in a["t"].tolist()]

    # One bulk tolist() per array, then plain list indexing per step: building the
    # protobuf messages from Python floats is the whole cost of writing.
    cols = {
        "t": a["t"].tolist(),
        "truth": a["truth"].tolist(),
        "estimate": a["estimate"].tolist(),
        "covariance": a["covariance"].reshape(n, 9).tolist(),
        "omega": a["omega"].tolist(),
        "bearings": a["bearings"].tolist(),
        "heard": a["heard"].tolist(),
        "beacons": a["beacons"].reshape(n, -1).tolist(),
        "objective": a["objective"].tolist(),
        "decision_time_s": a["decision_time_s"].tolist(),
        "plan": a["plan"].reshape(n, -1).tolist(),
    }

    with atomic_write(path, "wb") as f:
        writer = Writer(f, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD,
                        enable_crcs=True, enable_data_crcs=True)
        writer.start(profile="", library=f"aoa_ipp {FORMAT}")
        # Metadata first: it sits before every chunk, so a truncated file keeps it.
        writer.add_metadata(METADATA_NAME, metadata)

        def channel(topic, cls):
            schema_id = register_schema(writer, cls)
            return writer.register_channel(topic=topic, schema_id=schema_id,
                                           message_encoding=MessageEncoding.Protobuf)

        step_ch = channel(STEP_TOPIC, Step)
        if extras:
            truth_ch = channel(TRUTH_POSE_TOPIC, PoseInFrame)
            est_ch = channel(ESTIMATE_POSE_TOPIC, PoseInFrame)
            beacons_ch = channel(BEACONS_TOPIC, PosesInFrame)
            tz, tw = (v.tolist() for v in _yaw_quaternion(a["truth"][:, 2]))
            ez, ew = (v.tolist() for v in _yaw_quaternion(a["estimate"][:, 2]))
            beacon_xy = a["beacons"].tolist()
            # A failed run's poses turn NaN after the fault: viewers get no pose then.
            pose_ok = np.stack([np.isfinite(a["truth"]).all(axis=1),
                                np.isfinite(a["estimate"]).all(axis=1)], axis=1).tolist()
        add = writer.add_message
        for k in range(n):
            ns = times[k]
            step = Step(k=k, **{name: cols[name][k] for name in ARRAY_KEYS})
            add(channel_id=step_ch, log_time=ns, publish_time=ns, sequence=k,
                data=step.SerializeToString())
            if not extras:
                continue
            stamp = {"seconds": ns // 1_000_000_000, "nanos": ns % 1_000_000_000}
            for ok, channel_id, key, qz, qw in ((pose_ok[k][0], truth_ch, "truth", tz, tw),
                                                (pose_ok[k][1], est_ch, "estimate", ez, ew)):
                if not ok:
                    continue
                x, y, _ = cols[key][k]
                msg = PoseInFrame(timestamp=stamp, frame_id=FRAME_ID, pose={
                    "position": {"x": x, "y": y, "z": 0.0},
                    "orientation": {"x": 0.0, "y": 0.0, "z": qz[k], "w": qw[k]}})
                add(channel_id=channel_id, log_time=ns, publish_time=ns, sequence=k,
                    data=msg.SerializeToString())
            msg = PosesInFrame(timestamp=stamp, frame_id=FRAME_ID, poses=[
                {"position": {"x": bx, "y": by, "z": 0.0}, "orientation": {"w": 1.0}}
                for bx, by in beacon_xy[k]])
            add(channel_id=beacons_ch, log_time=ns, publish_time=ns, sequence=k,
                data=msg.SerializeToString())
        writer.finish()
    return path


def write_trajectory(directory, traj, *, config: Mapping, seed: int, model, ukf,
                     extras: bool = True) -> list[Path]:
    """Write every run of a :class:`Trajectory` to ``directory/run_NNNN.mcap``.

    A run with an entry in ``traj.error`` is written with status ``"failed"``, its error
    message and ``traj.failed_step``.
    """
    directory = Path(directory)
    paths = []
    for i in range(traj.n_runs):
        err = traj.error[i] if i < len(traj.error) else None
        failed = -1 if traj.failed_step is None else int(traj.failed_step[i])
        run_index = int(traj.run_index[i])
        paths.append(write_run(
            directory / run_file_name(run_index), traj.run(i), config=config, seed=seed,
            run_index=run_index, model=model, ukf=ukf,
            status="ok" if err is None else "failed", error=err, failed_step=failed,
            extras=extras))
    return paths


# ---------------------------------------------------------------------------- reading


@dataclass
class RunLog:
    """What :func:`read_run` recovered from one run file.

    ``arrays`` has the keys and shapes of :meth:`Trajectory.run` for the ``n_steps``
    recovered steps k = 0..n_steps-1 (always a contiguous prefix). ``expected_steps`` is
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


_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 2, 3, 4, 5, 6
_OP_STATISTICS, _OP_METADATA, _OP_DATA_END = 0x0B, 0x0C, 0x0F
_U8_Q = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<BQHIQ")  # opcode, length, channel id, sequence, log_time
_MSG_HEAD_LEN = 9 + 2 + 4 + 8 + 8

# Step classes built from embedded schemas, keyed by the schema bytes: one build per
# distinct schema per process, however many files are read.
_STEP_CLASSES: dict[bytes, Any] = {}


def _parse(cls, body: bytes | memoryview, *args):
    return cls.read(ReadDataStream(io.BytesIO(body)), *args)


class _Scan:
    """Everything one pass over the file's records found."""

    def __init__(self):
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, str] | None = None
        self.payloads: list[tuple[int, Any]] = []  # (channel id, message bytes) in file order
        self.problems: list[str] = []
        self.complete = False
        self.statistics: Statistics | None = None

    def problem(self, text: str) -> None:
        if text not in self.problems:
            self.problems.append(text)


def _decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        if zstandard is None:
            raise ValueError("zstandard is not installed")
        # The size comes from the chunk header, which no CRC covers: a corrupted one must
        # not make zstd allocate gigabytes (our chunks are 32 KiB).
        limit = chunk.uncompressed_size
        if limit > 1 << 30:
            raise ValueError(f"implausible uncompressed size {limit}")
        data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=limit)
    elif chunk.compression == "lz4":
        if lz4_frame is None:
            raise ValueError("lz4 is not installed")
        data = lz4_frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError(f"unknown compression {chunk.compression!r}")
    if len(data) != chunk.uncompressed_size:
        raise ValueError(f"decompressed {len(data)} bytes, header says {chunk.uncompressed_size}")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError("CRC mismatch")
    return data


def _scan_chunk(data: bytes, scan: _Scan) -> None:
    """Records of one decompressed, CRC-checked chunk: schemas, channels, messages."""
    view = memoryview(data)
    end = len(data)
    pos = 0
    found: list[tuple[int, Any]] = []
    schemas, channels = {}, {}
    while pos < end:
        if pos + 9 > end:
            raise ValueError("record header runs past the chunk")
        opcode, length = _U8_Q.unpack_from(data, pos)
        stop = pos + 9 + length
        if stop > end:
            raise ValueError("record runs past the chunk")
        if opcode == _OP_MESSAGE:
            if length < _MSG_HEAD_LEN - 9:
                raise ValueError("short message record")
            channel_id = _MSG_HEAD.unpack_from(data, pos)[2]
            found.append((channel_id, view[pos + _MSG_HEAD_LEN:stop]))
        elif opcode == _OP_SCHEMA:
            schema = _parse(Schema, view[pos + 9:stop])
            schemas[schema.id] = schema
        elif opcode == _OP_CHANNEL:
            channel = _parse(Channel, view[pos + 9:stop])
            channels[channel.id] = channel
        pos = stop
    # Commit only a chunk that parsed to the end.
    scan.schemas.update(schemas)
    scan.channels.update(channels)
    scan.payloads.extend(found)


def _scan_file(data: bytes) -> _Scan:
    """One pass over the records of an MCAP file held in memory.

    Never raises for bad bytes: each problem is recorded, a bad chunk is skipped (its
    record length is outside the chunk, so the framing survives), and a record that runs
    past the end or cannot be parsed ends the scan.
    """
    scan = _Scan()
    size = len(data)
    view = memoryview(data)
    pos = len(_MAGIC)
    while True:
        if pos == size:
            scan.problem(f"truncated at byte {size} (no footer)")
            return scan
        if pos + 9 > size:
            scan.problem(f"truncated at byte {size} (partial record header at byte {pos})")
            return scan
        opcode, length = _U8_Q.unpack_from(data, pos)
        stop = pos + 9 + length
        if stop > size:
            scan.problem(f"truncated at byte {size} ({_opname(opcode)} record at byte {pos} "
                         f"needs {length} bytes, {size - pos - 9} remain)")
            return scan
        body = view[pos + 9:stop]
        try:
            if opcode == _OP_CHUNK:
                try:
                    _scan_chunk(_decompress(_parse(Chunk, body)), scan)
                except Exception as exc:  # noqa: BLE001 - any bad byte in a chunk
                    scan.problem(f"corrupt chunk at byte {pos} ({_describe(exc)})")
            elif opcode == _OP_METADATA:
                record = _parse(Metadata, body)
                if record.name == METADATA_NAME and scan.metadata is None:
                    scan.metadata = dict(record.metadata)
            elif opcode == _OP_SCHEMA:
                schema = _parse(Schema, body)
                scan.schemas.setdefault(schema.id, schema)
            elif opcode == _OP_CHANNEL:
                channel = _parse(Channel, body)
                scan.channels.setdefault(channel.id, channel)
            elif opcode == _OP_MESSAGE:  # an unchunked file
                if length >= _MSG_HEAD_LEN - 9:
                    channel_id = _MSG_HEAD.unpack_from(data, pos)[2]
                    scan.payloads.append((channel_id, view[pos + _MSG_HEAD_LEN:stop]))
            elif opcode == _OP_DATA_END:
                (crc,) = struct.unpack_from("<I", data, pos + 9) if length >= 4 else (0,)
                if crc != 0 and zlib.crc32(view[:pos]) != crc:
                    scan.problem("data section CRC mismatch")
            elif opcode == _OP_STATISTICS:
                scan.statistics = _parse(Statistics, body)
            elif opcode == _OP_FOOTER:
                footer = _parse(Footer, body)
                # The summary CRC covers the summary section and the footer up to itself.
                start = footer.summary_start or pos
                if (footer.summary_crc != 0 and start <= pos
                        and zlib.crc32(view[start:pos + 9 + 16]) != footer.summary_crc):
                    scan.problem("summary CRC mismatch")
                if data[stop:] != _MAGIC:
                    scan.problem("no closing magic after the footer")
                else:
                    scan.complete = True
                return scan
            elif opcode == 0 or opcode > 0x0F:
                # MCAP allows private records (opcode >= 0x80); none of ours are.
                scan.problem(f"unknown record opcode 0x{opcode:02x} at byte {pos}")
        except Exception as exc:  # noqa: BLE001 - a damaged record of any kind
            scan.problem(f"unreadable {_opname(opcode)} record at byte {pos} "
                         f"({_describe(exc)})")
            return scan
        pos = stop


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"opcode 0x{opcode:02x}"


def _describe(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _step_class_for(schema: Schema):
    cls = _STEP_CLASSES.get(schema.data)
    if cls is None:
        if schema.data == _OWN_SCHEMA_DATA:
            cls = Step
        else:
            from mcap_protobuf.decoder import DecoderFactory

            decoder = DecoderFactory().decoder_for(MessageEncoding.Protobuf, schema)
            if decoder is None:
                raise ValueError("schema is not protobuf")
            cls = type(decoder(b""))
        _STEP_CLASSES[bytes(schema.data)] = cls
    return cls


def _own_schema_data() -> bytes:
    from mcap_protobuf.schema import build_file_descriptor_set

    return build_file_descriptor_set(Step).SerializeToString()


_OWN_SCHEMA_DATA = _own_schema_data()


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


def read_run(path) -> RunLog:
    """Read one run file written by :func:`write_run`.

    Returns a :class:`RunLog` whose ``arrays`` hold the contiguous prefix of steps the file
    still holds; ``damage`` describes a truncated or corrupted file in one line. Raises
    :class:`LogError` (message starting with the path) for a file that is empty, not
    MCAP, or has no ``aoa_ipp.run`` metadata, no ``/aoa/step`` channel with an
    ``aoa_ipp.Step`` protobuf schema, or no recoverable step.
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
    if not data.startswith(_MAGIC):
        fail("not an MCAP file (bad magic)")
    scan = _scan_file(data)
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
    if (schema is None or schema.name != "aoa_ipp.Step"
            or schema.encoding != SchemaEncoding.Protobuf
            or step_channel.message_encoding != MessageEncoding.Protobuf):
        fail(f"{STEP_TOPIC} has no aoa_ipp.Step protobuf schema")
    try:
        cls = _step_class_for(schema)
    except Exception as exc:  # noqa: BLE001 - a corrupted FileDescriptorSet
        fail(f"aoa_ipp.Step schema is unusable ({_describe(exc)})")

    written = _int(meta.get("n_steps"))
    expected = _expected_steps(config)
    arrays, n, step_problems = _decode_steps(
        cls, [p for cid, p in scan.payloads if cid == step_channel.id])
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
    return RunLog(path=path, run_index=run_index, seed=seed, config=config, model=model,
                  arrays=arrays, n_steps=n, expected_steps=expected, damage=damage,
                  status=status, error=error, failed_step=_int(meta.get("failed_step"), -1),
                  metadata=dict(meta))


def _decode_steps(cls, payloads: list) -> tuple[dict[str, np.ndarray], int, list[str]]:
    """Decode /aoa/step payloads into the arrays of the contiguous prefix k = 0..n-1."""
    problems: list[str] = []
    by_k: dict[int, Any] = {}
    from_string = cls.FromString
    for payload in payloads:
        try:
            msg = from_string(payload)
        except (DecodeError, ValueError, TypeError) as exc:
            problems.append(f"undecodable {STEP_TOPIC} message ({_describe(exc)})")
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

    first = by_k[0]
    n_beacons = len(first.heard)
    n_plan = len(first.plan) // 2
    sizes = {"truth": 3, "estimate": 3, "covariance": 9, "bearings": n_beacons,
             "heard": n_beacons, "beacons": 2 * n_beacons, "plan": 2 * n_plan}
    flat, single = _flatten(by_k, n)
    bad = [name for name, size in sizes.items() if len(flat[name]) != n * size]
    if bad:
        # Lengths that change from step to step (never written so): keep the prefix of
        # steps whose lengths agree with step 0.
        good = next(k for k in range(n)
                    if any(len(getattr(by_k[k], name)) != sizes[name] for name in bad))
        problems.append(f"step {good} has a different number of {bad[0]} values than step 0")
        n = good
        flat, single = _flatten(by_k, n)
    arrays = {
        "t": np.array(single["t"], dtype=np.float64),
        "truth": np.array(flat["truth"], dtype=np.float64).reshape(n, 3),
        "estimate": np.array(flat["estimate"], dtype=np.float64).reshape(n, 3),
        "covariance": np.array(flat["covariance"], dtype=np.float64).reshape(n, 3, 3),
        "omega": np.array(single["omega"], dtype=np.float64),
        "bearings": np.array(flat["bearings"], dtype=np.float64).reshape(n, n_beacons),
        "heard": np.array(flat["heard"], dtype=bool).reshape(n, n_beacons),
        "beacons": np.array(flat["beacons"], dtype=np.float64).reshape(n, n_beacons, 2),
        "objective": np.array(single["objective"], dtype=np.float64),
        "decision_time_s": np.array(single["decision_time_s"], dtype=np.float64),
        "plan": np.array(flat["plan"], dtype=np.float64).reshape(n, n_plan, 2),
    }
    return arrays, n, problems


def _flatten(by_k: dict, n: int) -> tuple[dict[str, list], dict[str, list]]:
    flat: dict[str, list] = {name: [] for name in _REPEATED}
    single: dict[str, list] = {name: [] for name in _SINGULAR}
    # Field access is the cost of reading: one extend/append per field per step.
    for k in range(n):
        msg = by_k[k]
        for name in _REPEATED:
            flat[name].extend(getattr(msg, name))
        for name in _SINGULAR:
            single[name].append(getattr(msg, name))
    return flat, single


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
