"""rt/core/sensor_offsets.py: the arm-time offset window, against numpy's mean and std."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from hilrt.rt.core.sensor_offsets import MOVING_ADVICE, OffsetAccumulator, check_offsets

NAMES = tuple(f"leg{i}_accel" for i in range(1, 7))


def _window(n=500, seed=0):
    rng = np.random.default_rng(seed)
    offsets = np.array([0.3, -0.2, 5.0, 0.0, 1e-3, -7.0])  # large ones test the shifted sums
    return offsets + rng.standard_normal((n, 6)) * np.array([1e-3, 2e-3, 1e-4, 0.0, 5e-3, 1e-2])


def test_offsets_and_noise_match_numpy():
    data = _window()
    acc = OffsetAccumulator(NAMES, len(data))
    full = [acc.add(row) for row in data]
    assert full[-1] and not any(full[:-1]) and acc.done
    m = acc.finish()
    np.testing.assert_allclose(m.offset_mps2, data.mean(axis=0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(m.noise_rms_mps2, data.std(axis=0, ddof=1), rtol=1e-8, atol=1e-12)
    assert m.samples == len(data) and m.invalid == 0


def test_non_finite_readings_are_skipped_and_counted():
    data = _window(100)
    acc = OffsetAccumulator(NAMES, 100)
    for i, row in enumerate(data):
        if i == 10:
            bad = row.copy()
            bad[2] = np.nan
            acc.add(bad)
        acc.add(row)
    m = acc.finish()
    np.testing.assert_allclose(m.offset_mps2, data.mean(axis=0), rtol=1e-12)
    assert m.invalid == 1
    assert any("non-finite" in s for s in check_offsets(m, 100.0, 100.0))


def test_check_names_the_channels_out_of_bounds():
    acc = OffsetAccumulator(NAMES, 500)
    for row in _window():
        acc.add(row)
    problems = check_offsets(acc.finish(), max_offset_mps2=1.0, max_noise_rms_mps2=5e-3)
    *channels, advice = problems
    assert [p.split(":")[0] for p in channels] == ["leg3_accel", "leg6_accel", "leg6_accel"]
    assert advice == MOVING_ADVICE  # noise out of bounds: what the operator should do
    assert "stop the excitation" in advice
    quiet = check_offsets(acc.finish(), max_offset_mps2=1e-3, max_noise_rms_mps2=100.0)
    assert MOVING_ADVICE not in quiet  # an offset alone is not the platform moving


def test_subtract_removes_the_offsets_in_place():
    data = _window()
    acc = OffsetAccumulator(NAMES, len(data))
    for row in data:
        acc.add(row)
    acc.finish()
    v = data[0].copy()
    acc.subtract(v)
    np.testing.assert_allclose(v, data[0] - data.mean(axis=0), atol=1e-12)


def test_the_per_tick_calls_allocate_nothing():
    """Peak traced memory during add/subtract stays far below one temporary array."""
    n_ch = 2000  # one temporary float array of this width would be 16 kB
    rows = np.random.default_rng(1).standard_normal((200, n_ch)) + 3.0
    acc = OffsetAccumulator([f"c{i}" for i in range(n_ch)], 150)
    acc.add(rows[0])
    tracemalloc.start()
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    for row in rows[1:120]:
        acc.add(row)
        acc.subtract(row)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak - base < 4096


def test_window_must_hold_two_samples():
    with pytest.raises(ValueError):
        OffsetAccumulator(NAMES, 1)
    acc = OffsetAccumulator(NAMES, 10)
    acc.add(np.zeros(6))
    with pytest.raises(ValueError):
        acc.finish()
