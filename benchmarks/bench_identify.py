"""`hilrt identify` on a 60 s, 5 kHz identification log (target: <= 30 s on a 2-core machine).

Runs the round trip of tests/test_identify.py at the issue's full length: the simulated
rig perturbed from platform.yaml (tests/identify_support.py: per-leg stiffness +-15 %,
k_M +20 %, payload CoM 5 mm, one accelerometer -5 %, sensor noise on), a free-running
60 s identification run per mode, then times `hilrt identify` (a real process, as a lab
would run it) and prints the recovered parameters' errors against the perturbation.
The verdict is on the process's CPU time (user + system, what an idle machine's wall time
would be: identify is single-threaded, OPENBLAS_NUM_THREADS=1); the wall time and the
load average are printed beside it, since helpers share this 2-core machine. The CPU time
includes the `hilrt check` identify runs on the shipped controller (its tolerance sweep).

It also prints each group's largest |error| / 1-sigma (tools/identification/tolerances.py's
SIGMA_ACTUAL_RATIO must cover them), and then closes the loop on the closed-loop log
(the round trip's second half): `hilrt synth` on the identified platform, `hilrt check`
of that controller against the TRUE perturbed rig (tests/identify_support.py
write_true_platform: its per-leg values, the identified tolerance set), with the table.

    python benchmarks/bench_identify.py [--duration 60] [--modes open_loop closed_loop]
                                        [--no-chain]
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

from hilrt.tools.identification.tolerances import SIGMA_ACTUAL_RATIO

LIMIT_S = 30.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="run length, s")
    ap.add_argument("--modes", nargs="+", default=["open_loop", "closed_loop"])
    ap.add_argument("--no-chain", action="store_true", help="skip synth + check on the truth")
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
                [
                    sys.executable,
                    "-m",
                    "hilrt.tools.cli.main",
                    "identify",
                    str(log),
                    "--out",
                    str(out),
                ],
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
            print_sigma_ratios(out / "identified_platform.yaml", truth, platform)
            print(
                f"{mode}: {args.duration:g} s run in {t_run:.1f} s; identify {t_id:.1f} s CPU, "
                f"{wall:.1f} s wall at load {os.getloadavg()[0]:.1f} (limit {LIMIT_S:g} s); "
                "max |stiffness error| "
                f"{100 * np.max(np.abs(k_err)):.2f} %, "
                f"max |k_M error| {100 * np.max(np.abs(km_err)):.2f} %, CoM error "
                f"{1e3 * com_err:.3f} mm"
            )
        print(f"worst identify CPU time {worst:.1f} s: {'PASS' if worst <= LIMIT_S else 'FAIL'}")
        if not args.no_chain:
            chain(folder / f"out-{args.modes[-1]}", folder)
    return 0 if worst <= LIMIT_S else 1


def print_sigma_ratios(identified: Path, truth, platform) -> None:
    """Largest |actual error| / reported 1-sigma per parameter group."""
    ident = yaml.safe_load(identified.read_text())["provenance"]["identified"]
    legs = ident["legs"]

    def ratio(value, std, true):
        return float(np.max(np.abs(np.array(value) - true) / np.array(std)))

    km_true = platform.force_constant_n_per_a * truth.actuator_gain
    rows = {
        "leg_stiffness_rel": ratio(
            legs["stiffness_n_per_m"], legs["stiffness_std_n_per_m"], truth.stiffness_n_per_m
        ),
        "force_constant_rel": ratio(
            legs["force_constant_n_per_a"], legs["force_constant_std_n_per_a"], km_true
        ),
        "accel_sensitivity_rel": ratio(
            legs["accelerometer_sensitivity"],
            legs["accelerometer_sensitivity_std"],
            truth.sensitivity,
        ),
        "damping_rel": ratio(
            [ident["damping_n_s_per_m"]], [ident["damping_std_n_s_per_m"]], truth.damping_n_s_per_m
        ),
        "payload_com_m": ratio(
            ident["payload_com_offset_m"], ident["payload_com_std_m"], truth.payload_com_m
        ),
    }
    print(
        "  |error| / 1-sigma (SIGMA_ACTUAL_RATIO in brackets): "
        + ", ".join(f"{k} {v:.1f} [{SIGMA_ACTUAL_RATIO[k]:g}]" for k, v in rows.items())
    )


def chain(out: Path, folder: Path) -> None:
    """synth on the identified platform, then hilrt check on the true rig; prints both."""
    t0 = time.monotonic()
    synth, check, ctrl = rig.redesign_and_check(out, folder)
    took = time.monotonic() - t0
    if check is None:
        print(f"hilrt synth failed: {synth.stderr}")
        return
    missed = yaml.safe_load(ctrl.read_text())["provenance"].get("requirements_overridden", [])
    verdict = "meets every requirement" if not missed else "would be REFUSED: " + "; ".join(missed)
    print(f"\nhilrt synth + check ({took:.0f} s): synth on the identified rig {verdict}")
    print(
        "\n".join(ln for ln in synth.stdout.splitlines() if "reduction" in ln or "undamped" in ln)
    )
    print(f"\nhilrt check CONTROLLER on the TRUE perturbed rig: exit {check.returncode}")
    print(check.stdout + check.stderr)
    report = (out / "report.md").read_text().splitlines()
    print("identify report, shipped controller:")
    print("\n".join(ln for ln in report if "(the identified plant and tolerance set)" in ln))


if __name__ == "__main__":
    sys.exit(main())
