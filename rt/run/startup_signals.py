"""Signals during ``hilrt run``'s start-up, handled from its first instructions.

Start-up (imports, validation, the logger and live view starting) takes seconds, and the
default action of every signal the service uses would kill the process there. From
:func:`hold` on:

- SIGTERM / SIGINT are a stop request, remembered: the session looks between its start-up
  steps (:func:`check_stop`) and ends the run with exit 0 before anything is activated.
- SIGHUP / SIGUSR1 / SIGUSR2 are blocked: the kernel keeps each one pending (once) until
  the loop's handlers are in place, then it is delivered and acted on.

Only the standard library is imported here, so :func:`hold` runs before anything slow.
"""

from __future__ import annotations

import signal
import threading
from typing import ClassVar

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
"""Stop the run: during start-up, before anything is activated; later, after the tick."""
HELD_SIGNALS = (signal.SIGHUP, signal.SIGUSR1, signal.SIGUSR2)
"""Reload / arm / disarm: blocked during start-up, delivered once the loop handles them."""


class StartupStopError(Exception):
    """SIGTERM or SIGINT arrived during start-up: nothing was activated."""

    def __init__(self, signum: int):
        super().__init__(f"stopped by {signal.Signals(signum).name} during start-up")
        self.signum = signum


class _State:
    stop_signum = 0
    """The first stop signal of the start-up (0: none)."""
    old_handlers: ClassVar[dict[int, object]] = {}
    held = False


def _on_stop(signum: int, frame: object) -> None:
    _State.stop_signum = _State.stop_signum or signum


def hold() -> bool:
    """From now on: SIGTERM/SIGINT remembered as a stop request, SIGHUP/SIGUSR1/SIGUSR2
    blocked (main thread only). True when this call took hold (undo it with :func:`release`);
    False when already held, or not on the main thread (then nothing changes)."""
    if threading.current_thread() is not threading.main_thread() or _State.held:
        return False
    _State.stop_signum = 0
    block_held()
    _State.old_handlers = {s: signal.signal(s, _on_stop) for s in STOP_SIGNALS}
    _State.held = True
    return True


def stop_requested() -> int:
    """The stop signal received during start-up, or 0."""
    return _State.stop_signum


def check_stop() -> None:
    """Raise :class:`StartupStopError` when SIGTERM/SIGINT arrived during start-up."""
    if _State.stop_signum:
        raise StartupStopError(_State.stop_signum)


def block_held() -> None:
    """Hold SIGHUP/SIGUSR1/SIGUSR2 pending (blocked)."""
    signal.pthread_sigmask(signal.SIG_BLOCK, HELD_SIGNALS)


def unblock_held() -> None:
    """Deliver the held signals (now, if pending): call once their handlers are in place."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, HELD_SIGNALS)


def release() -> None:
    """Undo :func:`hold`: the stop signals' earlier handlers back; held signals still
    pending once the run is over are discarded (the run they were meant for has ended),
    then unblocked."""
    if not _State.held:
        return
    for s, handler in _State.old_handlers.items():
        signal.signal(s, handler)
    _State.old_handlers = {}
    _State.held = False
    pending = signal.sigpending() & set(HELD_SIGNALS)
    if pending:
        signal.sigtimedwait(pending, 0)
    unblock_held()
