"""Compiled decoding of the protobuf wire format of ``/aoa/step`` payloads (numba).

The fast path of :mod:`pipeline.log_reader`: :func:`wire_table` derives from a message
descriptor (the file's embedded ``aoa_ipp.Step``) one row per field (its decoding and
whether it is repeated), and :func:`decode` walks every payload of a run in one compiled
pass over their concatenated bytes, writing each value into a (messages, columns) uint64
matrix (a double's IEEE bits, a varint's 64 bits, zigzag-decoded for sint64) and counting
the values of each field per message; :func:`as_array` turns columns into the field's
dtype.

It accepts only a subset of what the protobuf class accepts, on which both give the same
values (proto3: an absent scalar is zero, the last of a repeated scalar wins, unknown
fields are skipped; sint64 is zigzag, an int32 the low 32 bits of its varint, a bool any
nonzero varint), and reports anything else as not decodable — a truncated or malformed
payload, a known field with another wire type than packed for a repeated field (unpacked
repeated values included), a varint of more than 64 bits, a group, or more repeated values
than the columns given — so that the caller can fall back to the protobuf class.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from google.protobuf.descriptor import FieldDescriptor

from aoa_ipp._numba import HAVE_NUMBA, njit as _njit  # without numba: the protobuf class only

_FD = FieldDescriptor
#: The protobuf types the walker decodes: how (0 fixed64, wire type 1; 1 varint and
#: 2 zigzag varint, wire type 0) and the numpy dtype of the protobuf class's values.
_DECODINGS = {_FD.TYPE_DOUBLE: (0, np.float64), _FD.TYPE_BOOL: (1, np.bool_),
              _FD.TYPE_UINT32: (1, np.uint32), _FD.TYPE_INT32: (1, np.int32),
              _FD.TYPE_INT64: (1, np.int64), _FD.TYPE_SINT64: (2, np.int64)}


@dataclass(frozen=True)
class WireTable:
    """The fields of one message type as the walker reads them, one row per field.

    ``names`` (F,) field names; ``slot`` (max field number + 1,) the row of each field
    number, -1 for a number the message does not declare; ``code`` (F,) the decoding
    (see ``_DECODINGS``); ``repeated`` (F,) bool; ``dtypes`` the numpy dtype per row.
    """

    names: tuple[str, ...]
    slot: np.ndarray
    code: np.ndarray
    repeated: np.ndarray
    dtypes: tuple[np.dtype, ...]

    def row(self, name: str) -> int:
        return self.names.index(name)


def wire_table(descriptor) -> WireTable | None:
    """The :class:`WireTable` of a message descriptor, or None for a message the walker
    does not decode exactly as the protobuf class does: a field of another type, a field
    with explicit presence or a default (proto2, proto3 ``optional``), a required field,
    a oneof, an extendable message, or no fields."""
    fields = list(descriptor.fields)
    if not fields or descriptor.is_extendable or len(descriptor.oneofs):
        return None
    if any(f.type not in _DECODINGS or f.has_presence or f.is_required
           or f.containing_oneof is not None for f in fields):
        return None
    slot = np.full(max(f.number for f in fields) + 1, -1, dtype=np.int64)
    for i, f in enumerate(fields):
        slot[f.number] = i
    return WireTable(names=tuple(f.name for f in fields), slot=slot,
                     code=np.array([_DECODINGS[f.type][0] for f in fields], dtype=np.int64),
                     repeated=np.array([f.is_repeated for f in fields], dtype=np.bool_),
                     dtypes=tuple(np.dtype(_DECODINGS[f.type][1]) for f in fields))


def concatenate(payloads) -> tuple[np.ndarray, np.ndarray]:
    """The payloads (bytes-like) as one uint8 buffer and the (M + 1,) offsets of message
    i's bytes ``buf[starts[i]:starts[i + 1]]``."""
    starts = np.zeros(len(payloads) + 1, dtype=np.int64)
    np.cumsum([len(p) for p in payloads], out=starts[1:])
    return np.frombuffer(b"".join(payloads), dtype=np.uint8), starts


def decode(table: WireTable, buf: np.ndarray, starts: np.ndarray, sizes
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Walk the M messages ``buf[starts[i]:starts[i + 1]]``.

    ``sizes`` (F,) is per row the number of values one message may hold (1 for a scalar),
    -1 to only count them. Returns ``(values, counts, columns)``: values (M, sum of the
    sizes) uint64 as described in the module docstring, zero where a message holds fewer;
    counts (M, F) int64 the number of values of each row per message; columns (F,) the
    first column of each row's values (-1 where counted only). None when a message is not
    decodable (module docstring) or numba is unavailable.
    """
    if not HAVE_NUMBA:  # pragma: no cover
        return None
    sizes = np.asarray(sizes, dtype=np.int64)
    widths = np.maximum(sizes, 0)
    columns = np.where(sizes < 0, -1, np.cumsum(widths) - widths)
    values = np.zeros((len(starts) - 1, int(widths.sum())), dtype=np.uint64)
    counts = np.zeros((len(starts) - 1, len(table.names)), dtype=np.int64)
    ok = _walk(buf, starts, table.slot, table.code, table.repeated, columns, columns + sizes,
               values, counts)
    return (values, counts, columns) if ok else None


def as_array(values: np.ndarray, dtype) -> np.ndarray:
    """Columns of :func:`decode`'s values as a new C-contiguous array of their row's
    ``dtype``, converted as the protobuf class converts: a double bit for bit, a bool
    True for any nonzero varint, uint32 and int32 the varint's low 32 bits."""
    dtype = np.dtype(dtype)
    if dtype == np.float64:
        return np.ascontiguousarray(values).view(np.float64)
    return values.view(np.int64).astype(dtype)  # a C cast: truncates to 32 bits


# In the compiled code every operation on a uint64 takes uint64 operands (numba turns
# uint64 with int64 into float64).
_U0, _U1, _U3, _U7F, _LOW32 = (np.uint64(v) for v in (0, 1, 3, 0x7F, 0xFFFFFFFF))


@_njit
def _varint(buf, pos, end):
    """(value, position after it) of the varint at ``pos``; position -1 if it runs past
    ``end`` or holds more than 64 bits."""
    value = _U0
    for i in range(10):
        if pos >= end:
            return value, -1
        byte = buf[pos]
        pos += 1
        if i == 9 and byte > 1:
            return value, -1
        value |= (np.uint64(byte) & _U7F) << np.uint64(7 * i)
        if byte < 0x80:
            return value, pos
    return value, -1


@_njit
def _varint_bits(code, raw):
    """A varint ``raw`` as ``code`` (1 or 2, see _DECODINGS) stores it: zigzag-decoded
    (``(raw >> 1) ^ -(raw & 1)``) for 2."""
    if code == 2:
        return (raw >> _U1) ^ (_U0 - (raw & _U1))
    return raw


@_njit
def _double_bits(buf, pos):
    """The little-endian 8 bytes at ``pos`` as a uint64."""
    bits = _U0
    for j in range(8):
        bits |= np.uint64(buf[pos + j]) << np.uint64(8 * j)
    return bits


@_njit
def _walk(buf, starts, slot, code, repeated, columns, bounds, values, counts):
    """True when every message parsed (see :func:`decode`), filling values and counts;
    row r's values go to columns ``columns[r]`` up to (not including) ``bounds[r]``."""
    for i in range(len(starts) - 1):
        pos, end = starts[i], starts[i + 1]
        while pos < end:
            begin = pos
            tag, pos = _varint(buf, pos, end)
            if pos < 0 or pos - begin > 5 or tag > _LOW32 or (tag >> _U3) == _U0:
                return False
            number, wire = np.int64(tag >> _U3), np.int64(tag & np.uint64(7))
            row = slot[number] if number < len(slot) else -1
            if wire == 0:
                stop = pos  # the varint's end is found where it is read
            elif wire == 1:
                stop = pos + 8
            elif wire == 5:
                stop = pos + 4
            elif wire == 2:
                length, pos = _varint(buf, pos, end)
                if pos < 0 or length > np.uint64(end - pos):
                    return False
                stop = pos + np.int64(length)
            else:
                return False  # groups (3, 4) and the invalid wire types 6, 7
            if stop > end:
                return False
            if row < 0:  # a field the message does not declare: skipped
                if wire == 0:
                    _, pos = _varint(buf, pos, end)
                    if pos < 0:
                        return False
                else:
                    pos = stop
                continue
            c, col = code[row], columns[row]
            if repeated[row]:
                if wire != 2:
                    return False
                at = counts[i, row]
                if c == 0:
                    if (stop - pos) % 8:
                        return False
                    n = (stop - pos) // 8
                    if col >= 0:
                        if col + at + n > bounds[row]:
                            return False
                        for j in range(n):
                            values[i, col + at + j] = _double_bits(buf, pos + 8 * j)
                    at += n
                    pos = stop
                else:
                    while pos < stop:
                        raw, pos = _varint(buf, pos, stop)
                        if pos < 0:
                            return False
                        if col >= 0:
                            if col + at >= bounds[row]:
                                return False
                            values[i, col + at] = _varint_bits(c, raw)
                        at += 1
                counts[i, row] = at
            elif c == 0:
                if wire != 1:
                    return False
                if col >= 0:
                    values[i, col] = _double_bits(buf, pos)
                counts[i, row] += 1
                pos = stop
            else:
                if wire != 0:
                    return False
                raw, pos = _varint(buf, pos, end)
                if pos < 0:
                    return False
                if col >= 0:
                    values[i, col] = _varint_bits(c, raw)
                counts[i, row] += 1
    return True
