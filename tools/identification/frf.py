"""Multi-input FRF estimation from sampled records: spectral matrices, H1, H2, IV, coherence.

Conventions (scipy.signal.csd's): the cross spectrum of a (column) and b (row) is
``S_ab = mean over segments of conj(A) B`` with a Hann window, one-sided, scaled as
``scipy.signal.csd(a, b, fs, window="hann", nperseg, detrend=False)`` (density, units^2/Hz,
50 % overlap; no detrending: the estimates start several bins above DC).
:func:`spectra` returns ``S[f, i, j] = csd(sig_j, sig_i)`` = E[X_i conj(X_j)], so for
column vectors ``y``, ``x``: ``S_yx = E[y x^H]``.

Estimators for ``y = G x + v`` (G: n_y x n_x per frequency), all optionally band-averaged
over ``band`` adjacent bins (spectra summed before solving; needed when each bin is
excited by one input only, as with the zippered multisine of hilrt.rt.signals.testsignal):

* H1 = S_yx S_xx^-1 (unbiased by output noise, open loop);
* IV = S_yz S_xz^-1 with instruments z uncorrelated with v (the indirect / closed-loop
  estimate: z = the test signal and the measured base input; equals H1 when x = z);
* H2 = S_yy S_xy^-1 for square G (unbiased by input noise);
* multiple coherence per output, gamma_i^2 = 1 - S_vv,ii / S_yy,ii with v = y - G x.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal


@dataclass(frozen=True)
class Spectra:
    """Cross-spectral matrix of stacked channels: S (n_f, n, n), frequencies f_hz (n_f,),
    the number of Welch segments averaged, and the sampling rate."""

    f_hz: np.ndarray
    S: np.ndarray
    n_segments: int
    fs_hz: float

    def block(self, rows: slice | list[int], cols: slice | list[int]) -> np.ndarray:
        """Sub-matrix S[:, rows, cols]."""
        return self.S[:, rows][:, :, cols]


def segment_ffts(x: np.ndarray, fs_hz: float, nperseg: int) -> tuple[np.ndarray, np.ndarray]:
    """Windowed one-sided FFTs of 50 %-overlapping Hann segments of the columns of ``x``
    (n, c): (frequencies (n_f,), X (n_seg, n_f, c)), scaled so that ``mean(conj(X_a) X_b)``
    is scipy.signal.csd's density."""
    win = scipy.signal.get_window("hann", nperseg)
    step = nperseg // 2
    n_seg = (x.shape[0] - nperseg) // step + 1
    if n_seg < 1:
        raise ValueError("record shorter than one segment")
    idx = np.arange(nperseg)[None, :] + step * np.arange(n_seg)[:, None]
    seg = x[idx] * win[None, :, None]  # (n_seg, nperseg, c)
    X = np.fft.rfft(seg, axis=1)
    scale = np.full(X.shape[1], 2.0 / (fs_hz * float(np.sum(win * win))))
    scale[0] = 1.0 / (fs_hz * float(np.sum(win * win)))
    if nperseg % 2 == 0:
        scale[-1] = scale[0]
    X *= np.sqrt(scale)[None, :, None]
    return np.fft.rfftfreq(nperseg, 1.0 / fs_hz), X


def spectra(
    x: np.ndarray, fs_hz: float, nperseg: int, f_lo_hz: float = 0.0, f_hi_hz: float = np.inf
) -> Spectra:
    """All cross spectra of the columns of ``x`` (n, c): S[f, i, j] = E[X_i conj(X_j)],
    at the bins within ``[f_lo_hz, f_hi_hz]``."""
    f, X = segment_ffts(np.asarray(x, dtype=float), fs_hz, nperseg)
    keep = (f >= f_lo_hz) & (f <= f_hi_hz)
    f, X = f[keep], X[:, keep]
    S = np.einsum("sfi,sfj->fij", X, X.conj()) / X.shape[0]
    return Spectra(f, S, X.shape[0], fs_hz)


def band_sum(S: np.ndarray, band: int) -> np.ndarray:
    """Sum of ``band`` adjacent bins (n_f // band groups): (n_groups, ...)."""
    n = (S.shape[0] // band) * band
    return S[:n].reshape(n // band, band, *S.shape[1:]).sum(axis=1)


def band_centres(f_hz: np.ndarray, band: int) -> np.ndarray:
    n = (len(f_hz) // band) * band
    return f_hz[:n].reshape(-1, band).mean(axis=1)


def iv_estimate(S_yz: np.ndarray, S_xz: np.ndarray) -> np.ndarray:
    """G = S_yz S_xz^-1 per frequency (n_f, n_y, n_x); NaN where S_xz is singular."""
    out = np.full((S_yz.shape[0], S_yz.shape[1], S_xz.shape[1]), np.nan + 0j)
    cond = np.linalg.cond(S_xz)
    ok = np.isfinite(cond) & (cond < 1e10)
    if np.any(ok):
        # G S_xz = S_yz  <=>  S_xz^T G^T = S_yz^T
        out[ok] = np.swapaxes(
            np.linalg.solve(np.swapaxes(S_xz[ok], 1, 2), np.swapaxes(S_yz[ok], 1, 2)), 1, 2
        )
    return out


def residual_psd(G: np.ndarray, S_yy: np.ndarray, S_yx: np.ndarray, S_xx: np.ndarray):
    """Diagonal of S_vv = S_yy - G S_xy - S_yx G^H + G S_xx G^H (v = y - G x), real (n_f, n_y)."""
    GH = np.conj(np.swapaxes(G, 1, 2))
    Svv = S_yy - G @ np.conj(np.swapaxes(S_yx, 1, 2)) - S_yx @ GH + G @ S_xx @ GH
    return np.maximum(np.real(np.einsum("fii->fi", Svv)), 0.0)


def multiple_coherence(Svv: np.ndarray, S_yy: np.ndarray) -> np.ndarray:
    """gamma^2 per output (n_f, n_y), in [0, 1]."""
    syy = np.real(np.einsum("fii->fi", S_yy))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.clip(1.0 - Svv / syy, 0.0, 1.0)


def h2_estimate(S_yy: np.ndarray, S_xy: np.ndarray) -> np.ndarray:
    """H2 = S_yy S_xy^-1 (square systems), per frequency."""
    return iv_estimate(S_yy, S_xy)


def conditioned(S: np.ndarray, a: list[int], b: list[int], c: list[int]) -> np.ndarray:
    """S_ab.c = S_ab - S_ac S_cc^-1 S_cb: the cross spectra of a and b with the linear
    effect of c removed (partial spectra; c = [] returns S_ab)."""
    Sab = S[:, a][:, :, b]
    if not c:
        return Sab
    Sac, Scc, Scb = S[:, a][:, :, c], S[:, c][:, :, c], S[:, c][:, :, b]
    return Sab - Sac @ np.linalg.solve(Scc, Scb)
