"""CAN rig simulator: the rig's end of the bus, played by the simulated plant.

It answers each SYNC like the real accelerometer interface and applies the
received current commands like the amplifier, with the timing convention of
:mod:`hilrt.drivers.sim.plant`: on SYNC k it advances the plant with the forces
``k_M * current`` received for tick k-1 (0 when the enable bit is clear), then
samples ``y[k]`` with the excitation's base acceleration ``a[k]`` and sends the
sensor frames carrying SYNC k's counter. When the layout has a status frame, the rig
sends it first in its answer to a SYNC: at the first SYNC, whenever its cycle time has
passed since the last one (in SYNCs of ``period_s``), and at once when the interlock
changes (``interlock_open`` in the fault schedule, or :attr:`interlock_closed`).
Same plant file, same excitation
(:func:`hilrt.rt.signals.excitation.parse_excitation`, same seed derivation as
the sim driver) -> the same readings as the ``sim`` driver, within the DBC
quantization.

Config: the ``rig:`` mapping inside the CAN driver's section of the run config::

    driver:
      name: can
      bus: {interface: virtual, channel: hilrt, bitrate: 1000000}
      dbc: ../can/stewart.dbc
      rig:                               # read by the rig simulator only
        plant: ../plants/stewart_undamped.yaml
        force_constant_n_per_a: 10.0
        excitation: {type: sine, frequency_hz: 10, amplitude_mps2: 0.5}
        seed: 0
        faults: [{kind: drop, at_tick: 100, ticks: 3, frame: 0}]
        realism: {actuation_latency_ticks: 0.8}   # drivers/sim/realism.py; 1.0 = next SYNC
        command_timing: {apply: on_receipt, compute_s: 5.0e-5}   # or apply: next_sync

``command_timing`` (optional) derives each leg's actuation latency from the bus instead
of one hand-set ``realism.actuation_latency_ticks`` (give one or the other): with
``apply: on_receipt`` the amplifier applies a command frame when it has arrived, at
``(bits of SYNC + sensor frames [+ status] + compute_s * bitrate + bits of the command
frames up to and including this leg's) / bitrate`` after SYNC, worst-case stuffed bits
(:func:`hilrt.drivers.can.budget.frame_bits`), so legs on a later frame land later;
``apply: next_sync`` applies every leg at the next SYNC (1 period).
:func:`command_latency_ticks` computes it.

Run it on the other end of a real or virtual CAN bus (a separate process; with
``udp_multicast`` or ``socketcan`` on vcan across processes)::

    python -m hilrt.drivers.can.rigsim_cli RUN_CONFIG [--rate-hz 1000] [--bus-channel vcan0]

python-can's ``virtual`` interface only connects Bus objects of one process, so
tests run :class:`RigSimulator` in a thread (:meth:`RigSimulator.start_thread`) -
a test fixture, never in the loop process in production.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hilrt.drivers.can.budget import frame_bits
from hilrt.drivers.can.bus import budget_bitrate_bps, bus_kwargs, open_bus
from hilrt.drivers.can.dbc import (
    COUNTER,
    ENABLE,
    INTERLOCK_CLOSED,
    STATUS_COUNTER,
    SYNC_COUNTER,
    CanLayout,
    load_layout,
)
from hilrt.drivers.can.faults import (
    CAN_ERR_BUSERROR,
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_PROT,
    CAN_ERR_RESTARTED,
    FRAME_FAULTS,
    RigFault,
)
from hilrt.drivers.sim.plant import DiscretePlant
from hilrt.drivers.sim.realism import Realism, parse_realism
from hilrt.rt.core.sampled import N_EXOGENOUS
from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import N_LEGS, READING_CHANNELS
from hilrt.rt.formats.ssfile import DEFAULT_CURRENT_LIMIT_A, PlantFile, load_plant
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.signals.excitation import Excitation, parse_excitation
from hilrt.rt.validate import Fields, positive

N_MEASURED = 9
"""Reading channels that are plant outputs (6 legs + 3 payload), then 3 base channels."""
UNKNOWN_ID = 0x7FF
DEFAULT_COMMAND_TIMEOUT_TICKS = 3


class RigSimulator:
    """The rig on the CAN bus (see module docstring).

    ``bus`` is an open python-can bus; ``layout`` the validated DBC layout;
    ``plant`` a PlantFile stepped at ``period_s``; ``excitation`` a generator from
    :mod:`hilrt.rt.signals.excitation` (None: no base motion).
    """

    def __init__(
        self,
        bus,
        layout: CanLayout,
        plant: PlantFile,
        *,
        period_s: float,
        force_constant_n_per_a: float,
        excitation: Excitation | None = None,
        faults: Iterable[RigFault] = (),
        command_timeout_ticks: int = DEFAULT_COMMAND_TIMEOUT_TICKS,
        block_ticks: int = 1024,
        realism: Realism | None = None,
    ):
        import can

        self._can = can
        self.bus = bus
        self.layout = layout
        rig_plant = plant if realism is None else realism.plant_file(plant)
        self.plant = DiscretePlant(rig_plant, period_s)  # + anti-alias filter if set
        self.period_s = float(period_s)
        self.realism = realism
        """Sensor errors, k_M spread, command latency (drivers.sim.realism); None: ideal."""
        if realism is not None:
            realism.configure(self.plant, self.period_s)
        self.k_m = float(force_constant_n_per_a)
        self.excitation = excitation
        self.faults: list[RigFault] = list(faults)
        self.command_timeout_ticks = int(command_timeout_ticks)
        self._block = np.zeros((block_ticks, 3))
        self._block_start = -block_ticks
        self._w = np.zeros(N_EXOGENOUS)
        self.reading = np.zeros(len(READING_CHANNELS))
        """The last sampled reading (m/s^2, READING_CHANNELS order), before encoding."""
        self.tick = -1
        """Index of the last SYNC processed (-1: none yet)."""
        self.current_a = np.zeros(N_LEGS)
        self.enabled = np.zeros(N_LEGS, dtype=bool)
        self._cmd_counter = np.full(len(layout.commands), -1)
        self._cmd_by_id = {f.frame_id: i for i, f in enumerate(layout.commands)}
        self._last_cmd_tick = -1
        self._sync_counter = -1
        self._held: list[Any] = []
        self._bus_off_until = -1
        self.interlock_closed = True
        """The rig's interlock input (a test may set it; the schedule's interlock_open wins)."""
        self._status_counter = 0
        self._status_last_k = -(1 << 62)
        self._status_last_closed: bool | None = None
        st = layout.status
        self._status_every = (
            0 if st is None else max(1, math.floor(st.cycle_time_s / self.period_s + 1e-9))
        )
        self.counters: dict[str, int] = dict.fromkeys(
            (
                "syncs",
                "sync_gaps",
                "commands",
                "stale_commands",
                "bad_frames",
                "command_timeouts",
                "ignored_while_bus_off",
                "faults_injected",
                "frames_sent",
                "status_sent",
            ),
            0,
        )
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    # ------------------------------------------------------------ API

    def inject(self, kind: str, *, ticks: int = 1, frame: int = 0, at_tick: int | None = None):
        """Inject a fault from the next SYNC on (or at rig tick ``at_tick``)."""
        with self._lock:
            start = self.tick + 1 if at_tick is None else at_tick
            self.faults.append(RigFault(kind, at_tick=start, ticks=ticks, frame=frame))

    def handle(self, msg) -> None:
        """Process one received frame (SYNC or command)."""
        if msg.is_error_frame:
            return
        if msg.arbitration_id == self.layout.sync.frame_id:
            self._on_sync(msg)
            return
        slot = self._cmd_by_id.get(msg.arbitration_id)
        if slot is None:
            return
        if self.tick <= self._bus_off_until:
            self.counters["ignored_while_bus_off"] += 1
            return
        f = self.layout.commands[slot]
        if msg.dlc != f.length:
            self.counters["bad_frames"] += 1
            return
        try:
            d = f.message.decode(bytes(msg.data), decode_choices=False)
        except Exception:
            self.counters["bad_frames"] += 1
            return
        if d[COUNTER] != self._sync_counter:
            self.counters["stale_commands"] += 1
            return
        en = bool(d[ENABLE])
        for name, leg in zip(f.names, f.legs, strict=True):
            self.current_a[leg] = d[name]
            self.enabled[leg] = en
        self._cmd_counter[slot] = self.tick
        self.counters["commands"] += 1
        if np.all(self._cmd_counter == self.tick):
            self._last_cmd_tick = self.tick

    def serve(self, timeout_s: float = 0.05) -> None:
        """Receive and handle frames until :meth:`stop`."""
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout_s)
            except Exception:
                continue
            if msg is not None:
                with self._lock:
                    self.handle(msg)

    def start_thread(self) -> threading.Thread:
        """Serve in a daemon thread (test fixture for the in-process virtual bus)."""
        self._stop.clear()
        self._thread = threading.Thread(target=self.serve, name="can-rigsim", daemon=True)
        self._thread.start()
        return self._thread

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def close(self) -> None:
        self.stop()
        with contextlib.suppress(Exception):
            self.bus.shutdown()

    # ------------------------------------------------------------ the cycle

    def _base_accel(self, k: int) -> np.ndarray:
        if self.excitation is None:
            return self._block[0] * 0.0
        n = self._block.shape[0]
        if k >= self._block_start + n:
            start = self._block_start + n if self._block_start >= 0 else 0
            while k >= start + n:  # skipped SYNCs: keep the excitation's blocks consecutive
                self.excitation.fill(start, self._block)
                start += n
            self.excitation.fill(start, self._block)
            self._block_start = start
        return self._block[k - self._block_start]

    def _on_sync(self, msg) -> None:
        try:
            counter = self.layout.sync.decode(bytes(msg.data), decode_choices=False)[SYNC_COUNTER]
        except Exception:
            self.counters["bad_frames"] += 1
            return
        modulo = self.layout.counter_modulo
        if self._sync_counter >= 0 and counter != (self._sync_counter + 1) % modulo:
            self.counters["sync_gaps"] += 1
        self._sync_counter = counter
        self.counters["syncs"] += 1
        # frames held back last cycle go out now: after the driver's deadline
        for late in self._held:
            self._send(late)
        self._held = []
        k = self.tick + 1
        if k == 0:
            self.plant.reset()
            if self.realism is not None:
                self.realism.reset()
            self._block_start = -self._block.shape[0]
            if self.excitation is not None:
                self.excitation.reset()
        else:
            if self.tick - self._last_cmd_tick >= self.command_timeout_ticks:
                if np.any(self.current_a != 0.0):
                    self.counters["command_timeouts"] += 1
                self.current_a[:] = 0.0  # amplifier timeout: no command -> 0 A
            force = np.where(self.enabled, self.k_m * self.current_a, 0.0)
            if self.realism is None:
                self.plant.advance(force)  # u[k-1] held over [k-1, k)
            else:  # u[k-1] lands realism.latency_ticks late
                self.plant.force_n[:] = force
                self.realism.actuate(self.plant.force_n)
        self.tick = k
        a = self._base_accel(k)
        self._w[:3] = a
        y = self.plant.sample(self._w)
        self.reading[:N_MEASURED] = y[:N_MEASURED]
        self.reading[N_MEASURED:] = a
        if self.realism is not None:
            self.realism.sense(self.reading)
        self._cmd_counter[:] = -1
        self._respond(k, counter)

    def _encode(self, slot: int, counter: int, corrupt: bool = False) -> bytes:
        f = self.layout.sensors[slot]
        values: dict[str, Any] = {COUNTER: counter}
        for i, (name, j) in enumerate(zip(f.names, f.indices, strict=True)):
            v = float(np.clip(self.reading[j], f.minimum[i], f.maximum[i]))
            values[name] = v
        if corrupt:  # an out-of-range raw code in the first signal
            values[f.names[0]] = float(f.minimum[0] - f.step[0])
        return f.message.encode(values, strict=False)

    def _frame(self, frame_id: int, data: bytes, *, error: bool = False):
        return self._can.Message(
            arbitration_id=frame_id, is_extended_id=False, data=data, is_error_frame=error
        )

    def _error_frame(self, class_bits: int, data1: int = 0) -> Any:
        data = bytearray(8)
        data[1] = data1
        return self._frame(class_bits, bytes(data), error=True)

    def _send(self, msg) -> None:
        try:
            self.bus.send(msg)
            self.counters["frames_sent"] += 1
        except Exception:
            pass

    def _send_status(self, k: int, kinds: set[str]) -> None:
        """The status frame, when due (first SYNC, cycle time passed, level changed)."""
        st = self.layout.status
        if st is None or "status_silence" in kinds:
            return
        closed = self.interlock_closed and "interlock_open" not in kinds
        due = k - self._status_last_k >= self._status_every
        if not due and closed == self._status_last_closed:
            return
        if "status_stale" not in kinds or self._status_last_closed is None:
            self._status_counter = (self._status_counter + 1) % st.counter_modulo
        data = st.message.encode(
            {INTERLOCK_CLOSED: int(closed), STATUS_COUNTER: self._status_counter}, strict=False
        )
        self._send(self._frame(st.frame_id, data))
        self._status_last_k = k
        self._status_last_closed = closed
        self.counters["status_sent"] += 1

    def _respond(self, k: int, counter: int) -> None:
        active = [f for f in self.faults if f.active(k)]
        if active:
            self.counters["faults_injected"] += len(active)
        kinds = {f.kind for f in active}
        if "bus_off" in kinds:
            f = next(f for f in active if f.kind == "bus_off")
            if k == f.at_tick:  # the driver's controller reports bus-off, then nothing
                self._send(self._error_frame(CAN_ERR_BUSOFF | CAN_ERR_CRTL))
                self._bus_off_until = f.at_tick + f.ticks - 1
            return
        if k == self._bus_off_until + 1 and self._bus_off_until >= 0:
            self._send(self._error_frame(CAN_ERR_RESTARTED))  # auto-restart (restart-ms)
        if "silence" in kinds:
            return
        self._send_status(k, kinds)
        if "error_frame" in kinds:
            self._send(self._error_frame(CAN_ERR_PROT | CAN_ERR_BUSERROR))
        per_frame: dict[int, set[str]] = {}
        for f in active:
            if f.kind in FRAME_FAULTS:
                per_frame.setdefault(f.frame, set()).add(f.kind)
        out = []
        for slot in range(len(self.layout.sensors)):
            fk = per_frame.get(slot, set())
            if "drop" in fk:
                continue
            data = self._encode(slot, counter, corrupt="bad_payload" in fk)
            if "bad_dlc" in fk:
                data = data[:-1]
            msg = self._frame(self.layout.sensors[slot].frame_id, data)
            if "late" in fk:
                self._held.append(msg)
                continue
            out.append(msg)
            if "duplicate" in fk:
                out.append(self._frame(self.layout.sensors[slot].frame_id, data))
        if "out_of_order" in kinds:
            out.reverse()
        if "unknown_id" in kinds:
            out.insert(0, self._frame(UNKNOWN_ID, bytes(8)))
        for msg in out:
            self._send(msg)


# ------------------------------------------------------------ config


def parse_rig_faults(faults: Any, source: str | None, field: str) -> list[RigFault]:
    """``faults: [{kind, at_tick, ticks, frame}]`` -> RigFaults; InputError naming the entry."""
    if faults is None:
        return []
    if not isinstance(faults, list):
        raise InputError(source, field, "must be a list of {kind, at_tick, ticks, frame}")
    out = []
    for i, entry in enumerate(faults):
        if not isinstance(entry, Mapping):
            raise InputError(source, f"{field}[{i}]", "must be a mapping")
        try:
            out.append(RigFault(**{str(k): v for k, v in entry.items()}))
        except (TypeError, ValueError) as exc:
            raise InputError(source, f"{field}[{i}]", str(exc)) from None
    return out


RIG_KEYS = (
    "plant",
    "force_constant_n_per_a",
    "excitation",
    "seed",
    "faults",
    "realism",
    "command_timing",
)
COMMAND_TIMING_KEYS = ("apply", "compute_s")
APPLY_MODES = ("on_receipt", "next_sync")


def command_latency_ticks(
    layout: CanLayout,
    *,
    period_s: float,
    bitrate_bps: float,
    apply: str = "on_receipt",
    compute_s: float = 0.0,
) -> np.ndarray:
    """Each leg's actuation latency in periods after SYNC (module docstring)."""
    if apply == "next_sync":
        return np.ones(N_LEGS)
    t_bits = sum(frame_bits(n) for _, n in layout.sensor_frames_before_deadline())
    t_bits += compute_s * bitrate_bps
    latency = np.zeros(N_LEGS)
    for frame in layout.commands:
        t_bits += frame_bits(frame.length)
        for leg in frame.legs:
            latency[leg] = t_bits / bitrate_bps / period_s
    return latency


def rig_from_run_config(
    path: str | Path, *, period_s: float | None = None, bus_overrides: Mapping | None = None
) -> RigSimulator:
    """Build the rig simulator from a run config file (see module docstring)."""
    run = load_yaml_mapping(path)
    source = str(path)
    base = Path(path).parent
    drv = run.get("driver")
    if not isinstance(drv, Mapping):
        raise InputError(source, "driver", "missing driver section")
    rig = drv.get("rig")
    if not isinstance(rig, Mapping):
        raise InputError(source, "driver.rig", "missing rig section (plant, excitation, ...)")
    rig_fields = Fields(rig, source, "driver.rig")
    rig_fields.only(RIG_KEYS)
    if period_s is None:  # the run config's loop rate (hilrt.run/1: loop.rate_hz)
        loop = run.get("loop") if isinstance(run.get("loop"), Mapping) else {}
        rate = loop.get("rate_hz")
        if isinstance(rate, int | float) and not isinstance(rate, bool) and 0 < rate < math.inf:
            period_s = 1.0 / float(rate)
    if period_s is None or not period_s > 0:
        raise InputError(
            source, "loop.rate_hz", "loop rate unknown: give loop.rate_hz or --rate-hz"
        )
    kwargs = bus_kwargs(drv.get("bus"), source)
    kwargs.update(bus_overrides or {})
    dbc = drv.get("dbc")
    if not isinstance(dbc, str):
        raise InputError(source, "driver.dbc", "needs the path of the DBC file")
    dbc_path = Path(dbc) if Path(dbc).is_absolute() else base / dbc
    limit = float(drv.get("current_limit_a", DEFAULT_CURRENT_LIMIT_A))
    layout = load_layout(dbc_path, current_limit_a=limit, source=source)
    plant_rel = rig.get("plant")
    if not isinstance(plant_rel, str):
        raise InputError(source, "driver.rig.plant", "missing path of a hilrt.plant/1 file")
    plant = load_plant(Path(plant_rel) if Path(plant_rel).is_absolute() else base / plant_rel)
    k_m = positive(rig.get("force_constant_n_per_a"), source, "driver.rig.force_constant_n_per_a")
    seed = rig.get("seed", 0)
    exc_seed, _ = np.random.SeedSequence(seed).spawn(2)  # as the sim driver derives it
    excitation = parse_excitation(
        rig.get("excitation"),
        period_s=period_s,
        source=source,
        field="driver.rig.excitation",
        base_dir=base,
        seed=exc_seed,
    )
    faults = parse_rig_faults(rig.get("faults"), source, "driver.rig.faults")
    realism = parse_realism(  # the third child of the seed, as the sim driver derives it
        rig.get("realism"),
        source=source,
        field="driver.rig.realism",
        seed=np.random.SeedSequence(seed).spawn(3)[2],
    )
    if rig.get("command_timing") is not None:
        timing = rig_fields.sub("command_timing", COMMAND_TIMING_KEYS)
        latency = command_latency_ticks(
            layout,
            period_s=period_s,
            bitrate_bps=budget_bitrate_bps(drv, kwargs, source),
            apply=timing.choice("apply", APPLY_MODES, "on_receipt"),
            compute_s=timing.number("compute_s", 0.0, lo=0.0, hi=period_s),
        )
        if realism is None:
            realism = parse_realism(
                {}, source=source, field="driver.rig.realism", seed=np.random.SeedSequence(seed)
            )
        elif np.any(realism.latency_ticks):
            raise InputError(
                source,
                "driver.rig.command_timing",
                "give command_timing or realism.actuation_latency_ticks, not both",
            )
        realism.set_latency(latency)
    bus = open_bus(kwargs, source)
    return RigSimulator(
        bus,
        layout,
        plant,
        period_s=period_s,
        force_constant_n_per_a=float(k_m),
        excitation=excitation,
        faults=faults,
        realism=realism,
    )


__all__ = ["RigSimulator", "parse_rig_faults", "rig_from_run_config"]
