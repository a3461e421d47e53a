"""The service starts DISARMED unless its run config says otherwise, and a lab arms it
with SIGUSR1 (``systemctl kill -s SIGUSR1 hilrt`` signals every process of the unit)."""

from __future__ import annotations

import os
import shutil
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from loop_support import bench_data, merge

from hilrt.rt.core import supervisor as sv
from hilrt.rt.formats.logread import read_log
from hilrt.rt.formats.runconfig import load_run_config
from hilrt.rt.ops.service import (
    ARM_STEP,
    CONFIG_DIR,
    RUN_CONFIG_NAME,
    install_service,
    parse_unit,
    unit_setting,
)
from hilrt.rt.paths import PROJECT_ROOT

VENV_HILRT = Path(sys.executable).parent / "hilrt"
SHIPPED = PROJECT_ROOT / "config"


def _install(tmp_path: Path, cfg: Path):
    root = tmp_path / "root"
    plan = install_service(root=root, run_config=cfg, hilrt_path=VENV_HILRT)
    return plan, load_run_config(root / CONFIG_DIR / RUN_CONFIG_NAME)


def _lab(tmp_path: Path, text: str) -> Path:
    src = tmp_path / "lab"
    (src / "controllers").mkdir(parents=True)
    (src / "plants").mkdir()
    shutil.copy(SHIPPED / "controllers/hinf_5khz.yaml", src / "controllers/k.yaml")
    shutil.copy(SHIPPED / "plants/stewart_undamped.yaml", src / "plants/p.yaml")
    cfg = src / "run.yaml"
    cfg.write_text(
        "format: hilrt.run/1\ncontroller: controllers/k.yaml\nloop: {rate_hz: 5000}\n"
        "driver: {name: sim, plant: plants/p.yaml}\n" + text
    )
    return cfg


def test_the_unit_runs_the_installed_config_and_nothing_arms_it():
    unit = parse_unit((PROJECT_ROOT / "systemd/hilrt.service").read_text())
    argv = unit_setting(unit, "ExecStart").split()
    assert argv[1:3] == ["run", f"/{CONFIG_DIR}/{RUN_CONFIG_NAME}"]
    assert not any("arm" in a or "start" in a for a in argv)  # the config decides


def test_shipped_rig_config_starts_disarmed_and_installs_unchanged(tmp_path):
    assert load_run_config(SHIPPED / "can.yaml").supervisor.start == "disarmed"
    plan, installed = _install(tmp_path, SHIPPED / "can.yaml")
    assert installed.supervisor.start == "disarmed"
    assert installed.supervisor.ramp_s == load_run_config(SHIPPED / "can.yaml").supervisor.ramp_s
    assert not any("no supervisor: section" in n for n in plan.notes)
    assert any(ARM_STEP in n for n in plan.notes)
    assert "--kill-whom=main" in ARM_STEP and "SIGUSR1" in ARM_STEP


def test_a_config_without_the_section_is_installed_disarmed(tmp_path):
    """A config with a controller and no supervisor section would arm at every (re)start
    at full output: installed, it starts DISARMED with the section's soft start."""
    src = _lab(tmp_path, "")
    assert load_run_config(src).supervisor.start == "armed"  # as a plain `hilrt run`
    plan, installed = _install(tmp_path / "lab", src)
    assert installed.supervisor.start == "disarmed"
    assert installed.supervisor.from_section and installed.supervisor.ramp_s > 0
    assert any("no supervisor: section" in n for n in plan.notes)
    assert not plan.warnings or all("armed" not in w for w in plan.warnings)


def test_the_shipped_bench_says_armed_and_is_warned_about(tmp_path):
    """The bench demo arms as a lab would (calibration, soft start) and says so in its
    supervisor: section: installed as a service it is kept, with the warning."""
    src = SHIPPED / "bench.yaml"
    assert load_run_config(src).supervisor.from_section
    plan, installed = _install(tmp_path / "bench", src)
    assert installed.supervisor.start == "armed" and installed.supervisor.calibrate_s > 0
    assert any("arms the rig at every start" in w for w in plan.warnings)


def test_a_config_that_says_armed_is_kept_and_warned_about(tmp_path):
    src = _lab(tmp_path, "supervisor: {start: armed, ramp_s: 2.0}\n")
    plan, installed = _install(tmp_path, src)
    assert installed.supervisor.start == "armed" and installed.supervisor.ramp_s == 2.0
    assert any("arms the rig at every start" in w for w in plan.warnings)


@pytest.mark.realtime
def test_sigusr1_to_every_process_of_the_run_arms_it_and_the_logger_survives(
    tmp_path, hilrt_process
):
    """What ``systemctl kill -s SIGUSR1 hilrt`` does (its default --kill-whom=all): the
    signal reaches the logger too, whose default action for SIGUSR1 is to die. It does
    not (it starts with SIGUSR1/2 blocked, inherited from rt.session.execute): the run
    arms (soft start) and keeps logging."""
    data = merge(
        bench_data(),
        {
            "loop": {"duration_s": None},
            "supervisor": {"start": "disarmed", "ramp_s": 0.1, "stop_ramp_s": 0.1},
        },
    )
    cfg = tmp_path / "run.yaml"
    cfg.write_text(yaml.safe_dump(data, sort_keys=False))
    log = tmp_path / "run.mcap"
    proc = hilrt_process(str(cfg), "--log", str(log), "--quiet", new_session=True)
    deadline = time.monotonic() + 30
    while not (log.exists() and log.stat().st_size > 64 * 1024):
        assert proc.poll() is None and time.monotonic() < deadline, "hilrt run did not start"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGUSR1)  # every process of the group
    time.sleep(1.5)
    os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    d = read_log(log)
    state = d.ticks["supervisor_state"][:-1]
    assert state[0] == sv.DISARMED
    assert (state == sv.ACTIVE).sum() > 0 and not (state == sv.FAULT).any()
    msgs = [e.get("message", "") for e in d.events if e.get("event") == "supervisor"]
    assert "ARMING -> ACTIVE: ramp_done" in msgs and not any("logger_dead" in m for m in msgs)
    assert np.abs(d.ticks["current_cmd_a"][:-1][state == sv.ACTIVE]).max() > 0.0
