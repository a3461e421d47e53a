"""The loop's helper processes (logger, live server) off the loop's CPUs and at lower
priority: hilrt.rt.core.realtime.place_helpers on a real child process, and a real run whose
logger is read back from /proc while the loop ticks."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from loop_support import write_config

from hilrt.rt.core.realtime import LIVE_NICE_OFFSET, place_helpers

ALLOWED = sorted(os.sched_getaffinity(0))
two_cpus = pytest.mark.skipif(len(ALLOWED) < 2, reason="needs two CPUs in this process's set")
SCHED_BATCH = 3
"""The policy number /proc/PID/stat reports for SCHED_BATCH (linux/sched.h)."""


def _proc(pid: int) -> list[dict]:
    """Per thread of ``pid``: CPUs allowed, nice and policy, as /proc reports them."""
    out = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{tid}/stat") as f:
            rest = f.read().rsplit(")", 1)[1].split()  # fields 3.. (comm may hold spaces)
        with open(f"/proc/{pid}/task/{tid}/status") as f:
            status = dict(line.split(":", 1) for line in f if ":" in line)
        cpus = set()
        for part in status["Cpus_allowed_list"].strip().split(","):
            lo, _, hi = part.partition("-")
            cpus.update(range(int(lo), int(hi or lo) + 1))
        out.append({"cpus": cpus, "nice": int(rest[19 - 3]), "policy": int(rest[41 - 3])})
    return out


@pytest.fixture
def child():
    """A child process with a second thread (placement must reach every thread)."""
    code = "import threading, time; threading.Thread(target=time.sleep, args=(60,)).start(); "
    code += "print('up', flush=True); time.sleep(60)"
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "up"
    yield p
    p.kill()
    p.wait()


@two_cpus
def test_every_thread_moves_off_the_loop_cpu_to_batch_at_the_niceness(child):
    loop_cpu = ALLOWED[-1]
    placed = place_helpers({"logger": child.pid}, loop_cpus=[loop_cpu], cpus="auto", nice=7)
    threads = _proc(child.pid)
    assert len(threads) == 2
    for t in threads:
        assert t["cpus"] == set(ALLOWED) - {loop_cpu}
        assert t["nice"] == 7 and t["policy"] == SCHED_BATCH
    assert placed.cpus == tuple(sorted(set(ALLOWED) - {loop_cpu})) and not placed.warnings
    assert f"CPUs {sorted(set(ALLOWED) - {loop_cpu})}" in placed.line()


def test_unpinned_loop_leaves_the_cpus_and_null_leaves_everything(child):
    before = _proc(child.pid)
    placed = place_helpers({"live": child.pid}, loop_cpus=None, cpus="auto", nice=None)
    assert _proc(child.pid) == before and placed.cpus is None
    assert "as spawned" in placed.line()
    place_helpers({"logger": child.pid}, loop_cpus=None, cpus="auto", nice=3)
    assert all(t["cpus"] == before[0]["cpus"] and t["nice"] == 3 for t in _proc(child.pid))


def test_the_live_process_stays_below_the_logger(child):
    """The live helper runs nicer than the logger by the offset (the /proc nice, read back),
    not at the logger's absolute nice."""
    place_helpers({"live": child.pid}, loop_cpus=None, cpus="auto", nice=5)
    assert all(t["nice"] == 5 + LIVE_NICE_OFFSET for t in _proc(child.pid))
    assert all(t["policy"] == SCHED_BATCH for t in _proc(child.pid))


def test_a_process_gone_is_skipped_without_error():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    placed = place_helpers({"logger": p.pid}, loop_cpus=[0], cpus="auto", nice=5)
    assert placed.cpus is None and not placed.warnings


@two_cpus
def test_a_pinned_run_places_its_logger_before_the_first_tick(tmp_path):
    from hilrt.rt.core.loop import Loop, prepare
    from hilrt.rt.run.session import load_config, open_log

    loop_cpu = ALLOWED[0]
    path = write_config(
        tmp_path,
        {
            "loop": {"duration_s": 1.2},  # status calls every 0.5 s
            "realtime": {"cpus": [loop_cpu], "priority": None, "helper_nice": 6},
            "log": {"path": str(tmp_path / "run.mcap")},
        },
    )
    cfg = load_config(path)
    parts = prepare(cfg)
    log = open_log(cfg, parts)
    seen = []
    try:
        loop = Loop(parts, log, status=lambda lp: seen.append(_proc(log.pid)))
        loop.run(cfg.duration_s)
    finally:
        log.stop()
        parts.driver.close()
    assert seen, "no status call while ticking"
    for t in seen[0]:
        assert loop_cpu not in t["cpus"] and t["cpus"] == set(ALLOWED) - {loop_cpu}
        assert t["nice"] == 6 and t["policy"] == SCHED_BATCH
    assert loop.helper_placement.pids == {"logger": log.pid}
