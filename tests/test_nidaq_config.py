"""NI-DAQmx driver config validation and lazy import (no hardware, no nidaqmx needed)."""

from __future__ import annotations

import copy
import importlib.util
import subprocess
import sys

import pytest

from hilrt.drivers.nidaq import NidaqDriver
from hilrt.drivers.nidaq.config import parse_config
from hilrt.rt.driver.interface import DriverContext, DriverState
from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import LEG_ACCEL, LEG_CURRENT, PAYLOAD_ACCEL

PERIOD_NS = 200_000
CONTEXT = DriverContext(period_ns=PERIOD_NS, source="run.yaml")


def section(cfg: dict) -> dict:
    """The driver section as the driver sees it (without the registry's ``name``)."""
    return {k: v for k, v in cfg.items() if k != "name"}


def config() -> dict:
    ai = {
        s.name: {"physical": f"Dev1/ai{i}", "sensitivity_mv_per_mps2": 10.2}
        for i, s in enumerate((*LEG_ACCEL, *PAYLOAD_ACCEL))
    }
    ai["base_accel_z"] = {
        "physical": "Dev1/ai9",
        "sensitivity_mv_per_mps2": 101.9,
        "offset_v": 0.01,
    }
    ao = {
        s.name: {"physical": f"Dev1/ao{i}", "transconductance_a_per_v": 0.1}
        for i, s in enumerate(LEG_CURRENT)
    }
    return {
        "name": "nidaq",
        "ai": {"range_v": 10.0, "terminal_config": "DIFF", "channels": ai},
        "ao": {"range_v": 10.0, "channels": ao},
        "current_limit_a": 0.42,
    }


def test_valid_config_maps_channels():
    c = parse_config(section(config()), CONTEXT)
    assert [ch.index for ch in c.ai] == [0, 1, 2, 3, 4, 5, 6, 7, 8, 11]
    assert c.device == "Dev1"
    assert [ch.leg for ch in c.ao] == list(range(6))
    assert c.read_timeout_s == pytest.approx(10 * PERIOD_NS * 1e-9)
    drv = NidaqDriver(config())
    assert drv.paces_loop is True
    drv._context = CONTEXT  # the validation half of configure, without NI-DAQmx
    drv._parse()
    assert drv.unmeasured == [9, 10]  # base x, y: NaN and invalid
    d = drv.describe()
    assert d["min_accel_range_mps2"] == pytest.approx((10.0 - 0.01) / 0.1019)


def _broken(path, value):
    cfg = copy.deepcopy(config())
    node = cfg
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return cfg


@pytest.mark.parametrize(
    ("path", "value", "field", "text"),
    [
        (("ai", "channels", "leg3_accel"), KeyError, "driver.ai.channels.leg3_accel", "missing"),
        (
            ("ai", "channels", "leg2_accel", "sensitivity_mv_per_mps2"),
            -1.0,
            "driver.ai.channels.leg2_accel.sensitivity_mv_per_mps2",
            "positive",
        ),
        (
            ("ai", "channels", "leg2_accel", "physical"),
            "Dev1/ai0",
            "driver.ai.channels.leg2_accel.physical",
            "already used",
        ),
        (
            ("ai", "channels", "base_accel_z", "offset_v"),
            12.0,
            "driver.ai.channels.base_accel_z.offset_v",
            "outside",
        ),
        (
            ("ai", "channels", "legX_accel"),
            {"physical": "Dev1/ai20"},
            "driver.ai.channels.legX_accel",
            "unknown signal",
        ),
        (("ai", "terminal_config"), "SINGLE", "driver.ai.terminal_config", "one of"),
        (
            ("ao", "channels", "leg6_current"),
            KeyError,
            "driver.ao.channels.leg6_current",
            "missing",
        ),
        (("ao_timing",), "fast", "driver.ao_timing", "one of"),
        (("bogus",), 1, "driver.bogus", "unknown key"),
    ],
)
def test_bad_config_is_one_line_naming_field(path, value, field, text):
    drv = NidaqDriver(_broken(path, value))
    with pytest.raises(InputError) as e:
        drv.configure(CONTEXT)
    assert drv.state is DriverState.UNCONFIGURED
    msg = str(e.value)
    assert msg.startswith(f"run.yaml: {field}: ") and text in msg and "\n" not in msg


def test_dac_range_must_carry_the_current_limit():
    # 0.42 A at 0.04 A/V needs 10.5 V > 10 V
    cfg = _broken(("ao", "channels", "leg4_current", "transconductance_a_per_v"), 0.04)
    with pytest.raises(InputError) as e:
        NidaqDriver(cfg).configure(CONTEXT)
    msg = str(e.value)
    assert msg.startswith("run.yaml: driver.ao.channels.leg4_current: ")
    assert "10.5 V, beyond the +-10 V DAC range" in msg
    # the same channel fits a lower limit (the section's or the controller file's), and
    # an offset can push it out again
    cfg = section(cfg)
    lower = DriverContext(period_ns=PERIOD_NS, source="run.yaml", current_limit_a=0.3)
    assert parse_config(cfg, lower).current_limit_a == 0.3
    cfg["current_limit_a"] = 0.3
    assert parse_config(cfg, CONTEXT).current_limit_a == 0.3
    cfg["ao"]["channels"]["leg4_current"]["offset_v"] = 3.0
    with pytest.raises(InputError, match="leg4_current"):
        parse_config(cfg, CONTEXT)


def test_import_does_not_load_nidaqmx():
    code = "import sys, hilrt.drivers.nidaq; print('nidaqmx' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.skipif(importlib.util.find_spec("nidaqmx") is not None, reason="nidaqmx installed")
def test_configure_without_nidaqmx_is_input_error():
    drv = NidaqDriver(config())
    with pytest.raises(InputError) as e:
        drv.configure(CONTEXT)
    assert drv.state is DriverState.UNCONFIGURED
    msg = str(e.value)
    assert msg.startswith("run.yaml: driver.name: the nidaq driver needs the nidaqmx package")
    assert "pip install 'hilrt[nidaq]'" in msg
    rows = list(NidaqDriver.self_test(config(), CONTEXT))
    assert rows[0][:2] == ("nidaq config", "ok")
    assert rows[1][:2] == ("nidaqmx", "fix")


# ---------------------------------------------------------------- the interlock DI line


def test_interlock_line_is_optional_and_parsed():
    assert parse_config(section(config()), CONTEXT).interlock is None
    cfg = config()
    cfg["interlock"] = {"line": "Dev1/port0/line3", "closed_level": "low"}
    il = parse_config(section(cfg), CONTEXT).interlock
    assert il.line == "Dev1/port0/line3" and il.closed_high is False
    cfg["interlock"] = {"line": "Dev1/port0/line3"}
    assert parse_config(section(cfg), CONTEXT).interlock.closed_high is True  # fail-safe
    drv = NidaqDriver(cfg)
    drv._context = CONTEXT
    drv._parse()
    assert drv.describe()["interlock"] == "Dev1/port0/line3"


@pytest.mark.parametrize(
    ("value", "field", "text"),
    [
        ({"line": "Dev1/ai3"}, "driver.interlock.line", "DI line"),
        ({"line": ""}, "driver.interlock.line", "non-empty string"),
        ({}, "driver.interlock.line", "missing"),
        ({"line": "Dev1/port0/line0", "closed_level": 1}, "driver.interlock.closed_level", ""),
        ({"line": "Dev1/port0/line0", "pull": "up"}, "driver.interlock", "unknown key"),
        ("Dev1/port0/line0", "driver.interlock", "mapping"),
    ],
)
def test_bad_interlock_is_one_line_naming_field(value, field, text):
    cfg = config()
    cfg["interlock"] = value
    drv = NidaqDriver(cfg)
    with pytest.raises(InputError) as e:
        drv.configure(CONTEXT)
    assert drv.state is DriverState.UNCONFIGURED
    msg = str(e.value)
    assert msg.startswith(f"run.yaml: {field}") and text in msg and "\n" not in msg


@pytest.mark.parametrize("closed_level", ["high", "low"])
def test_interlock_reading_logic(closed_level):
    """The per-tick level from a DI read function (the DAQmx reader on hardware): the
    closed level reads closed, the other open, a failing read open; all counted."""
    from hilrt.drivers.nidaq.interlock import InterlockInput, parse_interlock

    cfg = parse_interlock({"line": "Dev1/port0/line0", "closed_level": closed_level}, "run.yaml")
    levels = [True, False, RuntimeError("DAQmx -200279"), True, True, False]

    def read_line():
        v = levels.pop(0)
        if isinstance(v, Exception):
            raise v
        return v

    il = InterlockInput(cfg, read_line)
    got = [il.closed() for _ in range(6)]
    high = closed_level == "high"
    assert got == [high, not high, False, high, high, not high]
    assert il.reads == 6 and il.read_errors == 1
    assert il.open_ticks == got.count(False)
