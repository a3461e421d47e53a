"""The logger process: drains the tick and event rings into MCAP files.

The loop process creates a :class:`LogHandle`; it creates the two shared-memory
rings (:mod:`hilrt.rt.shmring`) and starts :func:`logger_main` in a *spawned*
process. Per tick the loop calls :meth:`LogHandle.push_tick` (copy of one
record, bump of the heartbeat, never blocks) and, rarely,
:meth:`LogHandle.push_event` (codes, never text). The logger process:

- ignores SIGINT/SIGTERM/SIGHUP (Ctrl-C reaches the whole process group); it
  stops when the stop flag is set (:meth:`LogHandle.stop`) or when its parent
  dies (``os.getppid()`` changes), and in both cases drains both rings, writes a
  final stats message, finishes the file (summary, indexes) and exits 0;
- writes chunked, zstd-compressed MCAP with the ``mcap`` Writer (lz4 if zstandard
  is missing; both come with the ``mcap`` package), message indexes and summary;
  it closes the current chunk, flushes and ``os.fsync``-s every
  ``flush_interval_s`` (1 s): a crash loses at most that much;
- channels ``/hilrt/tick`` (ros2msg/cdr ``hilrt_msgs/msg/Tick``), ``/hilrt/events``
  (JSON ``foxglove.Log``) and ``/hilrt/stats`` (JSON ``hilrt.Stats``, every
  ``stats_interval_s``); the run, controller and plant YAML as attachments and a
  ``hilrt.run`` metadata record in every file;
- counts and reports drops (ring full), tick gaps, disk-full discards: as events,
  in stats, in the ``hilrt.file_summary`` metadata and in the final summary;
- rotates files every ``rotate_s`` seconds / ``rotate_bytes`` bytes (checked at
  each flush, so between two ring batches: no tick lost or duplicated);
- guards free disk space (``min_free_bytes``): policy ``stop_logging`` (finish the
  file, discard and count what follows) or ``stop_loop`` (set the loop-stop flag
  in the ring header, keep logging until the loop stops);
- pets systemd's watchdog (:class:`hilrt.rt.sdnotify.HeartbeatWatchdog`) only while
  the loop's heartbeat counter advances, and logs a ``heartbeat_stall`` event when
  it stops for ``heartbeat_timeout_s``.

The file format is described in docs/log-format.md.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import logging
import multiprocessing as mp
import multiprocessing.util  # its atexit hook must be registered before ours
import os
import signal
import socket
import sys
import threading
import time
import traceback
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from hilrt.rt.console import FOXGLOVE_TO_LOGGING, RateLimited
from hilrt.rt.console import logger as console_logger
from hilrt.rt.errors import InputError
from hilrt.rt.formats import logschema as ls
from hilrt.rt.paths import hilrt_version
from hilrt.rt.shmring import (
    CONSUMER_FAILED,
    CONSUMER_FINISHED,
    CONSUMER_RUNNING,
    LOOP_STOP_DISK_LOW,
    ShmRing,
)

LOOP_STOP_LOGGER_FAILED = 2
"""loop_stop_reason: the logger could not write (I/O error); the loop should stop."""
DISK_POLICIES = ("stop_logging", "stop_loop")
COMPRESSIONS = ("zstd", "lz4", "none")
_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@dataclass
class LogConfig:
    """What the logger needs; everything must be picklable (it crosses to the spawned process).

    ``output``: a ``.mcap`` file path, or a directory (existing, or given with a
    trailing ``/``) in which files are named by their UTC start time,
    ``hilrt-YYYYmmddTHHMMSSZ.mcap``. Rotation needs a directory.
    """

    output: str
    period_ns: int
    run_config_yaml: str = ""
    controller_yaml: str = ""
    plant_yaml: str | None = None
    run_config_path: str = ""
    controller_path: str = ""
    plant_path: str = ""
    driver: dict[str, Any] = field(default_factory=dict)
    hilrt_version: str = field(default_factory=hilrt_version)
    host: str = field(default_factory=socket.gethostname)
    extra_metadata: dict[str, str] = field(default_factory=dict)
    counter_names: tuple[str, ...] = ()
    """Names of the int64 counters in :attr:`LogHandle.counters` (reported in stats)."""
    extra_event_types: dict[int, ls.EventType] = field(default_factory=dict)
    fault_names: dict[int, str] = field(default_factory=dict)
    """Names of loop fault codes (> LOOP_FAULT_BASE) for event messages."""
    rotate_s: float | None = None
    rotate_bytes: int | None = None
    flush_interval_s: float = 1.0
    stats_interval_s: float = 1.0
    min_free_bytes: int = 0
    """Disk guard threshold on the log filesystem, bytes (0: off)."""
    disk_policy: str = "stop_loop"
    compression: str = "zstd"
    chunk_bytes: int = 8 * 1024 * 1024
    """Upper bound of an uncompressed chunk; chunks are normally closed by the flush timer."""
    overwrite: bool = False
    poll_interval_s: float = 0.005
    heartbeat_timeout_s: float = 1.0
    status_line: bool = False
    """Write the live one-line status (rate, worst latency, overruns, saturations, drops) to
    stderr once per stats interval — from this process, never from the loop's."""
    node_name: str = "hilrt"
    systemd_watchdog: bool = True
    """Pet systemd's watchdog from the logger while the loop's heartbeat advances
    (``hilrt.rt.sdnotify.HeartbeatWatchdog``; a no-op outside systemd)."""

    def validate(self) -> None:
        """InputError for settings that cannot work (before anything starts)."""
        src = "log config"
        if self.period_ns <= 0:
            raise InputError(src, "period_ns", f"must be > 0, got {self.period_ns}")
        if self.disk_policy not in DISK_POLICIES:
            raise InputError(src, "disk_policy", f"must be one of {DISK_POLICIES}")
        if self.compression not in COMPRESSIONS:
            raise InputError(src, "compression", f"must be one of {COMPRESSIONS}")
        for name in ("rotate_s", "rotate_bytes"):
            v = getattr(self, name)
            if v is not None and v <= 0:
                raise InputError(src, name, f"must be > 0, got {v}")
        for name in ("flush_interval_s", "stats_interval_s", "poll_interval_s"):
            if not getattr(self, name) > 0:
                raise InputError(src, name, "must be > 0")
        if (self.rotate_s or self.rotate_bytes) and not self.directory_mode:
            raise InputError(self.output, "output", "log rotation needs a directory")

    @property
    def directory_mode(self) -> bool:
        return self.output.endswith(("/", os.sep)) or Path(self.output).is_dir()


# ============================================================================ loop side


class LogHandle:
    """The loop's side of logging: creates the rings, starts the logger, hands records over.

    Real-time methods (:meth:`push_tick`, :meth:`push_event`, :meth:`beat`,
    :attr:`loop_stop_requested`, writes into :attr:`counters`) allocate no array,
    take no lock and never block. Create it from the main thread (it briefly
    ignores SIGINT/SIGTERM/SIGHUP while spawning so the child inherits "ignore").
    """

    def __init__(
        self,
        config: LogConfig,
        *,
        tick_capacity: int | None = None,
        event_capacity: int = 4096,
        start_timeout_s: float = 30.0,
    ) -> None:
        """``tick_capacity`` defaults to 5 s of ticks at ``config.period_ns`` (>= 1024)."""
        config.validate()
        self.config = config
        if tick_capacity is None:
            tick_capacity = max(1024, int(5e9 // config.period_ns))
        self._ticks = ShmRing.create(
            tick_capacity, ls.RECORD_SIZE, n_user=len(config.counter_names)
        )
        try:
            self._events = ShmRing.create(event_capacity, ls.EVENT_SIZE)
        except BaseException:
            self._ticks.unlink()
            raise
        self._push = self._ticks.push
        self.counters: np.ndarray = self._ticks.user
        """int64 counters shared with the logger (names: ``config.counter_names``)."""
        self.tick_record = ls.TickRecord()
        """A preallocated record the loop may fill and pass to :meth:`push_tick`."""
        self._ev = np.zeros(1, dtype=ls.EVENT_DTYPE)
        self._ev_buf = self._ev.view(np.uint8)
        self._ev_t = self._ev["t_ns"]
        self._ev_code = self._ev["code"]
        self._ev_i = self._ev["iarg"]
        self._ev_f = self._ev["farg"]
        self.summary: dict[str, Any] | None = None
        ctx = mp.get_context("spawn")
        self._conn, child_conn = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(
            target=logger_main,
            args=(self._ticks.name, self._events.name, config, os.getpid(), child_conn),
            name="hilrt-logger",
            daemon=False,
        )
        # The child inherits "ignore" across exec, so a Ctrl-C during its start-up
        # (before logger_main runs) cannot kill it. Only the main thread may do this.
        main = threading.current_thread() is threading.main_thread()
        old = {s: signal.getsignal(s) for s in _SIGNALS} if main else {}
        try:
            for s in old:
                signal.signal(s, signal.SIG_IGN)
            self._proc.start()
        except BaseException:
            for ring in (self._ticks, self._events):
                ring.unlink()
            raise
        finally:
            for s, h in old.items():
                signal.signal(s, h)
        child_conn.close()
        self.files: list[str] = []
        try:
            msg = self._wait_message(start_timeout_s)
        except BaseException:
            self._abort()
            raise
        if msg is None or msg[0] != "ready":
            self._abort()
            if msg is not None and msg[0] == "input_error":
                raise InputError(*msg[1])
            detail = msg[1] if msg else "no answer"
            raise RuntimeError(f"logger process failed to start: {detail}")
        if msg[1] not in self.files:
            self.files.append(msg[1])
        _ACTIVE.add(self)

    # --------------------------------------------------------------- real-time path
    def push_tick(self, record: ls.TickRecord | np.ndarray) -> bool:
        """Hand one tick record to the logger (the push advances the heartbeat).

        ``record``: a :class:`~hilrt.rt.formats.logschema.TickRecord` or its uint8 buffer.
        False when the ring was full (the drop is counted and reported by the logger).
        """
        return self._ticks.push(record.buf if isinstance(record, ls.TickRecord) else record)

    def push_tick_buffer(self, buf: np.ndarray) -> bool:
        """:meth:`push_tick` for a record's uint8 buffer (``TickRecord.buf``), the loop's
        per-tick call, with no type dispatch."""
        return self._push(buf)  # a push (written or dropped) advances the heartbeat

    def push_event(self, t_ns: int, code: int, iarg: int = 0, farg: float = 0.0) -> bool:
        """Hand one event (logschema ``EV_*`` code, CLOCK_MONOTONIC ns, int/float args)."""
        self._ev_t[0] = t_ns
        self._ev_code[0] = code
        self._ev_i[0] = iarg
        self._ev_f[0] = farg
        return self._events.push(self._ev_buf)

    def beat(self) -> None:
        """Bump the heartbeat without pushing (e.g. while logging is paused)."""
        self._ticks.beat()

    @property
    def loop_stop_requested(self) -> bool:
        """The logger asks the loop to stop safely (disk low, logger failure)."""
        return self._ticks.loop_stop_requested

    @property
    def loop_stop_reason(self) -> int:
        """``shmring.LOOP_STOP_DISK_LOW`` or ``logger.LOOP_STOP_LOGGER_FAILED`` (0: none)."""
        return self._ticks.loop_stop_reason

    # --------------------------------------------------------------- control
    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    @property
    def dropped_ticks(self) -> int:
        return self._ticks.dropped

    @property
    def dropped_events(self) -> int:
        return self._events.dropped

    def stop(self, timeout: float = 30.0) -> dict[str, Any]:
        """Set the stop flag, wait for the logger to drain and finish; return its summary.

        Call after the last push. The summary has ``messages`` (per topic),
        ``ticks_written``, ``ticks_dropped``, ``events_dropped``, ``tick_gaps``,
        ``discarded_disk_full``, ``files``, ``reason``, ``finished`` (False if the
        logger did not answer within ``timeout``; it then keeps finishing on its own).
        Idempotent.
        """
        if self.summary is not None:
            return self.summary
        self._ticks.request_stop()
        self._events.request_stop()
        deadline = time.monotonic() + timeout
        summary: dict[str, Any] | None = None
        while summary is None:
            msg = self._wait_message(max(0.0, deadline - time.monotonic()))
            if msg is None:
                break
            if msg[0] == "summary":
                summary = msg[1]
            elif msg[0] == "file":
                self.files.append(msg[1])
        if summary is None:
            summary = {
                "finished": False,
                "files": list(self.files),
                "ticks_dropped": self._ticks.dropped,
                "events_dropped": self._events.dropped,
                "reason": "logger did not answer in time",
            }
        else:
            self._proc.join(max(0.0, deadline - time.monotonic()))
        self.summary = summary
        self._release()
        _ACTIVE.discard(self)
        return summary

    def _wait_message(self, timeout: float) -> tuple | None:
        deadline = time.monotonic() + timeout
        while True:
            try:
                if self._conn.poll(min(0.05, max(0.0, deadline - time.monotonic()))):
                    msg = self._conn.recv()
                    if msg[0] == "file" and self.summary is None and msg[1] not in self.files:
                        self.files.append(msg[1])
                        continue
                    return msg
            except (EOFError, OSError):
                return None
            if not self._proc.is_alive() and not self._conn.poll(0):
                return None
            if time.monotonic() >= deadline:
                return None

    def _abort(self) -> None:
        self._ticks.request_stop()
        self._proc.join(5.0)
        if self._proc.is_alive():  # hung in its start-up: it has written nothing worth keeping
            self._proc.kill()
            self._proc.join(5.0)
        self.summary = {"finished": False, "files": [], "reason": "start failed"}
        self._release()

    def _release(self) -> None:
        with contextlib.suppress(Exception):
            self._conn.close()
        for ring in (self._ticks, self._events):
            ring.unlink()
        # The mappings stay valid until the process exits: keep them, so a late
        # push from the loop after stop() cannot crash (it is simply not logged).

    def __enter__(self) -> LogHandle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


_ACTIVE: set[LogHandle] = set()
"""Handles not stopped yet: a strong reference, so a loop that forgets stop() (or
returns without it) still gets its log finished at interpreter exit."""


@atexit.register
def _stop_at_exit() -> None:
    # Registered after multiprocessing's own exit hook (imported above), so it runs
    # before that hook joins the (non-daemon) logger process.
    for handle in list(_ACTIVE):
        handle.stop(timeout=30.0)


# ============================================================================ logger side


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


class _McapFile:
    """One open MCAP log file with the three channels, attachments and run metadata."""

    def __init__(
        self, path: Path, cfg: LogConfig, run_meta: dict[str, str], attachments: list, wall_ns: int
    ) -> None:
        from mcap.writer import CompressionType, Writer

        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}.get(
            cfg.compression, CompressionType.NONE
        )
        if comp is CompressionType.ZSTD:
            try:
                import zstandard  # noqa: F401
            except ImportError:
                comp = CompressionType.LZ4
        self.compression = comp.name.lower()
        self.path = path
        self.file = open(path, "wb" if cfg.overwrite else "xb")  # noqa: SIM115
        self.writer = Writer(self.file, chunk_size=cfg.chunk_bytes, compression=comp)
        w = self.writer
        w.start(profile="", library=f"hilrt/{cfg.hilrt_version}")
        tick_schema = w.register_schema(ls.SCHEMA_NAME, "ros2msg", ls.ros2msg_text().encode())
        log_schema = w.register_schema(
            "foxglove.Log", "jsonschema", ls.schema_bytes(ls.FOXGLOVE_LOG_SCHEMA)
        )
        stats_schema = w.register_schema(
            ls.STATS_SCHEMA_NAME, "jsonschema", ls.schema_bytes(ls.STATS_SCHEMA)
        )
        version = str(ls.SCHEMA_VERSION)
        self.tick_ch = w.register_channel(
            ls.TICK_TOPIC,
            "cdr",
            tick_schema,
            {
                "hilrt_schema_version": version,
                "record_size": str(ls.RECORD_SIZE),
                "period_ns": str(cfg.period_ns),
            },
        )
        self.event_ch = w.register_channel(
            ls.EVENTS_TOPIC, "json", log_schema, {"hilrt_schema_version": version}
        )
        self.stats_ch = w.register_channel(
            ls.STATS_TOPIC, "json", stats_schema, {"hilrt_schema_version": version}
        )
        for name, media, data in attachments:
            w.add_attachment(
                create_time=wall_ns, log_time=wall_ns, name=name, media_type=media, data=data
            )
        w.add_metadata(ls.RUN_METADATA_NAME, run_meta)
        self.file.flush()
        os.fsync(self.file.fileno())
        _fsync_dir(path.parent)
        self.ticks = 0
        self.first_tick: int | None = None
        self.last_tick: int | None = None
        self.opened_mono = time.monotonic()

    def write_ticks(self, raw: np.ndarray, log_times: np.ndarray, ticks: np.ndarray) -> None:
        add = self.writer.add_message
        ch = self.tick_ch
        data = raw.tobytes()
        size = ls.RECORD_SIZE
        hdr = ls.CDR_HEADER
        seqs = (ticks & np.uint64(0xFFFFFFFF)).tolist()
        for i, lt in enumerate(log_times.tolist()):
            add(ch, lt, hdr + data[i * size : (i + 1) * size], lt, seqs[i])
        if self.first_tick is None:
            self.first_tick = int(ticks[0])
        self.last_tick = int(ticks[-1])
        self.ticks += len(ticks)

    def write_json(self, channel: int, log_time: int, obj: dict) -> None:
        self.writer.add_message(channel, log_time, json.dumps(obj).encode(), log_time)

    def flush(self) -> None:
        """Close the current chunk, write it out and fsync: durable up to here."""
        self.writer.flush()
        os.fsync(self.file.fileno())

    def size(self) -> int:
        return self.file.tell()

    def close(self, summary_meta: dict[str, str]) -> None:
        self.writer.add_metadata("hilrt.file_summary", summary_meta)
        self.writer.finish()
        self.file.flush()
        os.fsync(self.file.fileno())
        self.file.close()


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class _Logger:
    """State of the logger process (one instance, in :func:`logger_main`)."""

    BATCH = 8192

    def __init__(self, ticks: ShmRing, events: ShmRing, cfg: LogConfig, ppid: int, conn) -> None:
        self.ticks_ring = ticks
        self.events_ring = events
        self.cfg = cfg
        self.ppid = ppid
        self.conn = conn
        self.offset_ns, self.offset_unc_ns = mono_to_realtime_offset_ns()
        self.buf = np.empty((self.BATCH, ls.RECORD_SIZE), dtype=np.uint8)
        self.ev_buf = np.empty((1024, ls.EVENT_SIZE), dtype=np.uint8)
        self.file: _McapFile | None = None
        self.files: list[str] = []
        self.file_index = 0
        self.messages = {ls.TICK_TOPIC: 0, ls.EVENTS_TOPIC: 0, ls.STATS_TOPIC: 0}
        self.ticks_written = 0
        self.discarded = 0
        self.last_tick: int | None = None
        self.gaps_total = 0
        self.gaps_reported = 0
        self.drops_reported = 0
        self.ev_drops_reported = 0
        self.logging_enabled = True
        self.disk_low = False
        self.reason = ""
        self.hb_last = ticks.heartbeat
        self.hb_mono = time.monotonic()
        self.hb_stalled = False
        self.hb_ever = False
        self.attachments = self._attachments()
        self._reset_stats()
        self.stats_drops_prev = 0
        self.overruns_prev = 0
        self.sat_total = np.zeros(6, dtype=np.int64)
        self.console = RateLimited(console_logger("hilrt run"))
        # overruns are routine on a non-RT kernel: one line per 10 s, the rest counted
        self.console_overruns = RateLimited(
            console_logger("hilrt run"), per_window=1, window_s=10.0, what="overruns"
        )
        self.watchdog = None
        self.notifier = None
        if cfg.systemd_watchdog:
            from hilrt.rt.sdnotify import SdNotifier

            n = SdNotifier()
            self.notifier = n if n.enabled else None
            from hilrt.rt.sdnotify import HeartbeatWatchdog

            wd = HeartbeatWatchdog(lambda: self.ticks_ring.heartbeat)
            self.watchdog = wd if wd.enabled else None

    # ------------------------------------------------------------------ files
    def _attachments(self) -> list[tuple[str, str, bytes]]:
        c = self.cfg
        out = []
        for name, text in (
            ("run_config.yaml", c.run_config_yaml),
            ("controller.yaml", c.controller_yaml),
            ("plant.yaml", c.plant_yaml),
        ):
            if text:
                out.append((name, "application/yaml", text.encode("utf-8")))
        return out

    def _run_meta(self, wall_ns: int) -> dict[str, str]:
        c = self.cfg
        meta = {
            "hilrt_version": c.hilrt_version,
            "host": c.host,
            "period_ns": str(c.period_ns),
            "rate_hz": f"{1e9 / c.period_ns:.6g}",
            "schema_name": ls.SCHEMA_NAME,
            "schema_version": str(ls.SCHEMA_VERSION),
            "record_size": str(ls.RECORD_SIZE),
            "mono_to_realtime_offset_ns": str(self.offset_ns),
            "offset_uncertainty_ns": str(self.offset_unc_ns),
            "file_index": str(self.file_index),
            "file_start_utc": datetime.fromtimestamp(wall_ns / 1e9, tz=UTC).isoformat(),
            "previous_file": os.path.basename(self.files[-1]) if self.files else "",
            "driver": json.dumps(c.driver, sort_keys=True, default=str),
            "counter_names": json.dumps(list(c.counter_names)),
            "run_config_path": c.run_config_path,
            "controller_path": c.controller_path,
            "plant_path": c.plant_path,
            "logger_pid": str(os.getpid()),
            "python": sys.version.split()[0],
        }
        meta.update({str(k): str(v) for k, v in c.extra_metadata.items()})
        return meta

    def _new_path(self, wall_ns: int) -> Path:
        if not self.cfg.directory_mode:
            return Path(self.cfg.output)
        folder = Path(self.cfg.output)
        base = _utc_name(wall_ns)
        path = folder / f"{base}.mcap"
        k = 0
        while path.exists() or str(path) in self.files:
            k += 1
            path = folder / f"{base}_{k:02d}.mcap"
        return path

    def open_file(self) -> None:
        wall = time.time_ns()
        path = self._new_path(wall)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = self._run_meta(wall)
        self.file = _McapFile(path, self.cfg, meta, self.attachments, wall)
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
                "tick_gaps_total": str(self.gaps_total),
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
            say = self.console_overruns if code == ls.EV_OVERRUN else self.console
            if self.cfg.status_line:  # a message replaces the status line, which comes back
                sys.stderr.write("\r\033[K")
            say(FOXGLOVE_TO_LOGGING.get(level, logging.WARNING), msg)
        if self.file is None:
            return
        obj = {
            "timestamp": {"sec": log_time // 1_000_000_000, "nsec": log_time % 1_000_000_000},
            "level": level,
            "message": msg,
            "name": name or f"{self.cfg.node_name}.logger",
            "file": "",
            "line": 0,
            "event": ev_name,
            "code": int(code),
            "iarg": int(iarg),
            "farg": float(farg) if np.isfinite(farg) else None,
        }
        self.file.write_json(self.file.event_ch, log_time, obj)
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

    # ------------------------------------------------------------------ ticks
    def _reset_stats(self) -> None:
        self.st_cycles = 0
        self.st_wake = None
        self.st_compute = None
        self.st_sat = np.zeros(6, dtype=np.int64)
        self.st_fault = 0
        self.st_invalid = 0
        self.st_mode = None
        self.st_overruns_last = None
        self.st_mono = time.monotonic()

    def drain_ticks(self) -> int:
        n = self.ticks_ring.read_into(self.buf)
        if n == 0:
            return 0
        raw = self.buf[:n]
        st = raw.view(ls.TICK_DTYPE).reshape(n)
        ticks = st["tick"]
        # gaps (ticks missing from the sequence) and statistics
        if self.last_tick is not None:
            prev = np.empty(n, dtype=np.int64)
            prev[0] = self.last_tick
            prev[1:] = ticks[:-1].astype(np.int64)
            d = ticks.astype(np.int64) - prev - 1
            self.gaps_total += int(d[d > 0].sum())
        else:
            d = np.diff(ticks.astype(np.int64)) - 1
            self.gaps_total += int(d[d > 0].sum())
        self.last_tick = int(ticks[-1])
        self.st_cycles += n
        wake = int(st["wake_latency_ns"].max())
        comp = int(st["compute_ns"].max())
        self.st_wake = wake if self.st_wake is None else max(self.st_wake, wake)
        self.st_compute = comp if self.st_compute is None else max(self.st_compute, comp)
        bits = (st["saturated_mask"][:, None] >> np.arange(6, dtype=np.uint64)) & np.uint64(1)
        self.st_sat += bits.sum(axis=0).astype(np.int64)
        self.st_fault += int(np.count_nonzero(st["fault_code"]))
        self.st_invalid += int(np.count_nonzero(st["valid_mask"] != np.uint64(0xFFF)))
        self.st_mode = int(st["mode"][-1])
        self.st_overruns_last = int(st["overruns"][-1])
        if self.file is None:
            self.discarded += n
            return n
        log_times = st["t_ns"] + np.int64(self.offset_ns)
        np.maximum(log_times, 0, out=log_times)
        self.file.write_ticks(raw, log_times.astype(np.uint64), ticks)
        self.messages[ls.TICK_TOPIC] += n
        self.ticks_written += n
        return n

    # ------------------------------------------------------------------ periodic
    def write_stats(self) -> None:
        now = time.monotonic()
        drops = self.ticks_ring.dropped
        overruns = (
            self.st_overruns_last if self.st_overruns_last is not None else self.overruns_prev
        )
        self.sat_total += self.st_sat
        counters = {
            n: int(v) for n, v in zip(self.cfg.counter_names, self.ticks_ring.user, strict=False)
        }
        obj = {
            "interval_s": round(now - self.st_mono, 6),
            "cycles": self.st_cycles,
            "cycles_total": self.ticks_written + self.discarded,
            "last_tick": -1 if self.last_tick is None else self.last_tick,
            "overruns": max(0, overruns - self.overruns_prev),
            "overruns_total": overruns,
            "worst_wake_latency_ns": self.st_wake if self.st_wake is not None else 0,
            "worst_compute_ns": self.st_compute if self.st_compute is not None else 0,
            "drops": drops - self.stats_drops_prev,
            "drops_total": drops,
            "event_drops_total": self.events_ring.dropped,
            "tick_gaps_total": self.gaps_total,
            "saturations_per_leg": self.st_sat.tolist(),
            "saturations_total_per_leg": self.sat_total.tolist(),
            "fault_ticks": self.st_fault,
            "invalid_channel_ticks": self.st_invalid,
            "mode": -1 if self.st_mode is None else self.st_mode,
            "ring_fill_max": self.ticks_ring.max_fill,
            "counters": counters,
        }
        self.overruns_prev = overruns
        self.stats_drops_prev = drops
        self._reset_stats()
        if self.file is not None:
            self.file.write_json(self.file.stats_ch, time.time_ns(), obj)
            self.messages[ls.STATS_TOPIC] += 1
        if self.cfg.status_line:
            sat = int(self.sat_total.sum())
            sys.stderr.write(
                f"\rt={obj['last_tick'] * self.cfg.period_ns * 1e-9:8.2f} s  "
                f"{obj['cycles'] / max(obj['interval_s'], 1e-9):6.0f} ticks/s  worst wake "
                f"{obj['worst_wake_latency_ns'] / 1e3:7.1f} us  overruns {overruns}  "
                f"saturations {sat}  faults {obj['fault_ticks']}  log drops {drops}   "
            )
            sys.stderr.flush()
        if self.notifier is not None:  # systemd STATUS=, from this process, not the loop's
            rate = obj["cycles"] / obj["interval_s"] if obj["interval_s"] > 0 else 0.0
            self.notifier.status(
                f"{rate:.0f} ticks/s, worst wake {obj['worst_wake_latency_ns'] / 1e3:.0f} us, "
                f"overruns {overruns}, saturations {int(self.sat_total.sum())}, "
                f"log drops {drops}"
            )

    def check_drops(self) -> None:
        now = time.time_ns()
        d = self.ticks_ring.dropped
        if d > self.drops_reported:
            self.log_event(now, ls.EV_TICKS_DROPPED, d - self.drops_reported, float(d))
            self.drops_reported = d
        d = self.events_ring.dropped
        if d > self.ev_drops_reported:
            self.log_event(now, ls.EV_EVENTS_DROPPED, d - self.ev_drops_reported, float(d))
            self.ev_drops_reported = d
        if self.gaps_total > self.gaps_reported:
            self.log_event(
                now,
                ls.EV_TICK_GAP,
                self.gaps_total - self.gaps_reported,
                float(self.last_tick or 0),
            )
            self.gaps_reported = self.gaps_total

    def check_heartbeat(self, stopping: bool) -> None:
        hb = self.ticks_ring.heartbeat
        now = time.monotonic()
        if hb != self.hb_last:
            self.hb_last, self.hb_mono, self.hb_ever, self.hb_stalled = hb, now, True, False
        elif (
            self.hb_ever
            and not self.hb_stalled
            and not stopping
            and now - self.hb_mono > self.cfg.heartbeat_timeout_s
        ):
            self.hb_stalled = True
            self.log_event(time.time_ns(), ls.EV_HEARTBEAT_STALL, 0, now - self.hb_mono)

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
                time.time_ns(), ls.EV_DISK_LOW, 0, float(free), text="asking the loop to stop"
            )
            self.ticks_ring.request_loop_stop(LOOP_STOP_DISK_LOW)
        else:
            self.log_event(
                time.time_ns(),
                ls.EV_DISK_LOW,
                0,
                float(free),
                text="logging stopped, further ticks discarded (counted)",
            )
            self.reason = "disk low"
            self.write_stats()
            self.close_file()
            self.logging_enabled = False

    def maybe_rotate(self) -> None:
        f = self.file
        if f is None:
            return
        c = self.cfg
        due = (c.rotate_s is not None and time.monotonic() - f.opened_mono >= c.rotate_s) or (
            c.rotate_bytes is not None and f.size() >= c.rotate_bytes
        )
        if not due:
            return
        self.reason = "rotation"
        self.close_file()
        self.reason = ""
        self.open_file()
        nxt = -1 if self.last_tick is None else self.last_tick + 1
        self.log_event(time.time_ns(), ls.EV_ROTATED, self.file_index - 1, float(nxt))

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
                self.log_event(time.time_ns(), ls.EV_PARENT_DIED, self.ppid, 0.0)
            stopping = stopping or parent_dead
            n = self.drain_ticks() + self.drain_events()
            if self.watchdog is not None and not parent_dead:
                self.watchdog.poll(time.monotonic_ns())
            now = time.monotonic()
            if now >= next_stats:
                self.write_stats()
                next_stats = now + c.stats_interval_s
            if now >= next_flush:
                self.check_drops()
                self.check_heartbeat(stopping)
                if self.file is not None:
                    self.file.flush()
                self.check_disk()
                self.maybe_rotate()
                next_flush = now + c.flush_interval_s
            if stopping:
                # Drain everything that was published before the flag was seen.
                while self.drain_ticks() + self.drain_events():
                    pass
                break
            if n == 0:
                time.sleep(c.poll_interval_s)
        self.reason = "parent died" if parent_dead else "stop requested"
        self.check_drops()
        self.log_event(time.time_ns(), ls.EV_LOGGER_STOP, 0, 0.0, text=self.reason)
        self.write_stats()
        self.close_file()
        return self.summary(finished=True)

    def summary(self, finished: bool, error: str = "") -> dict[str, Any]:
        return {
            "finished": finished,
            "reason": self.reason,
            "error": error,
            "messages": dict(self.messages),
            "ticks_written": self.ticks_written,
            "ticks_dropped": self.ticks_ring.dropped,
            "events_dropped": self.events_ring.dropped,
            "tick_gaps": self.gaps_total,
            "discarded_disk_full": self.discarded,
            "disk_low": self.disk_low,
            "files": list(self.files),
            "mono_to_realtime_offset_ns": self.offset_ns,
            "watchdog_pings": 0 if self.watchdog is None else self.watchdog.pings,
        }


def logger_main(tick_name: str, event_name: str, cfg: LogConfig, ppid: int, conn) -> None:
    """Entry point of the spawned logger process (see the module docstring)."""
    for s in _SIGNALS:
        signal.signal(s, signal.SIG_IGN)
    ticks = ShmRing.attach(tick_name)
    events = ShmRing.attach(event_name)
    logger = _Logger(ticks, events, cfg, ppid, conn)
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
    except BaseException as exc:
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
    ticks.set_consumer_state(CONSUMER_FINISHED)
    with contextlib.suppress(OSError):
        conn.send(("summary", summary))
    conn.close()


def config_dict(cfg: LogConfig) -> dict[str, Any]:
    """The config as a plain dict (for reports)."""
    return asdict(cfg)
