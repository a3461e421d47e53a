"""Addressing the right run, against real ``hilrt run`` processes sharing one runtime folder
(a private $XDG_RUNTIME_DIR, as a login session has): a second run on a taken port exits 2
before anything starts; with ``--live auto`` both run and ``hilrt ctl list`` shows both;
``hilrt ctl`` without a URL refuses to guess between two, and against one it finds the
run and its token by itself. The logs are read back with hilrt's reader."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from loop_support import hilrt_run_argv
from test_live_run import PORT_LINE, _config

from hilrt.rt.formats.logread import read_log
from hilrt.rt.live.runtime import running

pytestmark = pytest.mark.realtime


def _env(xdg):
    return dict(os.environ, XDG_RUNTIME_DIR=str(xdg), OPENBLAS_NUM_THREADS="1")


def _start(folder, xdg, live, changes=None):
    """A run in ``folder`` (until SIGINT unless ``changes`` set a duration); (process, log,
    port) once its live view is up."""
    folder.mkdir()
    log = folder / "run.mcap"
    err = folder / "stderr.txt"
    with open(err, "w") as f:
        proc = subprocess.Popen(
            hilrt_run_argv(
                str(_config(folder, changes)), "--log", str(log), "--quiet", "--live", live
            ),
            stdout=subprocess.DEVNULL,
            stderr=f,
            env=_env(xdg),
        )
    deadline = time.monotonic() + 60
    while not (m := PORT_LINE.search(err.read_text())):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(err.read_text())
        time.sleep(0.05)
    return proc, log, int(m.group(1))


def _stop(proc):
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=120)
    return proc.returncode


def _ctl(xdg, *args):
    return subprocess.run(
        [sys.executable, "-m", "hilrt.tools.cli.main", "ctl", *args],
        capture_output=True,
        text=True,
        timeout=60,
        env=_env(xdg),
    )


def test_one_run_per_port_and_ctl_addresses_the_right_one(tmp_path):
    xdg = tmp_path / "xdg"
    xdg.mkdir(mode=0o700)
    folder = xdg / "hilrt"
    first, first_log, port = _start(tmp_path / "first", xdg, "auto")
    procs = [first]
    try:
        # a second run asking for the first one's port: exit 2, one line, nothing started
        taken = tmp_path / "taken"
        taken.mkdir()
        r = subprocess.run(
            hilrt_run_argv(
                str(_config(taken)), "--log", str(taken / "run.mcap"), "--quiet",
                "--live", f"127.0.0.1:{port}",
            ),
            capture_output=True, text=True, timeout=120, env=_env(xdg),
        )  # fmt: skip
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and f"127.0.0.1:{port} is not free" in lines[0], lines
        assert "live.port" in lines[0] and "hilrt ctl list" in lines[0]
        assert not (taken / "run.mcap").exists()
        assert [e.pid for e in running(folder)] == [first.pid]

        # one run: ctl finds it and its token with no URL and no token given
        r = _ctl(xdg, "set", "output_scale", "0.5")
        assert r.returncode == 0 and r.stdout.strip() == "output_scale = 0.5", r.stderr
        r = _ctl(xdg, "status")
        assert r.returncode == 0, r.stderr
        status = dict(ln.split(None, 1) for ln in r.stdout.splitlines())
        assert status["pid"] == str(first.pid) and status["log"] == str(first_log)
        assert status["url"] == f"ws://127.0.0.1:{port}" and status["state"] == "DISARMED"

        # a second run on a free port of its own: both registered, both listed
        second, second_log, port2 = _start(tmp_path / "second", xdg, "auto")
        procs.append(second)
        assert port2 != port
        r = _ctl(xdg, "list")
        assert r.returncode == 0, r.stderr
        rows = sorted(r.stdout.splitlines())
        want = sorted(
            f"pid {p.pid}  ws://127.0.0.1:{n}  config {cfg}  log {lg}"
            for p, n, cfg, lg in (
                (first, port, tmp_path / "first" / "run.yaml", first_log),
                (second, port2, tmp_path / "second" / "run.yaml", second_log),
            )
        )
        assert rows == want, r.stdout

        # two runs and no URL: ctl refuses to guess, and commands neither
        r = _ctl(xdg, "disarm")
        assert r.returncode == 2 and r.stdout == "", r
        assert "2 runs are live" in r.stderr and "--url" in r.stderr
        for p, n in ((first, port), (second, port2)):
            assert f"pid {p.pid} ws://127.0.0.1:{n}" in r.stderr
        # named by URL: ctl presents that run's token
        r = _ctl(xdg, "--url", f"ws://127.0.0.1:{port2}", "set", "output_scale", "0.25")
        assert r.returncode == 0 and r.stdout.strip() == "output_scale = 0.25", r.stderr
    finally:
        rcs = [_stop(p) for p in procs]
    assert rcs == [0, 0]
    assert running(folder) == []  # each run removed its registration
    assert sorted(os.listdir(folder)) == []

    for log, value in ((first_log, 0.5), (second_log, 0.25)):
        texts = [e["message"] for e in read_log(log).events if e.get("event") == "live"]
        applied = [t for t in texts if f"set output_scale = {value} (applied)" in t]
        assert len(applied) == 1 and "origin none, token)" in applied[0], texts
        assert not any("refused" in t for t in texts), texts
