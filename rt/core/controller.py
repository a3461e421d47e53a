"""The discrete state-space controller and the amplifier stage, for the real-time path.

Per tick (no allocation, three numpy calls, no attribute lookup)::

    [x[k+1]; u[k]] = [[A, B], [C, D]] @ [x[k]; y[k]]     (one matvec into a buffer)
    i[k] = clip(u[k] / k_M, -limit, +limit)              (per leg, A)

The two state buffers alternate so the next product reads the state it just wrote. The
product is ``M.dot(v, out=w)`` (numpy's BLAS dgemv, the same call ``np.dot`` makes, without
the dispatch wrapper): the order of its sums is BLAS's, so a compiled twin of this step
(hilrt.rt.core.kernel) calls that same dgemv rather than reimplementing it.
"""

from __future__ import annotations

import numpy as np

from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import N_LEGS
from hilrt.rt.formats.ssfile import ControllerFile

_BITS = (1 << np.arange(N_LEGS)).astype(np.int64)
_max = np.maximum.reduce  # the ufunc's own reduce: no Python wrapper on the hot path


class DiscreteController:
    """x[k+1] = A x[k] + B y[k], u[k] = C x[k] + D y[k] from a controller file."""

    def __init__(self, cf: ControllerFile, period_ns: int, source: str | None = None):
        ts_ns = cf.sample_time_s * 1e9
        if abs(ts_ns - period_ns) > 1e-6 * period_ns:
            raise InputError(
                source or cf.source,
                "sample_time_s",
                f"controller sample time {cf.sample_time_s:g} s does not match the loop period "
                f"{period_ns * 1e-9:g} s",
            )
        self.file = cf
        n = cf.n_states
        self.n_states = n
        self._M = np.ascontiguousarray(np.block([[cf.A, cf.B], [cf.C, cf.D]]))
        self._v = np.zeros(n + N_LEGS)
        self._w = np.zeros(n + N_LEGS)
        self._phase = [0]
        """0: x[k] in ``_v``, the product goes to ``_w``; 1: the other way round."""
        v, w = self._v, self._w
        # the two phases: (input y slot, source, destination, output u slot)
        self._phases = ((v[n:], v, w, w[n:]), (w[n:], w, v, v[n:]))

    @property
    def state(self) -> np.ndarray:
        """x[k] (a view; valid until the next step)."""
        return self._phases[self._phase[0]][1][: self.n_states]

    def reset(self, state: np.ndarray | None = None) -> None:
        """x = 0 (or ``state``)."""
        self._v[:] = 0.0
        self._w[:] = 0.0
        self._phase[0] = 0
        if state is not None:
            self._v[: self.n_states] = state

    def step(self, y: np.ndarray, u_out: np.ndarray) -> None:
        """One tick: y (6 leg accelerations, m/s^2) -> u_out (6 leg forces, N), state advanced."""
        phase = self._phase
        y_in, src, dst, u = self._phases[phase[0]]
        y_in[:] = y
        np.dot(self._M, src, out=dst)
        u_out[:] = u
        phase[0] ^= 1

    def stepper(self, y: np.ndarray, u_out: np.ndarray):
        """``step(y, u_out)`` bound to these two buffers, as a function of no arguments,
        for the loop's tick (three numpy calls, no attribute lookup; the same arithmetic).
        Valid across :meth:`reset`; a subclass that overrides :meth:`step` gets it."""
        if type(self).step is not DiscreteController.step:
            step = self.step
            return lambda: step(y, u_out)
        phases, dot, copy = self._phases, self._M.dot, np.copyto
        phase = self._phase

        def tick() -> None:
            y_in, src, dst, u = phases[phase[0]]
            copy(y_in, y)
            dot(src, out=dst)
            copy(u_out, u)
            phase[0] ^= 1

        return tick

    def kernel_view(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
        """``(M, v, w, phase)``: the stacked matrix, the two state buffers and the phase
        box (0: x[k] in v), for a compiled twin of :meth:`step` (hilrt.rt.core.batch) that
        steps them in place."""
        return self._M, self._v, self._w, self._phase

    def bumpless_state(self, y: np.ndarray, u_now: np.ndarray) -> np.ndarray:
        """A state x0 with C x0 + D y closest to ``u_now`` (least squares), for a switch
        to this controller without an output jump."""
        cf = self.file
        if self.n_states == 0:
            return np.zeros(0)
        target = u_now - cf.D @ y
        x0, *_ = np.linalg.lstsq(cf.C, target, rcond=None)
        return x0


class Amplifier:
    """Force -> current through k_M, clipped per leg at +-limit; counts saturations."""

    def __init__(self, force_constant_n_per_a: float, current_limit_a: float):
        self.inv_km = 1.0 / float(force_constant_n_per_a)
        self.limit_a = float(current_limit_a)
        self._limit2 = self.limit_a * self.limit_a
        self._abs = np.zeros(N_LEGS)
        self._sat = np.zeros(N_LEGS, dtype=bool)
        self.saturations = np.zeros(N_LEGS, dtype=np.int64)
        """Ticks each leg was clipped (cumulative)."""

    def convert(self, force_n: np.ndarray, current_a: np.ndarray) -> int:
        """current_a = clip(force_n / k_M); returns the bit mask of clipped legs (0 if none)."""
        np.multiply(force_n, self.inv_km, out=current_a)
        # Fast path: sum of squares <= limit^2 implies every |i| <= limit (one call).
        if np.dot(current_a, current_a) <= self._limit2:
            return 0
        return self._clip(current_a)

    def converter(self, force_n: np.ndarray, current_a: np.ndarray):
        """``convert(force_n, current_a)`` bound to these two buffers, as a function of no
        arguments returning the mask (two numpy calls on the common, unclipped path; the
        same arithmetic and counts)."""
        mul, inv_km, sq, limit2 = np.multiply, self.inv_km, current_a.dot, self._limit2
        slow = self._clip

        def convert() -> int:
            mul(force_n, inv_km, out=current_a)
            if sq(current_a) <= limit2:
                return 0
            return slow(current_a)

        return convert

    def _clip(self, current_a: np.ndarray) -> int:
        """The clip after the fast path failed (``convert``'s second half)."""
        if _max(np.abs(current_a, out=self._abs)) <= self.limit_a:
            return 0
        np.greater(self._abs, self.limit_a, out=self._sat)
        np.clip(current_a, -self.limit_a, self.limit_a, out=current_a)
        self.saturations += self._sat
        return int(np.dot(self._sat, _BITS))
