"""The loop's side of logging: :class:`LogHandle` starts the logger process and feeds it.

The loop process creates a :class:`LogHandle`; it creates the two shared-memory rings
(:mod:`hilrt.rt.log.ring`) and starts :func:`hilrt.rt.log.process.logger_main` in a
*spawned* process. Per tick the loop calls :meth:`LogHandle.push_tick` (copy of one
record, bump of the heartbeat, never blocks) and, rarely, :meth:`LogHandle.push_event`
(codes, never text). :meth:`LogHandle.stop` sets the stop flag and waits for the
logger's summary; a handle never stopped is stopped at interpreter exit.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import multiprocessing as mp
import multiprocessing.util  # its atexit hook must be registered before ours
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from hilrt.rt.core import kernel
from hilrt.rt.errors import InputError
from hilrt.rt.formats import logschema as ls
from hilrt.rt.log.config import LogConfig
from hilrt.rt.log.process import logger_main
from hilrt.rt.log.ring import ShmRing
from hilrt.rt.run.children import signals_ignored

FREE_RUN_WAIT_S = 5.0
"""Longest a free run waits for room in the tick ring before it drops a record, s."""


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
        side_channel: bool = False,
    ) -> None:
        """``tick_capacity`` defaults to 5 s of ticks at ``config.period_ns`` (>= 1024).
        ``side_channel``: :attr:`side` is a queue other non-real-time processes (the live
        server) put text events and scope frames on, for the logger to write."""
        config.validate()
        self.config = config
        if tick_capacity is None:
            tick_capacity = max(1024, int(5e9 // config.period_ns))
        self._ticks = ShmRing.create(
            tick_capacity, ls.RECORD_SIZE, n_user=len(config.counter_names), role="ticks"
        )
        try:
            self._events = ShmRing.create(event_capacity, ls.EVENT_SIZE, role="events")
        except BaseException:
            self._ticks.unlink()
            raise
        self._push = self._ticks.push
        self._wait_s = FREE_RUN_WAIT_S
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
        self.side = ctx.Queue() if side_channel else None
        """``("event", utc_ns, level, text, name)`` / ``("scope", utc_ns, frame)``, or None."""
        self._conn, child_conn = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(
            target=logger_main,
            args=(self._ticks.name, self._events.name, config, os.getpid(), child_conn, self.side),
            name="hilrt-logger",
            daemon=False,
        )
        try:
            with signals_ignored():  # a Ctrl-C during its start-up cannot kill it
                self._proc.start()
        except BaseException:
            for ring in (self._ticks, self._events):
                ring.unlink()
            raise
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

    def tick_pusher(self, buf: np.ndarray, *, wait: bool = False) -> Callable[[], object]:
        """The loop's per-tick hand-off of this one record buffer, as a call with no
        arguments: the ring's push in C (rt/core/kernel.c ``hilrt_ring_push``, one call, no
        Python frame) where the compiled kernel is built, else :meth:`push_tick_buffer`;
        ``wait`` (free runs): :meth:`push_tick_buffer_waiting`, always in Python."""
        if wait:
            return functools.partial(self.push_tick_buffer_waiting, buf)
        k = kernel.load()
        if k is None:
            return functools.partial(self.push_tick_buffer, buf)
        return self._ticks.compiled_push(buf, k.ring_push)

    def tick_ring_args(self, buf: np.ndarray) -> int:
        """The tick ring's push arguments for this record buffer, for the fused tick in C
        (rt/core/kernel.c ``hilrt_tick_fused``, ``P_RING``): an address, kept alive with the
        ring. Its pushes and this handle's mix on the ring."""
        return self._ticks.compiled_push_args(buf)

    def push_tick_buffer_waiting(self, buf: np.ndarray) -> bool:
        """:meth:`push_tick_buffer` for free runs: a full ring is waited on (up to
        :data:`FREE_RUN_WAIT_S`) instead of dropping the record, since a simulation has no
        deadline. After one such wait times out (the logger stalled or died) it no longer
        waits, so a dead logger cannot hang the run: drops are counted as in real time."""
        if self._wait_s <= 0.0:
            return self._push(buf)
        if self._ticks.push_waiting(buf, self._wait_s):
            return True
        self._wait_s = 0.0
        return False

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

    def loop_finished(self) -> None:
        """The loop pushed its last record (its stop record): the logger stops watching
        its heartbeat, so the rest of the shutdown (the live view's) is no stall."""
        self._ticks.producer_finished()

    @property
    def loop_stop_requested(self) -> bool:
        """The logger asks the loop to stop safely (disk low, logger failure)."""
        return self._ticks.loop_stop_requested

    @property
    def loop_stop_reason(self) -> int:
        """``ring.LOOP_STOP_DISK_LOW`` or ``ring.LOOP_STOP_LOGGER_FAILED`` (0: none)."""
        return self._ticks.loop_stop_reason

    # --------------------------------------------------------------- control
    @property
    def tick_ring_name(self) -> str:
        """Shared-memory name of the tick ring (for read-only taps: the live view)."""
        return self._ticks.name

    @property
    def event_ring_name(self) -> str:
        return self._events.name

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
            code = self._proc.exitcode
            summary = {
                "finished": False,
                "files": list(self.files),
                "ticks_written": _ticks_on_disk(self.files),
                "ticks_dropped": self._ticks.dropped,
                "events_dropped": self._events.dropped,
                "reason": "logger did not answer in time"
                if code is None
                else f"logger process died (exit code {code})",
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


def _ticks_on_disk(files: list[str]) -> int:
    """Tick records readable from ``files`` (complete chunks of unfinished ones): what a
    dead logger left, counted by the reader (0 for a file it cannot read)."""
    from hilrt.rt.formats.logread import read_log

    n = 0
    for f in files:
        with contextlib.suppress(Exception):
            n += len(read_log(f).ticks)
    return n


_ACTIVE: set[LogHandle] = set()
"""Handles not stopped yet: a strong reference, so a loop that forgets stop() (or
returns without it) still gets its log finished at interpreter exit."""


@atexit.register
def _stop_at_exit() -> None:
    # Registered after multiprocessing's own exit hook (imported above), so it runs
    # before that hook joins the (non-daemon) logger process.
    for handle in list(_ACTIVE):
        handle.stop(timeout=30.0)
