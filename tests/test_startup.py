"""`hilrt run` loads nothing that plots or designs: its start-up is the math libraries' and
its own (the time is measured by benchmarks/bench_startup.py, not here)."""

from __future__ import annotations

import json
import subprocess
import sys

from loop_support import BENCH, REPO

NOT_LOADED = (
    "matplotlib",
    "control",
    "slycot",
    "pandas",
    "hilrt.tools.design",
    "hilrt.tools.analysis",
)


def test_hilrt_run_loads_no_plotting_or_design_module(tmp_path):
    code = f"""
import json, sys
from hilrt.tools.cli.main import main
rc = main(["run", {str(BENCH)!r}, "--duration", "0.01", "--free-run", "--quiet",
           "--log", {str(tmp_path / "x.mcap")!r}, "--no-live"])
loaded = sorted(m for m in sys.modules if m.startswith({NOT_LOADED!r}))
print(json.dumps([rc, loaded, "scipy.signal" in sys.modules]))
"""
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=180, cwd=REPO
    )
    assert done.returncode == 0, done.stderr
    rc, loaded, _ = json.loads(done.stdout.splitlines()[-1])
    assert rc == 0 and loaded == []
    assert (tmp_path / "x.mcap").stat().st_size > 0  # it did run and log
