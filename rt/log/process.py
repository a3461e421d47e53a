"""The logger process: drains the tick and event rings into MCAP files.

:func:`logger_main` runs in the process :class:`hilrt.rt.log.handle.LogHandle` spawns.
It owns the policy; encoding is :class:`~hilrt.rt.log.mcapfile.McapLogFile`'s and the
statistics :mod:`hilrt.rt.log.stats`'. The logger process:

- ignores SIGINT/SIGTERM/SIGHUP (Ctrl-C reaches the whole process group); it
  stops when the stop flag is set (:meth:`LogHandle.stop`) or when its parent
  dies (``os.getppid()`` changes), and in both cases drains both rings, writes a
  final stats message, finishes the file (summary, indexes) and exits 0;
- closes the current chunk, flushes and ``os.fsync``-s every ``flush_interval_s``
  (1 s): a crash loses at most that much;
- writes one stats message every ``stats_interval_s``, and the same figures to the
  console status line (``status_line``) and systemd's ``STATUS=``;
- counts and reports drops (ring full), tick gaps, disk-full discards: as events,
  in stats, in the ``hilrt.file_summary`` metadata and in the final summary;
- rotates files every ``rotate_s`` seconds / ``rotate_bytes`` bytes (checked at
  each flush, so between two ring batches: no tick lost or duplicated);
- guards free disk space (``min_free_bytes``): policy ``stop_logging`` (finish the
  file, discard and count what follows) or ``stop_loop`` (set the loop-stop flag
  in the ring header, keep logging until the loop stops);
- treats a full disk (a write fails with ENOSPC or EDQUOT) as a logged, counted stop
  whatever the policy: a ``disk_low`` event, the loop-stop flag, the file finished
  from what is in memory (in the room :class:`McapLogFile` keeps reserved), what
  follows discarded and counted;
- pets systemd's watchdog (:class:`hilrt.rt.core.sdnotify.HeartbeatWatchdog`) only while
  the loop's heartbeat counter advances, and logs a ``heartbeat_stall`` event when
  it stops for ``heartbeat_timeout_s``;
- reports warnings and faults on the console (rate-limited, :mod:`hilrt.rt.core.console`).

The file format is described in docs/log-format.md.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NoReturn, TypeVar

import numpy as np

from hilrt.rt.core.console import FOXGLOVE_TO_LOGGING, HintThenCounts, RateLimited
from hilrt.rt.core.console import logger as console_logger
from hilrt.rt.errors import InputError
from hilrt.rt.formats import logschema as ls
from hilrt.rt.log.config import LogConfig
from hilrt.rt.log.mcapfile import McapLogFile, file_attachments, run_metadata
from hilrt.rt.log.ring import (
    CONSUMER_FAILED,
    CONSUMER_FINISHED,
    CONSUMER_RUNNING,
    LOOP_STOP_DISK_LOW,
    LOOP_STOP_LOGGER_FAILED,
    ShmRing,
)
from hilrt.rt.log.stats import StatsWindow
from hilrt.rt.run.children import CHILD_IGNORED_SIGNALS

"""Signals the logger process ignores (inherited as "ignore" from its start on)."""

T = TypeVar("T")
DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)
"""A write's errors that mean the log's filesystem is full (a stop, not a failure)."""
MAX_SAME_NAME = 100
"""Time-named files of one second in one folder (``_01`` .. ``_99``) before a refusal."""


def mono_to_realtime_offset_ns(samples: int = 7) -> tuple[int, int]:
    """(CLOCK_REALTIME - CLOCK_MONOTONIC, uncertainty) in ns, from the tightest of a few reads."""
    best: tuple[int, int] | None = None
    for _ in range(samples):
        a = time.monotonic_ns()
        r = time.time_ns()
        b = time.monotonic_ns()
        if best is None or b - a < best[1]:
            best = (r - (a + b) // 2, b - a)
    assert best is not None
    return best


def _utc_name(wall_ns: int) -> str:
    return datetime.fromtimestamp(wall_ns / 1e9, tz=UTC).strftime("hilrt-%Y%m%dT%H%M%SZ")


def create_first_free(folder: Path, base: str, create: Callable[[Path], T]) -> tuple[Path, T]:
    """The first of ``base.mcap``, ``base_01.mcap``, ... in ``folder`` that ``create`` makes
    (it opens with O_EXCL, raising FileExistsError for a taken name): a name another run
    takes at the same moment is skipped atomically, never shared or refused."""
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(MAX_SAME_NAME):
        path = folder / (f"{base}.mcap" if k == 0 else f"{base}_{k:02d}.mcap")
        try:
            return path, create(path)
        except FileExistsError:
            continue
    raise FileExistsError(errno.EEXIST, f"{MAX_SAME_NAME} files named {base}*", str(folder))


def _overrun_hint() -> str:
    from hilrt.rt.ops.doctor import overrun_hint  # at the first overrun, not at start-up

    return overrun_hint()


class LoggerProcess:
    """State of the logger process (one instance, in :func:`logger_main`)."""

    BATCH = 8192

    def __init__(
        self, ticks: ShmRing, events: ShmRing, cfg: LogConfig, ppid: int, conn, side=None
    ) -> None:
        self.stats = StatsWindow()
        """Tick statistics, and the tick sequence (``last_tick``, ``gaps_total``)."""
        self.ticks_ring = ticks
        self.events_ring = events
        self.cfg = cfg
        self.ppid = ppid
        self.conn = conn
        self.offset_ns, self.offset_unc_ns = mono_to_realtime_offset_ns()
        self.last_tick_log_time = 0
        """Log time of the last tick written (UTC ns; 0: none yet)."""
        self.buf = np.empty((self.BATCH, ls.RECORD_SIZE), dtype=np.uint8)
        self.ev_buf = np.empty((1024, ls.EVENT_SIZE), dtype=np.uint8)
        self.file: McapLogFile | None = None
        self.file_opened_mono = 0.0
        """CLOCK_MONOTONIC time the current file was opened, s (for ``rotate_s``)."""
        self.files: list[str] = []
        self.file_index = 0
        self.side = side
        """Queue of text events and scope frames from the live server (or None)."""
        self.messages = {ls.TICK_TOPIC: 0, ls.EVENTS_TOPIC: 0, ls.STATS_TOPIC: 0}
        self.ticks_written = 0
        self.discarded = 0
        self.gaps_reported = 0
        self.drops_reported = 0
        self.ev_drops_reported = 0
        self.logging_enabled = True
        self.disk_low = False
        self.disk_full = False
        self.unfinished = False
        """A file could not be finished (its summary did not fit on a full disk)."""
        self.reason = ""
        self.hb_last = ticks.heartbeat
        self.hb_mono = time.monotonic()
        self.hb_stalled = False
        self.hb_ever = False
        self.attachments = file_attachments(cfg)
        self.console = RateLimited(console_logger("hilrt run"))
        # overruns are routine on a non-RT kernel: the first with its likely cause, then counts
        self.console_overruns = HintThenCounts(
            console_logger("hilrt run"), _overrun_hint, window_s=10.0, what="overruns"
        )
        self.watchdog = None
        self.notifier = None
        if cfg.systemd_watchdog:
            from hilrt.rt.core.sdnotify import SdNotifier

            n = SdNotifier()
            self.notifier = n if n.enabled else None
            from hilrt.rt.core.sdnotify import HeartbeatWatchdog

            wd = HeartbeatWatchdog(lambda: self.ticks_ring.heartbeat)
            self.watchdog = wd if wd.enabled else None

    # ------------------------------------------------------------------ files
    def open_file(self) -> None:
        wall = time.time_ns()
        meta = run_metadata(
            self.cfg,
            wall_ns=wall,
            offset_ns=self.offset_ns,
            offset_unc_ns=self.offset_unc_ns,
            file_index=self.file_index,
            previous_file=os.path.basename(self.files[-1]) if self.files else "",
        )

        def create(p: Path) -> McapLogFile:
            return McapLogFile(p, self.cfg, meta, self.attachments, wall)

        if self.cfg.directory_mode:
            path, self.file = create_first_free(Path(self.cfg.output), _utc_name(wall), create)
        else:
            path = Path(self.cfg.output)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.file = create(path)
        self.file_opened_mono = time.monotonic()
        self.files.append(str(path))
        self.file_index += 1
        with contextlib.suppress(OSError):
            self.conn.send(("file", str(path)))

    def close_file(self) -> None:
        f = self.file
        if f is None:
            return
        self.file = None
        f.close(
            {
                "ticks": str(f.ticks),
                "first_tick": "" if f.first_tick is None else str(f.first_tick),
                "last_tick": "" if f.last_tick is None else str(f.last_tick),
                "ticks_dropped_total": str(self.ticks_ring.dropped),
                "events_dropped_total": str(self.events_ring.dropped),
                "tick_gaps_total": str(self.stats.gaps_total),
                "reason": self.reason or "rotation",
            }
        )

    # ------------------------------------------------------------------ events
    def log_event(self, log_time: int, code: int, iarg: int, farg: float, text=None, name=None):
        level, msg, ev_name = ls.format_event(
            code,
            iarg,
            farg,
            extra_types=self.cfg.extra_event_types,
            fault_names=self.cfg.fault_names,
            text=text,
        )
        if level >= ls.LEVEL_WARNING:  # faults and warnings for people (journald), rate-limited
            if code == ls.EV_OVERRUN:  # one event per interval: iarg deadlines missed in it
                self.console_overruns(FOXGLOVE_TO_LOGGING.get(level, logging.WARNING), msg, iarg)
            else:
                self.console(FOXGLOVE_TO_LOGGING.get(level, logging.WARNING), msg)
        if self.file is None:
            return
        self.file.write_event(
            log_time,
            level=level,
            message=msg,
            name=name or f"{self.cfg.node_name}.logger",
            event=ev_name,
            code=code,
            iarg=iarg,
            farg=farg,
        )
        self.messages[ls.EVENTS_TOPIC] += 1

    def drain_events(self) -> int:
        n = self.events_ring.read_into(self.ev_buf)
        if n and self.file is not None:
            evs = self.ev_buf[:n].view(ls.EVENT_DTYPE).reshape(n)
            for e in evs:
                lt = max(0, int(e["t_ns"]) + self.offset_ns)
                self.log_event(
                    lt,
                    int(e["code"]),
                    int(e["iarg"]),
                    float(e["farg"]),
                    name=f"{self.cfg.node_name}.loop",
                )
        return n

    def drain_side(self, limit: int = 64) -> int:
        """Write up to ``limit`` live-server messages (events, scope frames) from :attr:`side`."""
        if self.side is None:
            return 0
        import queue

        n = 0
        while n < limit:
            try:
                msg = self.side.get_nowait()
            except (queue.Empty, OSError, EOFError, ValueError):
                break
            n += 1
            if self.file is None:
                continue
            if msg[0] == "event":
                _, t, level, text, name = msg
                if self.last_tick_log_time:  # the live side's wall clock: onto the ticks' range
                    t = min(int(t), self.last_tick_log_time)
                self.file.write_event(
                    t, level=level, message=text, name=name, event="live",
                    code=ls.EV_LIVE, iarg=0, farg=0.0,
                )  # fmt: skip
                self.messages[ls.EVENTS_TOPIC] += 1
            elif msg[0] == "scope":
                self.file.write_scope(msg[1], msg[2])
                self.messages[ls.SCOPE_TOPIC] = self.messages.get(ls.SCOPE_TOPIC, 0) + 1
        return n

    # ------------------------------------------------------------------ ticks
    def drain_ticks(self) -> int:
        n = self.ticks_ring.read_into(self.buf)
        if n == 0:
            return 0
        raw = self.buf[:n]
        st = raw.view(ls.TICK_DTYPE).reshape(n)
        ticks = st["tick"]
        self.stats.observe(st)
        if self.file is None:
            self.discarded += n
            return n
        log_times = st["t_ns"] + np.int64(self.offset_ns)
        np.maximum(log_times, 0, out=log_times)
        f, full = self.file, None
        before = f.ticks
        try:
            f.write_ticks(raw, log_times.astype(np.uint64), ticks)
        except OSError as exc:
            if exc.errno not in DISK_FULL_ERRNOS:
                raise
            full = exc
        written = f.ticks - before
        if written:
            self.last_tick_log_time = int(log_times[written - 1])
        self.messages[ls.TICK_TOPIC] += written
        self.ticks_written += written
        self.discarded += n - written
        if full is not None:
            self.stop_disk_full(full)
        return n

    def log_now(self) -> int:
        """The log time (UTC ns) of the logger's own events and stats: the last written
        tick's, so every message lies on the ticks' time base (sample time + the fixed
        offset) and within their range; the wall clock before the first tick."""
        return self.last_tick_log_time or time.time_ns()

    # ------------------------------------------------------------------ periodic
    def write_stats(self, final: bool = False) -> None:
        """Close the stats interval: one :class:`Stats` to the file, console and systemd.
        Not to the file before its first tick (unless ``final``): a stats message's log time
        is the last tick's, so every one lies within the ticks' time span."""
        ring = self.ticks_ring
        stats = self.stats.take(
            cycles_total=self.ticks_written + self.discarded,
            drops_total=ring.dropped,
            event_drops_total=self.events_ring.dropped,
            ring_fill_max=ring.max_fill,
            counters={n: int(v) for n, v in zip(self.cfg.counter_names, ring.user, strict=False)},
        )
        if self.file is not None and (self.last_tick_log_time or final):
            self.file.write_json(self.file.stats_ch, self.log_now(), stats.message())
            self.messages[ls.STATS_TOPIC] += 1
        if self.cfg.status_line and self.ticks_written + self.discarded:  # after start-up's lines
            sys.stderr.write("\r" + stats.status_line(self.cfg.period_ns))
            sys.stderr.flush()
        if self.notifier is not None:  # systemd STATUS=, from this process, not the loop's
            self.notifier.status(stats.systemd_status())

    def check_drops(self) -> None:
        now = self.log_now()
        d = self.ticks_ring.dropped
        if d > self.drops_reported:
            self.log_event(now, ls.EV_TICKS_DROPPED, d - self.drops_reported, float(d))
            self.drops_reported = d
        d = self.events_ring.dropped
        if d > self.ev_drops_reported:
            self.log_event(now, ls.EV_EVENTS_DROPPED, d - self.ev_drops_reported, float(d))
            self.ev_drops_reported = d
        if self.stats.gaps_total > self.gaps_reported:
            self.log_event(
                now,
                ls.EV_TICK_GAP,
                self.stats.gaps_total - self.gaps_reported,
                float(self.stats.last_tick or 0),
            )
            self.gaps_reported = self.stats.gaps_total

    def check_heartbeat(self, stopping: bool) -> None:
        hb = self.ticks_ring.heartbeat
        now = time.monotonic()
        if hb != self.hb_last:
            self.hb_last, self.hb_mono, self.hb_ever, self.hb_stalled = hb, now, True, False
        elif (
            self.hb_ever
            and not self.hb_stalled
            and not stopping
            and not self.ticks_ring.producer_done
            and now - self.hb_mono > self.cfg.heartbeat_timeout_s
        ):
            self.hb_stalled = True
            self.log_event(self.log_now(), ls.EV_HEARTBEAT_STALL, 0, now - self.hb_mono)

    def check_disk(self) -> None:
        if self.cfg.min_free_bytes <= 0 or self.disk_low or self.file is None:
            return
        try:
            sv = os.statvfs(self.file.path.parent)
        except OSError:
            return
        free = sv.f_bavail * sv.f_frsize
        if free >= self.cfg.min_free_bytes:
            return
        self.disk_low = True
        if self.cfg.disk_policy == "stop_loop":
            self.log_event(
                self.log_now(), ls.EV_DISK_LOW, 0, float(free), text="asking the loop to stop"
            )
            self.ticks_ring.request_loop_stop(LOOP_STOP_DISK_LOW)
        else:
            self.log_event(
                self.log_now(),
                ls.EV_DISK_LOW,
                0,
                float(free),
                text="logging stopped, further ticks discarded (counted)",
            )
            self.reason = "disk low"
            self.write_stats(final=True)
            self.close_file()
            self.logging_enabled = False

    def flush_file(self) -> None:
        """Make the file durable up to here; a full disk is :meth:`stop_disk_full`."""
        if self.file is None:
            return
        try:
            self.file.flush()
        except OSError as exc:
            if exc.errno not in DISK_FULL_ERRNOS:
                raise
            self.stop_disk_full(exc)

    def stop_disk_full(self, exc: OSError) -> None:
        """The disk is full: log it, ask the loop to stop (0 A), finish the file from
        what is in memory and discard (count) every tick that follows."""
        self.disk_low = self.disk_full = True
        try:
            sv = os.statvfs(Path(self.files[-1]).parent)
            free = float(sv.f_bavail * sv.f_frsize)
        except OSError:
            free = 0.0
        self.ticks_ring.request_loop_stop(LOOP_STOP_DISK_LOW)
        self.log_event(
            self.log_now(),
            ls.EV_DISK_LOW,
            0,
            free,
            text=f"disk full ({exc.strerror}): loop asked to stop, file finished, "
            "further ticks discarded (counted)",
        )
        self.reason = "disk full"
        self.write_stats(final=True)
        try:
            self.close_file()
        except OSError as late:
            self.unfinished = True
            self.console(logging.ERROR, f"log file not finished on the full disk: {late}")
        self.logging_enabled = False

    def maybe_rotate(self) -> None:
        f = self.file
        if f is None:
            return
        c = self.cfg
        due = (
            c.rotate_s is not None and time.monotonic() - self.file_opened_mono >= c.rotate_s
        ) or (c.rotate_bytes is not None and f.size() >= c.rotate_bytes)
        if not due:
            return
        self.reason = "rotation"
        self.close_file()
        self.reason = ""
        try:
            self.open_file()
        except OSError as exc:
            if exc.errno not in DISK_FULL_ERRNOS:
                raise
            self.stop_disk_full(exc)
            return
        nxt = -1 if self.stats.last_tick is None else self.stats.last_tick + 1
        self.log_event(self.log_now(), ls.EV_ROTATED, self.file_index - 1, float(nxt))

    # ------------------------------------------------------------------ main loop
    def run(self) -> dict[str, Any]:
        c = self.cfg
        self.open_file()
        self.ticks_ring.set_consumer_state(CONSUMER_RUNNING)
        self.conn.send(("ready", self.files[0]))
        next_flush = time.monotonic() + c.flush_interval_s
        next_stats = time.monotonic() + c.stats_interval_s
        parent_dead = False
        while True:
            stopping = self.ticks_ring.stop_requested
            if not stopping and not parent_dead and os.getppid() != self.ppid:
                parent_dead = True
                self.log_event(self.log_now(), ls.EV_PARENT_DIED, self.ppid, 0.0)
            stopping = stopping or parent_dead
            n = self.drain_ticks() + self.drain_events() + self.drain_side()
            if self.watchdog is not None and not parent_dead:
                self.watchdog.poll(time.monotonic_ns())
            now = time.monotonic()
            if now >= next_stats:
                self.write_stats()
                next_stats = now + c.stats_interval_s
            if now >= next_flush:
                self.check_drops()
                self.check_heartbeat(stopping)
                self.flush_file()
                self.check_disk()
                self.maybe_rotate()
                next_flush = now + c.flush_interval_s
            if stopping:
                # Drain everything that was published before the flag was seen.
                while self.drain_ticks() + self.drain_events() + self.drain_side():
                    pass
                break
            if n == 0:
                time.sleep(c.poll_interval_s)
        if not self.disk_full:
            self.reason = "parent died" if parent_dead else "stop requested"
        self.check_drops()
        self.log_event(self.log_now(), ls.EV_LOGGER_STOP, 0, 0.0, text=self.reason)
        self.write_stats(final=True)
        self.close_file()
        return self.summary(finished=not self.unfinished)

    def summary(self, finished: bool, error: str = "") -> dict[str, Any]:
        return {
            "finished": finished,
            "reason": self.reason,
            "error": error,
            "messages": dict(self.messages),
            "ticks_written": self.ticks_written,
            "ticks_dropped": self.ticks_ring.dropped,
            "events_dropped": self.events_ring.dropped,
            "tick_gaps": self.stats.gaps_total,
            "discarded_disk_full": self.discarded,
            "disk_low": self.disk_low,
            "disk_full": self.disk_full,
            "files": list(self.files),
            "mono_to_realtime_offset_ns": self.offset_ns,
            "watchdog_pings": 0 if self.watchdog is None else self.watchdog.pings,
        }


def logger_main(
    tick_name: str, event_name: str, cfg: LogConfig, ppid: int, conn, side=None
) -> None:
    """Entry point of the spawned logger process (see the module docstring); ``side``:
    the live server's queue (:attr:`LogHandle.side`)."""
    for s in CHILD_IGNORED_SIGNALS:
        signal.signal(s, signal.SIG_IGN)
    ticks = ShmRing.attach(tick_name)
    events = ShmRing.attach(event_name)
    logger = LoggerProcess(ticks, events, cfg, ppid, conn, side)
    try:
        summary = logger.run()
    except InputError as exc:  # e.g. the output file exists
        ticks.set_consumer_state(CONSUMER_FAILED)
        with contextlib.suppress(OSError):
            conn.send(("input_error", (exc.source, exc.field, exc.message)))
        sys.exit(2)
    except FileExistsError as exc:
        ticks.set_consumer_state(CONSUMER_FAILED)
        with contextlib.suppress(OSError):
            conn.send(("input_error", (exc.filename, "output", "file exists (not overwritten)")))
        sys.exit(2)
    except OSError as exc:
        if exc.errno not in DISK_FULL_ERRNOS or logger.files:
            _failed(logger, ticks, conn, exc)
        ticks.set_consumer_state(CONSUMER_FAILED)  # before the first file: nothing started
        with contextlib.suppress(OSError):
            conn.send(("input_error", (cfg.output, "log.path", f"cannot start: {exc.strerror}")))
        sys.exit(2)
    except BaseException as exc:
        _failed(logger, ticks, conn, exc)
    ticks.set_consumer_state(CONSUMER_FINISHED)
    with contextlib.suppress(OSError):
        conn.send(("summary", summary))
    conn.close()


def _failed(logger: LoggerProcess, ticks: ShmRing, conn, exc: BaseException) -> NoReturn:
    """The logger failed: the loop is asked to stop, the file finished if it can be; exit 1."""
    ticks.set_consumer_state(CONSUMER_FAILED)
    ticks.request_loop_stop(LOOP_STOP_LOGGER_FAILED)
    err = "".join(traceback.format_exception_only(type(exc), exc)).strip()
    with contextlib.suppress(Exception):
        logger.reason = "failed"
        logger.close_file()
    with contextlib.suppress(OSError):
        conn.send(("error", err))
        conn.send(("summary", logger.summary(finished=False, error=err)))
    traceback.print_exc()
    sys.exit(1)
