"""`hilrt identify` on a 60 s, 5 kHz identification log (issue 14: <= 30 s on this machine).

Runs the round trip of tests/test_identify.py at the issue's full length: the simulated
rig perturbed from platform.yaml (tests/identify_support.py: per-leg stiffness +-15 %,
k_M +20 %, payload CoM 5 mm, one accelerometer -5 %, sensor noise on), a free-running
60 s identification run per mode, then times `hilrt identify` (a real process, as a lab
would run it) and prints the recovered parameters' errors against the perturbation.
The verdict is on the process's CPU time (user + system, what an idle machine's wall time
would be: identify is single-threaded, OPENBLAS_NUM_THREADS=1); the wall time and the
load average are printed beside it, since helpers share this 2-core machine.

    python benchmarks/bench_identify.py [--duration 60] [--modes open_loop closed_loop]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import identify_support as rig

LIMIT_S = 30.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="run length, s")
    ap.add_argument("--modes", nargs="+", default=["open_loop", "closed_loop"])
    args = ap.parse_args()
    platform, truth, _ = rig.perturbed_rig()
    worst = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for mode in args.modes:
            t0 = time.monotonic()
            log = rig.run(folder, mode, args.duration, 1.5 if mode == "open_loop" else 1.0)
            t_run = time.monotonic() - t0
            out = folder / f"out-{mode}"
            t0 = time.monotonic()
            ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            done = subprocess.run(
                [sys.executable, "-m", "hilrt.tools.cli", "identify", str(log), "--out", str(out)],
                capture_output=True,
                text=True,
                env=dict(os.environ, OPENBLAS_NUM_THREADS="1"),
            )
            ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            wall = time.monotonic() - t0
            t_id = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
            if done.returncode != 0:
                print(done.stderr)
                return 1
            ident = yaml.safe_load((out / "identified_platform.yaml").read_text())["provenance"][
                "identified"
            ]
            legs = ident["legs"]
            k_err = np.array(legs["stiffness_n_per_m"]) / truth.stiffness_n_per_m - 1
            km_true = platform.force_constant_n_per_a * truth.actuator_gain
            km_err = np.array(legs["force_constant_n_per_a"]) / km_true - 1
            com_err = np.linalg.norm(np.array(ident["payload_com_offset_m"]) - truth.payload_com_m)
            worst = max(worst, t_id)
            print(
                f"{mode}: {args.duration:g} s run in {t_run:.1f} s; identify {t_id:.1f} s CPU, "
                f"{wall:.1f} s wall at load {os.getloadavg()[0]:.1f} (limit {LIMIT_S:g} s); "
                "max |stiffness error| "
                f"{100 * np.max(np.abs(k_err)):.2f} %, "
                f"max |k_M error| {100 * np.max(np.abs(km_err)):.2f} %, CoM error "
                f"{1e3 * com_err:.3f} mm"
            )
    print(f"worst identify CPU time {worst:.1f} s: {'PASS' if worst <= LIMIT_S else 'FAIL'}")
    return 0 if worst <= LIMIT_S else 1


if __name__ == "__main__":
    sys.exit(main())
