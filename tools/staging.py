"""All-or-nothing output folders: files are written into a temporary folder and moved
into place only when everything succeeded (bad input leaves nothing behind)."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from hilrt.rt.errors import InputError


@contextlib.contextmanager
def staged_output(out_dir: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary folder beside ``out_dir``; its files move into ``out_dir`` only if
    the block succeeds (nothing is left behind otherwise)."""
    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        yield tmp
        if out.exists() and not out.is_dir():
            raise InputError(out, None, "output exists and is not a directory")
        if not out.exists():
            os.replace(tmp, out)
        else:
            for p in tmp.iterdir():
                os.replace(p, out / p.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def wrote_text(folder: str | os.PathLike[str], names: list[str]) -> str:
    """What a command prints at the end about its output folder: every file it wrote into
    ``folder``, one path a line (in the order given)."""
    out = Path(folder)
    lines = [f"wrote {len(names)} file{'s' if len(names) != 1 else ''} into {out}/:"]
    lines += [f"  {out / name}" for name in names]
    return "\n".join(lines) + "\n"
