"""The live process: a spawned, non-real-time process that serves the live view.

:class:`LiveHandle` (created in the loop's process, after the logger's rings
exist) creates the command mailbox and spawns :func:`live_main`, which taps the
tick and event rings read-only (:class:`~hilrt.rt.live.tap.RingTap`: the logger
stays their only consumer), feeds a :class:`~hilrt.rt.live.server.LiveServer`
and serves the Foxglove WebSocket protocol. It ignores SIGINT/SIGTERM/SIGHUP
(the loop's Ctrl-C handling stops it), ends when asked (:meth:`LiveHandle.stop`)
or when its parent dies. If it dies, the loop and the log go on unchanged.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import signal
import time
import traceback
from typing import Any

from hilrt.rt.core.realtime import LIVE_NICE_OFFSET
from hilrt.rt.formats import logschema as ls
from hilrt.rt.live import mailbox as mb
from hilrt.rt.live.config import LiveConfig
from hilrt.rt.live.runtime import RunEntry, unregister
from hilrt.rt.live.server import LiveServer, Sink
from hilrt.rt.live.tap import RingTap
from hilrt.rt.log.ring import ShmRing
from hilrt.rt.log.stats import StatsWindow
from hilrt.rt.run.children import CHILD_IGNORED_SIGNALS, signals_ignored

LIVE_NICE = LIVE_NICE_OFFSET
"""The live process's own niceness increment at start (``place_helpers`` keeps it below
the logger when it places the helpers)."""


RELOADED_EVENTS = ("controller_reloaded", "controller_reloaded_jump")
"""The loop's events after it swapped in the re-read controller file."""


class QueueSink(Sink):
    """Hands events and scope frames to the host through a pipe-like ``send`` callable."""

    def __init__(self, send) -> None:
        self._send = send

    def event(self, log_time_ns: int, level: int, text: str, name: str) -> None:
        with contextlib.suppress(Exception):
            self._send(("event", log_time_ns, level, text, name))

    def scope(self, log_time_ns: int, frame: dict) -> None:
        with contextlib.suppress(Exception):
            self._send(("scope", log_time_ns, frame))


def live_main(
    tick_ring: str,
    event_ring: str | None,
    mailbox_name: str | None,
    cfg: LiveConfig,
    ppid: int,
    conn,
    out_queue=None,
    poll_interval_s: float = 0.01,
) -> None:
    """Entry point of the spawned live process (see the module docstring)."""
    for s in CHILD_IGNORED_SIGNALS:
        signal.signal(s, signal.SIG_IGN)
    with contextlib.suppress(OSError):
        os.nice(LIVE_NICE)
    ticks = ShmRing.attach(tick_ring)
    events = ShmRing.attach(event_ring) if event_ring else None
    box = mb.Mailbox.attach(mailbox_name) if mailbox_name else None
    sink = QueueSink(out_queue.put) if out_queue is not None else Sink()
    server = LiveServer(cfg, box, sink)
    try:
        port = server.start()
    except Exception as exc:
        conn.send(("error", f"live server could not start on {cfg.host}:{cfg.port}: {exc}"))
        return
    conn.send(("ready", port))
    tap = RingTap(ticks)
    etap = RingTap(events) if events is not None else None
    window = StatsWindow()
    next_stats = time.monotonic() + cfg.stats_interval_s
    try:
        while True:
            if conn.poll(0) or os.getppid() != ppid:
                break
            raw = tap.read()
            n = len(raw)
            if n:
                st = ls.records_to_struct(raw)
                window.observe(st)
                server.feed_ticks(st)
            now = time.monotonic()
            if now >= next_stats:  # (a starved process publishes one, not a burst)
                next_stats = max(next_stats + cfg.stats_interval_s, now + cfg.stats_interval_s / 2)
                server.feed_stats(stats_message(window, ticks, events, tap, server, cfg))
            if etap is not None:
                er = etap.read()
                if len(er):
                    for e in er.view(ls.EVENT_DTYPE).reshape(-1):
                        code = int(e["code"])
                        level, msg, ev_name = ls.format_event(
                            code,
                            int(e["iarg"]),
                            float(e["farg"]),
                            extra_types=cfg.event_types,
                            fault_names=cfg.fault_names,
                        )
                        if ev_name in RELOADED_EVENTS:
                            server.controller_reloaded()
                        t = int(e["t_ns"]) + server.offset_ns
                        server.feed_event(
                            t,
                            {
                                "timestamp": {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000},
                                "level": level,
                                "message": msg,
                                "name": "hilrt.loop",
                                "file": "",
                                "line": 0,
                                "event": ev_name,
                            },
                        )
            server.registry.values["counters.tap_lost"] = tap.lost
            server.poll()
            if n < tap.max_batch:
                time.sleep(poll_interval_s)
    except BaseException:
        traceback.print_exc()
    finally:
        server.registry.values["counters.tap_lost"] = tap.lost
        report = server.client_report()
        report["ticks_seen"] = server.ticks_seen
        with contextlib.suppress(Exception):  # into the log: per-client counts of the run
            server.event(ls.LEVEL_INFO, f"live view summary: {json.dumps(report)}", "hilrt.live")
        server.stop()
        if box is not None and os.getppid() != ppid:  # the owner died (SIGKILL): unlink it
            box.unlink()
        with contextlib.suppress(OSError):
            conn.send(("summary", report))


def stats_message(window, ticks, events, tap, server, cfg) -> dict:
    """``/hilrt/stats`` as the logger computes it (``rt/log/stats.py``), from the ticks the
    live view saw: the ring's drop, fill and counter totals are the same shared words
    the logger reads; ticks the tap missed count as gaps (``tick_gaps_total``)."""
    return window.take(
        cycles_total=server.ticks_seen + tap.lost,
        drops_total=ticks.dropped,
        event_drops_total=events.dropped if events is not None else 0,
        ring_fill_max=ticks.max_fill,
        counters={n: int(v) for n, v in zip(cfg.counter_names, ticks.user, strict=False)},
    ).message()


class LiveHandle:
    """The loop process's side: the mailbox and the spawned live process."""

    def __init__(
        self,
        cfg: LiveConfig,
        tick_ring: str,
        event_ring: str | None = None,
        *,
        mailbox_capacity: int = 16,
        start_timeout_s: float = 30.0,
        forward: bool = False,
        out_queue=None,
    ) -> None:
        """``forward``: events and scope frames come back on :attr:`outbox` (a queue);
        ``out_queue``: they go to that queue instead (``LogHandle.side``: into the log)."""
        self.cfg = cfg
        self.mailbox = mb.Mailbox.create(mailbox_capacity)
        ctx = mp.get_context("spawn")
        self.outbox = out_queue if out_queue is not None else ctx.Queue() if forward else None
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=live_main,
            args=(tick_ring, event_ring, self.mailbox.name, cfg, os.getpid(), child, self.outbox),
            name="hilrt-live",
            daemon=False,
        )
        try:
            with signals_ignored():
                self._proc.start()
        except BaseException:
            self.mailbox.unlink()
            raise
        child.close()
        self.summary: dict[str, Any] | None = None
        self.registration: RunEntry | None = None
        """this run's entry in the runtime folder (removed by :meth:`stop`)"""
        self.port = 0
        msg = self._conn.recv() if self._conn.poll(start_timeout_s) else ("error", "no answer")
        if msg[0] != "ready":
            self.stop(5.0)
            raise RuntimeError(str(msg[1]))
        self.port = int(msg[1])

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    @property
    def alive(self) -> bool:
        return self._proc.is_alive()

    def stop(self, timeout: float = 10.0) -> dict[str, Any]:
        """Stop the server (clients are disconnected); its client report."""
        if self.registration is not None:
            unregister(self.registration)
            self.registration = None
        if self.summary is not None:
            return self.summary
        with contextlib.suppress(OSError):
            self._conn.send(("stop",))
        summary: dict[str, Any] = {"finished": False}
        deadline = time.monotonic() + timeout
        with contextlib.suppress(EOFError, OSError):
            while time.monotonic() < deadline:
                if self._conn.poll(0.05):
                    msg = self._conn.recv()
                    if msg[0] == "summary":
                        summary = {"finished": True, **msg[1]}
                        break
                elif not self._proc.is_alive():
                    break
        self._proc.join(max(0.1, deadline - time.monotonic()))
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5.0)
        self.mailbox.unlink()
        self.summary = summary
        return summary
