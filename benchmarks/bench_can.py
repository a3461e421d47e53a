"""CAN driver throughput and CPU cost over python-can's virtual bus, against the rig simulator.

    .venv/bin/python benchmarks/bench_can.py [--ticks 3000]

Prints, all measured in this one run (2 shared cores: compare ratios, not absolutes):

* ticks/s achievable with driver + rig simulator (rig in a thread of this
  process, as the virtual bus requires) - free running, no pacing;
* CPU time per tick of the driver thread (``time.thread_time``), split by where it
  is spent (cProfile with a thread-CPU timer, grouped by package): python-can,
  cantools, hilrt, other;
* the same cantools / python-can calls in isolation (per call);
* per-tick memory: tracemalloc peak above baseline during a tick and net growth
  over many ticks (python-can allocates a Message per received frame; cantools a
  dict per decode/encode - the driver reuses its Message objects and dicts for
  everything it sends).
"""

from __future__ import annotations

import argparse
import cProfile
import math
import pstats
import time
import tracemalloc
from pathlib import Path

import numpy as np

from hilrt.drivers.can import CanDriver
from hilrt.drivers.can.bus import open_bus
from hilrt.drivers.can.dbc import load_layout
from hilrt.drivers.can.rigsim import RigSimulator
from hilrt.rt.driver.interface import Command, DriverContext, Reading
from hilrt.rt.formats.channels import PLANT_INPUTS, PLANT_OUTPUTS
from hilrt.rt.formats.ssfile import load_plant, parse_plant
from hilrt.rt.signals.excitation import parse_excitation

REPO = Path(__file__).resolve().parents[1]
DBC = REPO / "config/can/stewart.dbc"
PERIOD_NS = 1_000_000  # 1 kHz: what the classic-CAN budget allows (74.65 % of 1 Mbit/s)
K_M = 10.0


def plant():
    p = REPO / "config/plants/stewart_undamped.yaml"
    if p.is_file():
        return load_plant(p), p.name
    rng = np.random.default_rng(1)
    n = 6
    A = np.zeros((n, n))
    for i, f in enumerate((8.0, 14.0, 31.0)):
        w = 2 * math.pi * f
        A[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = [[0, 1], [-w * w, -0.1 * w]]
    B = np.zeros((n, len(PLANT_INPUTS)))
    B[1::2] = rng.normal(0, 1, (3, len(PLANT_INPUTS)))
    data = {
        "format": "hilrt.plant/1",
        "inputs": [{"name": s.name, "unit": s.unit} for s in PLANT_INPUTS],
        "outputs": [{"name": s.name, "unit": s.unit} for s in PLANT_OUTPUTS],
        "A": A.tolist(),
        "B": B.tolist(),
        "C": (rng.normal(0, 1, (len(PLANT_OUTPUTS), n)) * 10).tolist(),
        "D": np.zeros((len(PLANT_OUTPUTS), len(PLANT_INPUTS))).tolist(),
    }
    return parse_plant(data, "synthetic"), "synthetic 3-mode plant"


def setup(channel: str):
    p, _ = plant()
    layout = load_layout(DBC, current_limit_a=0.42)
    period_s = PERIOD_NS * 1e-9
    exc = parse_excitation(
        {"type": "sine", "frequency_hz": 10.0, "amplitude_mps2": 0.5}, period_s=period_s
    )
    rig = RigSimulator(
        open_bus({"interface": "virtual", "channel": channel}, "bench"),
        layout,
        p,
        period_s=period_s,
        force_constant_n_per_a=K_M,
        excitation=exc,
    )
    rig.start_thread()
    drv = CanDriver(
        {
            "bus": {"interface": "virtual", "channel": channel, "bitrate": 1_000_000},
            "dbc": str(DBC),
            "deadline_fraction": 0.9,
        }
    )
    drv.configure(DriverContext(period_ns=PERIOD_NS, source="bench"))
    drv.activate()
    return rig, drv


def tick_loop(drv, n, reading, command):
    for k in range(n):
        t_ns = time.monotonic_ns()
        drv.read(reading, k, t_ns)
        command.current_a[:] = 0.1 * math.sin(k * 0.01)
        command.enable = True
        drv.write(command, k, t_ns)


def group(stats: pstats.Stats) -> dict[str, float]:
    out = dict.fromkeys(
        (
            "python-can",
            "cantools",
            "hilrt driver",
            "deepcopy (virtual bus send)",
            "queue + locks (waiting)",
            "logging (python-can)",
            "other",
        ),
        0.0,
    )
    for (file, _, name), (_, _, tottime, _, _) in stats.stats.items():
        out[group_of(file, name)] += tottime
    return out


def group_of(file: str, name: str) -> str:
    f = file.replace("\\", "/")
    if "/can/" in f and "site-packages" in f:
        return "python-can"
    if "/cantools/" in f or "bitstruct" in f:
        return "cantools"
    if "/drivers/can/" in f:
        return "hilrt driver"
    if f.endswith("/copy.py") or "deepcopy" in name:
        return "deepcopy (virtual bus send)"
    if f.endswith(("/queue.py", "/threading.py")) or "acquire" in name or "wait" in name:
        return "queue + locks (waiting)"
    if "logging" in f:
        return "logging (python-can)"
    return "other"


def isolated(n: int = 20000) -> dict[str, float]:
    """Per-call thread CPU time (us) of the library calls the driver makes per tick."""
    import can

    layout = load_layout(DBC, current_limit_a=0.42)
    f = layout.sensors[0]
    data = f.message.encode(dict.fromkeys(f.names, 1.0) | {"counter": 3})
    c = layout.commands[0]
    values = dict.fromkeys(c.names, 0.1) | {"enable": 1, "counter": 3}
    tx = open_bus({"interface": "virtual", "channel": "bench-iso"}, "bench")
    rx = open_bus({"interface": "virtual", "channel": "bench-iso"}, "bench")
    msg = can.Message(arbitration_id=0x180, is_extended_id=False, data=data)
    res = {}
    for name, fn in (
        ("cantools decode (1 sensor frame)", lambda: f.message.decode(data, decode_choices=False)),
        ("cantools encode (1 command frame)", lambda: c.message.encode(values, strict=False)),
        ("can.Message() construction", lambda: can.Message(arbitration_id=0x180, data=data)),
        ("virtual bus send+recv (1 frame)", lambda: (tx.send(msg), rx.recv(0.1))),
    ):
        t0 = time.thread_time()
        for _ in range(n):
            fn()
        res[name] = (time.thread_time() - t0) / n * 1e6
    tx.shutdown()
    rx.shutdown()
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=3000)
    args = ap.parse_args()
    n = args.ticks
    _, plant_name = plant()
    print(
        f"CAN driver + rig simulator over python-can virtual bus ({plant_name}), "
        f"{n} ticks, layout {DBC.name}"
    )

    rig, drv = setup("bench-run")
    reading, command = Reading(), Command()
    tick_loop(drv, 200, reading, command)  # warm up
    w0, c0 = time.perf_counter(), time.thread_time()
    tick_loop(drv, n, reading, command)
    wall, cpu = time.perf_counter() - w0, time.thread_time() - c0
    print(f"  throughput          : {n / wall:8.0f} ticks/s  (wall {wall * 1e6 / n:7.1f} us/tick)")
    print(
        f"  driver thread CPU   : {cpu * 1e6 / n:8.1f} us/tick "
        f"({100 * cpu / wall:.0f} % of wall; the rest waits for the rig thread)"
    )
    missing = drv.counters["missing_frames"]
    print(
        f"  frames ok / missing : {drv.counters['frames_ok']} / {missing} "
        f"(missing = rig thread later than the 0.9 ms deadline on this shared machine)"
    )

    prof = cProfile.Profile(time.thread_time)
    prof.enable()
    tick_loop(drv, n, reading, command)
    prof.disable()
    groups = group(pstats.Stats(prof))
    total = sum(groups.values())
    print("  driver thread CPU by package (cProfile, thread CPU timer, profiler overhead incl.):")
    for k, v in groups.items():
        print(f"    {k:28s} {v * 1e6 / n:7.1f} us/tick  {100 * v / total:5.1f} %")

    tracemalloc.start()
    tick_loop(drv, 50, reading, command)
    base, _ = tracemalloc.get_traced_memory()
    tracemalloc.reset_peak()
    tick_loop(drv, 1, reading, command)
    _, peak = tracemalloc.get_traced_memory()
    growth = []
    for m in (1000, 4000):
        before = tracemalloc.take_snapshot()
        tick_loop(drv, m, reading, command)
        after = tracemalloc.take_snapshot()
        growth.append(sum(s.size_diff for s in after.compare_to(before, "filename")))
    tracemalloc.stop()
    print(
        f"  memory per tick     : peak {peak - base} B above baseline in one tick; "
        f"net growth {growth[0]} B over 1000 ticks, {growth[1]} B over the next 4000"
    )
    top = sorted(
        ((v[2], k) for k, v in pstats.Stats(prof).stats.items() if group_of(k[0], k[2]) == "other"),
        reverse=True,
    )[:4]
    print("  largest 'other' entries: " + ", ".join(f"{k[2]} {t * 1e6 / n:.1f} us" for t, k in top))
    drv.deactivate()
    drv.close()
    rig.close()

    print("  isolated library calls (thread CPU per call):")
    for k, v in isolated().items():
        print(f"    {k:36s} {v:7.2f} us")
    layout = load_layout(DBC, current_limit_a=0.42)
    print(
        f"  per tick the driver makes {len(layout.sensors)} decodes, "
        f"{1 + len(layout.commands)} encodes, {1 + len(layout.commands)} sends, "
        f"{len(layout.sensors)}+ receives"
    )


if __name__ == "__main__":
    main()
