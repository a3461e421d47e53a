"""CAN driver against the rig simulator over python-can's real virtual bus, real cantools.

The rig runs in a thread of the test process (the virtual bus is in-process only). What is
about content - readings against independent references, which tick a fault lands on, what
the amplifier got - runs the driver in lockstep (a free run's context), so it holds exactly
however loaded the machine. What is about the real-time deadline (a bad or missing frame is
validity, not a bus fault; bus-off and recovery) runs with the deadline and asserts what
holds whatever the load makes late: every frame counted once, every missing frame a counted
hole, every valid channel the rig's own sample of that tick, 0 A on every fault tick.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from can_support import (
    DBC,
    K_M,
    PERIOD_NS,
    REPO,
    TOL,
    SlowRig,
    assert_counted_and_safe,
    context,
    current_sequence,
    excitation,
    make_driver,
    make_rig,
    new_channel,
    settle,
    synthetic_plant,
)

from hilrt.drivers.can import CanDriver
from hilrt.drivers.can.bus import open_bus
from hilrt.drivers.can.dbc import load_layout
from hilrt.drivers.can.faults import RigFault
from hilrt.drivers.can.harness import run_ticks
from hilrt.drivers.sim.plant import DiscretePlant
from hilrt.rt.core.sampled import N_EXOGENOUS
from hilrt.rt.driver.interface import (
    FAULT_BUS_ERROR,
    FAULT_BUS_OFF,
    FAULT_NONE,
    Command,
    DriverContext,
    LifecycleError,
    Reading,
)
from hilrt.rt.errors import InputError
from hilrt.rt.formats.ssfile import load_plant


def direct_run(plant, currents: np.ndarray) -> np.ndarray:
    """Independent reference: DiscretePlant stepped by hand under the same excitation."""
    period_s = PERIOD_NS * 1e-9
    dp = DiscretePlant(plant, period_s)
    base = excitation(period_s).generate(len(currents))
    w = np.zeros(N_EXOGENOUS)
    out = np.zeros((len(currents), 12))
    for k in range(len(currents)):
        w[:3] = base[k]
        y = dp.sample(w)
        out[k, :9] = y[:9]
        out[k, 9:] = base[k]
        dp.advance(K_M * currents[k])
    return out


def feed(currents):
    def fn(k, reading, command):
        command.current_a[:] = currents[k]
        command.enable = True

    return fn


def _rig_and_driver(channel, faults=(), **driver_kw):
    rig = make_rig(channel, synthetic_plant(), faults=[RigFault(**f) for f in faults])
    rig.start_thread()
    return rig, make_driver(channel, **driver_kw)


@pytest.fixture
def rig_and_driver(request, can_channel):
    """(rig, driver) on a fresh virtual channel, the driver on its real-time deadline;
    ``request.param`` = rig faults."""
    rig, drv = _rig_and_driver(can_channel, request.param, reopen_after_s=0.001, reopen_max_s=0.004)
    yield rig, drv
    drv.deactivate()
    drv.close()
    rig.close()


@pytest.fixture
def lockstep_rig_and_driver(request, can_channel):
    """(rig, driver) as :func:`rig_and_driver`, the driver in lockstep with the rig (each
    read waits up to 1 s for the whole answer)."""
    rig, drv = _rig_and_driver(can_channel, request.param, free_run=True, free_run_timeout_s=1.0)
    yield rig, drv
    drv.deactivate()
    drv.close()
    rig.close()


def run_case(plant, n):
    ch = new_channel()
    rig = make_rig(ch, plant)
    rig.start_thread()
    drv = make_driver(ch, free_run=True)
    try:
        currents = current_sequence(n)
        log = run_ticks(drv, n, feed(currents))
    finally:
        drv.deactivate()
        drv.close()
        rig.close()
    return log, currents, drv


def test_readings_equal_direct_plant_run_within_quantization():
    plant = synthetic_plant()
    log, currents, drv = run_case(plant, 300)
    ref = direct_run(plant, currents)
    assert np.abs(ref).max() > 0.2  # the comparison sees real motion...
    assert np.abs(ref).max() < 10.0  # ...inside the DBC range
    assert log.valid.all() and (log.fault == FAULT_NONE).all()
    err = np.abs(log.values - ref)
    assert err.max() <= TOL, (
        f"worst error {err.max()} m/s^2 at {np.unravel_index(err.argmax(), err.shape)}"
    )
    # and the quantization is really there (not a float passthrough)
    assert err.max() > 1e-6
    assert drv.counters["frames_ok"] == 3 * 300
    assert drv.counters["missing_frames"] == drv.counters["lockstep_timeouts"] == 0


def _slow_rig(channel: str, plant, **kw) -> SlowRig:
    period_s = PERIOD_NS * 1e-9
    return SlowRig(
        open_bus({"interface": "virtual", "channel": channel}, "test"),
        load_layout(DBC, current_limit_a=0.42),
        plant,
        period_s=period_s,
        force_constant_n_per_a=K_M,
        excitation=excitation(period_s),
        **kw,
    )


SLOW = {3, 9}
"""Ticks the slow rig answers 1.5 periods late (0.6 period past the 0.9-period deadline);
it then answers the next SYNC at once, within that tick's deadline."""


@pytest.mark.parametrize("free_run", [True, False])
def test_a_late_rig_is_waited_for_in_a_free_run_and_counted_in_real_time(free_run):
    """Free run: the driver waits for the late answers, every reading is the hand-stepped
    plant's. Real time: each late cycle (and any other the loaded machine makes late) is
    3 missing frames counted, its channels invalid; the late frames are dropped as stale
    the next tick; every complete tick is exact."""
    plant, n = synthetic_plant(), 14
    ch = new_channel()
    rig = _slow_rig(ch, plant, slow_ticks=SLOW, delay_s=1.5 * PERIOD_NS * 1e-9)
    rig.start_thread()
    drv = make_driver(ch, free_run=free_run, free_run_timeout_s=5.0)
    currents = current_sequence(n)
    try:
        log = run_ticks(drv, n, feed(currents))
        assert_counted_and_safe(log, drv, rig)
    finally:
        drv.close()
        rig.close()
    ref = direct_run(plant, currents)
    late = np.isin(np.arange(n), sorted(SLOW))
    complete = log.valid.all(axis=1)
    if free_run:
        assert complete.all()
    else:
        assert not complete[late].any()
        assert drv.counters["stale_counter"] >= 3 * len(SLOW)
    assert (log.fault == FAULT_NONE).all()
    assert np.abs(log.values[complete] - ref[complete]).max() <= TOL
    assert drv.counters["lockstep_timeouts"] == 0
    assert rig.counters["sync_gaps"] == 0  # every SYNC reached the rig, in order


def test_a_silent_rig_in_a_free_run_is_one_timeout_fault_then_the_deadline():
    """The rig stops answering at tick AT for 3 SYNCs: the first waits the timeout and is a
    bus fault; the next two wait only the real-time deadline (missing, invalid); the first
    complete cycle after them restores lockstep, so every later answer is waited for again,
    the one 1.5 periods late included. (Until that cycle the deadline applies, which the
    load may make the rig miss: those are counted holes, not faults.)"""
    plant, n, at, slow = synthetic_plant(), 14, 4, 12
    ch = new_channel()
    rig = _slow_rig(
        ch,
        plant,
        slow_ticks={slow},
        delay_s=1.5 * PERIOD_NS * 1e-9,
        faults=[RigFault("silence", at_tick=at, ticks=3)],
    )
    rig.start_thread()
    drv = make_driver(ch, free_run=True, free_run_timeout_s=1.0)
    try:
        log = run_ticks(drv, n, feed(current_sequence(n)))
        assert_counted_and_safe(log, drv, rig)
    finally:
        drv.close()
        rig.close()
    want_fault = np.full(n, FAULT_NONE)
    want_fault[at] = FAULT_BUS_ERROR
    assert log.fault.tolist() == want_fault.tolist()
    assert drv.counters["lockstep_timeouts"] == 1
    complete = log.valid.all(axis=1)
    assert complete[:at].all() and not log.valid[at : at + 3].any()
    back = at + 3 + int(np.argmax(complete[at + 3 :]))
    assert back < slow and complete[back:].all()  # lockstep again, the late tick waited for
    # the timeout tick's read waited the timeout
    t = log.timestamp_ns
    assert t[at + 1] - t[at] >= 1.0e9


def test_readings_equal_sim_driver():
    from hilrt.drivers.sim import SimDriver

    plant = synthetic_plant(seed=4)
    log, currents, _ = run_case(plant, 200)
    from can_support import EXCITATION

    sim = SimDriver(
        {"plant": plant, "force_constant_n_per_a": K_M, "excitation": EXCITATION, "seed": 0}
    )
    sim.configure(context())
    sim.activate()
    ref = run_ticks(sim, 200, feed(currents))
    sim.deactivate()
    assert np.abs(log.values - ref.values).max() <= TOL


@pytest.mark.skipif(
    not (REPO / "config/plants/stewart_undamped.yaml").is_file(),
    reason="config/plants/stewart_undamped.yaml not generated in this checkout",
)
def test_readings_equal_direct_run_stewart_undamped():
    plant = load_plant(REPO / "config/plants/stewart_undamped.yaml")
    log, currents, _ = run_case(plant, 150)
    ref = direct_run(plant, currents)
    inside = np.abs(ref) < 16.0
    assert inside.all(), "reference leaves the DBC range; the comparison would be meaningless"
    assert np.abs(log.values - ref).max() <= TOL


@pytest.mark.parametrize("lockstep_rig_and_driver", [()], indirect=True)
def test_rig_applies_commands_with_enable(lockstep_rig_and_driver):
    """Lockstep: each read returns once the rig has answered, so it has taken the commands
    sent before that SYNC."""
    rig, drv = lockstep_rig_and_driver
    reading, command = Reading(), Command()
    k = 0

    def read():
        nonlocal k
        drv.read(reading, k, drv.context.clock_ns())
        k += 1

    def write():
        drv.write(command, k - 1, drv.context.clock_ns())

    read()
    command.current_a[:] = [0.1, -0.2, 0.3, -0.4, 0.41, 0.0]
    command.enable = True
    write()
    read()  # the rig handles frames in order: commands before this SYNC
    assert np.allclose(rig.current_a, command.current_a, atol=1e-5)
    assert rig.enabled.all()
    command.enable = False
    write()
    read()
    assert not rig.enabled.any() and not rig.current_a.any()
    command.current_a[:] = 3.0  # beyond the 0.42 A limit: clipped, counted
    command.enable = True
    write()
    read()
    assert np.allclose(rig.current_a, 0.42, atol=1e-5)
    assert drv.counters["commands_clipped"] == 1
    command.current_a[2] = np.nan
    write()
    read()
    assert not rig.enabled.any() and not rig.current_a.any()
    assert drv.counters["bad_command"] == 1
    command.current_a[:] = 0.1
    write()
    read()
    assert rig.enabled.all()
    drv.deactivate()  # sends 0 A, disabled
    read()  # reading stays allowed while inactive
    assert not rig.enabled.any() and not rig.current_a.any()
    with pytest.raises(LifecycleError):
        write()  # an enabled command after deactivate is refused
    read()
    assert not rig.enabled.any()


@pytest.mark.parametrize(
    ("context_limit_a", "section_limit_a", "clip_a"),
    [(0.3, 0.42, 0.3), (0.42, 0.25, 0.25), (0.3, None, 0.3)],
)
def test_clip_is_the_lower_of_controller_and_section_limits(
    context_limit_a, section_limit_a, clip_a
):
    """The controller file's limit (the context's) clips; the section may only lower it."""
    from can_support import driver_config

    ch = new_channel()
    rig = make_rig(ch, synthetic_plant())
    rig.start_thread()
    cfg = driver_config(ch)
    if section_limit_a is None:
        del cfg["current_limit_a"]
    else:
        cfg["current_limit_a"] = section_limit_a
    drv = CanDriver(cfg)
    try:
        drv.configure(
            DriverContext(period_ns=PERIOD_NS, current_limit_a=context_limit_a, free_run=True)
        )
        assert drv.current_limit_a == clip_a
        drv.activate()
        reading, command = Reading(), Command()
        command.enable = True
        command.current_a[:] = [3.0, -3.0, 0.1, -0.1, clip_a, 0.0]
        for k in range(2):
            t_ns = drv.context.clock_ns()
            drv.read(reading, k, t_ns)  # the second SYNC follows the first tick's commands
            drv.write(command, k, t_ns)
        want = np.clip(command.current_a, -clip_a, clip_a)
        np.testing.assert_allclose(rig.current_a, want, atol=1e-5)
        assert drv.counters["commands_clipped"] == 2  # two ticks with a clipped leg
    finally:
        drv.close()
        rig.close()


# ---------------------------------------------------------------- injected faults

N = 12
AT = 5


def _run(drv, n=N):
    return run_ticks(drv, n, feed(np.full((n, 6), 0.05)))


def _frame_channels(frame):
    return slice(4 * frame, 4 * frame + 4)  # shipped DBC: 4 channels per sensor frame


BAD_FRAMES = [
    ([{"kind": "drop", "at_tick": AT, "frame": 1}], "missing_frames", 1),
    ([{"kind": "bad_dlc", "at_tick": AT, "frame": 2}], "bad_dlc", 2),
    ([{"kind": "bad_payload", "at_tick": AT, "frame": 0}], "decode_error", 0),
    ([{"kind": "late", "at_tick": AT, "frame": 1}], "stale_counter", 1),
]
"""(rig faults, the counter the bad frame lands in, its sensor frame)."""
MALFORMED = ("bad_dlc", "decode_error")
"""Counters a frame lands in whenever it arrives; a drop or a late frame is counted in
``missing_frames`` / ``stale_counter``, which the load may add to."""


@pytest.mark.parametrize(
    ("rig_and_driver", "counter", "frame"), BAD_FRAMES, indirect=["rig_and_driver"]
)
def test_bad_frame_is_dropped_counted_and_channels_invalid(rig_and_driver, counter, frame):
    """Real time: the bad frame's channels are invalid on its tick, it is counted, and no
    tick is a bus fault (data faults are validity)."""
    rig, drv = rig_and_driver
    log = _run(drv)
    assert_counted_and_safe(log, drv, rig)
    assert rig.counters["faults_injected"] == 1
    assert not log.valid[AT, _frame_channels(frame)].any()
    assert (log.fault == FAULT_NONE).all()
    if counter in MALFORMED:
        assert drv.counters[counter] == 1
    else:
        assert drv.counters[counter] >= 1
    assert drv.counters["missing_frames"] >= 1  # the dropped frame left a hole


@pytest.mark.parametrize(
    ("lockstep_rig_and_driver", "counter", "frame"),
    BAD_FRAMES,
    indirect=["lockstep_rig_and_driver"],
)
def test_in_lockstep_a_bad_frame_invalidates_exactly_its_channels(
    lockstep_rig_and_driver, counter, frame
):
    """Lockstep, exact up to the fault: on its tick exactly the frame's channels are
    invalid and it is counted once; the good frame never comes, so the read waits out the
    timeout - a lockstep timeout, one bus-fault tick at 0 A."""
    rig, drv = lockstep_rig_and_driver
    log = _run(drv)
    assert_counted_and_safe(log, drv, rig)
    bad = np.zeros_like(log.valid[: AT + 1])
    bad[AT, _frame_channels(frame)] = True
    assert (log.valid[: AT + 1] == ~bad).all(), "exactly the frame's channels invalid"
    want = [FAULT_NONE] * AT + [FAULT_BUS_ERROR]
    assert log.fault[: AT + 1].tolist() == want
    assert drv.counters["lockstep_timeouts"] == 1
    if counter in MALFORMED:
        assert drv.counters[counter] == 1
    else:  # after the timeout the deadline applies until a complete cycle: may add to it
        assert drv.counters[counter] >= 1
    # the good ticks carry the rig's own samples
    assert np.abs(log.values[AT - 1] - rig.samples[AT - 1]).max() <= TOL


@pytest.mark.parametrize(
    "lockstep_rig_and_driver",
    [[{"kind": "duplicate", "at_tick": AT, "frame": 0}]],
    indirect=True,
)
def test_duplicate_frame_counted_and_ignored(lockstep_rig_and_driver):
    rig, drv = lockstep_rig_and_driver
    log = _run(drv)
    assert_counted_and_safe(log, drv, rig)
    # the copy follows the original on the bus, before the cycle's other frames
    assert drv.counters["duplicate"] == 1
    assert drv.counters["stale_counter"] == 0
    assert log.valid.all() and (log.fault == FAULT_NONE).all()


@pytest.mark.parametrize(
    "lockstep_rig_and_driver",
    [[{"kind": "out_of_order", "at_tick": AT, "ticks": 3}, {"kind": "unknown_id", "at_tick": AT}]],
    indirect=True,
)
def test_out_of_order_accepted_unknown_id_counted(lockstep_rig_and_driver):
    rig, drv = lockstep_rig_and_driver
    log = _run(drv)
    assert_counted_and_safe(log, drv, rig)
    assert log.valid.all() and (log.fault == FAULT_NONE).all()
    assert drv.counters["unknown_id"] == 1
    assert drv.counters["missing_frames"] == 0


@pytest.mark.parametrize(
    "rig_and_driver", [[{"kind": "silence", "at_tick": AT, "ticks": 2}]], indirect=True
)
def test_silence_marks_everything_invalid(rig_and_driver):
    """Real time: both silent ticks are all invalid and counted, not bus faults."""
    rig, drv = rig_and_driver
    log = _run(drv)
    assert_counted_and_safe(log, drv, rig)
    assert not log.valid[AT : AT + 2].any()
    assert drv.counters["missing_frames"] >= 2 * 3
    assert (log.fault == FAULT_NONE).all()


@pytest.mark.parametrize(
    "lockstep_rig_and_driver", [[{"kind": "error_frame", "at_tick": AT}]], indirect=True
)
def test_error_frame_faults_one_tick_and_commands_zero(lockstep_rig_and_driver):
    rig, drv = lockstep_rig_and_driver
    log = run_ticks(drv, N, feed(np.full((N, 6), 0.1)))
    assert_counted_and_safe(log, drv, rig)  # incl. 0 A, disabled, at the rig for tick AT
    assert np.flatnonzero(log.fault).tolist() == [AT]
    assert log.fault[AT] == FAULT_BUS_ERROR
    assert drv.counters["error_frames"] == 1
    got = rig.commands_by_tick()
    assert not got[AT][1].any() and got[AT + 1][1].all()  # the next tick enables again


@pytest.mark.parametrize(
    "rig_and_driver", [[{"kind": "bus_off", "at_tick": AT, "ticks": 4}]], indirect=True
)
def test_bus_off_faults_zero_amps_and_recovers(rig_and_driver):
    """Real time: the rig reports bus-off at SYNC AT, is silent (ignoring commands) through
    AT+3 and restarts at AT+4. The driver is bus-off from the tick it reads the report,
    through the restart, until the first clean complete tick; each of those ticks is
    counted and sends 0 A, disabled; then the rig gets the commands again. (Re-opening the
    bus drops what the old one held, so a load-delayed answer may be lost: the block's
    length depends on the load, its shape and counts do not.)"""
    rig, drv = rig_and_driver
    n = AT + 30
    log = run_ticks(drv, n, feed(np.full((n, 6), 0.2)))
    settle(drv, rig)  # the rig has taken the last tick's commands
    off = np.flatnonzero(log.fault == FAULT_BUS_OFF)
    first, last = int(off[0]), int(off[-1])
    assert off.tolist() == list(range(first, last + 1))  # one block
    assert first >= AT and last >= AT + 4 and last < n - 1
    assert (log.fault[:first] == FAULT_NONE).all() and (log.fault[last + 1 :] == FAULT_NONE).all()
    assert log.valid[last + 1].all()  # recovery is a clean complete tick
    assert drv.counters["bus_off"] == 1 and drv.counters["recoveries"] == 1
    assert drv.counters["bus_off_ticks"] == drv.counters["fault_ticks"] == len(off)
    assert drv.counters["restarted"] <= 1
    assert drv.counters["reopens"] >= 1  # back-off 1 ms < the 50 ms tick
    got = rig.commands_by_tick()
    assert all(not got[k][0].any() and not got[k][1].any() for k in off if k in got)
    cur, en = got[n - 1]
    assert en.all() and np.allclose(cur, 0.2, atol=1e-5)


def test_no_exception_when_bus_dies_under_the_driver(can_channel):
    rig, drv = _rig_and_driver(can_channel, reopen_after_s=60.0)  # no re-open in the test
    try:
        reading, command = Reading(), Command()
        drv.read(reading, 0, drv.context.clock_ns())
        drv._bus.shutdown()  # the adapter vanishes (unplugged USB, interface down)
        command.enable = True
        for k in range(1, 6):
            t_ns = drv.context.clock_ns()
            drv.read(reading, k, t_ns)
            drv.write(command, k, t_ns)
            assert reading.fault != FAULT_NONE
    finally:
        drv.close()
        rig.close()
    assert drv.counters["send_errors"] > 0
    assert drv.counters["bus_off"] == 1  # repeated send failures -> bus-off handling
    assert not reading.valid.any()


# ---------------------------------------------------------------- configure errors


def test_bus_that_cannot_open_is_one_input_error_line():
    for bus in (
        {"interface": "no_such_interface", "channel": "x", "bitrate": 1_000_000},
        {"interface": "socketcan", "channel": "nosuchcan7", "bitrate": 1_000_000},
    ):
        cfg = {"bus": bus, "dbc": str(REPO / "config/can/stewart.dbc")}
        drv = CanDriver(cfg)
        with pytest.raises(InputError) as e:
            drv.configure(context(1_000_000))
        msg = str(e.value)
        assert msg.startswith("run.yaml: driver.bus: cannot open ") and "\n" not in msg


def test_rate_over_budget_refused_with_arithmetic():
    ch = new_channel()
    drv = CanDriver(
        {
            "bus": {"interface": "virtual", "channel": ch, "bitrate": 1_000_000},
            "dbc": str(REPO / "config/can/stewart.dbc"),
        }
    )
    with pytest.raises(InputError) as e:
        drv.configure(context(200_000))  # 5 kHz
    msg = str(e.value)
    assert msg.startswith("run.yaml: rate: 5000 Hz loop does not fit the CAN bus")
    # 740 bits every cycle + the 65-bit status frame every 10 ms (GenMsgCycleTime)
    load = (740 * 5000 + 65 / 0.010) / 1e6
    max_rate = (0.8e6 - 65 / 0.010) / 740
    assert "740 bits" in msg and f"{100 * load:.1f} %" in msg
    assert f"max rate {max_rate:.0f} Hz" in msg
    assert drv._bus is None  # nothing opened
    ok = CanDriver(
        {
            "bus": {"interface": "virtual", "channel": ch, "bitrate": 1_000_000},
            "dbc": str(REPO / "config/can/stewart.dbc"),
        }
    )
    ok.configure(context(1_000_000))  # 1 kHz = 74 % fits
    assert ok.describe()["bits_per_cycle"] == 740
    ok.close()
    ok.close()  # never raises


@pytest.mark.parametrize(
    ("cfg", "field"),
    [
        ({"bus": {"interface": "virtual", "bitrate": 1e6}}, "driver.dbc"),
        ({"bus": {"channel": "x", "bitrate": 1e6}, "dbc": "a.dbc"}, "driver.bus.interface"),
        ({"bus": {"interface": "virtual"}, "dbc": "a.dbc"}, "driver.bus.bitrate"),
        (
            {"bus": {"interface": "virtual", "bitrate": 1e6}, "dbc": "a.dbc", "dbcc": 1},
            "driver.dbcc",
        ),
        (
            {
                "bus": {"interface": "virtual", "bitrate": 1e6},
                "dbc": "a.dbc",
                "deadline_fraction": 2,
            },
            "driver.deadline_fraction",
        ),
    ],
)
def test_bad_driver_config(cfg, field):
    drv = CanDriver(cfg)
    with pytest.raises(InputError) as e:
        drv.configure(context(1_000_000))
    assert str(e.value).startswith(f"run.yaml: {field}: ")
    assert drv._bus is None  # nothing opened


def test_dbc_path_relative_to_run_config_folder(tmp_path: Path):
    (tmp_path / "can").mkdir()
    (tmp_path / "can" / "x.dbc").write_bytes((REPO / "config/can/stewart.dbc").read_bytes())
    cfg = {
        "bus": {"interface": "virtual", "channel": new_channel(), "bitrate": 1_000_000},
        "dbc": "can/x.dbc",
    }
    drv = CanDriver(cfg)
    drv.configure(context(1_000_000, base_dir=tmp_path))
    assert drv.layout.path == str(tmp_path / "can" / "x.dbc")
    drv.close()
    with pytest.raises(InputError, match=r"driver\.dbc: DBC file .* not found"):
        CanDriver(cfg).configure(context(1_000_000, base_dir=tmp_path / "elsewhere"))


def test_self_test_rows_with_and_without_rig():
    """The self-test waits for the rig's whole answer (as a free run does), so its rows say
    whether the rig is there and speaks the DBC, whatever the load; the answer time is an
    info row beside the real-time deadline."""
    from can_support import driver_config

    ch = new_channel()
    rows = list(CanDriver.self_test(driver_config(ch, free_run_timeout_s=0.2), context()))
    assert [r[1] for r in rows] == ["ok", "ok", "fix", "fix"]  # nobody answers the SYNC
    assert rows[2][2].startswith("0/12 channels fresh")
    assert rows[3][2].startswith("no status frame")
    rig = make_rig(ch, synthetic_plant())
    rig.start_thread()
    try:
        rows = list(CanDriver.self_test(driver_config(ch, free_run_timeout_s=5.0), context()))
        rig.interlock_closed = False  # the e-stop pressed
        opened = list(CanDriver.self_test(driver_config(ch, free_run_timeout_s=5.0), context()))
        settle_rows = rig.counters["syncs"]
    finally:
        rig.close()
    names = ["can layout", "can budget", "can rig answers SYNC", "can answer time"]
    assert [r[0] for r in rows] == [*names, "can interlock"]
    assert [r[1] for r in rows] == ["ok", "ok", "ok", "info", "ok"]
    assert "12/12 channels fresh" in rows[2][2]
    assert rows[3][2].endswith(" ms (real-time deadline 45 ms)")  # 0.9 x 50 ms
    # default timeout: 3 x the longer of the status cycle (10 ms) and the period
    ms = f"{3 * max(0.010, PERIOD_NS * 1e-9) * 1e3:g}"
    assert rows[4][:3] == ("can interlock", "ok", f"closed (HILRT_STATUS, timeout {ms} ms)")
    assert opened[4][1:3] == ("fix", f"open (HILRT_STATUS, timeout {ms} ms)")
    assert settle_rows == 2  # one SYNC per self-test
    assert not rig.enabled.any()  # the self-test never enables the amplifiers
