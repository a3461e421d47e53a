"""Bus budget arithmetic against the frame's field widths counted independently."""

from __future__ import annotations

import pytest
from can_support import DBC

from hilrt.drivers.can.budget import cycle_budget, frame_bits
from hilrt.drivers.can.dbc import load_layout

# ISO 11898-1 classic base frame fields (bits), data excluded
STUFFED = {"SOF": 1, "ID": 11, "RTR": 1, "IDE": 1, "r0": 1, "DLC": 4, "CRC": 15}
UNSTUFFED = {"CRC delimiter": 1, "ACK slot": 1, "ACK delimiter": 1, "EOF": 7, "IFS": 3}


def worst_case_by_fields(n_bytes: int) -> int:
    stuffable = sum(STUFFED.values()) + 8 * n_bytes
    # worst case: the first stuff bit after 5 equal bits, then one per 4 (stuff bits
    # themselves start the next run): 1 + (stuffable - 5) // 4 for stuffable >= 5
    stuff = 1 + (stuffable - 5) // 4
    return stuffable + stuff + sum(UNSTUFFED.values())


@pytest.mark.parametrize("n", range(9))
def test_frame_bits_match_field_count(n):
    assert frame_bits(n) == worst_case_by_fields(n)


def test_known_values():
    assert frame_bits(8) == 135  # 111 unstuffed incl. IFS + 24 stuff bits
    assert frame_bits(1) == 65
    with pytest.raises(ValueError):
        frame_bits(9)


def test_shipped_layout_budget():
    layout = load_layout(DBC, current_limit_a=0.42)
    names = [n for n, _ in layout.cycle_frames()]
    assert names == [
        "HILRT_SYNC",
        "HILRT_ACCEL_1",
        "HILRT_ACCEL_2",
        "HILRT_ACCEL_3",
        "HILRT_CURRENT_1",
        "HILRT_CURRENT_2",
    ]
    b = cycle_budget(layout.cycle_frames(), bitrate_bps=1e6, rate_hz=1000.0)
    assert b.bits_per_cycle == 65 + 5 * 135
    assert b.utilisation == pytest.approx(0.740)
    assert b.max_rate_hz(0.8) == pytest.approx(0.8e6 / 740)
    text = b.explain(0.8)
    assert "740 bits" in text and "74.0 %" in text and "max rate 1081 Hz" in text
    # the rig's status frame: 1 byte (65 bits) every GenMsgCycleTime = 10 ms
    assert layout.periodic_frames() == [("HILRT_STATUS", 1, 0.010)]
    p = cycle_budget(
        layout.cycle_frames(),
        bitrate_bps=1e6,
        rate_hz=1000.0,
        periodic=layout.periodic_frames(),
    )
    assert p.bits_per_cycle == 740
    assert p.worst_cycle_bits == 740 + worst_case_by_fields(1)
    assert p.utilisation == pytest.approx((740 * 1000 + 65 * 100) / 1e6)  # 74.65 %
    assert p.utilisation < 0.8  # still fits at 1 kHz
    assert p.max_rate_hz(0.8) == pytest.approx((0.8e6 - 6500) / 740)
    assert "74.7 %" in p.explain(0.8) and "HILRT_STATUS 65 bits every 10 ms" in p.explain(0.8)
    before = cycle_budget(layout.sensor_frames_before_deadline(), bitrate_bps=1e6, rate_hz=1e3)
    assert before.bits_per_cycle == 65 + 3 * 135 + 65  # SYNC, ACCEL_1..3, STATUS
