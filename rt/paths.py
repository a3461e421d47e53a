"""Where the project's shipped files live (hilrt runs from its checkout)."""

from __future__ import annotations

from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = PROJECT_ROOT / "config"
PLATFORM_FILE = CONFIG_DIR / "platform.yaml"
PLANTS_DIR = CONFIG_DIR / "plants"
CONTROLLERS_DIR = CONFIG_DIR / "controllers"
BENCH_CONFIG = CONFIG_DIR / "bench.yaml"


def hilrt_version() -> str:
    """The installed distribution's version."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("hilrt")
    except PackageNotFoundError:
        return "0+unknown"
