"""The supervisor in a real `hilrt run` (sim driver): the interlock opening mid-run per the
fault schedule, read back from the log by an independent MCAP reader; and a v1 log still
reads."""

from __future__ import annotations

import numpy as np
import pytest
from loop_support import read_mcap, run_hilrt, write_config

from hilrt.rt.core import supervisor as sv
from hilrt.rt.formats import logschema as ls

pytestmark = pytest.mark.realtime

RATE = 5000


def test_interlock_opening_mid_run_latches_fault_at_that_tick(tmp_path):
    at_s = 0.3
    cfg = write_config(
        tmp_path,
        {
            "loop": {"duration_s": 0.8, "free_run": True},
            "supervisor": {"start": "armed", "ramp_s": 0.05, "stop_ramp_s": 0.05},
            "driver": {"faults": [{"kind": "interlock_open", "at_s": at_s, "duration_s": 0.1}]},
        },
    )
    log = tmp_path / "run.mcap"
    done = run_hilrt(str(cfg), "--log", str(log), "--quiet")
    assert done.returncode == 0, done.stderr
    t = read_mcap(log)["ticks"]
    k_open = round(at_s * RATE)
    state, scale, cur = t["supervisor_state"], t["output_scale"], t["current_cmd_a"]
    run = t["tick"] < round(0.8 * RATE)  # the stop record is the last one
    assert state[k_open - 1] == sv.ACTIVE and np.abs(cur[k_open - 1]).max() > 0.0
    assert np.all(state[k_open:][run[k_open:]] == sv.FAULT)  # latched after it closes
    assert np.all(cur[k_open:] == 0.0) and np.all(scale[k_open:] == 0.0)
    # the soft start: the scale rose over ramp_s from the first tick
    n_ramp = round(0.05 * RATE)
    assert np.allclose(scale[:n_ramp], np.arange(1, n_ramp + 1) / n_ramp)
    events = read_mcap(log)["events"]
    sup_msgs = [e["message"] for e in events if e.get("event") == "supervisor"]
    assert "ACTIVE -> FAULT: interlock_open" in sup_msgs
    assert sup_msgs[:3] == [
        "DISARMED -> CALIBRATING: arm",
        "CALIBRATING -> ARMING: calibration_ok",
        "ARMING -> ACTIVE: ramp_done",
    ]
    line = next(x for x in done.stdout.splitlines() if x.startswith("supervisor ticks:"))
    n_fault = round(0.8 * RATE) - k_open
    assert f"ARMING {n_ramp - 1}, ACTIVE {k_open - n_ramp + 1}, FAULT {n_fault}" in line
    assert line.endswith("final state FAULT (latched: interlock_open)")


def test_a_version_1_log_still_reads(tmp_path):
    """A v1 file (the 15-field record) written with mcap's own writer reads as v2, with
    the supervisor fields derived from the mode."""
    from mcap.writer import Writer

    from hilrt.rt.formats.logread import read_log

    n = 50
    v1_size = ls.record_size(1)
    assert v1_size == ls.record_size(2) - 16 == ls.RECORD_SIZE - 16 - 48
    rng = np.random.default_rng(4)
    full = np.zeros(n, dtype=ls.TICK_DTYPE)
    full["tick"] = np.arange(n)
    full["t_ns"] = np.arange(n) * 200_000
    full["leg_accel_mps2"] = rng.normal(size=(n, 6))
    full["mode"] = (np.arange(n) >= 20).astype(np.uint64)
    raw = full.view(np.uint8).reshape(n, ls.RECORD_SIZE)[:, :v1_size]
    path = tmp_path / "v1.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(ls.SCHEMA_NAME, "ros2msg", b"")
        cid = w.register_channel(ls.TICK_TOPIC, "cdr", sid, {"hilrt_schema_version": "1"})
        for i in range(n):
            w.add_message(cid, int(full["t_ns"][i]), ls.CDR_HEADER + raw[i].tobytes(), 0)
        w.finish()
    got = read_log(path).ticks
    assert len(got) == n
    for name in ("tick", "t_ns", "leg_accel_mps2", "mode"):
        assert np.array_equal(got[name], full[name]), name
    assert np.array_equal(got["supervisor_state"], np.where(full["mode"] == 1, 3, 0))
    assert np.array_equal(got["output_scale"], full["mode"].astype(float))


def test_start_armed_with_the_interlock_open_from_tick_0_refuses_arming(tmp_path):
    """`start: armed` with the interlock open at tick 0: the arm is refused (recorded),
    the supervisor never leaves DISARMED, every tick is 0 A, and the run ends normally."""
    cfg = write_config(
        tmp_path,
        {
            "loop": {"duration_s": 0.3, "free_run": True},
            "supervisor": {"start": "armed", "ramp_s": 0.05, "calibrate_s": 0.02},
            "driver": {"faults": [{"kind": "interlock_open", "at_s": 0.0, "duration_s": 0.1}]},
        },
    )
    log = tmp_path / "run.mcap"
    done = run_hilrt(str(cfg), "--log", str(log), "--quiet")
    assert done.returncode == 0, done.stderr
    data = read_mcap(log)
    t = data["ticks"]
    assert len(t["tick"]) == round(0.3 * RATE) + 1  # every tick and the stop record
    assert np.all(t["supervisor_state"] == sv.DISARMED)
    assert np.all(t["current_cmd_a"] == 0.0) and np.all(t["output_scale"] == 0.0)
    sup_msgs = [e["message"] for e in data["events"] if e.get("event") == "supervisor"]
    assert not [m for m in sup_msgs if "->" in m], sup_msgs  # no transition at all
    refused = [m for m in sup_msgs if "arm" in m and "interlock open" in m]
    assert len(refused) == 1, sup_msgs
    line = next(x for x in done.stdout.splitlines() if x.startswith("supervisor ticks:"))
    assert line.endswith("final state DISARMED"), line


def test_the_stop_record_after_a_safety_stop_carries_the_fault_state(tmp_path):
    """A state-norm fault latched between ticks with ``on_fault: stop``: the log's last
    record (the stop record) says FAULT, as the summary's final state does."""
    cfg = write_config(
        tmp_path,
        {
            "loop": {"duration_s": 0.5, "free_run": True},
            "supervisor": {
                "start": "armed",
                "ramp_s": 0.01,
                "on_fault": "stop",
                "limits": {"state_norm_max": 1e-12},
            },
        },
    )
    log = tmp_path / "run.mcap"
    done = run_hilrt(str(cfg), "--log", str(log), "--quiet")
    assert done.returncode == 3, done.stderr
    line = next(x for x in done.stdout.splitlines() if x.startswith("supervisor ticks:"))
    assert line.endswith("final state FAULT (latched: state_norm)"), line
    t = read_mcap(log)["ticks"]
    n = len(t["tick"]) - 1  # ticks run; the last record is the stop record
    assert 0 < n < round(0.5 * RATE)
    assert int(t["tick"][-1]) == n and int(t["valid_mask"][-1]) == 0  # the stop record
    assert int(t["supervisor_state"][-1]) == sv.FAULT
    assert float(np.abs(t["current_cmd_a"][-1]).max()) == 0.0
