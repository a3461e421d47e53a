"""Starting the loop process's helper processes (the logger, the live view) safely.

Both are spawned from the loop process before the loop runs; a Ctrl-C or SIGTERM aimed at
the process group during their start-up must not kill them before their own handlers are
in place (they finish the log, or unlink their shared memory, on the way down).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

CHILD_IGNORED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
"""Signals a helper process ignores: the loop process decides when it stops."""


@contextlib.contextmanager
def signals_ignored(signals: tuple[int, ...] = CHILD_IGNORED_SIGNALS) -> Iterator[None]:
    """Keep ``signals`` from a child started inside until it ignores them itself: blocked
    in this process while the block runs, then the mask restored.

    A child started inside inherits them blocked across exec, so none can kill it before
    its own start-up ignores them. In this process a signal that arrives meanwhile is kept
    pending and reaches its handler afterwards; none is lost (setting "ignore" here would
    discard one already pending, e.g. a SIGHUP held during start-up). Only the main thread's
    mask matters for delivery; elsewhere this is a no-op.
    """
    main = threading.current_thread() is threading.main_thread()
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, signals) if main else None
    try:
        yield
    finally:
        if mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
