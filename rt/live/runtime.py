"""The runtime folder: each running run's token and registration, owner-only.

Folder: ``$XDG_RUNTIME_DIR/hilrt`` (a login session), else ``$RUNTIME_DIRECTORY`` (systemd
``RuntimeDirectory=``), else ``/run/hilrt`` for root, else ``/tmp/hilrt-UID``. It is
created mode 0700 and refused (InputError) when another user owns it or others may
read it. Per run, ``PID.token`` (the live server's credential, mode 0600) and
``PID.json`` (pid, config, log, url, token file): ``hilrt ctl`` reads both, so on the rig
PC Unix permissions decide who may command the rig.
"""

from __future__ import annotations

import json
import os
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path

from hilrt.rt.errors import InputError
from hilrt.rt.shmnames import _alive as pid_alive

TOKEN_BYTES = 32
"""Random bytes in a token (URL-safe base64 text)."""


def runtime_dir(create: bool = True) -> Path:
    """The runtime folder (see the module docstring); InputError when it is unsafe."""
    xdg = os.environ.get("XDG_RUNTIME_DIR", "")
    unit = os.environ.get("RUNTIME_DIRECTORY", "")
    if xdg and Path(xdg).is_dir():
        d = Path(xdg) / "hilrt"
    elif unit:
        d = Path(unit.split(":")[0])
    elif os.geteuid() == 0:
        d = Path("/run/hilrt")
    else:
        d = Path(f"/tmp/hilrt-{os.geteuid()}")
    if create:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
    if d.exists():
        st = d.lstat()
        if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.geteuid() or st.st_mode & 0o077:
            raise InputError(
                None, str(d), "runtime folder must be a directory owned by you, mode 0700"
            )
    return d


def new_token() -> str:
    return secrets.token_urlsafe(TOKEN_BYTES)


def _write_private(path: Path, text: str) -> None:
    """Write ``text`` to a new file of mode 0600 (replacing a stale one)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.replace(tmp, path)


@dataclass(frozen=True)
class RunEntry:
    """One running run, as registered."""

    pid: int
    config: str
    log: str
    url: str
    token_file: str

    def token(self) -> str:
        return Path(self.token_file).read_text("utf-8").strip()


def register(token: str, config: str, log: str, url: str, pid: int | None = None) -> RunEntry:
    """Write this run's token and registration; the entry (remove it with
    :func:`unregister`)."""
    pid = os.getpid() if pid is None else pid
    d = runtime_dir()
    tok = d / f"{pid}.token"
    _write_private(tok, token + "\n")
    entry = RunEntry(pid, config, log, url, str(tok))
    _write_private(d / f"{pid}.json", json.dumps(entry.__dict__) + "\n")
    return entry


def unregister(entry: RunEntry) -> None:
    d = Path(entry.token_file).parent
    for name in (f"{entry.pid}.json", f"{entry.pid}.token"):
        (d / name).unlink(missing_ok=True)


def running(folder: Path | None = None) -> list[RunEntry]:
    """The registered runs whose process is alive, by pid (in ``folder``, default the
    runtime folder)."""
    try:
        d = runtime_dir(create=False) if folder is None else folder
    except InputError:
        return []
    out = []
    for f in sorted(d.glob("*.json")) if d.is_dir() else []:
        try:
            e = RunEntry(**json.loads(f.read_text("utf-8")))
        except (OSError, ValueError, TypeError):
            continue
        if pid_alive(e.pid):
            out.append(e)
    return sorted(out, key=lambda e: e.pid)
