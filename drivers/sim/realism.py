"""What a real rig adds to the ideal simulated plant: sensor errors, k_M spread, latency.

One ``realism:`` mapping, read by the sim driver (``driver.realism``) and the CAN rig
simulator (``driver.rig.realism``), all optional (absent = the ideal plant)::

    realism:
      seed: 3                          # draws below (default: derived from the driver seed)
      accel_bias_mps2: 0.05            # per measured channel: bias ~ N(0, this), fixed per run
      accel_drift_mps2_per_s: 1.0e-4   # per channel: linear drift rate ~ N(0, this)
      accel_sensitivity_rel: 0.03      # per channel: gain 1 + U(-this, this)
      force_constant_rel: 0.1          # per leg: k_M factor 1 + U(-this, this)
      actuation_latency_ticks: 0.8     # the command lands this many periods late (fractional)

Sensor errors act on the measured channels (legs and payload, READING order; not the
base reference accelerometers) as ``y_meas = gain * y + bias + drift * t``, before the
driver's noise and quantization (``sensor_noise``). The k_M spread multiplies each leg's
applied force. The latency is exact: a command u[j] applied from (j + d) T on gives
``x[k+1] = Ad x + Bw w + Gamma(T) u_old + B0 (u_new - u_old)`` with
``u_new = u[k-m]``, ``u_old = u[k-m-1]``, ``B0 = Gamma((1-f) T)``
(:func:`hilrt.rt.sampled.delayed_zoh`, the same model the margins use), and the sample
at kT sees the force then in effect. Everything is drawn once per run from the seeded
stream, so the same config and seed give the same run; the per-tick path allocates nothing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from hilrt.rt.driver import N_READING
from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import N_LEGS
from hilrt.rt.sampled import FORCE_SLICE, delayed_zoh
from hilrt.rt.validate import Fields, finite_number

REALISM_KEYS = (
    "seed",
    "accel_bias_mps2",
    "accel_drift_mps2_per_s",
    "accel_sensitivity_rel",
    "force_constant_rel",
    "actuation_latency_ticks",
)
N_SENSED = 9
"""Measured channels the errors apply to: 6 legs + 3 payload (READING order)."""
MAX_LATENCY_TICKS = 10.0


class Realism:
    """The drawn realism of one run (see module docstring)."""

    def __init__(self, params: Mapping[str, float], seed: int | np.random.SeedSequence):
        self.params = dict(params)
        rng = np.random.Generator(np.random.PCG64(seed))
        self.bias_mps2 = rng.standard_normal(N_SENSED) * self.params["accel_bias_mps2"]
        self.drift_mps2_per_s = (
            rng.standard_normal(N_SENSED) * self.params["accel_drift_mps2_per_s"]
        )
        s = self.params["accel_sensitivity_rel"]
        self.sensitivity = 1.0 + rng.uniform(-s, s, N_SENSED)
        k = self.params["force_constant_rel"]
        self.force_factor = 1.0 + rng.uniform(-k, k, N_LEGS)
        self.latency_ticks = self.params["actuation_latency_ticks"]
        self.senses = bool(np.any(self.bias_mps2) or np.any(self.drift_mps2_per_s) or s > 0.0)
        self.spreads = k > 0.0
        self.delays = self.latency_ticks > 0.0
        # full-reading arrays (base channels: gain 1, offset 0), so sense() never slices
        self._gain = np.ones(N_READING)
        self._gain[:N_SENSED] = self.sensitivity
        self._offset = np.zeros(N_READING)
        self._drift_step = np.zeros(N_READING)
        self._scale = 1.0
        self._hist = np.zeros((0, N_LEGS))
        self._du = np.zeros(N_LEGS)
        self._dx = np.zeros(0)

    def configure(self, plant, period_s: float, units_per_mps2: float = 1.0) -> None:
        """Bind to a DiscretePlant stepped at ``period_s``; readings in ``units_per_mps2``."""
        self._scale = float(units_per_mps2)
        self._drift_step[:N_SENSED] = self.drift_mps2_per_s * period_s * self._scale
        self.plant = plant
        if self.delays:
            f = plant.plant
            _, B0, _, m = delayed_zoh(f.A, f.B, period_s, self.latency_ticks)
            self._B0u = np.ascontiguousarray(B0[:, FORCE_SLICE])
            self._m = m
            self._hist = np.zeros((m + 2, N_LEGS))  # ring of commanded forces
            self._dx = np.zeros(plant.n_states)
        self.reset()

    def reset(self) -> None:
        """Start of a run: offsets at their bias, no command history."""
        self._offset[:N_SENSED] = self.bias_mps2 * self._scale
        self._hist[:] = 0.0
        self._k = 0

    def describe(self) -> dict[str, Any]:
        return {
            "realism": {k: float(v) for k, v in self.params.items()},
            "realism_bias_mps2": [float(v) for v in self.bias_mps2],
            "realism_drift_mps2_per_s": [float(v) for v in self.drift_mps2_per_s],
            "realism_sensitivity": [float(v) for v in self.sensitivity],
            "realism_force_factor": [float(v) for v in self.force_factor],
        }

    # ------------------------------------------------------------ per tick

    def sense(self, values: np.ndarray) -> None:
        """Sensor errors on the measured channels of one reading (N_READING), in place."""
        if not self.senses:
            return
        np.multiply(values, self._gain, out=values)
        np.add(values, self._offset, out=values)
        np.add(self._offset, self._drift_step, out=self._offset)

    def actuate(self, force_n: np.ndarray) -> None:
        """Apply this tick's commanded forces (N, in ``plant.force_n`` order) and step the plant.

        Without latency: the k_M spread, then ``plant.step()``. With it, see module doc.
        """
        plant = self.plant
        if self.spreads:
            np.multiply(force_n, self.force_factor, out=force_n)
        if not self.delays:
            plant.step()
            return
        n = self._hist.shape[0]
        k = self._k
        self._hist[k % n] = force_n
        m = self._m
        new, old = self._hist[(k - m) % n], self._hist[(k - m - 1) % n]
        # held force during this period's start (the sample saw it): old; then new lands
        np.copyto(force_n, old)
        plant.step()
        np.subtract(new, old, out=self._du)
        np.dot(self._B0u, self._du, out=self._dx)
        np.add(plant.state, self._dx, out=plant.state)
        np.copyto(force_n, new)  # in effect at the next sample
        self._k = k + 1


def parse_realism(
    cfg: Any,
    *,
    source: str | None,
    field: str,
    seed: int | np.random.SeedSequence,
) -> Realism | None:
    """Validate a ``realism:`` mapping (None: the ideal plant)."""
    if cfg is None:
        return None
    Fields(cfg, source, field).only(REALISM_KEYS)  # a mapping of known keys
    params = {}
    for key in REALISM_KEYS[1:]:
        v = finite_number(cfg.get(key, 0.0), source, f"{field}.{key}")
        hi = (
            MAX_LATENCY_TICKS
            if key == "actuation_latency_ticks"
            else (0.5 if key.endswith("_rel") else math.inf)
        )
        if not 0.0 <= v <= hi:
            raise InputError(source, f"{field}.{key}", f"must be in [0, {hi:g}], got {v:g}")
        params[key] = v
    s = cfg.get("seed")
    if s is not None:
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise InputError(source, f"{field}.seed", f"must be an integer >= 0, got {s!r}")
        seed = s
    return Realism(params, seed)
