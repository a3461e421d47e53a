"""The run config's ``supervisor:`` section: defaults, validation, and old files mapped."""

from __future__ import annotations

import pytest
from loop_support import BENCH, write_config

from hilrt.rt.errors import InputError
from hilrt.rt.formats.runconfig import SupervisorConfig, load_run_config, parse_run_config

BASE = {"format": "hilrt.run/1", "driver": {"name": "sim", "plant": "p.yaml"}}
WITH_CTRL = {**BASE, "controller": "c.yaml"}


def parse(extra, tmp_path, base=WITH_CTRL):
    return parse_run_config({**base, **extra}, "run.yaml", tmp_path).supervisor


def test_shipped_bench_config_arms_through_calibration_and_a_soft_start():
    s = load_run_config(BENCH).supervisor
    assert s.from_section and s.start == "armed"
    assert s.calibrate_s > 0 and s.ramp_s > 0 and s.on_fault == "latch"


def test_a_config_without_the_section_keeps_todays_behaviour(tmp_path):
    cfg = load_run_config(write_config(tmp_path))
    s = cfg.supervisor
    assert cfg.controller_path is not None and not s.from_section
    assert (s.start, s.ramp_s, s.stop_ramp_s, s.on_fault) == ("armed", 0.0, 0.0, "stop")
    assert s.sensor_loss_s == cfg.sensor_stop_after / cfg.rate_hz
    assert s.saturation_s is None and s.state_norm_max is None


def test_without_the_section_a_controller_arms_and_none_disarms(tmp_path):
    assert parse({}, tmp_path).start == "armed"
    assert parse({}, tmp_path, base=BASE).start == "disarmed"


def test_section_defaults(tmp_path):
    s = parse({"supervisor": {}}, tmp_path)
    want = SupervisorConfig()
    assert s == want and s.start == "disarmed" and s.from_section
    assert s.sensor_loss_s == 500 / 5000.0  # loop.sensor_stop_after at the loop rate


def test_section_values(tmp_path):
    s = parse(
        {
            "loop": {"rate_hz": 1000},
            "supervisor": {
                "start": "armed",
                "ramp_s": 2,
                "stop_ramp_s": 0.25,
                "calibrate_s": 0.5,
                "on_fault": "stop",
                "limits": {
                    "sensor_loss_s": 0.05,
                    "saturation_s": None,
                    "state_norm_max": 40.0,
                    "slew_a_per_ms": 0.2,
                    "rms_limit_a": 0.3,
                    "rms_window_s": 30,
                },
            },
        },
        tmp_path,
    )
    assert (s.start, s.ramp_s, s.stop_ramp_s, s.calibrate_s, s.on_fault) == (
        "armed",
        2.0,
        0.25,
        0.5,
        "stop",
    )
    assert (s.sensor_loss_s, s.saturation_s, s.state_norm_max) == (0.05, None, 40.0)
    assert (s.slew_a_per_ms, s.rms_limit_a, s.rms_window_s) == (0.2, 0.3, 30.0)


@pytest.mark.parametrize(
    "section,field,words",
    [
        ({"start": "on"}, "supervisor.start", "must be one of"),
        ({"ramp_s": -1}, "supervisor.ramp_s", "non-negative"),
        ({"stop_ramp_s": "fast"}, "supervisor.stop_ramp_s", "finite number"),
        ({"calibrate_s": True}, "supervisor.calibrate_s", "finite number"),
        ({"on_fault": "ignore"}, "supervisor.on_fault", "must be one of"),
        ({"limits": {"sensor_loss_s": 0}}, "supervisor.limits.sensor_loss_s", ">= 0.0002"),
        ({"limits": {"saturation_s": 0}}, "supervisor.limits.saturation_s", "positive"),
        ({"limits": {"slew_a_per_ms": -0.1}}, "supervisor.limits.slew_a_per_ms", "positive"),
        ({"limits": {"rms_limit_a": float("nan")}}, "supervisor.limits.rms_limit_a", "finite"),
        ({"limits": {"rms_window_s": 0}}, "supervisor.limits.rms_window_s", "positive"),
        ({"limits": {"bogus": 1}}, "supervisor.limits.bogus", "unknown key"),
        ({"ramp": 1}, "supervisor.ramp", "unknown key"),
        ([1, 2], "supervisor", "must be a mapping"),
    ],
)
def test_bad_values_name_the_field(tmp_path, section, field, words):
    with pytest.raises(InputError) as e:
        parse({"supervisor": section}, tmp_path)
    msg = str(e.value)
    assert msg.startswith(f"run.yaml: {field}: ") and words in msg, msg


def test_armed_needs_a_controller(tmp_path):
    with pytest.raises(InputError, match=r"supervisor\.start: start 'armed' needs a controller"):
        parse({"supervisor": {"start": "armed"}}, tmp_path, base=BASE)


@pytest.mark.parametrize(
    "extra",
    [
        {"mode": "active"},
        {"mode": "off"},
        {"mode": "active", "supervisor": {"start": "armed"}},
        {"mode": "off", "supervisor": {"start": "disarmed"}},
    ],
)
def test_a_top_level_mode_is_refused_with_the_supervisor_spelling(tmp_path, extra):
    """supervisor.start alone says whether the outputs are armed at start: a ``mode`` key,
    agreeing with it or not, is refused naming the field and how to write it."""
    with pytest.raises(InputError) as e:
        parse(extra, tmp_path)
    assert (e.value.source, e.value.field) == ("run.yaml", "mode")
    assert "supervisor: {start: armed}" in str(e.value) and "\n" not in str(e.value)
