"""The rig simulator built from a run config, and its command line."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import yaml
from can_support import DBC, EXCITATION, K_M, PERIOD_NS, new_channel, synthetic_plant

from hilrt.drivers.can import CanDriver
from hilrt.drivers.can.harness import run_ticks
from hilrt.drivers.can.rigsim_cli import rig_from_run_config
from hilrt.rt.driver.interface import DriverContext
from hilrt.rt.formats.ssfile import save_plant


def write_run(tmp_path, channel, **rig_extra):
    save_plant(synthetic_plant(), tmp_path / "plant.yaml")
    rig = {"plant": "plant.yaml", "force_constant_n_per_a": K_M, "excitation": EXCITATION}
    rig.update(rig_extra)
    run = {
        "format": "hilrt.run/1",
        "loop": {"rate_hz": 1e9 / PERIOD_NS},
        "driver": {
            "name": "can",
            "bus": {"interface": "virtual", "channel": channel, "bitrate": 1_000_000},
            "dbc": str(DBC),
            "deadline_fraction": 0.9,
            "rig": rig,
        },
    }
    path = tmp_path / "run.yaml"
    path.write_text(yaml.safe_dump(run))
    return path, run


def test_rig_from_run_config_serves_the_driver(tmp_path):
    ch = new_channel()
    path, run = write_run(tmp_path, ch, faults=[{"kind": "drop", "at_tick": 3, "frame": 2}])
    rig = rig_from_run_config(path)
    rig.start_thread()
    drv = CanDriver(run["driver"])  # the base class drops the registry's "name"
    drv.configure(DriverContext(period_ns=PERIOD_NS, source=str(path), base_dir=tmp_path))
    drv.activate()
    try:
        log = run_ticks(drv, 8)
    finally:
        drv.close()
        rig.close()
    assert rig.period_s == PERIOD_NS * 1e-9
    assert drv.counters["missing_frames"] == 1
    assert not log.valid[3, 8:].any() and log.valid[3, :8].all()
    assert np.abs(log.values[:, 11]).max() > 0  # base z excitation arrives


def test_cli_bad_config_exits_2_with_one_line(tmp_path):
    path, run = write_run(tmp_path, new_channel())
    del run["driver"]["rig"]
    path.write_text(yaml.safe_dump(run))
    p = subprocess.run(
        [sys.executable, "-m", "hilrt.drivers.can.rigsim_cli", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2
    assert (
        p.stderr.strip()
        == f"rigsim: error: {path}: driver.rig: missing rig section (plant, excitation, ...)"
    )
