"""Messages for people: start-up, warnings and faults on stderr, with levels.

Under systemd (``JOURNAL_STREAM`` set, stderr connected to the journal) every line starts
with the sd-daemon priority prefix ``<N>`` so journald records its level; on a terminal a
line reads ``hilrt run: warning: ...``. Never called from the real-time path: the loop pushes
event codes, and the logger process reports them here.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable

_PRIORITY = {
    logging.DEBUG: 7,
    logging.INFO: 6,
    logging.WARNING: 4,
    logging.ERROR: 3,
    logging.CRITICAL: 2,
}
FOXGLOVE_TO_LOGGING = {
    1: logging.DEBUG,
    2: logging.INFO,
    3: logging.WARNING,
    4: logging.ERROR,
    5: logging.CRITICAL,
}
"""foxglove.Log levels (as used in /hilrt/events) to logging levels."""


CLEAR_LINE = "\r\033[K"
"""Carriage return and erase to the end of the line: on a terminal every message starts
with it, so a status line left without a newline (``\r``-rewritten) never prefixes it."""


class _Formatter(logging.Formatter):
    def __init__(self, journal: bool, terminal: bool = False):
        super().__init__()
        self.journal = journal
        self.prefix = CLEAR_LINE if terminal and not journal else ""

    def format(self, record: logging.LogRecord) -> str:
        text = " ".join(record.getMessage().split())
        if self.journal:
            return f"<{_PRIORITY.get(record.levelno, 6)}>{record.name}: {text}"
        level = record.levelname.lower()
        return self.prefix + (
            f"{record.name}: {text}"
            if record.levelno == logging.INFO
            else (f"{record.name}: {level}: {text}")
        )


def logger(name: str = "hilrt") -> logging.Logger:
    """A logger writing one line per message to stderr (configured once per name)."""
    log = logging.getLogger(name)
    if not getattr(log, "_hilrt_console", False):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(
            _Formatter(bool(os.environ.get("JOURNAL_STREAM")), terminal=sys.stderr.isatty())
        )
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False
        log._hilrt_console = True  # type: ignore[attr-defined]
    return log


class RateLimited:
    """At most ``per_window`` messages per ``window_s``; the rest are counted and summarized."""

    def __init__(
        self,
        log: logging.Logger,
        per_window: int = 5,
        window_s: float = 1.0,
        what: str = "messages",
    ):
        self.log = log
        self.per_window = per_window
        self.window_s = window_s
        self.what = what
        self.window_start = time.monotonic()
        self.sent = 0
        self.suppressed = 0

    def __call__(self, level: int, message: str) -> None:
        now = time.monotonic()
        if now - self.window_start >= self.window_s:
            if self.suppressed:
                self.log.warning(
                    "%d more %s in the last %g s (all are in the log's /hilrt/events)",
                    self.suppressed,
                    self.what,
                    self.window_s,
                )
            self.window_start, self.sent, self.suppressed = now, 0, 0
        if self.sent < self.per_window:
            self.sent += 1
            self.log.log(level, "%s", message)
        else:
            self.suppressed += 1


class HintThenCounts:
    """The first message in full with ``hint()`` (called once) appended; after it only counts:
    one line per ``window_s`` with how many more came and the total. A message may stand for
    several occurrences (``count``: e.g. one overrun event per interval names how many)."""

    def __init__(
        self,
        log: logging.Logger,
        hint: Callable[[], str],
        window_s: float = 10.0,
        what: str = "messages",
    ):
        self.log = log
        self.hint = hint
        self.window_s = window_s
        self.what = what
        self.window_start = time.monotonic()
        self.total = 0
        self.pending = 0

    def __call__(self, level: int, message: str, count: int = 1) -> None:
        now = time.monotonic()
        first = self.total == 0
        self.total += count
        if first:
            self.log.log(level, "%s. %s", message, self.hint())
            self.window_start = now
            return
        self.pending += count
        if now - self.window_start >= self.window_s:
            self.log.log(
                level,
                "%d more %s in the last %.0f s (%d in all)",
                self.pending,
                self.what,
                now - self.window_start,
                self.total,
            )
            self.window_start, self.pending = now, 0
