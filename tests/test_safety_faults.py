"""Safety faults: a non-finite controller
output, a reload that raises something other than InputError, a driver that raises, and
the reported output step of a reload that cannot be bumpless."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from loop_support import CONTROLLER_5KHZ, write_config

from hilrt.rt.core import loop as loop_mod
from hilrt.rt.core import tick_path
from hilrt.rt.core.controller import DiscreteController
from hilrt.rt.errors import InputError
from hilrt.rt.formats.logread import read_log
from hilrt.rt.formats.runconfig import load_run_config
from hilrt.rt.formats.ssfile import INPUT_BOUND_MPS2, load_controller, parse_controller
from hilrt.rt.run.session import EXIT_SAFETY_STOP, execute, exit_status


def _cfg(tmp_path: Path, changes: dict | None = None, duration_s: float = 0.2):
    log = tmp_path / "run.mcap"
    base = {"log": {"path": str(log)}, "live": {"enabled": False}}  # no port shared with others
    cfg = load_run_config(write_config(tmp_path, {**base, **(changes or {})}))
    cfg.free_run, cfg.duration_s = True, duration_s
    return cfg, log


def _patch_prepare(monkeypatch, change) -> None:
    """``execute`` builds its parts through loop.prepare: ``change(parts)`` edits them."""
    real = loop_mod.prepare

    def prepare(cfg):
        parts = real(cfg)
        change(parts)
        return parts

    monkeypatch.setattr(loop_mod, "prepare", prepare)


def _override(driver, name: str, wrap) -> None:
    """Replace the driver's ``read`` or ``write`` by ``wrap(inner, obj, tick, t_ns)``: a
    subclass, as the driver shadows these on the instance at each lifecycle step."""
    cls = type(driver)
    inner = getattr(cls, name)

    def method(self, obj, tick, t_ns):
        wrap(lambda *a: inner(self, *a), obj, tick, t_ns)

    driver.__class__ = type(cls.__name__, (cls,), {name: method})


def _record_writes(parts) -> list[np.ndarray]:
    """Every current the driver is handed while enabled, copied."""
    written: list[np.ndarray] = []

    def write(inner, command, tick, t_ns):
        if command.enable:
            written.append(command.current_a.copy())
        inner(command, tick, t_ns)

    _override(parts.driver, "write", write)
    return written


class NaNAt(DiscreteController):
    """The real controller, but its force is NaN on step ``bad`` (counted from the first)."""

    def __init__(self, cf, period_ns, bad: int):
        super().__init__(cf, period_ns)
        self.bad, self.steps = bad, 0

    def step(self, y, u_out):
        super().step(y, u_out)
        self.steps += 1
        if self.steps == self.bad:
            u_out[2] = math.nan


def test_nan_force_never_reaches_the_amplifiers(tmp_path, monkeypatch):
    cfg, log = _cfg(tmp_path)
    holder = {}

    def change(parts):
        parts.controller = NaNAt(parts.controller_file, cfg.period_ns, bad=5)
        holder["w"] = _record_writes(parts)

    _patch_prepare(monkeypatch, change)
    result = execute(cfg, status=False)
    writes = holder["w"]
    assert writes, "the controller never drove the legs"
    assert all(np.all(np.isfinite(c)) for c in writes)
    assert result.output_fault_ticks == 1
    assert result.final_state == "FAULT" and result.fault_cause == "state_norm"
    data = read_log(log)
    faults = [e for e in data.events if e.get("event") == "fault"]
    assert faults and faults[0]["iarg"] == loop_mod.FAULT_OUTPUT
    ticks = data.ticks
    bad = np.flatnonzero(ticks["fault_code"] == loop_mod.FAULT_OUTPUT)
    assert len(bad) == 1
    assert not ticks["current_cmd_a"][bad[0] :].any()  # 0 A that tick and after (FAULT)
    assert np.all(np.isfinite(ticks["current_cmd_a"]))


def _controller_data() -> dict:
    return yaml.safe_load(CONTROLLER_5KHZ.read_text())


@pytest.mark.parametrize(("key", "factor"), [("B", 1e307), ("C", 1e300), ("D", 1e305)])
def test_validator_refuses_gains_that_overflow_for_bounded_inputs(key, factor):
    data = _controller_data()
    data[key] = (np.array(data[key]) * factor).tolist()
    # every entry is finite, and |eig A| < 1 still
    assert np.all(np.isfinite(np.array(data[key])))
    with pytest.raises(InputError, match="overflow a float"):
        parse_controller(data, "ctrl.yaml")


def test_validator_accepts_the_shipped_controller_and_bounds_its_output():
    cf = load_controller(CONTROLLER_5KHZ)
    # independent: simulate the worst-sign input (bang-bang at the bound) for 2000 ticks
    x = np.zeros(cf.n_states)
    peak = 0.0
    rng = np.random.default_rng(0)
    for _ in range(2000):
        y = INPUT_BOUND_MPS2 * np.sign(rng.standard_normal(6))
        peak = max(peak, float(np.max(np.abs(cf.C @ x + cf.D @ y))))
        x = cf.A @ x + cf.B @ y
    assert math.isfinite(peak) and peak < 1e300


def test_reload_of_an_undecodable_file_is_rejected_and_the_loop_goes_on(tmp_path, monkeypatch):
    ctrl = tmp_path / "ctrl.yaml"
    ctrl.write_bytes(CONTROLLER_5KHZ.read_bytes())
    cfg, log = _cfg(tmp_path, {"controller": str(ctrl)}, duration_s=0.4)

    def change(parts):
        def read(inner, reading, tick, t_ns):
            if tick == 200:
                ctrl.write_bytes(b"\xff\xfe\x00binary \x80\x81")
                loop_ref["loop"].request_reload()
            if tick == 600:
                ctrl.write_bytes(CONTROLLER_5KHZ.read_bytes())
                loop_ref["loop"].request_reload()
            inner(reading, tick, t_ns)

        _override(parts.driver, "read", read)

    loop_ref = {}
    real_init = loop_mod.Loop.__init__

    def init(self, *a, **k):
        real_init(self, *a, **k)
        loop_ref["loop"] = self

    monkeypatch.setattr(loop_mod.Loop, "__init__", init)
    _patch_prepare(monkeypatch, change)
    result = execute(cfg, status=False)
    assert result.stop_reason == loop_mod.STOP_DONE and result.ticks == 2000
    names = [e.get("event") for e in read_log(log).events]
    assert names.count("controller_rejected") == 1
    assert "controller_reloaded" in names


@pytest.mark.parametrize("where", ["read", "write"])
def test_driver_exception_is_a_driver_fault_and_a_safety_stop(tmp_path, monkeypatch, where):
    cfg, log = _cfg(tmp_path)

    def change(parts):
        def broken(inner, obj, tick, t_ns):
            if tick == 100:
                raise RuntimeError("bus gone")
            inner(obj, tick, t_ns)

        _override(parts.driver, where, broken)

    _patch_prepare(monkeypatch, change)
    result = execute(cfg, status=False)
    assert result.stop_reason == loop_mod.STOP_EXCEPTION
    assert exit_status(result) == EXIT_SAFETY_STOP
    assert result.ticks == 100 and result.driver_fault_ticks == 1
    data = read_log(log)
    ev = {e.get("event"): e for e in data.events}
    assert ev["fault"]["iarg"] == loop_mod.FAULT_DRIVER_EXCEPTION
    assert ev["run_stop"]["farg"] == loop_mod.STOP_EXCEPTION
    assert data.ticks["tick"][-1] == 100 and not data.ticks["current_cmd_a"][-1].any()
    assert result.log["finished"]


def _static_gain(tmp_path: Path, gain: float) -> Path:
    data = _controller_data()
    n_out = len(data["outputs"])
    data["A"], data["B"], data["C"] = [], [], []
    data["D"] = (gain * np.eye(n_out, len(data["inputs"]))).tolist()
    path = tmp_path / "static.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_static_gain_reload_reports_the_measured_step(tmp_path, monkeypatch):
    ctrl = _static_gain(tmp_path, 2.0)
    cfg, log = _cfg(tmp_path, {"controller": str(ctrl)}, duration_s=0.3)
    loop_ref = {}
    real_init = loop_mod.Loop.__init__

    def init(self, *a, **k):
        real_init(self, *a, **k)
        loop_ref["loop"] = self

    def change(parts):
        def read(inner, reading, tick, t_ns):
            if tick == 1000:
                _static_gain(tmp_path, -3.0)
                loop_ref["loop"].request_reload()
            inner(reading, tick, t_ns)

        _override(parts.driver, "read", read)

    monkeypatch.setattr(loop_mod.Loop, "__init__", init)
    _patch_prepare(monkeypatch, change)
    result = execute(cfg, status=False)
    assert result.stop_reason == loop_mod.STOP_DONE
    data = read_log(log)
    ev = [e for e in data.events if str(e.get("event", "")).startswith("controller_reloaded")]
    assert len(ev) == 1 and ev[0]["event"] == "controller_reloaded_jump", ev
    # independent: the old gain (2) and the new one (-3) on the logged sample of the tick after
    k = int(np.flatnonzero(data.ticks["tick"] == 1001)[0])
    y = data.ticks["leg_accel_mps2"][k]
    expected = float(np.max(np.abs(-3.0 * y - 2.0 * y)))
    assert expected > 0.0
    assert ev[0]["farg"] == pytest.approx(expected, rel=1e-9)
    assert data.ticks["force_cmd_n"][k] == pytest.approx(-3.0 * y, rel=1e-12)
    assert not any(e.get("event") == "controller_reloaded" for e in data.events)


def test_nan_force_from_the_compiled_step_never_reaches_the_amplifiers(tmp_path, monkeypatch):
    """The compiled per-tick step (rt/core/kernel.c) has its own output guard: a controller state
    turned NaN after the 5th driven tick gives a NaN force on the next, which must be 0 A,
    FAULT_OUTPUT that tick, and a latched FAULT, as on the Python path."""
    cfg, log = _cfg(tmp_path)
    holder: dict = {"driven": 0}
    real_choose = tick_path.choose

    def choose(loop):
        out = real_choose(loop)
        holder["tick_kernel"] = loop.tick_kernel
        return out

    monkeypatch.setattr(tick_path, "choose", choose)

    def change(parts):
        ctrl = parts.controller
        written = holder["w"] = []

        def write(inner, command, tick, t_ns):
            if command.enable:
                written.append(command.current_a.copy())
                holder["driven"] += 1
                if holder["driven"] == 5:  # both state buffers: whichever holds x[k+1]
                    _, v, w, _ = ctrl.kernel_view()
                    v.fill(math.nan)
                    w.fill(math.nan)
            inner(command, tick, t_ns)

        _override(parts.driver, "write", write)

    _patch_prepare(monkeypatch, change)
    result = execute(cfg, status=False)
    if holder.get("tick_kernel") is None:
        pytest.skip("the compiled tick step is not available here (no C compiler)")
    writes = holder["w"]
    assert len(writes) == 5 and all(np.all(np.isfinite(c)) for c in writes)
    assert result.output_fault_ticks == 1
    assert result.final_state == "FAULT" and result.fault_cause == "state_norm"
    ticks = read_log(log).ticks
    bad = np.flatnonzero(ticks["fault_code"] == loop_mod.FAULT_OUTPUT)
    assert len(bad) == 1
    assert not ticks["current_cmd_a"][bad[0] :].any()  # 0 A that tick and after (FAULT)
    assert np.all(np.isfinite(ticks["current_cmd_a"])) and np.all(np.isfinite(ticks["force_cmd_n"]))
