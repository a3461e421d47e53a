"""The loop's pacing: absolute deadlines, wake-up latency, overrun counters and policy.

Deadline k is ``t0_ns + k * period_ns`` (CLOCK_MONOTONIC, ns; k = 1 is the first
``wait``). Absolute deadlines never drift: a late wake-up does not push later ones.

Overruns, dSpace style: when ``wait`` is entered after its deadline the body
overran, and every deadline that passed meanwhile is *missed*. ``overruns``
counts missed deadlines (like dSpace's overrun counter counting timer ticks that
found the task still running); ``overrun_cycles`` counts the waits that found
themselves late. Policy ``skip`` (default): missed deadlines are skipped — the
keeper sleeps to the first deadline not yet passed (at or after now), so a
2.5-period body costs 2 missed deadlines and the schedule stays aligned to t0. Policy ``stop``:
as ``skip``, and once ``consecutive_overruns`` (missed deadlines since the last
met one) reaches ``stop_after``, ``must_stop`` becomes True — the loop then puts
the amplifiers at 0 A and ends.

Reporting in batch: :meth:`RateKeeper.take_overruns`, called between ticks (the loop: once
per status interval), returns the missed deadlines since its last call and the furthest a
body ran past its deadline among them, so a late tick costs its successor no report; every
counter above stays exact per wait.

Start-up grace: during the first ``grace_cycles`` waits (or ``grace_s`` seconds
worth of cycles) missed deadlines go to ``grace_overruns`` only; they neither
count as overruns nor trip ``must_stop``.

Free-running mode (simulation faster than real time): the keeper runs on a
virtual clock that jumps to each deadline instead of sleeping; the arithmetic is
the same code, latencies are 0 and nothing overruns.

``wait`` allocates no containers: counters are plain ints, the optional latency
record is a preallocated int64 ring buffer.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from hilrt.rt.core.realtime import monotonic_ns, sleep_until_ns
from hilrt.rt.formats.runconfig import OVERRUN_POLICIES


class VirtualClock:
    """A clock that only moves when slept on: ``sleep_until(t)`` jumps to ``t`` (ns)."""

    __slots__ = ("now_ns",)

    def __init__(self, now_ns: int = 0) -> None:
        self.now_ns = int(now_ns)

    def __call__(self) -> int:
        return self.now_ns

    def sleep_until(self, deadline_ns: int) -> None:
        if deadline_ns > self.now_ns:
            self.now_ns = deadline_ns


class RateKeeper:
    """Paces a loop at ``period_ns`` with absolute deadlines; see the module docstring.

    ``clock`` / ``sleep_until`` default to CLOCK_MONOTONIC and ``clock_nanosleep``
    (a :class:`VirtualClock` in free-running mode). ``record``: length of the ring
    buffer ``latencies_ns`` of the most recent wake-up latencies (0 = none).
    """

    __slots__ = (
        "_clock",
        "_grace_left",
        "_overruns_taken",
        "_record_n",
        "_sleep",
        "consecutive_overruns",
        "cycles",
        "deadline_ns",
        "free_running",
        "grace_cycles",
        "grace_overruns",
        "interval_lateness_ns",
        "last_latency_ns",
        "last_missed",
        "last_slack_ns",
        "latencies_ns",
        "max_consecutive_overruns",
        "min_slack_ns",
        "must_stop",
        "overrun_cycles",
        "overruns",
        "period_ns",
        "policy",
        "started",
        "stop_after",
        "t0_ns",
        "tick",
        "woke_ns",
        "worst_latency_ns",
        "worst_lateness_ns",
    )

    def __init__(
        self,
        period_ns: int,
        *,
        policy: str = "skip",
        stop_after: int | None = None,
        grace_cycles: int = 0,
        grace_s: float = 0.0,
        free_running: bool = False,
        record: int = 0,
        clock: Callable[[], int] | None = None,
        sleep_until: Callable[[int], int | None] | None = None,
    ) -> None:
        if int(period_ns) <= 0:
            raise ValueError(f"period_ns must be > 0, got {period_ns}")
        if policy not in OVERRUN_POLICIES:
            raise ValueError(f"policy must be one of {OVERRUN_POLICIES}, got {policy!r}")
        if policy == "stop" and (stop_after is None or int(stop_after) < 1):
            raise ValueError("policy 'stop' needs stop_after >= 1 (consecutive missed deadlines)")
        if grace_cycles < 0 or grace_s < 0:
            raise ValueError("grace period must be >= 0")
        self.period_ns = int(period_ns)
        self.policy = policy
        self.stop_after = int(stop_after) if policy == "stop" else 0
        self.grace_cycles = max(int(grace_cycles), math.ceil(grace_s * 1e9 / self.period_ns))
        self.free_running = bool(free_running)
        if self.free_running and clock is None and sleep_until is None:
            virtual = VirtualClock()
            clock, sleep_until = virtual, virtual.sleep_until
        self._clock: Callable[[], int] = clock or monotonic_ns
        self._sleep: Callable[[int], int | None] = sleep_until or sleep_until_ns
        """Returns None (then the wake-up time is ``clock()`` right after it) or the
        wake-up time it read itself (:class:`hilrt.rt.core.realtime.CompiledSleeper`)."""
        self._record_n = int(record)
        self.latencies_ns = np.zeros(self._record_n, dtype=np.int64)
        self.started = False
        self.t0_ns = 0
        self.reset_counters()

    def reset_counters(self) -> None:
        """Zero every counter (the schedule is kept)."""
        self.cycles = 0
        self.tick = 0
        self.deadline_ns = self.t0_ns
        self.overruns = 0
        self.overrun_cycles = 0
        self.grace_overruns = 0
        self.consecutive_overruns = 0
        self.max_consecutive_overruns = 0
        self.worst_latency_ns = 0
        self.worst_lateness_ns = 0
        self.interval_lateness_ns = 0
        """The furthest a body ran past its deadline since the last :meth:`take_overruns`."""
        self._overruns_taken = 0
        self.min_slack_ns = self.period_ns
        self.last_latency_ns = 0
        self.last_slack_ns = 0
        self.last_missed = 0
        self.woke_ns = self.t0_ns
        """The last wake-up time (ns, the keeper's clock): where the loop's body starts."""
        self.must_stop = False
        self._grace_left = self.grace_cycles

    def start(self, t0_ns: int | None = None) -> None:
        """Anchor the schedule at ``t0_ns`` (default: now); the first deadline is t0 + period."""
        self.t0_ns = self._clock() if t0_ns is None else int(t0_ns)
        self.reset_counters()
        self.started = True

    def wait(self) -> int:
        """Sleep to the next deadline; return the wake-up latency (ns, actual - deadline).

        On entry after the deadline, the missed deadlines are counted (see the module
        docstring) and the keeper sleeps to the first deadline not yet passed instead.
        The three halves, for a caller that sleeps itself (the loop's fused tick sleeps
        inside its one C call): :meth:`begin_wait`, :meth:`sleep`, :meth:`end_wait`.
        """
        return self.end_wait(self.sleep(self.begin_wait()))

    def begin_wait(self) -> int:
        """:meth:`wait` up to its sleep (the overrun accounting, which does not depend on
        the wake-up); returns the deadline to sleep to (CLOCK_MONOTONIC ns)."""
        if not self.started:
            self.start()
        period = self.period_ns
        tick = self.tick + 1
        deadline = self.t0_ns + tick * period
        entered = self._clock()
        slack = deadline - entered
        missed = 0
        if slack < 0:
            # Deadlines tick .. tick+missed-1 have passed: skip to the first one not
            # yet passed (>= entered), i.e. missed = ceil(lateness / period).
            missed = -((deadline - entered) // period)
            tick += missed
            deadline += missed * period
            if self._grace_left > 0:
                self.grace_overruns += missed
            else:
                self.overruns += missed
                self.overrun_cycles += 1
                self.consecutive_overruns += missed
                if self.consecutive_overruns > self.max_consecutive_overruns:
                    self.max_consecutive_overruns = self.consecutive_overruns
                if -slack > self.interval_lateness_ns:
                    self.interval_lateness_ns = -slack
                    if -slack > self.worst_lateness_ns:
                        self.worst_lateness_ns = -slack
                if self.stop_after and self.consecutive_overruns >= self.stop_after:
                    self.must_stop = True
        elif self._grace_left <= 0:
            self.consecutive_overruns = 0
            if slack < self.min_slack_ns:
                self.min_slack_ns = slack
        # what does not depend on the wake-up is kept before the sleep: after it, only
        # the latency's own bookkeeping stands between the wake-up and the loop's body
        self.cycles += 1
        self.tick = tick
        self.deadline_ns = deadline
        self.last_slack_ns = slack
        self.last_missed = missed
        return deadline

    def sleep(self, deadline_ns: int) -> int:
        """The keeper's own sleep to ``deadline_ns``; the wake-up time (ns)."""
        woke = self._sleep(deadline_ns)
        return self._clock() if woke is None else woke

    def end_wait(self, woke: int) -> int:
        """:meth:`wait` after its sleep, given the wake-up time ``woke`` (ns, the keeper's
        clock): the latency's bookkeeping; returns the latency (ns)."""
        self.woke_ns = woke
        latency = woke - self.deadline_ns
        if self._grace_left > 0:
            self._grace_left -= 1
        elif latency > self.worst_latency_ns:
            self.worst_latency_ns = latency
        if self._record_n:
            self.latencies_ns[(self.cycles - 1) % self._record_n] = latency
        self.last_latency_ns = latency
        return latency

    def advance_free(self, n: int) -> None:
        """Account ``n`` waits at once, as ``n`` calls of :meth:`wait` on the virtual clock of
        a free-running keeper would (each: no overrun, latency 0, slack one period); for a
        batch of ticks run without waiting (hilrt.rt.core.batch)."""
        if not (self.free_running and isinstance(self._clock, VirtualClock)):
            raise RuntimeError("advance_free needs a free-running keeper on its virtual clock")
        if n <= 0:
            return
        if not self.started:
            self.start()
        period = self.period_ns
        clock = self._clock
        slack = self.t0_ns + (self.tick + 1) * period - clock.now_ns  # the first wait's
        grace_before = self._grace_left
        self.tick += n
        self.deadline_ns = self.t0_ns + self.tick * period
        clock.now_ns = self.deadline_ns
        if self._record_n:
            idx = np.arange(self.cycles, self.cycles + min(n, self._record_n)) % self._record_n
            self.latencies_ns[idx] = 0
        self.cycles += n
        self._grace_left = max(0, grace_before - n)
        if n > grace_before:  # waits j >= grace_before ran past the grace period
            self.consecutive_overruns = 0
            first = slack if grace_before <= 0 else period  # wait 0's slack, or a later one's
            self.min_slack_ns = min(self.min_slack_ns, first, period if n > 1 else first)
        self.last_latency_ns = 0
        self.last_slack_ns = slack if n == 1 else period
        self.last_missed = 0

    def take_overruns(self) -> tuple[int, int]:
        """``(missed deadlines, worst lateness ns)`` since the last call (the first: since
        start), for one report per interval between ticks; starts the next interval."""
        n = self.overruns - self._overruns_taken
        worst = self.interval_lateness_ns
        self._overruns_taken = self.overruns
        self.interval_lateness_ns = 0
        return n, worst

    @property
    def in_grace(self) -> bool:
        """True while start-up grace cycles remain."""
        return self._grace_left > 0

    def recorded_latencies_ns(self) -> np.ndarray:
        """The recorded latencies in wait order (a copy; not for the real-time path)."""
        return ring_in_order(self.latencies_ns, self.cycles)

    def stats(self) -> dict[str, Any]:
        """The counters as a dict (for logs and the end-of-run summary; allocates)."""
        return {
            "period_ns": self.period_ns,
            "policy": self.policy,
            "stop_after": self.stop_after,
            "free_running": self.free_running,
            "cycles": self.cycles,
            "tick": self.tick,
            "overruns": self.overruns,
            "overrun_cycles": self.overrun_cycles,
            "grace_cycles": self.grace_cycles,
            "grace_overruns": self.grace_overruns,
            "consecutive_overruns": self.consecutive_overruns,
            "max_consecutive_overruns": self.max_consecutive_overruns,
            "worst_latency_ns": self.worst_latency_ns,
            "worst_lateness_ns": self.worst_lateness_ns,
            "min_slack_ns": self.min_slack_ns,
            "must_stop": self.must_stop,
        }


def ring_in_order(ring: np.ndarray, count: int) -> np.ndarray:
    """The last ``min(count, len(ring))`` values of a ring buffer where value i (0-based,
    ``count`` written so far) went to ``ring[i % len(ring)]``, oldest first (a copy)."""
    n = len(ring)
    if count <= n or n == 0:
        return ring[:count].copy()
    k = count % n
    return np.concatenate((ring[k:], ring[:k]))
