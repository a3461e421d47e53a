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
    """Ignore ``signals`` in this process while the block runs, then restore the handlers.

    A child started inside inherits "ignore" across exec. Only the main thread may change
    handlers; elsewhere this is a no-op.
    """
    main = threading.current_thread() is threading.main_thread()
    old = {s: signal.getsignal(s) for s in signals} if main else {}
    try:
        for s in old:
            signal.signal(s, signal.SIG_IGN)
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
