"""What a killed logger or a killed process group leaves: the
summary counts the ticks on disk and says the logger died; the ring's max fill is the
backlog, not the read size; shared memory is named by owner and removed once it is dead."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from loop_support import popen_hilrt, run_hilrt, write_config

from hilrt.rt.formats.logread import read_log
from hilrt.rt.log.ring import ShmRing
from hilrt.rt.run.session import summary_lines
from hilrt.rt.shmnames import SHM_DIR, owner_pid, remove_stale, segment_name


def _children(pid: int) -> list[int]:
    text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    return [int(p) for p in text.split()]


def _logger_pid(pid: int) -> int:
    for c in _children(pid):
        cmd = Path(f"/proc/{c}/cmdline").read_bytes()
        if b"spawn_main" in cmd and b"resource_tracker" not in cmd:
            return c
    raise AssertionError("no logger process")


def _start(tmp_path: Path, new_session: bool = False):
    cfg = write_config(tmp_path, {"loop": {"duration_s": None}})
    log = tmp_path / "run.mcap"
    proc = popen_hilrt(str(cfg), "--log", str(log), "--quiet", new_session=new_session)
    deadline = time.monotonic() + 30
    while not (log.exists() and log.stat().st_size > 200_000):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    return proc, log


def test_killed_logger_summary_counts_the_ticks_on_disk(tmp_path):
    proc, log = _start(tmp_path)
    try:
        os.kill(_logger_pid(proc.pid), signal.SIGKILL)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 3, err
    on_disk = len(read_log(log).ticks)
    assert on_disk > 0
    assert f"{on_disk} ticks written" in out, out
    assert "logger process died (exit code -9)" in err and "NOT finished" in out


def test_summary_shows_ticks_not_logged_after_disk_low():
    cfg = SimpleNamespace(rate_hz=5000.0, free_run=True)
    ones = np.ones(10, dtype=np.int64)
    result = SimpleNamespace(
        ticks=10,
        wall_s=1.0,
        saturations=[0] * 6,
        state_ticks={},
        sensor_fault_ticks=0,
        driver_fault_ticks=0,
        output_fault_ticks=0,
        latency_ns=ones,
        compute_ns=ones,
        stop_name="duration reached",
        worst_latency_ns=0,
        fault_cause=None,
        log={
            "files": ["a.mcap"],
            "ticks_written": 4,
            "discarded_disk_full": 142_000,
            "finished": True,
        },
    )
    text = "\n".join(summary_lines(cfg, result))
    assert "142000 ticks NOT logged" in text


def test_ring_max_fill_is_the_backlog_not_the_read_size():
    ring = ShmRing.create(capacity=100, record_size=8)
    try:
        rec = np.zeros(8, dtype=np.uint8)
        for _ in range(60):
            ring.push(rec)
        out = np.zeros((10, 8), dtype=np.uint8)
        assert ring.read_into(out) == 10
        assert ring.max_fill == 60
        assert owner_pid(ring.name) == os.getpid()
    finally:
        ring.unlink()


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_remove_stale_removes_only_dead_owners(tmp_path):
    dead = tmp_path / f"hilrt-{_dead_pid()}-ticks-00ff00ff"
    mine = tmp_path / segment_name("ticks")
    other = tmp_path / "not-hilrt-1-x-00"
    for p in (dead, mine, other):
        p.write_bytes(b"x" * 100)
    names, freed = remove_stale(tmp_path)
    assert names == [dead.name] and freed == 100
    assert not dead.exists() and mine.exists() and other.exists()


def test_sigkilled_process_group_leaves_nothing_after_the_next_run(tmp_path):
    proc, _ = _start(tmp_path, new_session=True)
    pids = {proc.pid, *_children(proc.pid)}
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    time.sleep(0.2)
    left = [p for p in SHM_DIR.iterdir() if owner_pid(p.name) in pids]
    assert left, "the crash left no segment: nothing to test"
    after = tmp_path / "after"
    after.mkdir()
    done = run_hilrt(
        str(write_config(after)),
        "--duration",
        "0.05",
        "--free-run",
        "--log",
        str(after / "a.mcap"),
        "--quiet",
    )
    assert done.returncode == 0, done.stderr
    assert "stale shared-memory" in done.stderr
    assert [p for p in left if p.exists()] == []
