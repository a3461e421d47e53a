"""Names of hilrt's POSIX shared-memory segments, and removal of those a crash left.

Every segment hilrt creates is named ``hilrt-<owner pid>-<role>-<random>`` (owner: the
process that created it and unlinks it when done), so ``/dev/shm`` tells whose it is.
A SIGKILL of the whole process group (loop, logger, Python's resource tracker) cannot
unlink anything: :func:`remove_stale` removes the segments whose owner no longer runs.
It is called at the start of every logging ``hilrt run``, by ``hilrt doctor`` and by
``hilrt recover``. A segment whose owner pid was reused by another process is kept (a
false "alive" is safe: nothing in use is ever removed).
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
from pathlib import Path

PREFIX = "hilrt-"
SHM_DIR = Path("/dev/shm")
_NAME = re.compile(r"^hilrt-(\d+)-[a-z0-9_]+-[0-9a-f]+$")


def segment_name(role: str) -> str:
    """A new segment name for ``role`` (lowercase letters, digits, ``_``) owned by this
    process."""
    return f"{PREFIX}{os.getpid()}-{role}-{secrets.token_hex(4)}"


def owner_pid(name: str) -> int | None:
    """The owner pid in a hilrt segment name, or None for any other name."""
    m = _NAME.match(name)
    return int(m.group(1)) if m else None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's live process
    return True


def stale_segments(folder: Path = SHM_DIR) -> list[Path]:
    """hilrt segments in ``folder`` whose owner process is not running."""
    try:
        entries = list(folder.iterdir())
    except OSError:
        return []
    out = []
    for p in entries:
        pid = owner_pid(p.name)
        if pid is not None and pid != os.getpid() and not _alive(pid):
            out.append(p)
    return sorted(out)


def remove_stale(folder: Path = SHM_DIR) -> tuple[list[str], int]:
    """Remove the stale segments; returns their names and the bytes freed."""
    names, freed = [], 0
    for p in stale_segments(folder):
        with contextlib.suppress(OSError):
            size = p.stat().st_size
            p.unlink()
            names.append(p.name)
            freed += size
    return names, freed
