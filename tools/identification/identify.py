"""`hilrt identify`: FRFs of the rig from identification logs, and the fits to them.

Data (hilrt.rt.signals.testsignal, log schema v3): per tick the leg accelerometers y (6),
the leg force actually commanded u = current_cmd_a * k_M (the controller file's k_M,
N), the test force r = ``test_force_n`` (6) and the base accelerometers b (3). Only the
steady part is used: output scale 1, no fault, after the test signal's start, ramp and
``settle_s``. The base acceleration enters along its principal directions with energy
(a single-axis shaker gives one base input; none at all, and the accelerometer
sensitivities are not identifiable, so they are held at 1).

Estimation (hilrt.tools.identification.frf): x = [u; b], instruments z = [r; b]; per
frequency band of ``len(legs)`` bins (each leg excited once per band by the zippered
multisine; a stepped sine: each stepped frequency's bin alone, every leg having dwelt on it in turn)
G_IV = S_yz S_xz^-1 - the indirect estimate, unbiased in closed loop, equal to H1 in
open loop; H1 = S_yx S_xx^-1 and H2 of the force block (base conditioned out) beside it;
the multiple coherence of each leg accelerometer.

Physical fit (hilrt.tools.identification.rigmodel): least squares over every bin of the band of the
equation error ``(S_yz - G(theta) S_xz) / sigma`` with ``sigma^2 = S_vv,i S_zz,jj / n_seg``
(the estimator's noise variance: the weight is the coherence's gamma^2 / (1 - gamma^2)),
theta = per-leg stiffness, one leg damping, payload CoM, per-leg actuator gain, per-leg
accelerometer sensitivity; the noise spectrum S_vv is re-estimated once with the fitted
model. Uncertainties: the Gauss-Newton covariance scaled by the reduced chi^2.

Black box (hilrt.tools.identification.subspace): frequency-domain subspace fits of growing
order to the IV FRF; the smallest order within 5 points of the best fit percentage is reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.optimize
import yaml

from hilrt.rt.core.supervisor import ACTIVE
from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import LEG_ACCEL, PAYLOAD_ACCEL
from hilrt.rt.formats.logread import read_log
from hilrt.rt.formats.ssfile import parse_controller
from hilrt.rt.signals.testsignal import (
    TestSignalConfig,
    parse_identification,
    stepped_frequencies_hz,
)
from hilrt.tools.design.freqresp import points
from hilrt.tools.design.platform import Platform
from hilrt.tools.identification import frf, subspace
from hilrt.tools.identification.rigmodel import N_LEGS, PAYLOAD_ROWS, RigParameters, leg_frf

DEFAULT_SETTLE_S = 1.0
DEFAULT_MIN_COHERENCE = 0.5
MIN_SEGMENTS = 4
BASE_ENERGY_RATIO = 1e-3
"""Base directions with less than this fraction of the strongest one's variance are noise."""
MIN_BASE_RMS_MPS2 = 0.01
"""Base directions with less RMS than this (m/s^2) are sensor noise, not excitation."""


@dataclass
class Record:
    """The steady identification part of one log (SI units)."""

    path: str
    rate_hz: float
    y: np.ndarray
    u: np.ndarray
    r: np.ndarray
    b: np.ndarray
    payload: np.ndarray
    test: TestSignalConfig
    force_constant_n_per_a: float
    controller_path: str = ""
    """The run's controller file (the log's metadata), for the report's check."""


@dataclass
class Estimate:
    """Band-averaged FRF estimates (n_b bands) and the per-bin spectra for the fit."""

    f_band_hz: np.ndarray
    G_iv: np.ndarray
    """(n_b, 6, 6 + k): leg force, then base directions -> leg accelerometers."""
    H1: np.ndarray
    H2: np.ndarray
    """(n_b, 6, 6): force block, base conditioned out."""
    coherence: np.ndarray
    """(n_b, 6) multiple coherence of each leg accelerometer."""
    G_payload: np.ndarray
    """(n_b, 3, 6 + k): the same inputs -> payload accelerometers x, y, z (IV)."""
    coherence_payload: np.ndarray
    """(n_b, 3)."""
    f_hz: np.ndarray
    S_yz: np.ndarray
    S_xz: np.ndarray
    S_yy: np.ndarray
    S_yx: np.ndarray
    S_xx: np.ndarray
    S_zz: np.ndarray
    n_segments: int
    base_dirs: np.ndarray
    """(3, k) unit vectors of the base inputs."""
    period_s: float
    closed_loop: bool


@dataclass
class PhysicalFit:
    params: RigParameters
    std: RigParameters
    prior: RigParameters
    chi2_reduced: float
    fit_percent: float
    """On the band FRF, the model seen through the same band averaging (predicted_bands)."""
    prior_fit_percent: float
    direct_fit_percent: float
    """On the band FRF, the model evaluated at the band centres (as the black box is)."""
    fixed_sensitivity: bool
    nfev: int
    payload_fit_percent: float = math.nan
    """Cross-validation: the payload accelerometers' FRF, not used by the fit."""
    payload_prior_fit_percent: float = math.nan


@dataclass
class Result:
    records: list[Record]
    estimate: Estimate
    physical: PhysicalFit
    blackbox: subspace.SubspaceFit
    order_table: list[tuple[int, float]]
    band_ok: np.ndarray
    notes: list[str] = field(default_factory=list)


# ---------------------------------------------------------------- reading


def _attachment_yaml(log, name: str, path: str) -> dict:
    data = log.attachment(name)
    if data is None:
        raise InputError(path, name, "attachment missing (not a hilrt run log?)")
    return yaml.safe_load(data.decode("utf-8"))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of every run of True."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.nonzero(d == 1)[0].tolist(), np.nonzero(d == -1)[0].tolist(), strict=True))


def _settled(good: np.ndarray, n: int) -> np.ndarray:
    """``good`` and no bad tick among the ``n`` before (a dropout's transient decays)."""
    bad = np.concatenate([np.zeros(n + 1, dtype=np.int64), np.cumsum(~good)])
    return good & (bad[n + 1 :] - bad[: len(good)] == 0)


def load_records(path: str | Path, settle_s: float = DEFAULT_SETTLE_S) -> list[Record]:
    """The steady identification parts of one log: every stretch of ticks at full output,
    without fault, ``settle_s`` after the test signal's ramp and after any bad tick (a lost
    CAN frame splits the log; the stretches are averaged like separate logs). InputError
    naming the log for no test signal, a broken tick clock or too little data."""
    p = str(path)
    if not Path(p).is_file():
        raise InputError(p, None, "log file not found")
    log = read_log(p)
    run = log.run or {}
    if "rate_hz" not in run:
        raise InputError(p, "hilrt.run", "no run metadata (not a hilrt run log?)")
    rate = float(run["rate_hz"])
    cfg = _attachment_yaml(log, "run_config.yaml", p)
    test = parse_identification(cfg.get("identification"), p, rate, "run_config.identification")
    t = log.ticks  # the stop record (NaN sample, scale 0) falls out of the steady mask
    if test is None or len(t) == 0 or not np.any(t["test_force_n"] != 0.0):
        raise InputError(
            p,
            "test_force_n",
            "no identification test signal in this log (run with an "
            "identification: section, docs/identification.md)",
        )
    ctrl = parse_controller(_attachment_yaml(log, "controller.yaml", p), f"{p}:controller.yaml")
    period_ns = round(1e9 / rate)
    tick = t["tick"].astype(np.int64)
    gaps = np.nonzero(np.diff(tick) != 1)[0]
    if len(gaps):  # the tick counter is the sample clock (a free run's too)
        raise InputError(
            p,
            "tick",
            f"tick {int(tick[gaps[0]])} is followed by {int(tick[gaps[0] + 1])}: "
            "wrong rate or lost ticks",
        )
    dt = np.diff(t["t_ns"].astype(np.int64))
    free_run = bool((cfg.get("loop") or {}).get("free_run", False))  # t_ns is wall time then
    if not free_run and (np.any(dt <= 0) or np.any(np.abs(dt - period_ns) > period_ns // 2)):
        bad = int(np.nonzero((dt <= 0) | (np.abs(dt - period_ns) > period_ns // 2))[0][0])
        raise InputError(
            p,
            "t_ns",
            f"tick spacing {int(dt[bad])} ns at tick {bad} is not the run's "
            f"{period_ns} ns period ({rate:g} Hz): wrong rate or lost ticks",
        )
    k_start = round((test.start_s + test.ramp_s + settle_s) * rate)
    good = (
        (t["output_scale"] == 1.0)
        & (t["fault_code"] == 0)
        & (t["supervisor_state"] == ACTIVE)
        & np.all(np.isfinite(t["leg_accel_mps2"]), axis=1)
    )
    ok = _settled(good, round(settle_s * rate)) & (tick >= k_start + tick[0])
    nper = _nperseg(test, rate)
    runs = [(a, b) for a, b in _runs(ok) if b - a >= nper + nper // 2]  # >= 2 segments each
    segments = sum((b - a - nper) // (nper // 2) + 1 for a, b in runs)
    if segments < MIN_SEGMENTS:
        longest = max((b - a for a, b in _runs(ok)), default=0)
        need = MIN_SEGMENTS * nper // 2 + nper // 2
        raise InputError(
            p,
            None,
            f"too short: {longest / rate:.3g} s of steady test signal after "
            f"{settle_s:g} s settling, need at least {need / rate:.3g} s "
            f"({MIN_SEGMENTS} half-overlapping segments of {nper / rate:g} s)",
        )
    k_m = ctrl.saturation.force_constant_n_per_a
    return [
        Record(
            p,
            rate,
            np.array(t["leg_accel_mps2"][a:b]),
            np.array(t["current_cmd_a"][a:b]) * k_m,
            np.array(t["test_force_n"][a:b]),
            np.array(t["base_accel_mps2"][a:b]),
            np.array(t["payload_accel_mps2"][a:b]),
            test,
            k_m,
            run.get("controller_path", ""),
        )
        for a, b in runs
    ]


def dc_offset_note(records: list[Record]) -> str:
    """The mean of each leg and payload accelerometer over the steady stretches, m/s^2: the
    DC offset the identification saw (removed by the FRF estimate, which ignores DC)."""
    n = sum(len(r.y) for r in records)
    legs = sum(r.y.sum(axis=0) for r in records) / n
    payload = sum(r.payload.sum(axis=0) for r in records) / n
    names = [c.name for c in (*LEG_ACCEL, *PAYLOAD_ACCEL)]
    values = ", ".join(f"{k} {v:+.3g}" for k, v in zip(names, [*legs, *payload], strict=True))
    return f"DC offset per channel seen (mean over the steady stretches, m/s^2): {values}"


def _nperseg(test: TestSignalConfig, rate_hz: float) -> int:
    return round((test.dwell_s if test.signal == "stepped_sine" else test.period_s) * rate_hz)


def _check_compatible(records: list[Record]) -> None:
    first = records[0]
    for r in records[1:]:
        if r.rate_hz != first.rate_hz:
            raise InputError(
                r.path, "rate_hz", f"{r.rate_hz:g} Hz, but {first.path} ran at {first.rate_hz:g} Hz"
            )
        mine, theirs = r.test.to_mapping(), first.test.to_mapping()
        if mine != theirs:
            key = next(k for k in sorted(set(mine) | set(theirs)) if mine.get(k) != theirs.get(k))
            raise InputError(
                r.path,
                f"identification.{key}",
                f"{mine.get(key)!r}, but {first.path} has {theirs.get(key)!r}: "
                "logs of one identification share the test signal",
            )
        if r.force_constant_n_per_a != first.force_constant_n_per_a:
            raise InputError(
                r.path,
                "controller.yaml: saturation.force_constant_n_per_a",
                f"{r.force_constant_n_per_a:g} N/A, but {first.path} has "
                f"{first.force_constant_n_per_a:g} N/A",
            )


# ---------------------------------------------------------------- estimation


def base_directions(records: list[Record]) -> np.ndarray:
    """(3, k) principal directions of the base acceleration that carry energy."""
    b = np.vstack([r.b - r.b.mean(axis=0) for r in records])
    w, V = np.linalg.eigh(b.T @ b / len(b))
    keep = (w > BASE_ENERGY_RATIO * float(w.max())) & (w > MIN_BASE_RMS_MPS2**2)
    return V[:, keep][:, ::-1]


def estimate(records: list[Record]) -> Estimate:
    """Spectra of all logs (averaged, weighted by their segments) and the FRF estimates."""
    _check_compatible(records)
    test, rate = records[0].test, records[0].rate_hz
    V = base_directions(records)
    k = V.shape[1]
    nper = _nperseg(test, rate)
    S_sum, n_seg = None, 0
    for r in records:
        data = np.hstack([r.y, r.u, r.r, r.b @ V, r.payload])
        sp = frf.spectra(data, rate, nper, test.f0_hz, test.f1_hz)
        S_sum = sp.S * sp.n_segments if S_sum is None else S_sum + sp.S * sp.n_segments
        n_seg += sp.n_segments
    S = S_sum / n_seg
    f = sp.f_hz
    band = len(test.legs)
    if test.signal == "stepped_sine":  # only the stepped lines carry the forces: one per band
        keep = np.unique(np.argmin(np.abs(f[:, None] - stepped_frequencies_hz(test)), axis=0))
        S, f, band = S[keep], f[keep], 1
    Y, U, R = list(range(6)), list(range(6, 12)), list(range(12, 18))
    Bb = list(range(18, 18 + k))
    P = list(range(18 + k, 21 + k))
    X, Z = U + Bb, R + Bb

    def blk(a, c):
        return S[:, a][:, :, c]

    S_yz, S_xz, S_yy, S_yx, S_xx, S_zz = (
        blk(Y, Z),
        blk(X, Z),
        blk(Y, Y),
        blk(Y, X),
        blk(X, X),
        blk(Z, Z),
    )
    sums = {
        n: frf.band_sum(m, band)
        for n, m in dict(yz=S_yz, xz=S_xz, yy=S_yy, yx=S_yx, xx=S_xx).items()
    }
    G_iv = frf.iv_estimate(sums["yz"], sums["xz"])
    H1 = frf.iv_estimate(sums["yx"], sums["xx"])[:, :, :6]
    Syy_b = frf.band_sum(frf.conditioned(S, Y, Y, Bb), band)
    Suy_b = frf.band_sum(frf.conditioned(S, U, Y, Bb), band)
    H2 = frf.h2_estimate(Syy_b, Suy_b)
    Svv = frf.residual_psd(np.nan_to_num(G_iv), sums["yy"], sums["yx"], sums["xx"])
    coh = frf.multiple_coherence(Svv, sums["yy"])
    coh[~np.all(np.isfinite(G_iv), axis=(1, 2))] = 0.0
    pz, pp, px = (frf.band_sum(blk(P, c), band) for c in (Z, P, X))
    G_pay = frf.iv_estimate(pz, sums["xz"])
    coh_pay = frf.multiple_coherence(frf.residual_psd(np.nan_to_num(G_pay), pp, px, sums["xx"]), pp)
    closed = test.mode == "closed_loop"
    return Estimate(
        frf.band_centres(f, band),
        G_iv,
        H1,
        H2,
        coh,
        G_pay,
        coh_pay,
        f,
        S_yz,
        S_xz,
        S_yy,
        S_yx,
        S_xx,
        S_zz,
        n_seg,
        V,
        1.0 / rate,
        closed,
    )


# ---------------------------------------------------------------- physical fit


def _pack(p: RigParameters, fit_s: bool) -> np.ndarray:
    x = [
        np.log(p.stiffness_n_per_m),
        [math.log(p.damping_n_s_per_m)],
        p.payload_com_m * 1e3,
        np.log(p.actuator_gain),
    ]
    if fit_s:
        x.append(np.log(p.sensitivity))
    return np.concatenate(x)


def _unpack(x: np.ndarray, fit_s: bool) -> RigParameters:
    s = np.exp(x[16:22]) if fit_s else np.ones(N_LEGS)
    return RigParameters(np.exp(x[:6]), float(np.exp(x[6])), x[7:10] * 1e-3, np.exp(x[10:16]), s)


def _noise_psd(est: Estimate, G: np.ndarray) -> np.ndarray:
    """Per-bin output-noise PSD with model G (n_f, 6), floored to keep weights finite."""
    Svv = frf.residual_psd(G, est.S_yy, est.S_yx, est.S_xx)
    syy = np.real(np.einsum("fii->fi", est.S_yy))
    return np.maximum(Svv, 1e-6 * syy + 1e-300)


def physical_fit(platform: Platform, prior: RigParameters, est: Estimate) -> PhysicalFit:
    """Weighted least squares of the rig parameters to the spectra (module docstring)."""
    fit_s = est.base_dirs.shape[1] > 0
    szz = np.real(np.einsum("fii->fi", est.S_zz))
    f = est.f_hz

    def model(x):
        return leg_frf(platform, _unpack(x, fit_s), f, est.period_s, est.base_dirs)

    def residuals(x, sigma):
        E = (est.S_yz - model(x) @ est.S_xz) / sigma
        return np.concatenate([E.real.ravel(), E.imag.ravel()])

    x = _pack(prior, fit_s)
    nfev = 0
    for _ in range(2):  # noise spectrum from the current model, then refit
        Svv = _noise_psd(est, model(x))
        sigma = np.sqrt(Svv[:, :, None] * szz[:, None, :] / est.n_segments)
        sol = scipy.optimize.least_squares(residuals, x, args=(sigma,), method="lm", x_scale="jac")
        x, nfev = sol.x, nfev + sol.nfev
    J = sol.jac
    dof = max(J.shape[0] - J.shape[1], 1)
    chi2 = float(2 * sol.cost / dof)
    cov = np.linalg.pinv(J.T @ J) * chi2
    sx = np.sqrt(np.maximum(np.diag(cov), 0.0))
    p = _unpack(x, fit_s)
    std = RigParameters(
        p.stiffness_n_per_m * sx[:6],
        p.damping_n_s_per_m * float(sx[6]),
        sx[7:10] * 1e-3,
        p.actuator_gain * sx[10:16],
        p.sensitivity * sx[16:22] if fit_s else np.zeros(N_LEGS),
    )
    ok = band_mask(est)
    G_fit = predicted_bands(est, leg_frf(platform, p, f, est.period_s, est.base_dirs))
    G_pri = predicted_bands(est, leg_frf(platform, prior, f, est.period_s, est.base_dirs))
    return PhysicalFit(
        p,
        std,
        prior,
        chi2,
        subspace.fit_percent(est.G_iv[ok], G_fit[ok]),
        subspace.fit_percent(est.G_iv[ok], G_pri[ok]),
        subspace.fit_percent(
            est.G_iv[ok], leg_frf(platform, p, est.f_band_hz[ok], est.period_s, est.base_dirs)
        ),
        not fit_s,
        nfev,
    )


def predicted_bands(est: Estimate, G_bins: np.ndarray) -> np.ndarray:
    """What the band IV estimate would be if the rig were the model G_bins (per bin):
    band_sum(G S_xz) band_sum(S_xz)^-1. Models are compared with the measured FRF
    through the same band averaging, so a sharp resonance is judged fairly."""
    band = round(len(est.f_hz) / len(est.f_band_hz)) if len(est.f_band_hz) else 1
    return frf.iv_estimate(frf.band_sum(G_bins @ est.S_xz, band), frf.band_sum(est.S_xz, band))


def band_mask(est: Estimate, min_coherence: float = DEFAULT_MIN_COHERENCE) -> np.ndarray:
    """Bands whose FRF is finite and whose mean coherence reaches ``min_coherence``."""
    finite = np.all(np.isfinite(est.G_iv), axis=(1, 2))
    return finite & (est.coherence.mean(axis=1) >= min_coherence)


def identify(
    paths: list[str | Path],
    platform: Platform,
    prior_damping_n_s_per_m: float,
    *,
    settle_s: float = DEFAULT_SETTLE_S,
    min_coherence: float = DEFAULT_MIN_COHERENCE,
    orders: range = range(2, 41, 2),
) -> Result:
    """Read, estimate, fit; InputError (exit 2) for unusable logs or too low coherence."""
    records = [r for p in paths for r in load_records(p, settle_s)]
    est = estimate(records)
    med = float(np.median(est.coherence))
    if not med >= min_coherence:
        raise InputError(
            records[0].path,
            None,
            f"coherence too low: median {med:.2f} over "
            f"{est.f_band_hz[0]:.3g}-{est.f_band_hz[-1]:.3g} Hz, need {min_coherence:g} "
            "(raise amplitude_n or the run length, docs/identification.md)",
        )
    prior = RigParameters.nominal(platform, prior_damping_n_s_per_m)
    phys = physical_fit(platform, prior, est)
    ok = band_mask(est, min_coherence)
    for q, name in ((phys.params, "payload_fit_percent"), (prior, "payload_prior_fit_percent")):
        G = leg_frf(platform, q, est.f_hz, est.period_s, est.base_dirs, PAYLOAD_ROWS)
        setattr(phys, name, subspace.fit_percent(est.G_payload[ok], predicted_bands(est, G)[ok]))
    z = points(est.f_band_hz[ok], est.period_s)
    bb, table = subspace.select_order(est.G_iv[ok], z, orders)
    notes = [dc_offset_note(records)]
    if phys.fixed_sensitivity:
        notes.append(
            "no base excitation in the logs: accelerometer sensitivities held at 1 "
            "(the actuator gains then carry any common sensitivity error)"
        )
    return Result(records, est, phys, bb, table, ok, notes)
