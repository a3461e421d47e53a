"""Accelerometer noise and ADC quantization of the simulated driver.

Per Reading channel (legs, payload, base; all m/s^2): white Gaussian noise of
the group's RMS is added, then the sum is rounded to the ADC step (mid-tread:
``q * round(v / q)``, error uniform in +-q/2, RMS ``q / sqrt(12)``). Noise is
generated a block of ticks at a time from a seeded PCG64 stream, so the
per-tick path only adds a precomputed row.

Config (``sensor_noise:`` in the driver config, all optional, default 0 = off)::

    sensor_noise: {legs_rms_mps2: 0.001, payload_rms_mps2: 0.001,
                   base_rms_mps2: 0.001, quantization_step_mps2: 0.0005}
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from hilrt.rt.driver.interface import BASE_SLICE, LEG_SLICE, N_READING, PAYLOAD_SLICE
from hilrt.rt.validate import Fields, number

NOISE_KEYS = ("legs_rms_mps2", "payload_rms_mps2", "base_rms_mps2", "quantization_step_mps2")
_GROUPS = (("legs_rms_mps2", LEG_SLICE), ("payload_rms_mps2", PAYLOAD_SLICE))
_GROUPS += (("base_rms_mps2", BASE_SLICE),)


def quantize(values: np.ndarray, step: float) -> None:
    """Round ``values`` in place to multiples of ``step`` (> 0). NaN stays NaN."""
    np.multiply(values, 1.0 / step, out=values)
    np.rint(values, out=values)
    np.multiply(values, step, out=values)


class SensorModel:
    """Noise RMS per Reading channel (N_READING,) in m/s^2, quantization step in m/s^2."""

    def __init__(
        self,
        rms_mps2: np.ndarray,
        quantization_step_mps2: float,
        seed: int | np.random.SeedSequence = 0,
    ):
        self.rms_mps2 = np.asarray(rms_mps2, dtype=float).copy()
        if self.rms_mps2.shape != (N_READING,):
            raise ValueError(f"rms_mps2 must have {N_READING} entries")
        self.quantization_step_mps2 = float(quantization_step_mps2)
        self._seed = seed
        self.noisy = bool(np.any(self.rms_mps2 > 0.0))
        self.quantized = self.quantization_step_mps2 > 0.0
        self.reset()

    def reset(self) -> None:
        """Restart the seeded noise stream."""
        self._rng = np.random.Generator(np.random.PCG64(self._seed))

    def fill(self, out: np.ndarray) -> None:
        """Next ``out.shape[0]`` ticks of noise into ``out`` (n, N_READING), in m/s^2."""
        if not self.noisy:
            out[:] = 0.0
            return
        self._rng.standard_normal(out=out)
        out *= self.rms_mps2

    def describe(self) -> str:
        parts = [
            f"{key.removesuffix('_rms_mps2')} {float(self.rms_mps2[sl.start]):g}"
            for key, sl in _GROUPS
        ]
        return (
            "noise RMS m/s^2: "
            + ", ".join(parts)
            + f"; quantization step {self.quantization_step_mps2:g} m/s^2"
        )


def parse_sensor_noise(
    cfg: Mapping[str, Any] | None,
    *,
    source: str | None = None,
    field: str = "driver.sensor_noise",
    seed: int | np.random.SeedSequence = 0,
) -> SensorModel:
    """Validate the ``sensor_noise`` mapping (None -> noiseless, exact sensors)."""
    cfg = {} if cfg is None else cfg
    Fields(cfg, source, field).only(NOISE_KEYS)  # a mapping of known keys
    values = {}
    for key in NOISE_KEYS:
        values[key] = number(cfg.get(key, 0.0), source, f"{field}.{key}", lo=0.0)
    rms = np.zeros(N_READING)
    for key, sl in _GROUPS:
        rms[sl] = values[key]
    return SensorModel(rms, values["quantization_step_mps2"], seed)
