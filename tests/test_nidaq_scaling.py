"""Pure scaling of the NI-DAQmx driver against hand computations and scipy."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from hilrt.drivers.nidaq.driver import loopback_verdict
from hilrt.drivers.nidaq.scaling import AiScaling, AoScaling, contiguous_runs, fit_gain_offset
from hilrt.rt.driver.interface import Reading


def test_contiguous_runs():
    assert contiguous_runs([0, 1, 2, 3, 4, 5, 6, 7, 8, 11]) == [
        (slice(0, 9), slice(0, 9)),
        (slice(11, 12), slice(9, 10)),
    ]
    assert contiguous_runs([3, 1, 2]) == [(slice(3, 4), slice(0, 1)), (slice(1, 3), slice(1, 3))]


def test_ai_scaling_volts_to_mps2():
    idx = [0, 1, 2, 3, 4, 5, 6, 7, 8, 11]
    sens = np.linspace(9.8, 11.0, 10)  # mV/(m/s^2)
    off = np.linspace(-0.02, 0.02, 10)  # V
    s = AiScaling(idx, sens, off, range_v=10.0)
    v = np.array([0.1, -0.5, 1.0, 2.0, -3.0, 0.0, 0.25, 9.995, np.nan, -1.0])
    r = Reading()
    n_bad = s.apply(v, r.values, r.valid)
    expected = (v - off) / (sens / 1000.0)  # (V - V0) / (V per m/s^2)
    got = r.values[idx]
    ok = [0, 1, 2, 3, 4, 5, 6, 9]
    assert np.allclose(got[ok], expected[ok], rtol=1e-12)
    assert n_bad == 2  # 9.995 V is at the +-10 V rail, NaN is invalid
    assert list(np.nonzero(~r.valid)[0]) == [7, 8]
    assert r.valid[9] and r.valid[10]  # untouched (the driver marks unmeasured itself)
    assert s.range_mps2(10.0)[0] == pytest.approx(
        (10.0 + 0.02) * 1000 / 9.8 - 2 * 0.02 * 1000 / 9.8
    )


def test_ao_scaling_amps_to_volts_with_clip_and_enable():
    g = np.array([0.1, 0.1, 0.2, 0.05, 0.1, 0.1])  # A/V
    off = np.array([0.0, 0.01, -0.01, 0.0, 0.0, 0.002])
    s = AoScaling(g, off, current_limit_a=0.42)
    out = np.zeros(6)
    i = np.array([0.1, -0.2, 0.3, 0.5, np.nan, -0.42])
    s.apply(i, True, out)
    clipped = np.array([0.1, -0.2, 0.3, 0.42, 0.0, -0.42])
    assert np.allclose(out, clipped / g + off)
    s.apply(i, False, out)
    assert np.allclose(out, off)  # disabled: 0 A
    assert np.allclose(s.volts_at_limit(), 0.42 / g + np.abs(off))


def test_fit_gain_offset_matches_scipy():
    rng = np.random.default_rng(2)
    x = np.linspace(-2, 2, 9)
    y = 0.998 * x + 0.003 + rng.normal(0, 1e-4, x.size)
    gain, offset, rms = fit_gain_offset(x, y)
    ref = scipy.stats.linregress(x, y)
    assert gain == pytest.approx(ref.slope, rel=1e-12)
    assert offset == pytest.approx(ref.intercept, abs=1e-12)
    assert rms < 3e-4
    row = loopback_verdict("loop", x, y, 0.005, 0.005)
    assert row[1] == "ok" and "gain 0.998" in row[2]
    row = loopback_verdict("loop", x, 0.98 * x, 0.005, 0.005)  # 2 % gain error
    assert row[1] == "fix" and "check wiring" in row[3]
