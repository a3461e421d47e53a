"""Preparing a run: validate everything and build the parts, activate nothing.

:func:`prepare` loads the controller file, builds the amplifier stage, the identification
test force and the driver (configured, not activated, no log file): bad input is an
InputError before anything moves. :class:`hilrt.rt.core.loop.Loop` then runs the parts.
"""

from __future__ import annotations

from dataclasses import dataclass

from hilrt.rt.core.controller import Amplifier, DiscreteController
from hilrt.rt.core.kernel_check import verify_for_run
from hilrt.rt.driver.interface import DaqDriver, DriverContext
from hilrt.rt.driver.registry import driver_class
from hilrt.rt.errors import InputError
from hilrt.rt.formats.runconfig import RunConfig
from hilrt.rt.formats.ssfile import ControllerFile, Saturation, load_controller
from hilrt.rt.signals import testsignal


@dataclass
class Prepared:
    """Everything validated and built, nothing activated."""

    config: RunConfig
    controller_file: ControllerFile | None
    controller: DiscreteController | None
    amplifier: Amplifier
    driver: DaqDriver
    test_force: testsignal.TestForce | None = None
    """The identification test force (``identification:``), or None."""


def prepare(cfg: RunConfig) -> Prepared:
    """Load the controller, build and configure the driver. InputError on any bad input."""
    period_ns = cfg.period_ns
    cf = ctrl = None
    if cfg.controller_path is not None:
        try:
            found = cfg.controller_path.is_file()
        except OSError:  # a path the system refuses (too long): load_controller says why
            found = True
        if not found:
            raise InputError(
                cfg.source, "controller", f"controller file not found: {cfg.controller_path}"
            )
        cf = load_controller(cfg.controller_path)
        ctrl = DiscreteController(cf, period_ns, str(cfg.controller_path))
        amp = Amplifier(cf.saturation.force_constant_n_per_a, cf.saturation.current_limit_a)
    else:
        amp = Amplifier(1.0, 0.0)  # no controller: every command is 0 A
    verify_for_run(cf, amp, cfg)  # the compiled tick checked before any driver exists
    cls = driver_class(cfg.driver["name"], cfg.source)
    # The amplifier facts come from the controller file; with no controller every command
    # is 0 A, and the driver keeps the default clip.
    sat = cf.saturation if cf is not None else Saturation(force_constant_n_per_a=1.0)
    context = DriverContext(
        period_ns=period_ns,
        source=cfg.source,
        base_dir=cfg.base_dir,
        current_limit_a=sat.current_limit_a,
        force_constant_n_per_a=sat.force_constant_n_per_a,
        free_run=cfg.free_run,
    )
    test = testsignal.build(
        cfg.identification, cfg.rate_hz, sat.force_constant_n_per_a, amp.limit_a, cfg.source
    )
    driver = cls(cfg.driver)
    driver.configure(context)
    return Prepared(cfg, cf, ctrl, amp, driver, test)
