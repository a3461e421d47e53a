"""FRF estimation (hilrt.tools.identification.frf) against scipy.signal.csd / freqz, and the
subspace fit (hilrt.tools.identification.subspace) against a known system from python-control."""

from __future__ import annotations

import control
import numpy as np
import scipy.signal

from hilrt.tools.identification import frf, subspace

FS = 1000.0


def test_spectra_equal_scipy_csd():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((20000, 3))
    sp = frf.spectra(x, FS, 512)
    for i in range(3):
        for j in range(3):
            f, ref = scipy.signal.csd(
                x[:, j], x[:, i], FS, window="hann", nperseg=512, detrend=False
            )
            assert np.allclose(sp.f_hz, f)
            assert np.allclose(sp.S[:, i, j], ref, rtol=1e-10, atol=1e-14)


def test_iv_recovers_a_feedback_loop_where_h1_is_biased():
    """y = G u + v with u = r - K y (feedback): the IV estimate with z = r is unbiased,
    H1 (S_yu S_uu^-1) is pulled towards -1/K by the noise fed back."""
    rng = np.random.default_rng(2)
    n = 200_000
    b, a = scipy.signal.butter(2, 0.1)  # G: a discrete low-pass
    r = rng.standard_normal(n)
    v = 0.5 * rng.standard_normal(n)
    k_fb = 0.5
    b0, b1, b2 = (float(c) for c in b)
    a1, a2 = float(a[1]), float(a[2])
    y, u, yc = np.zeros(n), np.zeros(n), np.zeros(n)
    for t in range(2, n):  # direct form: u[t] uses the measured y[t-1]
        u[t] = r[t] - k_fb * y[t - 1]
        yc[t] = b0 * u[t] + b1 * u[t - 1] + b2 * u[t - 2] - a1 * yc[t - 1] - a2 * yc[t - 2]
        y[t] = yc[t] + v[t]
    data = np.column_stack([y, u, r])
    sp = frf.spectra(data, FS, 1024, 5.0, 40.0)
    G_iv = frf.iv_estimate(sp.block([0], [2]), sp.block([1], [2]))[:, 0, 0]
    G_h1 = frf.iv_estimate(sp.block([0], [1]), sp.block([1], [1]))[:, 0, 0]
    _, G_true = scipy.signal.freqz(b, a, worN=sp.f_hz, fs=FS)
    err_iv = np.median(np.abs(G_iv / G_true - 1))
    err_h1 = np.median(np.abs(G_h1 / G_true - 1))
    assert err_iv < 0.05
    assert err_h1 > 3 * err_iv


def _random_system(seed: int):
    """control.drss (which draws from numpy's global RNG) with a fixed seed, the global
    state restored after. Unseeded, drss sometimes repeats a pole on purpose; a mode that
    is then neither distinct nor excited can come back anywhere, so the test was flaky."""
    saved = np.random.get_state()
    try:
        np.random.seed(seed)
        return control.drss(6, 3, 2, strictly_proper=False)
    finally:
        np.random.set_state(saved)


def test_subspace_finds_a_known_system_and_its_poles():
    sys = _random_system(2)
    poles = np.linalg.eigvals(sys.A)
    assert min(abs(a - b) for i, a in enumerate(poles) for b in poles[i + 1 :]) > 0.1
    A = sys.A * 0.95 / max(1.0, np.max(np.abs(np.linalg.eigvals(sys.A))))
    sys = control.ss(A, sys.B, sys.C, sys.D, True)
    z = np.exp(1j * np.linspace(0.02, 3.1, 300))
    G = np.array([np.asarray(sys(zz)).reshape(3, 2) for zz in z])
    fit = subspace.fit(G, z, 6)
    assert fit.fit_percent > 99.99
    assert np.allclose(
        np.sort_complex(np.linalg.eigvals(fit.A)),
        np.sort_complex(np.linalg.eigvals(A)),
        atol=1e-6,
    )
    chosen, table = subspace.select_order(G, z, range(2, 13, 2), tolerance=0.01)
    assert chosen.order == 6
    assert [n for n, _ in table] == [2, 4, 6, 8, 10, 12]
