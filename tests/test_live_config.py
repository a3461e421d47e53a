"""The run config's ``live:`` section, ``--live``/``--no-live``, the sim driver's online
excitation and the loop's mailbox binding (arm / disarm / reset through the supervisor)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from loop_support import bench_data, merge

from hilrt.drivers.sim.live_excitation import LiveExcitation
from hilrt.rt.core import supervisor as sv
from hilrt.rt.errors import InputError
from hilrt.rt.formats.runconfig import (
    LIVE_DEFAULT_HOST,
    LIVE_DEFAULT_PORT,
    LiveSection,
    parse_live,
    parse_run_config,
)
from hilrt.rt.live import mailbox as mb
from hilrt.rt.live import params as pr
from hilrt.rt.live.session import bind_loop, live_config, parse_host_port
from hilrt.rt.run.cli import overrides
from hilrt.rt.run.session import effective_config_text, load_config
from hilrt.tools.cli.main import build_parser

BASE = Path("/tmp")
CONTROLLER = object()
"""Stands for a loaded controller."""


def _live(section):
    return parse_live({"live": section}, "run.yaml", BASE)


def test_defaults_on_loopback_8765():
    sec = parse_live({}, "run.yaml", BASE)
    assert sec == LiveSection()
    assert (sec.enabled, sec.host, sec.port) == (True, LIVE_DEFAULT_HOST, LIVE_DEFAULT_PORT)
    assert (sec.remote_control, sec.hold_to_run, sec.rate_hz) == (False, False, 500)
    assert (LIVE_DEFAULT_HOST, LIVE_DEFAULT_PORT) == ("127.0.0.1", 8765)


def test_values_and_remote_opt_in():
    sec = _live({"host": "0.0.0.0", "allow_remote": True, "port": 9000, "rate_hz": 50,
                 "hold_to_run": True, "enabled": False})  # fmt: skip
    assert (sec.host, sec.port, sec.rate_hz, sec.hold_to_run, sec.enabled) == (
        "0.0.0.0", 9000, 50, True, False
    )  # fmt: skip
    assert _live({"host": "::1"}).host == "::1"  # loopback needs no opt-in
    assert _live({"tls_cert": "c.pem", "tls_key": "k.pem"}).tls_cert == BASE / "c.pem"


@pytest.mark.parametrize(
    ("section", "field", "words"),
    [
        ({"host": "0.0.0.0"}, "live.host", "allow_remote"),
        ({"host": "192.168.1.5"}, "live.host", "not a loopback"),
        ({"port": 70000}, "live.port", "in [0, 65535]"),
        ({"port": 80.5}, "live.port", "integer"),
        ({"rate_hz": 49}, "live.rate_hz", "in [50, 1000]"),
        ({"rate_hz": 1001}, "live.rate_hz", "in [50, 1000]"),
        ({"enabled": "yes"}, "live.enabled", "true or false"),
        ({"remote_control": 1}, "live.remote_control", "true or false"),
        ({"hots": "x"}, "live.hots", "unknown key"),
        ({"host": ""}, "live.host", "non-empty"),
        ({"tls_cert": "c.pem"}, "live.tls_key", "both"),
    ],
)
def test_bad_live_fields_name_file_and_field(section, field, words):
    with pytest.raises(InputError) as exc:
        _live(section)
    assert exc.value.source == "run.yaml" and exc.value.field == field
    assert words in str(exc.value)


def test_the_section_is_part_of_the_run_config():
    data = merge(bench_data(), {"live": {"port": 0, "rate_hz": 1000}})
    cfg = parse_run_config(data, "run.yaml", BASE)
    assert (cfg.live.port, cfg.live.rate_hz) == (0, 1000)


def _args(*argv):
    return build_parser().parse_args(["run", *argv])


def test_command_line_live_and_no_live(tmp_path):
    cfg = load_config(**{k: v for k, v in overrides(_args("--live", "127.0.0.2:0")).items()})
    assert (cfg.live.enabled, cfg.live.host, cfg.live.port) == (True, "127.0.0.2", 0)
    assert "port: 0" in effective_config_text(cfg)
    cfg = load_config(**overrides(_args("--no-live")))
    assert not cfg.live.enabled
    assert parse_host_port("[::1]:8800") == ("::1", 8800)
    for bad, words in (("nohost", "HOST:PORT"), (":80", "HOST:PORT"), ("h:99999", "65535"),
                       ("0.0.0.0:8765", "allow_remote")):  # fmt: skip
        with pytest.raises(InputError) as exc:
            load_config(**overrides(_args("--live", bad)))
        assert exc.value.field == "--live" and words in str(exc.value)


def test_live_config_of_a_run():
    cfg = load_config(**overrides(_args("--live", "127.0.0.1:0", "--rate", "500")))
    lc = live_config(cfg)
    # the live rate cannot exceed the loop rate (500 Hz here); the bind is the override's
    assert (lc.port, lc.rate_hz, lc.period_ns, lc.read_only) == (0, 500, 2_000_000, False)
    assert lc.info["driver"] == "sim"


def test_sim_live_excitation_sine_is_phase_continuous_and_bounded():
    period = 1 / 5000
    ex = LiveExcitation(period, seed=1)
    z = np.zeros(300)
    ex.add(z)
    assert not z.any()  # off: nothing added
    assert ex.set("excitation.on", 1.0) == 1.0
    assert ex.set("excitation.amplitude_mps2", 0.5) == 0.5
    assert ex.set("excitation.frequency_hz", 40.0) == 40.0
    blocks = [np.zeros(128) for _ in range(3)]
    for b in blocks:
        ex.add(b)
    k = np.arange(3 * 128)
    np.testing.assert_allclose(
        np.concatenate(blocks), 0.5 * np.sin(2 * math.pi * 40.0 * period * k), atol=1e-12
    )
    for name, value in (
        ("excitation.amplitude_mps2", 2.5),
        ("excitation.amplitude_mps2", -0.1),
        ("excitation.frequency_hz", 0.1),
        ("excitation.frequency_hz", 2001.0),  # above 0.4 x the loop rate as well
        ("excitation.kind", 2.0),
        ("excitation.amplitude_mps2", math.nan),
    ):
        with pytest.raises(ValueError):
            ex.set(name, value)
    assert (ex.amplitude_mps2, ex.frequency_hz, ex.kind) == (0.5, 40.0, 0)
    assert ex.set("excitation.kind", 1.0) == 1.0
    n = np.zeros(20000)
    ex.add(n)
    assert abs(n.std() - 0.5) < 0.02 and abs(n.mean()) < 0.02


class _Parts:
    def __init__(self, driver, controller=CONTROLLER):
        self.driver, self.controller = driver, controller
        self.config = type("C", (), {"controller_path": Path("/x/ctrl.yaml")})()


class _Driver:
    def __init__(self):
        self.set_calls = []

    def set_live_parameter(self, name, value):
        if name == "excitation.frequency_hz" and value > 100:
            raise ValueError("too high")
        if name == "excitation.kind":
            raise NotImplementedError(name)
        self.set_calls.append((name, value))
        return value


class _Loop:
    def __init__(self, controller=CONTROLLER):
        self.supervisor = sv.Supervisor(200_000, ramp_s=0.1, stop_ramp_s=0.1)
        self.parts = _Parts(_Driver(), controller)
        self.reloads = 0

    def request_reload(self):
        self.reloads += 1


def _ask(box, cmds, op, target=0, value=0.0, text=""):
    box.submit(op, target, value, 7, text)
    assert cmds.service(tick=10)
    ((_seq, status, reason, applied),) = box.take_acks()
    return status, reason, applied


def test_bind_loop_maps_commands_to_supervisor_driver_and_scale():
    box = mb.Mailbox.create(4)
    try:
        loop = _Loop()
        cmds = bind_loop(loop, box, 200e-6)
        assert not cmds.service(tick=0)  # nothing waiting
        assert _ask(box, cmds, mb.OP_ARM) == (mb.ACK_APPLIED, 0, float(sv.ARMING))
        assert loop.supervisor.state == sv.ARMING
        # reset while ARMING has no effect (the table's "-"): acknowledged, state unchanged
        assert _ask(box, cmds, mb.OP_RESET_FAULT) == (mb.ACK_APPLIED, 0, float(sv.ARMING))
        assert _ask(box, cmds, mb.OP_DISARM)[0] == mb.ACK_APPLIED
        assert loop.supervisor.state in (sv.STOPPING, sv.DISARMED)
        i = pr.LOOP_TARGETS.index
        assert _ask(box, cmds, mb.OP_SET, i("output_scale"), 0.25)[2] == 0.25
        assert loop.live_scale.target == 0.25 and loop.live_scale.value == 1.0
        steps = [loop.live_scale.step() for _ in range(5)]
        np.testing.assert_allclose(steps, 1.0 - 200e-6 * np.arange(1, 6))
        assert _ask(box, cmds, mb.OP_SET, i("output_scale"), 1.5)[:2] == (
            mb.ACK_REFUSED, mb.REASON_OUT_OF_BOUNDS)  # fmt: skip
        assert _ask(box, cmds, mb.OP_SET, i("excitation.frequency_hz"), 50.0)[2] == 50.0
        assert _ask(box, cmds, mb.OP_SET, i("excitation.frequency_hz"), 150.0)[:2] == (
            mb.ACK_REFUSED, mb.REASON_OUT_OF_BOUNDS)  # fmt: skip
        assert _ask(box, cmds, mb.OP_SET, i("excitation.kind"), 1.0)[:2] == (
            mb.ACK_REFUSED, mb.REASON_NOT_SUPPORTED)  # fmt: skip
        assert loop.parts.driver.set_calls == [("excitation.frequency_hz", 50.0)]
        assert _ask(box, cmds, mb.OP_RELOAD, text="/elsewhere.yaml")[1] == mb.REASON_NOT_SUPPORTED
        assert _ask(box, cmds, mb.OP_RELOAD, text="/x/ctrl.yaml")[0] == mb.ACK_APPLIED
        assert loop.reloads == 1
        # no controller: arming is refused and the supervisor stays DISARMED
        loop2 = _Loop(controller=None)
        cmds2 = bind_loop(loop2, box, 200e-6)
        assert _ask(box, cmds2, mb.OP_ARM)[:2] == (mb.ACK_REFUSED, mb.REASON_NOT_SUPPORTED)
        assert loop2.supervisor.state == sv.DISARMED
    finally:
        box.unlink()


def test_arm_in_fault_is_refused_by_the_supervisor():
    box = mb.Mailbox.create(4)
    try:
        loop = _Loop()
        cmds = bind_loop(loop, box, 200e-6)
        loop.supervisor.event(0, sv.OVERRUNS)
        assert loop.supervisor.state == sv.FAULT
        assert _ask(box, cmds, mb.OP_ARM)[:2] == (mb.ACK_REFUSED, mb.REASON_NOT_IN_THIS_STATE)
        assert loop.supervisor.state == sv.FAULT
        assert _ask(box, cmds, mb.OP_RESET_FAULT) == (mb.ACK_APPLIED, 0, float(sv.DISARMED))
    finally:
        box.unlink()
