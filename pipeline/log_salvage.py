"""Salvage of damaged run logs: one tolerant pass over an MCAP file's records.

:func:`scan_file` reads the records itself (record bodies are parsed with
``mcap.records``), checks every chunk's CRC, the data-section CRC and the summary CRC, and
keeps the schemas, channels and message payloads of every intact chunk, so a truncated or
corrupted file still yields what it holds, with one line per problem. It never raises for
bad bytes; :mod:`pipeline.log_reader` turns the payloads into a run's arrays.

The records inside a chunk are framed by a compiled pass (:func:`_chunk_table`, numba)
that finds every record's opcode and extent and stops where the Python scan
(:func:`_scan_chunk_python`, the fallback without numba and the oracle in the tests) would
raise; schemas and channels are then parsed as before, and the message payloads are kept
as (channel id, start, stop) rows of the chunk's bytes, turned into ``(channel id,
memoryview)`` pairs only when :attr:`RecordScan.payloads` is asked for.
:meth:`RecordScan.channel_payloads` gives one channel's messages without that.
"""
from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Metadata, Schema, Statistics

from aoa_ipp._numba import HAVE_NUMBA, njit
from pipeline.log_format import MAGIC, METADATA_NAME

try:
    import zstandard
except ImportError:  # pragma: no cover - mcap's zstd support needs it; reported per chunk
    zstandard = None
try:
    import lz4.frame as lz4_frame
except ImportError:  # pragma: no cover
    lz4_frame = None

_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 2, 3, 4, 5, 6
_OP_STATISTICS, _OP_METADATA, _OP_DATA_END = 0x0B, 0x0C, 0x0F
_U8_Q = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<BQHIQ")  # opcode, length, channel id, sequence, log_time
_MSG_HEAD_LEN = 9 + 2 + 4 + 8 + 8


def _parse(cls, body: bytes | memoryview, *args):
    return cls.read(ReadDataStream(io.BytesIO(body)), *args)


class RecordScan:
    """Everything one pass over the file's records found: schemas and channels by id, the
    first ``aoa_ipp.run`` metadata record, (channel id, message bytes) of every intact
    chunk in file order, the problems met (one line each), the summary statistics, and
    whether the file ended with a footer and its closing magic (``complete``)."""

    def __init__(self):
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, str] | None = None
        self._payloads: list[tuple[int, Any]] = []
        # chunks framed by the compiled pass, not yet in _payloads: (chunk bytes, the same
        # as uint8, (M, 3) int64 rows of channel id, start, stop of each message)
        self._tables: list[tuple[bytes, np.ndarray, np.ndarray]] = []
        self.problems: list[str] = []
        self.complete = False
        self.statistics: Statistics | None = None

    @property
    def payloads(self) -> list[tuple[int, Any]]:
        """(channel id, message bytes) of every message, in file order."""
        if self._tables:
            for data, _, table in self._tables:
                view = memoryview(data)
                self._payloads.extend((int(cid), view[start:stop])
                                      for cid, start, stop in table.tolist())
            self._tables = []
        return self._payloads

    def channel_payloads(self, channel_id: int) -> "ChannelPayloads":
        """The messages of one channel in file order (``[p for cid, p in payloads if cid ==
        channel_id]`` as a sequence), which can also be had as one concatenated buffer."""
        return ChannelPayloads(self, channel_id)

    def problem(self, text: str) -> None:
        if text not in self.problems:
            self.problems.append(text)


class ChannelPayloads(Sequence):
    """The payloads of one channel of a :class:`RecordScan`, in file order.

    As a sequence it is ``[p for cid, p in scan.payloads if cid == channel_id]``;
    :meth:`concatenated` is ``pipeline.log_wire.concatenate`` of that list, built without
    a Python object per message when every message came from the compiled pass.
    """

    def __init__(self, scan: RecordScan, channel_id: int):
        self._scan, self._channel = scan, channel_id
        self._list: list | None = None
        self._rows = None if scan._payloads else [
            (buf, table[table[:, 0] == channel_id]) for _, buf, table in scan._tables]

    def _materialized(self) -> list:
        if self._list is None:
            self._list = [p for cid, p in self._scan.payloads if cid == self._channel]
        return self._list

    def __len__(self) -> int:
        if self._list is None and self._rows is not None:
            return sum(len(rows) for _, rows in self._rows)
        return len(self._materialized())

    def __getitem__(self, index):
        return self._materialized()[index]

    def __iter__(self):
        return iter(self._materialized())

    def concatenated(self) -> tuple[np.ndarray, np.ndarray]:
        """The payloads as one uint8 buffer and the (M + 1,) offsets of message i's bytes
        ``buf[starts[i]:starts[i + 1]]``."""
        if self._rows is None:
            payloads = self._materialized()
            starts = np.zeros(len(payloads) + 1, dtype=np.int64)
            np.cumsum([len(p) for p in payloads], out=starts[1:])
            return np.frombuffer(b"".join(payloads), dtype=np.uint8), starts
        lengths = [rows[:, 2] - rows[:, 1] for _, rows in self._rows]
        starts = np.zeros(sum(len(x) for x in lengths) + 1, dtype=np.int64)
        if len(starts) > 1:
            np.cumsum(np.concatenate(lengths), out=starts[1:])
        buf = np.empty(int(starts[-1]), dtype=np.uint8)
        at = 0
        for data, rows in self._rows:
            _gather(data, rows, buf, starts[at:at + len(rows)])
            at += len(rows)
        return buf, starts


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


#: What :func:`_chunk_table` found wrong, as the Python scan says it (status 1, 2, 3).
_CHUNK_ERRORS = (None, "record header runs past the chunk", "record runs past the chunk",
                 "short message record")


@njit
def _chunk_table(buf):
    """Frame the records of one decompressed chunk (uint8): ``(status, rows)``.

    rows (R, 3) int64, one per message, schema and channel record up to the first
    framing problem, in order: a message's channel id, its payload's start and stop; a
    schema's or channel's -opcode (-3, -4), its body's start and stop. status 0 when the
    records run to the chunk's end, else the index in :data:`_CHUNK_ERRORS` of what
    :func:`_scan_chunk_python` raises at the record where the rows stop.
    """
    end = buf.shape[0]
    rows = np.empty((end // 9 + 1, 3), dtype=np.int64)
    n = 0
    pos = 0
    while pos < end:
        if end - pos < 9:
            return 1, rows[:n]
        opcode = buf[pos]
        length = np.uint64(0)
        for i in range(8):
            length |= np.uint64(buf[pos + 1 + i]) << np.uint64(8 * i)
        if length > np.uint64(end - pos - 9):
            return 2, rows[:n]
        stop = pos + 9 + np.int64(length)
        if opcode == 5:
            if length < np.uint64(_MSG_HEAD_LEN - 9):
                return 3, rows[:n]
            rows[n, 0] = np.int64(buf[pos + 9]) | (np.int64(buf[pos + 10]) << 8)
            rows[n, 1] = pos + _MSG_HEAD_LEN
            rows[n, 2] = stop
            n += 1
        elif opcode == 3 or opcode == 4:
            rows[n, 0] = -np.int64(opcode)
            rows[n, 1] = pos + 9
            rows[n, 2] = stop
            n += 1
        pos = stop
    return 0, rows[:n]


@njit
def _gather(data, rows, out, starts):
    """Copy ``data[start:stop]`` of each row into ``out`` at ``starts[i]``."""
    for i in range(rows.shape[0]):
        out[starts[i]:starts[i] + rows[i, 2] - rows[i, 1]] = data[rows[i, 1]:rows[i, 2]]


def _scan_chunk(data: bytes, scan: RecordScan) -> None:
    """Records of one decompressed, CRC-checked chunk: schemas, channels, messages, by
    :func:`_chunk_table`'s framing (what :func:`_scan_chunk_python` finds)."""
    buf = np.frombuffer(data, dtype=np.uint8)
    status, rows = _chunk_table(buf)
    schemas, channels = {}, {}
    view = memoryview(data)
    for marker, start, stop in rows[rows[:, 0] < 0].tolist():
        if marker == -_OP_SCHEMA:
            schema = _parse(Schema, view[start:stop])
            schemas[schema.id] = schema
        else:
            channel = _parse(Channel, view[start:stop])
            channels[channel.id] = channel
    if status:
        raise ValueError(_CHUNK_ERRORS[status])
    # Commit only a chunk that parsed to the end.
    scan.schemas.update(schemas)
    scan.channels.update(channels)
    messages = rows[rows[:, 0] >= 0]
    if len(messages):
        if scan._payloads:
            scan.payloads.extend((int(cid), view[start:stop]) for cid, start, stop in messages.tolist())
        else:
            scan._tables.append((data, buf, messages))


def _scan_chunk_python(data: bytes, scan: RecordScan) -> None:
    """Records of one decompressed, CRC-checked chunk: schemas, channels, messages (the
    scan in Python; the oracle of :func:`_scan_chunk`)."""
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


def scan_file(data: bytes, compiled: bool = HAVE_NUMBA) -> RecordScan:
    """One pass over the records of an MCAP file held in memory.

    Never raises for bad bytes: each problem is recorded, a bad chunk is skipped (its
    record length is outside the chunk, so the framing survives), and a record that runs
    past the end or cannot be parsed ends the scan. ``compiled=False`` scans the chunks'
    records in Python (:func:`_scan_chunk_python`), as without numba; the result is the
    same.
    """
    scan_chunk = _scan_chunk if compiled else _scan_chunk_python
    scan = RecordScan()
    size = len(data)
    view = memoryview(data)
    pos = len(MAGIC)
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
                    scan_chunk(_decompress(_parse(Chunk, body)), scan)
                except Exception as exc:  # noqa: BLE001 - any bad byte in a chunk
                    scan.problem(f"corrupt chunk at byte {pos} ({describe(exc)})")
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
                if data[stop:] != MAGIC:
                    scan.problem("no closing magic after the footer")
                else:
                    scan.complete = True
                return scan
            elif opcode == 0 or opcode > 0x0F:
                # MCAP allows private records (opcode >= 0x80); none of ours are.
                scan.problem(f"unknown record opcode 0x{opcode:02x} at byte {pos}")
        except Exception as exc:  # noqa: BLE001 - a damaged record of any kind
            scan.problem(f"unreadable {_opname(opcode)} record at byte {pos} "
                         f"({describe(exc)})")
            return scan
        pos = stop


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"opcode 0x{opcode:02x}"


def describe(exc: BaseException) -> str:
    """An exception in one line: its type and the first line of its message."""
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__

