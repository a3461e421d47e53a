"""The loop's helper processes (logger, live server) off the loop's CPUs and at lower
priority: hilrt.rt.core.realtime.place_helpers on a real child process, and real runs whose
loop and helpers are read back from /proc while the loop ticks: pinned by the run config,
the loop's own choice when the config names no CPU, unpinned with ``cpus: []``."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest
from loop_support import start_logging_run, write_config

from hilrt.rt.core.realtime import (
    CAP_SYS_NICE,
    LIVE_NICE_OFFSET,
    has_capability,
    isolated_cpus,
    place_helpers,
)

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


@pytest.fixture
def own_affinity():
    """An in-process run pins this process: its CPUs back afterwards (later runs spawned
    from here inherit them)."""
    yield
    os.sched_setaffinity(0, ALLOWED)


@two_cpus
def test_a_pinned_run_places_its_logger_before_the_first_tick(tmp_path, own_affinity):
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


def _children(pid: int) -> list[int]:
    """The child processes of ``pid``."""
    kids = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{tid}/children") as f:
            kids += [int(c) for c in f.read().split()]
    return kids


def _run_and_read_placement(tmp_path, realtime: dict) -> tuple[dict, list[dict], str]:
    """A real `hilrt run` (real time, logging, live view) with ``realtime`` merged into the
    bench demo's; while it ticks, the loop thread's CPUs and policy and every thread of its
    logger and live server (its children but multiprocessing's idle resource tracker, which
    the loop leaves where it is), from /proc; then its stderr."""
    proc, _cfg, _log = start_logging_run(tmp_path, {"realtime": realtime})
    try:
        loop = {
            "cpus": os.sched_getaffinity(proc.pid),
            "policy": os.sched_getscheduler(proc.pid),
        }
        helpers = [_proc(kid) for kid in _children(proc.pid) if not _is_tracker(kid)]
    finally:
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert len(helpers) == 2, err
    return loop, [t for threads in helpers for t in threads], err


def _is_tracker(pid: int) -> bool:
    with open(f"/proc/{pid}/cmdline", "rb") as f:
        return b"resource_tracker" in f.read()


@two_cpus
@pytest.mark.skipif(not has_capability(CAP_SYS_NICE), reason="needs CAP_SYS_NICE (SCHED_FIFO)")
def test_a_run_without_cpus_chooses_the_loop_cpu_and_moves_the_helpers_off_it(tmp_path):
    loop, helpers, err = _run_and_read_placement(tmp_path, {"priority": 10})
    if loop["policy"] != os.SCHED_FIFO:
        pytest.skip(f"SCHED_FIFO refused here (a cgroup without real-time budget): {err}")
    isolated = isolated_cpus()
    want, why = (max(isolated), "isolated CPU") if isolated else (ALLOWED[-1], "last CPU")
    if loop["cpus"] != {want} and isolated:
        want, why = ALLOWED[-1], "last CPU; the isolated ones are not allowed"
    assert loop["cpus"] == {want}, err
    assert f"loop on CPU {want} (chosen: {why}; set realtime.cpus to choose)" in err
    for t in helpers:
        assert want not in t["cpus"] and t["cpus"], t
        assert t["policy"] == SCHED_BATCH, t


@two_cpus
@pytest.mark.parametrize(
    ("realtime", "line"),
    [
        ({"cpus": [], "priority": 10}, "loop not pinned (CPUs"),
        ({"priority": None}, "no SCHED_FIFO"),
    ],
    ids=["cpus-empty", "no-fifo"],
)
def test_an_empty_cpu_list_or_normal_scheduling_leaves_the_loop_unpinned(tmp_path, realtime, line):
    loop, helpers, err = _run_and_read_placement(tmp_path, realtime)
    assert loop["cpus"] == set(ALLOWED)
    assert line in err and "loop on CPU" not in err
    assert helpers and all(t["cpus"] == set(ALLOWED) for t in helpers)
