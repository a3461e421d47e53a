"""Signal analysis on synthetic signals with known answers (closed form, scipy)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from hilrt.rt.errors import InputError
from hilrt.rt.signals.excitation import sweep_frequency_hz, sweep_phase_rad
from hilrt.tools.analysis import fits as an

FS = 5000.0


def _log_sweep(duration_s: float, f0=5.0, f1=100.0):
    t = np.arange(int(duration_s * FS)) / FS
    return t, sweep_frequency_hz(t, f0, f1, duration_s), sweep_phase_rad(t, f0, f1, duration_s)


def test_tracking_recovers_known_amplitude_and_phase_within_1_percent():
    t, f, phi = _log_sweep(40.0)
    # responses with frequency-dependent amplitude and phase, known in closed form
    amp_x = 0.2 + 0.1 * np.log(f)
    amp_z = 1.0 + 2.0 * np.exp(-(((f - 30.0) / 15.0) ** 2))
    lag = 0.3 + 0.01 * f
    ref = 0.5 * np.sin(phi)
    y = np.column_stack([amp_x * np.sin(phi), 0.05 * np.cos(phi) + 0.2, amp_z * np.sin(phi - lag)])
    c = an.track_sweep(t, f, ref, y, phase_rad=phi, excitation_amplitude_mps2=0.5)
    assert np.allclose(np.abs(c.reference), 0.5, rtol=1e-3)
    # amplitude within 1 % of the closed form at the window-centre frequency
    ax = 0.2 + 0.1 * np.log(c.freq_hz)
    az = 1.0 + 2.0 * np.exp(-(((c.freq_hz - 30.0) / 15.0) ** 2))
    assert np.max(np.abs(c.amplitude_mps2[:, 0] / ax - 1)) < 0.01
    assert np.max(np.abs(c.amplitude_mps2[:, 1] / 0.05 - 1)) < 0.01
    assert np.max(np.abs(c.amplitude_mps2[:, 2] / az - 1)) < 0.01
    # phase of the transmissibility: -lag (sin reference)
    ph = np.angle(c.transmissibility[:, 2])
    assert np.max(np.abs(ph + (0.3 + 0.01 * c.freq_hz))) < 0.01
    # magnification against the excitation amplitude
    assert np.allclose(c.magnification_db[:, 2], 20 * np.log10(az / 0.5), atol=0.09)


def test_tracking_with_phase_from_frequency_and_invalid_samples():
    t, f, _ = _log_sweep(20.0)
    phi = an.phase_from_frequency(t, f)
    ref = 0.5 * np.cos(phi)
    y = 3.0 * np.cos(phi + 1.0)
    y[1000:1200] = np.nan  # a dropout
    valid = np.ones(t.size, dtype=bool)
    valid[50000:50500] = False
    y2 = y.copy()
    y2[50000:50500] = 1e6  # garbage, masked invalid
    c = an.track_sweep(t, f, ref, y2, valid_responses=valid, excitation_amplitude_mps2=0.5)
    ok = np.isfinite(c.amplitude_mps2[:, 0])
    assert ok.mean() > 0.95
    assert np.allclose(c.amplitude_mps2[ok, 0], 3.0, rtol=1e-3)


def _second_order_base_excited(fn_hz: float, zeta: float):
    wn = 2 * math.pi * fn_hz
    return scipy.signal.lti([2 * zeta * wn, wn * wn], [1, 2 * zeta * wn, wn * wn])


def test_resonance_of_slow_sweep_matches_exact_response():
    """A slow log sweep through a single mode: peak frequency, amplitude, magnification."""
    fn, zeta, amp = 14.5, 0.05, 0.5
    sysc = _second_order_base_excited(fn, zeta)
    t, f, phi = _log_sweep(60.0, 5.0, 40.0)
    x = amp * np.sin(phi)
    _, y, _ = scipy.signal.lsim(sysc, x, t)
    c = an.track_sweep(
        t, f, x, np.column_stack([y, y, y]), phase_rad=phi, excitation_amplitude_mps2=amp
    )
    r = an.find_resonance(c, 2)
    w, h = scipy.signal.freqresp(sysc, w=2 * np.pi * np.linspace(10, 20, 200001))
    k = int(np.argmax(np.abs(h)))
    f_true, a_true = w[k] / (2 * np.pi), amp * abs(h[k])
    assert not r.at_edge
    assert abs(20 * np.log10(r.peak_mps2 / a_true)) < 0.5
    assert abs(r.freq_hz - f_true) < 2 * zeta * fn * 0.5  # within half the bandwidth
    assert r.magnification_db == pytest.approx(20 * np.log10(r.peak_mps2 / amp))
    # half-power bandwidth about 2 zeta fn
    assert r.bandwidth_hz == pytest.approx(2 * zeta * fn, rel=0.15)


def test_too_fast_sweep_through_sharp_resonance_is_rejected():
    sysc = _second_order_base_excited(14.5, 0.01)
    t, f, phi = _log_sweep(10.0, 5.0, 40.0)
    x = 0.5 * np.sin(phi)
    _, y, _ = scipy.signal.lsim(sysc, x, t)
    c = an.track_sweep(t, f, x, y, phase_rad=phi, excitation_amplitude_mps2=0.5)
    with pytest.raises(InputError, match=r"too (fast|coarse)"):
        an.find_resonance(c, 0, source="run.mcap")


def test_too_coarse_tracking_window_is_rejected():
    # steady-state response of a sharp mode (B = 0.145 Hz), sampled at 500 Hz
    fs, T = 500.0, 400.0
    t = np.arange(int(T * fs)) / fs
    f, phi = sweep_frequency_hz(t, 13.0, 16.0, T), sweep_phase_rad(t, 13.0, 16.0, T)
    _, h = scipy.signal.freqresp(_second_order_base_excited(14.5, 0.005), w=2 * np.pi * f)
    y = 0.5 * np.abs(h) * np.sin(phi + np.angle(h))
    c = an.track_sweep(t, f, 0.5 * np.sin(phi), y, phase_rad=phi, cycles=200, step_cycles=20)
    with pytest.raises(InputError, match="too coarse"):
        an.find_resonance(c, 0)
    fine = an.track_sweep(t, f, 0.5 * np.sin(phi), y, phase_rad=phi)
    r = an.find_resonance(fine, 0)  # 4 cycles: resolved, peak within 1 %
    assert r.peak_mps2 == pytest.approx(0.5 * np.abs(h).max(), rel=0.01)


def test_sweep_too_short_is_rejected():
    t, f, phi = _log_sweep(60.0)
    t, f, phi = t[:5000], f[:5000], phi[:5000]  # the first second: 5 cycles at 5 Hz
    with pytest.raises(InputError, match="too short"):
        an.track_sweep(t, f, np.sin(phi), np.sin(phi), phase_rad=phi)


def test_edge_maximum_is_flagged():
    t, f, phi = _log_sweep(20.0)
    c = an.track_sweep(t, f, np.sin(phi), (10.0 / f) * np.sin(phi), phase_rad=phi)
    r = an.find_resonance(c, 0)
    assert r.at_edge and r.notes


def test_sine_fit_amplitude_and_phase():
    t = np.arange(int(2.37 * FS)) / FS
    y = 0.42 * np.cos(2 * np.pi * 15 * t - 0.7) + 0.01 + 1e-3 * np.sin(2 * np.pi * 3 * t)
    fit = an.sine_fit(t, y, 15.0)
    assert fit.periods == 35
    assert fit.amplitude == pytest.approx(0.42, rel=1e-3)
    assert fit.phase_rad == pytest.approx(-0.7, abs=1e-3)
    assert fit.offset == pytest.approx(0.01, abs=1e-3)
    assert an.dominant_frequency(t, y) == pytest.approx(15.0, abs=0.02)
    with pytest.raises(InputError, match="shorter than one period"):
        an.sine_fit(t[:100], y[:100], 15.0)


def test_h1_recovers_known_filter():
    rng = np.random.default_rng(1)
    x = rng.standard_normal(200_000)
    b, a = scipy.signal.butter(2, 20.0, fs=FS)  # a known linear filter
    y = np.column_stack([scipy.signal.lfilter(b, a, x), 0.5 * x])
    est = an.h1_estimate(x, y, FS, nperseg=4096)
    _, h_true = scipy.signal.freqz(b, a, worN=est.freq_hz, fs=FS)
    band = (est.freq_hz > 2) & (est.freq_hz < 60)
    assert np.max(np.abs(np.abs(est.h[band, 0]) / np.abs(h_true[band]) - 1)) < 0.03
    assert np.max(np.abs(np.angle(est.h[band, 0] / h_true[band]))) < 0.03
    assert np.allclose(est.h[band, 1], 0.5, rtol=1e-6)
    assert np.all(est.coherence[band, 0] > 0.99)


def test_current_and_timing_summaries():
    i = np.zeros((100, 6))
    i[10, 2] = -0.42
    i[20, 5] = 0.3
    mask = np.zeros(100, dtype=np.uint64)
    mask[10] = 1 << 2
    s = an.current_summary(i, 0.42, mask)
    assert s.peak_a[2] == 0.42 and s.peak_a[5] == 0.3 and s.within_limit
    assert list(s.saturated_ticks) == [0, 0, 1, 0, 0, 0]
    lat = np.arange(100) * 1000
    ts = an.timing_summary(lat, lat // 2, np.r_[np.zeros(50), np.ones(50) * 3])
    assert ts.latency_max_ns == 99000 and ts.overruns == 3
    assert ts.latency_p50_ns == pytest.approx(np.percentile(lat, 50))
