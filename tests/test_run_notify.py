"""`hilrt run` under systemd's notify protocol: this test plays systemd's side.

A real AF_UNIX datagram socket as NOTIFY_SOCKET, WATCHDOG_USEC set, the real `hilrt run`
process (real time, simulated plant): READY=1 once the loop ticks, WATCHDOG=1 pings from the
logger process while the loop's heartbeat advances, STATUS= with live figures, STOPPING=1.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.realtime

BENCH = Path(__file__).resolve().parent.parent / "config" / "bench.yaml"


def _start_under_notify(tmp_path, watchdog_usec: int, duration_s: float, timeout_s: float):
    """A datagram socket playing systemd's NOTIFY_SOCKET, and `hilrt run` started under it."""
    sock_path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(sock_path))
    sock.settimeout(timeout_s)
    env = dict(os.environ, NOTIFY_SOCKET=str(sock_path), WATCHDOG_USEC=str(watchdog_usec))
    env.pop("WATCHDOG_PID", None)
    argv = [
        sys.executable,
        "-m",
        "hilrt.tools.cli.main",
        "run",
        str(BENCH),
        "--duration",
        str(duration_s),
        "--log",
        str(tmp_path / "run.mcap"),
        "--quiet",
    ]
    proc = subprocess.Popen(
        argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    return sock, proc


def test_run_sends_ready_watchdog_status_stopping(tmp_path):
    sock, proc = _start_under_notify(tmp_path, watchdog_usec=400_000, duration_s=4, timeout_s=0.2)
    messages: list[tuple[float, str]] = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            data = sock.recv(4096).decode()
            messages.append((time.monotonic(), data))
        except TimeoutError:
            if proc.poll() is not None:
                break
    _, err = proc.communicate(timeout=30)
    sock.close()
    assert proc.returncode == 0, err
    kinds = [m.split("=", 1)[0] for _, d in messages for m in d.splitlines()]
    assert "READY" in kinds
    assert "STOPPING" in kinds
    assert kinds.index("READY") < kinds.index("STOPPING")
    pings = [t for t, d in messages if "WATCHDOG=1" in d]
    assert len(pings) >= 4, messages  # half of 0.4 s over a ~4 s run
    status = [d for _, d in messages if d.startswith("STATUS=") and "ticks/s" in d]
    assert status, messages


def test_a_stalled_loop_stops_the_watchdog_pings(tmp_path):
    """SIGSTOP the loop process (its logger child keeps running): the pings stop while the
    heartbeat stands still, and resume after SIGCONT."""
    import signal

    sock, proc = _start_under_notify(tmp_path, watchdog_usec=200_000, duration_s=6, timeout_s=0.05)
    pings: list[float] = []
    ready_at = stop_at = cont_at = None
    deadline = time.monotonic() + 90
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            now = time.monotonic()
            if ready_at is not None and stop_at is None and now > ready_at + 1.0:
                os.kill(proc.pid, signal.SIGSTOP)
                stop_at = time.monotonic()
            if stop_at is not None and cont_at is None and now > stop_at + 2.0:
                os.kill(proc.pid, signal.SIGCONT)
                cont_at = time.monotonic()
            try:
                data = sock.recv(4096).decode()
            except TimeoutError:
                continue
            t = time.monotonic()
            if "READY=1" in data and ready_at is None:
                ready_at = t
            if "WATCHDOG=1" in data:
                pings.append(t)
    finally:
        if proc.poll() is None and cont_at is None:
            os.kill(proc.pid, signal.SIGCONT)
    _, err = proc.communicate(timeout=60)
    sock.close()
    assert proc.returncode == 0, err
    assert ready_at is not None and stop_at is not None and cont_at is not None
    before = [t for t in pings if ready_at < t < stop_at]
    # the logger pings only when the heartbeat advanced since its last ping, so at most one
    # ping (for the last advance it saw, however late it looked) follows the stall's start;
    # a watchdog that ignored the heartbeat would ping every 0.1 s through the 2 s stall
    stalled = [t for t in pings if stop_at < t < cont_at]
    after = [t for t in pings if t > cont_at + 0.3]
    assert len(before) >= 3, pings
    assert len(stalled) <= 1, (stalled, stop_at, cont_at)
    assert len(after) >= 3, pings
