"""The loop in-process: resonance reduction on the simulated plant against the exact
sampled closed loop, sensor faults (0 A, held controller state, events, safe stop),
the overrun policy with a driver whose read is really slow, stop requests."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
from loop_support import (
    CONTROLLER_5KHZ,
    PLANT_UNDAMPED,
    read_mcap,
    write_config,
)

from hilrt.drivers.sim import SimDriver
from hilrt.rt.core.controller import Amplifier, DiscreteController
from hilrt.rt.core.loop import (
    FAULT_SENSOR,
    STOP_DONE,
    STOP_OVERRUNS,
    STOP_SENSORS,
    STOP_SIGNAL,
    Loop,
    Prepared,
    prepare,
)
from hilrt.rt.driver.interface import DaqDriver, DriverContext, DriverState, between_ticks_by
from hilrt.rt.formats import logschema as ls
from hilrt.rt.formats.runconfig import RunConfig, load_run_config
from hilrt.rt.formats.ssfile import load_controller, load_plant, zero_controller
from hilrt.rt.run.session import execute
from hilrt.tools.cli.main import main

PERIOD_S = 2e-4


def _cfg(folder: Path, changes: dict) -> RunConfig:
    """The bench demo with ``changes``, written to folder/run.yaml and loaded (its text is
    what the log embeds)."""
    return load_run_config(write_config(folder, {"live": {"enabled": False}, **changes}))


# ---------------------------------------------------------------- resonance reduction


def _exact_z_peak(controller) -> tuple[float, float]:
    """Max over 5-100 Hz of |payload z / base z| of rt.sampled.closed_loop."""
    from hilrt.rt.core.sampled import closed_loop

    if controller is None:  # controller off: a zero-order controller with D = 0
        controller = zero_controller(PERIOD_S)
    cl = closed_loop(load_plant(PLANT_UNDAMPED), controller)
    A, B, C, D = (np.asarray(m) for m in (cl.A, cl.B, cl.C, cl.D))
    out = list(cl.output_labels).index("payload_accel_z")
    inp = list(cl.input_labels).index("base_accel_z")
    f = np.geomspace(5.0, 100.0, 6000)
    h = np.array(
        [
            abs(
                C[out]
                @ np.linalg.solve(np.exp(2j * np.pi * fk * cl.dt) * np.eye(len(A)) - A, B[:, inp])
                + D[out, inp]
            )
            for fk in f
        ]
    )
    return float(h.max()), float(f[h.argmax()])


def test_hinf_reduces_the_z_resonance_by_its_design_target(tmp_path):
    """Log sweep 11-18 Hz over 35 s (0.2 Hz/s at the 14.3 Hz mode, below the 0.6 B^2 of
    docs/analysis.md) at 0.5 m/s^2, on the undamped plant: mode off vs the H-inf loop."""
    from hilrt.tools.analysis.report import analyze_log
    from hilrt.tools.analysis.runlog import load_run

    sweep = {
        "type": "sweep",
        "f0_hz": 11.0,
        "f1_hz": 18.0,
        "law": "log",
        "duration_s": 35.0,
        "amplitude_mps2": 0.5,
        "axis": "z",
    }
    peaks = {}
    for mode in ("off", "active"):
        log = tmp_path / f"{mode}.mcap"
        cfg = _cfg(
            tmp_path,
            {
                "supervisor": {"start": "disarmed"} if mode == "off" else "<delete>",
                "driver": {"excitation": sweep},
                "log": {"path": str(log)},
            },
        )
        cfg.free_run, cfg.duration_s = True, 35.0
        result = execute(cfg, status=False)
        assert result.stop_reason == STOP_DONE and result.log["finished"]
        run = load_run(log, progress=False)
        if mode == "off":  # controller loaded but off: every command 0 A
            t = run.ticks
            assert not t["current_cmd_a"].any() and not t["force_cmd_n"].any()
            assert np.all(t["mode"] == 0)
        else:
            assert max(result.saturations) == 0  # linear: the exact closed loop applies
        rep = analyze_log(run, kind="sweep")
        peaks[mode] = rep.row("z").amplitude_mps2
    exact_off, f_off = _exact_z_peak(None)
    exact_on, _ = _exact_z_peak(load_controller(CONTROLLER_5KHZ))
    assert 11.0 < f_off < 18.0
    reduction = 20 * math.log10(peaks["off"] / peaks["active"])
    exact_reduction = 20 * math.log10(exact_off / exact_on)
    print(f"z peaks {peaks}, reduction {reduction:.2f} dB (exact {exact_reduction:.2f} dB)")
    from hilrt.rt.formats.yamlio import load_yaml_mapping
    from hilrt.rt.paths import PLATFORM_FILE
    from hilrt.tools.design.margins import parse_requirements

    target = parse_requirements(load_yaml_mapping(PLATFORM_FILE), None)
    assert reduction >= target.z_reduction_design_target_db, (reduction, peaks)
    assert abs(reduction - exact_reduction) < 0.7, (reduction, exact_reduction)
    for mode, exact in (("off", exact_off), ("active", exact_on)):
        assert abs(20 * math.log10(peaks[mode] / (0.5 * exact))) < 0.5, (mode, peaks[mode])


# ---------------------------------------------------------------- sensor faults


FAULTS = [
    {"at_s": 0.1, "channel": "leg2_accel", "kind": "nan", "duration_s": 0.01},
    {"at_s": 0.3, "channel": 3, "kind": "stale", "duration_s": 0.004},
    {"at_s": 0.35, "channel": "payload_accel_z", "kind": "nan", "duration_s": 0.01},
]
BAD = np.r_[np.arange(500, 550), np.arange(1500, 1520)]


def _reference_forces(cf, leg: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """x[k+1] = A x + B y, u = C x + D y on good ticks; on bad ticks u = 0, x held."""
    x = np.zeros(cf.n_states)
    out = np.zeros_like(leg)
    skip = np.zeros(len(leg), dtype=bool)
    skip[bad] = True
    for k in range(len(leg)):
        if skip[k]:
            continue
        out[k] = cf.C @ x + cf.D @ leg[k]
        x = cf.A @ x + cf.B @ leg[k]
    return out


def test_sensor_faults_give_zero_amps_held_state_events_and_counts(tmp_path, capsys):
    log = tmp_path / "f.mcap"
    cfg = write_config(tmp_path, {"driver": {"faults": FAULTS}})
    rc = main(["run", str(cfg), "--free-run", "--duration", "0.5", "--log", str(log), "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "sensor-fault ticks: 70, driver-fault ticks: 0" in out
    data = read_mcap(log)
    t = data["ticks"]
    n = 2500
    fault = t["fault_code"][:n]
    assert np.array_equal(np.flatnonzero(fault), BAD)
    assert np.all(fault[BAD] == FAULT_SENSOR)
    assert not t["current_cmd_a"][BAD].any() and not t["force_cmd_n"][BAD].any()
    # the payload channel is not feedback: its NaN is logged, the controller keeps going
    payload_nan = np.arange(1750, 1800)
    assert np.isnan(t["payload_accel_mps2"][payload_nan, 2]).all()
    assert not fault[payload_nan].any()
    cf = load_controller(CONTROLLER_5KHZ)
    leg = np.nan_to_num(t["leg_accel_mps2"][:n])
    ref = _reference_forces(cf, leg, BAD)
    assert np.abs(t["force_cmd_n"][:n] - ref).max() <= 1e-9
    assert np.abs(t["force_cmd_n"][BAD[-1] + 1 :][:100]).max() > 0  # running again after
    ev = [e for e in data["events"] if e["event"] in ("fault", "invalid_channels", "fault_cleared")]
    assert [(e["event"], e["iarg"]) for e in ev] == [
        ("fault", FAULT_SENSOR),
        ("invalid_channels", 1 << 1),
        ("fault_cleared", FAULT_SENSOR),
        ("fault", FAULT_SENSOR),
        ("invalid_channels", 1 << 3),
        ("fault_cleared", FAULT_SENSOR),
    ]
    assert all(e["level"] == ls.LEVEL_ERROR for e in ev if e["event"] == "fault")
    stats = data["summary"].statistics
    assert stats.message_count > n


def test_sensor_stop_after_n_bad_ticks_exit_3_finished_log(tmp_path, capsys):
    log = tmp_path / "s.mcap"
    faults = [{"at_s": 0.1, "channel": "leg1_accel", "kind": "stale", "duration_s": 1.0}]
    cfg = write_config(tmp_path, {"driver": {"faults": faults}, "loop": {"sensor_stop_after": 20}})
    rc = main(["run", str(cfg), "--free-run", "--duration", "2", "--log", str(log), "--quiet"])
    out = capsys.readouterr().out
    assert rc == 3
    assert "stopped: sensor faults in a row after 520 ticks" in out
    data = read_mcap(log)
    assert data["summary"] is not None
    t = data["ticks"]
    assert np.array_equal(t["tick"], np.arange(521))  # 520 computed + the stop record
    assert not t["current_cmd_a"][500:].any() and t["mode"][-1] == 0
    stop = [e for e in data["events"] if e["event"] == "run_stop"]
    assert stop[0]["iarg"] == 520 and stop[0]["farg"] == STOP_SENSORS


# ---------------------------------------------------------------- overrun policy


class SlowSim(DaqDriver):
    """The real sim driver behind a read() that sleeps 1 ms (5 periods at 5 kHz)."""

    name = "slow-sim"

    def __init__(self, inner: SimDriver, sleep_s: float):
        super().__init__({})
        self.inner, self.sleep_s = inner, sleep_s
        self.writes = 0
        self.deactivated = False

    def on_configure(self):
        self.inner.configure(self.context)

    def on_activate(self):
        self.inner.activate()

    def read(self, reading, tick, t_ns):
        if self.sleep_s:  # time.sleep(0) is still a system call (tens of us when loaded)
            time.sleep(self.sleep_s)
        self.inner.read(reading, tick, t_ns)

    def write(self, command, tick, t_ns):
        self.writes += 1
        self.inner.write(command, tick, t_ns)

    def on_deactivate(self):
        self.deactivated = True
        self.inner.deactivate()

    def on_close(self):
        self.inner.close()


def _prepared(tmp_path, driver: DaqDriver, **cfg_fields) -> Prepared:
    cf = load_controller(CONTROLLER_5KHZ)
    cfg = RunConfig(
        source=None,
        base_dir=tmp_path,
        text="",
        rate_hz=5000.0,
        controller_path=CONTROLLER_5KHZ,
        driver={"name": driver.name},
        priority=None,
        lock_memory=False,
        **cfg_fields,
    )
    ctrl = DiscreteController(cf, cfg.period_ns)
    amp = Amplifier(cf.saturation.force_constant_n_per_a, cf.saturation.current_limit_a)
    return Prepared(cfg, cf, ctrl, amp, driver)


SLOW_CONTEXT = DriverContext(period_ns=200_000)


def _sim() -> SimDriver:
    return SimDriver(
        {
            "plant": str(PLANT_UNDAMPED),
            "force_constant_n_per_a": 4.95,
            "excitation": {"type": "sine", "frequency_hz": 14.0, "amplitude_mps2": 0.5},
        }
    )


def test_overrun_policy_stop_ends_the_run_at_zero_amps(tmp_path):
    drv = SlowSim(_sim(), sleep_s=0.001)
    drv.configure(SLOW_CONTEXT)
    parts = _prepared(
        tmp_path, drv, overrun_policy="stop", overrun_stop_after=3, overrun_grace_s=0.0
    )
    result = Loop(parts).run(5.0)
    assert result.stop_reason == STOP_OVERRUNS
    assert result.overruns >= 3
    assert result.ticks == drv.writes and result.ticks < 10
    assert drv.deactivated and drv.inner.state is DriverState.INACTIVE
    assert not drv.inner.plant.force_n.any()  # 0 A held by the plant from now on


def test_overrun_policy_skip_counts_and_keeps_going(tmp_path):
    drv = SlowSim(_sim(), sleep_s=0.001)
    drv.configure(SLOW_CONTEXT)
    parts = _prepared(tmp_path, drv, overrun_policy="skip", overrun_grace_s=0.0)
    result = Loop(parts).run(0.02)  # 100 ticks of 200 us, each 1 ms long
    assert result.stop_reason == STOP_DONE and result.ticks == 100
    assert result.overruns >= 4 * 100 - 10  # >= 4 missed deadlines per 1 ms tick
    assert 100 - 10 <= result.overrun_cycles <= 100  # but one late tick each
    assert np.all(result.latency_ns >= 0) and len(result.compute_ns) == 100
    assert np.median(result.compute_ns) >= 1_000_000  # the sleep is inside the body


class SlowEvery(SlowSim):
    """:class:`SlowSim` slow on every ``every``-th tick only (the rest on time)."""

    name = "slow-every"

    def __init__(self, inner: SimDriver, sleep_s: float, every: int):
        super().__init__(inner, sleep_s)
        self.every = every

    def read(self, reading, tick, t_ns):
        if tick % self.every == 0:
            time.sleep(self.sleep_s)
        self.inner.read(reading, tick, t_ns)


def test_overrun_events_come_one_per_interval_and_the_records_count_every_one(tmp_path):
    """A body made 1 ms slow (5 periods) on every 25th tick of a logged run: the overrun
    events are one per status interval with overruns (never one per late tick), their
    counts add up to every missed deadline, and each matches the tick record it was raised
    on (whose cumulative count is exact tick by tick)."""
    from hilrt.rt.run.session import open_log

    drv = SlowEvery(_sim(), sleep_s=0.001, every=25)
    drv.configure(SLOW_CONTEXT)
    log_path = tmp_path / "run.mcap"
    parts = _prepared(
        tmp_path, drv, overrun_grace_s=0.0, status_interval_s=0.02, log_path=str(log_path)
    )
    log = open_log(parts.config, parts)
    try:
        result = Loop(parts, log).run(0.2)  # 1000 ticks, status every 100
    finally:
        log.stop()
    assert result.ticks == 1000 and result.overrun_cycles >= 1000 // 25
    data = read_mcap(log_path)
    ticks, t_log = data["ticks"], data["tick_log_time_ns"]
    events = [e for e in data["events"] if e["event"] == "overrun"]
    assert 1 <= len(events) <= 1000 // 100 + 1 < result.overrun_cycles
    counts = [e["iarg"] for e in events]
    assert all(n > 0 for n in counts)
    assert sum(counts) == result.overruns == int(ticks["overruns"][-1])
    for e, total in zip(events, np.cumsum(counts), strict=True):
        t = e["timestamp"]["sec"] * 1_000_000_000 + e["timestamp"]["nsec"]
        (at,) = np.flatnonzero(t_log == t)[:1]
        assert int(ticks["overruns"][at]) == total
        assert f"overruns: {e['iarg']} deadlines missed" in e["message"]
    assert max(e["farg"] for e in events) >= 0.001 - PERIOD_S  # a 1 ms body, one period


# ---------------------------------------------------------------- stop requests, no log


def test_request_stop_from_status_ends_at_the_next_check(tmp_path):
    cfg = _cfg(tmp_path, {"log": {"enabled": False}})
    cfg.free_run = True
    parts = prepare(cfg)

    def status(loop):
        if loop.ticks >= 5000:
            loop.request_stop(STOP_SIGNAL)

    result = Loop(parts, None, status).run(None)
    assert result.stop_reason == STOP_SIGNAL
    assert result.ticks == 5000  # status runs every 0.5 s = 2500 ticks
    assert len(result.compute_ns) == 5000 and np.all(result.compute_ns > 0)
    assert parts.driver.state is DriverState.INACTIVE  # deactivated, not yet closed


def test_prepare_builds_nothing_active(tmp_path):
    cfg = _cfg(tmp_path, {"log": {"enabled": False}})
    parts = prepare(cfg)
    assert parts.controller is not None and parts.driver.state is DriverState.INACTIVE
    assert parts.driver.attachments() == {"plant.yaml": PLANT_UNDAMPED.resolve()}
    # the amplifier facts come from the controller file, also for the sim driver
    assert parts.amplifier.limit_a == 0.42 and parts.driver.force_constant_n_per_a == 4.95
    assert parts.driver.context.current_limit_a == 0.42
    assert parts.driver.context.base_dir == cfg.base_dir and parts.driver.source == cfg.source


def test_timing_arrays_are_the_last_ticks_in_order_past_the_ring(tmp_path):
    """70 000 ticks (the compute ring holds 65 536): result.compute_ns is the logged
    compute_ns of the last 65 536 ticks, oldest first, and latency_ns has one per tick."""
    log = tmp_path / "t.mcap"
    cfg = _cfg(tmp_path, {"log": {"path": str(log)}})
    cfg.free_run = True
    cfg.duration_s = 70_000 / cfg.rate_hz
    result = execute(cfg, status=False)
    assert result.ticks == 70_000
    logged = read_mcap(log)["ticks"]["compute_ns"][: result.ticks]
    assert np.array_equal(result.compute_ns, logged[-(1 << 16) :])
    assert len(result.latency_ns) == 1 << 16


class SlowSimStepping(SlowSim):
    """SlowSim with the sim's between-ticks step, counting the loop's calls of it."""

    name = "slow-sim-stepping"

    def __init__(self, inner: SimDriver, sleep_s: float):
        super().__init__(inner, sleep_s)
        self.steps = 0

    def between_ticks(self):
        self.steps += 1
        self.inner.between_ticks()


def test_the_between_ticks_step_runs_after_every_timely_tick_and_never_after_a_late_one(
    tmp_path,
):
    """The driver's background step runs in the slack of exactly the ticks that used less
    than a quarter of their period (wake-up latency + body, as the loop recorded them) and
    never after a late one (a 1 ms body at 5 kHz)."""
    quick = SlowSimStepping(_sim(), sleep_s=0.0)
    quick.configure(SLOW_CONTEXT)
    result = Loop(_prepared(tmp_path, quick, free_run=True)).run(0.2)  # 1000 ticks
    used_ns = result.latency_ns + result.compute_ns  # per tick: wake-up latency + body
    assert result.ticks == 1000 == len(used_ns)
    by = between_ticks_by(200_000)
    assert by == 50_000  # a quarter of the 5 kHz period
    assert quick.steps == np.count_nonzero(used_ns < by) > 900
    slow = SlowSimStepping(_sim(), sleep_s=0.001)
    slow.configure(SLOW_CONTEXT)
    result = Loop(_prepared(tmp_path, slow, overrun_grace_s=0.0)).run(0.12)
    assert result.ticks > 0 and result.overruns > 0
    assert slow.steps == 0  # every tick's body is 1 ms: no slack, no step
