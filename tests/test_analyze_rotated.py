"""`hilrt analyze` on the files of a rotated run gives the analysis of the same run unrotated."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from loop_support import bench_data

from hilrt.rt.errors import InputError
from hilrt.tools.analysis.report import analyze_log
from hilrt.tools.analysis.runlog import load_run, load_runs


def _run(tmp_path: Path, name: str, log: str, rotate_mb: float | None) -> None:
    data = bench_data()  # armed from tick 0, the sweep from tick 0
    data["driver"]["excitation"] = {
        "type": "sweep",
        "f0_hz": 8.0,
        "f1_hz": 25.0,
        "amplitude_mps2": 0.5,
        "law": "log",
        "duration_s": 30.0,
    }
    data["log"] = {"rotate_mb": rotate_mb} if rotate_mb else {}
    cfg = tmp_path / f"{name}.yaml"
    cfg.write_text(yaml.safe_dump(data, sort_keys=False))
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "hilrt.tools.cli.main",
            "run",
            str(cfg),
            "--free-run",
            "--duration",
            "30",
            "--log",
            log,
            "--quiet",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, done.stderr


def test_rotated_run_analyzes_as_one(tmp_path):
    _run(tmp_path, "rotated", str(tmp_path / "parts") + "/", rotate_mb=3.0)
    _run(tmp_path, "whole", str(tmp_path / "whole.mcap"), rotate_mb=None)
    parts = sorted((tmp_path / "parts").glob("*.mcap"))
    assert len(parts) >= 2, parts
    joined = load_runs(list(reversed(parts)), progress=False)  # any order
    whole = load_run(tmp_path / "whole.mcap", progress=False)
    assert np.array_equal(joined.ticks["tick"], np.arange(len(joined.ticks)))
    assert np.array_equal(joined.ticks["payload_accel_mps2"], whole.ticks["payload_accel_mps2"])
    a, b = analyze_log(joined, kind="sweep"), analyze_log(whole, kind="sweep")
    for axis in ("x", "y", "z"):
        ra, rb = a.row(axis), b.row(axis)
        assert (ra.freq_hz, ra.amplitude_mps2) == (rb.freq_hz, rb.amplitude_mps2)
    # the same files twice overlap: refused
    with pytest.raises(InputError, match="in two of the files"):
        load_runs([parts[0], parts[0]], progress=False)
