"""Identification test signals (hilrt.rt.signals.testsignal): the config, the closed-form
signals checked against numpy's FFT, the current bound, and older log versions reading."""

from __future__ import annotations

import numpy as np
import pytest

from hilrt.rt.errors import InputError
from hilrt.rt.formats import logschema as ls
from hilrt.rt.signals import testsignal as ts

RATE = 5000.0


def cfg(**kw) -> ts.TestSignalConfig:
    data = {"signal": "multisine", "amplitude_n": 1.5, "period_s": 2.0, **kw}
    out = ts.parse_identification(data, "run.yaml", RATE)
    assert out is not None
    return out


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"signal": "chirp"}, "identification.signal"),
        ({"amplitude_n": -1.0}, "identification.amplitude_n"),
        ({"f1_hz": 2600.0}, "identification.f1_hz"),
        ({"f0_hz": 50.0, "f1_hz": 10.0}, "identification.f1_hz"),
        ({"legs": [1, 1]}, "identification.legs"),
        ({"legs": [0]}, "identification.legs"),
        ({"period_s": 0.00011}, "identification.period_s"),
        ({"mode": "both"}, "identification.mode"),
        ({"colour": 1}, "identification.colour"),
        ({"current_fraction": 1.5}, "identification.current_fraction"),
    ],
)
def test_bad_sections_name_the_field(changes, field):
    data = {"signal": "multisine", "amplitude_n": 1.0, **changes}
    with pytest.raises(InputError) as e:
        ts.parse_identification(data, "run.yaml", RATE)
    assert e.value.field == field
    assert "run.yaml" in str(e.value)


def test_absent_section_is_no_test_signal_and_mapping_round_trips():
    assert ts.parse_identification(None, "run.yaml", RATE) is None
    c = cfg(legs=[2, 5], phases="random", seed=4)
    assert ts.parse_identification(c.to_mapping(), None, RATE) == c


def test_multisine_lines_are_disjoint_per_leg_and_peak_is_exact():
    c = cfg(f0_hz=3.0, f1_hz=150.0, ramp_s=0.0)
    one = ts.TestForce(c, RATE).generate(round(c.period_s * RATE) * 2)
    n = round(c.period_s * RATE)
    period = one[:n]
    assert np.allclose(one[n:], period)  # periodic
    spec = np.abs(np.fft.rfft(period, axis=0))
    lines = [set(np.nonzero(spec[:, j] > 1e-6 * spec[:, j].max())[0]) for j in range(6)]
    band = set(range(int(np.ceil(3.0 * c.period_s)), int(150.0 * c.period_s) + 1))
    assert set().union(*lines) == band
    for i in range(6):
        for j in range(i + 1, 6):
            assert not lines[i] & lines[j]
    assert np.allclose(np.max(np.abs(period), axis=0), c.amplitude_n)


def test_schroeder_phases_lower_the_crest_factor_of_zero_phases():
    c = cfg(ramp_s=0.0, legs=[1])
    x = ts.TestForce(c, RATE).generate(round(c.period_s * RATE))[:, 0]
    crest = np.max(np.abs(x)) / np.sqrt(np.mean(x**2))
    k = ts.line_indices(c)
    t = np.arange(len(x)) / RATE
    zero = np.cos(2 * np.pi * k[None, :] * t[:, None] / c.period_s).sum(axis=1)
    assert crest < 0.5 * np.max(np.abs(zero)) / np.sqrt(np.mean(zero**2))


def test_periodic_random_legs_are_uncorrelated_and_share_the_band():
    c = cfg(signal="random", ramp_s=0.0, realizations=16, period_s=1.0)
    x = ts.TestForce(c, RATE).generate(round(16 * RATE))
    r = np.corrcoef(x.T)
    assert np.max(np.abs(r - np.eye(6))) < 0.1
    spec = np.abs(np.fft.rfft(x[: round(RATE)], axis=0))
    assert np.all(spec[2:201].min(axis=0) > 0.01 * spec.max(axis=0))  # every leg everywhere
    assert np.all(spec[250:].max(axis=0) < 1e-6 * spec.max(axis=0))
    assert np.isclose(np.max(np.abs(x)), c.amplitude_n)


def test_stepped_sine_one_leg_at_a_time_at_its_frequency():
    c = cfg(signal="stepped_sine", steps=3, dwell_s=0.5, f0_hz=10.0, f1_hz=40.0, ramp_s=0.0)
    f = ts.stepped_frequencies_hz(c)
    assert np.allclose(f, [10.0, 20.0, 40.0])
    x = ts.TestForce(c, RATE).generate(round(3 * 6 * 0.5 * RATE))
    d = round(0.5 * RATE)
    for step in range(18):
        seg = x[step * d : (step + 1) * d]
        leg = step % 6
        assert np.all(seg[:, np.arange(6) != leg] == 0.0)
        spec = np.abs(np.fft.rfft(seg[:, leg]))
        assert np.argmax(spec) / 0.5 == f[step // 6]


def test_blocks_and_the_real_time_add_match_generate():
    c = cfg(start_s=0.1, ramp_s=0.2)
    ref = ts.TestForce(c, RATE).generate(5000)
    tf = ts.TestForce(c, RATE)
    force, rec = np.zeros(6), np.zeros(6)
    for k in range(5000):
        force[:] = 1.0
        tf.add(k, 0.5, force, rec)
        assert np.array_equal(rec, 0.5 * ref[k])
        assert np.array_equal(force, 1.0 + 0.5 * ref[k])
    assert np.all(ref[: round(0.1 * RATE)] == 0.0)
    ramp = np.abs(ref[500:1500]).max(axis=1)
    assert ramp[0] < ramp[-1]


def test_current_bound():
    c = cfg(amplitude_n=2.0, mode="closed_loop")  # default fraction 0.5
    ts.check_current(cfg(amplitude_n=2.0), 4.95, 0.42, "run.yaml")  # 0.404 A <= 0.42
    with pytest.raises(InputError, match="amplitude_n"):
        ts.check_current(c, 4.95, 0.42, "run.yaml")  # 0.404 A > 0.21 A
    with pytest.raises(InputError, match="controller file"):
        ts.check_current(c, 1.0, 0.0, "run.yaml")


def _write_old_log(path, version: int, n: int = 40):
    from mcap.writer import Writer

    full = np.zeros(n, dtype=ls.TICK_DTYPE)
    full["tick"] = np.arange(n)
    full["t_ns"] = np.arange(n) * 200_000
    full["leg_accel_mps2"] = np.random.default_rng(version).normal(size=(n, 6))
    full["mode"] = 1
    full["supervisor_state"] = 3
    full["output_scale"] = 1.0
    full["test_force_n"] = 7.0  # not part of old records: must not leak through
    size = ls.record_size(version)
    raw = full.view(np.uint8).reshape(n, ls.RECORD_SIZE)[:, :size]
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(ls.SCHEMA_NAME, "ros2msg", b"")
        cid = w.register_channel(ls.TICK_TOPIC, "cdr", sid, {"hilrt_schema_version": str(version)})
        for i in range(n):
            w.add_message(cid, int(full["t_ns"][i]), ls.CDR_HEADER + raw[i].tobytes(), 0)
        w.finish()
    return full


@pytest.mark.parametrize("version", [1, 2])
def test_older_logs_read_with_zero_test_force(tmp_path, version):
    from hilrt.rt.formats.logread import read_log

    assert ls.record_size(version) < ls.RECORD_SIZE == ls.record_size(3)
    full = _write_old_log(tmp_path / "old.mcap", version)
    got = read_log(tmp_path / "old.mcap").ticks
    assert np.array_equal(got["leg_accel_mps2"], full["leg_accel_mps2"])
    assert np.array_equal(got["test_force_n"], np.zeros((len(full), 6)))
    assert np.array_equal(got["supervisor_state"], full["supervisor_state"])
    assert np.array_equal(got["output_scale"], full["output_scale"])
