"""pipeline.log_salvage's compiled record scan finds what the Python scan finds, on real
files of a real ``run_batch`` and on damaged ones, damage messages included.

Oracle: ``scan_file(data, compiled=False)``, the scan of the chunks' records in Python
(``_scan_chunk_python``, what every read did before the compiled framing and what runs
without numba), and ``read_run`` on top of it. Damage: the truncations, bit flips and
fixed damages of tests/reliability/test_damaged_logs.py, every truncation and flipped
bit of a window around each chunk header, and chunks rewritten uncompressed without a CRC
whose inner records are broken as no CRC-checked chunk could be (a record header or a
record past the chunk's end, a short message, an unparsable schema or channel, a length
beyond 2^63).
"""
from __future__ import annotations

import functools
import struct

import numpy as np
import pytest

from pipeline import log_reader, log_wire
from pipeline.log_format import MAGIC, STEP_TOPIC, run_file_name
from pipeline.log_salvage import HAVE_NUMBA, scan_file
from tests.reliability.test_damaged_logs import CASES, make_damage

pytestmark = pytest.mark.skipif(not HAVE_NUMBA, reason="needs numba")

RUNS = 2


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """Two runs of a 150 s LSLA cell (files of several chunks) by pipeline.execution.run_batch
    (the cell's config has the minimum number of runs; two of them are computed)."""
    from pipeline.execution import run_batch
    from pipeline.schema import MIN_RUNS, resolve

    out = tmp_path_factory.mktemp("cell")
    config = resolve({"scenario": {"duration": 150.0, "window_s": 50.0},
                      "planner": {"name": "lsla", "l": 1, "m": 3}, "estimator": {},
                      "runs": max(RUNS, MIN_RUNS), "seed": 7, "out": str(out),
                      "runner": {"workers": 1, "progress": "none"}})
    statuses = run_batch(config, str(out), list(range(RUNS)))
    assert [st["status"] for _, st in statuses] == ["ok"] * RUNS
    return out


def assert_same_scan(data: bytes) -> None:
    """The compiled scan of ``data`` equals the Python scan in every field, and so do one
    channel's payloads as a sequence and concatenated."""
    got, want = scan_file(data), scan_file(data, compiled=False)
    # channel_payloads before .payloads: the path that never builds the pairs
    for cid in sorted(set(want.channels) | {cid for cid, _ in want.payloads}):
        selected = [p for c, p in want.payloads if c == cid]
        fast = got.channel_payloads(cid)
        assert len(fast) == len(selected)
        buf, starts = fast.concatenated()
        wbuf, wstarts = log_wire.concatenate(selected)
        assert starts.dtype == wstarts.dtype and starts.tolist() == wstarts.tolist()
        assert buf.dtype == wbuf.dtype and buf.tobytes() == wbuf.tobytes()
        assert [bytes(p) for p in fast] == [bytes(p) for p in selected]
    assert got.problems == want.problems
    assert got.complete == want.complete
    assert got.metadata == want.metadata
    assert got.schemas == want.schemas and list(got.schemas) == list(want.schemas)
    assert got.channels == want.channels and list(got.channels) == list(want.channels)
    assert got.statistics == want.statistics
    assert [(cid, bytes(p)) for cid, p in got.payloads] == [
        (cid, bytes(p)) for cid, p in want.payloads]
    assert all(isinstance(p, memoryview) for _, p in got.payloads)


def read_both(path, monkeypatch):
    """read_run of ``path`` with the compiled scan and with the Python scan: (result or
    the LogError's text) each."""
    def read():
        try:
            return log_reader.read_run(path)
        except log_reader.LogError as exc:
            return str(exc)

    fast = read()
    with monkeypatch.context() as m:
        m.setattr(log_reader, "scan_file", functools.partial(scan_file, compiled=False))
        slow = read()
    return fast, slow


def assert_same_read(path, monkeypatch) -> None:
    fast, slow = read_both(path, monkeypatch)
    if isinstance(slow, str):
        assert fast == slow
        return
    assert not isinstance(fast, str), fast
    assert (fast.damage, fast.n_steps, fast.status, fast.metadata) == (
        slow.damage, slow.n_steps, slow.status, slow.metadata)
    assert list(fast.arrays) == list(slow.arrays)
    for key, value in slow.arrays.items():
        assert (fast.arrays[key].dtype, fast.arrays[key].shape) == (value.dtype, value.shape)
        assert fast.arrays[key].tobytes() == value.tobytes(), key


def records(data: bytes):
    """(opcode, start, stop) of the top-level records of an intact MCAP file."""
    pos, out = len(MAGIC), []
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        out.append((opcode, pos, pos + 9 + length))
        if opcode == 0x02:
            break
        pos += 9 + length
    return out


def chunk_parts(data: bytes, start: int, stop: int):
    """The header fields and the decompressed records of the chunk record at ``start``."""
    from mcap.records import Chunk

    from pipeline.log_salvage import _decompress, _parse

    chunk = _parse(Chunk, memoryview(data)[start + 9:stop])
    return chunk, _decompress(chunk)


def with_chunk(data: bytes, start: int, stop: int, inner: bytes) -> bytes:
    """``data`` with the chunk record at ``start`` replaced by an uncompressed one holding
    ``inner`` (uncompressed CRC 0: not checked), the rest of the file unchanged."""
    chunk, _ = chunk_parts(data, start, stop)
    body = (struct.pack("<QQQI", chunk.message_start_time, chunk.message_end_time,
                        len(inner), 0) + struct.pack("<I", 0) + struct.pack("<Q", len(inner))
            + inner)
    return data[:start] + struct.pack("<BQ", 0x06, len(body)) + body + data[stop:]


def inner_records(inner: bytes):
    pos, out = 0, []
    while pos < len(inner):
        opcode, length = struct.unpack_from("<BQ", inner, pos)
        out.append((opcode, pos, pos + 9 + length))
        pos += 9 + length
    return out


# ------------------------------------------------------------------ intact files


def test_files_of_a_real_batch_scan_and_read_as_with_the_python_scan(cell, monkeypatch):
    for r in range(RUNS):
        path = cell / run_file_name(r)
        data = path.read_bytes()
        assert sum(op == 0x06 for op, _, _ in records(data)) >= 3  # several chunks
        assert_same_scan(data)
        assert_same_read(path, monkeypatch)
        log = log_reader.read_run(path)
        assert log.damage is None and log.n_steps == 151


def test_payloads_asked_for_after_a_chunk_keep_the_file_order(cell):
    """Pairs built from the compiled rows first, then more appended (an unchunked message
    after a chunk, as scan_file appends it): the order of the Python scan."""
    data = (cell / run_file_name(0)).read_bytes()
    scan = scan_file(data)
    n = len(scan.payloads)
    scan.payloads.append((99, memoryview(b"x")))
    assert len(scan.payloads) == n + 1 and scan.payloads[-1][0] == 99
    step = next(cid for cid, ch in scan.channels.items() if ch.topic == STEP_TOPIC)
    assert len(scan.channel_payloads(step)) == 151


# ------------------------------------------------------------------ damaged files


@pytest.mark.parametrize("name, spec, victim", CASES, ids=[c[0] for c in CASES])
def test_damaged_files_scan_and_read_as_with_the_python_scan(cell, tmp_path, monkeypatch,
                                                              name, spec, victim):
    data = (cell / run_file_name(victim % RUNS)).read_bytes()
    damaged = make_damage(spec, len(data))(data)
    if damaged.startswith(MAGIC):
        assert_same_scan(damaged)
    path = tmp_path / run_file_name(victim % RUNS)
    path.write_bytes(damaged)
    assert_same_read(path, monkeypatch)


def test_every_cut_and_flip_around_the_chunk_headers(cell):
    data = (cell / run_file_name(1)).read_bytes()
    chunks = [(start, stop) for op, start, stop in records(data) if op == 0x06]
    seen = set()
    for start, stop in chunks[:3]:
        for pos in range(start - 2, start + 48):
            assert_same_scan(data[:pos])
            b = bytearray(data)
            b[pos] ^= 1 << (pos % 8)
            assert_same_scan(bytes(b))
        assert_same_scan(data[:stop])
        assert_same_scan(data[:stop - 1])
        seen.add(start)
    assert len(seen) == 3


def test_broken_records_inside_a_chunk_give_the_python_scan_s_damage(cell, tmp_path,
                                                                   monkeypatch):
    data = (cell / run_file_name(0)).read_bytes()
    chunks = [(start, stop) for op, start, stop in records(data) if op == 0x06]
    start, stop = chunks[0]
    _, inner = chunk_parts(data, start, stop)
    inside = inner_records(inner)
    kinds = {op for op, _, _ in inside}
    assert {0x03, 0x04, 0x05} <= kinds  # schemas, channels and messages in the chunk
    first_message = next(s for op, s, _ in inside if op == 0x05)
    first_schema = next(s for op, s, _ in inside if op == 0x03)
    first_channel = next(s for op, s, _ in inside if op == 0x04)
    last = inside[-1][1]

    def set_length(buf: bytes, at: int, length: int) -> bytes:
        return buf[:at + 1] + struct.pack("<Q", length) + buf[at + 9:]

    variants = {
        "intact, uncompressed": inner,
        "header runs past": inner + b"\x05\x01\x00",
        "record runs past": inner[:-1],
        "length beyond 2^63": set_length(inner, last, 2**63 + 5),
        "length 2^64 - 1": set_length(inner, first_message, 2**64 - 1),
        "short message": set_length(inner, first_message, 21)[:first_message + 30],
        "short message, then more": (inner[:first_message] + b"\x05" + struct.pack("<Q", 3)
                                     + b"abc" + inner[first_message:]),
        "empty message payload": (inner[:first_message] + b"\x05" + struct.pack("<Q", 22)
                                  + bytes(22) + inner[first_message:]),
        "unparsable schema": set_length(inner, first_schema, 3)[:first_schema + 12]
                             + inner[first_schema + 12:],
        "unparsable channel": (inner[:first_channel] + b"\x04" + struct.pack("<Q", 1)
                               + b"\x00" + inner[first_channel:]),
        "schema then a framing error": inner[:first_message] + b"\x05\x00",
        "unknown opcodes inside": b"\x77" + struct.pack("<Q", 4) + b"abcd" + inner,
        "empty chunk": b"",
    }
    messages = {}
    for name, body in variants.items():
        damaged = with_chunk(data, start, stop, body)
        assert_same_scan(damaged)
        path = tmp_path / f"{len(messages)}" / run_file_name(0)
        path.parent.mkdir()
        path.write_bytes(damaged)
        assert_same_read(path, monkeypatch)
        messages[name] = scan_file(damaged).problems
    at = f"corrupt chunk at byte {start}"
    assert f"{at} (ValueError: record header runs past the chunk)" in messages["header runs past"]
    assert f"{at} (ValueError: record runs past the chunk)" in messages["record runs past"]
    assert f"{at} (ValueError: record runs past the chunk)" in messages["length beyond 2^63"]
    assert f"{at} (ValueError: short message record)" in messages["short message, then more"]
    assert any(p.startswith(at) for p in messages["unparsable schema"])
    assert not any(p.startswith("corrupt chunk") for p in messages["intact, uncompressed"])
