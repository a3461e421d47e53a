"""Per-signal min/max envelope of the tick stream over fixed time intervals.

Interval ``j`` holds the ticks with ``floor(tick * period_ns * rate_hz / 1e9) == j``,
so the mean output rate is exactly ``rate_hz`` for any loop period (no rounding of
a decimation factor) and a tick gap only shortens its interval. Every output row
has, per signal column, the minimum and the maximum over its interval (NaN
samples ignored; NaN when all are NaN) and the last value: a 1-tick spike shows
in the max even at 50 Hz. Vectorised over a ring batch (``np.fmin.reduceat``);
the only per-batch allocations are the few output arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hilrt.rt.formats import logschema as ls
from hilrt.rt.formats.runconfig import LIVE_RATE_DEFAULT_HZ, LIVE_RATE_MAX_HZ, LIVE_RATE_MIN_HZ

DEFAULT_SIGNALS: tuple[str, ...] = (
    "leg_accel_mps2",
    "payload_accel_mps2",
    "base_accel_mps2",
    "excitation_mps2",
    "force_cmd_n",
    "current_cmd_a",
    "wake_latency_ns",
    "compute_ns",
)
"""Tick fields enveloped on the live channel (float64 or int64 fields, scalar or array)."""


def envelope_schema(fields: tuple[str, ...] = DEFAULT_SIGNALS) -> dict:
    """JSON schema of one ``min``/``max``/``last`` envelope: per field an array of its
    elements (a scalar field too, ``[x]``), numbers (the envelope is float; NaN is null)."""
    counts = {f.name: f.count for f in ls.TICK_FIELDS}
    item = {"type": ["number", "null"]}
    return {
        "type": "object",
        "properties": {
            n: {"type": "array", "items": item, "minItems": counts[n], "maxItems": counts[n]}
            for n in fields
        },
    }


RATE_MIN_HZ = LIVE_RATE_MIN_HZ
RATE_MAX_HZ = LIVE_RATE_MAX_HZ
RATE_DEFAULT_HZ = LIVE_RATE_DEFAULT_HZ


def signal_columns(fields: tuple[str, ...]) -> list[tuple[str, int]]:
    """(field, count) for each field; ValueError naming an unknown or non-numeric one."""
    out = []
    for f in fields:
        if f not in ls.TICK_DTYPE.names:
            raise ValueError(f"unknown tick field {f!r}")
        dt = ls.TICK_DTYPE.fields[f][0]
        count = int(np.prod(dt.shape)) if dt.shape else 1
        out.append((f, count))
    return out


@dataclass
class Envelope:
    """k completed intervals: last tick and its time, and (k, S) min / max / last values."""

    tick: np.ndarray
    t_ns: np.ndarray
    n: np.ndarray
    """ticks in each interval"""
    lo: np.ndarray
    hi: np.ndarray
    last: np.ndarray
    mode: np.ndarray
    overruns: np.ndarray
    fault_code: np.ndarray
    """largest fault code in the interval"""
    saturated_mask: np.ndarray
    """OR of the interval's masks"""

    def __len__(self) -> int:
        return len(self.tick)


class EnvelopeDecimator:
    """Feed structured tick batches (TICK_DTYPE, in tick order); get completed intervals."""

    def __init__(
        self,
        period_ns: int,
        rate_hz: int = RATE_DEFAULT_HZ,
        fields: tuple[str, ...] = DEFAULT_SIGNALS,
        max_batch: int = 65536,
    ) -> None:
        if period_ns <= 0:
            raise ValueError("period_ns must be > 0")
        self.period_ns = int(period_ns)
        self.columns = signal_columns(fields)
        self.width = sum(c for _, c in self.columns)
        self.rate_hz = 0
        self.set_rate(rate_hz)
        cap = max_batch + self.max_interval_ticks + 1
        self._x = np.empty((cap, self.width), dtype=np.float64)
        self._st = np.empty(cap, dtype=ls.TICK_DTYPE)
        """the carried open interval, then the batch (a structured copy is a memcpy)"""
        self._ncarry = 0

    @property
    def max_interval_ticks(self) -> int:
        return -(-1_000_000_000 // (self.period_ns * RATE_MIN_HZ)) + 1

    def set_rate(self, rate_hz: int) -> None:
        """Output rate, Hz (RATE_MIN_HZ..RATE_MAX_HZ, at most the loop rate); takes effect
        at the next interval boundary of the new grid (the carried partial interval is kept)."""
        if isinstance(rate_hz, bool) or not isinstance(rate_hz, int | np.integer):
            raise ValueError(f"rate must be an integer number of Hz, got {rate_hz!r}")
        loop_hz = 1e9 / self.period_ns
        if not RATE_MIN_HZ <= rate_hz <= RATE_MAX_HZ or rate_hz > loop_hz:
            raise ValueError(
                f"rate must be {RATE_MIN_HZ}..{min(RATE_MAX_HZ, int(loop_hz))} Hz, got {rate_hz}"
            )
        self.rate_hz = int(rate_hz)

    def _interval(self, ticks: np.ndarray) -> np.ndarray:
        return (ticks.astype(np.int64) * (self.period_ns * self.rate_hz)) // 1_000_000_000

    def feed(self, st: np.ndarray) -> Envelope | None:
        """Add a batch; the intervals it completes (None when none did).

        The last interval stays open (carried) until a tick of a later interval arrives.
        """
        m = self._ncarry
        n = m + len(st)
        if n == 0:
            return None
        if n > len(self._st):
            grown = np.empty(n, dtype=ls.TICK_DTYPE)
            grown[:m] = self._st[:m]
            self._st = grown
            self._x = np.empty((n, self.width), dtype=np.float64)
        self._st[m:n] = st
        st = self._st[:n]
        idx = self._interval(st["tick"])
        starts = np.flatnonzero(idx[1:] != idx[:-1]) + 1  # first row of each new interval
        if len(starts) == 0:
            self._ncarry = n
            return None
        end = int(starts[-1])  # rows [end:] are the open interval
        seg = np.empty(len(starts), dtype=np.intp)
        seg[0] = 0
        seg[1:] = starts[:-1]
        x = self._x[:end]
        c = 0
        for f, count in self.columns:
            x[:, c : c + count] = st[f][:end].reshape(end, count)
            c += count
        lo = np.fmin.reduceat(x, seg, axis=0)
        hi = np.fmax.reduceat(x, seg, axis=0)
        lastrow = starts - 1
        head = st[:end]
        out = Envelope(
            tick=head["tick"][lastrow],
            t_ns=head["t_ns"][lastrow],
            n=starts - seg,
            lo=lo,
            hi=hi,
            last=x[lastrow],
            mode=head["mode"][lastrow],
            overruns=head["overruns"][lastrow],
            fault_code=np.maximum.reduceat(head["fault_code"], seg),
            saturated_mask=np.bitwise_or.reduceat(head["saturated_mask"], seg),
        )
        # the open interval moves to the front (after the outputs copied what they need)
        self._ncarry = n - end
        self._st[: self._ncarry] = st[end:n].copy()
        return out

    def reset(self) -> None:
        """Forget the open interval (the next batch starts a fresh one)."""
        self._ncarry = 0

    def views(self, rows: np.ndarray) -> list[dict[str, np.ndarray]]:
        """(k, S) rows as k {field: row slice} (numpy views, NaN kept: for an encoder that
        writes arrays and NaN as null itself)."""
        out = []
        for row in rows:
            d = {}
            c = 0
            for f, count in self.columns:
                d[f] = row[c : c + count]
                c += count
            out.append(d)
        return out

    def split(self, rows: np.ndarray) -> list[dict[str, list[float | None]]]:
        """(k, S) rows as k {field: [values]} (NaN as None, for JSON); one ``tolist`` and
        one NaN test for the whole batch."""
        out = []
        nan = np.isnan(rows).any(axis=1).tolist()
        for vals, has_nan in zip(rows.tolist(), nan, strict=True):
            d: dict[str, list[float | None]] = {}
            c = 0
            for f, count in self.columns:
                v = vals[c : c + count]
                d[f] = [None if x != x else x for x in v] if has_nan else v
                c += count
            out.append(d)
        return out
