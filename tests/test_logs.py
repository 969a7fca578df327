"""pipeline.log_format / log_writer / log_reader: the MCAP run log — round trip, format, damage, atomic writes.

Oracles independent of the reader under test: the plain ``mcap`` readers (SeekingReader,
NonSeekingReader, ``breakup_chunk``) with ``mcap_protobuf.decoder.DecoderFactory`` and the
schema embedded in the file; the hand-built arrays the file was written from.
"""
from __future__ import annotations

import io
import json
import math
import os
import re
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, SeekingReader, make_reader
from mcap.data_stream import ReadDataStream
from mcap.records import Chunk
from mcap.stream_reader import breakup_chunk
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory

from aoa_ipp.model import ModelParams
from aoa_ipp.trajectory import STEP_FIELDS, Trajectory
from aoa_ipp.ukf import UKFParams
from pipeline import log_format, log_reader, log_writer
from pipeline.provenance import code_version
from tests._step_arrays import with_every_field

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "LOG_FORMAT.md"
DATA = ROOT / "tests" / "data"
MODEL = ModelParams(V=0.03, T=1.0, omega_max=0.1, q=(1e-4, 2e-4, 3e-4), sigma2=6.8e-6,
                    sigma2_min=3.04e-4, d_min=0.1)
UKF = UKFParams(alpha=1.0, beta=2.0, kappa=0.0, redraw=True)


def synthetic_row(K=500, B=3, P=3, seed=0):
    """Arrays of one run shaped like Trajectory.run(i): arbitrary values, NaN bearings where
    not heard (all of k = 0), a -0.0, a NaN objective and extreme magnitudes."""
    rng = np.random.default_rng(seed)
    n = K + 1
    heard = rng.random((n, B)) < 0.7
    heard[0] = False
    bearings = rng.uniform(-np.pi, np.pi, (n, B))
    bearings[~heard] = np.nan
    A = rng.normal(size=(n, 3, 3))
    row = {
        "t": np.arange(n) * MODEL.T,
        "truth": rng.normal(size=(n, 3)) * [10.0, 10.0, 1.0],
        "estimate": rng.normal(size=(n, 3)) * [10.0, 10.0, 1.0],
        "covariance": A @ A.transpose(0, 2, 1) * 1e-3,
        "omega": rng.uniform(-0.1, 0.1, n),
        "bearings": bearings,
        "heard": heard,
        "beacons": rng.uniform(-10.0, 10.0, (n, B, 2)),
        "objective": 10.0 ** rng.uniform(-14, -8, n),
        "decision_time_s": rng.uniform(1e-5, 1e-2, n),
        "plan": rng.normal(size=(n, P, 2)),
    }
    if n > 5:
        row["omega"][1] = -0.0
        row["omega"][2] = 0.0
        row["objective"][3] = np.nan
        row["truth"][4, 0] = 5e-324          # subnormal
        row["estimate"][5, 1] = -1.7976931348623157e308
    return with_every_field(row, seed)


def config_for(K=500, T=1.0):
    return {"scenario": {"name": "s1", "duration": float(K * T), "T": T, "V": 0.03,
                         "beacons": {"kind": "random_waypoint", "count": 3,
                                     "positions": None}},
            "planner": {"name": "lsla", "l": 3, "m": 3},
            "estimator": {"alpha": 1.0, "beta": 2.0, "kappa": 0.0, "redraw": True},
            "runs": 4, "seed": 11, "experiment": None}


def write(path, row=None, **kw):
    row = synthetic_row() if row is None else row
    K = len(row["t"]) - 1
    args = dict(config=config_for(K), seed=11, run_index=3, model=MODEL, ukf=UKF)
    args.update(kw)
    return log_writer.write_run(path, row, **args)


DTYPES = {f.name: np.dtype(f.dtype) for f in STEP_FIELDS}


def assert_bitwise_equal(got: dict, want: dict, n=None, keys=log_format.ARRAY_KEYS):
    assert set(got) == set(keys)
    for key in keys:
        w = np.asarray(want[key])
        if n is not None:
            w = w[:n]
        g = got[key]
        assert g.dtype == DTYPES[key], key
        assert g.shape == w.shape, key
        assert g.tobytes() == np.ascontiguousarray(w, dtype=g.dtype).tobytes(), key


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """One 501-step run file and the arrays it was written from."""
    row = synthetic_row()
    path = write(tmp_path_factory.mktemp("cell") / "run_0003.mcap", row)
    return path, row


# ------------------------------------------------------------------------- round trip


@pytest.mark.parametrize("K,B,P", [(500, 3, 3), (7, 1, 0), (0, 2, 4)])
def test_round_trip_is_bit_exact(tmp_path, K, B, P):
    row = synthetic_row(K=K, B=B, P=P, seed=K + B)
    path = write(tmp_path / "run_0003.mcap", row)
    log = log_reader.read_run(path)
    assert log.damage is None
    assert log.n_steps == K + 1 == log.expected_steps
    assert (log.run_index, log.seed, log.status, log.error) == (3, 11, "ok", None)
    assert log.config == config_for(K)
    assert_bitwise_equal(log.arrays, row)
    if K > 4:
        assert np.signbit(log.arrays["omega"][1]) and not np.signbit(log.arrays["omega"][2])


def test_round_trip_of_trajectory_rows_with_a_failed_run(tmp_path):
    rows = [synthetic_row(K=20, seed=s) for s in (1, 2)]
    for key in ("estimate", "covariance", "objective"):
        rows[1][key][13:] = np.nan          # what a filter fault leaves after failed_step
    stack = {key: np.stack([r[key] for r in rows]) for key in log_format.ARRAY_KEYS if key != "t"}
    traj = Trajectory(run_index=np.array([5, 9]), t=rows[0]["t"], error=[None, "P not PD"],
                      failed_step=np.array([-1, 12]), **stack)
    paths = log_writer.write_trajectory(tmp_path, traj, config=config_for(20), seed=11,
                                  model=MODEL, ukf=UKF)
    assert [p.name for p in paths] == ["run_0005.mcap", "run_0009.mcap"]
    assert list(log_format.iter_run_files(tmp_path)) == paths
    for i, path in enumerate(paths):
        log = log_reader.read_run(path)
        assert log.run_index == traj.run_index[i] and log.damage is None
        assert_bitwise_equal(log.arrays, traj.run(i))
    failed = log_reader.read_run(paths[1])
    assert (failed.status, failed.error, failed.failed_step) == ("failed", "P not PD", 12)
    with open(paths[1], "rb") as f:
        stats = SeekingReader(f).get_summary()
    counts = {stats.channels[i].topic: c
              for i, c in stats.statistics.channel_message_counts.items()}
    # Every step is logged; the viewer pose topic only where the estimate is finite.
    assert counts == {"/aoa/step": 21, "/aoa/truth_pose": 21, "/aoa/estimate_pose": 13,
                      "/aoa/beacons": 21}


# Byte for byte against the message-by-message writer: tests/test_log_writer_bytes.py.


def test_write_rejects_wrong_shapes(tmp_path):
    row = synthetic_row(K=5)
    row["beacons"] = row["beacons"][:, :2]
    with pytest.raises(ValueError, match="beacons"):
        write(tmp_path / "run_0000.mcap", row)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------- format


def test_metadata_record_holds_exactly_the_specified_keys(written):
    path, _ = written
    with open(path, "rb") as f:
        records = list(make_reader(f).iter_metadata())
    assert [r.name for r in records] == ["aoa_ipp.run"]
    meta = records[0].metadata
    assert set(meta) == set(log_format.METADATA_KEYS) == {
        "format", "config", "seed", "run_index", "model", "status", "error", "n_steps",
        "failed_step", "code"}
    assert all(isinstance(v, str) for v in meta.values())
    assert json.loads(meta["code"]) == code_version()  # write_run's default: this code
    assert log_reader.read_run(path).code == code_version()
    assert meta["format"] == "aoa_ipp.run/1"
    assert (meta["seed"], meta["run_index"], meta["n_steps"]) == ("11", "3", "501")
    assert (meta["status"], meta["error"], meta["failed_step"]) == ("ok", "", "-1")
    assert json.loads(meta["config"]) == config_for(500)
    model = json.loads(meta["model"])
    assert list(model) == ["V", "T", "q", "sigma2", "sigma2_min", "omega_max", "d_min",
                           "alpha", "beta", "kappa", "redraw"]
    assert model == {"V": 0.03, "T": 1.0, "q": [1e-4, 2e-4, 3e-4], "sigma2": 6.8e-6,
                     "sigma2_min": 3.04e-4, "omega_max": 0.1, "d_min": 0.1,
                     "alpha": 1.0, "beta": 2.0, "kappa": 0.0, "redraw": True}
    assert log_reader.read_run(path).model == model


def test_plain_mcap_reader_decodes_every_topic_with_the_embedded_schemas(written):
    path, row = written
    n = len(row["t"])
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        topics = {ch.topic: (summary.schemas[ch.schema_id].name, ch.message_encoding)
                  for ch in summary.channels.values()}
        assert topics == {"/aoa/step": ("aoa_ipp.Step", "protobuf"),
                          "/aoa/truth_pose": ("foxglove.PoseInFrame", "protobuf"),
                          "/aoa/estimate_pose": ("foxglove.PoseInFrame", "protobuf"),
                          "/aoa/beacons": ("foxglove.PosesInFrame", "protobuf")}
        assert all(s.encoding == "protobuf" for s in summary.schemas.values())
        by_topic = {t: [] for t in topics}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert message.log_time == message.publish_time
            by_topic[channel.topic].append((message.log_time, decoded))
    assert all(len(v) == n for v in by_topic.values())
    for k, (log_time, step) in enumerate(by_topic["/aoa/step"]):
        # The decoded class comes from the file's FileDescriptorSet, not from pipeline.log_format.
        assert type(step) is not log_format.Step and type(step).DESCRIPTOR.full_name == "aoa_ipp.Step"
        assert log_time == round(row["t"][k] * 1e9) and step.k == k
        for name in ("t", "omega", "objective", "decision_time_s"):
            assert np.float64(getattr(step, name)).tobytes() == row[name][k].tobytes(), name
        for name, size in (("truth", 3), ("estimate", 3), ("covariance", 9), ("plan", 6),
                           ("bearings", 3), ("beacons", 6)):
            got = np.array(getattr(step, name), dtype=np.float64)
            assert got.shape == (size,) and got.tobytes() == row[name][k].ravel().tobytes()
        assert list(step.heard) == row["heard"][k].tolist()
    for topic, key in (("/aoa/truth_pose", "truth"), ("/aoa/estimate_pose", "estimate")):
        for k, (log_time, pose) in enumerate(by_topic[topic]):
            assert pose.frame_id == "map"
            assert pose.timestamp.seconds * 10**9 + pose.timestamp.nanos == log_time
            p, q = pose.pose.position, pose.pose.orientation
            assert (p.x, p.y, p.z) == (row[key][k, 0], row[key][k, 1], 0.0)
            assert math.isclose(q.x**2 + q.y**2 + q.z**2 + q.w**2, 1.0, rel_tol=1e-12)
            yaw = math.atan2(2 * q.w * q.z, 1 - 2 * q.z**2)
            assert abs(math.remainder(yaw - row[key][k, 2], 2 * math.pi)) < 1e-12
    for k, (_, poses) in enumerate(by_topic["/aoa/beacons"]):
        xy = [(p.position.x, p.position.y) for p in poses.poses]
        assert xy == [tuple(b) for b in row["beacons"][k].tolist()]


def test_chunks_are_zstd_and_several(written):
    path, _ = written
    with open(path, "rb") as f:
        summary = SeekingReader(f).get_summary()
    assert len(summary.chunk_indexes) >= 4
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert all(c.compressed_size < c.uncompressed_size for c in summary.chunk_indexes)


def test_documented_proto_and_example_match_the_code(written, tmp_path, monkeypatch):
    text = DOC.read_text()
    assert log_format.step_proto_text() in text
    # The proto text lists exactly the fields of the runtime descriptor.
    fields = [(f.name, f.number) for f in log_format.Step.DESCRIPTOR.fields]
    declared = re.findall(r"^\s+(?:repeated )?\w+ (\w+) = (\d+);", log_format.step_proto_text(),
                          re.M)
    assert fields == [(name, int(num)) for name, num in declared]
    # The 10-line reading example runs as written against a real file.
    example = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    assert len(example.strip().splitlines()) <= 12
    path, row = written
    (tmp_path / "run_0000.mcap").write_bytes(path.read_bytes())
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(example, str(DOC), "exec"), scope)
    np.testing.assert_array_equal(scope["P"], row["covariance"])
    assert scope["config"] == config_for(500)


def test_documented_field_table_is_the_generated_one():
    lines = DOC.read_text().splitlines()
    section = lines.index("## `aoa_ipp.Step`")
    start = next(i for i in range(section, len(lines)) if lines[i].startswith("|"))
    end = next(i for i in range(start, len(lines)) if not lines[i].startswith("|"))
    assert "\n".join(lines[start:end]) + "\n" == log_format.field_table_markdown(), \
        "docs/LOG_FORMAT.md is stale: run python -m pipeline.log_format --update-doc"
    printed = subprocess.run([sys.executable, "-m", "pipeline.log_format", "--markdown"],
                             cwd=ROOT, capture_output=True, text=True, check=True).stdout
    assert printed == log_format.field_table_markdown()


def test_update_doc_regenerates_a_stale_table_and_proto_text(tmp_path):
    text = DOC.read_text()
    stale = (text.replace("| `heard` | 8 | repeated bool |", "| `heard` | 8 | bool |")
             .replace("  repeated double plan = 12;", "  repeated double plan = 21;"))
    assert stale != text
    doc = tmp_path / "LOG_FORMAT.md"
    doc.write_text(stale)
    subprocess.run([sys.executable, "-m", "pipeline.log_format", "--update-doc", str(doc)],
                   cwd=ROOT, check=True)
    assert doc.read_text() == text
    assert log_format.update_document(text) == text


# ------------------------------------------------------------------ golden files
# tests/data/golden_run_000{1,3}.mcap were written by pipeline.logs.write_run at commit
# 364334c, before the field declaration existed: run 3 from synthetic_row(K=30, B=3, P=3,
# seed=2024) with its estimate NaN from step 25 on, status "failed" at step 25; run 1 from
# synthetic_row(K=5, B=1, P=0, seed=7) without the Foxglove topics.
GOLDEN = [DATA / "golden_run_0001.mcap", DATA / "golden_run_0003.mcap"]
#: The arrays of a golden file: the fields of the format when the files were written.
GOLDEN_ARRAYS = ("t", "truth", "estimate", "covariance", "omega", "bearings", "heard",
                 "beacons", "objective", "decision_time_s", "plan")


def plain_records(path):
    """Oracle: the metadata records and every message (topic, log time, publish time,
    sequence, bytes) in file order, through mcap's own reader."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        messages = [(ch.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                    for _, ch, m in reader.iter_messages(log_time_order=False)]
    return meta, messages


def plain_step_arrays(path):
    """Oracle: the /aoa/step messages decoded with the file's schema, shaped by hand."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        steps = [m.decoded_message for m in reader.iter_decoded_messages(topics=["/aoa/step"])]
    n, B, P = len(steps), len(steps[0].heard), len(steps[0].plan) // 2
    assert [s.k for s in steps] == list(range(n))

    def col(name, *shape, dtype=np.float64):
        return np.array([getattr(s, name) for s in steps], dtype=dtype).reshape(n, *shape)

    return {"t": col("t"), "truth": col("truth", 3), "estimate": col("estimate", 3),
            "covariance": col("covariance", 3, 3), "omega": col("omega"),
            "bearings": col("bearings", B), "heard": col("heard", B, dtype=bool),
            "beacons": col("beacons", B, 2), "objective": col("objective"),
            "decision_time_s": col("decision_time_s"), "plan": col("plan", P, 2)}


@pytest.mark.parametrize("path", GOLDEN, ids=lambda p: p.name)
def test_golden_file_of_the_previous_writer_reads(path):
    meta = plain_records(path)[0]["aoa_ipp.run"]
    log = log_reader.read_run(path)
    assert log.damage is None and log.n_steps == int(meta["n_steps"])
    assert (log.run_index, log.seed, log.status, log.failed_step) == (
        int(meta["run_index"]), int(meta["seed"]), meta["status"], int(meta["failed_step"]))
    # a field declared since then is absent, not invented
    assert_bitwise_equal(log.arrays, plain_step_arrays(path), keys=GOLDEN_ARRAYS)


@pytest.mark.parametrize("path", GOLDEN, ids=lambda p: p.name)
def test_writer_reproduces_the_golden_messages_byte_for_byte(path, tmp_path):
    meta, messages = plain_records(path)
    run = meta["aoa_ipp.run"]
    model = types.SimpleNamespace(**json.loads(run["model"]))  # ModelParams and UKFParams keys
    extras = any(topic != "/aoa/step" for topic, *_ in messages)
    # the messages of the fields the file holds are what today's writer sends
    fields = [f for f in STEP_FIELDS if f.name in ("k",) + GOLDEN_ARRAYS]
    again = log_writer.write_run(
        tmp_path / path.name, plain_step_arrays(path), config=json.loads(run["config"]),
        seed=int(run["seed"]), run_index=int(run["run_index"]), model=model, ukf=model,
        status=run["status"], error=run["error"] or None, failed_step=int(run["failed_step"]),
        extras=extras, fields=fields)
    new_meta, new_messages = plain_records(again)
    new_run = dict(new_meta["aoa_ipp.run"])
    assert json.loads(new_run.pop("code")) == code_version()  # recorded since these files
    assert {**new_meta, "aoa_ipp.run": new_run} == meta
    steps = [m for m in messages if m[0] == "/aoa/step"]
    assert [m for m in new_messages if m[0] == "/aoa/step"] == steps and len(steps) > 1
    assert new_messages == messages


# ---------------------------------------------------------------------------- damage


def steps_before_failure(data: bytes) -> int:
    """Oracle: /aoa/step messages mcap's NonSeekingReader yields before the bytes fail it."""
    count = 0
    try:
        reader = NonSeekingReader(io.BytesIO(data), validate_crcs=True)
        for _, channel, _ in reader.iter_messages(log_time_order=False):
            count += channel.topic == "/aoa/step"
    except Exception:  # noqa: BLE001 - the oracle stops where the damage is
        pass
    return count


@pytest.mark.parametrize("fraction", [0.0005, 0.01, 0.1, 0.35, 0.5, 0.77, 0.95, 0.999])
def test_truncated_file_yields_the_steps_of_its_complete_chunks(written, tmp_path, fraction):
    path, row = written
    data = path.read_bytes()
    cut = int(len(data) * fraction)
    bad = tmp_path / "run_0003.mcap"
    bad.write_bytes(data[:cut])
    want = steps_before_failure(data[:cut])
    try:
        log = log_reader.read_run(bad)
    except log_reader.LogError as exc:
        assert str(exc).startswith(str(bad)) and want == 0
        return
    assert log.damage is not None and "\n" not in log.damage
    assert log.damage.startswith(f"truncated at byte {cut}")
    assert log.n_steps == want and 0 < log.n_steps <= 501
    assert f"recovered {log.n_steps} of 501 steps" in log.damage
    assert log.expected_steps == 501 and log.config == config_for(500)
    assert_bitwise_equal(log.arrays, row, n=log.n_steps)


def test_truncation_anywhere_never_escapes_as_another_exception(written, tmp_path):
    path, row = written
    data = path.read_bytes()
    bad = tmp_path / "run_0003.mcap"
    recovered = []
    for cut in list(range(0, 120, 7)) + list(range(120, len(data), 4999)):
        bad.write_bytes(data[:cut])
        try:
            log = log_reader.read_run(bad)
        except log_reader.LogError as exc:
            assert str(exc).startswith(str(bad))
            continue
        assert log.damage and log.n_steps == steps_before_failure(data[:cut])
        recovered.append(log.n_steps)
    assert recovered == sorted(recovered) and 0 < recovered[0] < recovered[-1] == 501


def chunk_step_counts(path) -> list[tuple[int, int]]:
    """Oracle: (chunk start offset, number of /aoa/step messages) per chunk, via mcap."""
    with open(path, "rb") as f:
        reader = SeekingReader(f)
        summary = reader.get_summary()
        step_ids = {i for i, ch in summary.channels.items() if ch.topic == "/aoa/step"}
        out = []
        for index in summary.chunk_indexes:
            f.seek(index.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(f))
            records = breakup_chunk(chunk, validate_crc=True)
            out.append((index.chunk_start_offset,
                        sum(getattr(r, "channel_id", None) in step_ids for r in records
                            if type(r).__name__ == "Message")))
    return out


def test_corrupt_chunk_is_skipped_and_reported(written, tmp_path):
    path, row = written
    chunks = chunk_step_counts(path)
    data = bytearray(path.read_bytes())
    third = chunks[2][0]
    data[third + 200] ^= 0x10                   # inside the third chunk's compressed data
    bad = tmp_path / "run_0003.mcap"
    bad.write_bytes(bytes(data))
    log = log_reader.read_run(bad)
    assert f"corrupt chunk at byte {third}" in log.damage
    assert "data section CRC mismatch" in log.damage
    assert log.n_steps == chunks[0][1] + chunks[1][1]
    assert_bitwise_equal(log.arrays, row, n=log.n_steps)


def test_every_flipped_bit_is_detected_and_recovered_steps_are_exact(written, tmp_path):
    path, row = written
    data = path.read_bytes()
    rng = np.random.default_rng(2024)
    bad = tmp_path / "run_0003.mcap"
    # The first 600 bytes (magic, header, metadata, schemas) densely, the rest at random.
    positions = list(range(0, 600, 13)) + sorted(rng.integers(600, len(data), 60).tolist())
    outcomes = set()
    for pos in positions:
        flipped = bytearray(data)
        flipped[pos] ^= 1 << int(rng.integers(8))
        bad.write_bytes(bytes(flipped))
        try:
            log = log_reader.read_run(bad)
        except log_reader.LogError as exc:
            assert str(exc).startswith(str(bad)) and "\n" not in str(exc)
            outcomes.add("LogError")
            continue
        # CRC-32 catches every single-bit error: nothing passes as intact.
        assert log.damage is not None and "\n" not in log.damage, pos
        assert_bitwise_equal(log.arrays, row, n=log.n_steps)
        outcomes.add("damaged")
    assert outcomes == {"LogError", "damaged"}


def test_empty_file(tmp_path):
    bad = tmp_path / "run_0000.mcap"
    bad.write_bytes(b"")
    with pytest.raises(log_reader.LogError, match=r"empty file") as info:
        log_reader.read_run(bad)
    assert str(info.value).startswith(str(bad))


def test_non_mcap_file(tmp_path):
    bad = tmp_path / "run_0000.mcap"
    bad.write_text('{"format": "aoa_ipp.run/1"}\n')
    with pytest.raises(log_reader.LogError, match=r"not an MCAP file") as info:
        log_reader.read_run(bad)
    assert str(info.value).startswith(str(bad))


def test_missing_file_is_a_log_error(tmp_path):
    with pytest.raises(log_reader.LogError, match="cannot read"):
        log_reader.read_run(tmp_path / "run_0000.mcap")


def plain_mcap(path, metadata: bool, step_channel: bool):
    """An MCAP file written with mcap's own Writer, lacking what the flags say."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        if metadata:
            w.add_metadata("aoa_ipp.run", {"config": "{}", "seed": "0", "run_index": "0",
                                           "model": "{}"})
        sid = w.register_schema("aoa_ipp.Step", "protobuf", b"")
        topic = "/aoa/step" if step_channel else "/other"
        cid = w.register_channel(topic, "protobuf", sid)
        w.add_message(cid, log_time=0, publish_time=0, data=b"")
        w.finish()


def test_mcap_without_run_metadata(tmp_path):
    bad = tmp_path / "run_0000.mcap"
    plain_mcap(bad, metadata=False, step_channel=True)
    with pytest.raises(log_reader.LogError, match=r"no aoa_ipp\.run metadata") as info:
        log_reader.read_run(bad)
    assert str(info.value).startswith(str(bad))


def test_mcap_without_step_topic(tmp_path):
    bad = tmp_path / "run_0000.mcap"
    plain_mcap(bad, metadata=True, step_channel=False)
    with pytest.raises(log_reader.LogError, match=r"no /aoa/step channel") as info:
        log_reader.read_run(bad)
    assert str(info.value).startswith(str(bad))


def test_intact_but_short_ok_run_is_flagged(tmp_path):
    row = synthetic_row(K=10)
    path = write(tmp_path / "run_0000.mcap", row, config=config_for(K=20))
    log = log_reader.read_run(path)
    assert log.n_steps == 11 and log.expected_steps == 21
    assert log.damage == "intact file holds 11 steps, the config expects 21"
    failed = log_reader.read_run(write(tmp_path / "run_0001.mcap", row, config=config_for(K=20),
                                 status="failed", error="boom", failed_step=10))
    assert failed.damage is None and failed.status == "failed"


# ------------------------------------------------------------------ files and atomicity


def test_iter_run_files_lists_runs_in_order_and_never_parts(tmp_path):
    for name in ("run_0010.mcap", "run_0002.mcap", "run_0000.mcap", "run_0001.mcap.part",
                 "run_0003.mcap.part", "other.mcap", "run_x.mcap", "run_0004.mcap.bak"):
        (tmp_path / name).write_bytes(b"")
    (tmp_path / "run_0005.mcap").mkdir()
    assert [p.name for p in log_format.iter_run_files(tmp_path)] == [
        "run_0000.mcap", "run_0002.mcap", "run_0010.mcap"]


def test_atomic_write_leaves_no_part_and_a_failed_write_keeps_the_old_file(tmp_path,
                                                                           monkeypatch):
    row = synthetic_row(K=30)
    path = write(tmp_path / "run_0000.mcap", row)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run_0000.mcap"]
    before = path.read_bytes()

    def disk_failure(fd):
        raise OSError(5, "Input/output error")

    # A fault injected below the code under test: the disk fails at fsync.
    monkeypatch.setattr(os, "fsync", disk_failure)
    with pytest.raises(OSError):
        write(path, synthetic_row(K=30, seed=9))
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run_0000.mcap"]
    assert path.read_bytes() == before


def test_a_crashed_write_looks_like_a_truncated_part(written, tmp_path):
    """What a killed writer leaves: a .part that iter_run_files skips and read_run flags."""
    path, row = written
    part = tmp_path / "run_0003.mcap.part"
    part.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    assert list(log_format.iter_run_files(tmp_path)) == []
    log = log_reader.read_run(part)
    assert "truncated" in log.damage and 0 < log.n_steps < 501


def test_write_run_requires_the_mcap_suffix(tmp_path):
    with pytest.raises(ValueError, match=r"\.mcap"):
        write(tmp_path / "run_0000.bin", synthetic_row(K=2))


# ------------------------------------------------------------------------ comparison


def test_step_messages_equal_ignores_timing_only(tmp_path):
    row = synthetic_row(K=40)
    a = write(tmp_path / "a" / "run_0000.mcap", row)
    other = {key: value.copy() for key, value in row.items()}
    other["decision_time_s"] = other["decision_time_s"] * 3.0
    b = write(tmp_path / "b" / "run_0000.mcap", other,
              config={**config_for(40), "runner": {"workers": 2}})
    assert log_reader.step_messages_equal(a, b)
    assert not log_reader.step_messages_equal(a, b, ignore=())
    assert log_reader.step_differences(a, b, ignore=()) == ["decision_time_s"]
    flipped = {key: value.copy() for key, value in row.items()}
    flipped["omega"][17] = np.nextafter(flipped["omega"][17], 1.0)
    c = write(tmp_path / "c" / "run_0000.mcap", flipped)
    assert log_reader.step_differences(log_reader.read_run(a), c) == ["omega"]
    assert "decision_time_s" not in log_reader.step_arrays(a)
    signed = {key: value.copy() for key, value in row.items()}
    signed["omega"][2] = -0.0                 # equal as numbers, not as bits
    assert not log_reader.step_messages_equal(a, write(tmp_path / "d" / "run_0000.mcap", signed))
