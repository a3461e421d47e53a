"""Triggered scope capture over the full-rate tick stream (halscope / ControlDesk style).

A capture is ``length`` consecutive ticks around the trigger tick ``t0``: the
first ``round(pre_fraction * length)`` ticks before it, ``t0`` and the rest after.
Triggers:

- ``level``: the scalar ``field`` (``name`` or ``name[i]``) crosses ``level``; rising
  means ``x[k-1] < level <= x[k]``, falling ``x[k-1] > level >= x[k]``, either one of
  the two (NaN never crosses);
- ``event``: ``fault`` (fault_code 0 -> nonzero), ``overrun`` (the overrun counter
  grows), ``state`` (mode changes), or ``manual`` (:meth:`Scope.force`: the next tick).

Modes: ``single`` (one capture, then idle), ``normal`` (re-arms after each capture),
``auto`` (as normal, but forces a capture when none triggered within
``auto_timeout_s``). Only ticks seen after arming count; a trigger with fewer
pre-trigger ticks in the history than asked for is taken with the ticks there are.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from hilrt.rt.formats import logschema as ls

EDGES = ("rising", "falling", "either")
EVENTS = ("fault", "overrun", "state", "manual")
MODES = ("single", "normal", "auto")
SOURCES = ("level", "event")
MAX_LENGTH_S = 5.0


@dataclass
class TriggerSettings:
    """What a capture waits for; see the module docstring. Times in s."""

    source: str = "level"
    field: str = "current_cmd_a[0]"
    level: float = 0.0
    edge: str = "rising"
    event: str = "fault"
    pre_fraction: float = 0.2
    length_s: float = 0.5
    mode: str = "single"
    auto_timeout_s: float = 1.0

    def as_dict(self) -> dict:
        return asdict(self)


def parse_field(name: str) -> tuple[str, int | None]:
    """``"current_cmd_a[2]"`` -> ("current_cmd_a", 2); ValueError if not a scalar tick field."""
    base, idx = name, None
    if name.endswith("]") and "[" in name:
        base, _, rest = name[:-1].partition("[")
        if not rest.isdigit():
            raise ValueError(f"bad index in {name!r}")
        idx = int(rest)
    if base not in ls.TICK_DTYPE.names:
        raise ValueError(f"unknown tick field {base!r}")
    shape = ls.TICK_DTYPE.fields[base][0].shape
    if shape:
        if idx is None or idx >= shape[0]:
            raise ValueError(f"{base} has {shape[0]} elements: give {base}[0..{shape[0] - 1}]")
    elif idx is not None:
        raise ValueError(f"{base} is a scalar: no index")
    return base, idx


def check_settings(s: TriggerSettings, period_ns: int) -> None:
    """ValueError naming the first setting that cannot work."""
    if s.source not in SOURCES:
        raise ValueError(f"source must be one of {SOURCES}")
    if s.edge not in EDGES:
        raise ValueError(f"edge must be one of {EDGES}")
    if s.event not in EVENTS:
        raise ValueError(f"event must be one of {EVENTS}")
    if s.mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}")
    if s.source == "level":
        parse_field(s.field)
        if not np.isfinite(s.level):
            raise ValueError("level must be finite")
    if not 0.0 <= s.pre_fraction <= 1.0:
        raise ValueError("pre_fraction must be 0..1")
    n = round(s.length_s * 1e9 / period_ns)
    if not 0 < s.length_s <= MAX_LENGTH_S or n < 2:
        raise ValueError(f"length_s must be > 0 (2 ticks at least) and <= {MAX_LENGTH_S}")
    if not s.auto_timeout_s > 0:
        raise ValueError("auto_timeout_s must be > 0")


@dataclass
class Capture:
    """One full-rate frame: the ticks, the trigger tick and the settings it was taken with."""

    ticks: np.ndarray
    trigger_tick: int
    reason: str
    settings: TriggerSettings


class Scope:
    """Feed structured tick batches in order; :meth:`feed` returns the captures completed."""

    def __init__(self, period_ns: int, settings: TriggerSettings | None = None) -> None:
        self.period_ns = int(period_ns)
        self.settings = settings or TriggerSettings()
        check_settings(self.settings, self.period_ns)
        cap = round(MAX_LENGTH_S * 1e9 / self.period_ns) + 1
        self._hist = np.zeros(cap, dtype=ls.TICK_DTYPE)  # circular, by samples seen
        self._seen = 0  # samples written into the history since arming
        self.armed = False
        self._pending: tuple[int, int, str] | None = None  # (start sample, t0 tick, reason)
        self._force = False
        self._prev: np.void | None = None
        self._armed_mono_ns = 0
        self.captures = 0

    @property
    def length(self) -> int:
        return round(self.settings.length_s * 1e9 / self.period_ns)

    def configure(self, settings: TriggerSettings) -> None:
        """New settings (checked); disarms."""
        check_settings(settings, self.period_ns)
        self.settings = settings
        self.disarm()

    def arm(self, now_ns: int = 0) -> None:
        self.armed = True
        self._pending = None
        self._seen = 0
        self._prev = None
        self._armed_mono_ns = now_ns

    def disarm(self) -> None:
        self.armed = False
        self._pending = None

    def force(self) -> None:
        """Trigger at the next tick fed (the ``manual`` event, and auto mode's timeout)."""
        self._force = True

    @property
    def state(self) -> str:
        if self._pending is not None:
            return "triggered"
        return "armed" if self.armed else "idle"

    def _find(self, st: np.ndarray) -> tuple[int, str] | None:
        """Row of the first trigger in ``st`` (None when none)."""
        if self._force:
            self._force = False
            return 0, "manual"
        s = self.settings
        prev = self._prev
        if s.source == "level":
            base, i = parse_field(s.field)
            col = st[base] if i is None else st[base][:, i]
            x = col.astype(np.float64)
            p = np.empty(len(x))
            p[0] = np.nan if prev is None else float(prev[base] if i is None else prev[base][i])
            p[1:] = x[:-1]
            lv = s.level
            hit = np.zeros(len(x), dtype=bool)
            if s.edge in ("rising", "either"):
                hit |= (p < lv) & (x >= lv)
            if s.edge in ("falling", "either"):
                hit |= (p > lv) & (x <= lv)
            reason = f"{s.field} {s.edge} {lv:g}"
        else:
            if s.event == "manual":
                return None
            f = {"fault": "fault_code", "overrun": "overruns", "state": "supervisor_state"}[s.event]
            x = st[f].astype(np.int64)
            p = np.empty(len(x), dtype=np.int64)
            p[0] = x[0] if prev is None else int(prev[f])
            p[1:] = x[:-1]
            if s.event == "fault":
                hit = (p == 0) & (x != 0)
            elif s.event == "overrun":
                hit = x > p
            else:
                hit = x != p
            reason = s.event
        k = np.flatnonzero(hit)
        return (int(k[0]), reason) if len(k) else None

    def feed(self, st: np.ndarray, now_ns: int = 0) -> list[Capture]:
        """Add a batch (TICK_DTYPE, tick order); the captures it completed.

        ``now_ns``: CLOCK_MONOTONIC, for auto mode's timeout.
        """
        out: list[Capture] = []
        while len(st) and self.armed:
            if self._pending is None:
                if (
                    self.settings.mode == "auto"
                    and now_ns - self._armed_mono_ns > self.settings.auto_timeout_s * 1e9
                ):
                    self._force = True
                found = self._find(st)
                if found is None:
                    self._write(st)
                    break
                k, reason = found
                self._write(st[:k])
                pre = min(round(self.settings.pre_fraction * self.length), self._seen)
                self._pending = (self._seen - pre, int(st["tick"][k]), reason)
                st = st[k:]
            start, t0, reason = self._pending
            need = start + self.length - self._seen
            take = min(need, len(st))
            self._write(st[:take])
            st = st[take:]
            if self._seen - start >= self.length:
                out.append(Capture(self._frame(start), t0, reason, self.settings))
                self.captures += 1
                self._pending = None
                if self.settings.mode == "single":
                    self.armed = False
                else:
                    self._armed_mono_ns = now_ns
                    # the capture's own ticks may hold the next trigger: keep the history
        return out

    def _write(self, st: np.ndarray) -> None:
        n = len(st)
        if n == 0:
            return
        cap = len(self._hist)
        if n >= cap:
            st = st[-cap:]
            self._seen += n - cap
            n = cap
        s = self._seen % cap
        first = min(n, cap - s)
        self._hist[s : s + first] = st[:first]
        if n > first:
            self._hist[: n - first] = st[first:]
        self._seen += n
        self._prev = st[-1].copy()

    def _frame(self, start: int) -> np.ndarray:
        cap = len(self._hist)
        idx = np.arange(start, start + self.length) % cap
        return self._hist[idx].copy()


def frame_message(
    c: Capture, period_ns: int, offset_ns: int = 0, fields: tuple[str, ...] | None = None
) -> dict:
    """The JSON object of a capture (``hilrt.ScopeFrame``): one array per field (arrays of
    arrays for vector fields: ``current_cmd_a[i]`` is column i), NaN as null."""
    names = fields or ls.TICK_DTYPE.names
    t0 = int(c.ticks["t_ns"][0]) + offset_ns  # offset_ns: CLOCK_MONOTONIC -> UTC
    data: dict[str, list] = {}
    for f in names:
        col = c.ticks[f]
        if col.ndim == 2:
            data[f] = [_nan_none(col[:, i].tolist()) for i in range(col.shape[1])]
        else:
            data[f] = _nan_none(col.tolist())
    return {
        "timestamp": {"sec": t0 // 1_000_000_000, "nsec": t0 % 1_000_000_000},
        "trigger_tick": c.trigger_tick,
        "reason": c.reason,
        "first_tick": int(c.ticks["tick"][0]),
        "n": len(c.ticks),
        "period_ns": period_ns,
        "settings": c.settings.as_dict(),
        "data": data,
    }


def _nan_none(v: list) -> list:
    return [None if isinstance(x, float) and x != x else x for x in v]
