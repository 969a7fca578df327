"""Writing run logs (format in :mod:`pipeline.log_format`): one MCAP file per run, atomically.

Messages are protobuf (the schema is a serialized ``FileDescriptorSet``, as
``mcap-protobuf-support`` writes it), chunks are zstd-compressed with CRCs, ``log_time =
publish_time = round(t * 1e9)`` ns, and the metadata record comes before every chunk so a
truncated file keeps it.

A file is, byte for byte, what mcap 1.x's chunked ``Writer`` (zstd, CRCs, every index,
statistics, summary offsets) writes when the run's protobuf messages are added one by one,
step by step — but it is built in bulk: each topic's messages are encoded for all steps at
once with numpy from the message type's descriptor (:func:`_encode_sized`), and the Message
records, chunk boundaries, message indexes and summary follow from the messages' sizes
(:func:`_mcap_bytes`; the other records are written by ``mcap.records``' own classes).
``tests/test_log_writer_bytes.py`` keeps the message-by-message writer (protobuf message
objects, ``Writer.add_message``) this one is checked against.
"""
from __future__ import annotations

import functools
import json
import math
import struct
import zlib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from google.protobuf.descriptor import FieldDescriptor
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, McapRecord,
                          Metadata, MetadataIndex, Schema, Statistics, SummaryOffset)
from mcap.well_known import MessageEncoding, SchemaEncoding

from aoa_ipp.trajectory import STEP_FIELDS, StepField, dimension_sizes
from pipeline.atomic import atomic_write
from pipeline.log_format import (BEACONS_TOPIC, CHUNK_SIZE, ESTIMATE_POSE_TOPIC, FORMAT,
                                 FRAME_ID, MAGIC, METADATA_NAME, MODEL_KEYS, STEP_TOPIC,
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
    """(z, w) of the unit quaternion of a rotation by ``yaw`` about z (NaN for a non-finite
    yaw, which a log may hold: no warning)."""
    with np.errstate(invalid="ignore"):
        return np.sin(0.5 * yaw), np.cos(0.5 * yaw)



# --------------------------------------------------------------- protobuf, in bulk
# The messages of every step are built at once as a list of blocks ``(data, mask)``: ``data``
# uint8 bytes, (w,) when every message holds the same bytes or (*lead, w) (the lead axes are
# the steps, and for a repeated message field also its items); ``mask`` which of them are
# written, None for all, else a bool array broadcasting to (*lead, w) ((*lead, 1) when a
# block is written whole or not at all). One step's message is the written bytes of its
# blocks in order, so a field left out of a step is a block masked off there.

_FD = FieldDescriptor
#: Wire types (protobuf encoding spec): varint, 64-bit, length-delimited.
_VARINT, _I64, _LEN = 0, 1, 2
#: numpy dtype holding each integer protobuf type's range, by the field's C++ type.
_INT_RANGES = {_FD.CPPTYPE_INT32: np.int32, _FD.CPPTYPE_INT64: np.int64,
               _FD.CPPTYPE_UINT32: np.uint32, _FD.CPPTYPE_UINT64: np.uint64}


def _varint_bytes(value: int) -> bytes:
    out = bytearray()
    while value > 0x7F:
        out.append(value & 0x7F | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _const(data: bytes) -> tuple[np.ndarray, None]:
    return np.frombuffer(data, np.uint8), None


def _tag(field, wire: int) -> tuple[np.ndarray, None]:
    return _const(_varint_bytes(field.number << 3 | wire))


def _varints(values) -> tuple:
    """The varints of the uint64 ``values`` (*lead), one block (w the longest)."""
    v = np.asarray(values, dtype=np.uint64)
    if v.size == 0 or v.min() == v.max():
        return _const(_varint_bytes(int(v.flat[0]) if v.size else 0))
    top = int(v.max())
    width = 1
    while width < 10 and top >> (7 * width):
        width += 1
    shifts = np.arange(0, 7 * width, 7, dtype=np.uint64)
    data = ((v[..., None] >> shifts) & np.uint64(0x7F)).astype(np.uint8)
    nbytes = np.ones(v.shape, np.int64)
    for i in range(1, width):
        nbytes += v >= np.uint64(1 << (7 * i))
    pos = np.arange(width)
    data |= (pos < (nbytes - 1)[..., None]).astype(np.uint8) << 7  # continuation bits
    return data, (None if nbytes.min() == width else pos < nbytes[..., None])


def _length(blocks: list):
    """Bytes written per message of ``blocks``: an int, or (*lead) where they differ."""
    total = 0
    for data, mask in blocks:
        width = data.shape[-1]
        if mask is None:
            total = total + width
        elif mask.shape[-1] == 1:
            total = total + mask[..., 0] * width
        else:
            total = total + mask.sum(axis=-1)
    return total


def _masked(block, present: np.ndarray) -> tuple:
    """``block`` written only where ``present`` (*lead, 1)."""
    data, mask = block
    return data, present if mask is None else mask & present


def _assemble(blocks: list, lead: tuple) -> tuple[np.ndarray, np.ndarray | None]:
    """``blocks`` side by side: data (*lead, W) and mask (*lead, W) or None."""
    width = sum(data.shape[-1] for data, _ in blocks)
    data = np.empty((*lead, width), np.uint8)
    mask = (None if all(m is None for _, m in blocks)
            else np.empty((*lead, width), np.bool_))
    at = 0
    for d, m in blocks:
        w = d.shape[-1]
        data[..., at:at + w] = d
        if mask is not None:
            mask[..., at:at + w] = True if m is None else m
        at += w
    return data, mask


def _scalar_bytes(field, values: np.ndarray) -> tuple[tuple, np.ndarray]:
    """``values`` (*lead) encoded as ``field``'s scalar type, without tag (one block), and
    where they are non-zero (every bit, so -0.0 is non-zero)."""
    t = field.type
    if t == _FD.TYPE_DOUBLE:
        x = np.ascontiguousarray(values, dtype="<f8")
        return (x.view(np.uint8).reshape(*x.shape, 8), None), x.view("<u8") != 0
    x = np.asarray(values)
    if t == _FD.TYPE_BOOL:
        u = (x != 0).astype(np.uint64)
    elif t == _FD.TYPE_SINT64:
        s = x.astype(np.int64)
        u = ((s << 1) ^ (s >> 63)).view(np.uint64)  # zigzag
    elif t in (_FD.TYPE_INT32, _FD.TYPE_INT64, _FD.TYPE_UINT32, _FD.TYPE_UINT64):
        # a negative int32 is sign-extended to 64 bits (ten bytes), as protobuf does
        u = x if x.dtype == np.uint64 else x.astype(np.int64).view(np.uint64)
    else:
        raise NotImplementedError(f"{field.full_name}: protobuf type {t} is not encoded")
    return _varints(u), u != 0


def _first_leaf(values: Mapping):
    for v in values.values():
        found = _first_leaf(v) if isinstance(v, Mapping) else v
        if isinstance(found, np.ndarray):
            return found
    return None


def _field_blocks(field, value, lead: tuple) -> list:
    """Blocks of one field of every message: ``value`` is a (*lead) array (or a constant)
    for a scalar, (*lead, m) for a packed repeated scalar, a str for a string, a mapping of
    such for a message and a mapping of (*lead, m) arrays for a repeated message."""
    if field.type == _FD.TYPE_MESSAGE:
        if not field.is_repeated:  # always set, so always written (possibly empty)
            sub, length = _encode_sized(field.message_type, value, lead)
            return [_tag(field, _LEN), _varints(length), *sub]
        m = _first_leaf(value).shape[len(lead)]
        if m == 0:
            return []
        inner = (*lead, m)
        sub, length = _encode_sized(field.message_type, value, inner)
        data, mask = _assemble([_tag(field, _LEN), _varints(length), *sub], inner)
        return [(data.reshape(*lead, -1), None if mask is None else mask.reshape(*lead, -1))]
    if field.has_presence:
        raise NotImplementedError(f"{field.full_name}: explicit presence is not encoded")
    if field.type == _FD.TYPE_STRING:
        raw = value.encode()
        tag = _varint_bytes(field.number << 3 | _LEN)
        return [_const(tag + _varint_bytes(len(raw)) + raw)] if raw else []
    if field.is_repeated:
        if not field.is_packed:
            raise NotImplementedError(f"{field.full_name}: unpacked repeated is not encoded")
        x = np.asarray(value)
        if x.shape[-1] == 0:  # an empty repeated field is left out
            return []
        (data, mask), _ = _scalar_bytes(field, x)
        data = np.broadcast_to(data, (*x.shape, data.shape[-1])).reshape(*lead, -1)
        payload = (data, None if mask is None else mask.reshape(*lead, -1))
        return [_tag(field, _LEN), _varints(_length([payload])), payload]
    value, present = _scalar_bytes(field, np.broadcast_to(value, lead))
    wire = _I64 if field.type == _FD.TYPE_DOUBLE else _VARINT
    present = present[..., None]  # proto3: a zero scalar is left out
    return [_masked(_tag(field, wire), present), _masked(value, present)]


def _encode_sized(descriptor, values: Mapping, lead: tuple) -> tuple[list, Any]:
    """Blocks of the messages of type ``descriptor`` with the fields ``values`` (name ->
    value as :func:`_field_blocks` takes it; a field not named is not set), in field-number
    order as protobuf serializes them, and the messages' lengths (as :func:`_length`)."""
    fields = descriptor.fields_by_name
    unknown = set(values) - set(fields)
    if unknown:
        raise ValueError(f"{descriptor.full_name} has no fields {sorted(unknown)}")
    blocks: list = []
    length = 0
    for field in sorted((fields[name] for name in values), key=lambda f: f.number):
        these = _field_blocks(field, values[field.name], lead)
        blocks += these
        length = length + _length(these)
    return blocks, length


def _first_unencodable_step(descriptor, values: Mapping, ns: np.ndarray) -> int | None:
    """The first step at which adding the messages one by one fails — a value outside its
    integer field's protobuf type, a field the type lacks, or a log time past uint64 ns —
    or None. (Writing that step's message with the protobuf and struct APIs then raises
    their own error.)"""
    fields = descriptor.fields_by_name
    if set(values) - set(fields):
        return 0
    bad = ns >= 2.0 ** 64
    for name, v in values.items():
        target = _INT_RANGES.get(fields[name].cpp_type)
        if target is None or v.dtype.kind not in "iu":
            continue
        have, want = np.iinfo(v.dtype), np.iinfo(target)
        lo, hi = max(have.min, want.min), min(have.max, want.max)
        if (lo, hi) != (have.min, have.max):
            out = (v < lo) | (v > hi)
            bad |= out.reshape(len(ns), -1).any(axis=1)
    return int(np.argmax(bad)) if bad.any() else None


# --------------------------------------------------------------------- MCAP, in bulk

#: A Message record's opcode, record length, channel id, sequence, log time and publish
#: time (MCAP spec; little-endian, packed), followed by the message data.
_MESSAGE_HEAD = np.dtype([("opcode", "u1"), ("length", "<u8"), ("channel", "<u2"),
                          ("sequence", "<u4"), ("log_time", "<u8"), ("publish_time", "<u8")])
_MESSAGE_RECORD = struct.Struct("<BQHIQQ")
#: A MessageIndex record's opcode, record length, channel id and byte length of its
#: (log time, offset) uint64 pairs (MCAP spec).
_MESSAGE_INDEX = struct.Struct("<BQHI")


def _record(record: McapRecord) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def _message_records(messages: list, ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Message records of ``messages`` — per channel, ids 1, 2, ..., ``(blocks, length,
    present)`` as :func:`_encode_sized` gives them and ``present`` (n,) bool, or None for
    every step — at times ``ns`` (n,), sequence =
    step. Returns the records' bytes in the order step by step, channel by channel (m
    bytes), and each record's size (n, channels), 0 where a step has none."""
    n = len(ns)
    row, sizes = [], []
    for channel_id, (blocks, length, present) in enumerate(messages, 1):
        head = np.zeros(n, _MESSAGE_HEAD)
        head["opcode"], head["length"], head["channel"] = Opcode.MESSAGE, 22 + length, channel_id
        head["sequence"] = np.arange(n)
        head["log_time"] = head["publish_time"] = ns
        record = [(head.view(np.uint8).reshape(n, _MESSAGE_HEAD.itemsize), None), *blocks]
        size = np.broadcast_to(_MESSAGE_HEAD.itemsize + length, (n,))
        if present is not None:
            record = [_masked(block, present[:, None]) for block in record]
            size = np.where(present, size, 0)
        row += record
        sizes.append(size)
    data, mask = _assemble(row, (n,))
    return data.ravel() if mask is None else data[mask], np.stack(sizes, axis=1)


@functools.lru_cache(maxsize=None)
def _schema_data(message_class) -> bytes:
    from mcap_protobuf.schema import build_file_descriptor_set
    return build_file_descriptor_set(message_class).SerializeToString()


@functools.lru_cache(maxsize=None)
def _channel_records(topics: tuple) -> tuple[bytes, bytes, bytes]:
    """For ``topics`` ((topic, protobuf class), ...), schema i and channel i registered in
    turn: the records they put in the first chunk, and the summary's schema and channel
    groups."""
    schemas = [Schema(id=i, name=cls.DESCRIPTOR.full_name, encoding=SchemaEncoding.Protobuf,
                      data=_schema_data(cls)) for i, (_, cls) in enumerate(topics, 1)]
    channels = [Channel(id=i, topic=topic, message_encoding=MessageEncoding.Protobuf,
                        metadata={}, schema_id=i) for i, (topic, _) in enumerate(topics, 1)]
    return (b"".join(_record(s) + _record(c) for s, c in zip(schemas, channels)),
            b"".join(map(_record, schemas)), b"".join(map(_record, channels)))


def _first_order(ids: np.ndarray) -> list[int]:
    """The distinct values of ``ids`` in order of first appearance."""
    unique, first = np.unique(ids, return_index=True)
    return unique[np.argsort(first)].tolist()


def _mcap_bytes(metadata: dict, topics: tuple, records: np.ndarray, size: np.ndarray,
                channel: np.ndarray, ns: np.ndarray) -> bytes:
    """The file mcap 1.x's ``Writer(chunk_size=CHUNK_SIZE, compression=ZSTD,
    enable_crcs=True, enable_data_crcs=True)`` writes for ``start``, the metadata record,
    a schema and a channel per entry of ``topics`` and ``add_message`` of each Message
    record in ``records`` (their bytes concatenated; ``size``, ``channel``, ``ns`` (m,) per
    record), then ``finish``."""
    out = bytearray(MAGIC)
    out += _record(Header(profile="", library=f"aoa_ipp {FORMAT}"))
    metadata_offset = len(out)
    metadata_record = _record(Metadata(name=METADATA_NAME, metadata=metadata))
    out += metadata_record
    first_records, schema_group, channel_group = _channel_records(topics)

    end = np.cumsum(size)
    start = end - size
    m = len(size)
    bounds = []  # (first, past the last) message of each chunk
    i, head = 0, len(first_records)  # the first chunk opens with the channels
    while i < m:
        # The Writer closes a chunk after the first message that takes its records past
        # CHUNK_SIZE bytes; the last one at finish.
        j = int(np.searchsorted(end, start[i] + CHUNK_SIZE - head, side="right"))
        bounds.append((i, min(max(j, i) + 1, m)))
        i, head = bounds[-1][1], 0
    # Message index entries (log time, offset in the chunk's records) grouped by chunk, and
    # in a chunk by channel in order of the channel's first message there.
    chunk = np.repeat(np.arange(len(bounds)), [j - i for i, j in bounds])
    chunk_start = np.array([start[i] for i, _ in bounds])
    entries = np.empty((m, 2), "<u8")
    entries[:, 0] = ns
    entries[:, 1] = start - chunk_start[chunk]
    entries[:bounds[0][1], 1] += len(first_records)
    keys, first, group = np.unique(chunk.astype(np.int64) << 16 | channel,
                                   return_index=True, return_inverse=True)
    rank = np.empty(len(keys), np.int64)  # of each (chunk, channel) group, in file order
    rank[np.argsort(first)] = np.arange(len(keys))
    by_group = np.argsort(rank[group], kind="stable")
    index_bytes = entries[by_group].tobytes()
    group_at = np.r_[0, np.cumsum(np.bincount(rank[group], minlength=len(keys)))].tolist()
    in_order = keys[np.argsort(first)]
    group_chunk, group_channel = (in_order >> 16).tolist(), (in_order & 0xFFFF).tolist()
    compressor = zstandard.ZstdCompressor(level=3)  # what zstandard.compress uses
    chunk_indexes = []
    g = 0
    for c, (i, j) in enumerate(bounds):
        chunk_data = (first_records if c == 0 else b"") + records[start[i]:end[j - 1]].tobytes()
        compressed = compressor.compress(chunk_data)
        times = ns[i:j]
        record = Chunk(compression="zstd", data=compressed,
                       message_start_time=int(times.min()), message_end_time=int(times.max()),
                       uncompressed_crc=zlib.crc32(chunk_data),
                       uncompressed_size=len(chunk_data))
        offset = len(out)
        chunk_record = _record(record)
        out += chunk_record
        index_start = len(out)
        index_offsets = {}
        while g < len(group_chunk) and group_chunk[g] == c:
            entry_bytes = index_bytes[16 * group_at[g]:16 * group_at[g + 1]]
            index_offsets[group_channel[g]] = len(out)
            out += _MESSAGE_INDEX.pack(Opcode.MESSAGE_INDEX, 6 + len(entry_bytes),
                                       group_channel[g], len(entry_bytes))
            out += entry_bytes
            g += 1
        chunk_indexes.append(ChunkIndex(
            message_start_time=record.message_start_time,
            message_end_time=record.message_end_time, chunk_start_offset=offset,
            chunk_length=len(chunk_record), message_index_offsets=index_offsets,
            message_index_length=len(out) - index_start, compression=record.compression,
            compressed_size=len(compressed), uncompressed_size=record.uncompressed_size))

    out += _record(DataEnd(data_section_crc=zlib.crc32(out)))
    summary_start = len(out)
    counts = {c: int(np.count_nonzero(channel == c)) for c in _first_order(channel)}
    statistics = Statistics(
        message_count=m, schema_count=len(topics), channel_count=len(topics),
        attachment_count=0, metadata_count=1, chunk_count=len(chunk_indexes),
        message_start_time=int(ns.min()) if m else 0, message_end_time=int(ns.max()) if m else 0,
        channel_message_counts=counts)
    groups = ((Opcode.SCHEMA, schema_group), (Opcode.CHANNEL, channel_group),
              (Opcode.STATISTICS, _record(statistics)),
              (Opcode.CHUNK_INDEX, b"".join(map(_record, chunk_indexes))),
              (Opcode.ATTACHMENT_INDEX, b""),
              (Opcode.METADATA_INDEX, _record(MetadataIndex(
                  offset=metadata_offset, length=len(metadata_record), name=METADATA_NAME))))
    summary = bytearray()
    offsets = []
    for opcode, group in groups:
        offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + len(summary),
                                     group_length=len(group)))
        summary += group
    summary_offset_start = summary_start + len(summary)
    summary += b"".join(map(_record, offsets))
    # The summary CRC covers the summary and the footer up to the CRC itself.
    footer_head = _record(Footer(summary_start=summary_start,
                                 summary_offset_start=summary_offset_start, summary_crc=0))[:-4]
    out += summary
    out += _record(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                          summary_crc=zlib.crc32(footer_head, zlib.crc32(summary))))
    out += MAGIC
    return bytes(out)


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
    t = a["t"].astype(np.float64)
    with np.errstate(over="ignore"):  # an overflowing time raises below, as _time_ns does
        ns_float = np.rint(t * 1e9)  # round(t * 1e9) of each time, as a float
    if not (np.isfinite(ns_float).all() and (t >= 0).all()):
        for value in a["t"].tolist():
            _time_ns(value)  # raises for the first bad time
    Step = step_class(fields)
    # k and the run's arrays, a step's values flattened row-major
    steps = {"k": np.arange(n), **{name: x if x.ndim == 1 else x.reshape(n, -1)
                                   for name, x in a.items()}}
    bad = _first_unencodable_step(Step.DESCRIPTOR, steps, ns_float)

    with atomic_write(path, "wb") as f:
        if bad is not None:
            # What adding the messages one by one raises at that step: protobuf's error
            # for its values, else struct's for its record.
            Step(**{name: v[bad].tolist() for name, v in steps.items()})
            _MESSAGE_RECORD.pack(Opcode.MESSAGE, 0, 0, bad, int(ns_float[bad]), 0)
        ns = ns_float.astype(np.uint64)
        topics = [(STEP_TOPIC, Step)]
        messages = [(*_encode_sized(Step.DESCRIPTOR, steps, (n,)), None)]
        if extras:
            topics += [(TRUTH_POSE_TOPIC, PoseInFrame), (ESTIMATE_POSE_TOPIC, PoseInFrame),
                       (BEACONS_TOPIC, PosesInFrame)]
            stamp = {"seconds": ns // np.uint64(1_000_000_000),
                     "nanos": ns % np.uint64(1_000_000_000)}
            for key in ("truth", "estimate"):
                pose = a[key]
                if pose.ndim != 2 or pose.shape[1] != 3:
                    raise ValueError(f"write_run: {key} must have shape (K+1, 3) for the "
                                     f"Foxglove poses, got {pose.shape}")
                qz, qw = _yaw_quaternion(pose[:, 2])
                msg = {"timestamp": stamp, "frame_id": FRAME_ID, "pose": {
                    "position": {"x": pose[:, 0], "y": pose[:, 1], "z": 0.0},
                    "orientation": {"x": 0.0, "y": 0.0, "z": qz, "w": qw}}}
                # A failed run's poses turn NaN after the fault: viewers get no pose then.
                messages.append((*_encode_sized(PoseInFrame.DESCRIPTOR, msg, (n,)),
                                 np.isfinite(pose).all(axis=1)))
            xy = a["beacons"]
            if xy.ndim != 3 or xy.shape[2] != 2:
                raise ValueError(f"write_run: beacons must have shape (K+1, B, 2) for the "
                                 f"Foxglove poses, got {xy.shape}")
            msg = {"timestamp": stamp, "frame_id": FRAME_ID, "poses": {
                "position": {"x": xy[..., 0], "y": xy[..., 1], "z": 0.0},
                "orientation": {"w": 1.0}}}
            messages.append((*_encode_sized(PosesInFrame.DESCRIPTOR, msg, (n,)), None))
        records, sizes = _message_records(messages, ns)
        size = sizes.ravel()
        sent = size > 0
        channel = np.tile(np.arange(1, len(messages) + 1, dtype=np.uint16), n)[sent]
        f.write(_mcap_bytes(metadata, tuple(topics), records, size[sent], channel,
                            np.repeat(ns, len(messages))[sent]))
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
