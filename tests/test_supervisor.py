"""Scenarios of the safety supervisor: soft start, category-1 stop, category-0 faults,
reset, the interlock guard, the per-state tick counts, no allocation."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from loop_support import CONTROLLER_5KHZ

from hilrt.rt.core import supervisor as sv
from hilrt.rt.core.controller import Amplifier, DiscreteController
from hilrt.rt.formats.ssfile import load_controller

PERIOD_NS = 200_000
T_S = PERIOD_NS * 1e-9


def make(**kw) -> tuple[sv.Supervisor, list[sv.Record]]:
    records: list[sv.Record] = []
    sup = sv.Supervisor(
        PERIOD_NS, notify=lambda k, c, v: records.append(sv.Record(k, *sv.unpack(c), v)), **kw
    )
    return sup, records


def test_soft_start_stays_inside_the_envelope_and_has_no_step_at_its_end():
    """The commanded current while ARMING never exceeds (t / ramp_s) times the unramped
    controller's output for the same measurements; the scale is continuous into ACTIVE."""
    cf = load_controller(CONTROLLER_5KHZ)
    ramp_s = 0.0507  # not a whole number of ticks: R = round(ramp_s / T)
    ramped = DiscreteController(cf, PERIOD_NS)
    free = DiscreteController(cf, PERIOD_NS)
    amp = Amplifier(cf.saturation.force_constant_n_per_a, cf.saturation.current_limit_a)
    sup, records = make(ramp_s=ramp_s, on_start=ramped.reset)
    rng = np.random.default_rng(3)
    force, free_force, current = np.zeros(6), np.zeros(6), np.zeros(6)
    k_req = 37
    scales, currents, unramped = [], [], []
    for k in range(k_req + 400):
        if k == k_req:
            assert sup.event(k, sv.ARM) == sv.TRANSITION
        y = rng.normal(0.0, 0.5, 6)
        s = sup.step(k, True, 0, 0)
        if k >= k_req:
            free.step(y, free_force)  # the same filter, started at the same tick, unscaled
        if sup.running:
            ramped.step(y, force)
            force *= s
            amp.convert(force, current)
        else:
            current[:] = 0.0
        scales.append(s)
        currents.append(current.copy())
        unramped.append(free_force * amp.inv_km)
    n_ramp = round(ramp_s / T_S)
    t = (np.arange(len(scales)) - k_req + 1) * T_S  # time since arming, end of each tick
    envelope = np.clip(t / (n_ramp * T_S), 0.0, 1.0)
    currents, unramped = np.array(currents), np.array(unramped)
    arming = (np.arange(len(scales)) >= k_req) & (envelope < 1.0)
    assert arming.sum() == n_ramp - 1
    assert np.all(
        np.abs(currents[arming]) <= envelope[arming, None] * np.abs(unramped[arming]) + 1e-12
    )
    assert np.abs(currents[arming]).max() > 0.0  # the controller did drive the legs
    assert np.all(currents[:k_req] == 0.0)
    # no step: the scale rises by 1/R per tick at most, also into ACTIVE
    d = np.diff(scales)
    assert d.max() <= 1.0 / n_ramp + 1e-12 and d.min() >= 0.0
    assert scales[-1] == 1.0 and sup.state == sv.ACTIVE
    ramp_done = [r for r in records if r.event == sv.RAMP_DONE]
    assert ramp_done[0].tick == k_req + n_ramp - 1


@pytest.mark.parametrize("stop_ramp_s", [0.0, 0.0002, 0.0123, 0.5])
@pytest.mark.parametrize("from_state", ["ACTIVE", "ARMING"])
def test_category1_stop_reaches_0_a_within_stop_ramp_plus_one_tick(stop_ramp_s, from_state):
    sup, records = make(ramp_s=0.02, stop_ramp_s=stop_ramp_s)
    sup.event(0, sv.ARM)
    n_arm = 300 if from_state == "ACTIVE" else 40  # ARMING: scale 0.4 at the request
    prev = 0.0
    for k in range(n_arm):
        prev = sup.step(k, True, 0, 0)
    assert sv.STATE_NAMES[sup.state] == from_state
    k_req = n_arm  # the request arrives between tick n_arm-1 and tick n_arm
    sup.event(k_req, sv.DISARM)
    k = k_req
    trace = []
    while True:
        s = sup.step(k, True, 0, 0)
        trace.append(s)
        if s == 0.0:
            break
        assert k - k_req < 10_000
        k += 1
    # time from the request (at most one period before tick k_req) to the 0 A tick
    assert (k - k_req) * T_S <= stop_ramp_s + T_S + 1e-12
    assert (k - k_req + 1) * T_S <= stop_ramp_s + T_S + 1e-12
    assert sup.state == sv.DISARMED
    assert all(b <= a for a, b in zip([prev, *trace], trace, strict=False))  # monotone
    n_stop = round(stop_ramp_s / T_S)
    if n_stop:
        # the ramp falls at 1/S per tick: no faster than the configured stop
        assert max(a - b for a, b in zip([prev, *trace], trace, strict=False)) <= 1 / n_stop + 1e-12
    names = [(sv.STATE_NAMES[r.old], sv.STATE_NAMES[r.new]) for r in records[-2:]]
    assert names == [(from_state, "STOPPING"), ("STOPPING", "DISARMED")]


FAULT_INPUTS = ("interlock_open", "sensor_loss", "saturation_held", "state_norm", "overruns")


@pytest.mark.parametrize("state", sv.STATE_NAMES)
@pytest.mark.parametrize("cause", [*FAULT_INPUTS, "logger_dead", "disk_low"])
def test_a_fault_in_any_state_gives_0_in_the_same_tick(state, cause):
    sup, records = make(
        ramp_s=0.1, stop_ramp_s=0.1, calibrate_s=0.01, sensor_loss_s=0.001, saturation_s=0.001
    )
    n_loss = round(0.001 / T_S)
    k = 0
    if state != "DISARMED":
        sup.event(k, sv.ARM)
    steps = {
        "DISARMED": 1,
        "CALIBRATING": 5,
        "ARMING": 100,
        "ACTIVE": 600,
        "STOPPING": 600,
        "FAULT": 600,
    }[state]
    for _ in range(steps):
        sup.step(k, True, 0, 0)
        k += 1
    if state == "STOPPING":
        sup.event(k, sv.DISARM)
        for _ in range(10):
            sup.step(k, True, 0, 0)
            k += 1
    if state == "FAULT":
        sup.event(k, sv.OVERRUNS)
    assert sv.STATE_NAMES[sup.state] == state
    ev = sv.EVENT_NAMES.index(cause)
    expect_fault = sv.TABLE[sup.state][ev] == "FAULT"
    before = sup.scale
    if cause == "interlock_open":
        scale = sup.step(k, False, 0, 0)
    elif cause == "sensor_loss":
        for _ in range(n_loss - 1):  # the loop writes 0 A on these ticks itself
            sup.step(k, True, 1, 0)
            k += 1
        scale = sup.step(k, True, 1, 0)
    elif cause == "saturation_held":
        for _ in range(n_loss - 1):
            sup.step(k, True, 0, 1)
            k += 1
        scale = sup.step(k, True, 0, 1)
    else:  # detected by the loop during tick k, handed in before the output is computed
        sup.event(k, ev)
        scale = sup.step(k, True, 0, 0)
    if expect_fault:
        assert scale == 0.0 and sup.state == sv.FAULT
        if state != "FAULT":
            assert sup.cause == ev and records[-1].tick == k
    if state in ("ARMING", "ACTIVE", "STOPPING"):
        assert expect_fault and before > 0.0


def test_sensor_loss_counts_consecutive_ticks_only():
    sup, _ = make(sensor_loss_s=0.002)  # 10 ticks
    sup.event(0, sv.ARM)
    k = 0
    for _ in range(20):
        sup.step(k, True, 0, 0)
        k += 1
    for _ in range(5):  # 9 bad, 1 good, 9 bad: never 10 in a row
        for _ in range(9):
            sup.step(k, True, 3, 0)
            k += 1
        sup.step(k, True, 0, 0)
        k += 1
    assert sup.state == sv.ACTIVE
    for _ in range(10):
        sup.step(k, True, 3, 0)
        k += 1
    assert sup.state == sv.FAULT and sup.cause == sv.SENSOR_LOSS and sup.cause_value == 3.0


def test_fault_is_latched_and_reset_never_arms():
    sup, _ = make(ramp_s=0.0)
    sup.event(0, sv.ARM)
    sup.step(0, True, 0, 0)
    assert sup.state == sv.ACTIVE
    assert sup.step(1, False, 0, 0) == 0.0
    for k in range(2, 500):  # interlock closes again, sensors fine: still latched
        assert sup.step(k, True, 0, 0) == 0.0
    assert sup.state == sv.FAULT and sup.cause == sv.INTERLOCK_OPEN
    assert sup.event(500, sv.ARM) == sv.REFUSED
    assert "reset first" in sv.REASON_TEXT[sup.last_reason]
    assert sup.event(500, sv.RESET) == sv.TRANSITION
    for k in range(500, 1500):
        assert sup.step(k, True, 0, 0) == 0.0
    assert sup.state == sv.DISARMED and sup.cause == -1
    # the first cause stays the latched one when others follow
    sup.event(1500, sv.ARM)
    sup.step(1500, True, 0, 0)
    sup.event(1501, sv.OVERRUNS)
    sup.event(1501, sv.LOGGER_DEAD)
    assert sup.cause == sv.OVERRUNS


def test_arming_with_the_interlock_open_is_refused_with_a_clear_message():
    sup, records = make()
    sup.step(0, False, 0, 0)
    assert sup.state == sv.DISARMED  # an open interlock while disarmed is only noted
    assert records[-1].outcome == sv.NOTED and records[-1].event == sv.INTERLOCK_OPEN
    assert sup.event(1, sv.ARM) == sv.REFUSED
    assert sup.last_reason == sv.REASON_INTERLOCK_OPEN
    text = sv.describe(sv.pack(*records[-1][1:6]), 0.0)
    assert text == "arm refused in DISARMED: interlock open: close it, then arm"
    for k in range(1, 100):
        assert sup.step(k, False, 0, 0) == 0.0
    sup.step(100, True, 0, 0)
    assert sup.event(101, sv.ARM) == sv.TRANSITION


def test_state_tick_counts_match_the_recorded_trace():
    sup, _ = make(ramp_s=0.01, stop_ramp_s=0.004, calibrate_s=0.002)
    rng = np.random.default_rng(11)
    trace = []
    for k in range(6000):
        r = rng.random()
        if r < 0.002:
            sup.event(k, sv.ARM)
        elif r < 0.003:
            sup.event(k, sv.DISARM)
        elif r < 0.0035:
            sup.event(k, sv.RESET)
        closed = r <= 0.9985
        sup.step(k, closed, 0, 0)
        trace.append(sup.state)
    counts = np.bincount(trace, minlength=sv.N_STATES)
    got = sup.ticks_in(6000)
    # a transition inside step(k) makes k count for the new state, as the trace shows
    assert got == [int(c) for c in counts]
    assert sum(got) == 6000
    assert min(got) > 0  # the random walk visited every state


def test_calibration_out_of_bounds_refuses_to_arm():
    verdicts = [(False, 0.07), (True, 0.001)]
    sup, records = make(calibrate_s=0.001, ramp_s=0.0, calibration_check=lambda: verdicts.pop(0))
    sup.event(0, sv.ARM)
    for k in range(5):
        assert sup.step(k, True, 0, 0) == 0.0
    assert sup.state == sv.CALIBRATING
    sup.step(5, True, 0, 0)  # five samples at 0 A: the verdict
    assert sup.state == sv.DISARMED
    assert "calibration out of bounds" in sv.describe(sv.pack(*records[-1][1:6]), 0.07)
    sup.event(6, sv.ARM)
    for k in range(6, 12):
        sup.step(k, True, 0, 0)
    assert sup.state == sv.ACTIVE and sup.scale == 1.0


def test_step_allocates_nothing_lasting():
    sup, _ = make(ramp_s=0.5, stop_ramp_s=0.5)
    sup.event(0, sv.ARM)
    k = 0
    for _ in range(10):
        sup.step(k, True, 0, 0)
        k += 1
    before = sys.getallocatedblocks()
    for _ in range(20_000):  # ARMING (slow path), then ACTIVE (fast path)
        sup.step(k, True, 0, 0)
        k += 1
    assert sup.state == sv.ACTIVE
    sup.event(k, sv.DISARM)
    for _ in range(3000):
        sup.step(k, True, 0, 0)
        k += 1
    assert sup.state == sv.DISARMED
    assert sys.getallocatedblocks() - before < 50


def test_zero_ramps_reproduce_the_old_on_off_behaviour():
    sup, _ = make(ramp_s=0.0, stop_ramp_s=0.0)
    sup.event(0, sv.ARM)
    assert sup.step(0, True, 0, 0) == 1.0  # full output in the very first tick
    sup.event(1, sv.DISARM)
    assert sup.step(1, True, 0, 0) == 0.0 and sup.state == sv.DISARMED
    assert math.isinf(sup._inv_stop)
