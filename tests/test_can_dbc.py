"""The shipped DBC and the layout checks (real cantools, DBC files written to tmp)."""

from __future__ import annotations

import re

import numpy as np
import pytest
from can_support import DBC

from hilrt.drivers.can.dbc import load_layout, signal_range
from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import LEG_CURRENT, READING_CHANNELS

TEXT = DBC.read_text()


def test_shipped_layout_quantization_and_ranges():
    layout = load_layout(DBC, current_limit_a=0.42)
    assert np.all(layout.accel_step_mps2 == 0.001)
    assert np.allclose(layout.current_step_a, 2e-5)
    covered = sorted(int(j) for f in layout.sensors for j in f.indices)
    assert covered == list(range(len(READING_CHANNELS)))
    for f in layout.sensors:
        assert f.length == 8 and np.all(f.minimum == -16.383) and np.all(f.maximum == 16.383)
    legs = sorted(leg for f in layout.commands for leg in f.legs)
    assert legs == list(range(len(LEG_CURRENT)))
    for f in layout.commands:
        for r in f.ranges:  # 19-bit signed at 2e-5 A: +-5.24 A raw, declared +-5 A
            assert (r.minimum, r.maximum) == (-5.0, 5.0)
    assert layout.counter_modulo == 16
    # the controller's largest allowed limit (ssfile.MAX_CURRENT_LIMIT_A = 5 A) fits
    load_layout(DBC, current_limit_a=5.0)


def test_encode_decode_round_trip_within_half_step():
    layout = load_layout(DBC, current_limit_a=0.42)
    rng = np.random.default_rng(0)
    for f in layout.sensors:
        x = rng.uniform(-16.0, 16.0, len(f.names))
        data = f.message.encode(dict(zip(f.names, x, strict=True)) | {"counter": 9})
        d = f.message.decode(data)
        got = np.array([d[n] for n in f.names])
        assert np.abs(got - x).max() <= 0.0005 + 1e-12
        assert d["counter"] == 9
    for f in layout.commands:
        i = rng.uniform(-0.42, 0.42, len(f.names))
        d = f.message.decode(
            f.message.encode(dict(zip(f.names, i, strict=True)) | {"enable": 1, "counter": 3})
        )
        assert np.abs(np.array([d[n] for n in f.names]) - i).max() <= 1e-5 + 1e-12


def write(tmp_path, text):
    p = tmp_path / "bad.dbc"
    p.write_text(text)
    return p


def expect(tmp_path, text, field, limit=0.42):
    p = write(tmp_path, text)
    with pytest.raises(InputError) as e:
        load_layout(p, current_limit_a=limit, source="run.yaml")
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(f"{p}: {field}: "), msg
    return msg


def test_missing_signal(tmp_path):
    text = re.sub(r" SG_ payload_accel_y .*\n", "", TEXT)
    expect(tmp_path, text, "signal payload_accel_y")


def test_missing_message(tmp_path):
    text = re.sub(r"BO_ 513 HILRT_CURRENT_2:.*?\n\n", "", TEXT, flags=re.S)
    text = "\n".join(line for line in text.splitlines() if " 513 " not in line)
    expect(tmp_path, text, "signal leg4_current")


def test_missing_sync_and_counter(tmp_path):
    expect(tmp_path, TEXT.replace("HILRT_SYNC", "OTHER_SYNC"), "message HILRT_SYNC")
    text = TEXT.replace(' SG_ counter : 60|4@1+ (1,0) [0|15] "" HILRT\n', "", 1)
    expect(tmp_path, text, "message HILRT_ACCEL_1")


def test_wrong_unit(tmp_path):
    text = TEXT.replace(
        'SG_ leg3_accel : 30|15@1- (0.001,0) [-16.383|16.383] "m/s^2"',
        'SG_ leg3_accel : 30|15@1- (0.001,0) [-16.383|16.383] "g"',
    )
    msg = expect(tmp_path, text, "HILRT_ACCEL_1.leg3_accel")
    assert "unit must be 'm/s^2'" in msg


def test_current_range_too_small(tmp_path):
    # 12-bit at 1e-4 A: raw range +-0.2048 A cannot carry +-0.42 A
    text = TEXT.replace(
        "SG_ leg5_current : 19|19@1- (2e-05,0) [-5|5]",
        "SG_ leg5_current : 19|12@1- (0.0001,0) [0|0]",
    )
    msg = expect(tmp_path, text, "HILRT_CURRENT_2.leg5_current")
    assert "cannot carry the saturation limit +-0.42 A" in msg
    # declared range smaller than the limit, raw range large enough
    text = TEXT.replace(
        "SG_ leg1_current : 0|19@1- (2e-05,0) [-5|5]",
        "SG_ leg1_current : 0|19@1- (2e-05,0) [-0.3|0.3]",
    )
    expect(tmp_path, text, "HILRT_CURRENT_1.leg1_current")
    # the shipped DBC refuses a limit above its +-5 A
    expect(tmp_path, TEXT, "HILRT_CURRENT_1.leg1_current", limit=5.5)


def test_unparseable_and_missing_file(tmp_path):
    p = write(tmp_path, "BO_ this is not a dbc\n")
    with pytest.raises(InputError) as e:
        load_layout(p, current_limit_a=0.42)
    assert str(e.value).startswith(f"{p}: cannot parse DBC")
    with pytest.raises(InputError, match=r"driver\.dbc: DBC file .* not found"):
        load_layout(tmp_path / "nope.dbc", current_limit_a=0.42, source="run.yaml")


def test_signal_range_independent():
    layout = load_layout(DBC, current_limit_a=0.42)
    sig = layout.sensors[0].message.get_signal_by_name("leg1_accel")
    r = signal_range(sig)
    assert (r.minimum, r.maximum, r.step) == (-16.383, 16.383, 0.001)
    assert r.minimum > -(2**14) * 0.001  # raw -16384 is outside: the invalid code
