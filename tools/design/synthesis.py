"""H-infinity synthesis of the isolation controller (paper §3), reduction and discretization.

Generalized plant (eq. 31, with the weights placed as in the paper's Figure 4)::

    inputs  w (external wrench on the payload, 6, weighted by Wd = I),
            n (sensor noise, 6, through Wn),
            u (leg forces, 6)
    outputs z1 = W1 a           a = task-space payload acceleration (eq. 26)
            z2 = Wu u
            y  = H_p^T a + Wn n  (the leg accelerometers, eq. 27/30)

``control.hinfsyn`` gives K with u = K y (python-control's lft convention), which is
exactly the sign stored in the controller file. The full-order K is then reduced:
modes faster than ``fast_limit`` (numerical by-products of the synthesis, far above the
loop's Nyquist rate) are residualized, any unstable part is kept whole, and the stable
part is balanced-truncated (Hankel singular values). Tustin (prewarped) or ZOH
discretization at the loop rate follows, and the checks of :func:`check_controller`
run before anything is written.

Size: the settings, the generalized plant, the reduction and the closed-loop figures are
one pipeline over the same matrices and weight types.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.linalg

from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import (
    AXES,
    LEG_FORCE,
    PLANT_BASE_Z,
    PLANT_OUTPUTS,
    index_of,
)
from hilrt.rt.formats.ssfile import PlantFile
from hilrt.rt.validate import finite_number, number, positive
from hilrt.tools.design.freqresp import Peak, peak, peak_of, points, response
from hilrt.tools.design.platform import Platform
from hilrt.tools.design.stewart import jacobian

WEIGHT_NAMES = ("W1", "Wu", "Wn")
DISCRETIZATIONS = ("tustin", "zoh")
BASE_Z = PLANT_BASE_Z
PAYLOAD = index_of(PLANT_OUTPUTS, tuple(s for s in PLANT_OUTPUTS if s.name.startswith("payload")))
BASE = slice(0, 3)
WRENCH = slice(3, 9)
DISTURBANCES = ("wrench", "base_acceleration")
FORCE = slice(9, 15)


@dataclass(frozen=True)
class Weight:
    """A SISO weight num(s)/den(s) (coefficients, highest power first), times I6."""

    num: tuple[float, ...]
    den: tuple[float, ...]

    def describe(self) -> str:
        return f"({_poly(self.num)})/({_poly(self.den)}) * I6"

    def ss(self):
        import control

        return control.ss(control.tf(list(self.num), list(self.den)))


def _poly(c: tuple[float, ...]) -> str:
    n = len(c) - 1
    terms = []
    for i, v in enumerate(c):
        p = n - i
        terms.append(f"{v:g}" + ("" if p == 0 else "s" if p == 1 else f"s^{p}"))
    return " + ".join(terms)


@dataclass(frozen=True)
class SynthesisSettings:
    """The ``synthesis:`` section of the platform file, validated."""

    weights: dict[str, Weight]
    disturbance_weight: float
    band_hz: tuple[float, float]
    rate_hz: float
    discretization: str
    prewarp_hz: float
    order: int | None  # None = auto
    weights_name: str = "file"
    """Which set ``weights`` is: 'file' (synthesis.weights) or 'paper' (paper_weights)."""
    paper_weights: tuple[dict[str, Weight], float] | None = None
    """The paper's set (synthesis.paper_weights: W1, Wu, Wn, Wd), when the file has it."""
    sensor_high_pass_hz: float | None = None
    """Corner of the first-order high-pass on each measured acceleration, folded into the
    controller (None: none). Removes the controller's DC gain from sensor offsets."""
    actuation_latency_ticks: dict[float, float] = field(default_factory=dict)
    """Nominal extra actuation latency (periods) of the loop, by loop rate in Hz (0 if absent)."""
    actuation_latency_window_ticks: dict[float, tuple[float, float]] = field(default_factory=dict)
    """Declared window [low, high] of the actuation latency (periods) by loop rate in Hz, the
    nominal inside it; the margin requirements hold over all of it (absent: the nominal)."""
    disturbance: str = "wrench"
    """The generalized plant's disturbance w: 'wrench' (external wrench on the payload, the
    paper's eq. 24) or 'base_acceleration' (the shaker's, 3 axes; z1 weighs the payload's
    absolute acceleration)."""
    design_for_latency: bool = True
    """Put the nominal latency into the generalized plant's delay model (the paper's set:
    False, one period as the paper-era design had; the checks use the latency either way)."""
    gain_backoff: dict[float, float] = field(default_factory=dict)
    """Divisor of the final controller's output, by loop rate in Hz (1 if absent): trades
    z reduction for gain, latency and disk margin at a known, uniform rate."""
    weights_by_rate: dict[float, dict[str, Weight]] = field(default_factory=dict)
    """Weights that replace those of ``weights`` at one loop rate (Hz), by name."""

    def at_rate(self) -> SynthesisSettings:
        """The settings with ``weights_by_rate`` of ``rate_hz`` in ``weights`` (the file's
        set only; the paper's set has none)."""
        own = self.weights_by_rate.get(float(self.rate_hz))
        return replace(self, weights={**self.weights, **own}) if own else self

    @property
    def backoff(self) -> float:
        """The gain backoff at ``rate_hz`` (1 when not declared)."""
        return float(self.gain_backoff.get(float(self.rate_hz), 1.0))

    @property
    def latency_ticks(self) -> float:
        """The nominal actuation latency at ``rate_hz`` (0 when not declared)."""
        return float(self.actuation_latency_ticks.get(float(self.rate_hz), 0.0))

    @property
    def latency_window(self) -> tuple[float, float]:
        """The declared latency window at ``rate_hz`` (the nominal alone when not declared)."""
        d = self.latency_ticks
        return self.actuation_latency_window_ticks.get(float(self.rate_hz), (d, d))

    def with_weights(self, name: str, source: str | None) -> SynthesisSettings:
        """The settings with weight set ``name`` ('file' or 'paper') selected."""
        if name == "file":
            return self
        if name != "paper":
            raise InputError(None, "--weights", f"must be 'file' or 'paper', got {name!r}")
        if self.paper_weights is None:
            raise InputError(
                source, "synthesis.paper_weights", "missing (needed by --weights paper)"
            )
        w, wd = self.paper_weights
        return replace(
            self,
            weights=w,
            disturbance_weight=wd,
            weights_name="paper",
            disturbance="wrench",
            sensor_high_pass_hz=None,
            gain_backoff={},
            weights_by_rate={},
            design_for_latency=False,
        )

    def provenance(self) -> dict[str, Any]:
        w = {k: v.describe() for k, v in self.weights.items()}
        w["Wd"] = f"{self.disturbance_weight:g} * I"
        w["disturbance"] = self.disturbance
        w["set"] = self.weights_name
        return w


def _parse_weight(w, source: str | None, at: str) -> Weight:
    """One SISO weight {num, den}: finite, stable, biproper with a non-zero HF gain."""
    if not isinstance(w, Mapping):
        raise InputError(source, at, "needs {num: [...], den: [...]}")
    try:
        num = tuple(float(v) for v in w.get("num"))
        den = tuple(float(v) for v in w.get("den"))
    except (TypeError, ValueError):
        raise InputError(source, at, "num and den must be lists of numbers") from None
    if not num or not den or not all(map(math.isfinite, num + den)) or den[0] == 0:
        raise InputError(source, at, "num/den must be finite with a non-zero leading den")
    if len(num) > len(den):
        raise InputError(source, at, "must be proper (num degree <= den degree)")
    if np.any(np.roots(den).real >= 0):
        raise InputError(source, at, "weight must be stable (den roots in the left half)")
    if len(num) != len(den) or num[0] == 0:
        raise InputError(
            source, at, "needs a non-zero high-frequency gain (hinfsyn's rank conditions)"
        )
    return Weight(num, den)


def _parse_weights(wsec, source: str | None, where: str) -> tuple[dict[str, Weight], float]:
    """W1, Wu, Wn (SISO rational, times I6) and the scalar Wd of one weight set."""
    if not isinstance(wsec, Mapping):
        raise InputError(source, where, "missing mapping of W1, Wu, Wn, Wd")
    weights = {
        name: _parse_weight(wsec.get(name), source, f"{where}.{name}") for name in WEIGHT_NAMES
    }
    return weights, positive(wsec.get("Wd", 1.0), source, f"{where}.Wd")


def _weights_by_rate(sec, source: str | None) -> dict[float, dict[str, Weight]]:
    """``weights_by_rate``: {rate_hz: {W1 | Wu | Wn: {num, den}, ...}}."""
    out = {}
    for rr, v, where in _rate_items(sec, "weights_by_rate", source, "a mapping of W1, Wu, Wn"):
        if not isinstance(v, Mapping) or not v or not set(v) <= set(WEIGHT_NAMES):
            raise InputError(source, where, f"needs rate > 0 and some of {', '.join(WEIGHT_NAMES)}")
        out[rr] = {k: _parse_weight(w, source, f"{where}.{k}") for k, w in v.items()}
    return out


def parse_settings(platform_data: Mapping[str, Any], source: str | None) -> SynthesisSettings:
    """Validate the synthesis section (weights, band, rate, discretization, order)."""
    sec = platform_data.get("synthesis")
    if not isinstance(sec, Mapping):
        raise InputError(source, "synthesis", "missing section")
    weights, wd = _parse_weights(sec.get("weights"), source, "synthesis.weights")
    paper = (
        _parse_weights(sec["paper_weights"], source, "synthesis.paper_weights")
        if "paper_weights" in sec
        else None
    )
    dist = sec.get("disturbance", "wrench")
    if dist not in DISTURBANCES:
        raise InputError(source, "synthesis.disturbance", f"must be one of {DISTURBANCES}")
    hp = sec.get("sensor_high_pass_hz")
    if hp is not None:
        hp = positive(hp, source, "synthesis.sensor_high_pass_hz")
    latency = _by_rate(sec, "actuation_latency_ticks", source, 0.0, 10.0)
    window = _windows_by_rate(sec, latency, source)
    backoff = _by_rate(sec, "gain_backoff", source, 1.0, 100.0)
    by_rate = _weights_by_rate(sec, source)
    band = sec.get("band_hz", [5.0, 100.0])
    if not isinstance(band, list) or len(band) != 2:
        raise InputError(source, "synthesis.band_hz", f"must be [low, high] in Hz, got {band!r}")
    low = positive(band[0], source, "synthesis.band_hz[0]")
    number(band[1], source, "synthesis.band_hz[1]", lo=low, lo_open=True)
    rate = finite_number(sec.get("rate_hz", 5000.0), source, "synthesis.rate_hz", "a number")
    method = sec.get("discretization", "tustin")
    if method not in DISCRETIZATIONS:
        raise InputError(source, "synthesis.discretization", f"must be one of {DISCRETIZATIONS}")
    prewarp = positive(sec.get("prewarp_hz", 14.5), source, "synthesis.prewarp_hz")
    order = sec.get("order", "auto")
    if order != "auto":
        order = number(
            order, source, "synthesis.order", lo=1, integer=True, what="'auto' or an integer"
        )
    return SynthesisSettings(
        weights=weights,
        disturbance_weight=wd,
        band_hz=(float(band[0]), float(band[1])),
        rate_hz=rate,
        discretization=method,
        prewarp_hz=float(prewarp),
        order=None if order == "auto" else int(order),
        paper_weights=paper,
        sensor_high_pass_hz=hp,
        disturbance=dist,
        actuation_latency_ticks=latency,
        actuation_latency_window_ticks=window,
        gain_backoff=backoff,
        weights_by_rate=by_rate,
    )


def _rate_items(sec, key: str, source: str | None, what: str):
    """(rate_hz > 0, value, field name) of each entry of the ``{rate_hz: value}`` mapping
    ``synthesis.KEY``; ``what`` describes the value for the error."""
    raw = sec.get(key, {})
    if not isinstance(raw, Mapping):
        raise InputError(source, f"synthesis.{key}", f"must map rate_hz: {what}")
    for r, v in raw.items():
        where = f"synthesis.{key}.{r}"
        rr = finite_number(r, source, where, "a rate in Hz")
        if rr <= 0:
            raise InputError(source, where, f"needs rate > 0 and {what}")
        yield rr, v, where


def _by_rate(sec, key: str, source: str | None, lo: float, hi: float) -> dict[float, float]:
    """A ``{rate_hz: value}`` mapping of the synthesis section, each value in [lo, hi]."""
    out = {}
    for rr, v, where in _rate_items(sec, key, source, f"{lo:g} <= value <= {hi:g}"):
        vv = finite_number(v, source, where, "a number")
        if not lo <= vv <= hi:
            raise InputError(source, where, f"needs rate > 0 and {lo:g} <= value <= {hi:g}")
        out[rr] = vv
    return out


def _windows_by_rate(sec, nominal: dict[float, float], source: str | None):
    """``actuation_latency_window_ticks``: {rate_hz: [low, high]}, 0 <= low <= nominal <= high."""
    out = {}
    key = "actuation_latency_window_ticks"
    for rr, v, where in _rate_items(sec, key, source, "[low, high] in periods"):
        if not (isinstance(v, list) and len(v) == 2):
            raise InputError(source, where, "needs rate > 0 and [low, high] in periods")
        lo, hi = (finite_number(x, source, where, "a number") for x in v)
        d = nominal.get(rr, 0.0)
        if not 0.0 <= lo <= d <= hi <= 10.0:
            raise InputError(
                source, where, f"needs 0 <= low <= nominal ({d:g}) <= high <= 10, got {v!r}"
            )
        out[rr] = (float(lo), float(hi))
    return out


def check_rate(
    rate_hz: float, band_hz: tuple[float, float], source: str | None, field: str
) -> None:
    """The loop rate must be at least twice the band's upper edge, and one the loop runs
    (at most MAX_RATE_HZ)."""
    from hilrt.rt.formats.runconfig import MAX_RATE_HZ

    if rate_hz > MAX_RATE_HZ:
        raise InputError(
            source, field, f"rate {rate_hz:g} Hz is above the loop's largest, {MAX_RATE_HZ:g} Hz"
        )
    if not math.isfinite(rate_hz) or rate_hz < 2 * band_hz[1]:
        raise InputError(
            source,
            field,
            f"rate {rate_hz:g} Hz is below twice the band's upper edge ({2 * band_hz[1]:g} Hz)",
        )


# ---------------------------------------------------------------- generalized plant


def _repeat(weight: Weight, scale: float = 1.0):
    w = weight.ss()
    eye = np.eye(6)
    return (
        np.kron(eye, w.A),
        np.kron(eye, w.B),
        np.kron(eye, w.C) * scale,
        np.kron(eye, w.D) * scale,
    )


def pade(delay_s: float) -> tuple[float, float, float, float]:
    """First-order Pade all-pass (1 - s T/2) / (1 + s T/2) as scalar (a, b, c, d)."""
    return -2.0 / delay_s, 1.0, 4.0 / delay_s, -1.0


def with_input_delay(plant: PlantFile, delay_s: float) -> PlantFile:
    """``plant`` with :func:`pade` of ``delay_s`` on each leg-force input (6 more states).

    The continuous design model the synthesis sees; the checks that matter run on the
    exact sampled loop (``rt.sampled``).
    """
    if delay_s <= 0:
        return plant
    ad, bd, cd, dd = pade(delay_s)
    A, B, C, D = plant.A, plant.B, plant.C, plant.D
    n = A.shape[0]
    Bu, Du = B[:, FORCE], D[:, FORCE]
    A2 = np.block([[A, Bu * cd], [np.zeros((6, n)), ad * np.eye(6)]])
    B2 = np.vstack([B, np.zeros((6, B.shape[1]))])
    B2[:n, FORCE], B2[n:, FORCE] = Bu * dd, bd * np.eye(6)
    C2 = np.hstack([C, Du * cd])
    D2 = D.copy()
    D2[:, FORCE] = Du * dd
    return replace(plant, A=A2, B=B2, C=C2, D=D2)


def generalized_plant(
    platform: Platform, plant: PlantFile, settings: SynthesisSettings, delay_s: float = 0.0
):
    """G_aug of eq. 31 as a python-control StateSpace (inputs [w, n, u], outputs [z1, z2, y]).

    ``delay_s`` > 0 puts a Pade approximation of the loop's actuation delay between u and
    the plant (not in z2 = Wu u), so the controller is designed for the sampled loop.
    """
    import control

    A, B = plant.A, plant.B
    n = A.shape[0]
    Ca, Da = A[n // 2 :], B[n // 2 :]  # task-space acceleration a = q''
    wd = settings.disturbance_weight
    if settings.disturbance == "base_acceleration":
        # w = base acceleration (3): a = q'' + S a_b is the payload's absolute task-space
        # acceleration (S = [E3; 0]: the base translates); y = H_p^T a as before (eq. 27).
        S = np.vstack([np.eye(3), np.zeros((3, 3))])
        Bw, Dw = B[:, BASE] * wd, (Da[:, BASE] + S) * wd
    else:
        Bw, Dw = B[:, WRENCH] * wd, Da[:, WRENCH] * wd
    nw = Bw.shape[1]
    Bu, Du = B[:, FORCE], Da[:, FORCE]
    if delay_s > 0:
        # The loop's actuation delay on each leg force: states xd, ud = cd xd + dd u.
        ad, bd, cd, dd = pade(delay_s)
        A = np.block([[A, Bu * cd], [np.zeros((6, n)), ad * np.eye(6)]])
        Ca = np.hstack([Ca, Du * cd])
        Bw = np.vstack([Bw, np.zeros((6, nw))])
        Bu = np.vstack([Bu * dd, bd * np.eye(6)])
        Du = Du * dd
        n = n + 6
    H = jacobian(platform)
    A1, B1, C1, D1 = _repeat(settings.weights["W1"])
    Au, Bu_, Cu, Du_ = _repeat(settings.weights["Wu"])
    An, Bn, Cn, Dn = _repeat(settings.weights["Wn"])
    n1, nu = A1.shape[0], Au.shape[0]
    i1, iu, i_n = n, n + n1, n + n1 + nu
    AP = scipy.linalg.block_diag(A, A1, Au, An)
    AP[i1:iu, :n] = B1 @ Ca
    W, N, U = slice(0, nw), slice(nw, nw + 6), slice(nw + 6, nw + 12)
    BP = np.zeros((AP.shape[0], nw + 12))
    BP[:n, W], BP[:n, U] = Bw, Bu
    BP[i1:iu, W], BP[i1:iu, U] = B1 @ Dw, B1 @ Du
    BP[iu:i_n, U] = Bu_
    BP[i_n:, N] = Bn
    CP = np.zeros((18, AP.shape[0]))
    DP = np.zeros((18, nw + 12))
    CP[:6, :n], CP[:6, i1:iu] = D1 @ Ca, C1
    DP[:6, W], DP[:6, U] = D1 @ Dw, D1 @ Du
    CP[6:12, iu:i_n], DP[6:12, U] = Cu, Du_
    CP[12:, :n], CP[12:, i_n:] = H.T @ Ca, Cn
    DP[12:, W], DP[12:, N], DP[12:, U] = H.T @ Dw, Dn, H.T @ Du
    return control.ss(AP, BP, CP, DP)


def synthesize(P, source: str | None = None):
    """(K, gamma) from control.hinfsyn with 6 measurements and 6 controls."""
    import control

    try:
        K, _cl, gamma, _rcond = control.hinfsyn(P, 6, 6)
    except Exception as exc:  # slycot raises ArithmeticError/ValueError subclasses
        msg = " ".join(str(exc).split())[:300]
        raise InputError(
            source, "synthesis.weights", f"H-infinity synthesis failed: {msg}"
        ) from None
    gamma = float(gamma)
    if not math.isfinite(gamma):
        raise InputError(source, "synthesis.weights", "H-infinity synthesis gave no finite gamma")
    return K, gamma


# ---------------------------------------------------------------- reduction


def split_modes(A, B, C, keep):
    """Block-diagonalize (A, B, C) into the modes where ``keep(eig)`` and the rest.

    Returns ((A1, B1, C1), (A2, B2, C2)) with A1 holding the kept eigenvalues, via an
    ordered real Schur form and a Sylvester equation (no eigenvector inversion).
    """
    T, Z, k = scipy.linalg.schur(A, output="real", sort=keep)
    n = A.shape[0]
    T11, T12, T22 = T[:k, :k], T[:k, k:], T[k:, k:]
    X = scipy.linalg.solve_sylvester(T11, -T22, -T12) if 0 < k < n else np.zeros((k, n - k))
    # [I X; 0 I]^-1 T [I X; 0 I] = blockdiag(T11, T22)
    Bz, Cz = Z.T @ B, C @ Z
    B1 = Bz[:k] - X @ Bz[k:]
    B2 = Bz[k:]
    C1 = Cz[:, :k]
    C2 = Cz[:, :k] @ X + Cz[:, k:]
    return (T11, B1, C1), (T22, B2, C2)


@dataclass
class Reduction:
    """Result of :func:`reduce_controller` (continuous, u = K y)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    full_order: int
    residualized_fast_modes: int
    unstable_modes: int
    hankel_singular_values: np.ndarray
    order: int


def residualize_fast(K, limit_rad_s: float):
    """(A, B, C, D) of ``K`` with its modes of |lambda| >= ``limit_rad_s`` residualized.

    Those modes' DC contribution -C_f A_f^-1 B_f moves into D (exact at DC, and at every
    frequency far below the removed modes). hinfsyn's K carries by-products up to 1e12
    rad/s; left in, they make the eigenvalues of a closed loop around it meaningless.
    """
    A, B, C, D = (np.asarray(m, dtype=float) for m in (K.A, K.B, K.C, K.D))
    (As, Bs, Cs), (Af, Bf, Cf) = split_modes(
        A, B, C, lambda re, im: math.hypot(re, im) < limit_rad_s
    )
    D = D - Cf @ np.linalg.solve(Af, Bf) if Af.size else D.copy()
    return As, Bs, Cs, D


def reduce_controller(K, order: int, fast_limit_rad_s: float) -> Reduction:
    """Residualize fast modes, keep unstable modes, balanced-truncate the stable rest to ``order``.

    The stable part goes through SLICOT AB09AD (square-root balanced truncation with
    scaling, via slycot), which also returns its Hankel singular values, real and
    non-negative even for badly scaled realizations.
    """
    import slycot

    full = K.A.shape[0]
    As, Bs, Cs, D = residualize_fast(K, fast_limit_rad_s)
    (Ast, Bst, Cst), (Au, Bu, Cu) = split_modes(As, Bs, Cs, lambda re, im: re < 0)
    n_fast, n_unst, n_st = full - As.shape[0], Au.shape[0], Ast.shape[0]
    keep = order - n_unst
    if keep < 0:
        raise ValueError(f"order {order} is below the {n_unst} unstable controller modes")
    keep = min(keep, n_st)
    m, p = Bst.shape[1], Cst.shape[0]
    nr, Ar, Br, Cr, hsv = slycot.ab09ad("C", "B", "S", n_st, m, p, Ast, Bst, Cst, nr=keep, tol=0.0)
    hsv = np.asarray(hsv, dtype=float)
    if not np.all(np.isfinite(hsv)) or np.any(hsv < 0):
        raise ArithmeticError("non-finite Hankel singular values")
    Ar, Br, Cr = Ar[:nr, :nr], Br[:nr], Cr[:, :nr]
    Ar = scipy.linalg.block_diag(Ar, Au)
    Br = np.vstack([Br, Bu])
    Cr = np.hstack([Cr, Cu])
    return Reduction(Ar, Br, Cr, D, full, n_fast, n_unst, hsv, Ar.shape[0])


def discretize(A, B, C, D, ts_s: float, method: str, prewarp_hz: float):
    """Discrete (A, B, C, D) of a continuous controller: prewarped Tustin or ZOH."""
    import control

    sys = control.ss(A, B, C, D)
    if method == "tustin":
        d = control.sample_system(
            sys, ts_s, method="bilinear", prewarp_frequency=2 * math.pi * prewarp_hz
        )
    else:
        d = control.sample_system(sys, ts_s, method="zoh")
    return d.A, d.B, d.C, d.D


def fold_sensor_high_pass(
    A, B, C, D, ts_s: float, corner_hz: float, method: str, prewarp_hz: float
):
    """The discrete controller K(z) HP(z) I6 (the high-pass acts first, on each input y_i).

    HP(s) = s / (s + 2 pi corner_hz), discretized like the controller: its zero stays
    exactly at z = 1 (both methods), so the folded controller has zero DC gain and a
    constant sensor offset costs no steady-state current.
    """
    wc = 2 * math.pi * corner_hz
    a, b, c, d = (
        float(np.asarray(m).item())
        for m in discretize([[-wc]], [[1.0]], [[-wc]], [[1.0]], ts_s, method, prewarp_hz)
    )
    nk, ny = A.shape[0], B.shape[1]
    eye = np.eye(ny)
    # xh+ = a xh + b y;  yh = c xh + d y;  xk+ = A xk + B yh;  u = C xk + D yh
    Af = np.block([[a * eye, np.zeros((ny, nk))], [B * c, A]])
    Bf = np.vstack([b * eye, B * d])
    Cf = np.hstack([D * c, C])
    Df = D * d
    return Af, Bf, Cf, Df


# ---------------------------------------------------------------- closed-loop analysis


def continuous_closed_loop(plant: PlantFile, A, B, C, D):
    """(Acl, Bcl, Ccl, Dcl) of plant + continuous controller u = K y; in w (9), out [y_all; u]."""
    Ap, Bp, Cp, Dp = plant.A, plant.B, plant.C, plant.D
    Cy, Dyw, Dyu = Cp[:6], Dp[:6, :9], Dp[:6, FORCE]
    E = np.linalg.inv(np.eye(6) - D @ Dyu)
    Ux, Uk, Uw = E @ D @ Cy, E @ C, E @ D @ Dyw
    Bw, Bu = Bp[:, :9], Bp[:, FORCE]
    Acl = np.block([[Ap + Bu @ Ux, Bu @ Uk], [B @ (Cy + Dyu @ Ux), A + B @ Dyu @ Uk]])
    Bcl = np.vstack([Bw + Bu @ Uw, B @ (Dyw + Dyu @ Uw)])
    Ccl = np.vstack([np.hstack([Cp + Dp[:, FORCE] @ Ux, Dp[:, FORCE] @ Uk]), np.hstack([Ux, Uk])])
    Dcl = np.vstack([Dp[:, :9] + Dp[:, FORCE] @ Uw, Uw])
    return Acl, Bcl, Ccl, Dcl


@dataclass
class LoopFigures:
    """Peaks under vertical base excitation: per payload axis (m/s^2 per m/s^2) and per leg (N)."""

    payload: list[Peak]
    leg_force: list[Peak] = field(default_factory=list)

    def magnification_db(self) -> list[float]:
        return [p.db for p in self.payload]


def loop_gain_function(plant: PlantFile, controller=None, dt_s: float = 0.0):
    """f_hz -> |response| (n_out_plant + 6) x len(f) from base_accel_z, loop closed or open.

    ``controller`` is (A, B, C, D) with u = K y, continuous (dt_s = 0) or a discrete
    system evaluated with the sampled plant (rt.sampled.closed_loop semantics are
    used instead when dt_s > 0 — pass the sampled closed loop as ``plant`` then). The
    continuous loop is formed in the frequency domain, y = G_yw w + G_yu u, u = K y,
    so a badly scaled controller realization cannot spoil the result.
    """
    Ap, Bp, Cp, Dp = plant.A, plant.B, plant.C, plant.D
    cols = [BASE_Z, *range(FORCE.start, FORCE.stop)]

    def gains(f: np.ndarray) -> np.ndarray:
        s = points(f, dt_s)
        G = response(Ap, Bp[:, cols], Cp, Dp[:, cols], s)  # n_out x 7 x F
        gw, gu = G[:, 0, :], G[:, 1:, :]
        if controller is None:
            return np.abs(np.vstack([gw, np.zeros((6, len(f)))]))
        Kf = response(*controller, s)  # 6 x 6 x F
        out = np.empty((G.shape[0] + 6, len(f)))
        eye = np.eye(6)
        for k in range(len(f)):
            Gyu, Gyw = gu[:6, :, k], gw[:6, k]
            u = np.linalg.solve(eye - Kf[:, :, k] @ Gyu, Kf[:, :, k] @ Gyw)
            out[:-6, k] = np.abs(gw[:, k] + gu[:, :, k] @ u)
            out[-6:, k] = np.abs(u)
        return out

    return gains


def vertical_figures(
    plant: PlantFile, controller=None, band_hz=(5.0, 100.0), with_forces: bool = False
) -> LoopFigures:
    """Peaks from base_accel_z to payload x, y, z (and leg forces) of the continuous loop."""
    gains = loop_gain_function(plant, controller)
    lo, hi = band_hz
    pay = [peak_of(lambda f, i=i: gains(f)[PAYLOAD.start + i], lo, hi) for i in range(len(AXES))]
    n_out = len(PLANT_OUTPUTS)
    forces = (
        [peak_of(lambda f, i=i: gains(f)[n_out + i], lo, hi) for i in range(len(LEG_FORCE))]
        if with_forces and controller is not None
        else []
    )
    return LoopFigures(pay, forces)


def sampled_figures(sampled, band_hz, dt_s: float) -> LoopFigures:
    """Peaks of the sampled closed loop (rt.sampled.closed_loop) from base_accel_z."""
    lo, hi = band_hz
    A, B, C, D = sampled.A, sampled.B, sampled.C, sampled.D
    n_out = len(PLANT_OUTPUTS)
    pay = [peak(A, B, C, D, PAYLOAD.start + i, BASE_Z, lo, hi, dt_s) for i in range(len(AXES))]
    forces = [peak(A, B, C, D, n_out + i, BASE_Z, lo, hi, dt_s) for i in range(len(LEG_FORCE))]
    return LoopFigures(pay, forces)


def closed_loop_stable(Acl: np.ndarray, dt_s: float = 0.0) -> bool:
    ev = np.linalg.eigvals(Acl)
    return bool(np.max(np.abs(ev)) < 1.0) if dt_s else bool(np.max(ev.real) < 0.0)
