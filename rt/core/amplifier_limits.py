"""Amplifier stage limits beside the per-leg clip: current slew rate and I^2t (thermal).

Both act on the six leg currents after the clip, in place, allocation-free, and count
the ticks each leg was limited. The chain per tick is::

    i = clip(u / k_M, +-limit)        (controller.Amplifier)
    i = thermal foldback(i)           ThermalLimit: a hot leg is held to +-rms_limit_a
    i = slew limit(i)                 SlewLimit: |i[k] - i[k-1]| <= slew * period

**Slew rate.** A VCM amplifier's current loop has a finite bandwidth, and a current step
excites the legs' structural modes: the command moves at most ``slew_a_per_ms`` A/ms
per leg. Because it acts after the clip and the clip interval is convex, the output
stays within +-limit.

**Thermal (I^2t foldback, as servo drives do).** Coil heating follows the mean square
current through a first-order thermal model with time constant ``window_s`` (the coil's
thermal time constant): ``m[k] = m[k-1] + a (i[k]^2 - m[k-1])``, ``a = 1 - exp(-T /
window_s)`` — an exponentially weighted RMS over the window. While ``m`` of a leg is
above ``rms_limit_a^2`` that leg's current is clipped to +-``rms_limit_a`` (its
continuous rating), so ``m`` can only fall back towards it; the peak clip applies
again once the leg has cooled below it. ``m`` tracks the current actually commanded
(after the foldback).
"""

from __future__ import annotations

import math

import numpy as np

from hilrt.rt.formats.channels import N_LEGS

_BITS = (1 << np.arange(N_LEGS)).astype(np.int64)
_max = np.maximum.reduce


class SlewLimit:
    """Per-leg current slew-rate limit, ``slew_a_per_ms`` A/ms at the loop period."""

    def __init__(self, slew_a_per_ms: float, period_ns: int):
        self.slew_a_per_ms = float(slew_a_per_ms)
        self.max_step_a = self.slew_a_per_ms * period_ns * 1e-6
        """Largest change of one leg's current per tick, A."""
        self._step2 = self.max_step_a * self.max_step_a
        self._prev = np.zeros(N_LEGS)
        self._d = np.zeros(N_LEGS)
        self._abs = np.zeros(N_LEGS)
        self._hit = np.zeros(N_LEGS, dtype=bool)
        self.limited = np.zeros(N_LEGS, dtype=np.int64)
        """Ticks each leg was slew-limited (cumulative)."""

    def reset(self) -> None:
        """The previous command is 0 A (every start from a 0 A state)."""
        self._prev[:] = 0.0

    def apply(self, current_a: np.ndarray) -> int:
        """Limit ``current_a`` in place; returns the bit mask of limited legs."""
        d = self._d
        np.subtract(current_a, self._prev, out=d)
        # |d|_2 <= step implies every |d_i| <= step: one call on the common path
        if np.dot(d, d) <= self._step2 or _max(np.abs(d, out=self._abs)) <= self.max_step_a:
            self._prev[:] = current_a
            return 0
        np.greater(self._abs, self.max_step_a, out=self._hit)
        np.clip(d, -self.max_step_a, self.max_step_a, out=d)
        np.add(self._prev, d, out=current_a)
        self._prev[:] = current_a
        self.limited += self._hit
        return int(np.dot(self._hit, _BITS))


class ThermalLimit:
    """I^2t foldback per leg: RMS limit ``rms_limit_a`` over time constant ``window_s``."""

    def __init__(self, rms_limit_a: float, window_s: float, period_ns: int):
        self.rms_limit_a = float(rms_limit_a)
        self.window_s = float(window_s)
        self.alpha = -math.expm1(-period_ns * 1e-9 / self.window_s)
        """Weight of the newest tick's i^2 in the mean square."""
        self._lim2 = self.rms_limit_a * self.rms_limit_a
        self.mean_square_a2 = np.zeros(N_LEGS)
        """The filtered i^2 per leg, A^2 (the coil heat state)."""
        self._sq = np.zeros(N_LEGS)
        self._clip = np.zeros(N_LEGS)
        self._hot = np.zeros(N_LEGS, dtype=bool)
        self.limited = np.zeros(N_LEGS, dtype=np.int64)
        """Ticks each leg was folded back (cumulative)."""

    def apply(self, current_a: np.ndarray) -> int:
        """Fold hot legs of ``current_a`` back in place, then update the heat state;
        returns the bit mask of folded legs."""
        m = self.mean_square_a2
        mask = 0
        if _max(m) > self._lim2:
            np.greater(m, self._lim2, out=self._hot)
            np.clip(current_a, -self.rms_limit_a, self.rms_limit_a, out=self._clip)
            np.copyto(current_a, self._clip, where=self._hot)
            self.limited += self._hot
            mask = int(np.dot(self._hot, _BITS))
        sq = self._sq
        np.multiply(current_a, current_a, out=sq)
        np.subtract(sq, m, out=sq)
        sq *= self.alpha
        m += sq
        return mask
