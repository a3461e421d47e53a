"""The shipped run configs validate and their drivers configure (CAN on a virtual bus)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hilrt.rt.driver.interface import DriverContext
from hilrt.rt.driver.registry import driver_class
from hilrt.rt.formats.runconfig import load_run_config
from hilrt.rt.formats.ssfile import load_controller

CONFIG = Path(__file__).resolve().parent.parent / "config"


@pytest.mark.parametrize("name", ["bench.yaml", "bench-10khz.yaml", "can.yaml"])
def test_shipped_run_config_is_valid_and_its_driver_configures(name):
    cfg = load_run_config(CONFIG / name)
    ctrl = load_controller(cfg.controller_path)
    assert abs(ctrl.sample_time_s * cfg.rate_hz - 1.0) < 1e-9  # controller matches the loop rate
    section = dict(cfg.driver)
    cls = driver_class(cfg.driver["name"], cfg.source)
    if cfg.driver["name"] == "can":
        section["bus"] = {"interface": "virtual", "channel": "shipped-config", "bitrate": 1_000_000}
    context = DriverContext(
        period_ns=cfg.period_ns,
        source=cfg.source,
        base_dir=cfg.base_dir,
        current_limit_a=ctrl.saturation.current_limit_a,
        force_constant_n_per_a=ctrl.saturation.force_constant_n_per_a,
    )
    with cls(section) as driver:
        driver.configure(context)
        assert driver.current_limit_a == ctrl.saturation.current_limit_a
