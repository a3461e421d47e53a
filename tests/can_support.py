"""Shared pieces of the CAN driver tests: a small synthetic plant, a rig on a virtual bus,
the checks that hold however late a loaded machine makes the rig, and a CAN run config."""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path

import numpy as np
import yaml

from hilrt.drivers.can import CanDriver
from hilrt.drivers.can.bus import open_bus
from hilrt.drivers.can.dbc import load_layout
from hilrt.drivers.can.rigsim import RigSimulator
from hilrt.rt.driver.interface import DriverContext, Reading
from hilrt.rt.formats.channels import PLANT_INPUTS, PLANT_OUTPUTS
from hilrt.rt.formats.ssfile import PlantFile, load_controller, load_plant, parse_plant
from hilrt.rt.signals.excitation import parse_excitation

REPO = Path(__file__).resolve().parents[1]
DBC = REPO / "config" / "can" / "stewart.dbc"
CONTROLLER_1KHZ = REPO / "config" / "controllers" / "hinf_1khz.yaml"
K_M = 10.0  # N/A
PERIOD_NS = 50_000_000
"""50 ms: the rig runs in a thread of this (shared, 2-core) test process, so the read
deadline (0.9 period) must be long enough for thread wake-ups under load. The
timing convention and the exact plant replay do not depend on the rate."""
EXCITATION = {"type": "sine", "frequency_hz": 3.0, "amplitude_mps2": 0.5, "ramp_s": 0.05}
STEP_MPS2 = 0.001  # the shipped DBC's acceleration step (checked in test_can_dbc)
TOL = STEP_MPS2 / 2 + 1e-9
_channels = itertools.count()


def synthetic_plant(seed: int = 1) -> PlantFile:
    """Three lightly damped modes (8, 14, 31 Hz), random but fixed couplings, scaled so
    0.5 m/s^2 base motion and +-3 N leg forces stay well inside the DBC's +-16 m/s^2."""
    rng = np.random.default_rng(seed)
    blocks = []
    for f_hz, zeta in ((8.0, 0.05), (14.0, 0.03), (31.0, 0.08)):
        w = 2 * math.pi * f_hz
        blocks.append(np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]]))
    n = 2 * len(blocks)
    A = np.zeros((n, n))
    for i, b in enumerate(blocks):
        A[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = b
    B = np.zeros((n, len(PLANT_INPUTS)))
    B[1::2, :] = rng.normal(0.0, 1.0, (n // 2, len(PLANT_INPUTS)))
    C = rng.normal(0.0, 1.0, (len(PLANT_OUTPUTS), n)) * np.tile([30.0, 0.3], n // 2)
    C[9:] *= 1e-4  # strokes in m
    D = rng.normal(0.0, 0.05, (len(PLANT_OUTPUTS), len(PLANT_INPUTS)))
    D[9:] = 0.0
    data = {
        "format": "hilrt.plant/1",
        "name": "synthetic-3-mode",
        "inputs": [{"name": s.name, "unit": s.unit} for s in PLANT_INPUTS],
        "outputs": [{"name": s.name, "unit": s.unit} for s in PLANT_OUTPUTS],
        "A": A.tolist(),
        "B": B.tolist(),
        "C": C.tolist(),
        "D": D.tolist(),
    }
    return parse_plant(data, "synthetic")


def new_channel() -> str:
    """A fresh virtual-bus channel name (tests never share a bus)."""
    return f"hilrt-test-{next(_channels)}"


def excitation(period_s: float, seed: int = 0):
    exc_seed, _ = np.random.SeedSequence(seed).spawn(2)  # as SimDriver derives it
    return parse_excitation(EXCITATION, period_s=period_s, seed=exc_seed)


def make_rig(channel: str, plant: PlantFile, *, faults=(), dbc: Path = DBC) -> RecordingRig:
    bus = open_bus({"interface": "virtual", "channel": channel}, "test")
    layout = load_layout(dbc, current_limit_a=0.42)
    rig = RecordingRig(
        bus,
        layout,
        plant,
        period_s=PERIOD_NS * 1e-9,
        force_constant_n_per_a=K_M,
        excitation=excitation(PERIOD_NS * 1e-9),
        faults=faults,
    )
    return rig


def driver_config(channel: str, **extra) -> dict:
    cfg = {
        "bus": {"interface": "virtual", "channel": channel, "bitrate": 1_000_000},
        "dbc": str(DBC),
        "current_limit_a": 0.42,
        "deadline_fraction": 0.9,
    }
    cfg.update(extra)
    return cfg


def context(period_ns: int = PERIOD_NS, **kw) -> DriverContext:
    """The loop's context for a driver of the run config "run.yaml" (0.42 A clip)."""
    return DriverContext(period_ns=period_ns, source="run.yaml", **kw)


def make_driver(
    channel: str, period_ns: int = PERIOD_NS, *, free_run: bool = False, **extra
) -> CanDriver:
    """A configured, active driver on the virtual ``channel``; ``free_run``: in lockstep
    with the rig (each read waits for the whole answer), else the real-time deadline."""
    d = CanDriver(driver_config(channel, **extra))
    d.configure(context(period_ns, free_run=free_run))
    d.activate()
    return d


def current_sequence(n: int, seed: int = 3) -> np.ndarray:
    """(n, 6) currents in A, exactly representable in the DBC (multiples of 2e-5 A)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None] * PERIOD_NS * 1e-9
    i = 0.2 * np.sin(2 * np.pi * np.array([0.5, 0.7, 1.1, 1.3, 1.7, 2.3]) * t)
    i += rng.normal(0.0, 0.02, i.shape)
    return np.round(np.clip(i, -0.42, 0.42) / 2e-5) * 2e-5


class RecordingRig(RigSimulator):
    """The rig simulator, keeping every accepted command as (rig tick, currents A, enable)
    and the reading it sampled at each SYNC (``samples[tick]``, before encoding)."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.received: list[tuple[int, np.ndarray, np.ndarray]] = []
        self.samples: dict[int, np.ndarray] = {}

    def handle(self, msg) -> None:
        n = self.counters["commands"]
        super().handle(msg)
        if self.counters["commands"] != n:
            self.received.append((self.tick, self.current_a.copy(), self.enabled.copy()))

    def _respond(self, k: int, counter: int) -> None:
        self.samples[k] = self.reading.copy()
        super()._respond(k, counter)

    def commands_by_tick(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """What the amplifier held after each tick's commands: tick -> (currents A, enable)."""
        return {k: (c, en) for k, c, en in self.received}


RECEIVED_COUNTERS = (
    "frames_ok",
    "unknown_id",
    "bad_dlc",
    "decode_error",
    "stale_counter",
    "duplicate",
    "error_frames",
    "status_frames",
    "status_stale",
    "status_bad",
)
"""The driver counters of which every frame it receives increments exactly one."""


def settle(drv: CanDriver, rig: RigSimulator, max_ticks: int = 50) -> None:
    """Read (0 A, nothing logged) until one SYNC is answered with every frame, at most
    ``max_ticks`` times: the rig answers in order, so every frame it sent before has then
    been received and counted. Then wait for the rig to finish that answer."""
    reading = Reading()
    for _ in range(max_ticks):
        missing = drv.counters["missing_frames"]
        drv.read(reading, 0, drv.context.clock_ns())
        if drv.counters["missing_frames"] == missing:
            break
    else:
        raise AssertionError(f"the rig did not answer one SYNC in {max_ticks} ticks")
    with rig._lock:  # the rig holds it while it answers a SYNC
        pass


def assert_counted_and_safe(log, drv: CanDriver, rig: RecordingRig, frames: int = 3) -> None:
    """What holds however late the machine made the rig, checked after :func:`settle`:
    every frame the rig sent is counted once; every missing frame of a tick is counted and
    its channels are invalid; every valid channel carries the rig's own sample of that tick
    (a late frame is never taken for a later tick's); every fault tick is counted and the
    amplifier got 0 A, disabled, for it."""
    missing, fault_ticks = drv.counters["missing_frames"], drv.counters["fault_ticks"]
    settle(drv, rig)
    sent = rig.counters["frames_sent"]
    assert sum(drv.counters[c] for c in RECEIVED_COUNTERS) == sent, drv.counters
    width = log.valid.shape[1] // frames
    holes = sum(
        int(np.count_nonzero(~log.valid[:, width * f : width * (f + 1)].all(axis=1)))
        for f in range(frames)
    )
    assert missing == holes
    samples = np.array([rig.samples[k] for k in range(len(log.valid))])
    err = np.where(log.valid, np.abs(log.values - samples), 0.0)
    assert err.max() <= TOL, f"a valid channel off the rig's sample by {err.max()} m/s^2"
    assert fault_ticks == int(np.count_nonzero(log.fault))
    got = rig.commands_by_tick()
    for k in np.flatnonzero(log.fault):
        if int(k) in got:
            c, en = got[int(k)]
            assert not en.any() and not c.any(), f"tick {k}: {c} A, enable {en}"


class SlowRig(RecordingRig):
    """A rig that answers the SYNCs of ``slow_ticks`` ``delay_s`` late (a starved process)."""

    def __init__(self, *args, slow_ticks: set[int], delay_s: float, **kw):
        super().__init__(*args, **kw)
        self.slow_ticks, self.delay_s = slow_ticks, delay_s

    def _respond(self, k: int, counter: int) -> None:
        if k in self.slow_ticks:
            time.sleep(self.delay_s)
        super()._respond(k, counter)


def stewart_rig(cls: type[RecordingRig], channel: str, rate_hz: float, k_m: float, **kw):
    """A ``cls`` rig playing the shipped undamped Stewart plant at ``rate_hz`` under a 10 Hz,
    0.3 m/s^2 base sine, k_M ``k_m`` N/A, on the virtual ``channel``."""
    from loop_support import PLANT_UNDAMPED

    return cls(
        open_bus({"interface": "virtual", "channel": channel}, "rig"),
        load_layout(DBC, current_limit_a=0.42),
        load_plant(PLANT_UNDAMPED),
        period_s=1.0 / rate_hz,
        force_constant_n_per_a=k_m,
        excitation=parse_excitation(
            {"type": "sine", "frequency_hz": 10.0, "amplitude_mps2": 0.3}, period_s=1.0 / rate_hz
        ),
        **kw,
    )


def can_run_config(
    tmp_path: Path, channel: str, *, loop: dict, supervisor: dict, driver=None, **sections
) -> tuple[Path, Path]:
    """A ``hilrt.run/1`` file in ``tmp_path`` for a run of the shipped 1 kHz controller over
    the virtual ``channel`` with the shipped DBC, live server off (no port shared with
    other runs); ``driver`` adds keys to the driver section. Returns (config, log path)."""
    log = tmp_path / "run.mcap"
    cfg = tmp_path / "run.yaml"
    bus = {"interface": "virtual", "channel": channel, "bitrate": 1_000_000}
    doc = {
        "format": "hilrt.run/1",
        "controller": str(CONTROLLER_1KHZ),
        "loop": loop,
        "supervisor": supervisor,
        "driver": {"name": "can", "bus": bus, "dbc": str(DBC), "deadline_fraction": 0.95}
        | (driver or {}),
        "log": {"path": str(log)},
        "live": {"enabled": False},
    }
    cfg.write_text(yaml.safe_dump(doc | sections))
    return cfg, log


def controller_k_m() -> float:
    """k_M of the shipped 1 kHz controller file, N/A."""
    return load_controller(CONTROLLER_1KHZ).saturation.force_constant_n_per_a
