"""Shared fixtures and markers of the test suite.

The helper modules beside this file are the libraries behind the fixtures (import them for
their constants and pure functions): ``loop_support`` (run configs, the real ``hilrt run``
process, the independent MCAP reader, scipy references), ``can_support`` (python-can
virtual buses and the rig simulator), ``synthlog`` / ``logproducer`` (synthetic logs and a
stand-in loop process). Tests take the pieces with a lifetime — processes, drivers, buses,
temporary configs — as the fixtures below, so they are released even when a test fails.

Markers (registered in pyproject.toml): ``slow`` (a minute or more: wheel builds, long
simulations; ``-m "not slow"`` for a quick pass) and ``realtime`` (paces the loop against
the wall clock; asserts what is counted and logged, never the machine's speed).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import pytest


@pytest.fixture
def compiled_kernel():
    """The compiled kernel (hilrt.rt.core.kernel, rt/core/kernel.c), or the test skips, saying why
    it is not built (no C compiler, HILRT_KERNEL=0)."""
    from hilrt.rt.core import kernel

    k = kernel.load()
    if k is None:
        pytest.skip(f"compiled kernel: {kernel.unavailable_reason}")
    return k


@pytest.fixture
def run_config(tmp_path: Path) -> Callable[..., Path]:
    """``run_config(changes=None, name="run.yaml")``: the bench demo run config with
    ``changes`` deep-merged, written into the test's tmp folder (file paths absolute)."""
    from loop_support import write_config

    def make(changes: Mapping[str, Any] | None = None, name: str = "run.yaml") -> Path:
        return write_config(tmp_path, changes, name)

    return make


@pytest.fixture
def hilrt_process():
    """``hilrt_process(*args, new_session=False)``: a real ``hilrt run ARGS`` process; every
    one still running at the end of the test is killed and reaped."""
    from loop_support import popen_hilrt

    procs = []

    def start(*args: str, new_session: bool = False):
        proc = popen_hilrt(*args, new_session=new_session)
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=30)


@pytest.fixture
def sim_driver() -> Iterator[Callable[..., Any]]:
    """``sim_driver(config, period_ns=200_000, **context)``: a configured SimDriver (closed at
    the end of the test); ``context`` are further DriverContext fields."""
    from hilrt.drivers.sim import SimDriver
    from hilrt.rt.driver.interface import DriverContext

    drivers = []

    def make(config: Mapping[str, Any], period_ns: int = 200_000, **context: Any):
        driver = SimDriver(config)
        drivers.append(driver)
        driver.configure(DriverContext(period_ns=period_ns, **context))
        return driver

    yield make
    for driver in drivers:
        driver.close()


@pytest.fixture
def can_channel() -> str:
    """A python-can ``virtual`` channel name no other test uses."""
    from can_support import new_channel

    return new_channel()


@pytest.fixture
def read_log() -> Callable[[Path], dict[str, Any]]:
    """The independent reader: every message of a log through mcap + mcap_ros2."""
    from loop_support import read_mcap

    return read_mcap
