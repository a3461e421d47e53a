"""The simulated rig of the identification round trip: platform.yaml perturbed within its
tolerances, and a free-running identification run on it (shared by the test and the benchmark)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from hilrt.rt.formats.ssfile import save_plant
from hilrt.rt.paths import CONTROLLERS_DIR, PLATFORM_FILE
from hilrt.tools.design.platform import load_platform
from hilrt.tools.identification.rigmodel import RigParameters, rig_plant

STIFFNESS_FACTORS = np.array([1.15, 0.85, 1.10, 0.90, 1.05, 0.95])
"""Per-leg stiffness spread, +-15 %."""
K_M_FACTORS = np.array([1.20, 1.22, 1.18, 1.21, 1.19, 1.20])
"""k_M +20 % (with a +-2 % spread between legs)."""
COM_SHIFT_M = np.array([0.003, -0.004, 0.0])
"""Payload centre of mass moved by 5 mm."""
SENSITIVITY = np.array([1.0, 1.0, 0.95, 1.0, 1.0, 1.0])
"""Accelerometer of leg 3 at -5 %."""
DAMPING_FACTOR = 1.0
"""The leg damping as the file's: the issue's rig changes only the values above. (A more
damped rig has less resonance to reduce: the z-reduction requirement is relative to the
rig's own uncontrolled peak, docs/identification.md.)"""
NOISE = {"legs_rms_mps2": 0.002, "payload_rms_mps2": 0.002, "base_rms_mps2": 0.002}


def perturbed_rig():
    """(platform, true RigParameters, prior damping) of the perturbed simulated rig."""
    platform = load_platform(PLATFORM_FILE)
    c = platform.damping_n_s_per_m["undamped"]
    truth = RigParameters(
        platform.leg_stiffness_n_per_m * STIFFNESS_FACTORS,
        c * DAMPING_FACTOR,
        np.array(platform.payload_com_m) + COM_SHIFT_M,
        K_M_FACTORS.copy(),
        SENSITIVITY.copy(),
    )
    return platform, truth, c


def run_config(folder: Path, mode: str, duration_s: float, amplitude_n: float) -> Path:
    """Write the perturbed plant and a free-running identification run config."""
    platform, truth, _ = perturbed_rig()
    plant = rig_plant(platform, truth, "perturbed_rig", {"test": "identification round trip"})
    save_plant(plant, folder / "rig.yaml")
    cfg = {
        "format": "hilrt.run/1",
        "controller": str(CONTROLLERS_DIR / "hinf_5khz.yaml"),
        "loop": {"rate_hz": 5000, "duration_s": duration_s, "free_run": True},
        "realtime": {"priority": None, "lock_memory": False, "cpu_dma_latency_us": None},
        "driver": {
            "name": "sim",
            "plant": "rig.yaml",
            "seed": 3,
            "excitation": {"type": "random", "f0_hz": 1.0, "f1_hz": 300.0, "rms_mps2": 0.2},
            "sensor_noise": NOISE,
        },
        "identification": {
            "signal": "multisine",
            "mode": mode,
            "amplitude_n": amplitude_n,
            "f0_hz": 2.0,
            "f1_hz": 200.0,
            "period_s": 4.0,
        },
        "log": {"path": f"id-{mode}.mcap"},
        "live": {"enabled": False},  # no port shared with other runs
    }
    path = folder / f"id-{mode}.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def run(folder: Path, mode: str, duration_s: float, amplitude_n: float) -> Path:
    """Run the identification on the simulated rig; the log's path."""
    from hilrt.rt.run.session import execute, load_config

    cfg = load_config(str(run_config(folder, mode, duration_s, amplitude_n)))
    execute(cfg, status=False)
    return folder / f"id-{mode}.mcap"


def can_run_config(folder: Path, duration_s: float, period_s: float, channel: str) -> Path:
    """config/can.yaml at its 1 kHz on python-can's virtual bus, the perturbed rig in the
    rig simulator (driver.rig), an open-loop multisine; no real-time."""
    from hilrt.rt.formats.ssfile import load_controller
    from hilrt.rt.paths import CONFIG_DIR

    platform, truth, _ = perturbed_rig()
    save_plant(rig_plant(platform, truth, "perturbed_rig", {}), folder / "rig.yaml")
    cfg = yaml.safe_load((CONFIG_DIR / "can.yaml").read_text())
    ctrl = CONTROLLERS_DIR / "hinf_1khz.yaml"
    cfg["controller"] = str(ctrl)
    cfg["supervisor"]["start"] = "armed"
    cfg["supervisor"]["calibrate_s"] = 0.0  # the rig's shaker runs from tick 0: no window
    cfg["loop"].update(duration_s=duration_s, free_run=True)
    cfg["realtime"] = {"priority": None, "lock_memory": False, "cpu_dma_latency_us": None}
    driver = cfg["driver"]
    driver["bus"] = {"interface": "virtual", "channel": channel, "bitrate": 1_000_000}
    driver["dbc"] = str(CONFIG_DIR / "can" / "stewart.dbc")
    driver["rig"] = {
        "plant": "rig.yaml",
        "force_constant_n_per_a": load_controller(ctrl).saturation.force_constant_n_per_a,
        "excitation": {"type": "random", "f0_hz": 1.0, "f1_hz": 300.0, "rms_mps2": 0.2},
        "seed": 3,
    }
    cfg["identification"] = {
        "signal": "multisine",
        "amplitude_n": 1.5,
        "f0_hz": 2.0,
        "f1_hz": 200.0,
        "period_s": period_s,
    }
    cfg["log"] = {"path": "id-can.mcap"}
    cfg["live"] = {"enabled": False}  # no port shared with other runs
    path = folder / "id-can.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def can_run(folder: Path, duration_s: float, period_s: float, channel: str):
    """Run :func:`can_run_config` in virtual time: the rig simulator answers each frame the
    driver sends inside that send (no rig thread), and the driver's clock is the rig's,
    one period per tick (moved on by the tick's commands), so a loaded machine cannot make
    a frame late (the frames, their DBC coding, counters, status frames and deadlines are
    the real driver's and rig's). Returns
    (log path, the rig's applied current per SYNC in A, (n_sync, 6))."""
    import types

    import hilrt.drivers.can.driver as can_driver
    from hilrt.drivers.can.rigsim_cli import rig_from_run_config
    from hilrt.rt.run.session import execute, load_config

    path = can_run_config(folder, duration_s, period_s, channel)
    rig = rig_from_run_config(path)
    applied = []
    on_sync = rig._on_sync
    clock = {"ns": 0}

    def record_and_step(msg):
        applied.append(np.where(rig.enabled, rig.current_a, 0.0))
        on_sync(msg)

    def monotonic_ns() -> int:
        clock["ns"] += 1
        return clock["ns"]

    rig._on_sync = record_and_step
    real_open, real_time = can_driver.open_bus, can_driver.time

    def open_inline(kwargs, source):
        bus = real_open(kwargs, source)
        send = bus.send

        def send_and_answer(msg, timeout=None):
            send(msg, timeout)
            rig.handle(msg)
            if msg.arbitration_id != rig.layout.sync.frame_id:  # a command: the tick's end
                clock["ns"] = max(clock["ns"], len(applied) * round(rig.period_s * 1e9))

        bus.send = send_and_answer
        return bus

    can_driver.open_bus = open_inline
    can_driver.time = types.SimpleNamespace(monotonic_ns=monotonic_ns)
    try:
        execute(load_config(str(path)), status=False)
    finally:
        can_driver.open_bus, can_driver.time = real_open, real_time
        rig.close()
    return folder / "id-can.mcap", np.array(applied)


def write_true_platform(folder: Path, identified: Path) -> tuple[Path, Path]:
    """The perturbed rig as a hilrt.platform/3 file (the identified file's requirements and
    tolerance set, the TRUE per-leg values) and its undamped plant; (platform, plant) paths."""
    from hilrt.tools.design.stewart import build_plant

    platform, truth, _ = perturbed_rig()
    data = yaml.safe_load(identified.read_text())
    data["format"] = "hilrt.platform/3"
    legs = data["legs"]
    legs["stiffness_n_per_m"] = [float(v) for v in truth.stiffness_n_per_m]
    legs["accelerometer_sensitivity"] = [float(v) for v in truth.sensitivity]
    legs["damping_n_s_per_m"]["undamped"] = float(truth.damping_n_s_per_m)
    km = platform.force_constant_n_per_a * truth.actuator_gain
    data["actuator"]["force_constant_n_per_a"] = [float(v) for v in km]
    data["payload"]["com_offset_m"] = [float(v) for v in truth.payload_com_m]
    data.pop("provenance", None)
    path = folder / "true_platform.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    plant = folder / "true_stewart_undamped.yaml"
    save_plant(build_plant(load_platform(path), "undamped"), plant)
    return path, plant


def margins_on(controller: Path, platform_path: Path, plant_path: Path):
    """(Margins, Requirements) of ``controller`` as `hilrt check` computes them."""
    from hilrt.rt.formats.ssfile import load_controller, load_plant
    from hilrt.rt.formats.yamlio import load_yaml_mapping
    from hilrt.tools.design.check import nominal_latency
    from hilrt.tools.design.margins import compute_margins, parse_requirements, parse_tolerances
    from hilrt.tools.design.platform import parse_platform
    from hilrt.tools.design.stewart import for_controller_k_m
    from hilrt.tools.design.synthesis import parse_settings

    ctrl = load_controller(controller)
    data = load_yaml_mapping(platform_path)
    src = str(platform_path)
    platform, plant, _ = for_controller_k_m(
        parse_platform(data, src), load_plant(plant_path), ctrl.saturation.force_constant_n_per_a
    )
    settings = parse_settings(data, src)
    req = parse_requirements(data, src)
    m = compute_margins(
        plant,
        ctrl,
        band_hz=settings.band_hz,
        requirements=req,
        nominal_latency_ticks=nominal_latency(ctrl, settings, None),
        platform=platform,
        tolerances=parse_tolerances(data, src),
    )
    return m, req


def stepped_sine_run(folder: Path, steps: int, dwell_s: float) -> Path:
    """An open-loop stepped sine at 1 kHz on the perturbed rig (sim driver): ``steps``
    frequencies, every leg in turn, then the log's path."""
    from hilrt.rt.run.session import execute, load_config

    n = steps * 6 * dwell_s
    path = run_config(folder, "open_loop", 1.5 + n, 1.5)
    cfg = yaml.safe_load(path.read_text())
    cfg["controller"] = str(CONTROLLERS_DIR / "hinf_1khz.yaml")
    cfg["loop"]["rate_hz"] = 1000
    cfg["identification"] = {
        "signal": "stepped_sine",
        "amplitude_n": 1.0,
        "f0_hz": 4.0,
        "f1_hz": 100.0,
        "steps": steps,
        "dwell_s": dwell_s,
    }
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    execute(load_config(str(path)), status=False)
    return folder / "id-open_loop.mcap"


def redesign_and_check(out: Path, folder: Path):
    """`hilrt synth OUT/identified_platform.yaml --accept-failures`, then `hilrt check` of
    that controller on the TRUE rig (:func:`write_true_platform` into ``folder``): the two
    CompletedProcess and the controller's path."""
    import subprocess
    import sys

    ctrl = out / "ctl" / "controller.yaml"
    cli = [sys.executable, "-m", "hilrt.tools.cli.main"]
    identified = out / "identified_platform.yaml"
    synth = subprocess.run(
        [*cli, "synth", str(identified), "-o", str(ctrl), "--accept-failures"],
        capture_output=True,
        text=True,
        timeout=1200,
    )
    if synth.returncode != 0:
        return synth, None, ctrl
    true_platform, true_plant = write_true_platform(folder, identified)
    check = subprocess.run(
        [*cli, "check", str(ctrl), "--plant", str(true_plant), "--platform", str(true_platform)],
        capture_output=True,
        text=True,
        timeout=1200,
    )
    return synth, check, ctrl
