"""Robustness margins of a controller as design checks, on the exact sampled loop.

Every figure is computed on :func:`hilrt.rt.core.sampled.closed_loop` (the loop's timing
model, one definition) with its perturbation arguments. The margin requirements hold over
the controller's declared actuation latency window [low, high] (periods; the platform
file's ``synthesis.actuation_latency_window_ticks``, the nominal alone when none is
declared): each margin is evaluated on :func:`latency_grid` (steps of at most
LATENCY_GRID_TICKS, plus the left limit at each whole number of periods in the window),
its worst grid point refined by a bounded scalar search between its neighbours, and the
worst value is reported with the latency where it occurs:

* **stable**: all closed-loop eigenvalues inside the unit circle, at every grid latency.
* **uniform gain margin** up and down: the same gain g on all six applied leg forces
  (k_M, amplifier or accelerometer scale); the loop is stable for every g in
  [g_down, g_up]. The closed-loop matrix is a quadratic in g (g once in the force, once
  in the accelerometers' direct feedthrough of it), A(g) = A0 + g A1 + g^2 A2, built
  from three loops, so each trial is one eigenvalue computation; scanned on a grid of
  GAIN_STEP_DB (up) and 1/GAIN_STEPS_DOWN (down), refined by bisection at the first
  unstable point (an instability window narrower than a grid step could be missed).
* **disk margin** (simultaneous, multivariable, at the plant input): the balanced
  (skew sigma = 0) disk margin alpha of the loop L = -K P_d broken at the commanded leg
  forces, alpha = min over frequency of 1 / mu(S - I/2), S = (I + L)^-1, mu over
  independent complex perturbations of the six channels (SLICOT AB13MD's upper bound on
  mu, as python-control's ``disk_margins``: alpha is a guaranteed lower bound). AB13MD
  runs only where the largest singular value of S - I/2 (itself an upper bound on mu)
  exceeds the largest mu found so far, so the minimum over the frequency grid is the
  same as evaluating every frequency. All six legs may change gain and phase at once,
  each within the disk: gain in [(2 - alpha)/(2 + alpha), (2 + alpha)/(2 - alpha)] and
  phase +-2 atan(alpha / 2).
* **latency**: the largest D such that the loop is stable for every actuation latency
  in [0, high + D] ticks (fractional delay, exact modified-z discretization), so the
  loop must also survive commands landing earlier than the window; scanned in
  LATENCY_STEP_TICKS (with the left limits at whole periods), refined by bisection.
* **sensor offset**: steady-state leg current (A, worst leg) when one accelerometer
  reads ``offset_mps2`` too much (worst channel), u_ss = (I - K(1) P(1))^-1 K(1) n,
  at the nominal latency.
* **sensor offset step**: the same offset as a step while the loop runs: the peak leg
  current (A) of the sampled loop's linear response, every tick for OFFSET_STEP_HORIZON_S,
  worst channel and leg, the worst over the latency window's grid (no refinement); at
  most ``offset_step_current_fraction`` of the current limit.
* **z reduction**: peak |payload z / base z| over the band, open loop minus sampled
  closed loop, in dB (the same figure as `hilrt synth`'s "H-inf reduction"), at the
  nominal latency; at least ``z_reduction_design_target_db`` (a design target in the
  model, not agreement with the paper; its p5 below: ``z_reduction_p5_design_target_db``).
* **robustness sweep** over the platform file's ``tolerances:``: every corner of the
  seven grouped tolerances (each group at its two bounds, 128 corners) plus ``samples``
  seeded Monte Carlo draws (uniform within the bounds, every leg independent): the
  stable fraction over all of them, the z reduction's 5th and 50th percentiles over the
  Monte Carlo draws (the corners are extremes, not a distribution) and its minimum over
  all; each sample's reduction is against its own open-loop plant. The peak leg current
  in the paper's 0.5 m/s^2 vertical sweep (the commanded force over the controller's k_M:
  the runtime keeps its nominal k_M whatever each leg's true one): its 95th percentile
  over the Monte Carlo draws and its maximum over every sample. Nominally it must stay
  below ``peak_current_nominal_fraction`` of the limit (the headroom for what the set
  leaves out), its p95 below ``peak_current_p95_fraction`` of it.

The left limit at a whole number of periods: a command landing just before a sample
instant is seen by that sample through the accelerometers' direct response to the leg
force (the model's D term); landing exactly at it, the sample still sees the old one. The
loop is not continuous there, and the margins just below a whole period can be the
window's worst (at 1 kHz on CAN, commands landing just before the next SYNC).

Size: the requirements, the tolerance set, the perturbed plants and the margins share
one loop (``rt.sampled.closed_loop``) and one table; split, each part would re-import
the others' types.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.optimize

from hilrt.rt.core.sampled import closed_loop, loop_at_plant_input, sampled_plant
from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import LEG_FORCE, PLANT_BASE_Z, PLANT_OUTPUTS, PLANT_PAYLOAD_Z
from hilrt.rt.formats.ssfile import ControllerFile, PlantFile
from hilrt.rt.validate import finite_number
from hilrt.tools.design.calibrate import EXCITATION_MPS2
from hilrt.tools.design.freqresp import peak, peak_of, points
from hilrt.tools.design.parallel import Runner
from hilrt.tools.design.platform import Platform

G_MPS2 = 9.80665
GAIN_STEP_DB = 0.1
GAIN_SCAN_MAX_DB = 20.0
GAIN_STEPS_DOWN = 50
LATENCY_STEP_TICKS = 0.1
LATENCY_SCAN_MAX_TICKS = 3.0
LATENCY_GRID_TICKS = 0.05
"""Largest step of the latency window's grid (periods)."""
LEFT_LIMIT_TICKS = 1e-6
"""A command landing this long (periods) before a sample instant: the left limit at a whole
number of periods (see the module docstring)."""
REFINE_TOL_TICKS = 1e-3
OFFSET_STEP_HORIZON_S = 3.0
"""How long after a sensor offset step its current response is followed (it peaks within
0.5 s: the controller's gain below the band decays with the sensor high-pass)."""
DISK_POINTS = 600
PEAK_POINTS = 600
_LEG_FORCE_ROWS = tuple(range(len(PLANT_OUTPUTS), len(PLANT_OUTPUTS) + len(LEG_FORCE)))
"""The closed loop's commanded leg force outputs (rt.sampled.closed_loop)."""


# ---------------------------------------------------------------- requirements, tolerances


@dataclass(frozen=True)
class Requirements:
    """The platform file's ``requirements:`` (defaults: the shipped platform file's)."""

    gain_margin_up_db: float = 6.0
    gain_down_to: float = 0.0
    latency_ticks: float = 1.5
    offset_mps2: float = 0.01 * G_MPS2
    offset_current_fraction: float = 0.1
    offset_step_current_fraction: float = 0.8
    z_reduction_design_target_db: float = 13.5
    z_reduction_p5_design_target_db: float = 9.0
    stable_fraction: float = 1.0
    disk_margin: float = 0.0
    peak_current_nominal_fraction: float = 0.9
    peak_current_p95_fraction: float = 1.0


@dataclass(frozen=True)
class Tolerances:
    """The platform file's ``tolerances:``: relative half-widths, factor ranges, seed."""

    force_constant_rel: float = 0.2
    leg_stiffness_rel: float = 0.15
    damping_factor: tuple[float, float] = (0.8, 1.25)
    payload_mass_rel: float = 0.1
    payload_com_m: float = 0.01
    accel_sensitivity_rel: float = 0.05
    latency_spread_ticks: float = 0.2
    samples: int = 200
    seed: int = 11

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["damping_factor"] = list(self.damping_factor)
        return d


def _fields_from(section, cls, src: str | None, where: str) -> dict[str, Any]:
    if section is None:
        return {}
    if not isinstance(section, Mapping):
        raise InputError(src, where, "must be a mapping")
    names = {f.name: f for f in dataclasses.fields(cls)}
    out = {}
    for key, value in section.items():
        if key not in names:
            raise InputError(src, f"{where}.{key}", f"unknown key (allowed: {', '.join(names)})")
        out[key] = value
    return out


def parse_requirements(data: Mapping[str, Any], src: str | None) -> Requirements:
    """``requirements:`` (optional; hilrt.platform/1 files get the defaults)."""
    raw = _fields_from(data.get("requirements"), Requirements, src, "requirements")
    vals = {}
    for k, v in raw.items():
        x = finite_number(v, src, f"requirements.{k}")
        if x < 0 or (k.endswith(("_fraction", "gain_down_to")) and x > 1):
            raise InputError(src, f"requirements.{k}", f"out of range: {x:g}")
        vals[k] = x
    return Requirements(**vals)


def parse_tolerances(data: Mapping[str, Any], src: str | None) -> Tolerances:
    """``tolerances:`` (optional; hilrt.platform/1 files get the defaults)."""
    raw = _fields_from(data.get("tolerances"), Tolerances, src, "tolerances")
    vals: dict[str, Any] = {}
    for k, v in raw.items():
        where = f"tolerances.{k}"
        if k == "damping_factor":
            if not (isinstance(v, list) and len(v) == 2):
                raise InputError(src, where, "must be [low, high]")
            lo, hi = (finite_number(x, src, where) for x in v)
            if not 0 < lo <= 1 <= hi:
                raise InputError(src, where, "needs 0 < low <= 1 <= high")
            vals[k] = (lo, hi)
        elif k in ("samples", "seed"):
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise InputError(src, where, f"must be a non-negative integer, got {v!r}")
            vals[k] = v
        else:
            x = finite_number(v, src, where)
            top = 1.0 if k.endswith("_rel") else 5.0 if k.endswith("_ticks") else 0.1
            if not 0 <= x < top:
                raise InputError(src, where, f"out of range: {x:g}")
            vals[k] = x
    return Tolerances(**vals)


# ---------------------------------------------------------------- perturbed plants


@dataclass(frozen=True)
class Sample:
    """One member of the tolerance set (factors are relative to nominal, 1 = nominal)."""

    force_constant: np.ndarray  # (6,) k_M factor per leg
    stiffness: np.ndarray  # (6,) spring factor per leg
    damping: float
    payload_mass: float
    payload_com_shift_m: np.ndarray  # (3,)
    sensitivity: np.ndarray  # (6,) accelerometer sensitivity factor per leg
    latency_delta_ticks: float = 0.0  # added to the nominal latency (total clamped at 0)


def nominal_sample() -> Sample:
    one = np.ones(6)
    return Sample(one, one, 1.0, 1.0, np.zeros(3), one)


def perturbed_plant(platform: Platform, s: Sample) -> PlantFile:
    """The undamped plant of ``platform`` with ``s``'s mass, CoM, damping and leg springs.

    Payload mass and inertia scale together (same shape, other density); the springs are
    the platform's (per leg for a hilrt.platform/3 file) times ``s.stiffness``.
    """
    from hilrt.tools.design.stewart import build_plant

    p = dataclasses.replace(
        platform,
        payload_mass_kg=platform.payload_mass_kg * s.payload_mass,
        payload_inertia_kgm2=platform.payload_inertia_kgm2 * s.payload_mass,
        payload_com_m=platform.payload_com_m + s.payload_com_shift_m,
        damping_n_s_per_m={k: v * s.damping for k, v in platform.damping_n_s_per_m.items()},
        leg_stiffness_n_per_m=platform.leg_stiffnesses * s.stiffness,
    )
    return build_plant(p, "undamped")


def corner_samples(t: Tolerances, com_direction: np.ndarray) -> list[Sample]:
    """Every combination of the seven groups at their bounds (2^7 = 128 samples).

    Groups: k_M (all legs), springs (all legs), damping, payload mass, payload CoM
    (shifted by +-``payload_com_m`` along ``com_direction``, a unit vector), accelerometer
    sensitivity (all legs), actuation latency (nominal +- spread). Per-leg spread is the
    Monte Carlo set's job.
    """
    one = np.ones(6)
    out = []
    for km, k, c, m, com, se, lat in itertools.product((-1, 1), repeat=7):
        out.append(
            Sample(
                one * (1 + km * t.force_constant_rel),
                one * (1 + k * t.leg_stiffness_rel),
                t.damping_factor[0 if c < 0 else 1],
                1 + m * t.payload_mass_rel,
                com * t.payload_com_m * com_direction,
                one * (1 + se * t.accel_sensitivity_rel),
                lat * t.latency_spread_ticks,
            )
        )
    return out


def monte_carlo_samples(t: Tolerances) -> list[Sample]:
    """``t.samples`` seeded draws, uniform within the bounds, legs independent."""
    rng = np.random.Generator(np.random.PCG64(t.seed))
    lo, hi = np.log(t.damping_factor[0]), np.log(t.damping_factor[1])
    out = []
    for _ in range(t.samples):
        out.append(
            Sample(
                1 + t.force_constant_rel * rng.uniform(-1, 1, 6),
                1 + t.leg_stiffness_rel * rng.uniform(-1, 1, 6),
                float(np.exp(rng.uniform(lo, hi))),
                1 + t.payload_mass_rel * float(rng.uniform(-1, 1)),
                t.payload_com_m * rng.uniform(-1, 1, 3),
                1 + t.accel_sensitivity_rel * rng.uniform(-1, 1, 6),
                t.latency_spread_ticks * float(rng.uniform(-1, 1)),
            )
        )
    return out


# ---------------------------------------------------------------- the margins


def _rho(A: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def _first_unstable(stable, grid: np.ndarray, iters: int = 30) -> float | None:
    """Along ``grid`` (grid[0] stable), the boundary where ``stable`` first fails, or None."""
    prev = grid[0]
    for x in grid[1:]:
        if not stable(x):
            lo, hi = prev, x
            for _ in range(iters):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if stable(mid) else (lo, mid)
            return float(lo)
        prev = x
    return None


def sweep_figures(
    plant: PlantFile, controller: ControllerFile, band_hz, delay_ticks: float = 0.0, **gains
) -> tuple[float, float, float]:
    """(z reduction in dB, closed-loop spectral radius, peak leg current in A) of one loop.

    The z reduction is the open-loop minus the sampled closed-loop peak of |payload z /
    base z| over the band; the current is the largest commanded leg force over the band in
    the paper's EXCITATION_MPS2 vertical sweep, over the controller's k_M (the runtime's:
    the current it sends, whatever force the leg then gives).
    """
    cl = closed_loop(plant, controller, delay_ticks=delay_ticks, **gains)
    rho = _rho(cl.A)
    if rho >= 1.0:
        return -math.inf, rho, math.inf
    (ol,) = _band_peaks(plant.A, plant.B, plant.C, plant.D, (PLANT_PAYLOAD_Z,), band_hz, 0.0)
    z, *forces = _band_peaks(
        cl.A,
        cl.B,
        cl.C,
        cl.D,
        (PLANT_PAYLOAD_Z, *_LEG_FORCE_ROWS),
        band_hz,
        controller.sample_time_s,
    )
    k_m = controller.saturation.force_constant_n_per_a
    return 20 * math.log10(ol / z), rho, max(forces) * EXCITATION_MPS2 / k_m


def z_reduction_db(
    plant: PlantFile, controller: ControllerFile, band_hz, delay_ticks: float = 0.0, **gains
) -> tuple[float, float]:
    """(open-loop minus sampled closed-loop peak of |payload z / base z| in dB, closed rho)."""
    red, rho, _ = sweep_figures(plant, controller, band_hz, delay_ticks, **gains)
    return red, rho


def _band_peaks(A, B, C, D, rows, band_hz, dt_s: float) -> list[float]:
    """Peak |output row / base z| over the band for each of ``rows`` (modal form once)."""
    lam, V = np.linalg.eig(A)
    if np.linalg.cond(V) > 1e8:  # badly conditioned: the general evaluation
        return [peak(A, B, C, D, r, PLANT_BASE_Z, *band_hz, dt_s).gain for r in rows]
    bm = np.linalg.solve(V, B[:, PLANT_BASE_Z])
    out = []
    for r in rows:
        cm, d = C[r] @ V, D[r, PLANT_BASE_Z]

        def gain(f, cm=cm, d=d):
            s = points(f, dt_s)
            return np.abs((cm * bm) @ (1.0 / (s[None, :] - lam[:, None])) + d)

        out.append(peak_of(gain, *band_hz, n=PEAK_POINTS).gain)
    return out


@dataclass
class Robustness:
    """The sweep's result: counts, stable fraction, z-reduction percentiles (dB)."""

    corners: int
    monte_carlo: int
    stable_fraction: float
    z_reduction_p5_db: float
    z_reduction_p50_db: float
    z_reduction_min_db: float
    corner_stable_fraction: float
    peak_current_p95_a: float = 0.0  # over the Monte Carlo draws
    peak_current_max_a: float = 0.0  # over every sample, corners included


@dataclass
class Margins:
    """All figures of one controller against one plant (see module docstring). The margins
    are the worst over ``latency_window_ticks`` and each ``*_at_ticks`` says where."""

    nominal_latency_ticks: float
    stable: bool
    spectral_radius: float  # largest over the window's grid
    gain_up_db: float  # inf: stable up to GAIN_SCAN_MAX_DB
    gain_down_to: float  # lowest uniform gain factor down to which the loop is stable
    disk_margin: float
    disk_gain_db: float
    disk_phase_deg: float
    latency_ticks: float  # stable for latency [0, window high + latency_ticks]; inf: beyond
    offset_current_a: float
    offset_channel: int
    current_limit_a: float
    z_reduction_db: float
    peak_current_a: float = 0.0  # nominal, the paper's sweep
    latency_window_ticks: tuple[float, float] = (0.0, 0.0)
    window_points: int = 1
    spectral_radius_at_ticks: float = 0.0
    gain_up_at_ticks: float = 0.0
    gain_down_at_ticks: float = 0.0
    disk_at_ticks: float = 0.0
    offset_step: OffsetStep | None = None
    robustness: Robustness | None = None
    failures: list[str] = field(default_factory=list)

    def provenance(self) -> dict[str, Any]:
        """Plain values for the controller file's provenance and the log's metadata."""
        d = dataclasses.asdict(self)
        del d["current_limit_a"]  # the file's saturation section has it (one place)
        d["latency_window_ticks"] = list(self.latency_window_ticks)
        for k, v in list(d.items()):
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = "inf" if v > 0 else "-inf"
        return d


def latency_grid(low: float, high: float, step: float = LATENCY_GRID_TICKS) -> np.ndarray:
    """Latencies (periods) covering [low, high] in steps of at most ``step``, plus the left
    limit (LEFT_LIMIT_TICKS below) of every whole number of periods in (low, high]."""
    n = max(1, math.ceil((high - low) / step - 1e-9)) + 1 if high > low else 1
    grid = np.linspace(low, high, n)
    whole = [
        k - LEFT_LIMIT_TICKS
        for k in range(math.floor(low) + 1, math.floor(high) + 1)
        if k - LEFT_LIMIT_TICKS > low
    ]
    return np.unique(np.concatenate([grid, whole]))


def worst_over(fn, grid: np.ndarray, values=None, *, highest: bool = False):
    """(worst value, latency) of ``fn`` over ``grid`` (lowest, or highest): the worst grid
    point, refined by a bounded scalar search between its two neighbours."""
    sign = -1.0 if highest else 1.0
    vals = np.array([fn(x) for x in grid] if values is None else values, dtype=float)
    i = int(np.argmin(sign * vals))
    best, at = float(vals[i]), float(grid[i])
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    if hi - lo > 2 * REFINE_TOL_TICKS and math.isfinite(best) and np.ptp(vals) > 0:
        r = scipy.optimize.minimize_scalar(
            lambda x: sign * fn(float(x)),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": REFINE_TOL_TICKS},
        )
        if sign * r.fun < sign * best:
            best, at = float(sign * r.fun), float(r.x)
    return best, at


def _gain_margins(plant, controller, delay):
    Ag = {
        g: closed_loop(plant, controller, delay_ticks=delay, actuator_gain=g).A for g in (-1, 0, 1)
    }
    A0, A1, A2 = Ag[0], (Ag[1] - Ag[-1]) / 2, (Ag[1] + Ag[-1]) / 2 - Ag[0]

    def stable(g: float) -> bool:
        return _rho(A0 + g * A1 + g * g * A2) < 1.0

    up_grid = 10 ** (np.arange(0.0, GAIN_SCAN_MAX_DB + 1e-9, GAIN_STEP_DB) / 20)
    g_up = _first_unstable(stable, up_grid)
    up_db = math.inf if g_up is None else 20 * math.log10(g_up)
    down_grid = np.linspace(1.0, 0.0, GAIN_STEPS_DOWN + 1)
    g_dn = _first_unstable(stable, down_grid)
    return up_db, 0.0 if g_dn is None else g_dn


def disk_margin(plant, controller, delay) -> tuple[float, float, float]:
    """(alpha, disk gain margin dB, disk phase margin deg) at plant input, skew 0."""
    import control
    import slycot

    L = loop_at_plant_input(plant, controller, delay)
    ts = controller.sample_time_s
    w = np.geomspace(2 * math.pi * 0.05, math.pi / ts * 0.999, DISK_POINTS)
    eye = control.ss([], [], [], np.eye(L.ninputs), ts)
    mag, phase, _ = (eye.feedback(L) - 0.5 * eye).frequency_response(w)
    M = (mag * np.exp(1j * phase)).transpose(2, 0, 1)
    sv = np.linalg.norm(M, ord=2, axis=(1, 2))
    ones = np.ones(L.ninputs, dtype=int)
    mu = 0.0
    for i in np.argsort(-sv):  # mu <= the largest singular value: stop once it cannot win
        if sv[i] <= mu:
            break
        mu = max(mu, float(slycot.ab13md(M[i], ones, 2 * ones)[0]))
    alpha = 1.0 / mu
    if alpha >= 2.0:
        return alpha, math.inf, 90.0
    return alpha, 20 * math.log10((2 + alpha) / (2 - alpha)), math.degrees(2 * math.atan(alpha / 2))


def _latency_margin(plant, controller, top):
    """Extra latency D beyond ``top`` such that every total latency in [0, top + D] is
    stable (so a shorter latency must be stable too); negative if not."""

    def stable(d: float) -> bool:
        return _rho(closed_loop(plant, controller, delay_ticks=d).A) < 1.0

    grid = np.unique(
        np.append(latency_grid(0.0, top + LATENCY_SCAN_MAX_TICKS, LATENCY_STEP_TICKS), top)
    )
    d = _first_unstable(stable, grid, iters=12)
    return math.inf if d is None else d - top


def offset_current(plant, controller, delay, offset_mps2: float, k_m: float):
    """(worst leg's steady current in A, worst channel) for ``offset_mps2`` on one sensor."""
    Aa, _, Bu, Ca, _ = sampled_plant(plant, controller.sample_time_s, delay)
    nu = len(LEG_FORCE)
    n = Aa.shape[0]
    P1 = Ca[:nu] @ np.linalg.solve(np.eye(n) - Aa, Bu)
    Ak, Bk, Ck, Dk = controller.A, controller.B, controller.C, controller.D
    K1 = Dk + (Ck @ np.linalg.solve(np.eye(Ak.shape[0]) - Ak, Bk) if Ak.size else 0.0)
    T = np.linalg.solve(np.eye(nu) - K1 @ P1, K1) * offset_mps2 / k_m  # A per channel
    per_channel = np.max(np.abs(T), axis=0)
    j = int(np.argmax(per_channel))
    return float(per_channel[j]), j


@dataclass(frozen=True)
class OffsetStep:
    """Peak leg current of the sampled loop's response to a step on one accelerometer."""

    peak_a: float
    channel: int  # the accelerometer stepped (0-based)
    leg: int  # the leg drawing the peak (0-based)
    at_s: float  # time of the peak after the step
    at_ticks: float  # the latency of the window where it is largest
    end_a: float  # largest leg current at the end of the horizon (what is left of it)


def offset_step(plant, controller, delay, offset_mps2: float, k_m: float) -> OffsetStep:
    """The largest |leg current| (A) over OFFSET_STEP_HORIZON_S after a step of
    ``offset_mps2`` on one accelerometer (worst channel and leg), linear and exact on the
    sampled loop: the reading the controller sees is y + n, n the step from tick 0, so
    ``X[k+1] = A X[k] + B_n n`` and ``u[k] = C_u X[k] + D_K n`` with the closed loop of
    :func:`closed_loop` (its state [plant, held commands, controller]) and B_n = [B_u D_K;
    B_K]. Every tick is evaluated; all six channels at once."""
    ts = controller.sample_time_s
    cl = closed_loop(plant, controller, delay_ticks=delay)
    _, _, Bu, _, _ = sampled_plant(plant, ts, delay)
    A = np.asarray(cl.A)
    Bn = np.vstack([Bu @ controller.D, controller.B]) * offset_mps2
    Cu = np.asarray(cl.C)[-len(LEG_FORCE) :]
    Du = controller.D * offset_mps2
    X = np.zeros((A.shape[0], Bn.shape[1]))
    peak = np.abs(Du)
    when = np.zeros(peak.shape, dtype=int)
    U = Du
    for k in range(1, max(2, round(OFFSET_STEP_HORIZON_S / ts))):
        X = A @ X + Bn
        U = np.abs(Cu @ X + Du)
        up = peak < U
        peak[up], when[up] = U[up], k
    leg, ch = np.unravel_index(int(np.argmax(peak)), peak.shape)
    return OffsetStep(
        float(peak[leg, ch] / k_m),
        int(ch),
        int(leg),
        float(when[leg, ch] * ts),
        float(delay),
        float(np.max(np.abs(U)) / k_m),
    )


def worst_offset_step(plant, controller, grid, offset_mps2: float, k_m: float) -> OffsetStep:
    """:func:`offset_step` at every latency of ``grid``; the largest."""
    steps = [offset_step(plant, controller, float(x), offset_mps2, k_m) for x in grid]
    return max(steps, key=lambda s: s.peak_a)


def _sample_figures(platform, controller, band_hz, nominal: float, s: Sample):
    """sweep_figures of one member of the tolerance set (a module-level function: the
    parallel workers receive it pickled)."""
    return sweep_figures(
        perturbed_plant(platform, s),
        controller,
        band_hz,
        max(0.0, nominal + s.latency_delta_ticks),
        actuator_gain=s.force_constant,
        sensor_gain=s.sensitivity,
    )


def robustness(
    platform: Platform,
    controller: ControllerFile,
    band_hz,
    nominal: float,
    t: Tolerances,
    runner: Runner | None = None,
) -> Robustness:
    """The corner + Monte Carlo sweep (see module docstring), run by ``runner`` (default:
    serial); the same figures however it runs."""
    horiz = np.array([*platform.payload_com_m[:2], 0.0])
    direction = horiz / np.linalg.norm(horiz) if np.any(horiz) else np.array([1.0, 0.0, 0.0])
    corners, mc = corner_samples(t, direction), monte_carlo_samples(t)
    fn = functools.partial(_sample_figures, platform, controller, band_hz, nominal)
    figures = (runner or Runner()).map(fn, [*corners, *mc], "tolerance sweep")
    red_a = np.array([f[0] for f in figures])
    st = np.array([f[1] < 1.0 for f in figures])
    cur = np.array([f[2] for f in figures])
    nc = len(corners)
    mc_red = red_a[nc:] if len(mc) else red_a
    mc_cur = cur[nc:] if len(mc) else cur
    return Robustness(
        corners=nc,
        monte_carlo=len(mc),
        stable_fraction=float(np.mean(st)),
        z_reduction_p5_db=float(np.percentile(mc_red, 5, method="inverted_cdf")),
        z_reduction_p50_db=float(np.percentile(mc_red, 50, method="inverted_cdf")),
        z_reduction_min_db=float(np.min(red_a)),
        corner_stable_fraction=float(np.mean(st[:nc])),
        peak_current_p95_a=float(np.percentile(mc_cur, 95, method="inverted_cdf")),
        peak_current_max_a=float(np.max(cur)),
    )


def compute_margins(
    plant: PlantFile,
    controller: ControllerFile,
    *,
    band_hz: tuple[float, float],
    requirements: Requirements,
    nominal_latency_ticks: float = 0.0,
    latency_window_ticks: tuple[float, float] | None = None,
    platform: Platform | None = None,
    tolerances: Tolerances | None = None,
    runner: Runner | None = None,
) -> Margins:
    """Every margin of ``controller`` on ``plant``, the worst over ``latency_window_ticks``
    (default: the nominal alone); the sweep only with a platform, run by ``runner``."""
    if controller.saturation is None:
        raise ValueError("the controller file has no saturation (k_M, current limit)")
    k_m = controller.saturation.force_constant_n_per_a
    limit = controller.saturation.current_limit_a
    d0 = nominal_latency_ticks
    window = (d0, d0) if latency_window_ticks is None else tuple(map(float, latency_window_ticks))
    grid = latency_grid(*window)
    rhos = [_rho(closed_loop(plant, controller, delay_ticks=x).A) for x in grid]
    i_rho = int(np.argmax(rhos))
    stable = rhos[i_rho] < 1.0
    at = dict.fromkeys(("gain_up", "gain_down", "disk"), float(grid[i_rho]))
    if stable:
        gains = [_gain_margins(plant, controller, x) for x in grid]
        up_db, at["gain_up"] = worst_over(
            lambda x: _gain_margins(plant, controller, x)[0], grid, [g[0] for g in gains]
        )
        down, at["gain_down"] = worst_over(
            lambda x: _gain_margins(plant, controller, x)[1],
            grid,
            [g[1] for g in gains],
            highest=True,
        )
        alpha, at["disk"] = worst_over(lambda x: disk_margin(plant, controller, x)[0], grid)
        _, dgm, dpm = disk_margin(plant, controller, at["disk"])
        lat = _latency_margin(plant, controller, window[1])
        red, _, current = sweep_figures(plant, controller, band_hz, d0)
    else:
        up_db, down, alpha, dgm, dpm, lat, red = 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -math.inf
        current = math.inf
    i_off, ch = offset_current(plant, controller, d0, requirements.offset_mps2, k_m)
    step = (
        worst_offset_step(plant, controller, grid, requirements.offset_mps2, k_m)
        if stable
        else None
    )
    rob = (
        robustness(platform, controller, band_hz, d0, tolerances, runner)
        if stable and platform is not None and tolerances is not None
        else None
    )
    m = Margins(
        nominal_latency_ticks=d0,
        stable=stable,
        spectral_radius=float(rhos[i_rho]),
        gain_up_db=up_db,
        gain_down_to=down,
        disk_margin=alpha,
        disk_gain_db=dgm,
        disk_phase_deg=dpm,
        latency_ticks=lat,
        offset_current_a=i_off,
        offset_channel=ch,
        current_limit_a=limit,
        z_reduction_db=red,
        peak_current_a=current,
        latency_window_ticks=window,
        window_points=len(grid),
        spectral_radius_at_ticks=float(grid[i_rho]),
        gain_up_at_ticks=at["gain_up"],
        gain_down_at_ticks=at["gain_down"],
        disk_at_ticks=at["disk"],
        offset_step=step,
        robustness=rob,
    )
    m.failures = failures(m, requirements)
    return m


def ticks_text(x: float) -> str:
    """A latency for the reports: 'N-' for the left limit at N whole periods."""
    k = round(x)
    if 0 < k - x <= 2 * LEFT_LIMIT_TICKS:
        return f"{k}-"
    return f"{x:.3f}".rstrip("0").rstrip(".") if x else "0"


def failures(m: Margins, r: Requirements) -> list[str]:
    """The requirements ``m`` misses, each as 'name: value vs required (where)'."""
    out = []
    if not m.stable:
        return [
            f"stability: the sampled loop is unstable at {ticks_text(m.spectral_radius_at_ticks)}"
            f" ticks (spectral radius {m.spectral_radius:.6f})"
        ]
    if m.gain_up_db < r.gain_margin_up_db:
        out.append(
            f"gain margin up: {m.gain_up_db:.2f} dB < {r.gain_margin_up_db:g} dB at "
            f"{ticks_text(m.gain_up_at_ticks)} ticks"
        )
    if m.gain_down_to > r.gain_down_to + 1e-12:
        out.append(
            f"gain margin down: unstable below x{m.gain_down_to:.3f} (need x{r.gain_down_to:g}) "
            f"at {ticks_text(m.gain_down_at_ticks)} ticks"
        )
    if m.latency_ticks < r.latency_ticks:
        out.append(
            f"latency: unstable at +{m.latency_ticks:.2f} ticks beyond the window's "
            f"{ticks_text(m.latency_window_ticks[1])} < {r.latency_ticks:g}"
        )
    lim = r.offset_current_fraction * m.current_limit_a
    if m.offset_current_a > lim:
        out.append(
            f"sensor offset: {r.offset_mps2:.4g} m/s^2 on leg{m.offset_channel + 1}_accel costs "
            f"{m.offset_current_a:.3f} A > {lim:.3f} A"
        )
    lim_step = r.offset_step_current_fraction * m.current_limit_a
    st = m.offset_step
    if st is not None and st.peak_a > lim_step:
        out.append(
            f"sensor offset step: {r.offset_mps2:.4g} m/s^2 on leg{st.channel + 1}_accel draws "
            f"{st.peak_a:.3f} A on leg {st.leg + 1} {st.at_s:.2f} s later > {lim_step:.3f} A "
            f"at {ticks_text(st.at_ticks)} ticks"
        )
    if m.disk_margin < r.disk_margin:
        out.append(
            f"disk margin: {m.disk_margin:.3f} < {r.disk_margin:g} at "
            f"{ticks_text(m.disk_at_ticks)} ticks"
        )
    if m.z_reduction_db < r.z_reduction_design_target_db:
        out.append(
            f"z reduction: {m.z_reduction_db:.2f} dB < the design target "
            f"{r.z_reduction_design_target_db:g} dB"
        )
    lim_nom = r.peak_current_nominal_fraction * m.current_limit_a
    if m.peak_current_a > lim_nom:
        out.append(
            f"peak current: {m.peak_current_a:.3f} A nominal > {lim_nom:.3f} A "
            f"({r.peak_current_nominal_fraction:g} x the limit)"
        )
    rb = m.robustness
    if rb is not None:
        if rb.stable_fraction < r.stable_fraction:
            out.append(
                f"robustness: {100 * rb.stable_fraction:.1f} % of the tolerance set stable "
                f"< {100 * r.stable_fraction:g} %"
            )
        if rb.z_reduction_p5_db < r.z_reduction_p5_design_target_db:
            out.append(
                f"robustness: z reduction p5 {rb.z_reduction_p5_db:.2f} dB < the design "
                f"target {r.z_reduction_p5_design_target_db:g} dB"
            )
        lim95 = r.peak_current_p95_fraction * m.current_limit_a
        if rb.peak_current_p95_a > lim95:
            out.append(
                f"robustness: peak current p95 {rb.peak_current_p95_a:.3f} A > {lim95:.3f} A "
                f"(max {rb.peak_current_max_a:.3f} A)"
            )
    return out


def table(m: Margins, r: Requirements) -> list[str]:
    """The margins as printed lines: figure, value, requirement, pass/FAIL, worst latency."""

    def row(name, value, req, ok, where=None):
        at = "" if where is None else f"  {ticks_text(where)}"
        return f"  {name:<34} {value:>16} {req:>16}  {'ok' if ok else 'FAIL':<4}{at}"

    def fmt(x, unit, prec=2):
        return ("inf" if x > 0 else "-inf") if not math.isfinite(x) else f"{x:.{prec}f}{unit}"

    def scanned(x, scan_max, unit):  # a scan that found no limit up to scan_max
        return f"> {scan_max:g} {unit} (scan)" if math.isinf(x) else fmt(x, f" {unit}")

    lim = r.offset_current_fraction * m.current_limit_a
    lo, hi = m.latency_window_ticks
    win = ticks_text(lo) if lo == hi else f"{ticks_text(lo)}-{ticks_text(hi)}"
    nom = ticks_text(m.nominal_latency_ticks)
    lines = [
        f"margins (sampled loop; worst over the latency window {win} ticks, {m.window_points} "
        f"points <= {LATENCY_GRID_TICKS:g} apart, refined; nominal {nom}):",
        f"  {'figure':<34} {'value':>16} {'required':>16}        worst at (ticks)",
        row(
            "stable",
            f"rho {m.spectral_radius:.6f}",
            "rho < 1",
            m.stable,
            m.spectral_radius_at_ticks,
        ),
        row(
            "uniform gain margin up",
            scanned(m.gain_up_db, GAIN_SCAN_MAX_DB, "dB"),
            f">= {r.gain_margin_up_db:g} dB",
            m.gain_up_db >= r.gain_margin_up_db,
            m.gain_up_at_ticks,
        ),
        row(
            "uniform gain margin down (stable to)",
            f"x{m.gain_down_to:.3f}",
            f"x{r.gain_down_to:g}",
            m.gain_down_to <= r.gain_down_to + 1e-12,
            m.gain_down_at_ticks,
        ),
        row(
            "disk margin alpha (6 legs at once)",
            f"{m.disk_margin:.3f}",
            f">= {r.disk_margin:g}",
            m.disk_margin >= r.disk_margin,
            m.disk_at_ticks,
        ),
        row(
            "  disk gain / phase margin",
            f"{m.disk_gain_db:.2f} dB/{m.disk_phase_deg:.1f}deg",
            "",
            True,
        ),
        row(
            f"extra latency beyond {ticks_text(hi)} ticks",
            scanned(m.latency_ticks, LATENCY_SCAN_MAX_TICKS, "ticks"),
            f">= {r.latency_ticks:g} ticks",
            m.latency_ticks >= r.latency_ticks,
        ),
        row(
            f"{r.offset_mps2 / G_MPS2 * 1000:g} mg offset, one sensor",
            f"{m.offset_current_a:.4f} A",
            f"<= {lim:.3f} A",
            m.offset_current_a <= lim,
        ),
    ]
    st = m.offset_step
    if st is not None:
        lim_step = r.offset_step_current_fraction * m.current_limit_a
        lines.append(
            row(
                f"  as a step: peak, leg {st.leg + 1} at {st.at_s:.2f} s",
                f"{st.peak_a:.3f} A",
                f"<= {lim_step:.3f} A",
                st.peak_a <= lim_step,
                st.at_ticks,
            )
        )
    lines += [
        row(
            "z reduction vs undamped (nominal)",
            fmt(m.z_reduction_db, " dB"),
            f">= {r.z_reduction_design_target_db:g} dB",
            m.z_reduction_db >= r.z_reduction_design_target_db,
        ),
        row(
            f"peak leg current, {EXCITATION_MPS2:g} m/s^2 sweep",
            f"{m.peak_current_a:.3f} A",
            f"<= {r.peak_current_nominal_fraction * m.current_limit_a:.3f} A",
            m.peak_current_a <= r.peak_current_nominal_fraction * m.current_limit_a,
        ),
    ]
    rb = m.robustness
    if rb is not None:
        n = rb.corners + rb.monte_carlo
        lines += [
            row(
                f"tolerance set stable ({n} samples)",
                f"{100 * rb.stable_fraction:.1f} %",
                f">= {100 * r.stable_fraction:g} %",
                rb.stable_fraction >= r.stable_fraction,
            ),
            row(
                "  z reduction p5 / p50",
                f"{rb.z_reduction_p5_db:.2f}/{rb.z_reduction_p50_db:.2f} dB",
                f"p5 >= {r.z_reduction_p5_design_target_db:g} dB",
                rb.z_reduction_p5_db >= r.z_reduction_p5_design_target_db,
            ),
            row(
                "  peak leg current p95 / max",
                f"{rb.peak_current_p95_a:.3f}/{rb.peak_current_max_a:.3f} A",
                f"p95 <= {r.peak_current_p95_fraction * m.current_limit_a:.3f} A",
                rb.peak_current_p95_a <= r.peak_current_p95_fraction * m.current_limit_a,
            ),
        ]
    return lines
