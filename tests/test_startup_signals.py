"""Signals during `hilrt run`'s start-up, sent to a real process at several points.

The points are observed, not timed: the moment /proc shows the start-up handlers in place
(imports still running), 0.5 s later (the config and the controller loading), and the
moment the run has a child process (the logger and live view starting). A datagram socket
plays systemd's NOTIFY_SOCKET: READY=1 marks the loop running, so the test knows whether a
signal reached the start-up or the loop.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from loop_support import REPO, hilrt_run_argv, read_mcap, write_config
from mcap.reader import make_reader

from hilrt.rt.formats import logschema as ls
from hilrt.rt.shmnames import SHM_DIR, owner_pid

pytestmark = pytest.mark.realtime

POINTS = ("handlers", "handlers+0.5s", "child")
START_TIMEOUT_S = 90.0


def _status_mask(pid: int, field: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1], 16)
    raise AssertionError(f"no {field} in /proc/{pid}/status")


def _children(pid: int) -> set[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return set()
    return {int(x) for x in text.split()}


def _bit(sig: int) -> int:
    return 1 << (sig - 1)


class _Run:
    """A real `hilrt run` (free-running until stopped) under a fake NOTIFY_SOCKET."""

    def __init__(self, tmp_path: Path, start: str):
        cfg = write_config(
            tmp_path,
            {
                "loop": {"duration_s": 600, "free_run": True},
                "supervisor": {"start": start, "ramp_s": 0.01},
            },
        )
        self.log = tmp_path / "run.mcap"
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(tmp_path / "notify.sock"))
        env = dict(
            os.environ, OPENBLAS_NUM_THREADS="1", NOTIFY_SOCKET=str(tmp_path / "notify.sock")
        )
        env.pop("WATCHDOG_USEC", None)
        self.proc = subprocess.Popen(
            hilrt_run_argv(str(cfg), "--log", str(self.log), "--quiet"),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        self.pids = {self.proc.pid}
        self.ready = False
        self.ticking = False
        """READY=1, then a STATUS= with ticks done: the loop runs past its first ticks."""

    def _poll_notify(self) -> None:
        self.sock.setblocking(False)
        while True:
            try:
                msg = self.sock.recv(4096).decode()
            except BlockingIOError:
                return
            lines = msg.split("\n")
            self.ready = self.ready or "READY=1" in lines
            for x in lines:  # the logger's STATUS=: ticks/s over its last interval
                m = re.match(r"STATUS=(\d+) ticks/s", x)
                self.ticking = self.ticking or (self.ready and m is not None and int(m[1]) > 0)

    def wait_for(self, point: str) -> None:
        """Until ``point`` of the start-up is reached (the process must still run)."""
        deadline = time.monotonic() + START_TIMEOUT_S
        pid = self.proc.pid
        while True:
            assert self.proc.poll() is None, self.proc.communicate()
            assert time.monotonic() < deadline, f"start-up point {point} not reached"
            try:
                caught = _status_mask(pid, "SigCgt") & _bit(signal.SIGTERM)
                blocked = _status_mask(pid, "SigBlk") & _bit(signal.SIGUSR1)
            except OSError:
                caught = blocked = 0
            if point == "child":
                kids = _children(pid)
                self.pids |= kids
                if kids:
                    return
            elif caught and blocked:
                if point == "handlers+0.5s":
                    time.sleep(0.5)
                return
            time.sleep(0.002)

    def wait_ticking(self) -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not self.ticking:
            assert self.proc.poll() is None, self.proc.communicate()
            assert time.monotonic() < deadline, "the loop never reported ticking"
            self._poll_notify()
            self.pids |= _children(self.proc.pid)
            time.sleep(0.01)

    def finish(self) -> tuple[int, str, str]:
        out, err = self.proc.communicate(timeout=START_TIMEOUT_S)
        self._poll_notify()
        self.sock.close()
        return self.proc.returncode, out, err

    def leftover_segments(self) -> list[str]:
        return sorted(p.name for p in SHM_DIR.iterdir() if owner_pid(p.name) in self.pids)


def _logged_ticks(path: Path) -> int:
    with open(path, "rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages(topics=[ls.TICK_TOPIC]))


@pytest.mark.parametrize("point", POINTS)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["TERM", "INT"])
def test_a_stop_signal_during_start_up_ends_the_run_with_nothing_activated(tmp_path, sig, point):
    run = _Run(tmp_path, start="armed")
    try:
        run.wait_for(point)
        run._poll_notify()
        was_ready = run.ready
        os.kill(run.proc.pid, sig)
        rc, out, err = run.finish()
    finally:
        if run.proc.poll() is None:
            run.proc.kill()
            run.proc.communicate(timeout=30)
    assert rc == 0, err
    assert "Traceback" not in err, err
    assert run.leftover_segments() == []
    if point != "handlers+0.5s":  # the other two points are start-up by construction
        assert not was_ready
    if not was_ready:
        assert f"stopped by {signal.Signals(sig).name} during start-up: nothing activated" in err
        assert not run.ready  # the loop never ran
        assert "supervisor ticks" not in out
        if run.log.exists():  # the logger had started: its file is finished, no tick in it
            assert _logged_ticks(run.log) == 0


@pytest.mark.parametrize("point", POINTS)
@pytest.mark.parametrize(
    "sig", [signal.SIGUSR1, signal.SIGUSR2, signal.SIGHUP], ids=["USR1", "USR2", "HUP"]
)
def test_a_held_signal_during_start_up_is_acted_on_once_the_loop_runs(tmp_path, sig, point):
    """USR1 arms a run that starts disarmed, USR2 disarms one that starts armed, HUP
    reloads the controller: each sent during start-up, each done once the loop runs."""
    run = _Run(tmp_path, start="disarmed" if sig == signal.SIGUSR1 else "armed")
    try:
        run.wait_for(point)
        run._poll_notify()
        was_ready = run.ready
        os.kill(run.proc.pid, sig)
        run.wait_ticking()
        os.kill(run.proc.pid, signal.SIGTERM)
        rc, out, err = run.finish()
    finally:
        if run.proc.poll() is None:
            run.proc.kill()
            run.proc.communicate(timeout=30)
    assert rc == 0, err  # not killed by the signal's default action (138, 140, 129)
    assert "Traceback" not in err, err
    assert run.leftover_segments() == []
    if point != "handlers+0.5s":
        assert not was_ready
    line = next(x for x in out.splitlines() if x.startswith("supervisor ticks:"))
    if sig == signal.SIGUSR1:
        assert "ARMING" in line, line  # armed by the held signal
    elif sig == signal.SIGUSR2:
        assert line.endswith("final state DISARMED"), line  # disarmed after the soft start
    else:  # the reload is an event of the log
        messages = [e["message"] for e in read_mcap(run.log)["events"]]
        assert [m for m in messages if "reloaded (SIGHUP)" in m], messages


SPY_ON_HOLD = """import sys
from hilrt.rt.run import startup_signals

hold = startup_signals.hold


def spy():
    took = hold()
    print("held with", sorted(m for m in ("argparse", "numpy", "hilrt.tools.cli.main")
                              if m in sys.modules), took, flush=True)
    return took


startup_signals.hold = spy
sys.argv = ["hilrt", "run", "--help"]
from hilrt.tools.cli.entry import main

sys.exit(main())
"""


def test_the_console_script_holds_signals_before_importing_the_command_line():
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["hilrt"] == "hilrt.tools.cli.entry:main"
    out = subprocess.run(
        [sys.executable, "-c", SPY_ON_HOLD], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0] == "held with [] True", lines[:2]  # before argparse, numpy, the parser
    assert "usage: hilrt run" in out.stdout  # then the command line ran as usual
