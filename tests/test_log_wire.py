"""pipeline.log_wire, the compiled decoder of /aoa/step payloads: the same arrays as the
protobuf class, bit for bit, or it declines and the protobuf class decodes as before.

Oracles: the protobuf-class decode the reader had before the compiled path
(``log_reader._decode_steps_protobuf``, the fallback, built on the class from the file's
embedded schema) and, for hand-built messages, the values they were built from.
"""
from __future__ import annotations

import struct

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from aoa_ipp.beacons import RandomWaypointBeacons
from aoa_ipp.model import ModelParams
from aoa_ipp.planners import make_planner
from aoa_ipp.simulate import Scenario, simulate
from aoa_ipp.trajectory import BEACONS, STEP_FIELDS, STEPS, StepField
from aoa_ipp.ukf import UKFParams
from pipeline import log_format, log_reader, log_wire
from pipeline.log_salvage import scan_file
from pipeline.log_writer import write_trajectory
from tests.test_logs import GOLDEN, config_for, synthetic_row, write

pytestmark = pytest.mark.skipif(not log_wire.HAVE_NUMBA, reason="needs numba")


def file_steps(path):
    """The step class of a file's embedded schema and its /aoa/step payloads."""
    scan = scan_file(path.read_bytes())
    channel = next(ch for ch in scan.channels.values() if ch.topic == log_format.STEP_TOPIC)
    cls = log_reader._step_class_for(scan.schemas[channel.schema_id])
    return cls, [p for cid, p in scan.payloads if cid == channel.id]


def assert_same_result(got, want):
    """Two (arrays, n, problems) results: the same n and problems, the same keys in the
    same order, each array of the same dtype, shape and bytes."""
    assert got[1:] == want[1:]
    assert list(got[0]) == list(want[0])
    for key, w in want[0].items():
        g = got[0][key]
        assert (g.dtype, g.shape) == (w.dtype, w.shape), key
        assert g.flags.c_contiguous and g.tobytes() == w.tobytes(), key


def assert_compiled_takes(cls, payloads, fields=STEP_FIELDS):
    """The compiled path decodes the payloads (does not decline), as the oracle does."""
    fast = log_reader._decode_steps_compiled(cls, payloads, tuple(fields))
    assert fast is not None
    assert_same_result(fast, log_reader._decode_steps_protobuf(cls, payloads, tuple(fields)))
    return fast


def assert_compiled_declines(cls, payloads, fields=STEP_FIELDS):
    """The compiled path declines, and _decode_steps gives the oracle's result."""
    fields = tuple(fields)
    assert log_reader._decode_steps_compiled(cls, payloads, fields) is None
    want = log_reader._decode_steps_protobuf(cls, payloads, fields)
    assert_same_result(log_reader._decode_steps(cls, payloads, fields), want)
    return want


# ------------------------------------------------------------------ real files


@pytest.mark.parametrize("K,B,P,extras", [(500, 3, 3, True), (500, 3, 3, False),
                                          (7, 1, 0, True), (0, 2, 4, False)])
def test_files_of_the_writer_decode_as_the_protobuf_class_does(tmp_path, K, B, P, extras):
    row = synthetic_row(K=K, B=B, P=P, seed=K + B)
    path = write(tmp_path / "run_0003.mcap", row, extras=extras)
    cls, payloads = file_steps(path)
    fast = assert_compiled_takes(cls, payloads)
    log = log_reader.read_run(path)
    assert log.damage is None
    assert_same_result((log.arrays, log.n_steps, []), fast)


def test_a_failed_run_of_a_real_batch_decodes_as_the_protobuf_class_does(tmp_path):
    sc = Scenario(ModelParams(), 30.0, [0.0, 0.0, np.pi], np.diag([2.25, 2.25, 0.0076]),
                  RandomWaypointBeacons(3, 20.0, 0.05), name="s1")
    traj = simulate(sc, make_planner("loiter"), UKFParams(), seed=5, runs=[0, 1])
    # What a filter fault leaves from its step on (as in test_logs): NaN estimates.
    for name in ("estimate", "covariance", "objective", "nis"):
        traj.arrays[name][1, 17:] = np.nan
    traj.failed_step[1], traj.error[1] = 17, "P not PD"
    paths = write_trajectory(tmp_path, traj, config=config_for(30), seed=5,
                             model=ModelParams(), ukf=UKFParams())
    for i, path in enumerate(paths):
        cls, payloads = file_steps(path)
        assert_compiled_takes(cls, payloads)
        log = log_reader.read_run(path)
        assert log.status == ("failed" if i else "ok")
        for name, want in traj.run(i).items():
            assert log.arrays[name].tobytes() == np.ascontiguousarray(want).tobytes(), name


@pytest.mark.parametrize("path", GOLDEN, ids=lambda p: p.name)
def test_golden_files_decode_as_the_protobuf_class_does(path):
    assert_compiled_takes(*file_steps(path))


NEXT = max(f.number for f in STEP_FIELDS) + 1
#: Every protobuf type the walker decodes, scalar and repeated, in a declaration of its own.
ALL_TYPES = STEP_FIELDS + (
    StepField("x_bool", (STEPS,), "bool", "–", "", NEXT, "bool"),
    StepField("x_int32", (STEPS,), "int32", "–", "", NEXT + 1, "int32"),
    StepField("x_int64", (STEPS,), "int64", "–", "", NEXT + 2, "int64"),
    StepField("x_sint64", (STEPS,), "int64", "–", "", NEXT + 3, "sint64"),
    StepField("x_uint32s", (STEPS, BEACONS), "uint32", "–", "", NEXT + 4, "uint32"),
    StepField("x_int32s", (STEPS, BEACONS), "int32", "–", "", NEXT + 5, "int32"),
    StepField("x_int64s", (STEPS, BEACONS), "int64", "–", "", NEXT + 6, "int64"),
    StepField("x_sint64s", (STEPS, BEACONS, 2), "int64", "–", "", NEXT + 7, "sint64"),
)


def test_a_file_of_a_custom_declaration_decodes_with_and_without_it(tmp_path):
    row = synthetic_row(K=60, seed=3)
    rng = np.random.default_rng(3)
    for f in ALL_TYPES[len(STEP_FIELDS):]:
        shape = f.shape({STEPS: 61, BEACONS: 3})
        info = np.iinfo(f.dtype) if f.dtype != "bool" else None
        row[f.name] = (rng.random(shape) < 0.5 if info is None else
                       rng.integers(info.min, info.max, shape, dtype=f.dtype, endpoint=True))
    path = write(tmp_path / "run_0003.mcap", row, fields=ALL_TYPES)
    cls, payloads = file_steps(path)
    fast = assert_compiled_takes(cls, payloads, ALL_TYPES)
    for name in ("x_int32", "x_sint64s", "x_uint32s"):
        assert fast[0][name].tobytes() == row[name].tobytes()
    # today's declaration: the extra fields are validated and skipped, not returned
    assert set(assert_compiled_takes(cls, payloads)[0]) == set(log_format.ARRAY_KEYS)


# --------------------------------------------------- random messages of the class

#: Doubles whose bits must survive: zeros of both signs, NaNs with payloads (quiet,
#: signalling, negative), infinities, subnormals, extremes.
SPECIAL_DOUBLES = [struct.unpack("<d", struct.pack("<Q", bits))[0] for bits in (
    0, 1 << 63, 0x7FF8000000000000, 0x7FF0000000000001, 0xFFF4000000000123,
    0x7FFFFFFFFFFFFFFF, 0x7FF0000000000000, 0xFFF0000000000000, 1, 0x800FFFFFFFFFFFFF,
    0x7FEFFFFFFFFFFFFF)]
INT_RANGES = {"int32": (-2**31, 2**31 - 1), "int64": (-2**63, 2**63 - 1),
              "sint64": (-2**63, 2**63 - 1), "uint32": (0, 2**32 - 1)}


def random_value(rng, proto):
    if proto == "double":
        return (SPECIAL_DOUBLES[rng.integers(len(SPECIAL_DOUBLES))] if rng.random() < 0.4
                else float(rng.normal() * 10.0 ** rng.integers(-300, 300)))
    if proto == "bool":
        return bool(rng.random() < 0.5)
    lo, hi = INT_RANGES[proto]
    edge = [lo, hi, 0, -1 if lo < 0 else 1, lo + 1]
    return int(edge[rng.integers(len(edge))]) if rng.random() < 0.3 else \
        int(rng.integers(lo, hi, endpoint=True, dtype=np.int64 if lo < 0 else np.uint64))


def random_messages(rng, fields=ALL_TYPES, n=40, B=3, P=2):
    """n messages k = 0..n-1 of the class of ``fields``: each scalar present or not (absent
    is zero), every repeated field with the lengths of B and P."""
    cls = log_format.step_class(tuple(fields))
    sizes = {BEACONS: B, "P": P}
    messages = []
    for k in range(n):
        msg = cls(k=k)
        for f in fields:
            if f.scope == "index":
                continue
            if f.scalar:
                if rng.random() < 0.7:
                    setattr(msg, f.name, random_value(rng, f.proto))
            else:
                count = int(np.prod(f.shape(sizes)[1:]))
                getattr(msg, f.name).extend(random_value(rng, f.proto) for _ in range(count))
        messages.append(msg)
    return cls, messages


@pytest.mark.parametrize("seed", range(6))
def test_random_messages_decode_as_the_protobuf_class_and_as_built(seed):
    rng = np.random.default_rng(seed)
    cls, messages = random_messages(rng, B=int(rng.integers(0, 5)), P=int(rng.integers(0, 3)))
    fast = assert_compiled_takes(cls, [m.SerializeToString() for m in messages], ALL_TYPES)
    # against the built values too (numpy holds the Python values exactly)
    for f in ALL_TYPES[1:]:
        built = np.array([getattr(m, f.name) if f.scalar else list(getattr(m, f.name))
                          for m in messages], dtype=f.dtype)
        assert fast[0][f.name].tobytes() == built.tobytes(), f.name


def test_merged_messages_and_unknown_fields_decode_as_the_protobuf_class_does():
    """Valid encodings the writer never makes: a message written in two parts (a scalar
    seen twice, the last one winning; a packed field in two runs), fields the schema does
    not declare (every wire type but groups), and non-canonical varints."""
    rng = np.random.default_rng(7)
    cls, messages = random_messages(rng, n=12)
    payloads = []
    for m in messages:
        head, tail = cls(), cls()
        head.CopyFrom(m)
        head.x_int64, head.omega = -5, 1.5           # overwritten by the tail
        del head.heard[1:], head.x_sint64s[4:]
        tail.x_int64, tail.omega = m.x_int64, m.omega
        tail.heard.extend(m.heard[1:])
        tail.x_sint64s.extend(m.x_sint64s[4:])
        tail.k = m.k
        payloads.append(head.SerializeToString() + tail.SerializeToString())
    assert_compiled_takes(cls, payloads, ALL_TYPES)
    # the same messages read by the class of today's declaration: unknown fields
    ours = log_format.Step
    assert_compiled_takes(ours, payloads)
    unknown = (b"\xf8\x07\x96\x01"                    # 127: varint
               b"\x81\x08" + bytes(8) +               # 129: fixed64
               b"\x8a\x08\x03abc"                     # 129: length-delimited
               b"\x95\x08\x01\x02\x03\x04")           # 130: fixed32
    assert_compiled_takes(ours, [unknown + p + unknown for p in payloads])
    # overlong varints: k = 1 in 3 bytes; a bool of value 2, then of 2**63
    overlong = [payloads[0], b"\x08\x81\x80\x00" + payloads[1][2:]]
    assert_compiled_takes(cls, overlong, ALL_TYPES)
    tag = bytes([0x80 | (NEXT << 3) & 0x7F, NEXT << 3 >> 7])  # x_bool's, in two bytes
    fast = assert_compiled_takes(cls, [payloads[0] + tag + b"\x02",
                                       payloads[1] + tag + b"\x80" * 9 + b"\x01"], ALL_TYPES)
    assert fast[0]["x_bool"].tolist() == [True, True]
    # 32-bit fields from longer varints: the low 32 bits (nis_dof uint32, x_int32)
    int32_tag = varint((NEXT + 1) << 3)
    fast = assert_compiled_takes(cls, [payloads[0] + b"\x70" + varint(2**40 + 7)
                                       + int32_tag + varint(2**32 - 1),
                                       payloads[1] + int32_tag + varint(2**35 + 2**31)],
                                 ALL_TYPES)
    assert fast[0]["nis_dof"][0] == 7 and fast[0]["x_int32"].tolist() == [-1, -2**31]


def varint(value: int) -> bytes:
    out = bytearray()
    while True:
        out.append(value & 0x7F | (0x80 if value > 0x7F else 0))
        value >>= 7
        if not value:
            return bytes(out)


# --------------------------------------------------------- what it must decline


def steps_payloads(n=30, seed=1):
    rng = np.random.default_rng(seed)
    cls, messages = random_messages(rng, fields=STEP_FIELDS, n=n)
    return cls, [m.SerializeToString() for m in messages], messages


def test_truncated_and_malformed_payloads_give_the_old_result_and_damage():
    cls, payloads, _ = steps_payloads()
    for bad in (payloads[5][:-1],                     # truncated inside a value
                payloads[5][:-3] + b"\x80",           # a varint that never ends
                payloads[5] + b"\x0b",                # a group (wire type 3)
                payloads[5] + b"\x0f",                # wire type 7
                payloads[5] + b"\x00",                # field number 0
                payloads[5] + b"\x08" + b"\x80" * 10 + b"\x01",  # an 11-byte varint
                payloads[5] + b"\x08" + b"\xff" * 9 + b"\x02",   # 10th byte beyond 64 bits
                payloads[5] + b"\x1a\x07" + bytes(7)):           # truth not 8-byte aligned
        want = assert_compiled_declines(cls, payloads[:5] + [bad] + payloads[6:])
        assert want[1] == 5
        # the walker itself declines it (not a check after it)
        table = log_wire.wire_table(cls.DESCRIPTOR)
        assert log_wire.decode(table, *log_wire.concatenate([bad]),
                               np.full(len(table.names), -1)) is None


def test_unpacked_and_mistyped_fields_give_the_old_result():
    cls, payloads, messages = steps_payloads()
    m = messages[3]
    # truth as three unpacked doubles (wire type 1, field 3): the protobuf class reads it
    unpacked = cls()
    unpacked.CopyFrom(m)
    del unpacked.truth[:]
    body = unpacked.SerializeToString() + b"".join(b"\x19" + struct.pack("<d", v)
                                                   for v in m.truth)
    want = assert_compiled_declines(cls, payloads[:3] + [body] + payloads[4:])
    assert want[2] == [] and want[0]["truth"][3].tobytes() == np.array(m.truth).tobytes()
    # omega (field 6, double) sent as a varint: the class keeps it as an unknown field
    assert_compiled_declines(cls, payloads[:3] + [payloads[3] + b"\x30\x05"] + payloads[4:])


def test_a_length_that_changes_between_steps_gives_the_old_problem():
    cls, payloads, messages = steps_payloads()
    short = cls()
    short.CopyFrom(messages[9])
    del short.bearings[-1]
    want = assert_compiled_declines(cls, payloads[:9] + [short.SerializeToString()]
                                    + payloads[10:])
    assert want[1] == 9
    assert want[2] == ["step 9 has a different number of bearings values than step 0"]
    # step 0's beacons not a multiple of 2: step 0 itself fails
    odd = cls()
    odd.CopyFrom(messages[0])
    del odd.beacons[-1]
    assert assert_compiled_declines(cls, [odd.SerializeToString()] + payloads[1:])[1] == 0


def test_duplicate_missing_and_reordered_steps_give_the_old_problems():
    cls, payloads, _ = steps_payloads()
    assert assert_compiled_declines(cls, payloads[:12] + payloads[11:])[2] == [
        "duplicate step k=11"]
    assert assert_compiled_declines(cls, payloads[:12] + payloads[13:])[2] == [
        "step 12 missing, 17 later steps (13..29) dropped"]
    want = assert_compiled_declines(cls, payloads[1:] + payloads[:1])
    assert want[1:] == (30, [])
    assert_compiled_declines(cls, payloads[1:])
    assert_compiled_declines(cls, [])


def test_schemas_and_declarations_it_does_not_handle_give_the_old_result():
    cls, payloads, _ = steps_payloads(n=10)
    # a declaration whose dtype is not the protobuf type's own (uint32 values as uint64)
    wide = tuple(StepField(f.name, f.dims, "uint64", f.unit, f.meaning, f.number, f.proto)
                 if f.name == "nis_dof" else f for f in STEP_FIELDS)
    assert_compiled_declines(cls, payloads, wide)
    # a schema with a type the walker does not decode (a string), or with presence
    field_label = descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL
    for change in ("string", "optional"):
        fdp = log_format.step_file_descriptor()
        field = fdp.message_type[0].field.add(name="note", number=99, json_name="note",
                                              label=field_label)
        if change == "string":
            field.type = field.TYPE_STRING
        else:
            field.type, field.proto3_optional, field.oneof_index = field.TYPE_DOUBLE, True, 0
            fdp.message_type[0].oneof_decl.add(name="_note")
        pool = descriptor_pool.DescriptorPool()
        pool.Add(fdp)
        other = message_factory.GetMessageClass(pool.FindMessageTypeByName("aoa_ipp.Step"))
        assert log_wire.wire_table(other.DESCRIPTOR) is None
        assert_compiled_declines(other, payloads)


def test_a_file_with_a_corrupt_chunk_reads_as_before(tmp_path):
    """Damage in the container: the prefix the protobuf class recovers, damage text and all."""
    row = synthetic_row()
    path = write(tmp_path / "run_0003.mcap", row)
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0x04
    path.write_bytes(bytes(data))
    cls, payloads = file_steps(path)
    want = log_reader._decode_steps_protobuf(cls, payloads, STEP_FIELDS)
    assert_same_result(log_reader._decode_steps(cls, payloads, STEP_FIELDS), want)
    log = log_reader.read_run(path)
    assert log.damage and log.n_steps == want[1] < 501
