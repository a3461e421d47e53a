"""Where hilrt's shipped files live, in a checkout and in an installed wheel alike.

``PROJECT_ROOT`` is the folder holding ``rt/`` and ``config/``: the checkout in an editable
install (``rt/`` → ``hilrt.rt``, ``config/`` → ``hilrt.config``, see pyproject.toml), and
``site-packages/hilrt`` in a regular one, where the wheel installs ``config/`` as package data
beside ``rt/``. Either way the shipped files are ``PROJECT_ROOT/config/...``. Logs never go
there: see :func:`default_log_dir`.
"""

from __future__ import annotations

import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = PROJECT_ROOT / "config"
PLATFORM_FILE = CONFIG_DIR / "platform.yaml"
PLANTS_DIR = CONFIG_DIR / "plants"
CONTROLLERS_DIR = CONFIG_DIR / "controllers"
BENCH_CONFIG = CONFIG_DIR / "bench.yaml"


def default_log_dir() -> Path:
    """Where a run logs when neither the run config nor the command line says.

    ``$LOGS_DIRECTORY`` when systemd sets it (``LogsDirectory=`` in the unit; the first entry
    if it lists several), else ``./logs`` in the current directory — never the install.
    """
    systemd_logs = os.environ.get("LOGS_DIRECTORY", "").split(":")[0]
    return Path(systemd_logs) if systemd_logs else Path.cwd() / "logs"


def hilrt_version() -> str:
    """The installed distribution's version."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("hilrt")
    except PackageNotFoundError:
        return "0+unknown"
