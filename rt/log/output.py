"""Where a run may write its log and timing files: checked before anything is activated.

A log never silently replaces data: an existing file is refused unless the run was asked
to ``overwrite`` it, and a file the run reads (run config, controller, plant, any driver
attachment) is refused always. The folder must exist or be creatable and be writable (a
probe file is created and removed: the only test that also covers a read-only
filesystem); the target must be a regular file or absent (``/dev/null`` is refused).
Every refusal is an :class:`~hilrt.rt.errors.InputError` (exit 2).
"""

from __future__ import annotations

import os
import stat
import tempfile
from collections.abc import Iterable
from pathlib import Path

from hilrt.rt.errors import InputError


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return a.resolve() == b.resolve()


def check_writable_folder(folder: Path, field: str) -> None:
    """``folder`` exists (created if need be) and a file can be created in it."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder, prefix=".hilrt-probe-"):
            pass
    except OSError as exc:
        raise InputError(folder, field, f"folder not writable: {exc.strerror}") from None


def check_free_space(folder: Path, min_free_bytes: int, source, field: str) -> None:
    """At least ``min_free_bytes`` free to unprivileged writers on ``folder``'s filesystem
    (the disk guard's own measure), else InputError naming ``field`` and the free space."""
    if min_free_bytes <= 0:
        return
    try:
        sv = os.statvfs(folder)
    except OSError as exc:
        raise InputError(folder, field, f"cannot check free space: {exc.strerror}") from None
    free = sv.f_bavail * sv.f_frsize
    if free < min_free_bytes:
        raise InputError(
            source,
            field,
            f"{min_free_bytes / 1e6:g} MB must be free on the log's filesystem, "
            f"{folder} has {free / 1e6:.1f} MB free: refused",
        )


def check_output_file(
    path: Path, field: str, *, overwrite: bool, inputs: Iterable[Path] = ()
) -> None:
    """``path`` may be written: not one of ``inputs``, a regular file only when
    ``overwrite``, else absent; its folder writable."""
    for src in inputs:
        if src and path.exists() and _same_file(path, Path(src)):
            raise InputError(path, field, f"is a file this run reads ({src}): refused")
    try:
        st = path.stat()
    except (FileNotFoundError, NotADirectoryError):
        st = None  # the folder check below names what is wrong
    except OSError as exc:
        raise InputError(path, field, f"cannot check: {exc.strerror}") from None
    if st is not None:
        if not stat.S_ISREG(st.st_mode):
            raise InputError(path, field, "exists and is not a regular file: refused")
        if not overwrite:
            raise InputError(path, field, "file exists: refused (pass --overwrite to replace it)")
    check_writable_folder(path.parent if str(path.parent) else Path("."), field)
