"""hilrt.rt.core.sdnotify: the test plays systemd — a real AF_UNIX datagram socket as
NOTIFY_SOCKET, WATCHDOG_USEC/WATCHDOG_PID, and a real child process (the "logger")
that pets the watchdog while the heartbeat in shared memory (bumped here, playing
the loop) advances."""

from __future__ import annotations

import mmap
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
import uuid

import pytest

from hilrt.rt.core.sdnotify import (
    Heartbeat,
    HeartbeatWatchdog,
    SdNotifier,
    notify_address,
    watchdog_interval_ns,
)


def test_notify_address_forms():
    assert notify_address({"NOTIFY_SOCKET": "/run/systemd/notify"}) == "/run/systemd/notify"
    assert notify_address({"NOTIFY_SOCKET": "@hilrt/x"}) == "\0hilrt/x"
    assert notify_address({}) is None
    assert notify_address({"NOTIFY_SOCKET": ""}) is None
    assert notify_address({"NOTIFY_SOCKET": "vsock:2:1"}) is None


def test_watchdog_interval_and_pid():
    env = {"WATCHDOG_USEC": "2000000"}
    assert watchdog_interval_ns(env) == 2_000_000_000
    assert watchdog_interval_ns({**env, "WATCHDOG_PID": str(os.getpid())}) == 2_000_000_000
    # The logger is a child of the main process systemd watches.
    assert watchdog_interval_ns({**env, "WATCHDOG_PID": str(os.getppid())}) == 2_000_000_000
    assert watchdog_interval_ns({**env, "WATCHDOG_PID": "1"}, pids=(2, 3)) is None
    assert watchdog_interval_ns({"WATCHDOG_USEC": "0"}) is None
    assert watchdog_interval_ns({"WATCHDOG_USEC": "abc"}) is None
    assert watchdog_interval_ns({}) is None


def test_a_full_notify_socket_counts_errors_and_never_blocks(tmp_path):
    """Nobody reads the socket: its queue fills, later sends fail at once and are counted
    (a blocking send would stall here; SIGALRM turns that into a failure)."""
    path = str(tmp_path / "notify")
    sink = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sink.bind(path)
    n = SdNotifier({"NOTIFY_SOCKET": path})
    old = signal.signal(signal.SIGALRM, lambda *_: pytest.fail("sd_notify send blocked"))
    signal.alarm(10)
    try:
        sent = [n.watchdog() for _ in range(2000)]
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
        n.close()
        sink.close()
    assert sent[0] and not all(sent)
    assert n.errors == sent.count(False) > 0


def test_everything_is_a_noop_off_systemd():
    n = SdNotifier({})
    assert not n.enabled
    assert not any((n.ready("x"), n.status("y"), n.watchdog(), n.stopping(), n.reloading()))
    wd = HeartbeatWatchdog(lambda: 1, notifier=n, env={})
    assert not wd.enabled and not wd.poll(10**12) and wd.pings == 0


def test_heartbeat_counts_in_a_shared_buffer():
    buf = bytearray(16)
    hb = Heartbeat(buf, offset=8)
    other = Heartbeat(buf, offset=8)
    for _ in range(5):
        hb.bump()
    assert other.read() == 5 and int.from_bytes(buf[8:16], sys.byteorder) == 5
    with pytest.raises(ValueError):
        Heartbeat(buf, offset=4)


LOGGER = textwrap.dedent(
    """
    import mmap, signal, sys, time
    from hilrt.rt.core.sdnotify import Heartbeat, HeartbeatWatchdog, SdNotifier
    f = open(sys.argv[1], "r+b")
    hb = Heartbeat(mmap.mmap(f.fileno(), 8))
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    n = SdNotifier()
    n.ready("started")
    n.status("logging")
    wd = HeartbeatWatchdog(hb.read, notifier=n)
    assert wd.enabled, "watchdog not enabled"
    while not stop:
        wd.poll(time.monotonic_ns())
        time.sleep(0.005)
    n.stopping("stopped after %d pings, %d stalls" % (wd.pings, wd.stalls))
    """
)


class FakeSystemd:
    """The receiving end of NOTIFY_SOCKET: datagrams with their arrival times."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.messages: list[tuple[float, str]] = []

    def pump(self, seconds: float, bump: Heartbeat | None = None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if bump is not None:
                bump.bump()
            self.sock.settimeout(0.005)
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            self.messages.append((time.monotonic(), data.decode()))

    def wait_for(self, text: str, timeout: float = 20.0) -> None:
        end = time.monotonic() + timeout
        while not any(text in m for _, m in self.messages):
            assert time.monotonic() < end, f"no {text!r} in {self.messages}"
            self.pump(0.05)

    def pings(self, after: float = 0.0) -> int:
        return sum(1 for t, m in self.messages if m == "WATCHDOG=1" and t > after)


@pytest.mark.parametrize("abstract", [False, True], ids=["path", "abstract"])
def test_child_logger_notifies_and_pets_only_while_the_heartbeat_advances(tmp_path, abstract):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    if abstract:
        name = f"hilrt-test-{uuid.uuid4().hex}"
        sock.bind("\0" + name)
        notify = "@" + name
    else:
        notify = str(tmp_path / "notify.sock")
        sock.bind(notify)
    hb_file = tmp_path / "heartbeat"
    hb_file.write_bytes(bytes(8))
    with open(hb_file, "r+b") as f:
        mm = mmap.mmap(f.fileno(), 8)
    loop_beat = Heartbeat(mm)
    env = {
        **os.environ,
        "NOTIFY_SOCKET": notify,
        "WATCHDOG_USEC": "200000",  # pings due every 0.1 s
        "WATCHDOG_PID": str(os.getpid()),  # systemd watches the main process: us
    }
    child = subprocess.Popen([sys.executable, "-c", LOGGER, str(hb_file)], env=env)
    systemd = FakeSystemd(sock)
    try:
        systemd.wait_for("READY=1")
        systemd.wait_for("STATUS=logging")
        assert systemd.messages[0][1] == "READY=1\nSTATUS=started"

        systemd.pump(1.0, bump=loop_beat)  # the loop ticks
        assert systemd.pings() >= 2

        stalled_at = time.monotonic()  # the loop hangs
        systemd.pump(1.0)
        # At most one ping can follow (a due poll that saw our very last bump).
        assert systemd.pings(after=stalled_at) <= 1

        resumed_at = time.monotonic()
        systemd.pump(1.0, bump=loop_beat)  # the loop ticks again
        assert systemd.pings(after=resumed_at) >= 1

        child.send_signal(signal.SIGTERM)
        assert child.wait(timeout=20) == 0
        systemd.pump(0.2)
        systemd.wait_for("STOPPING=1")
        last = systemd.messages[-1][1]
        assert last.startswith("STOPPING=1\nSTATUS=stopped after ")
        words = last.split("after ")[1].split()
        assert int(words[0]) == systemd.pings()  # every ping sent arrived
        assert int(words[2]) >= 1  # the stall was seen and refused
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        sock.close()
        loop_beat.release()
        mm.close()
