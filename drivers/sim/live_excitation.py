"""The sim driver's online excitation (live view ``excitation.*`` parameters).

Added on top of the configured excitation's vertical base acceleration, block by block
(the sim driver's refill, so a change takes effect within ``block_ticks`` ticks):
``sine`` is ``amplitude_mps2 * sin(phase)``, phase-continuous across blocks and across
frequency changes; ``noise`` is white Gaussian noise of RMS ``amplitude_mps2`` at the
loop rate (seeded, so a run is repeatable). Bounds: amplitude 0..:data:`MAX_AMPLITUDE_MPS2`,
frequency :data:`MIN_FREQUENCY_HZ`..min(:data:`MAX_FREQUENCY_HZ`, 0.4 x loop rate).
"""

from __future__ import annotations

import math

import numpy as np

KINDS = ("sine", "noise")
MAX_AMPLITUDE_MPS2 = 2.0
MIN_FREQUENCY_HZ = 0.5
MAX_FREQUENCY_HZ = 200.0
NAMES = (
    "excitation.on",
    "excitation.kind",
    "excitation.amplitude_mps2",
    "excitation.frequency_hz",
)


class LiveExcitation:
    """Online vertical excitation overlay; ``set`` between ticks, ``add`` per block."""

    def __init__(self, period_s: float, seed: int | np.random.SeedSequence = 0) -> None:
        self.period_s = period_s
        self._seed = seed
        self.on = False
        self.kind = 0
        """Index into :data:`KINDS`."""
        self.amplitude_mps2 = 0.0
        self.frequency_hz = 10.0
        self.reset()

    def reset(self) -> None:
        """Phase 0 and the noise stream from its start (the driver's activate)."""
        self.phase_rad = 0.0
        self._rng = np.random.default_rng(self._seed)

    def set(self, name: str, value: float) -> float:
        """Apply one parameter; the value applied. ValueError out of bounds, KeyError unknown."""
        if not math.isfinite(value):
            raise ValueError(f"{name}: not finite")
        if name == "excitation.on":
            self.on = bool(value)
            return float(self.on)
        if name == "excitation.kind":
            if value not in (0.0, 1.0):
                raise ValueError(f"{name}: index {value!r} not in 0..{len(KINDS) - 1}")
            self.kind = int(value)
            return float(self.kind)
        if name == "excitation.amplitude_mps2":
            if not 0.0 <= value <= MAX_AMPLITUDE_MPS2:
                raise ValueError(f"{name}: {value!r} outside 0..{MAX_AMPLITUDE_MPS2}")
            self.amplitude_mps2 = value
            return value
        if name == "excitation.frequency_hz":
            hi = min(MAX_FREQUENCY_HZ, 0.4 / self.period_s)
            if not MIN_FREQUENCY_HZ <= value <= hi:
                raise ValueError(f"{name}: {value!r} outside {MIN_FREQUENCY_HZ}..{hi:g}")
            self.frequency_hz = value
            return value
        raise KeyError(name)

    def add(self, z: np.ndarray) -> None:
        """Add the next ``len(z)`` ticks of the overlay to ``z`` (m/s^2) in place."""
        n = len(z)
        if not self.on or self.amplitude_mps2 == 0.0:
            return
        if self.kind == 0:
            dphi = 2.0 * math.pi * self.frequency_hz * self.period_s
            ph = self.phase_rad + dphi * np.arange(n)
            z += self.amplitude_mps2 * np.sin(ph)
            self.phase_rad = (self.phase_rad + dphi * n) % (2.0 * math.pi)
        else:
            z += self.amplitude_mps2 * self._rng.standard_normal(n)
