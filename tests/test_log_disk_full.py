"""A full log filesystem, on a real 5 MB tmpfs: `hilrt run` as a real process, its log
read back with mcap's own reader. ENOSPC is a logged, counted safety stop with the file
finished; a ``min_free_mb`` above the free space is refused at start."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from loop_support import event_names, read_mcap, run_hilrt, write_config
from mcap.reader import make_reader

SIZE_MB = 5


@pytest.fixture
def small_fs(tmp_path) -> Path:
    """A fresh 5 MB tmpfs, unmounted after the test (skipped where mounting is refused)."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={SIZE_MB}m", "tmpfs", str(mnt)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip() or done.returncode}")
    yield mnt
    subprocess.run(["umount", str(mnt)], capture_output=True, timeout=30, check=True)


def test_enospc_stops_the_loop_at_zero_amps_and_finishes_the_file(tmp_path, small_fs):
    cfg = write_config(tmp_path, {"log": {"min_free_mb": 0}})
    out = small_fs / "run.mcap"
    done = run_hilrt(
        str(cfg), "--free-run", "--no-live", "--duration", "60", "--log", str(out), "--quiet"
    )
    assert done.returncode == 3, done.stdout + done.stderr  # a safety stop
    assert "Traceback" not in done.stderr, done.stderr
    assert "stopped: logger asked to stop" in done.stdout, done.stdout
    assert "final state FAULT (latched: disk_low)" in done.stdout, done.stdout
    assert "finished: True" in done.stdout, done.stdout
    assert "NOT logged after the disk was full" in done.stdout, done.stdout

    log = read_mcap(out)  # mcap's reader, to the file's end
    summary = log["summary"]
    assert summary is not None and summary.statistics is not None
    n = len(log["tick_log_time_ns"])
    assert n > 1000 and summary.statistics.channel_message_counts
    ticks = log["ticks"]["tick"]
    assert list(ticks) == list(range(int(ticks[0]), int(ticks[0]) + n))  # nothing lost inside
    full = [e for e in log["events"] if e["event"] == "disk_low"]
    assert len(full) == 1 and "disk full" in full[0]["message"], event_names(log["events"])
    with open(out, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["hilrt.file_summary"]["reason"] == "disk full"
    assert int(meta["hilrt.file_summary"]["ticks"]) == n
    st = out.stat()
    assert st.st_blocks * 512 <= st.st_size + 64 * 1024  # the reserved room was released


def test_min_free_above_the_free_space_is_refused_at_start(tmp_path, small_fs):
    cfg = write_config(tmp_path, {"log": {"min_free_mb": 200}})
    done = run_hilrt(str(cfg), "--free-run", "--no-live", "--duration", "5", "--log",
                     str(small_fs / "run.mcap"))  # fmt: skip
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert f"{cfg}: log.min_free_mb: 200 MB must be free" in lines[0], lines[0]
    assert "MB free" in lines[0].split("must be free", 1)[1], lines[0]
    assert "stopped:" not in done.stdout  # the loop never ran
    assert list(small_fs.iterdir()) == []  # no log file
