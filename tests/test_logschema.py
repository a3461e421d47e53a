"""The Tick record: layout against an independent CDR encoder (struct) and decoder
(mcap_ros2), the no-allocation views, event formatting."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from hilrt.rt.driver.interface import BASE_SLICE, LEG_SLICE, PAYLOAD_SLICE, Reading
from hilrt.rt.formats import logschema as ls

# The message as a ROS 2 developer would write it, packed by hand (little-endian CDR).
CDR_FORMAT = "<Qq6d3d3ddQ6d6dQQQqqQQd6d"


def filled_record(seed: int = 0) -> ls.TickRecord:
    rng = np.random.default_rng(seed)
    rec = ls.TickRecord()
    rec.tick[0] = 123456789012
    rec.t_ns[0] = -5
    rec.leg_accel_mps2[:] = rng.standard_normal(6)
    rec.payload_accel_mps2[:] = rng.standard_normal(3)
    rec.base_accel_mps2[:] = rng.standard_normal(3)
    rec.excitation_mps2[0] = 0.25
    rec.valid_mask[0] = 0xABC
    rec.force_cmd_n[:] = rng.standard_normal(6)
    rec.current_cmd_a[:] = rng.standard_normal(6)
    rec.saturated_mask[0] = 0b100101
    rec.mode[0] = ls.MODE_ACTIVE
    rec.fault_code[0] = 17
    rec.wake_latency_ns[0] = -1234
    rec.compute_ns[0] = 56789
    rec.overruns[0] = 2**63 + 1
    rec.supervisor_state[0] = 5
    rec.output_scale[0] = 0.375
    rec.test_force_n[:] = rng.standard_normal(6)
    return rec


def flat_values(rec: ls.TickRecord) -> list:
    out: list = []
    for f in ls.TICK_FIELDS:
        v = getattr(rec, f.name)
        out.extend(v.tolist())
    return out


def test_layout_has_no_padding_and_matches_hand_packed_cdr():
    assert struct.calcsize(CDR_FORMAT) == ls.RECORD_SIZE == 336
    offsets = [ls.FIELD_OFFSETS[f.name] for f in ls.TICK_FIELDS]
    sizes = [8 * f.count for f in ls.TICK_FIELDS]
    assert offsets == [sum(sizes[:i]) for i in range(len(sizes))]
    rec = filled_record()
    assert rec.buf.tobytes() == struct.pack(CDR_FORMAT, *flat_values(rec))


def test_mcap_ros2_decodes_the_generated_schema():
    rec = filled_record(1)
    schema = Schema(id=1, name=ls.SCHEMA_NAME, encoding="ros2msg", data=ls.ros2msg_text().encode())
    decode = DecoderFactory().decoder_for("cdr", schema)
    msg = decode(ls.CDR_HEADER + rec.buf.tobytes())
    for f in ls.TICK_FIELDS:
        got = getattr(msg, f.name)
        want = getattr(rec, f.name)
        if f.count == 1:
            assert got == want[0], f.name
        else:
            assert list(got) == want.tolist(), f.name


def test_decode_ticks_and_struct_view():
    recs = [filled_record(s) for s in range(3)]
    arr = ls.decode_ticks([ls.CDR_HEADER + r.buf.tobytes() for r in recs])
    assert arr.dtype == ls.TICK_DTYPE and arr.shape == (3,)
    assert np.array_equal(arr["force_cmd_n"][2], recs[2].force_cmd_n)
    assert arr["overruns"][0] == 2**63 + 1
    one = ls.decode_ticks(ls.CDR_HEADER + recs[0].buf.tobytes())
    assert one["tick"][0] == 123456789012
    raw = np.stack([r.buf for r in recs])
    assert np.array_equal(ls.records_to_struct(raw)["valid_mask"], [0xABC] * 3)
    with pytest.raises(ValueError):
        ls.decode_ticks(b"\x00\x01\x00\x00" + bytes(10))
    with pytest.raises(ValueError):
        ls.decode_ticks(b"\x01\x00\x00\x00" + recs[0].buf.tobytes())  # big-endian CDR


def test_tick_record_views_share_the_buffer():
    rec = ls.TickRecord()
    assert math.isnan(rec.excitation_mps2[0])  # unknown excitation by default
    for f in ls.TICK_FIELDS:
        v = getattr(rec, f.name)
        assert v.shape == (f.count,) and np.shares_memory(v, rec.buf)
    reading = Reading(values=rec.reading_values)
    reading.leg_accel_mps2[:] = np.arange(6)
    reading.payload_accel_mps2[:] = [10, 11, 12]
    reading.base_accel_mps2[:] = [20, 21, 22]
    assert rec.leg_accel_mps2.tolist() == list(range(6))
    assert rec.payload_accel_mps2.tolist() == [10, 11, 12]
    assert rec.base_accel_mps2.tolist() == [20, 21, 22]
    assert np.array_equal(rec.reading_values[LEG_SLICE], rec.leg_accel_mps2)
    assert np.array_equal(rec.reading_values[PAYLOAD_SLICE], rec.payload_accel_mps2)
    assert np.array_equal(rec.reading_values[BASE_SLICE], rec.base_accel_mps2)
    rec.tick[0] = 7
    assert rec.buf[:8].tobytes() == struct.pack("<Q", 7)
    assert rec.as_struct()["tick"] == 7


def test_ros2msg_text_lists_every_field_in_order():
    lines = [ln.split("#")[0].split() for ln in ls.ros2msg_text().splitlines()]
    fields = [ln for ln in lines if ln]
    assert [f[1] for f in fields] == [f.name for f in ls.TICK_FIELDS]
    assert fields[2][0] == "float64[6]" and fields[0][0] == "uint64"


def test_format_event():
    level, msg, name = ls.format_event(ls.EV_FAULT, 2, 0.0)
    assert level == ls.LEVEL_ERROR and "bus_off" in msg and name == "fault"
    level, msg, _ = ls.format_event(ls.EV_FAULT, 17, 0.0, fault_names={17: "nonfinite_output"})
    assert "nonfinite_output" in msg
    assert "active" in ls.format_event(ls.EV_MODE, 1, 0.0)[1]
    level, msg, name = ls.format_event(999, 3, 1.5)
    assert name == "unknown" and "999" in msg
    extra = {500: ls.EventType("custom", ls.LEVEL_INFO, "custom {i} {f:.1f}")}
    assert ls.format_event(500, 4, 2.0, extra_types=extra)[1] == "custom 4 2.0"
    assert ls.EVENT_DTYPE.itemsize == ls.EVENT_SIZE == 32
