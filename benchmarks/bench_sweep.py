"""Serial / parallel wall time of the tolerance sweep (the part of `hilrt check`, `hilrt synth`
and identify's controller check that runs on every core).

``python benchmarks/bench_sweep.py [--samples 40] [--jobs N] [--controller FILE]``

Method: the shipped platform's tolerance set with ``--samples`` seeded Monte Carlo draws
(no corners), each draw's figures (z reduction, spectral radius, peak leg current) computed
once serially (``--jobs 1``) and once on ``--jobs`` worker processes (default: every core),
each timed by the monotonic clock around the whole map, worker start-up included. Prints
both wall times, their ratio (serial / parallel: above 1 the parallel run is faster) and
whether the two runs' figures are identical (they must be). On a machine shared with other
work the ratio measures what this run got, not what the code can do: run it quiet.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import time

from hilrt.rt.formats.ssfile import load_controller
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.paths import CONTROLLERS_DIR, PLATFORM_FILE
from hilrt.tools.design.margins import _sample_figures, monte_carlo_samples, parse_tolerances
from hilrt.tools.design.parallel import Runner
from hilrt.tools.design.platform import parse_platform
from hilrt.tools.design.synthesis import parse_settings


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument("--jobs", type=int, default=None, help="parallel workers (default: cores)")
    ap.add_argument("--controller", default=str(CONTROLLERS_DIR / "hinf_5khz.yaml"))
    args = ap.parse_args()
    data = load_yaml_mapping(PLATFORM_FILE)
    platform = parse_platform(data, str(PLATFORM_FILE))
    settings = parse_settings(data, str(PLATFORM_FILE))
    ctrl = load_controller(args.controller)
    rate = float(round(1.0 / ctrl.sample_time_s))
    nominal = settings.actuation_latency_ticks.get(rate, 0.0)
    tol = dataclasses.replace(parse_tolerances(data, str(PLATFORM_FILE)), samples=args.samples)
    samples = monte_carlo_samples(tol)
    fn = functools.partial(_sample_figures, platform, ctrl, settings.band_hz, nominal)
    walls, results = [], []
    for jobs in (1, args.jobs):
        t0 = time.monotonic()
        results.append(Runner(jobs=jobs).map(fn, samples, "sweep"))
        walls.append(time.monotonic() - t0)
    workers = args.jobs or os.cpu_count()
    print(f"{len(samples)} samples of {args.controller}")
    print(f"serial: {walls[0]:.1f} s   parallel ({workers} workers): {walls[1]:.1f} s")
    print(f"serial / parallel wall time: {walls[0] / walls[1]:.2f}")
    print(f"figures identical: {results[0] == results[1]}")
    return 0 if results[0] == results[1] else 1


if __name__ == "__main__":
    raise SystemExit(main())
