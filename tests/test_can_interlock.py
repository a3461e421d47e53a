"""The CAN interlock: the rig's HILRT_STATUS frame on python-can's virtual bus, decoded into
``Reading.interlock_closed``; its counter and timeout fail safe; in a full `hilrt run` the
rig opening the interlock faults the supervisor in the tick of the frame, 0 A reaches the
rig from that tick on, and the fault stays latched.

Which tick a level is seen in is a property of content, so those tests run the driver in
lockstep with the rig (a free run's context: every answer waited for, the interlock timer
in simulated time) and hold exactly at any load; the real-time timer is checked with
bounds that hold however late the machine makes the rig."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from can_support import (
    DBC,
    PERIOD_NS,
    RecordingRig,
    can_run_config,
    context,
    controller_k_m,
    driver_config,
    make_driver,
    make_rig,
    new_channel,
    stewart_rig,
    synthetic_plant,
)
from loop_support import read_mcap

from hilrt.drivers.can import CanDriver
from hilrt.drivers.can.dbc import load_layout
from hilrt.drivers.can.faults import RigFault
from hilrt.drivers.can.harness import run_ticks
from hilrt.rt.core import supervisor as sv
from hilrt.rt.errors import InputError
from hilrt.rt.formats.runconfig import load_run_config
from hilrt.rt.run.session import execute


def _rig_and_driver(faults, *, free_run=True, **extra):
    """A rig with ``faults`` and a driver on a fresh channel; by default in lockstep."""
    ch = new_channel()
    rig = make_rig(ch, synthetic_plant(), faults=faults)
    rig.start_thread()
    return rig, make_driver(ch, free_run=free_run, **extra)


def _levels(drv: CanDriver, n: int, pace_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Interlock level and read-start time (ns) of n ticks."""
    closed = np.zeros(n, dtype=bool)
    t = np.zeros(n, dtype=np.int64)

    def cmd(k, reading, command):
        closed[k] = reading.interlock_closed
        command.zero()
        if pace_s:
            time.sleep(pace_s)

    t[:] = run_ticks(drv, n, cmd).timestamp_ns
    return closed, t


def test_interlock_opens_in_the_tick_of_the_frame_and_closes_again():
    rig, drv = _rig_and_driver([RigFault("interlock_open", at_tick=6, ticks=4)])
    try:
        closed, _ = _levels(drv, 16)
    finally:
        drv.close()
        rig.close()
    want = np.ones(16, dtype=bool)
    want[6:10] = False
    assert closed.tolist() == want.tolist()
    # the rig's status period (10 ms) is shorter than the tests' 50 ms SYNC: one per SYNC
    assert drv.counters["status_frames"] == 16
    assert drv.counters["status_stale"] == drv.counters["status_timeouts"] == 0


def test_interlock_open_from_the_schedule_lasts_to_the_end_by_default():
    assert RigFault("interlock_open", at_tick=3).active(10**9)
    assert not RigFault("drop", at_tick=3).active(4)  # other kinds: one tick


@pytest.mark.parametrize("kind", ["status_silence", "status_stale"])
def test_missing_or_repeated_status_opens_after_the_timeout(kind):
    """Frames stop (or repeat their counter) from tick 3: the level stays as last seen
    until the timeout, then open. In lockstep the timer runs in simulated time: the last
    fresh frame is read at tick 2 (time 3 periods), so the interlock is closed while
    (k + 1 - 3) periods <= the timeout and open from the next tick to the end."""
    timeout_s, n = 0.2, 14
    rig, drv = _rig_and_driver([RigFault(kind, at_tick=3, ticks=10**6)], interlock_timeout_s=0.2)
    try:
        closed, _ = _levels(drv, n)
    finally:
        drv.close()
        rig.close()
    first_open = 3 + round(timeout_s * 1e9 / PERIOD_NS)  # tick 7: 5 periods > 0.2 s
    want = np.arange(n) < first_open
    assert closed.tolist() == want.tolist()
    assert drv.counters["status_timeouts"] == 1
    assert drv.counters["status_frames"] == 3  # ticks 0..2
    assert drv.counters["status_stale"] == (n - 3 if kind == "status_stale" else 0)
    assert drv.counters["lockstep_timeouts"] == 0


def test_in_real_time_a_silent_status_opens_on_the_monotonic_clock():
    """Real time: the last status frame (answer to SYNC 2) is read no earlier than tick 2's
    read started, so the interlock can open only once the timeout has passed since t[2];
    it opens once, and stays open. The ticks are paced so the timeout passes well before
    the end even when the load delays that frame."""
    timeout_s, n = 0.2, 20
    rig, drv = _rig_and_driver(
        [RigFault("status_silence", at_tick=3, ticks=10**6)],
        free_run=False,
        interlock_timeout_s=timeout_s,
    )
    try:
        closed, t = _levels(drv, n, pace_s=0.03)
    finally:
        drv.close()
        rig.close()
    assert closed.any()
    first_open = int(np.flatnonzero(closed)[-1]) + 1
    assert first_open < n - 1 and not closed[first_open:].any()  # open to the end
    assert t[first_open + 1] - t[2] > timeout_s * 1e9  # seen by the end of that tick's read
    assert drv.counters["status_timeouts"] == 1
    assert drv.counters["status_frames"] == 3  # ticks 0..2


def test_no_status_frame_yet_means_open():
    rig, drv = _rig_and_driver([RigFault("status_silence", at_tick=0, ticks=10**6)], free_run=False)
    try:
        closed, _ = _levels(drv, 3)
    finally:
        drv.close()
        rig.close()
    assert not closed.any()
    assert drv.counters["status_frames"] == 0


def _dbc_without_status(tmp_path: Path) -> Path:
    text = DBC.read_text()
    keep = [
        line
        for line in text.splitlines()
        if "HILRT_STATUS" not in line
        and " 400 " not in line
        and not line.startswith(" SG_ interlock_closed")
        and not line.startswith(" SG_ status_counter")
    ]
    p = tmp_path / "nostatus.dbc"
    p.write_text("\n".join(keep) + "\n")
    return p


def test_a_layout_without_status_frame_has_no_interlock(tmp_path):
    dbc = _dbc_without_status(tmp_path)
    assert load_layout(dbc, current_limit_a=0.42).status is None
    ch = new_channel()
    rig = make_rig(ch, synthetic_plant(), dbc=dbc)
    rig.start_thread()
    drv = make_driver(ch, dbc=str(dbc))
    try:
        closed, _ = _levels(drv, 3)
        assert drv.describe()["interlock"] == "none"
        assert drv.budget.periodic == ()
    finally:
        drv.close()
        rig.close()
    assert closed.all()


def test_status_frame_without_cycle_time_refused(tmp_path):
    text = DBC.read_text().replace('BA_ "GenMsgCycleTime" BO_ 400 10;\n', "")
    p = tmp_path / "nocycle.dbc"
    p.write_text(text)
    with pytest.raises(InputError) as e:
        load_layout(p, current_limit_a=0.42)
    assert str(e.value).startswith(f"{p}: message HILRT_STATUS: needs its cycle time")


def test_interlock_timeout_shorter_than_a_status_cycle_refused():
    d = CanDriver(driver_config(new_channel(), interlock_timeout_s=0.05))
    with pytest.raises(InputError) as e:
        d.configure(context(PERIOD_NS))  # 10 ms status cycle + 50 ms period > 0.05 s
    assert str(e.value).startswith("run.yaml: driver.interlock_timeout_s: 0.05 s is shorter")
    assert d._bus is None


# ---------------------------------------------------------------- the full loop

RATE_HZ = 1000
K_OPEN = 300
N = 600


def test_interlock_open_at_the_rig_faults_in_that_tick_zero_amps_latched(tmp_path):
    channel = new_channel()
    rig = stewart_rig(
        RecordingRig,
        channel,
        RATE_HZ,
        controller_k_m(),
        faults=[RigFault("interlock_open", at_tick=K_OPEN)],
    )
    cfg, log = can_run_config(
        tmp_path,
        channel,
        loop={"rate_hz": RATE_HZ, "duration_s": N / RATE_HZ, "free_run": True},
        supervisor={"start": "armed", "ramp_s": 0.05, "stop_ramp_s": 0.05},
    )
    rig.start_thread()
    try:
        execute(load_run_config(cfg), False)
    finally:
        rig.close()
    t = read_mcap(log)["ticks"]
    run = t["tick"] < N
    state, cur, fault = t["supervisor_state"][run], t["current_cmd_a"][run], t["fault_code"][run]
    # A free run steps in lockstep with the rig (the driver waits for each answer): no
    # tick misses a frame, however loaded the machine. The status frame goes out first in
    # the rig's answer to SYNC K_OPEN, so the supervisor latches FAULT in tick K_OPEN.
    assert not fault.any()
    k_f = K_OPEN
    assert not (state[:K_OPEN] == sv.FAULT).any()
    assert state[K_OPEN - 1] == sv.ACTIVE
    assert np.all(state[k_f:] == sv.FAULT)  # latched to the end
    assert np.all(cur[k_f:] == 0.0)
    assert np.abs(cur[:K_OPEN]).max() > 0.0
    events = read_mcap(log)["events"]
    msgs = [e["message"] for e in events if e.get("event") == "supervisor"]
    assert "ACTIVE -> FAULT: interlock_open" in msgs
    # what the amplifier received: currents before, 0 A and enable off from K_OPEN on
    got = rig.commands_by_tick()
    assert any(en.all() and np.abs(c).max() > 0.0 for k, (c, en) in got.items() if k < K_OPEN)
    # lockstep: the rig took each tick's commands before it answered the next SYNC
    assert all(k in got for k in range(k_f, N - 1))
    after = [got[k] for k in range(k_f, N) if k in got]
    assert all(not en.any() and not c.any() for c, en in after)
