"""The logger's statistics: one :class:`Stats` value per stats interval, and its sinks.

:class:`StatsWindow` accumulates the tick batches the logger drains; once per
``stats_interval_s`` :meth:`StatsWindow.take` builds one frozen :class:`Stats` and starts
the next interval. That one value feeds every sink, so they cannot disagree:
:meth:`Stats.message` (the ``/hilrt/stats`` JSON message, schema ``hilrt.Stats``,
``logschema.STATS_SCHEMA``), :meth:`Stats.status_line` (the console line) and
:meth:`Stats.systemd_status` (systemd ``STATUS=``).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from hilrt.rt.formats import logschema as ls
from hilrt.rt.formats.channels import N_LEGS


@dataclass(frozen=True)
class Stats:
    """One stats interval; fields and their order are the ``hilrt.Stats`` message's.

    Per-interval fields cover ``interval_s`` (logger monotonic time, s); ``*_total``
    fields count since the logger started. Latencies in ns; ``-1`` for ``last_tick`` and
    ``mode`` when no tick was seen yet.
    """

    interval_s: float
    cycles: int
    cycles_total: int
    last_tick: int
    overruns: int
    overruns_total: int
    worst_wake_latency_ns: int
    worst_compute_ns: int
    drops: int
    drops_total: int
    event_drops_total: int
    tick_gaps_total: int
    saturations_per_leg: list[int]
    saturations_total_per_leg: list[int]
    fault_ticks: int
    invalid_channel_ticks: int
    mode: int
    ring_fill_max: int
    counters: dict[str, int]

    def message(self) -> dict:
        """The ``/hilrt/stats`` JSON object."""
        return asdict(self)

    @property
    def saturations_total(self) -> int:
        """Saturated leg-ticks since start, all legs."""
        return sum(self.saturations_total_per_leg)

    def status_line(self, period_ns: int) -> str:
        """The live console line (the caller writes it after a carriage return)."""
        return (
            f"t={self.last_tick * period_ns * 1e-9:8.2f} s  "
            f"{self.cycles / max(self.interval_s, 1e-9):6.0f} ticks/s  worst wake "
            f"{self.worst_wake_latency_ns / 1e3:7.1f} us  overruns {self.overruns_total}  "
            f"saturations {self.saturations_total}  faults {self.fault_ticks}  "
            f"log drops {self.drops_total}   "
        )

    def systemd_status(self) -> str:
        """The systemd ``STATUS=`` text."""
        rate = self.cycles / self.interval_s if self.interval_s > 0 else 0.0
        return (
            f"{rate:.0f} ticks/s, worst wake {self.worst_wake_latency_ns / 1e3:.0f} us, "
            f"overruns {self.overruns_total}, saturations {self.saturations_total}, "
            f"log drops {self.drops_total}"
        )


class StatsWindow:
    """Accumulates drained tick records between two :meth:`take` calls."""

    def __init__(self) -> None:
        self.last_tick: int | None = None
        """Index of the last tick observed (None before the first)."""
        self.gaps_total = 0
        """Ticks missing from the observed sequence since start."""
        self.sat_total = np.zeros(N_LEGS, dtype=np.int64)
        self.overruns_prev = 0
        self.drops_prev = 0
        self._reset()

    def _reset(self) -> None:
        self.cycles = 0
        self.wake: int | None = None
        self.compute: int | None = None
        self.sat = np.zeros(N_LEGS, dtype=np.int64)
        self.fault = 0
        self.invalid = 0
        self.mode: int | None = None
        self.overruns_last: int | None = None
        self.start_mono = time.monotonic()

    def observe(self, st: np.ndarray) -> None:
        """Add a batch of tick records (``logschema.TICK_DTYPE`` array, n >= 1)."""
        ticks = st["tick"].astype(np.int64)
        d = np.diff(ticks) - 1
        self.gaps_total += int(d[d > 0].sum())
        if self.last_tick is not None:
            self.gaps_total += max(0, int(ticks[0]) - self.last_tick - 1)
        self.last_tick = int(ticks[-1])
        self.cycles += len(st)
        wake = int(st["wake_latency_ns"].max())
        comp = int(st["compute_ns"].max())
        self.wake = wake if self.wake is None else max(self.wake, wake)
        self.compute = comp if self.compute is None else max(self.compute, comp)
        bits = (st["saturated_mask"][:, None] >> np.arange(N_LEGS, dtype=np.uint64)) & np.uint64(1)
        self.sat += bits.sum(axis=0).astype(np.int64)
        self.fault += int(np.count_nonzero(st["fault_code"]))
        self.invalid += int(np.count_nonzero(st["valid_mask"] != np.uint64(ls.ALL_VALID_MASK)))
        self.mode = int(st["mode"][-1])
        self.overruns_last = int(st["overruns"][-1])

    def take(
        self,
        *,
        cycles_total: int,
        drops_total: int,
        event_drops_total: int,
        ring_fill_max: int,
        counters: dict[str, int],
    ) -> Stats:
        """The interval since the last call (or construction) as one :class:`Stats`; the
        next interval starts now. The arguments are the logger's running totals."""
        now = time.monotonic()
        overruns = self.overruns_last if self.overruns_last is not None else self.overruns_prev
        self.sat_total += self.sat
        stats = Stats(
            interval_s=round(now - self.start_mono, 6),
            cycles=self.cycles,
            cycles_total=cycles_total,
            last_tick=-1 if self.last_tick is None else self.last_tick,
            overruns=max(0, overruns - self.overruns_prev),
            overruns_total=overruns,
            worst_wake_latency_ns=self.wake if self.wake is not None else 0,
            worst_compute_ns=self.compute if self.compute is not None else 0,
            drops=drops_total - self.drops_prev,
            drops_total=drops_total,
            event_drops_total=event_drops_total,
            tick_gaps_total=self.gaps_total,
            saturations_per_leg=self.sat.tolist(),
            saturations_total_per_leg=self.sat_total.tolist(),
            fault_ticks=self.fault,
            invalid_channel_ticks=self.invalid,
            mode=-1 if self.mode is None else self.mode,
            ring_fill_max=ring_fill_max,
            counters=counters,
        )
        self.overruns_prev = overruns
        self.drops_prev = drops_total
        self._reset()
        return stats
