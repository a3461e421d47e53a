"""Black-box discrete state-space fit to FRF data: the frequency-domain subspace method
(McKelvey, Akcay, Ljung 1996, "Subspace-based multivariable system identification from
frequency response data", IEEE TAC 41(7)), with numpy only.

Given G_k (p x m) at z_k = exp(j w_k T): stack the q-row block Hankel-like matrices
``Y = [G_k; z_k G_k; ..; z_k^(q-1) G_k]`` and ``U = [I; z_k I; ..]`` over k (real and
imaginary parts side by side), project out U by an LQ factorisation, take the n
dominant left singular vectors as the extended observability matrix, read C and A from
its shift structure, then B and D by linear least squares on the data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SubspaceFit:
    """A discrete model (A, B, C, D) at ``period_s`` and its fit percentage on the data."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    order: int
    fit_percent: float


def fit_percent(G_data: np.ndarray, G_model: np.ndarray, weight: np.ndarray | None = None):
    """100 (1 - ||G_data - G_model|| / ||G_data||), Frobenius over all entries (weighted)."""
    w = 1.0 if weight is None else weight
    num = np.sqrt(np.sum(w * np.abs(G_data - G_model) ** 2))
    den = np.sqrt(np.sum(w * np.abs(G_data) ** 2))
    return float(100.0 * (1.0 - num / den))


def evaluate(A, B, C, D, z: np.ndarray) -> np.ndarray:
    """C (zI - A)^-1 B + D at the points z: (n_f, p, m)."""
    n = A.shape[0]
    M = z[:, None, None] * np.eye(n)[None] - A[None]
    return C[None] @ np.linalg.solve(M, np.broadcast_to(B, (len(z), *B.shape))) + D[None]


def _bd(A, C, G, z):
    """Least-squares B, D for fixed A, C (real)."""
    n, p, m = A.shape[0], C.shape[0], G.shape[2]
    K = C[None] @ np.linalg.inv(z[:, None, None] * np.eye(n)[None] - A[None])  # (f, p, n)
    # G_k = K_k B + D  ->  columns of B, D for each input j: [K_k, I] [b_j; d_j] = G_k[:, j]
    Phi = np.concatenate([K, np.broadcast_to(np.eye(p), (len(z), p, p))], axis=2)
    Phi = Phi.reshape(-1, n + p)
    Phi_r = np.vstack([Phi.real, Phi.imag])
    rhs = G.reshape(-1, m)
    rhs_r = np.vstack([rhs.real, rhs.imag])
    sol, *_ = np.linalg.lstsq(Phi_r, rhs_r, rcond=None)
    return sol[:n], sol[n:]


def _observability_basis(G: np.ndarray, z: np.ndarray, q: int) -> np.ndarray:
    """Left singular vectors of the projected block Hankel data (q p rows), descending."""
    n_f, p, m = G.shape
    zp = z[None, :] ** np.arange(q)[:, None]  # (q, n_f)
    Y = zp[:, :, None, None] * G[None]  # (q, n_f, p, m): z_k^r G_k
    Y = np.transpose(Y, (0, 2, 1, 3)).reshape(q * p, n_f * m)
    U = zp[:, :, None, None] * np.eye(m)[None, None]
    U = np.transpose(U, (0, 2, 1, 3)).reshape(q * m, n_f * m)
    Yr = np.hstack([Y.real, Y.imag])
    Ur = np.hstack([U.real, U.imag])
    R = np.linalg.qr(np.vstack([Ur, Yr]).T, mode="r").T  # lower triangular
    Us, _, _ = np.linalg.svd(R[q * m :, q * m :], full_matrices=False)
    return Us


def _from_basis(Us: np.ndarray, G: np.ndarray, z: np.ndarray, order: int) -> SubspaceFit:
    p = G.shape[1]
    obs = Us[:, :order]
    C = obs[:p]
    A = np.linalg.lstsq(obs[:-p], obs[p:], rcond=None)[0]
    B, D = _bd(A, C, G, z)
    return SubspaceFit(A, B, C, D, order, fit_percent(G, evaluate(A, B, C, D, z)))


def fit(G: np.ndarray, z: np.ndarray, order: int, q: int | None = None) -> SubspaceFit:
    """Subspace fit of order ``order`` to G (n_f, p, m) at unit-circle points z (n_f,);
    ``q`` block rows (default order + 2)."""
    return _from_basis(_observability_basis(G, z, q or order + 2), G, z, order)


def select_order(
    G: np.ndarray, z: np.ndarray, orders: range = range(2, 41, 2), tolerance: float = 5.0
) -> tuple[SubspaceFit, list[tuple[int, float]]]:
    """The smallest order whose fit is within ``tolerance`` percentage points of the best
    (one projection with q = max order + 2 block rows for all orders); with the
    (order, fit %) table."""
    p = G.shape[1]
    q = max(orders) // p + 2
    Us = _observability_basis(G, z, q)
    fits = [_from_basis(Us, G, z, n) for n in orders if n <= Us.shape[1] - p]
    best = max(f.fit_percent for f in fits)
    chosen = next(f for f in fits if f.fit_percent >= best - tolerance)
    return chosen, [(f.order, f.fit_percent) for f in fits]
