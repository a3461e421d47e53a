"""Amplifier stage limits (slew rate, I^2t foldback) against plain per-element loops and
closed forms."""

from __future__ import annotations

import math
import sys

import numpy as np
import scipy.signal

from hilrt.rt.core.amplifier_limits import SlewLimit, ThermalLimit

PERIOD_NS = 200_000
T_S = PERIOD_NS * 1e-9


def test_slew_limit_equals_a_scalar_reference_and_counts_limited_ticks():
    rng = np.random.default_rng(5)
    want = np.cumsum(rng.normal(0.0, 0.01, (4000, 6)), axis=0)
    want[1000:1010] += 0.3  # steps the limit must spread out
    lim = SlewLimit(0.5, PERIOD_NS)  # 0.5 A/ms over a 0.2 ms tick
    assert math.isclose(lim.max_step_a, 0.5 * (PERIOD_NS * 1e-6))
    prev = np.zeros(6)
    count = np.zeros(6, dtype=int)
    cur = np.zeros(6)
    for k in range(len(want)):
        ref = prev.copy()
        for i in range(6):
            d = want[k, i] - prev[i]
            if abs(d) > lim.max_step_a:
                count[i] += 1
                d = math.copysign(lim.max_step_a, d)
            ref[i] = prev[i] + d
        cur[:] = want[k]
        mask = lim.apply(cur)
        assert np.allclose(cur, ref, atol=1e-15, rtol=0)
        assert mask == sum(1 << i for i in range(6) if abs(want[k, i] - prev[i]) > lim.max_step_a)
        prev = ref
    assert np.array_equal(lim.limited, count) and count.sum() > 0


def test_slew_limit_is_the_identity_below_the_rate_and_keeps_within_the_clip():
    lim = SlewLimit(1.0, PERIOD_NS)  # 0.2 A per tick
    x = 0.42 * np.sin(np.linspace(0, 6, 600))[:, None] * np.ones(6)  # < 0.05 A per tick
    cur = np.zeros(6)
    for row in x:
        cur[:] = row
        assert lim.apply(cur) == 0 and np.array_equal(cur, row)
    lim.reset()
    cur[:] = 0.42
    lim.apply(cur)
    assert np.allclose(cur, 0.2)
    cur[:] = -0.42
    lim.apply(cur)
    assert np.all(np.abs(cur) <= 0.42 + 1e-15)


def test_thermal_state_is_the_first_order_filter_of_i_squared():
    rng = np.random.default_rng(2)
    i = rng.normal(0.0, 0.1, (5000, 6))
    th = ThermalLimit(1.0, 0.05, PERIOD_NS)  # limit never reached
    cur = np.zeros(6)
    got = np.zeros_like(i)
    for k in range(len(i)):
        cur[:] = i[k]
        assert th.apply(cur) == 0
        got[k] = th.mean_square_a2
    a = 1.0 - math.exp(-T_S / 0.05)
    want = scipy.signal.lfilter([a], [1.0, -(1.0 - a)], i**2, axis=0)
    assert np.allclose(got, want, rtol=1e-10, atol=1e-15)


def test_thermal_foldback_starts_when_predicted_and_holds_the_continuous_rating():
    rms, tau, i0 = 0.2, 0.01, 0.4
    th = ThermalLimit(rms, tau, PERIOD_NS)
    a = 1.0 - math.exp(-T_S / tau)
    # m[k] = i0^2 (1 - (1-a)^(k+1)) after tick k; the first tick with m > rms^2 before it:
    k_hot = math.ceil(math.log(1.0 - rms**2 / i0**2) / math.log(1.0 - a))
    cur = np.zeros(6)
    first = None
    for k in range(2000):
        cur[:] = 0.0
        cur[2] = i0
        mask = th.apply(cur)
        if mask and first is None:
            first = k
        if first is not None:
            assert mask == 0b100 and cur[2] == rms
    assert first == k_hot
    assert th.limited[2] == 2000 - k_hot and th.limited.sum() == th.limited[2]
    assert th.mean_square_a2[2] >= rms**2 and th.mean_square_a2[2] < rms**2 * 1.001


def test_limits_allocate_nothing_lasting():
    slew, th = SlewLimit(0.5, PERIOD_NS), ThermalLimit(0.1, 0.01, PERIOD_NS)
    cur = np.zeros(6)
    rng = np.random.default_rng(0)
    x = rng.normal(0.0, 0.3, (3000, 6))
    before = sys.getallocatedblocks()
    for row in x:
        cur[:] = row
        th.apply(cur)
        slew.apply(cur)
    assert sys.getallocatedblocks() - before < 20
    assert slew.limited.sum() > 0 and th.limited.sum() > 0
