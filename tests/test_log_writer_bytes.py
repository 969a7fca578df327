"""pipeline.log_writer.write_run writes, byte for byte, the file of the message-by-message
writer it replaced — on real simulated runs, failed runs, other field declarations and
edge values — and raises the same errors.

Oracle: :func:`reference_write_run`, the previous ``write_run`` kept here: a protobuf message
object per step and topic (``SerializeToString``), added one by one with the public
``mcap.writer.Writer.add_message`` (chunking, indexes, statistics, summary and CRCs are the
library's). It shares with the writer under test only the input checks and the metadata
values (``_checked_arrays``, ``_time_ns``, ``_model_json``, ``_json_default``,
``_yaw_quaternion``). Files are also read back with ``pipeline.log_reader.read_run`` and
``mcap.reader.make_reader`` (CRCs validated, summary).
"""
from __future__ import annotations

import json
import math
import struct
import types
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding
from mcap.writer import CompressionType, Writer

from aoa_ipp.trajectory import BEACONS, STEP_FIELDS, STEPS, StepField
from pipeline import log_format, log_reader, log_writer
from pipeline.atomic import atomic_write
from pipeline.log_format import (BEACONS_TOPIC, CHUNK_SIZE, ESTIMATE_POSE_TOPIC, FORMAT,
                                 FRAME_ID, METADATA_NAME, STEP_TOPIC, TRUTH_POSE_TOPIC,
                                 step_class)
from tests._step_arrays import with_every_field
from tests.test_logs import MODEL, UKF, config_for, synthetic_row

CODE = {"code_hash": "0" * 64, "git_commit": None, "git_dirty": False}


def reference_write_run(path, arrays, *, config, seed, run_index, model, ukf, status="ok",
                        error=None, failed_step=-1, extras=True, fields=STEP_FIELDS,
                        code=None) -> Path:
    """The message-by-message ``write_run`` (as of commit df00a94, with
    ``Writer.add_message`` for its message adder): the oracle."""
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
    from mcap_protobuf.schema import register_schema

    from pipeline.provenance import code_version

    path = Path(path)
    if path.suffix != ".mcap":
        raise ValueError(f"write_run: {path} must end in .mcap")
    fields = tuple(fields)
    a = log_writer._checked_arrays(arrays, fields)
    n = a["t"].shape[0]
    metadata = {
        "format": FORMAT,
        "config": json.dumps(config, sort_keys=True, default=log_writer._json_default),
        "seed": str(int(seed)),
        "run_index": str(int(run_index)),
        "model": log_writer._model_json(model, ukf),
        "status": str(status),
        "error": "" if error is None else str(error),
        "n_steps": str(n),
        "failed_step": str(int(failed_step)),
        "code": json.dumps(dict(code_version() if code is None else code), sort_keys=True),
    }
    times = [log_writer._time_ns(t) for t in a["t"].tolist()]
    cols = {name: x.tolist() if x.ndim == 1 else x.reshape(n, -1).tolist()
            for name, x in a.items()}
    Step = step_class(fields)

    with atomic_write(path, "wb") as f:
        writer = Writer(f, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD,
                        enable_crcs=True, enable_data_crcs=True)
        writer.start(profile="", library=f"aoa_ipp {FORMAT}")
        writer.add_metadata(METADATA_NAME, metadata)

        def channel(topic, cls):
            schema_id = register_schema(writer, cls)
            return writer.register_channel(topic=topic, schema_id=schema_id,
                                           message_encoding=MessageEncoding.Protobuf)

        def add(ch, ns, seq, data):
            writer.add_message(channel_id=ch, log_time=ns, data=data, publish_time=ns,
                               sequence=seq)

        step_ch = channel(STEP_TOPIC, Step)
        if extras:
            truth_ch = channel(TRUTH_POSE_TOPIC, PoseInFrame)
            est_ch = channel(ESTIMATE_POSE_TOPIC, PoseInFrame)
            beacons_ch = channel(BEACONS_TOPIC, PosesInFrame)
            tz, tw = (v.tolist() for v in log_writer._yaw_quaternion(a["truth"][:, 2]))
            ez, ew = (v.tolist() for v in log_writer._yaw_quaternion(a["estimate"][:, 2]))
            beacon_xy = a["beacons"].tolist()
            pose_ok = np.stack([np.isfinite(a["truth"]).all(axis=1),
                                np.isfinite(a["estimate"]).all(axis=1)], axis=1).tolist()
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


def kwargs_for(row, **kw):
    args = dict(config=config_for(len(row["t"]) - 1), seed=11, run_index=3, model=MODEL,
                ukf=UKF, code=CODE)
    args.update(kw)
    return args


def assert_same_file(tmp_path, row, **kw) -> bytes:
    """Both writers on the same input: the same bytes, a file both readers accept."""
    args = kwargs_for(row, **kw)
    want = reference_write_run(tmp_path / "want" / "run_0003.mcap", row, **args).read_bytes()
    path = log_writer.write_run(tmp_path / "got" / "run_0003.mcap", row, **args)
    got = path.read_bytes()
    assert len(got) == len(want)
    assert got == want
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        n_messages = sum(1 for _ in reader.iter_messages())
    assert summary.statistics.message_count == n_messages
    fields = kw.get("fields", STEP_FIELDS)
    log = log_reader.read_run(path, fields)
    assert log.n_steps == len(row["t"])
    for f in fields:
        if f.name in log.arrays:
            np.testing.assert_array_equal(log.arrays[f.name].view(np.uint8),
                                          np.asarray(row[f.name], dtype=f.dtype).view(np.uint8))
    return got


def nan_with_payload(bits: int) -> float:
    return struct.unpack("<d", struct.pack("<Q", bits))[0]


# ------------------------------------------------------------------ real runs


@pytest.fixture(scope="module")
def simulated_cell(tmp_path_factory):
    """A real batch written by pipeline.execution.run_batch (the production path): 3 runs of
    a 60 s LSLA cell."""
    from pipeline.execution import run_batch
    from pipeline.schema import resolve

    cell = tmp_path_factory.mktemp("cell")
    config = resolve({"scenario": {"duration": 60.0, "window_s": 10.0},
                      "planner": {"name": "lsla", "l": 1, "m": 3}, "estimator": {},
                      "runs": 4, "seed": 4, "out": str(cell),
                      "runner": {"workers": 1, "progress": "none"}})
    statuses = run_batch(config, str(cell), [0, 1, 2])
    assert [st["status"] for _, st in statuses] == ["ok"] * 3
    return cell, statuses


def test_files_of_a_real_batch_are_what_the_reference_writes(simulated_cell, tmp_path):
    cell, statuses = simulated_cell
    for r, st in statuses:
        path = cell / log_format.run_file_name(r)
        log = log_reader.read_run(path)
        model = types.SimpleNamespace(**log.model)  # ModelParams and UKFParams keys
        again = reference_write_run(
            tmp_path / path.name, log.arrays, config=log.config, seed=log.seed,
            run_index=log.run_index, model=model, ukf=model, status=log.status,
            error=log.error, failed_step=log.failed_step, code=log.code)
        assert again.read_bytes() == path.read_bytes(), path.name
        assert st["write_s"] > 0


def test_real_runs_rewritten_failed_and_without_extras(simulated_cell, tmp_path):
    cell, _ = simulated_cell
    row = log_reader.read_run(cell / "run_0001.mcap").arrays
    assert_same_file(tmp_path / "a", row)
    assert_same_file(tmp_path / "b", row, extras=False)
    failed = {key: value.copy() for key, value in row.items()}
    for key in ("estimate", "covariance", "nis"):
        failed[key][37:] = np.nan  # what a filter fault leaves after failed_step
    assert_same_file(tmp_path / "c", failed, status="failed", error="P not PD",
                     failed_step=36)


# ------------------------------------------------------------------ synthetic runs


@pytest.mark.parametrize("K,B,P", [(0, 3, 3), (0, 0, 0), (1, 1, 0), (7, 1, 0), (60, 2, 4),
                                   (500, 3, 3), (500, 5, 1)])
@pytest.mark.parametrize("extras", [True, False])
def test_synthetic_runs(tmp_path, K, B, P, extras):
    assert_same_file(tmp_path, synthetic_row(K=K, B=B, P=P, seed=K + B + P), extras=extras)


@pytest.mark.parametrize("seed", range(8))
def test_many_chunk_boundaries(tmp_path, seed):
    """Varied message sizes (zeros left out, missing poses) move the chunk boundaries."""
    rng = np.random.default_rng(seed)
    row = synthetic_row(K=int(rng.integers(100, 900)), B=int(rng.integers(0, 6)),
                        P=int(rng.integers(0, 5)), seed=seed)
    n = len(row["t"])
    for key in ("omega", "objective", "nis", "decision_time_s"):
        row[key][rng.random(n) < 0.3] = 0.0
    row["nis_dof"][:] = rng.integers(0, 300, n)
    row["truth"][rng.random(n) < 0.1, 1] = np.nan
    row["estimate"][rng.random(n) < 0.2, 0] = np.inf
    assert_same_file(tmp_path, row, extras=bool(seed % 4))


def test_a_chunk_filled_to_exactly_chunk_size_stays_open(tmp_path):
    """The Writer closes a chunk only once its records exceed CHUNK_SIZE: sizes tuned so that
    one message ends exactly at CHUNK_SIZE."""
    K = 400
    row = synthetic_row(K=K, seed=3)
    row["nis_dof"][:] = 200  # 3 bytes with its tag; 5 would take 2, 0 none
    def sizes(row):
        path = reference_write_run(tmp_path / "probe.mcap", row, **kwargs_for(row, extras=False))
        with open(path, "rb") as f:
            first = next(iter(make_reader(f).get_summary().chunk_indexes))
        return first.uncompressed_size
    # bytes before the first message: schemas and channels, from a 1-step file
    one = {key: value[:1] for key, value in row.items()}
    Step = step_class()
    first_step = 31 + len(Step(k=0, **{k: v[0].ravel().tolist() if v.ndim > 1 else v[0].item()
                                       for k, v in one.items()}).SerializeToString())
    head = sizes(one) - first_step
    msg = [31 + len(Step(k=k, **{name: v[k].ravel().tolist() if v.ndim > 1 else v[k].item()
                                 for name, v in row.items()}).SerializeToString())
           for k in range(K + 1)]
    ends = head + np.cumsum(msg)
    j = int(np.argmax(ends > CHUNK_SIZE))
    excess = int(ends[j] - CHUNK_SIZE)  # take this many bytes off the messages 1..j
    for k in range(1, j + 1):
        if excess >= 9 and row["omega"][k] != 0.0:
            row["omega"][k], excess = 0.0, excess - 9
        elif excess >= 3:
            row["nis_dof"][k], excess = 0, excess - 3
        elif excess >= 1:
            row["nis_dof"][k], excess = 5, excess - 1
    assert excess == 0
    assert_same_file(tmp_path, row, extras=False)
    with open(tmp_path / "got" / "run_0003.mcap", "rb") as f:
        reader = make_reader(f)
        first = next(iter(reader.get_summary().chunk_indexes))
    assert first.uncompressed_size == CHUNK_SIZE + msg[j + 1]


def test_long_run_multibyte_k_and_many_chunks(tmp_path):
    data = assert_same_file(tmp_path, synthetic_row(K=17000, B=2, P=1, seed=5))
    assert data.count(b"zstd") > 300  # chunk records and chunk indexes


def test_edge_values_and_times(tmp_path):
    row = synthetic_row(K=40, B=3, P=2, seed=1)
    specials = [0.0, -0.0, math.inf, -math.inf, math.nan, nan_with_payload(0x7FF0000000000001),
                nan_with_payload(0xFFF8000000000123), nan_with_payload(0x7FF4000000000000),
                5e-324, -5e-324, 1.7976931348623157e308]
    for i, v in enumerate(specials):
        for key in ("omega", "objective", "nis", "decision_time_s"):
            row[key][1 + (i + len(key)) % 40] = v
        row["truth"][2 + i, i % 3] = v if math.isfinite(v) else 0.0
        row["estimate"][3 + i, (i + 1) % 3] = v
        row["covariance"][4 + i, i % 3, (i + 2) % 3] = v
        row["bearings"][5 + i, i % 3] = v
        row["beacons"][6 + i, i % 3, i % 2] = v
        row["plan"][7 + i, i % 2, 0] = v
    row["truth"][10] = [0.0, -0.0, -0.0]     # position left out, quaternion z = -0.0
    row["truth"][11] = [0.0, 0.0, 0.0]
    row["beacons"][12] = 0.0
    row["nis_dof"][:8] = [0, 1, 127, 128, 16383, 16384, 2**31, 2**32 - 1]
    # times: whole seconds (nanos left out), sub-ns rounding, not monotonic, a long gap
    row["t"] = np.abs(np.random.default_rng(2).normal(50.0, 40.0, 41))
    row["t"][:6] = [0.0, 1.0, 0.5e-9, 2.5e-9, 1e9, 3.0]
    for extras in (True, False):
        assert_same_file(tmp_path / str(extras), row, extras=extras)


def test_poses_missing_from_the_first_step_or_entirely(tmp_path):
    """Channels get their statistics and index entries in order of their first message."""
    row = synthetic_row(K=120, seed=4)
    row["truth"][:50] = np.nan
    row["estimate"][:] = np.nan
    assert_same_file(tmp_path, row)


NEXT = max(f.number for f in STEP_FIELDS) + 1
#: Every protobuf type a declaration may use, field numbers with 2-byte tags, out of order.
OTHER_FIELDS = (
    StepField("x_sint", (STEPS, 2), "int64", "–", "", 40, "sint64"),
    StepField("x_int32", (STEPS,), "int32", "–", "", NEXT, "int32"),
    StepField("x_int64", (STEPS, BEACONS), "int64", "–", "", NEXT + 1, "int64"),
    StepField("x_uint", (STEPS,), "uint64", "–", "", 2000, "uint32"),
    StepField("x_flag", (STEPS,), "bool", "–", "", 17, "bool"),
    StepField("x_f32", (STEPS,), "float32", "–", "", 18, "double"),
    StepField("x_i64_as_32", (STEPS,), "int64", "–", "", 19, "int32"),
)


def other_row(K=300, seed=0):
    fields = STEP_FIELDS + OTHER_FIELDS
    row = with_every_field(synthetic_row(K=K, seed=seed), seed, fields=fields)
    rng = np.random.default_rng(seed)
    n = K + 1
    big = np.array([0, 1, -1, 63, -64, 64, -65, 2**31 - 1, -2**31, 2**62, -2**63, 2**63 - 1])
    row["x_sint"] = rng.choice(big, (n, 2))
    row["x_int64"] = rng.choice(big, (n, 3))
    row["x_int32"] = rng.choice(big[:9], n).astype(np.int32)
    row["x_i64_as_32"] = rng.choice(big[:9], n)
    row["x_uint"] = rng.choice([0, 1, 127, 128, 2**32 - 1], n).astype(np.uint64)
    row["x_flag"] = rng.random(n) < 0.5
    row["x_f32"] = rng.normal(size=n).astype(np.float32)
    row["x_f32"][:3] = [np.nan, -0.0, 0.0]
    return fields, row


def test_other_field_declarations(tmp_path):
    fields, row = other_row()
    assert_same_file(tmp_path / "all", row, fields=fields)
    assert_same_file(tmp_path / "reversed", row, fields=tuple(reversed(fields)), extras=False)
    # the declaration of the golden files (before nis, nis_dof)
    golden = tuple(f for f in STEP_FIELDS if f.name not in ("nis", "nis_dof"))
    assert_same_file(tmp_path / "golden", row, fields=golden)


# ------------------------------------------------------------------ errors


def outcome(write, path, row, **kw):
    try:
        write(path, row, **kwargs_for(row, **kw))
    except Exception as exc:  # noqa: BLE001 - the outcome compared is the exception
        left = sorted(p.name for p in path.parent.iterdir()) if path.parent.exists() else None
        return type(exc), str(exc).replace(str(path.parent), "DIR"), left
    raise AssertionError("no error")


def bad_inputs():
    fields, row = other_row(K=30)
    yield "missing array", {k: v for k, v in synthetic_row(K=5).items() if k != "omega"}, {}
    wrong = synthetic_row(K=5)
    wrong["beacons"] = wrong["beacons"][:, :2]
    yield "wrong shape", wrong, {}
    for name, value in (("nan time", math.nan), ("negative time", -1.0),
                        ("infinite time", math.inf), ("huge time", 1e300),
                        ("time past uint64 ns", 2e10)):
        r = synthetic_row(K=5)
        r["t"] = r["t"].copy()
        r["t"][3] = value
        yield name, r, {}
    for name, value in (("int32 out of range", 2**31), ("int32 below range", -2**31 - 1)):
        r = {k: v.copy() for k, v in row.items()}
        r["x_i64_as_32"][7] = value
        r["t"][9] = 2e10  # a later bad time does not come first
        yield name, r, {"fields": fields}
    r = {k: v.copy() for k, v in row.items()}
    r["x_uint"][4] = 2**32
    r["t"][2] = 2e10  # an earlier bad time comes first
    yield "uint32 out of range after a bad time", r, {"fields": fields}
    yield "no k field", row, {"fields": tuple(f for f in fields if f.name != "k")}
    yield "no .mcap suffix", synthetic_row(K=2), {"path": "run_0000.bin"}


@pytest.mark.parametrize("case", list(bad_inputs()), ids=lambda c: c[0])
def test_bad_input_raises_what_the_reference_raises(tmp_path, case):
    _, row, kw = case
    name = kw.pop("path", "run_0003.mcap")
    want = outcome(reference_write_run, tmp_path / "want" / name, row, **kw)
    got = outcome(log_writer.write_run, tmp_path / "got" / name, row, **kw)
    assert got == want
    assert not got[2]  # no file and no .part left

