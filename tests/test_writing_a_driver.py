"""docs/writing-a-driver.md's example driver is complete: the block from the doc, installed
as a package with an entry point (a real dist-info on the path), found by the registry and
run by `hilrt run`; the log it writes shows exactly the first-order law the doc states."""

from __future__ import annotations

import math
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import yaml
from loop_support import CONTROLLER_5KHZ, bench_data, hilrt_run_argv, merge

DOC = Path(__file__).resolve().parents[1] / "docs" / "writing-a-driver.md"
MASS_KG, TAU_S, OFFSET_MPS2, RATE_HZ = 2.0, 0.004, 1e-3, 5000.0


def _example_source() -> str:
    text = DOC.read_text("utf-8")
    block = re.search(
        r"<!-- example-driver -->\s*```python\n(.*?)```\s*<!-- /example-driver -->", text, re.S
    )
    assert block, "the example block is missing from docs/writing-a-driver.md"
    return block.group(1)


def _install(site: Path) -> None:
    """The example as the distribution hilrt-firstorder with its entry point."""
    site.mkdir()
    (site / "hilrt_firstorder.py").write_text(_example_source(), "utf-8")
    info = site / "hilrt_firstorder-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: hilrt-firstorder\nVersion: 0.1\n", "utf-8"
    )
    (info / "entry_points.txt").write_text(
        "[hilrt.drivers]\nfirstorder = hilrt_firstorder:FirstOrderDriver\n", "utf-8"
    )


def test_the_documented_driver_runs_in_the_loop(tmp_path, read_log):
    site = tmp_path / "site"
    _install(site)
    data = merge(
        bench_data(),
        {
            "controller": str(CONTROLLER_5KHZ),
            "loop": {"rate_hz": RATE_HZ, "duration_s": 0.2, "free_run": True},
            "realtime": {"priority": None, "lock_memory": False},
            "log": {"path": str(tmp_path / "run.mcap"), "min_free_mb": 0},
        },
    )
    data["driver"] = {
        "name": "firstorder",
        "mass_kg": MASS_KG,
        "time_constant_s": TAU_S,
        "offset_mps2": OFFSET_MPS2,
    }
    cfg = tmp_path / "run.yaml"
    cfg.write_text(yaml.safe_dump(data, sort_keys=False), "utf-8")
    env = dict(os.environ, PYTHONPATH=str(site), OPENBLAS_NUM_THREADS="1")
    done = subprocess.run(
        hilrt_run_argv(str(cfg), "--quiet"), capture_output=True, text=True, env=env, timeout=120
    )
    assert done.returncode == 0, done.stderr

    ticks = read_log(tmp_path / "run.mcap")["ticks"]
    accel, current = ticks["leg_accel_mps2"], ticks["current_cmd_a"]
    n = len(ticks["tick"]) - 1  # the last record is the stop record (0 A)
    assert n == round(0.2 * RATE_HZ)
    assert np.abs(current[:n]).max() > 1e-6, "the controller never commanded a current"
    # the doc's law, computed here from the logged currents: a[k] = a[k-1] + (t[k-1] - a[k-1]) α
    k_m = yaml.safe_load(CONTROLLER_5KHZ.read_text())["saturation"]["force_constant_n_per_a"]
    alpha = 1.0 - math.exp(-1.0 / (RATE_HZ * TAU_S))
    expected = np.zeros((n, 6))
    for k in range(1, n):
        target = k_m * current[k - 1] / MASS_KG
        expected[k] = expected[k - 1] + (target - expected[k - 1]) * alpha
    np.testing.assert_allclose(accel[:n], expected + OFFSET_MPS2, rtol=0, atol=1e-12)
    limit = yaml.safe_load(CONTROLLER_5KHZ.read_text())["saturation"]["current_limit_a"]
    assert np.abs(current).max() <= limit + 1e-12
