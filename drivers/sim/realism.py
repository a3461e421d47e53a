"""What a real rig adds to the ideal simulated plant: sensor errors, k_M spread, latency.

One ``realism:`` mapping, read by the sim driver (``driver.realism``) and the CAN rig
simulator (``driver.rig.realism``), all optional (absent = the ideal plant)::

    realism:
      seed: 3                          # draws below (default: derived from the driver seed)
      accel_bias_mps2: 0.05            # per measured channel: bias ~ N(0, this), fixed per run;
                                       # or 9 values (legs, payload x y z): those biases
      accel_drift_mps2_per_s: 1.0e-4   # per channel: linear drift rate ~ N(0, this)
      accel_sensitivity_rel: 0.03      # per channel: gain 1 + U(-this, this); or 9 values:
                                       # gains 1 + those
      accel_bias_step: {channel: leg2_accel, at_s: 1.5, step_mps2: 0.098}
                                       # that channel's bias steps by step_mps2 at at_s
      force_constant_rel: 0.1          # per leg: k_M factor 1 + U(-this, this)
      actuation_latency_ticks: 0.8     # the command lands this many periods late (fractional);
                                       # or 6 values, one per leg (the CAN rig's bus timing)
      anti_alias: {cutoff_hz: 1000, order: 2}   # analog Butterworth before the ADC

Sensor errors act on the measured channels (legs and payload, READING order; not the
base reference accelerometers) as ``y_meas = gain * y + bias + drift * t``, before the
driver's noise and quantization (``sensor_noise``). The k_M spread multiplies each leg's
applied force. The latency is exact: a command u[j] applied from (j + d) T on gives
``x[k+1] = Ad x + Bw w + Gamma(T) u_old + B0 (u_new - u_old)`` with
``u_new = u[k-m]``, ``u_old = u[k-m-1]``, ``B0 = Gamma((1-f) T)``
(:func:`hilrt.rt.core.sampled.delayed_zoh`, the same model the margins use), and the sample
at kT sees the force then in effect. With one latency per leg, each leg's column of
``B0`` and its ``m`` are its own. The anti-alias filter is folded into the continuous
plant before discretisation (:mod:`hilrt.drivers.sim.antialias`), so it is exact too.
A list of nine values for a bias or a sensitivity fixes those channels instead of drawing
them (the draws are still made, so the other draws of a seed do not change).
Everything is drawn once per run from the seeded stream, so the same config and seed
give the same run; the per-tick path allocates nothing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from hilrt.drivers.sim.antialias import MAX_ORDER, with_anti_alias
from hilrt.rt.core.sampled import FORCE_SLICE, delayed_zoh
from hilrt.rt.driver.interface import N_READING
from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import N_LEGS, READING_CHANNELS
from hilrt.rt.formats.ssfile import PlantFile
from hilrt.rt.validate import Fields, number

REALISM_KEYS = (
    "seed",
    "accel_bias_mps2",
    "accel_drift_mps2_per_s",
    "accel_sensitivity_rel",
    "force_constant_rel",
    "actuation_latency_ticks",
    "anti_alias",
    "accel_bias_step",
)
SCALAR_KEYS = REALISM_KEYS[1:5]
"""The keys holding one number each (bounds in :func:`parse_realism`)."""
PER_CHANNEL_KEYS = ("accel_bias_mps2", "accel_sensitivity_rel")
"""Of those, the keys that also take one value per measured channel (fixed, not drawn)."""
ANTI_ALIAS_KEYS = ("cutoff_hz", "order")
BIAS_STEP_KEYS = ("channel", "at_s", "step_mps2")
N_SENSED = 9
"""Measured channels the errors apply to: 6 legs + 3 payload (READING order)."""
MAX_LATENCY_TICKS = 10.0


class Realism:
    """The drawn realism of one run (see module docstring)."""

    def __init__(
        self,
        params: Mapping[str, Any],
        seed: int | np.random.SeedSequence,
        anti_alias: tuple[float, int] | None = None,
        bias_step: tuple[int, float, float] | None = None,
    ):
        self.params = dict(params)
        self.anti_alias = anti_alias
        """(cutoff Hz, Butterworth order) of the ADC's anti-alias filter; None: none."""
        self.bias_step = bias_step
        """(measured channel, time s, step m/s^2) of a bias step; None: none."""
        rng = np.random.Generator(np.random.PCG64(seed))
        b = np.asarray(self.params["accel_bias_mps2"], float)
        self.bias_mps2 = rng.standard_normal(N_SENSED) * (b if b.ndim == 0 else 0.0)
        if b.ndim:
            self.bias_mps2[:] = b
        self.drift_mps2_per_s = (
            rng.standard_normal(N_SENSED) * self.params["accel_drift_mps2_per_s"]
        )
        s = np.asarray(self.params["accel_sensitivity_rel"], float)
        s_draw = float(s) if s.ndim == 0 else 0.0
        self.sensitivity = 1.0 + rng.uniform(-s_draw, s_draw, N_SENSED)
        if s.ndim:
            self.sensitivity[:] = 1.0 + s
        k = self.params["force_constant_rel"]
        self.force_factor = 1.0 + rng.uniform(-k, k, N_LEGS)
        self.latency_ticks = np.broadcast_to(
            np.asarray(self.params.get("actuation_latency_ticks", 0.0), float), (N_LEGS,)
        ).copy()
        """Extra actuation latency of each leg, periods (>= 0, fractional)."""
        self.senses = bool(
            np.any(self.bias_mps2)
            or np.any(self.drift_mps2_per_s)
            or np.any(self.sensitivity != 1.0)
            or bias_step is not None
        )
        self.spreads = k > 0.0
        self.delays = bool(np.any(self.latency_ticks > 0.0))
        # full-reading arrays (base channels: gain 1, offset 0), so sense() never slices
        self._gain = np.ones(N_READING)
        self._gain[:N_SENSED] = self.sensitivity
        self._offset = np.zeros(N_READING)
        self._drift_step = np.zeros(N_READING)
        self._scale = 1.0
        self._step_tick = -1
        self._step_value = 0.0
        self._sensed = 0
        self._hist = np.zeros((0, N_LEGS))
        self._du = np.zeros(N_LEGS)
        self._dx = np.zeros(0)

    def set_latency(self, latency_ticks: np.ndarray) -> None:
        """Each leg's actuation latency in periods (before :meth:`configure`)."""
        self.latency_ticks = np.array(latency_ticks, float).reshape(N_LEGS)
        self.params["actuation_latency_ticks"] = [float(v) for v in self.latency_ticks]
        self.delays = bool(np.any(self.latency_ticks > 0.0))

    def plant_file(self, plant: PlantFile) -> PlantFile:
        """The continuous plant the rig really is: with the anti-alias filter when set."""
        if self.anti_alias is None:
            return plant
        return with_anti_alias(plant, *self.anti_alias)

    def configure(self, plant, period_s: float, units_per_mps2: float = 1.0) -> None:
        """Bind to a DiscretePlant stepped at ``period_s``; readings in ``units_per_mps2``."""
        self._scale = float(units_per_mps2)
        self._drift_step[:N_SENSED] = self.drift_mps2_per_s * period_s * self._scale
        if self.bias_step is not None:
            self._step_tick = round(self.bias_step[1] / period_s)
            self._step_value = self.bias_step[2] * self._scale
        self.plant = plant
        if self.delays:
            f = plant.plant
            B0u = np.zeros((plant.n_states, N_LEGS))
            m = np.zeros(N_LEGS, dtype=np.intp)
            for leg in range(N_LEGS):  # each leg its own fractional delay
                _, B0, _, m[leg] = delayed_zoh(f.A, f.B, period_s, self.latency_ticks[leg])
                B0u[:, leg] = B0[:, FORCE_SLICE][:, leg]
            self._B0u = B0u
            n = int(m.max()) + 2
            self._hist = np.zeros((n, N_LEGS))  # ring of commanded forces
            # flat indices into the ring of u[k-m] (new) and u[k-m-1] (old), by k mod n
            r = np.arange(n)[:, None]
            legs = np.arange(N_LEGS)[None, :]
            self._new_at = list(((r - m) % n) * N_LEGS + legs)
            self._old_at = list(((r - m - 1) % n) * N_LEGS + legs)
            self._new = np.zeros(N_LEGS)
            self._old = np.zeros(N_LEGS)
            self._dx = np.zeros(plant.n_states)
        self.reset()

    def reset(self) -> None:
        """Start of a run: offsets at their bias, no command history."""
        self._offset[:N_SENSED] = self.bias_mps2 * self._scale
        self._sensed = 0
        self._hist[:] = 0.0
        self._k = 0

    def describe(self) -> dict[str, Any]:
        params = {
            k: (float(v) if np.ndim(v) == 0 else [float(x) for x in v])
            for k, v in self.params.items()
        }
        if self.anti_alias is not None:
            params["anti_alias"] = {"cutoff_hz": self.anti_alias[0], "order": self.anti_alias[1]}
        if self.bias_step is not None:
            ch, at, step = self.bias_step
            params["accel_bias_step"] = {"channel": ch, "at_s": at, "step_mps2": step}
        return {
            "realism": params,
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
        if self._sensed == self._step_tick:  # the bias step: from the next reading on
            self._offset[self.bias_step[0]] += self._step_value
        self._sensed += 1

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
        hist = self._hist
        n = hist.shape[0]
        k = self._k
        r = k % n
        hist[r] = force_n
        flat = hist.reshape(-1)
        new, old = self._new, self._old
        np.take(flat, self._new_at[r], out=new)
        np.take(flat, self._old_at[r], out=old)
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
    f = Fields(cfg, source, field)
    f.only(REALISM_KEYS)  # a mapping of known keys
    params: dict[str, Any] = {}
    for key in SCALAR_KEYS:
        hi = 0.5 if key.endswith("_rel") else math.inf
        value = f.raw(key, 0.0)
        if key in PER_CHANNEL_KEYS and isinstance(value, list | tuple):
            params[key] = _per_channel(value, source, f.field(key), hi)
        else:
            params[key] = f.number(key, 0.0, lo=0.0, hi=hi)
    params["actuation_latency_ticks"] = parse_latency(
        f.raw("actuation_latency_ticks", 0.0), source, f.field("actuation_latency_ticks")
    )
    anti_alias = None
    if f.raw("anti_alias", None) is not None:
        aa = f.sub("anti_alias", ANTI_ALIAS_KEYS)
        order = aa.number("order", 2, lo=1, hi=MAX_ORDER, integer=True)
        anti_alias = (aa.positive("cutoff_hz"), order)
    bias_step = None
    if f.raw("accel_bias_step", None) is not None:
        st = f.sub("accel_bias_step", BIAS_STEP_KEYS)
        names = [c.name for c in READING_CHANNELS[:N_SENSED]]
        ch = st.raw("channel", None)
        if ch not in names:
            raise InputError(source, st.field("channel"), f"must be one of {names}, got {ch!r}")
        bias_step = (names.index(ch), st.number("at_s", lo=0.0), st.number("step_mps2"))
    s = cfg.get("seed")
    if s is not None:
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise InputError(source, f"{field}.seed", f"must be an integer >= 0, got {s!r}")
        seed = s
    return Realism(params, seed, anti_alias, bias_step)


def _per_channel(value: list | tuple, source: str | None, field: str, hi: float) -> list[float]:
    """One fixed value per measured channel (legs, then payload x, y, z)."""
    if len(value) != N_SENSED:
        raise InputError(source, field, f"must be one number or {N_SENSED}, got {len(value)}")
    return [number(v, source, f"{field}[{i}]", lo=-hi, hi=hi) for i, v in enumerate(value)]


def parse_latency(value: Any, source: str | None, field: str) -> float | list[float]:
    """One latency (periods) for all legs, or a list of one per leg; each in [0, 10]."""
    if isinstance(value, list | tuple):
        if len(value) != N_LEGS:
            raise InputError(source, field, f"must be one number or {N_LEGS}, got {len(value)}")
        return [
            number(v, source, f"{field}[{i}]", lo=0.0, hi=MAX_LATENCY_TICKS)
            for i, v in enumerate(value)
        ]
    return number(value, source, field, lo=0.0, hi=MAX_LATENCY_TICKS)
