"""Run a DAQ driver for N ticks with a command callback (tests, benchmarks, the lead's
full-loop comparisons). Works for any :class:`~hilrt.rt.driver.interface.DaqDriver`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hilrt.rt.driver.interface import N_READING, Command, DaqDriver, Reading

CommandFn = Callable[[int, Reading, Command], None]
"""``fn(k, reading, command)``: fill ``command`` (A, enable) for tick k from the reading."""


@dataclass
class TickLog:
    """What a driver produced, one row per tick."""

    values: np.ndarray
    """(n, N_READING) readings in m/s^2."""
    valid: np.ndarray
    """(n, N_READING) validity flags."""
    fault: np.ndarray
    """(n,) Reading.fault codes."""
    timestamp_ns: np.ndarray
    current_a: np.ndarray
    """(n, 6) commands written."""
    enable: np.ndarray


def run_ticks(driver: DaqDriver, n_ticks: int, command_fn: CommandFn | None = None) -> TickLog:
    """``read``, ``command_fn``, ``write`` ``n_ticks`` times on a configured, active driver.

    No pacing: hardware-paced drivers pace themselves, others run as fast as the
    bus (or simulation) answers. ``command_fn=None`` commands 0 A, disabled.
    """
    log = TickLog(
        values=np.zeros((n_ticks, N_READING)),
        valid=np.zeros((n_ticks, N_READING), dtype=bool),
        fault=np.zeros(n_ticks, dtype=np.int64),
        timestamp_ns=np.zeros(n_ticks, dtype=np.int64),
        current_a=np.zeros((n_ticks, 6)),
        enable=np.zeros(n_ticks, dtype=bool),
    )
    reading = Reading()
    command = Command()
    for k in range(n_ticks):
        t_ns = driver.context.clock_ns()
        driver.read(reading, k, t_ns)
        log.values[k] = reading.values
        log.valid[k] = reading.valid
        log.fault[k] = reading.fault
        log.timestamp_ns[k] = reading.timestamp_ns
        if command_fn is None:
            command.zero()
        else:
            command_fn(k, reading, command)
        log.current_a[k] = command.current_a
        log.enable[k] = command.enable
        driver.write(command, k, t_ns)
    return log
