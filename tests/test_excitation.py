"""Excitation generators of the sim driver, checked against independent computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.interpolate
import scipy.signal

from hilrt.rt.errors import InputError
from hilrt.rt.signals.excitation import (
    parse_excitation,
    sweep_duration_s,
    sweep_frequency_hz,
    sweep_phase_rad,
)

FS = 5000.0
T = 1.0 / FS


def make(cfg, period_s=T, **kw):
    return parse_excitation(cfg, period_s=period_s, source="run.yaml", **kw)


def upward_crossings(t: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Times of upward zero crossings, linearly interpolated between samples."""
    k = np.nonzero((s[:-1] < 0) & (s[1:] >= 0))[0]
    return t[k] - s[k] * (t[k + 1] - t[k]) / (s[k + 1] - s[k])


# ---------------------------------------------------------------- sweep


@pytest.mark.parametrize("law", ["log", "linear"])
def test_sweep_frequency_from_zero_crossings(law):
    duration = 20.0
    exc = make(
        {"type": "sweep", "law": law, "f0_hz": 5, "f1_hz": 100, "duration_s": duration, "ramp_s": 0}
    )
    n = int(duration * FS)
    s = exc.generate(n)[:, 2]
    t = np.arange(n) * T
    tc = upward_crossings(t, s)
    assert len(tc) > 100
    f_meas = 1.0 / np.diff(tc)
    t_mid = 0.5 * (tc[1:] + tc[:-1])
    f_law = sweep_frequency_hz(t_mid, 5, 100, duration, law)
    np.testing.assert_allclose(f_meas, f_law, rtol=2e-4)
    # the phase is the integral of the frequency: cycles completed by each crossing
    for m in (10, len(tc) // 2, len(tc) - 1):
        cycles, _ = scipy.integrate.quad(
            lambda tt: float(sweep_frequency_hz(tt, 5, 100, duration, law)), 0.0, tc[m], limit=200
        )
        assert cycles == pytest.approx(m + 1, abs=1e-4)  # crossing m ends cycle m+1


def test_sweep_law_endpoints_and_rate():
    # log: 1 oct/min from 5 to 80 Hz is 4 octaves = 240 s; geometric midpoint
    T_log = sweep_duration_s(5, 80, "log", 1.0)
    assert T_log == pytest.approx(240.0)
    assert sweep_frequency_hz(0.0, 5, 80, T_log, "log") == pytest.approx(5.0)
    assert sweep_frequency_hz(T_log / 2, 5, 80, T_log, "log") == pytest.approx(20.0)
    assert sweep_frequency_hz(T_log, 5, 80, T_log, "log") == pytest.approx(80.0)
    # linear: 2 Hz/s from 5 to 100 Hz is 47.5 s; arithmetic midpoint
    T_lin = sweep_duration_s(5, 100, "linear", 2.0)
    assert T_lin == pytest.approx(47.5)
    assert sweep_frequency_hz(T_lin / 2, 5, 100, T_lin, "linear") == pytest.approx(52.5)
    # end behaviours
    assert sweep_frequency_hz(T_lin + 3, 5, 100, T_lin, "linear", "hold") == pytest.approx(100)
    assert sweep_frequency_hz(T_lin + 3, 5, 100, T_lin, "linear", "repeat") == pytest.approx(11)
    assert math.isnan(float(sweep_frequency_hz(T_lin + 3, 5, 100, T_lin, "linear", "stop")))
    # the config's rate gives the same duration
    exc = make({"type": "sweep", "f0_hz": 5, "f1_hz": 80, "rate": 1.0})
    assert exc.duration_s == pytest.approx(240.0)
    exc = make({"type": "sweep", "law": "linear", "rate": 2.0})
    assert exc.duration_s == pytest.approx(47.5)


@pytest.mark.parametrize("law", ["log", "linear"])
def test_sweep_phase_is_integral_of_frequency(law):
    t = np.array([0.3, 4.1, 9.9, 10.0, 12.5])  # last beyond the end (hold at f1)
    phase = sweep_phase_rad(t, 5, 100, 10.0, law)
    for ti, ph in zip(t, phase, strict=True):
        cycles, _ = scipy.integrate.quad(
            lambda tt: float(sweep_frequency_hz(tt, 5, 100, 10.0, law)), 0, ti, limit=200
        )
        assert ph == pytest.approx(2 * math.pi * cycles, rel=1e-10)


def test_sweep_amplitude_and_hold():
    exc = make({"type": "sweep", "f0_hz": 20, "f1_hz": 100, "duration_s": 4, "amplitude_mps2": 0.7})
    s = exc.generate(int(6 * FS))[:, 2]
    assert np.max(np.abs(s)) <= 0.7 * (1 + 1e-12)
    # every 0.05 s window after the ramp reaches the amplitude within the sampling loss
    w = s[int(0.2 * FS) :]
    w = w[: len(w) // 250 * 250].reshape(-1, 250)
    assert np.all(np.max(w, axis=1) >= 0.7 * math.cos(math.pi * 100 / FS) - 1e-12)
    # hold: the last second is a 100 Hz sine
    tc = upward_crossings(np.arange(len(s)) * T, s)
    assert np.all(np.abs(1 / np.diff(tc[tc > 4.05]) - 100.0) < 1e-3)


BLOCK_CASES = [
    {"type": "sweep", "f0_hz": 5, "f1_hz": 100, "duration_s": 3},
    {"type": "sweep", "law": "linear", "duration_s": 2, "end": "repeat"},
    {"type": "sine", "frequency_hz": 33.3, "phase_rad": 0.4},
    {"type": "random", "f0_hz": 5, "f1_hz": 100},
]
"""One of each generated type (the repeating sweep restarts within a test's samples)."""


@pytest.mark.parametrize("cfg", BLOCK_CASES)
def test_blocks_join_seamlessly(cfg):
    exc = make(cfg)
    n = 20000
    whole = exc.generate(n, block_ticks=n)
    for b in (4096, 997, 1):
        if b == 1 and cfg["type"] == "random":
            b = 7  # sosfilt per sample is slow; 7 is as good a test
        np.testing.assert_allclose(exc.generate(n, block_ticks=b), whole, rtol=0, atol=1e-12)


@pytest.mark.parametrize("cfg", BLOCK_CASES)
def test_start_s_delays_the_same_samples_by_whole_ticks(cfg):
    n, start_s = 12000, 0.61234  # not a whole tick: rounded to 3062 ticks
    plain = make(cfg, seed=4).generate(n, block_ticks=n)
    late = make({**cfg, "start_s": start_s}, seed=4)
    s = late.start_tick
    assert s == 3062 and late.start_s == pytest.approx(s * T, abs=1e-15)
    for b in (n, 128, 997):  # a block before, one across and blocks after the start
        out = late.generate(n, block_ticks=b)
        np.testing.assert_array_equal(out[:s], 0.0)
        np.testing.assert_array_equal(out[s:], plain[: n - s])
    assert "starts at 0.6124 s" in late.describe()


def test_start_s_frequency_and_phase_are_in_loop_time():
    cfg = {"type": "sweep", "f0_hz": 5, "f1_hz": 100, "duration_s": 3}
    plain, late = make(cfg), make({**cfg, "start_s": 2.0})
    t = np.arange(0, 6, 0.01)
    f = late.frequency_hz(t)
    assert np.all(np.isnan(f[t < 2.0 - 1e-9]))
    after = t >= 2.0 - 1e-9
    np.testing.assert_allclose(f[after], plain.frequency_hz(t[after] - 2.0), rtol=1e-12)
    np.testing.assert_allclose(late.phase(t[after]), plain.phase(t[after] - 2.0), atol=1e-9)
    np.testing.assert_array_equal(late.phase(t[~after]), 0.0)
    sine = make({"type": "sine", "frequency_hz": 12, "start_s": 1.0})
    assert np.isnan(sine.frequency_hz(0.5)) and sine.frequency_hz(1.5) == 12.0


def test_sine_and_ramp_against_formula():
    exc = make({"type": "sine", "frequency_hz": 12, "amplitude_mps2": 0.5, "phase_rad": 0.3})
    n = 3000
    t = np.arange(n) * T
    raw = 0.5 * np.sin(2 * np.pi * 12 * t + 0.3)
    ramp = np.where(t < 0.1, 0.5 * (1 - np.cos(np.pi * t / 0.1)), 1.0)
    out = exc.generate(n)
    np.testing.assert_allclose(out[:, 2], raw * ramp, atol=1e-14)
    np.testing.assert_array_equal(out[:, :2], 0.0)
    assert out[0, 2] == 0.0  # no step at start


def test_axis_vector_is_normalised():
    exc = make({"type": "sine", "frequency_hz": 10, "axis": [1, 0, 1], "ramp_s": 0})
    out = exc.generate(500)
    np.testing.assert_allclose(out[:, 0], out[:, 2])
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), np.abs(out[:, 0]) * math.sqrt(2))
    exc = make({"type": "sine", "frequency_hz": 10, "axis": "x", "ramp_s": 0})
    assert np.all(exc.generate(500)[:, 1:] == 0) and np.any(exc.generate(500)[:, 0] != 0)


def test_none_is_zero():
    assert np.all(make({"type": "none"}).generate(100) == 0)
    assert np.all(make(None).generate(100) == 0)


# ---------------------------------------------------------------- random


def test_random_rms_band_and_determinism():
    exc = make({"type": "random", "f0_hz": 5, "f1_hz": 100, "rms_mps2": 0.3}, seed=7)
    n = int(61 * FS)
    s = exc.generate(n)[int(FS) :, 2]  # skip the filter's start transient
    assert np.std(s) == pytest.approx(0.3, rel=0.03)
    f, psd = scipy.signal.welch(s, fs=FS, nperseg=8192)
    band = (f >= 5) & (f <= 100)
    df = f[1] - f[0]
    assert np.sum(psd[band]) * df / (np.sum(psd) * df) > 0.85  # Butterworth skirts hold ~10 %
    level = np.median(psd[(f >= 10) & (f <= 70)])
    assert np.all(np.abs(psd[(f >= 10) & (f <= 70)] / level - 1) < 0.6)  # flat in band
    assert np.max(psd[f >= 250]) < 1e-2 * level  # rolls off outside
    assert np.max(psd[(f > 0) & (f <= 1.5)]) < 1e-2 * level
    # determinism: same seed, same samples; other seed, other samples
    again = make({"type": "random", "f0_hz": 5, "f1_hz": 100, "rms_mps2": 0.3}, seed=7)
    np.testing.assert_array_equal(again.generate(5000), exc.generate(5000))
    other = make({"type": "random", "f0_hz": 5, "f1_hz": 100, "rms_mps2": 0.3}, seed=8)
    assert np.max(np.abs(other.generate(5000) - exc.generate(5000))) > 0.1


def test_random_is_the_butterworth_cascade_of_its_seeded_white_noise():
    """Against scipy's own sosfilt of the same PCG64 stream (the generator filters one
    section per step, carried state across blocks): equal to rounding."""
    exc = make({"type": "random", "f0_hz": 5, "f1_hz": 100, "rms_mps2": 0.3, "ramp_s": 0}, seed=7)
    n = 6000
    got = exc.generate(n, block_ticks=128)
    sos = scipy.signal.butter(4, [5, 100], btype="bandpass", fs=FS, output="sos")
    white = np.random.Generator(np.random.PCG64(7)).standard_normal(n)
    h = scipy.signal.sosfilt(sos, np.r_[1.0, np.zeros((1 << 16) - 1)])
    want = scipy.signal.sosfilt(sos, white) * (0.3 / math.sqrt(h @ h))
    np.testing.assert_allclose(got[:, 2], want, rtol=0, atol=1e-12)
    assert np.all(got[:, :2] == 0.0)


# ---------------------------------------------------------------- replay


def write_csv(path, header, rows):
    path.write_text(
        ",".join(header) + "\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows)
    )


def test_replay_csv_three_columns_interpolated(tmp_path):
    rng = np.random.default_rng(1)
    t_rec = 2.0 + np.arange(1000) / 1000.0  # 1 kHz, starting at t = 2 s
    v = rng.normal(size=(1000, 3))
    write_csv(tmp_path / "rec.csv", ["t_s", *("base_accel_" + a for a in "xyz")], np.c_[t_rec, v])
    exc = make({"type": "replay", "file": "rec.csv", "ramp_s": 0}, base_dir=tmp_path)
    n = 6000  # 1.2 s of 5 kHz ticks: past the 0.999 s recording
    out = exc.generate(n)
    t_play = 2.0 + np.arange(n) * T
    expect = scipy.interpolate.interp1d(t_rec, v, axis=0, bounds_error=False, fill_value=0.0)
    np.testing.assert_allclose(out, expect(t_play), atol=1e-12)
    assert np.all(out[t_play > t_rec[-1]] == 0.0)  # end: stop
    # repeat wraps with the recording's span
    exc = make({"type": "replay", "file": str(tmp_path / "rec.csv"), "ramp_s": 0, "end": "repeat"})
    out = exc.generate(n)
    span = t_rec[-1] - t_rec[0]
    t_wrap = 2.0 + np.mod(np.arange(n) * T, span)
    np.testing.assert_allclose(out, expect(t_wrap), atol=1e-12)


def test_replay_csv_one_column_along_axis(tmp_path):
    t_rec = np.linspace(0, 1, 301)
    v = np.sin(2 * np.pi * 3 * t_rec)
    write_csv(tmp_path / "one.csv", ["t_s", "accel"], np.c_[t_rec, v])
    exc = make({"type": "replay", "file": "one.csv", "axis": "y", "ramp_s": 0}, base_dir=tmp_path)
    out = exc.generate(4000)
    expect = scipy.interpolate.interp1d(t_rec, v, bounds_error=False, fill_value=0.0)
    np.testing.assert_allclose(out[:, 1], expect(np.arange(4000) * T), atol=1e-12)
    assert np.all(out[:, [0, 2]] == 0.0)


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("", None),
        ("time,a\n0,1\n1,2\n", "line 1"),
        ("t_s,a,b\n0,1,2\n1,2,3\n", "line 1"),
        ("t_s,a\n0,1\n1,x\n", "line 3"),
        ("t_s,a\n0,1\n1,nan\n", "line 3"),
        ("t_s,a\n0,1\n0,2\n", "line 3"),
        ("t_s,a\n0,1\n1\n", "line 3"),
        ("t_s,a\n0,1\n", None),
    ],
)
def test_bad_replay_csv(tmp_path, text, where):
    (tmp_path / "bad.csv").write_text(text)
    with pytest.raises(InputError) as err:
        make({"type": "replay", "file": "bad.csv"}, base_dir=tmp_path)
    assert err.value.source == str(tmp_path / "bad.csv")
    assert err.value.field == where


def test_replay_missing_file(tmp_path):
    with pytest.raises(InputError) as err:
        make({"type": "replay", "file": "nope.csv"}, base_dir=tmp_path)
    assert err.value.field == "driver.excitation.file"
    assert "nope.csv" in str(err.value)


# ---------------------------------------------------------------- bad configs


@pytest.mark.parametrize(
    ("cfg", "field"),
    [
        ({"type": "sweep", "amplitude_mps2": -0.1}, "amplitude_mps2"),
        ({"type": "sweep", "f0_hz": 50, "f1_hz": 50}, "f1_hz"),
        ({"type": "sweep", "f0_hz": 50, "f1_hz": 20}, "f1_hz"),
        ({"type": "sweep", "f1_hz": 2500}, "f1_hz"),
        ({"type": "sweep", "f0_hz": 0}, "f0_hz"),
        ({"type": "sweep", "law": "cubic"}, "law"),
        ({"type": "sweep", "rate": 0}, "rate"),
        ({"type": "sweep", "rate": 1, "duration_s": 10}, "rate"),
        ({"type": "sweep", "duration_s": -1}, "duration_s"),
        ({"type": "sweep", "end": "loop"}, "end"),
        ({"type": "sweep", "amplitude_mps2": "big"}, "amplitude_mps2"),
        ({"type": "sweep", "f0": 5}, "f0"),
        ({"type": "sine"}, "frequency_hz"),
        ({"type": "sine", "frequency_hz": 3000}, "frequency_hz"),
        ({"type": "sine", "frequency_hz": 10, "amplitude_mps2": True}, "amplitude_mps2"),
        ({"type": "random", "rms_mps2": -1}, "rms_mps2"),
        ({"type": "random", "order": 0}, "order"),
        ({"type": "random", "f1_hz": float("inf")}, "f1_hz"),
        ({"type": "replay"}, "file"),
        ({"type": "replay", "file": "x.csv", "end": "hold"}, "end"),
        ({"type": "shaker"}, "type"),
        ({"amplitude_mps2": 1}, "type"),
        ({"type": "sine", "frequency_hz": 10, "axis": "w"}, "axis"),
        ({"type": "sine", "frequency_hz": 10, "axis": [0, 0, 0]}, "axis"),
        ({"type": "sine", "frequency_hz": 10, "axis": [1, 2]}, "axis"),
        ({"type": "sine", "frequency_hz": 10, "ramp_s": -0.1}, "ramp_s"),
        ({"type": "sine", "frequency_hz": 10, "start_s": -1}, "start_s"),
        ({"type": "sweep", "start_s": float("nan")}, "start_s"),
        ({"type": "random", "start_s": "later"}, "start_s"),
    ],
)
def test_bad_config_names_field(cfg, field):
    with pytest.raises(InputError) as err:
        make(cfg)
    assert err.value.source == "run.yaml"
    assert err.value.field == f"driver.excitation.{field}"
    assert str(err.value).startswith(f"run.yaml: driver.excitation.{field}: ")
    assert "\n" not in str(err.value)


def test_not_a_mapping():
    with pytest.raises(InputError) as err:
        make([1, 2])
    assert err.value.field == "driver.excitation"


def test_replay_mcap_log(tmp_path):
    from synthlog import empty_ticks, write_log  # the log helpers' real-mcap writer

    n = 500
    ticks = empty_ticks(n, period_ns=1_000_000)  # a 1 kHz recording
    rng = np.random.default_rng(4)
    ticks["base_accel_mps2"] = rng.normal(size=(n, 3))
    write_log(tmp_path / "rec.mcap", ticks, None, period_ns=1_000_000)
    exc = make({"type": "replay", "file": "rec.mcap", "ramp_s": 0}, base_dir=tmp_path)
    out = exc.generate(2000)  # 0.4 s at 5 kHz
    t_rec = np.arange(n) * 1e-3
    expect = scipy.interpolate.interp1d(t_rec, ticks["base_accel_mps2"], axis=0)
    np.testing.assert_allclose(out, expect(np.arange(2000) * T), atol=1e-12)
    ticks["base_accel_mps2"][123, 1] = np.nan
    write_log(tmp_path / "nan.mcap", ticks, None, period_ns=1_000_000)
    with pytest.raises(InputError) as err:
        make({"type": "replay", "file": "nan.mcap"}, base_dir=tmp_path)
    assert err.value.field == "base_accel_mps2" and "record 123" in str(err.value)
