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

BENCH = Path(__file__).resolve().parent.parent / "config" / "bench.yaml"


def test_run_sends_ready_watchdog_status_stopping(tmp_path):
    sock_path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(sock_path))
    sock.settimeout(0.2)
    env = dict(os.environ, NOTIFY_SOCKET=str(sock_path), WATCHDOG_USEC="400000")
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hilrt.tools.cli",
            "run",
            str(BENCH),
            "--duration",
            "4",
            "--log",
            str(tmp_path / "run.mcap"),
            "--quiet",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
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
