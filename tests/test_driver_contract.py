"""The DAQ driver contract (hilrt.rt.driver.interface): lifecycle order, key checking, the context's
current limit reaching every registered driver, and the registry's built-in table."""

from __future__ import annotations

import sys
import types
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import yaml
from can_support import DBC, new_channel
from test_nidaq_config import config as nidaq_section

from hilrt.drivers.nidaq.config import parse_config
from hilrt.rt.core.loop import prepare
from hilrt.rt.driver import registry as driver_registry
from hilrt.rt.driver.interface import (
    Command,
    DaqDriver,
    DriverContext,
    DriverState,
    LifecycleError,
    Reading,
)
from hilrt.rt.driver.registry import BUILTIN_DRIVERS, available_drivers, driver_class
from hilrt.rt.errors import InputError
from hilrt.rt.formats.runconfig import load_run_config
from hilrt.rt.formats.ssfile import load_controller
from hilrt.rt.paths import CONFIG_DIR, PLANTS_DIR

CONTEXT = DriverContext(period_ns=1_000_000, source="run.yaml")
LIMIT_A = 0.37
"""A controller-file current limit unlike every default (0.42 A)."""


class Recorder(DaqDriver):
    """A driver that records its hook calls; ``fail`` names hooks that raise."""

    name = "recorder"
    CONFIG_KEYS = ("gain",)

    def __init__(self, config=None, fail=()):
        super().__init__(config or {})
        self.calls: list[str] = []
        self.fail = set(fail)

    def _hook(self, what: str) -> None:
        self.calls.append(what)
        if what in self.fail:
            raise RuntimeError(f"{what} failed")

    def on_configure(self):
        self._hook("configure")

    def on_activate(self):
        self._hook("activate")

    def on_deactivate(self):
        self._hook("deactivate")

    def on_close(self):
        self._hook("close")

    def read(self, reading, tick, t_ns):
        self.calls.append(f"read {tick}")

    def write(self, command, tick, t_ns):
        self.calls.append(f"write {tick}")


# ---------------------------------------------------------------- lifecycle


def test_calls_out_of_order_raise_lifecycle_error():
    drv, r, c = Recorder(), Reading(), Command()
    assert drv.state is DriverState.UNCONFIGURED
    with pytest.raises(LifecycleError, match="read"):
        drv.read(r, 0, 0)  # before configure
    with pytest.raises(LifecycleError, match="write"):
        drv.write(c, 0, 0)
    with pytest.raises(LifecycleError):
        drv.activate()
    with pytest.raises(LifecycleError):
        drv.context  # noqa: B018 - the property raises
    drv.configure(CONTEXT)
    assert drv.state is DriverState.INACTIVE and drv.context is CONTEXT
    with pytest.raises(LifecycleError):
        drv.configure(CONTEXT)  # twice
    drv.read(r, 0, 0)  # allowed once configured (outputs off)
    with pytest.raises(LifecycleError, match="write"):
        drv.write(c, 0, 0)  # before activate
    drv.activate()
    drv.read(r, 1, 0)
    drv.write(c, 1, 0)
    with pytest.raises(LifecycleError):
        drv.activate()  # twice
    drv.deactivate()
    with pytest.raises(LifecycleError):
        drv.write(c, 2, 0)  # after deactivate
    drv.read(r, 2, 0)
    drv.activate()  # a deactivated driver may run again
    drv.write(c, 3, 0)
    drv.close()
    with pytest.raises(LifecycleError):
        drv.read(r, 4, 0)  # after close
    with pytest.raises(LifecycleError):
        drv.activate()
    assert drv.calls == [
        "configure",
        "read 0",
        "activate",
        "read 1",
        "write 1",
        "deactivate",
        "read 2",
        "activate",
        "write 3",
        "deactivate",  # close deactivates first
        "close",
    ]


def test_deactivate_and_close_are_idempotent_and_never_raise():
    drv = Recorder(fail={"deactivate", "close"})
    drv.deactivate()  # unconfigured: nothing to do
    drv.configure(CONTEXT)
    drv.deactivate()  # inactive: on_deactivate is not called
    drv.activate()
    drv.deactivate()  # on_deactivate raises: swallowed, counted
    assert drv.state is DriverState.INACTIVE
    assert drv.counters["deactivate_errors"] == 1
    drv.deactivate()
    drv.activate()
    drv.close()  # deactivates (raises, counted), then on_close raises: counted
    drv.close()
    drv.deactivate()
    assert drv.state is DriverState.FINALIZED
    assert drv.calls == ["configure", "activate", "deactivate", "activate", "deactivate", "close"]
    assert drv.counters == {"deactivate_errors": 2, "close_errors": 1}
    never = Recorder(fail={"close"})
    never.close()  # never configured: no resources, on_close is not called
    never.close()
    assert never.calls == [] and never.state is DriverState.FINALIZED


def test_failed_configure_releases_and_stays_unconfigured():
    drv = Recorder(fail={"configure"})
    with pytest.raises(RuntimeError, match="configure failed"):
        drv.configure(CONTEXT)
    assert drv.state is DriverState.UNCONFIGURED and drv.calls == ["configure", "close"]
    with pytest.raises(LifecycleError):
        drv.read(Reading(), 0, 0)


def test_context_manager_closes_even_on_error():
    with Recorder() as drv:
        drv.configure(CONTEXT)
        drv.activate()
    assert drv.state is DriverState.FINALIZED and drv.calls[-2:] == ["deactivate", "close"]
    with pytest.raises(ValueError, match="inside"), Recorder() as other:
        other.configure(CONTEXT)
        other.activate()
        raise ValueError("inside")
    assert other.state is DriverState.FINALIZED and other.calls[-2:] == ["deactivate", "close"]


def test_unknown_key_refused_naming_it_and_name_is_dropped():
    drv = Recorder({"name": "recorder", "gain": 2})
    assert drv.config == {"gain": 2}
    drv.configure(CONTEXT)
    bad = Recorder({"gain": 2, "gian": 3})
    with pytest.raises(InputError) as err:
        bad.configure(CONTEXT)
    assert err.value.field == "driver.gian"
    assert str(err.value).startswith("run.yaml: driver.gian: unknown key (allowed: gain)")
    assert bad.state is DriverState.UNCONFIGURED and bad.calls == []  # refused before the hook
    with pytest.raises(InputError) as err:
        Recorder().configure(DriverContext(period_ns=0, source="run.yaml"))
    assert err.value.field == "period"


# ---------------------------------------------------------------- the controller's current limit


def _controller(tmp_path: Path, name: str) -> Path:
    """A copy of a shipped controller whose saturation.current_limit_a is LIMIT_A."""
    text = (CONFIG_DIR / "controllers" / name).read_text("utf-8")
    old = "current_limit_a: 0.42"
    assert text.count(old) == 1
    path = tmp_path / name
    path.write_text(text.replace(old, f"current_limit_a: {LIMIT_A}"), "utf-8")
    assert load_controller(path).saturation.current_limit_a == LIMIT_A
    return path


def _run_config(tmp_path: Path, controller: str, rate_hz: float, driver: dict):
    data = {
        "format": "hilrt.run/1",
        "controller": str(_controller(tmp_path, controller)),
        "loop": {"rate_hz": rate_hz},
        "driver": driver,
        "log": {"enabled": False},
    }
    path = tmp_path / "run.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), "utf-8")
    return load_run_config(path)


def _fake_nidaqmx(monkeypatch) -> list[np.ndarray]:
    """Install a stand-in nidaqmx whose AO writer records the volts it is given."""
    written: list[np.ndarray] = []
    root = types.ModuleType("nidaqmx")
    root.Task = mock.MagicMock
    root.constants = mock.MagicMock()
    root.errors = types.SimpleNamespace(
        DaqError=type("DaqError", (Exception,), {}),
        DaqWarning=type("DaqWarning", (Warning,), {}),
    )
    writer = mock.MagicMock()
    writer.write_one_sample.side_effect = lambda v, timeout=None: written.append(np.array(v))
    root.stream_readers = types.SimpleNamespace(AnalogMultiChannelReader=mock.MagicMock())
    root.stream_writers = types.SimpleNamespace(
        AnalogMultiChannelWriter=mock.MagicMock(return_value=writer)
    )
    for name in ("constants", "errors", "stream_readers", "stream_writers"):
        monkeypatch.setitem(sys.modules, f"nidaqmx.{name}", getattr(root, name))
    monkeypatch.setitem(sys.modules, "nidaqmx", root)
    monkeypatch.setattr("warnings.filterwarnings", lambda *a, **k: None)  # the fake's category
    return written


@pytest.mark.parametrize("name", available_drivers())
def test_every_driver_gets_the_controller_files_current_limit(name, tmp_path, monkeypatch):
    if name == "sim":
        section = {"name": "sim", "plant": str(PLANTS_DIR / "stewart_undamped.yaml")}
        cfg = _run_config(tmp_path, "hinf_5khz.yaml", 5000, section)
    elif name == "can":
        bus = {"interface": "virtual", "channel": new_channel(), "bitrate": 1_000_000}
        section = {"name": "can", "bus": bus, "dbc": str(DBC)}
        cfg = _run_config(tmp_path, "hinf_1khz.yaml", 1000, section)
    elif name == "nidaq":
        written = _fake_nidaqmx(monkeypatch)
        section = nidaq_section()
        del section["current_limit_a"]
        cfg = _run_config(tmp_path, "hinf_5khz.yaml", 5000, section)
    else:
        pytest.skip(f"{name}: an installed third-party driver (no test config here)")
    parts = prepare(cfg)
    try:
        assert parts.driver.name == name
        assert parts.driver.context.current_limit_a == LIMIT_A
        assert parts.driver.current_limit_a == LIMIT_A
        assert parts.amplifier.limit_a == LIMIT_A
        if name == "nidaq":  # the AO scaling clips at it: 10 A on every leg -> 0.37 A of volts
            assert parts.driver.ao_scaling.current_limit_a == LIMIT_A
            parts.driver.activate()
            command = Command()
            command.enable, command.current_a[:] = True, 10.0
            parts.driver.write(command, 0, 0)
            gain = np.array([ch.transconductance_a_per_v for ch in parts.driver.cfg.ao])
            np.testing.assert_allclose(written[-1] * gain, np.full(6, LIMIT_A), rtol=1e-12)
    finally:
        parts.driver.close()


@pytest.mark.parametrize(
    ("section_limit_a", "clip_a"), [(None, LIMIT_A), (1.0, LIMIT_A), (0.2, 0.2)]
)
def test_nidaq_section_limit_only_lowers_the_controller_limit(section_limit_a, clip_a):
    section = {k: v for k, v in nidaq_section().items() if k != "name"}
    section.pop("current_limit_a")
    if section_limit_a is not None:
        section["current_limit_a"] = section_limit_a
    context = DriverContext(period_ns=200_000, source="run.yaml", current_limit_a=LIMIT_A)
    cfg = parse_config(section, context)
    assert cfg.current_limit_a == clip_a
    drv = driver_class("nidaq")(section)
    drv._context = context  # the validation half of configure (no NI-DAQmx here)
    drv._parse()
    assert drv.current_limit_a == clip_a and drv.ao_scaling.current_limit_a == clip_a
    volts = np.zeros(6)
    drv.ao_scaling.apply(np.full(6, 10.0), True, volts)
    gain = np.array([ch.transconductance_a_per_v for ch in cfg.ao])
    np.testing.assert_allclose(volts * gain, np.full(6, clip_a), rtol=1e-12)


# ---------------------------------------------------------------- the registry


def test_builtin_drivers_resolve_without_entry_points(monkeypatch):
    monkeypatch.setattr(driver_registry, "entry_points", lambda **_kw: [])
    assert available_drivers() == sorted(BUILTIN_DRIVERS) == ["can", "nidaq", "sim"]
    for name in BUILTIN_DRIVERS:
        cls = driver_class(name)
        assert issubclass(cls, DaqDriver) and cls.name == name


def test_unknown_driver_is_input_error_listing_the_available(monkeypatch):
    monkeypatch.setattr(driver_registry, "entry_points", lambda **_kw: [])
    with pytest.raises(InputError) as err:
        driver_class("simm", "run.yaml")
    assert err.value.field == "driver.name"
    assert str(err.value) == (
        "run.yaml: driver.name: unknown driver 'simm' (available: can, nidaq, sim)"
    )


def test_a_real_driver_refuses_write_until_active_and_after_deactivate(sim_driver):
    """The lifecycle guard on a shipped driver, not only on a test subclass: the sim plant
    holds 0 N whenever write is refused."""
    from hilrt.rt.driver.interface import Command, DriverState, LifecycleError, Reading
    from hilrt.rt.paths import PLANTS_DIR

    drv = sim_driver({"plant": str(PLANTS_DIR / "stewart_undamped.yaml")}, 200_000)
    assert drv.state is DriverState.INACTIVE
    reading, command = Reading(), Command()
    command.current_a[:] = 0.1
    command.enable = True
    drv.read(reading, 0, 0)  # sampling with the outputs off is allowed
    with pytest.raises(LifecycleError):
        drv.write(command, 0, 0)
    drv.activate()
    drv.write(command, 0, 0)
    assert drv.plant.force_n.tolist() == pytest.approx([0.1 * drv.force_constant_n_per_a] * 6)
    drv.deactivate()
    assert not drv.plant.force_n.any()
    with pytest.raises(LifecycleError):
        drv.write(command, 1, 0)
