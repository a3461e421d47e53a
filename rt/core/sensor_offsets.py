"""Sensor offsets at arm time: per-channel mean and noise over a window at 0 A.

Before the legs are driven, the platform rests with no current commanded; whatever the
accelerometers read then is offset (charge-amplifier and ADC offset, mounting tilt)
plus noise. :class:`OffsetAccumulator` collects that window tick by tick without
allocating (the loop calls :meth:`OffsetAccumulator.add` with each reading), then
:meth:`OffsetAccumulator.finish` gives the offsets (m/s^2), the noise RMS (m/s^2) and
:func:`check_offsets` tells which channels are out of bounds. The offsets can then be
subtracted every tick with :meth:`OffsetAccumulator.subtract` (in place) and recorded in
the log's metadata (:meth:`OffsetMeasurement.as_dict`).

Numerics: sums are taken about the window's first valid sample (a shifted sum), so a
large offset does not cancel the small variance; a sample with any non-finite value is
counted in ``invalid`` and skipped whole.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OffsetMeasurement:
    """Result of one window: per-channel offset and noise RMS (m/s^2), sample counts."""

    channels: tuple[str, ...]
    offset_mps2: np.ndarray
    noise_rms_mps2: np.ndarray
    samples: int
    invalid: int

    def as_dict(self) -> dict:
        """Plain values for the log's metadata."""
        return {
            "channels": list(self.channels),
            "offset_mps2": [float(v) for v in self.offset_mps2],
            "noise_rms_mps2": [float(v) for v in self.noise_rms_mps2],
            "samples": int(self.samples),
            "invalid": int(self.invalid),
        }


class OffsetAccumulator:
    """Preallocated accumulator of ``window_ticks`` readings of ``channels`` (see module doc).

    Invariant: :meth:`add` and :meth:`subtract` allocate nothing; :meth:`finish`
    (called once, off the tick path) builds the result.
    """

    def __init__(self, channels: Sequence[str], window_ticks: int):
        if window_ticks < 2:
            raise ValueError(f"window_ticks must be >= 2, got {window_ticks}")
        n = len(channels)
        self.channels = tuple(channels)
        self.window_ticks = int(window_ticks)
        self._shift = np.zeros(n)
        self._sum = np.zeros(n)
        self._sumsq = np.zeros(n)
        self._d = np.zeros(n)
        self._ok = np.zeros(n, dtype=bool)
        self.offsets = np.zeros(n)
        """The offsets subtracted by :meth:`subtract` (0 until :meth:`finish`)."""
        self.measured = False
        """True once a window's offsets were accepted (:meth:`accept`): the loop subtracts
        them from then on."""
        self.reset()

    def reset(self) -> None:
        """Start a new window (the subtracted offsets are kept)."""
        self.count = 0
        self.invalid = 0
        self._sum[:] = 0.0
        self._sumsq[:] = 0.0

    @property
    def done(self) -> bool:
        return self.count >= self.window_ticks

    def add(self, values: np.ndarray) -> bool:
        """Accumulate one reading (m/s^2, in ``channels`` order); True once the window is full."""
        if self.count >= self.window_ticks:
            return True
        np.isfinite(values, out=self._ok)
        if not self._ok.all():
            self.invalid += 1
            return False
        if self.count == 0:
            self._shift[:] = values
        np.subtract(values, self._shift, out=self._d)
        self._sum += self._d
        np.multiply(self._d, self._d, out=self._d)
        self._sumsq += self._d
        self.count += 1
        return self.count >= self.window_ticks

    def finish(self) -> OffsetMeasurement:
        """The window's offsets and noise RMS; they become :attr:`offsets` for :meth:`subtract`."""
        if self.count < 2:
            raise ValueError(f"only {self.count} valid samples in the window")
        n = self.count
        mean_d = self._sum / n
        var = np.maximum(self._sumsq / n - mean_d * mean_d, 0.0) * n / (n - 1)
        self.offsets[:] = self._shift + mean_d
        return OffsetMeasurement(self.channels, self.offsets.copy(), np.sqrt(var), n, self.invalid)

    def accept(self, ok: bool) -> None:
        """Keep the last window's offsets (``ok``) or discard them (0, not measured)."""
        self.measured = bool(ok)
        if not ok:
            self.offsets[:] = 0.0
        self.reset()

    def subtract(self, values: np.ndarray) -> None:
        """Remove the measured offsets from one reading, in place."""
        np.subtract(values, self.offsets, out=values)


MOVING_ADVICE = (
    "the platform was not at rest (is the shaker running?): stop the excitation, arm again, "
    "and start the excitation once the supervisor is ACTIVE"
)
"""Appended once when a channel's noise is out of bounds: what the operator should do."""


def check_offsets(
    m: OffsetMeasurement, max_offset_mps2: float, max_noise_rms_mps2: float
) -> list[str]:
    """The channels out of bounds, each as 'name: what vs bound' (empty: all within)."""
    out = []
    moving = False
    for name, off, rms in zip(m.channels, m.offset_mps2, m.noise_rms_mps2, strict=True):
        if not abs(off) <= max_offset_mps2:
            out.append(f"{name}: offset {off:+.4g} m/s^2 beyond +-{max_offset_mps2:g} m/s^2")
        if not rms <= max_noise_rms_mps2:
            out.append(f"{name}: noise {rms:.4g} m/s^2 RMS above {max_noise_rms_mps2:g} m/s^2")
            moving = True
    if moving:
        out.append(MOVING_ADVICE)
    if m.invalid:
        out.append(f"{m.invalid} readings with non-finite values in the window")
    return out
