"""systemd notifications without libsystemd, and the heartbeat-gated watchdog.

The protocol (sd_notify(3)): one datagram of ``KEY=VALUE`` lines to the AF_UNIX
socket named by ``$NOTIFY_SOCKET`` (a path, or an abstract name written ``@name``).
``READY=1`` ends start-up (Type=notify), ``STATUS=...`` is shown by ``systemctl
status``, ``STOPPING=1`` starts the stop, ``WATCHDOG=1`` pets the watchdog whose
interval systemd passes as ``$WATCHDOG_USEC`` (for the process ``$WATCHDOG_PID``).
Outside systemd (no NOTIFY_SOCKET) every call is a clean no-op returning False.

:class:`HeartbeatWatchdog` runs in the *logger* process: it pets the watchdog
only while the real-time loop's heartbeat counter (shared memory, bumped every
tick, see :class:`Heartbeat`) advances, so a stuck loop gets the service
restarted even though the logger is alive. The unit needs ``NotifyAccess=all``
because the pings come from a child of the main process.
"""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Callable, Mapping

NS_PER_US = 1000


def notify_address(env: Mapping[str, str] | None = None) -> str | None:
    """The socket address from ``$NOTIFY_SOCKET`` ('@' -> abstract, NUL-prefixed); None if unset."""
    raw = (os.environ if env is None else env).get("NOTIFY_SOCKET", "")
    if not raw:
        return None
    if raw.startswith("@"):
        return "\0" + raw[1:]
    if raw.startswith("/"):
        return raw
    return None  # vsock and other forms are not used by hilrt


def watchdog_interval_ns(
    env: Mapping[str, str] | None = None, pids: tuple[int, ...] | None = None
) -> int | None:
    """The watchdog timeout in ns from ``$WATCHDOG_USEC``, or None when not enabled.

    ``$WATCHDOG_PID``, when set, must be one of ``pids`` (default: this process and
    its parent, since hilrt pets from a child of the main process).
    """
    env = os.environ if env is None else env
    try:
        usec = int(env.get("WATCHDOG_USEC", ""))
    except ValueError:
        return None
    if usec <= 0:
        return None
    pid_text = env.get("WATCHDOG_PID")
    if pid_text:
        try:
            pid = int(pid_text)
        except ValueError:
            return None
        if pid not in (pids if pids is not None else (os.getpid(), os.getppid())):
            return None
    return usec * NS_PER_US


class SdNotifier:
    """Sends sd_notify datagrams; every method returns False (and does nothing) off systemd."""

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        self.address = notify_address(env)
        self._sock: socket.socket | None = None
        self.errors = 0
        """Datagrams that could not be sent (systemd gone, socket full)."""
        if self.address is not None:
            # non-blocking: a notify socket nobody drains (its queue full) costs a counted
            # error, never a stalled logger or loop
            kind = socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK
            self._sock = socket.socket(socket.AF_UNIX, kind)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, state: str) -> bool:
        """Send ``state`` (newline-separated assignments); True if sent."""
        if self._sock is None:
            return False
        try:
            self._sock.sendto(state.encode("utf-8"), self.address)
        except OSError:
            self.errors += 1
            return False
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1" if status is None else f"READY=1\nSTATUS={_one_line(status)}")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={_one_line(text)}")

    def stopping(self, status: str | None = None) -> bool:
        msg = "STOPPING=1" if status is None else f"STOPPING=1\nSTATUS={_one_line(status)}"
        return self.notify(msg)

    def reloading(self) -> bool:
        return self.notify("RELOADING=1")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def watchdog_trigger(self) -> bool:
        """Ask systemd to act as if the watchdog expired (a fatal fault seen by the logger)."""
        return self.notify("WATCHDOG=trigger")

    def close(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
            self._sock = None


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


class Heartbeat:
    """A 64-bit tick counter in a shared buffer (``multiprocessing.shared_memory``, mmap).

    The loop calls ``bump()`` every tick (an aligned 8-byte store: atomic on the
    platforms hilrt runs on); other processes ``read()`` it. ``buffer`` must be
    writable, at least ``offset + 8`` bytes, ``offset`` a multiple of 8.
    """

    __slots__ = ("_view",)

    def __init__(self, buffer: memoryview | bytearray, offset: int = 0) -> None:
        if offset % 8:
            raise ValueError("heartbeat offset must be 8-byte aligned")
        self._view = memoryview(buffer)[offset : offset + 8].cast("B").cast("q")

    def bump(self) -> None:
        self._view[0] += 1

    def read(self) -> int:
        return self._view[0]

    def release(self) -> None:
        self._view.release()


class HeartbeatWatchdog:
    """Pets systemd's watchdog at half its interval while ``read_heartbeat()`` advances.

    Call ``poll(now_ns)`` often (the logger's loop, every few ms; CLOCK_MONOTONIC ns).
    A ping is due once half the interval passed since the last one; it is sent only
    if the heartbeat changed since the last ping — otherwise ``stalls`` counts the
    refusal and the next poll checks again. Disabled (polls return False) when
    systemd set no watchdog or no notify socket.
    """

    def __init__(
        self,
        read_heartbeat: Callable[[], int],
        *,
        notifier: SdNotifier | None = None,
        interval_ns: int | None = None,
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.read_heartbeat = read_heartbeat
        self.notifier = notifier if notifier is not None else SdNotifier(env)
        self.interval_ns = interval_ns if interval_ns is not None else watchdog_interval_ns(env)
        self.enabled = self.notifier.enabled and bool(self.interval_ns)
        self.ping_every_ns = (self.interval_ns or 0) // 2
        self.pings = 0
        self.stalls = 0
        self._last_ping_ns: int | None = None
        self._last_beat = read_heartbeat()

    def poll(self, now_ns: int) -> bool:
        """Ping if due and the heartbeat advanced; True when a ping was sent."""
        if not self.enabled:
            return False
        if self._last_ping_ns is not None and now_ns - self._last_ping_ns < self.ping_every_ns:
            return False
        beat = self.read_heartbeat()
        if beat == self._last_beat:
            self.stalls += 1
            return False
        self._last_beat = beat
        self._last_ping_ns = now_ns
        if self.notifier.watchdog():
            self.pings += 1
            return True
        return False
