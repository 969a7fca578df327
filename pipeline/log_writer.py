"""Writing run logs (format in :mod:`pipeline.log_format`): one MCAP file per run, atomically.

Messages are protobuf (the schema is a serialized ``FileDescriptorSet``, as
``mcap-protobuf-support`` writes it), chunks are zstd-compressed with CRCs, ``log_time =
publish_time = round(t * 1e9)`` ns, and the metadata record comes before every chunk so a
truncated file keeps it.
"""
from __future__ import annotations

import json
import math
import struct
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import MessageIndex
from mcap.well_known import MessageEncoding
from mcap.writer import CompressionType, Writer

from aoa_ipp.trajectory import STEP_FIELDS, StepField, dimension_sizes
from pipeline.atomic import atomic_write
from pipeline.log_format import (BEACONS_TOPIC, CHUNK_SIZE, ESTIMATE_POSE_TOPIC, FORMAT,
                                 FRAME_ID, METADATA_NAME, MODEL_KEYS, STEP_TOPIC,
                                 TRUTH_POSE_TOPIC, run_file_name, step_class)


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


def _checked_arrays(arrays: Mapping[str, Any], fields: tuple[StepField, ...]
                    ) -> dict[str, np.ndarray]:
    """The run's arrays as contiguous arrays of their fields' dtypes, shapes checked
    against the declaration (sizes of K+1, B, P, ... read off the arrays themselves)."""
    logged = [f for f in fields if f.scope != "index"]
    missing = [f.name for f in logged if f.name not in arrays]
    if missing:
        raise ValueError(f"write_run: arrays lack {missing}")
    out = {f.name: np.asarray(arrays[f.name]) for f in logged}
    t = out["t"]
    if t.ndim != 1 or t.shape[0] < 1:
        raise ValueError(f"write_run: t must have shape (K+1,) with K+1 >= 1, got {t.shape}")
    sizes = dimension_sizes(logged, {name: a.shape for name, a in out.items()})
    for f in logged:
        expected = f.shape(sizes)
        if out[f.name].shape != expected:
            raise ValueError(f"write_run: {f.name} has shape {out[f.name].shape}, "
                             f"expected {expected}")
        out[f.name] = np.ascontiguousarray(out[f.name], dtype=f.dtype)
    return out


def _time_ns(t: float) -> int:
    if not math.isfinite(t) or t < 0:
        raise ValueError(f"write_run: step time must be finite and >= 0, got {t!r}")
    return int(round(t * 1e9))


def _yaw_quaternion(yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(z, w) of the unit quaternion of a rotation by ``yaw`` about z."""
    return np.sin(0.5 * yaw), np.cos(0.5 * yaw)


#: A Message record's opcode (0x05), record length, channel id, sequence, log time and
#: publish time (MCAP spec; little-endian), followed by the message data.
_MESSAGE_RECORD = struct.Struct("<BQHIQQ")


def _message_adder(writer: Writer):
    """``add(channel_id, time_ns, sequence, data)``: what ``writer.add_message(channel_id,
    log_time=time_ns, data, publish_time=time_ns, sequence)`` does to a chunked mcap 1.x
    Writer — the same statistics, message index entries, Message record bytes and chunk
    boundaries — without its per-message record object, six ``struct.pack`` calls and seek
    (most of the cost of writing 2004 small messages per run). Where the Writer's internals
    are not those of mcap 1.x it is ``writer.add_message`` itself."""
    try:
        stats = writer._Writer__statistics
        builder = writer._Writer__chunk_builder
        finalize = writer._Writer__finalize_chunk
        chunk_size = writer._Writer__chunk_size
        records = builder.record_writer
        indices, counts = builder.message_indices, stats.channel_message_counts
        records._buffer.tell()
    except AttributeError:
        return lambda ch, ns, seq, data: writer.add_message(
            channel_id=ch, log_time=ns, data=data, publish_time=ns, sequence=seq)
    pack = _MESSAGE_RECORD.pack

    def add(ch: int, ns: int, seq: int, data: bytes) -> None:
        if stats.message_count == 0:
            stats.message_start_time = ns
        else:
            stats.message_start_time = min(ns, stats.message_start_time)
        stats.message_end_time = max(ns, stats.message_end_time)
        counts[ch] += 1
        stats.message_count += 1
        if builder.num_messages == 0:
            builder.message_start_time = ns
        else:
            builder.message_start_time = min(builder.message_start_time, ns)
        builder.message_end_time = max(builder.message_end_time, ns)
        buffer = records._buffer  # a new one after each chunk
        index = indices.get(ch)
        if not index:
            index = indices[ch] = MessageIndex(channel_id=ch, records=[])
        index.records.append((ns, buffer.tell()))
        builder.num_messages += 1
        buffer.write(pack(0x05, 22 + len(data), ch, seq, ns, ns))
        buffer.write(data)
        if buffer.tell() > chunk_size:
            finalize()

    return add


def write_run(path, arrays: Mapping[str, Any], *, config: Mapping, seed: int, run_index: int,
              model, ukf, status: str = "ok", error: str | None = None,
              failed_step: int = -1, extras: bool = True,
              fields: Iterable[StepField] = STEP_FIELDS, code: Mapping | None = None) -> Path:
    """Write one run's log to ``path`` (``run_NNNN.mcap``) atomically; return the path.

    ``arrays`` is :meth:`Trajectory.run` of the run: ``t`` (K+1,) and one array per run
    field of ``fields``, shaped as declared (truth (K+1, 3), bearings (K+1, B), ...).
    ``model`` is a ModelParams and ``ukf`` a UKFParams (any objects with their
    attributes). ``status``/``error``/``failed_step`` record how the run ended. ``code`` is
    the code version that computed the run (:func:`pipeline.provenance.code_version`, the
    default).
    ``extras=False`` leaves out the Foxglove topics.

    The file is written as ``<name>.mcap.part``, flushed, fsynced and renamed over
    ``path``, so a crash never leaves a complete-looking ``run_NNNN.mcap``.
    """
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
    from mcap_protobuf.schema import register_schema

    path = Path(path)
    if path.suffix != ".mcap":
        raise ValueError(f"write_run: {path} must end in .mcap")
    from pipeline.provenance import code_version

    fields = tuple(fields)
    a = _checked_arrays(arrays, fields)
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
        "code": json.dumps(dict(code_version() if code is None else code), sort_keys=True),
    }
    times = [_time_ns(t) for t in a["t"].tolist()]

    # One bulk tolist() per array (a step's values flattened row-major), then plain list
    # indexing per step: building the protobuf messages from Python values is the whole
    # cost of writing.
    cols = {name: x.tolist() if x.ndim == 1 else x.reshape(n, -1).tolist()
            for name, x in a.items()}
    Step = step_class(fields)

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
        add = _message_adder(writer)
        for k in range(n):
            ns = times[k]
            step = Step(k=k, **{name: col[k] for name, col in cols.items()})
            add(step_ch, ns, k, step.SerializeToString())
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
                add(channel_id, ns, k, msg.SerializeToString())
            msg = PosesInFrame(timestamp=stamp, frame_id=FRAME_ID, poses=[
                {"position": {"x": bx, "y": by, "z": 0.0}, "orientation": {"w": 1.0}}
                for bx, by in beacon_xy[k]])
            add(beacons_ch, ns, k, msg.SerializeToString())
        writer.finish()
    return path


def write_trajectory(directory, traj, *, config: Mapping, seed: int, model, ukf,
                     extras: bool = True) -> list[Path]:
    """Write every run of a :class:`Trajectory` to ``directory/run_NNNN.mcap``.

    A run with an entry in ``traj.error`` is written with status ``"failed"``, its error
    message and ``traj.failed_step``; the fields are those ``traj`` was built with.
    """
    directory = Path(directory)
    paths = []
    for i in range(traj.n_runs):
        err = traj.error[i]
        run_index = int(traj.run_index[i])
        paths.append(write_run(
            directory / run_file_name(run_index), traj.run(i), config=config, seed=seed,
            run_index=run_index, model=model, ukf=ukf,
            status="ok" if err is None else "failed", error=err,
            failed_step=int(traj.failed_step[i]), extras=extras, fields=traj.fields))
    return paths
