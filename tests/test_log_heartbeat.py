"""The logger's loop-heartbeat watch: a real logger process, a producer in this process,
the file read back with the mcap library. A loop that stops pushing is reported once; a
loop waiting for a starved logger (a free run's full ring) and a loop that has pushed its
last record are not stalls."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import numpy as np
from mcap.reader import make_reader

from hilrt.rt.formats import logschema as ls
from hilrt.rt.log.config import LogConfig
from hilrt.rt.log.handle import LogHandle

PERIOD_NS = 200_000
TIMEOUT_S = 0.3  # the logger's heartbeat timeout in these tests
QUIET_S = 4 * TIMEOUT_S  # a pause well past it


def _handle(tmp_path, capacity: int = 1024) -> LogHandle:
    cfg = LogConfig(
        output=str(tmp_path / "hb.mcap"),
        period_ns=PERIOD_NS,
        run_config_yaml="period_s: 0.0002\n",
        flush_interval_s=0.05,
        stats_interval_s=0.5,
        heartbeat_timeout_s=TIMEOUT_S,
    )
    return LogHandle(cfg, tick_capacity=capacity)


def _push(h: LogHandle, k0: int, n: int, *, wait: bool = False) -> None:
    rec = h.tick_record
    push = h.tick_pusher(rec.buf, wait=wait)
    for k in range(k0, k0 + n):
        rec.tick[0], rec.t_ns[0] = k, 1_000_000_000 + k * PERIOD_NS
        push()


def _events(path) -> list[dict]:
    with open(path, "rb") as f:
        return [
            json.loads(m.data)
            for _s, _c, m in make_reader(f).iter_messages(topics=[ls.EVENTS_TOPIC])
        ]


def _stalls(events) -> list[dict]:
    return [e for e in events if "stalled" in e.get("message", "")]


def _ticks(path) -> np.ndarray:
    with open(path, "rb") as f:
        return np.array(
            [
                int(np.frombuffer(m.data[4:12], "<u8")[0])  # CDR header, then uint64 tick
                for _s, _c, m in make_reader(f).iter_messages(topics=[ls.TICK_TOPIC])
            ]
        )


def test_a_loop_that_stops_pushing_is_reported_once(tmp_path):
    h = _handle(tmp_path)
    _push(h, 0, 500)
    time.sleep(QUIET_S)  # the loop hangs: no push, no beat
    _push(h, 500, 500)
    h.loop_finished()
    summary = h.stop(timeout=60)
    assert summary["finished"]
    assert len(_stalls(_events(tmp_path / "hb.mcap"))) == 1


def test_a_free_run_waiting_on_a_stopped_logger_is_no_stall(tmp_path):
    """The logger is SIGSTOPped while a free run fills its small ring: the loop waits for
    room (beating), the logger resumes and drains: every tick logged, no stall reported."""
    h = _handle(tmp_path, capacity=64)
    _push(h, 0, 10, wait=True)
    os.kill(h.pid, signal.SIGSTOP)
    resume = threading.Timer(QUIET_S, os.kill, (h.pid, signal.SIGCONT))
    resume.start()
    try:
        t0 = time.monotonic()
        _push(h, 10, 300, wait=True)  # fills the ring, then waits for the stopped logger
        waited_s = time.monotonic() - t0
    finally:
        resume.join()
        os.kill(h.pid, signal.SIGCONT)
    h.loop_finished()
    summary = h.stop(timeout=60)
    assert summary["finished"] and waited_s >= QUIET_S * 0.9  # it did wait on the logger
    assert _stalls(_events(tmp_path / "hb.mcap")) == []
    assert list(_ticks(tmp_path / "hb.mcap")) == list(range(310))


def test_the_shutdown_after_the_last_record_is_no_stall(tmp_path):
    """After the loop's last record the session stops the live view first, which may take
    a while: with the loop marked finished that pause is not a loop stall."""
    h = _handle(tmp_path)
    _push(h, 0, 500)
    h.loop_finished()
    time.sleep(QUIET_S)
    summary = h.stop(timeout=60)
    assert summary["finished"]
    assert _stalls(_events(tmp_path / "hb.mcap")) == []
    assert list(_ticks(tmp_path / "hb.mcap")) == list(range(500))
