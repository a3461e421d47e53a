"""Pure scaling for the NI-DAQmx driver: ADC volts -> m/s^2, currents A -> DAC volts.

Accelerometer (IEPE/charge amplifier output, per channel)::

    accel_mps2 = (v - offset_v) / (sensitivity_mv_per_mps2 / 1000)

Amplifier (transconductance G in A/V, input offset V0 giving 0 A)::

    v = current_a / G + V0

All buffers are preallocated; :meth:`AiScaling.apply` and :meth:`AoScaling.apply`
only do in-place numpy operations and slice copies.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def contiguous_runs(dst: Sequence[int]) -> list[tuple[slice, slice]]:
    """(destination slice, source slice) pairs covering ``dst[i] <- src[i]`` in runs
    of consecutive destination indices (so a scatter costs a few slice copies)."""
    runs: list[tuple[slice, slice]] = []
    i = 0
    while i < len(dst):
        j = i
        while j + 1 < len(dst) and dst[j + 1] == dst[j] + 1:
            j += 1
        runs.append((slice(dst[i], dst[j] + 1), slice(i, j + 1)))
        i = j + 1
    return runs


class AiScaling:
    """Volts of the AI channels (task order) -> Reading values (m/s^2) at ``indices``."""

    def __init__(
        self,
        indices: Sequence[int],
        sensitivity_mv_per_mps2: Sequence[float],
        offset_v: Sequence[float],
        range_v: float,
        rail_fraction: float = 0.999,
    ):
        self.indices = [int(i) for i in indices]
        self.gain_mps2_per_v = 1000.0 / np.asarray(sensitivity_mv_per_mps2, dtype=float)
        self.offset_v = np.asarray(offset_v, dtype=float)
        self.rail_v = float(range_v) * rail_fraction
        n = len(self.indices)
        self._tmp = np.zeros(n)
        self._abs = np.zeros(n)
        self._ok = np.zeros(n, dtype=bool)
        self._runs = contiguous_runs(self.indices)

    def range_mps2(self, range_v: float) -> np.ndarray:
        """Measurable acceleration magnitude of each channel (m/s^2) for a +-range_v ADC."""
        return (float(range_v) - np.abs(self.offset_v)) * self.gain_mps2_per_v

    def apply(self, volts: np.ndarray, values: np.ndarray, valid: np.ndarray) -> int:
        """Scale ``volts`` into ``values``; a channel at the ADC rail or non-finite is
        invalid. Returns the number of invalid channels."""
        t = self._tmp
        np.subtract(volts, self.offset_v, out=t)
        np.multiply(t, self.gain_mps2_per_v, out=t)
        np.abs(volts, out=self._abs)
        np.less(self._abs, self.rail_v, out=self._ok)  # NaN compares False: invalid too
        for dst, src in self._runs:
            values[dst] = t[src]
            valid[dst] = self._ok[src]
        return len(self.indices) - int(np.count_nonzero(self._ok))


class AoScaling:
    """Leg currents (A, six legs) -> AO volts (task order = leg order)."""

    def __init__(
        self,
        transconductance_a_per_v: Sequence[float],
        offset_v: Sequence[float],
        current_limit_a: float,
    ):
        self.inv_gain_v_per_a = 1.0 / np.asarray(transconductance_a_per_v, dtype=float)
        self.offset_v = np.asarray(offset_v, dtype=float)
        self.current_limit_a = float(current_limit_a)
        self._i = np.zeros(len(self.offset_v))

    def volts_at_limit(self) -> np.ndarray:
        """Largest |v| each channel needs for +-current_limit_a (V)."""
        return self.current_limit_a * np.abs(self.inv_gain_v_per_a) + np.abs(self.offset_v)

    def apply(self, current_a: np.ndarray, enable: bool, out_v: np.ndarray) -> None:
        """Volts for ``current_a`` clipped to +-limit (0 A where disabled or non-finite)."""
        i = self._i
        if enable:
            np.clip(current_a, -self.current_limit_a, self.current_limit_a, out=i)
            np.nan_to_num(i, copy=False, nan=0.0)
        else:
            i[:] = 0.0
        np.multiply(i, self.inv_gain_v_per_a, out=out_v)
        out_v += self.offset_v

    def zero(self, out_v: np.ndarray) -> None:
        """Volts for 0 A on every leg."""
        out_v[:] = self.offset_v


def fit_gain_offset(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Least-squares ``y = gain * x + offset``; returns (gain, offset, rms residual)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    X = np.column_stack([x, np.ones_like(x)])
    (gain, offset), *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - (gain * x + offset)
    return float(gain), float(offset), float(np.sqrt(np.mean(resid**2)))
