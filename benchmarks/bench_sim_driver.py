"""Per-tick cost of the simulated DAQ driver (read + write), side by side in one run.

    .venv/bin/python benchmarks/bench_sim_driver.py [--ticks 100000] [--plant FILE]

Prints, all measured in this one run (2 shared cores: compare ratios, not absolutes):

* µs per read+write for each excitation type, without and with sensor noise and
  quantization, as the best of 3 repeats, and its ratio to one ``np.dot(out=)`` of
  the plant's output matrix (the reference operation, measured in the same run);
* the implied driver-only ceiling in ticks/s;
* the fill of the next block (excitation + noise for ``block_ticks`` ticks): in one
  call (what a ``read`` pays when ``between_ticks`` has not filled it, as in the batch
  path), and spread over ``between_ticks`` steps after the ticks as the loop calls it:
  steps per block, median and largest step.

The plant is config/plants/stewart_undamped.yaml if it exists, else a 12-state
synthetic plant of the same shape.
"""

from __future__ import annotations

import argparse
import sys
import time
import timeit
from pathlib import Path

import numpy as np

from hilrt.drivers.sim import SimDriver
from hilrt.rt.driver.interface import Command, DriverContext, Reading
from hilrt.rt.formats.ssfile import load_plant
from hilrt.rt.paths import PLANTS_DIR
from hilrt.rt.signals.excitation import parse_excitation

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

PERIOD_NS = 200_000
EXCITATIONS = {
    "none": {"type": "none"},
    "sine": {"type": "sine", "frequency_hz": 20},
    "sweep": {"type": "sweep"},
    "random": {"type": "random"},
}
NOISE = {
    "legs_rms_mps2": 0.002,
    "payload_rms_mps2": 0.002,
    "base_rms_mps2": 0.002,
    "quantization_step_mps2": 0.0005,
}


def plant_file(path: str | None):
    p = Path(path) if path else PLANTS_DIR / "stewart_undamped.yaml"
    if p.is_file():
        return load_plant(p), str(p)
    import scipy.linalg
    from test_sim_driver import mass_spring_plant  # 6 states; two make 12

    from hilrt.rt.formats.ssfile import PlantFile

    a, b = mass_spring_plant(), mass_spring_plant(fn_hz=(11.0, 12.0, 13.0))
    A = scipy.linalg.block_diag(a.A, b.A)
    return (
        PlantFile(
            A,
            np.vstack([a.B, b.B]),
            np.hstack([a.C, b.C]) / 2,
            (a.D + b.D) / 2,
            a.inputs,
            a.outputs,
            name="synthetic 12-state",
        ),
        "synthetic 12-state",
    )


def per_tick_us(driver: SimDriver, n: int) -> float:
    r, c = Reading(), Command()
    c.enable = True
    c.current_a[:] = 0.01

    def tick():
        driver.read(r, 0, 0)  # the sim counts its own ticks
        driver.write(c, 0, 0)

    tick()
    return min(timeit.repeat(tick, number=n, repeat=3)) / n * 1e6


def fill_steps_us(driver: SimDriver, blocks: int) -> np.ndarray:
    """Durations (us) of the ``between_ticks`` calls that did fill work over ``blocks``
    blocks of ticks, called after every tick as the loop does."""
    r, c = Reading(), Command()
    c.enable = True
    c.current_a[:] = 0.01
    out, clock = [], time.perf_counter
    for _ in range(blocks * driver.block_ticks):
        driver.read(r, 0, 0)
        driver.write(c, 0, 0)
        busy = driver._pending is not None
        t0 = clock()
        driver.between_ticks()
        if busy:
            out.append((clock() - t0) * 1e6)
    return np.array(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=100_000)
    ap.add_argument("--plant", default=None)
    args = ap.parse_args()
    plant, what = plant_file(args.plant)
    print(f"plant: {what} ({plant.n_states} states), period {PERIOD_NS} ns")
    context = DriverContext(period_ns=PERIOD_NS, source="bench")
    probe = SimDriver({"plant": plant, "force_constant_n_per_a": 1.0})
    probe.configure(context)
    M, x = probe.plant.output_matrix, probe.plant.stacked
    y = np.zeros(M.shape[0])
    ref = min(timeit.repeat(lambda: np.dot(M, x, out=y), number=args.ticks, repeat=3))
    ref_us = ref / args.ticks * 1e6
    print(f"reference np.dot(out=) {M.shape[0]}x{M.shape[1]}: {ref_us:.3f} us")
    head = f"{'excitation':<10} {'noise':<6} {'us/tick':>8} {'x dot':>6} {'ticks/s':>9}"
    print(head + f" {'one-shot fill':>14} {'steps':>6} {'step median':>12} {'step max':>9}")
    for name, exc in EXCITATIONS.items():
        for noisy in (False, True):
            cfg = {"plant": plant, "force_constant_n_per_a": 1.0, "excitation": exc}
            if noisy:
                cfg["sensor_noise"] = NOISE
            drv = SimDriver(cfg)
            drv.configure(context)
            drv.activate()
            us = per_tick_us(drv, args.ticks)
            gen = parse_excitation(exc, period_s=PERIOD_NS * 1e-9)
            blk = np.zeros((drv.block_ticks, 3))
            times = []
            for i in range(50):
                t0 = time.perf_counter()
                gen.fill(i * drv.block_ticks, blk)
                if noisy:
                    drv.sensors.fill(drv._noise)
                times.append(time.perf_counter() - t0)
            refill_us = float(np.median(times)) * 1e6
            steps = fill_steps_us(drv, 50)
            print(
                f"{name:<10} {'yes' if noisy else 'no':<6} {us:8.2f} {us / ref_us:6.1f} "
                f"{1e6 / us:9.0f} {refill_us:11.0f} us {len(steps) / 50:6.0f} "
                f"{np.median(steps):9.1f} us {np.max(steps):6.1f} us"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
