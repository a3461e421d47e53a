"""The logger's messages on the ticks' clock: `hilrt run` as a real process, its log read
back with mcap's own reader."""

from __future__ import annotations

import json
import os
import signal
import time

from loop_support import popen_hilrt, wait_for_file, write_config
from mcap.reader import make_reader

from hilrt.rt.formats import logschema as ls


def test_stats_lie_within_the_ticks_time_span_when_start_up_is_slow(tmp_path):
    """The loop held (SIGSTOP) between the logger's start and its first tick, longer than
    two stats intervals: no stats message is stamped outside the ticks' span."""
    out = tmp_path / "run.mcap"
    proc = popen_hilrt(str(write_config(tmp_path)), "--free-run", "--no-live", "--duration",
                       "3", "--log", str(out), "--quiet")  # fmt: skip
    try:
        wait_for_file(out, 60.0)
        os.kill(proc.pid, signal.SIGSTOP)
        time.sleep(2.5)
    finally:
        os.kill(proc.pid, signal.SIGCONT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    ticks, stats = [], []
    with open(out, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.topic == ls.TICK_TOPIC:
                ticks.append(message.log_time)
            elif channel.topic == ls.STATS_TOPIC:
                stats.append((message.log_time, json.loads(message.data)))
    assert len(ticks) == 15001 and len(stats) >= 1
    lo, hi = min(ticks), max(ticks)
    outside = [(t, s["cycles_total"]) for t, s in stats if not lo <= t <= hi]
    assert outside == [], (lo, hi, outside)
