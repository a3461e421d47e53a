"""Signal analysis of logged runs: swept-sine tracking, fixed-sine fits, H1 estimates.

Pure functions on numpy arrays, everything in SI (s, Hz, m/s^2, A). No file or
plotting code here (see :mod:`hilrt.tools.analysis.report`, :mod:`hilrt.tools.analysis.results` and
:mod:`hilrt.tools.analysis.plots`).

Swept sine (the paper's section 4.2.1): every signal is fitted, over short windows of
``cycles`` whole periods of the excitation, by least squares to
``a cos(phi) + b sin(phi) + c`` where ``phi(t)`` is the excitation's known
instantaneous phase. This is a quadrature lock-in whose low-pass (the window) tracks
the sweep rate: its length is always the same number of excitation cycles. The
complex amplitude ``a - j b`` of the payload divided by that of the base is the
transmissibility; the payload amplitude against the excitation amplitude is the
paper's *magnification* ``20 log10(peak / excitation)`` (Tables 2-4).

All window sums come from cumulative sums, so the tracking costs O(samples) for any
number of windows. Invalid samples (NaN, or masked) get weight 0.

Size: the three estimators share the sweep law, windowing and the amplitude conventions;
kept in one module so one definition of each serves all three.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.signal

from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import AXES

MAX_WINDOW_SPAN_OF_BANDWIDTH = 0.5
"""A resonance is resolved only if one tracking window spans at most this fraction
of its half-power bandwidth (else the fit averages the peak away)."""
MAX_SWEEP_RATE_OF_BANDWIDTH_SQ = 0.6
"""Largest sweep rate at the resonance, in units of (half-power bandwidth)^2 per
second: a faster sweep leaves no time for the response to build up (for a single
mode the peak is then low by more than about 0.5 dB, see docs/analysis.md)."""
MIN_WINDOWS = 8
"""Fewest tracking windows a sweep must give."""


# ------------------------------------------------------------------ phase helpers


def phase_from_frequency(t_s: np.ndarray, freq_hz: np.ndarray) -> np.ndarray:
    """Instantaneous phase in rad, 2*pi * cumulative trapezoid of ``freq_hz`` over ``t_s``."""
    t_s = np.asarray(t_s, dtype=float)
    freq_hz = np.asarray(freq_hz, dtype=float)
    phase = np.zeros_like(t_s)
    np.cumsum(0.5 * (freq_hz[1:] + freq_hz[:-1]) * np.diff(t_s), out=phase[1:])
    return 2.0 * math.pi * phase


def phase_from_reference(reference: np.ndarray) -> np.ndarray:
    """Instantaneous phase in rad of a (swept) sinusoid, from its analytic signal.

    Fallback when the excitation law is not known: noisier than the known phase.
    """
    ref = np.nan_to_num(np.asarray(reference, dtype=float) - np.nanmean(reference))
    return np.unwrap(np.angle(scipy.signal.hilbert(ref)))


# ------------------------------------------------------------------ windowed fits


def _weights(y: np.ndarray, valid: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(weights, values) with NaN or invalid samples at weight 0 and value 0."""
    y = np.asarray(y, dtype=float)
    ok = np.isfinite(y)
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        ok &= v[:, None] if (v.ndim == 1 and ok.ndim == 2) else v
    return ok.astype(float), np.where(ok, y, 0.0)


def _csum(x: np.ndarray) -> np.ndarray:
    out = np.zeros((x.shape[0] + 1, *x.shape[1:]))
    np.cumsum(x, axis=0, out=out[1:])
    return out


def windowed_sine_fit(
    phase_rad: np.ndarray,
    signals: np.ndarray,
    starts: np.ndarray,
    stops: np.ndarray,
    valid: np.ndarray | None = None,
) -> np.ndarray:
    """Least-squares complex amplitudes over windows ``[starts[k], stops[k])``.

    ``signals`` is (n,) or (n, m); the model per window and signal is
    ``a cos(phase) + b sin(phase) + c``; returns ``a - j b`` with shape (k, m)
    (so the signal is ``Re[Z exp(j phase)]`` plus an offset). A window without
    enough valid samples gives NaN.
    """
    y = np.asarray(signals, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    w, y = _weights(y, valid)
    c, s = np.cos(phase_rad), np.sin(phase_rad)
    cw, sw = c[:, None] * w, s[:, None] * w
    sums = {
        "1": _csum(w),
        "c": _csum(cw),
        "s": _csum(sw),
        "cc": _csum(c[:, None] * cw),
        "ss": _csum(s[:, None] * sw),
        "cs": _csum(s[:, None] * cw),
        "yc": _csum(y * cw),
        "ys": _csum(y * sw),
        "y": _csum(y * w),
    }
    d = {k: v[stops] - v[starts] for k, v in sums.items()}  # each (k, m)
    G = np.empty((*d["1"].shape, 3, 3))
    G[..., 0, 0], G[..., 1, 1], G[..., 2, 2] = d["cc"], d["ss"], d["1"]
    G[..., 0, 1] = G[..., 1, 0] = d["cs"]
    G[..., 0, 2] = G[..., 2, 0] = d["c"]
    G[..., 1, 2] = G[..., 2, 1] = d["s"]
    rhs = np.stack([d["yc"], d["ys"], d["y"]], axis=-1)[..., None]
    good = d["1"] >= 8
    sol = np.full(rhs.shape, np.nan)
    if np.any(good):
        sol[good] = np.linalg.solve(G[good], rhs[good])
    return sol[..., 0, 0] - 1j * sol[..., 1, 0]


# ------------------------------------------------------------------ swept sine


@dataclass
class SweepCurves:
    """Tracked amplitudes of a swept-sine run, one row per window (centre frequency)."""

    freq_hz: np.ndarray
    """Instantaneous excitation frequency at each window centre, Hz (increasing or not)."""
    t_s: np.ndarray
    """Time of each window centre, s."""
    reference: np.ndarray
    """Complex amplitude of the reference (base acceleration), m/s^2."""
    response: np.ndarray
    """Complex amplitudes (k, m) of the responses (payload x, y, z), m/s^2."""
    window_span_hz: np.ndarray
    """Frequency range covered by each window, Hz (the tracking resolution)."""
    sweep_rate_hz_per_s: np.ndarray
    """|df/dt| at each window centre, Hz/s."""
    excitation_amplitude_mps2: float
    """Nominal excitation amplitude (magnification reference), m/s^2."""
    names: tuple[str, ...] = AXES

    @property
    def amplitude_mps2(self) -> np.ndarray:
        """|response| (k, m), m/s^2."""
        return np.abs(self.response)

    @property
    def transmissibility(self) -> np.ndarray:
        """Complex response / reference (k, m), dimensionless; NaN where the reference is 0
        (windows inside the excitation's start ramp)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.response / self.reference[:, None]

    @property
    def magnification_db(self) -> np.ndarray:
        """20 log10(|response| / excitation amplitude) (k, m), dB."""
        return 20.0 * np.log10(self.amplitude_mps2 / self.excitation_amplitude_mps2)


def track_sweep(
    t_s: np.ndarray,
    freq_hz: np.ndarray,
    reference: np.ndarray,
    responses: np.ndarray,
    *,
    phase_rad: np.ndarray | None = None,
    excitation_amplitude_mps2: float | None = None,
    cycles: float = 4.0,
    step_cycles: float = 0.5,
    valid_reference: np.ndarray | None = None,
    valid_responses: np.ndarray | None = None,
    names: tuple[str, ...] = AXES,
    source: str | None = None,
) -> SweepCurves:
    """Track a swept sine: amplitudes over windows of ``cycles`` excitation periods.

    ``t_s`` (n,) sample times in s, ``freq_hz`` (n,) the excitation's instantaneous
    frequency (> 0 where the sweep runs, NaN or <= 0 outside), ``reference`` (n,) the
    base acceleration and ``responses`` (n, m) the payload accelerations, m/s^2.
    Windows are centred every ``step_cycles`` cycles. ``excitation_amplitude_mps2``
    defaults to the median tracked reference amplitude. InputError (``source``,
    field ``sweep``) if the sweep gives fewer than :data:`MIN_WINDOWS` windows.
    """
    t_s = np.asarray(t_s, dtype=float)
    freq_hz = np.asarray(freq_hz, dtype=float)
    responses = np.asarray(responses, dtype=float)
    if responses.ndim == 1:
        responses = responses[:, None]
    active = np.isfinite(freq_hz) & (freq_hz > 0)
    if not np.any(active):
        raise InputError(source, "sweep", "no sample with a positive excitation frequency")
    idx = np.flatnonzero(active)
    lo, hi = idx[0], idx[-1] + 1
    if np.count_nonzero(active[lo:hi]) != hi - lo:
        raise InputError(source, "sweep", "excitation frequency is not positive over one interval")
    t, f = t_s[lo:hi], freq_hz[lo:hi]
    phase = phase_from_frequency(t, f) if phase_rad is None else np.asarray(phase_rad)[lo:hi]
    if np.any(np.diff(phase) <= 0):
        raise InputError(source, "sweep", "excitation phase is not increasing")
    n_cycles = (phase[-1] - phase[0]) / (2 * math.pi)
    centres = np.arange(cycles / 2, n_cycles - cycles / 2 + 1e-9, step_cycles)
    if centres.size < MIN_WINDOWS:
        raise InputError(
            source,
            "sweep",
            f"too short: {n_cycles:.1f} excitation cycles give {centres.size} tracking windows "
            f"of {cycles:g} cycles, need at least {MIN_WINDOWS}",
        )
    phi_c = phase[0] + 2 * math.pi * centres
    half = math.pi * cycles
    starts = np.searchsorted(phase, phi_c - half)
    stops = np.maximum(np.searchsorted(phase, phi_c + half), starts + 1)
    stops = np.minimum(stops, phase.size)
    vr = None if valid_reference is None else np.asarray(valid_reference)[lo:hi]
    vy = None if valid_responses is None else np.asarray(valid_responses)[lo:hi]
    ref = windowed_sine_fit(phase, reference[lo:hi], starts, stops, vr)[:, 0]
    resp = windowed_sine_fit(phase, responses[lo:hi], starts, stops, vy)
    fc = np.interp(phi_c, phase, f)
    tc = np.interp(phi_c, phase, t)
    span = np.abs(f[stops - 1] - f[starts])
    rate = span / np.maximum(t[stops - 1] - t[starts], 1e-12)
    exc = excitation_amplitude_mps2
    if exc is None:
        exc = float(np.nanmedian(np.abs(ref)))
    if not (exc > 0 and math.isfinite(exc)):
        raise InputError(source, "base_accel_mps2", "excitation amplitude is zero or unknown")
    return SweepCurves(fc, tc, ref, resp, span, rate, float(exc), tuple(names))


@dataclass
class Resonance:
    """The paper's per-axis result (Tables 2-4) and how well it is resolved."""

    axis: str
    freq_hz: float
    """Resonance (peak) frequency, Hz."""
    peak_mps2: float
    """Peak acceleration amplitude, m/s^2."""
    magnification_db: float
    """20 log10(peak / excitation amplitude), dB."""
    bandwidth_hz: float
    """Half-power (-3 dB) bandwidth of the peak, Hz; NaN if the curve never drops 3 dB."""
    at_edge: bool
    """True if the maximum is at an end of the swept range (no interior peak)."""
    excitation_amplitude_mps2: float
    notes: list[str] = field(default_factory=list)


def _half_power_band(f: np.ndarray, a: np.ndarray, i: int) -> tuple[float, float]:
    """Frequencies where ``a`` first drops below peak/sqrt(2) on each side of index i."""
    level = a[i] / math.sqrt(2.0)
    lo = hi = math.nan
    j = i
    while j > 0 and a[j] >= level:
        j -= 1
    if a[j] < level:
        lo = float(np.interp(level, [a[j], a[j + 1]], [f[j], f[j + 1]]))
    j = i
    while j < a.size - 1 and a[j] >= level:
        j += 1
    if a[j] < level:
        hi = float(np.interp(level, [a[j], a[j - 1]], [f[j], f[j - 1]]))
    return lo, hi


def find_resonance(
    curves: SweepCurves,
    column: int,
    *,
    f_min_hz: float | None = None,
    f_max_hz: float | None = None,
    check_resolution: bool = True,
    source: str | None = None,
) -> Resonance:
    """Largest tracked amplitude of response ``column`` and its frequency.

    The peak is refined by a parabola through the three points around the maximum
    (log amplitude against frequency). With ``check_resolution``, InputError if the
    sweep is too coarse (a window spans more than
    :data:`MAX_WINDOW_SPAN_OF_BANDWIDTH` of the half-power bandwidth) or too fast
    (sweep rate above :data:`MAX_SWEEP_RATE_OF_BANDWIDTH_SQ` bandwidth^2 per s).
    """
    axis = curves.names[column]
    order = np.argsort(curves.freq_hz, kind="stable")
    f = curves.freq_hz[order]
    a = curves.amplitude_mps2[order, column]
    span = curves.window_span_hz[order]
    rate = curves.sweep_rate_hz_per_s[order]
    keep = np.isfinite(a)
    if f_min_hz is not None:
        keep &= f >= f_min_hz
    if f_max_hz is not None:
        keep &= f <= f_max_hz
    f, a, span, rate = f[keep], a[keep], span[keep], rate[keep]
    field_name = f"payload_accel_mps2[{axis}]"
    if a.size < 3:
        raise InputError(source, field_name, "too few tracked points to find a resonance")
    i = int(np.argmax(a))
    at_edge = i == 0 or i == a.size - 1
    f_pk, a_pk = float(f[i]), float(a[i])
    if not at_edge:
        y0, y1, y2 = np.log(a[i - 1 : i + 2])
        x0, x1, x2 = f[i - 1 : i + 2]
        denom = (x0 - x1) * (x0 - x2) * (x1 - x2)
        if denom != 0:
            A = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / denom
            B = (x2 * x2 * (y0 - y1) + x1 * x1 * (y2 - y0) + x0 * x0 * (y1 - y2)) / denom
            if A < 0:
                xv = -B / (2 * A)
                if x0 <= xv <= x2:
                    C = y1 - A * x1 * x1 - B * x1
                    f_pk, a_pk = float(xv), float(np.exp(A * xv * xv + B * xv + C))
    lo, hi = _half_power_band(f, a, i)
    if math.isfinite(lo) and math.isfinite(hi):
        bw = hi - lo
    elif math.isfinite(lo):
        bw = 2 * (f_pk - lo)
    elif math.isfinite(hi):
        bw = 2 * (hi - f_pk)
    else:
        bw = math.nan
    notes = []
    if at_edge:
        bw = math.nan
        notes.append("maximum at the end of the swept range: no resonance inside it")
    if check_resolution and not at_edge and math.isfinite(bw) and bw > 0:
        if span[i] > MAX_WINDOW_SPAN_OF_BANDWIDTH * bw:
            raise InputError(
                source,
                field_name,
                f"sweep too coarse to resolve the resonance at {f_pk:.3f} Hz: one tracking "
                f"window spans {span[i]:.3g} Hz, more than {MAX_WINDOW_SPAN_OF_BANDWIDTH:g} of "
                f"its {bw:.3g} Hz half-power bandwidth; sweep more slowly",
            )
        limit = MAX_SWEEP_RATE_OF_BANDWIDTH_SQ * bw * bw
        if rate[i] > limit:
            raise InputError(
                source,
                field_name,
                f"sweep too fast to resolve the resonance at {f_pk:.3f} Hz: {rate[i]:.3g} Hz/s "
                f"there, at most {limit:.3g} Hz/s for its {bw:.3g} Hz half-power bandwidth; "
                f"sweep at least {rate[i] / limit:.2g} times longer",
            )
    mag = 20.0 * math.log10(a_pk / curves.excitation_amplitude_mps2)
    return Resonance(axis, f_pk, a_pk, mag, bw, at_edge, curves.excitation_amplitude_mps2, notes)


# ------------------------------------------------------------------ fixed sine


@dataclass
class SineFit:
    """``amplitude * cos(2 pi f t + phase) + offset`` fitted over whole periods."""

    freq_hz: float
    amplitude: float
    phase_rad: float
    offset: float
    periods: int
    rms_residual: float


def sine_fit(
    t_s: np.ndarray,
    y: np.ndarray,
    freq_hz: float,
    *,
    valid: np.ndarray | None = None,
    source: str | None = None,
    field_name: str = "signal",
) -> SineFit:
    """Least-squares amplitude and phase at a known frequency over the largest whole
    number of periods from the first sample (times relative to ``t_s[0]``)."""
    t = np.asarray(t_s, dtype=float) - float(t_s[0])
    y = np.asarray(y, dtype=float)
    if not (freq_hz > 0 and math.isfinite(freq_hz)):
        raise InputError(source, "freq_hz", f"must be positive, got {freq_hz!r}")
    dt = float(np.median(np.diff(t))) if t.size > 1 else math.inf
    periods = math.floor((t[-1] + dt) * freq_hz + 1e-9) if t.size > 1 else 0
    if periods < 1:
        raise InputError(
            source, field_name, f"shorter than one period of {freq_hz:g} Hz ({t[-1]:.3g} s)"
        )
    n = int(np.searchsorted(t, periods / freq_hz - 0.5 * dt))
    t, y = t[:n], y[:n]
    w, yv = _weights(y, None if valid is None else np.asarray(valid)[:n])
    ph = 2 * math.pi * freq_hz * t
    M = np.column_stack([np.cos(ph), np.sin(ph), np.ones_like(t)]) * w[:, None]
    coef, *_ = np.linalg.lstsq(M, yv * w, rcond=None)
    a, b, c = coef
    resid = (M @ coef - yv * w)[w > 0]
    return SineFit(
        float(freq_hz),
        float(math.hypot(a, b)),
        float(math.atan2(-b, a)),
        float(c),
        periods,
        float(np.sqrt(np.mean(resid**2))) if resid.size else math.nan,
    )


def dominant_frequency(t_s: np.ndarray, y: np.ndarray) -> float:
    """Frequency in Hz of the largest spectral line of ``y`` (zero-padded FFT, parabolic peak)."""
    y = np.nan_to_num(np.asarray(y, dtype=float) - np.nanmean(y))
    dt = float(np.median(np.diff(t_s)))
    nfft = 1 << math.ceil(math.log2(max(8 * y.size, 16)))
    spec = np.abs(np.fft.rfft(y * np.hanning(y.size), nfft))
    k = int(np.argmax(spec[1:])) + 1
    if 0 < k < spec.size - 1:
        a, b, c = np.log(spec[k - 1 : k + 2] + 1e-300)
        k = k + 0.5 * (a - c) / (a - 2 * b + c)
    return float(k / (nfft * dt))


# ------------------------------------------------------------------ random excitation


@dataclass
class H1Estimate:
    """H1 = S_xy / S_xx from reference x to responses y, and the coherence."""

    freq_hz: np.ndarray
    h: np.ndarray
    """Complex (k, m) frequency response, dimensionless (m/s^2 per m/s^2)."""
    coherence: np.ndarray
    """(k, m) magnitude-squared coherence, 0..1."""


def h1_estimate(
    x: np.ndarray,
    y: np.ndarray,
    fs_hz: float,
    *,
    nperseg: int | None = None,
    source: str | None = None,
) -> H1Estimate:
    """Welch/CSD H1 estimate (Hann windows, 50 % overlap) from ``x`` (n,) to ``y`` (n, m)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise InputError(source, "signal", "H1 estimate needs finite samples (no NaN)")
    if nperseg is None:
        # 4 s segments (0.25 Hz resolution), at least 8 of them
        nperseg = min(x.size // 8, 1 << math.ceil(math.log2(4 * fs_hz)))
    if nperseg < 16:
        raise InputError(source, "signal", f"too short for an H1 estimate ({x.size} samples)")
    f, pxx = scipy.signal.welch(x, fs_hz, nperseg=nperseg)
    h = np.empty((f.size, y.shape[1]), dtype=complex)
    coh = np.empty((f.size, y.shape[1]))
    for j in range(y.shape[1]):
        _, pxy = scipy.signal.csd(x, y[:, j], fs_hz, nperseg=nperseg)
        _, pyy = scipy.signal.welch(y[:, j], fs_hz, nperseg=nperseg)
        h[:, j] = pxy / pxx
        coh[:, j] = np.abs(pxy) ** 2 / (pxx * pyy)
    return H1Estimate(f, h, coh)


# ------------------------------------------------------------------ currents and timing


@dataclass
class CurrentSummary:
    """Per-leg current statistics against the amplifier limit."""

    peak_a: np.ndarray
    """max |current| per leg, A."""
    rms_a: np.ndarray
    limit_a: float
    saturated_ticks: np.ndarray
    """Ticks with the leg's saturation bit set (or |i| >= limit when no mask)."""
    demand_peak_a: np.ndarray | None = None
    """max |force command / force constant| per leg before saturation, A (if known)."""

    @property
    def within_limit(self) -> bool:
        return bool(np.all(self.peak_a <= self.limit_a * (1 + 1e-9)))


def current_summary(
    current_a: np.ndarray,
    limit_a: float,
    saturated_mask: np.ndarray | None = None,
    force_n: np.ndarray | None = None,
    force_constant_n_per_a: float | None = None,
) -> CurrentSummary:
    """Peak and RMS per leg of ``current_a`` (n, legs) in A, saturation counts, and the
    demanded current ``force_n / force_constant_n_per_a`` before clipping (if given)."""
    i = np.asarray(current_a, dtype=float)
    if saturated_mask is not None:
        m = np.asarray(saturated_mask, dtype=np.uint64)
        sat = np.array(
            [np.count_nonzero((m >> np.uint64(k)) & np.uint64(1)) for k in range(i.shape[1])]
        )
    else:
        sat = np.count_nonzero(np.abs(i) >= limit_a, axis=0)
    demand = None
    if force_n is not None and force_constant_n_per_a:
        demand = np.max(np.abs(np.asarray(force_n, dtype=float)), axis=0) / force_constant_n_per_a
    return CurrentSummary(
        np.max(np.abs(i), axis=0), np.sqrt(np.mean(i**2, axis=0)), float(limit_a), sat, demand
    )


@dataclass
class TimingSummary:
    """Wake-up latency and compute time of a run, ns, and its overruns."""

    ticks: int
    latency_p50_ns: float
    latency_p99_ns: float
    latency_max_ns: float
    compute_p50_ns: float
    compute_p99_ns: float
    compute_max_ns: float
    overruns: int


def timing_summary(
    wake_latency_ns: np.ndarray, compute_ns: np.ndarray, overruns: np.ndarray
) -> TimingSummary:
    """Percentiles of the per-tick timing fields; ``overruns`` is the cumulative counter."""
    lat = np.asarray(wake_latency_ns, dtype=float)
    comp = np.asarray(compute_ns, dtype=float)
    ov = np.asarray(overruns)
    n_ov = int(ov.max()) if ov.size else 0  # cumulative since the run started
    if lat.size == 0:
        return TimingSummary(0, *([math.nan] * 6), 0)
    p = np.percentile
    return TimingSummary(
        int(lat.size),
        float(p(lat, 50)),
        float(p(lat, 99)),
        float(lat.max()),
        float(p(comp, 50)),
        float(p(comp, 99)),
        float(comp.max()),
        n_ov,
    )


@dataclass
class SupervisorSummary:
    """The supervisor's state over a run: ticks per state and the timeline."""

    ticks: dict[str, int]
    """Ticks recorded in each state (every state named, 0 if never entered)."""
    spans: list[tuple[int, int, str]]
    """(first index, end index exclusive, state name) of each run of one state, in order
    (indices into the tick records)."""

    @property
    def transitions(self) -> int:
        return max(0, len(self.spans) - 1)


def supervisor_summary(state: np.ndarray) -> SupervisorSummary:
    """Per-state tick counts and the state timeline of the ``supervisor_state`` column
    (a version-1 log has it derived from the mode: ACTIVE or DISARMED)."""
    from hilrt.rt.formats.supervisor_codes import N_STATES, STATE_NAMES

    s = np.asarray(state, dtype=np.int64)
    counts = np.bincount(s[(s >= 0) & (s < N_STATES)], minlength=N_STATES)
    edges = np.flatnonzero(np.diff(s)) + 1
    starts = np.concatenate([[0], edges]) if s.size else np.array([], dtype=np.int64)
    ends = np.concatenate([edges, [s.size]]) if s.size else starts
    spans = [
        (int(a), int(b), STATE_NAMES[s[a]] if 0 <= s[a] < N_STATES else f"state_{s[a]}")
        for a, b in zip(starts, ends, strict=True)
    ]
    return SupervisorSummary(
        {name: int(c) for name, c in zip(STATE_NAMES, counts, strict=True)}, spans
    )
