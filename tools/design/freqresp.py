"""Frequency responses and their peaks: modal form for plants, balanced solves for
badly scaled controllers, refinement at the peak."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.optimize


@dataclass(frozen=True)
class Peak:
    """Largest gain of one channel over a band: frequency in Hz, gain (output/input units)."""

    frequency_hz: float
    gain: float

    @property
    def db(self) -> float:
        return float(20 * np.log10(self.gain))


def points(f_hz: np.ndarray, dt_s: float = 0.0) -> np.ndarray:
    """Evaluation points: s = j 2 pi f (continuous) or z = exp(j 2 pi f dt) (discrete)."""
    s = 2j * np.pi * np.asarray(f_hz, dtype=float)
    return np.exp(s * dt_s) if dt_s else s


def response(A, B, C, D, s: np.ndarray) -> np.ndarray:
    """Frequency response at complex points ``s``: array n_out x n_in x len(s).

    Uses the modal form when the eigenvectors are well conditioned, otherwise
    python-control's evaluation (SLICOT TB05AD with balancing), which stays accurate for
    badly scaled systems such as a controller with a pole at 1e11 rad/s.
    """
    A, B, C, D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (A, B, C, D))
    s = np.atleast_1d(s)
    if A.size == 0:
        return np.repeat(D[:, :, None], len(s), axis=2).astype(complex)
    lam, V = np.linalg.eig(A)
    if np.linalg.cond(V) < 1e6 and np.max(np.abs(lam)) < 1e7:
        Bm = np.linalg.solve(V, B)
        Cm = C @ V
        H = np.einsum("ik,kjs->ijs", Cm, Bm[:, :, None] / (s[None, None, :] - lam[:, None, None]))
        return H + D[:, :, None]
    import control  # SLICOT TB05AD (balancing + Hessenberg): accurate when badly scaled

    return np.asarray(control.ss(A, B, C, D)(s, warn_infinite=False)).reshape(
        C.shape[0], B.shape[1], len(s)
    )


def peak_of(
    gain: Callable[[np.ndarray], np.ndarray], f_lo_hz: float, f_hi_hz: float, n: int = 3000
) -> Peak:
    """Peak of a gain function of frequency (Hz) over a band: log grid, then refinement."""
    f = np.geomspace(f_lo_hz, f_hi_hz, n)
    g = gain(f)
    i = int(np.argmax(g))
    lo, hi = f[max(i - 1, 0)], f[min(i + 1, n - 1)]
    r = scipy.optimize.minimize_scalar(
        lambda fx: -float(gain(np.array([fx]))[0]),
        bounds=(lo, hi),
        method="bounded",
        options={"xatol": 1e-6},
    )
    if -r.fun > g[i]:
        return Peak(float(r.x), float(-r.fun))
    return Peak(float(f[i]), float(g[i]))


def peak(
    A, B, C, D, output: int, input_: int, f_lo_hz: float, f_hi_hz: float, dt_s: float = 0.0
) -> Peak:
    """Peak gain of one output/input pair of a state-space system over a band.

    ``dt_s`` > 0 evaluates a discrete system on the unit circle.
    """
    Bc, Cr, Dr = B[:, [input_]], C[[output], :], D[[output]][:, [input_]]
    return peak_of(
        lambda f: np.abs(response(A, Bc, Cr, Dr, points(f, dt_s))[0, 0]), f_lo_hz, f_hi_hz
    )
