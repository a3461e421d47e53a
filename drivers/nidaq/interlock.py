"""The NI-DAQmx driver's interlock input: one digital input line, read every tick.

Config (optional ``interlock:`` in the driver section)::

    interlock:
      line: Dev1/port0/line0     # a DAQmx DI line
      closed_level: high         # the level that means closed (high | low)

An interlock chain is wired fail-safe (a broken wire reads open), so the default is
``closed_level: high`` with the loop's supply through the chain. A read that fails
(DAQmx error, timeout) counts as open: the supervisor faults in that tick.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hilrt.rt.validate import Fields

LEVELS = ("high", "low")
KEYS = ("line", "closed_level")


@dataclass(frozen=True)
class InterlockConfig:
    """A validated ``interlock:`` section."""

    line: str
    """The DAQmx DI line (e.g. ``Dev1/port0/line0``)."""
    closed_high: bool
    """True: a high level is closed; False: low is closed."""


def parse_interlock(section: Any, source: str | None) -> InterlockConfig | None:
    """``driver.interlock`` -> InterlockConfig (None when absent or null); InputError
    naming ``driver.interlock.<key>``."""
    if section is None:
        return None
    f = Fields(section, source, "driver.interlock")
    f.only(KEYS)
    line = f.text("line")
    if "/" not in line or "line" not in line.split("/")[-1]:
        raise f.error("line", f"needs a DAQmx DI line like Dev1/port0/line0, got {line!r}")
    return InterlockConfig(line, f.choice("closed_level", LEVELS, "high") == "high")


class InterlockInput:
    """The per-tick interlock level from ``read_line()`` (returns the line's level as a
    bool; may raise). Counts ``reads``, ``read_errors`` and ``open_ticks``."""

    __slots__ = ("closed_high", "open_ticks", "read_errors", "read_line", "reads")

    def __init__(self, cfg: InterlockConfig, read_line: Callable[[], Any]):
        self.closed_high = cfg.closed_high
        self.read_line = read_line
        self.reads = 0
        self.read_errors = 0
        self.open_ticks = 0

    def closed(self) -> bool:
        """True when the line reads the closed level; False when open or unreadable."""
        self.reads += 1
        try:
            level = bool(self.read_line())
        except Exception:  # DaqError, timeout: an interlock we cannot read is open
            self.read_errors += 1
            self.open_ticks += 1
            return False
        ok = level == self.closed_high
        if not ok:
            self.open_ticks += 1
        return ok
