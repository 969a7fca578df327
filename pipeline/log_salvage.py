"""Salvage of damaged run logs: one tolerant pass over an MCAP file's records.

:func:`scan_file` reads the records itself (record bodies are parsed with
``mcap.records``), checks every chunk's CRC, the data-section CRC and the summary CRC, and
keeps the schemas, channels and message payloads of every intact chunk, so a truncated or
corrupted file still yields what it holds, with one line per problem. It never raises for
bad bytes; :mod:`pipeline.log_reader` turns the payloads into a run's arrays.
"""
from __future__ import annotations

import io
import struct
import zlib
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Metadata, Schema, Statistics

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


def _scan_chunk(data: bytes, scan: RecordScan) -> None:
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


def scan_file(data: bytes) -> RecordScan:
    """One pass over the records of an MCAP file held in memory.

    Never raises for bad bytes: each problem is recorded, a bad chunk is skipped (its
    record length is outside the chunk, so the framing survives), and a record that runs
    past the end or cannot be parsed ends the scan.
    """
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
                    _scan_chunk(_decompress(_parse(Chunk, body)), scan)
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

