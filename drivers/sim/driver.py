"""The simulated DAQ driver (``driver: {name: sim}``): a hilrt.plant/1 replayed exactly.

Every tick ``k`` (time ``t = k * period``, counted by the driver, never read from a
clock):

* ``read``: the excitation's base acceleration ``a[k]`` (x, y, z) and a zero wrench
  become the plant's exogenous input w[k]; ``reading.values`` gets the six leg and
  three payload accelerations ``y[k]`` exactly as :meth:`DiscretePlant.sample` defines
  them (one fused product straight into the buffer) and the base acceleration
  ``a[k]`` (+ sensor noise, quantization, injected faults); ``timestamp_ns =
  t0_ns + k * period_ns``; ``excitation_mps2 = a_z[k]`` (the commanded vertical
  base acceleration, without sensor noise).
* ``write``: leg forces ``k_M * current_a`` (0 when ``command.enable`` is False or
  the driver is not active) are held over the period: :attr:`DiscretePlant.force_n`,
  then :meth:`DiscretePlant.step` (the same as ``advance``).

So the driver is identical whether the loop paces it in real time or runs it
free. Excitation and noise are generated ``block_ticks`` at a time into two
preallocated blocks, double-buffered: while the ticks read one block, the next one is
filled a few numpy calls at a time in the slack after each tick
(:meth:`SimDriver.between_ticks`, which the loop calls after the tick's record is handed
off), and a ``read`` that reaches a block not yet finished (no ``between_ticks`` calls:
the batch path, a test) finishes it itself. Either way the samples are the same, bit for
bit. The per-tick path is a handful of numpy calls (or one C call) into preallocated
buffers. ``activate`` restarts the run: plant at rest, tick 0, the
seeded streams from the start - the same config and seed give the same samples.

Config keys (docs/sim-driver.md): ``plant`` (path, relative to the run config's
folder, :attr:`DriverContext.base_dir`; or a PlantFile), ``force_constant_n_per_a`` (the
simulated VCMs' k_M; default: the controller file's, from the context), ``excitation``,
``sensor_noise``, ``seed``, ``faults``, ``block_ticks``, ``t0_ns``, ``realism`` (sensor
errors, k_M spread, latency: :mod:`hilrt.drivers.sim.realism`).
"""

from __future__ import annotations

import hashlib
import math
from array import array
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from hilrt.drivers.sim import plant_kernel as pk
from hilrt.drivers.sim.live_excitation import LiveExcitation
from hilrt.drivers.sim.plant import DiscretePlant
from hilrt.drivers.sim.realism import Realism, parse_realism
from hilrt.drivers.sim.sensors import SensorModel, parse_sensor_noise
from hilrt.rt.core import kernel as kn
from hilrt.rt.core.sampled import N_EXOGENOUS
from hilrt.rt.driver.interface import (
    BASE_SLICE,
    FAULT_NONE,
    N_READING,
    Command,
    CompiledIO,
    DaqDriver,
    Reading,
)
from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import LEG_FORCE, PLANT_OUTPUTS, READING_CHANNELS
from hilrt.rt.formats.ssfile import PlantFile, dump_plant, file_sha256, load_plant
from hilrt.rt.signals.excitation import Excitation, parse_excitation
from hilrt.rt.validate import MAX_DURATION_S, Fields, finite_number, number

_copyto, _multiply = np.copyto, np.multiply
C_ROW, C_EDGE, C_TICK = int(kn.C.ROW), int(kn.C.EDGE), int(kn.C.TICK)
"""The compiled tick's driver counters (kernel_args.h), as plain ints: read per tick."""
DEFAULT_BLOCK_TICKS = 128
"""Ticks per block of excitation and noise. A block is filled over several ticks
(:meth:`SimDriver.between_ticks`, about seventeen steps for a sweep), so it bounds how soon a
live ``excitation.*`` change is heard (within two blocks: 51 ms at 5 kHz), not the tick."""
NOISE_STEP_ROWS = 32
"""Rows of sensor noise one ``between_ticks`` step draws (384 normals, a few us)."""
_FILLED = object()
FAULT_KINDS = ("nan", "stale", "interlock_open")
INTERLOCK = -1
"""The channel of an ``interlock_open`` schedule entry (the interlock input, no sensor)."""
_N_MEASURED = BASE_SLICE.start
"""Reading channels taken from the plant outputs (legs + payload), in plant output order."""
assert tuple(PLANT_OUTPUTS[:_N_MEASURED]) == tuple(READING_CHANNELS[:_N_MEASURED])


class _Fault:
    """One injected sensor fault: channel ``channel`` is ``kind`` over ticks [start, stop)."""

    __slots__ = ("channel", "kind", "start", "stop")

    def __init__(self, channel: int, kind: str, start: int, stop: int):
        self.channel, self.kind, self.start, self.stop = channel, kind, start, stop


class _Counter:
    """One of the sim driver's int64 counter words (``_counts``) as an attribute."""

    __slots__ = ("index",)

    def __init__(self, index: int) -> None:
        self.index = index

    def __get__(self, driver, owner=None):
        return self if driver is None else driver._counts[self.index]

    def __set__(self, driver, value: int) -> None:
        driver._counts[self.index] = value


class SimDriver(DaqDriver):
    """Simulated DAQ: replays a plant file under a shaker-like base excitation."""

    name: ClassVar[str] = "sim"
    paces_loop: ClassVar[bool] = False

    CONFIG_KEYS: ClassVar[tuple[str, ...]] = (
        "plant",
        "force_constant_n_per_a",
        "excitation",
        "sensor_noise",
        "seed",
        "faults",
        "block_ticks",
        "t0_ns",
        "realism",
    )

    def __init__(self, config: Mapping[str, Any]):
        super().__init__(config)
        self.excitation: Excitation | None = None
        self.plant: DiscretePlant | None = None
        self.plant_file: PlantFile | None = None
        self.plant_path: Path | None = None
        self.plant_sha256 = ""
        self._counts = array("q", [0, 0, 0])
        """[next row ``read`` uses (0 .. 2 block_ticks), the row where the block being read
        ends (block_ticks or 2 block_ticks), the next tick]: int64 words that the compiled
        tick (rt/core/kernel.c, :attr:`CompiledIO.counters`) advances as ``read`` does."""
        self.t0_ns = 0
        self.counters = {"sim_faults_injected": 0, "sim_blocks_finished_in_read": 0}
        """``sim_blocks_finished_in_read``: blocks whose fill ``read`` had to finish because
        ``between_ticks`` had not (always in batch runs; in real time, a sign of too little
        slack)."""
        self._force_n = np.zeros(len(LEG_FORCE))
        """Leg forces in N held over the current period."""
        self.realism: Realism | None = None

    def _parse(self) -> None:
        """Validate the driver section against the context (no file is read here)."""
        cfg, ctx, source = self.config, self.context, self.source
        self.period_s = ctx.period_s
        self._period_ns = ctx.period_ns
        """The context's period, ns, as a plain attribute: ``read`` must not pay for the
        base class's property chain every tick."""
        self.base_dir = ctx.base_dir
        plant = cfg.get("plant")
        if isinstance(plant, PlantFile):
            self.plant_path = None
        elif isinstance(plant, str | Path) and str(plant):
            self.plant_path = ctx.resolve(plant)
        else:
            raise InputError(source, "driver.plant", "missing path of a hilrt.plant/1 file")
        self._plant_arg = plant

        f = Fields(cfg, source, "driver")
        self.force_constant_n_per_a = f.positive(
            "force_constant_n_per_a", ctx.force_constant_n_per_a
        )
        self.force_constant_source = (
            "driver.force_constant_n_per_a"
            if "force_constant_n_per_a" in cfg
            else "controller file"
        )
        """Where k_M came from: this key, the plant file's provenance (the k_M it was built
        with, when it records one), else the controller file (the context)."""
        self.seed = f.number("seed", 0, lo=0, integer=True)
        exc_seed, noise_seed = np.random.SeedSequence(self.seed).spawn(2)
        self._exc_seed = exc_seed
        self.block_ticks = f.number(
            "block_ticks", DEFAULT_BLOCK_TICKS, lo=1, hi=1 << 20, integer=True
        )
        self._t0_cfg: int | None = f.number("t0_ns", None, integer=True)

        # validate the excitation before any file is read
        parse_excitation(
            cfg.get("excitation"),
            period_s=self.period_s,
            source=source,
            base_dir=self.base_dir,
            seed=exc_seed,
            load_files=False,
        )
        self.sensors: SensorModel = parse_sensor_noise(
            cfg.get("sensor_noise"), source=source, seed=noise_seed
        )
        self._faults = self._parse_faults(cfg.get("faults"))
        self.realism = parse_realism(  # third child of the seed: see realism.py
            cfg.get("realism"),
            source=source,
            field="driver.realism",
            seed=np.random.SeedSequence(self.seed).spawn(3)[2],
        )

    # ------------------------------------------------------------ config helpers

    def _parse_faults(self, faults: Any) -> list[_Fault]:
        src, out = self.source, []
        if faults is None:
            return out
        if not isinstance(faults, list):
            raise InputError(src, "driver.faults", "must be a list of {at_s, channel, kind, ...}")
        names = [s.name for s in READING_CHANNELS]
        for i, entry in enumerate(faults):
            fld = f"driver.faults[{i}]"
            if not isinstance(entry, Mapping):
                raise InputError(src, fld, "must be a mapping {at_s, channel, kind, duration_s}")
            for key in entry:
                if key not in ("at_s", "channel", "kind", "duration_s"):
                    raise InputError(src, f"{fld}.{key}", "unknown key")
            ch = entry.get("channel")
            kind = entry.get("kind")
            if kind == "interlock_open":
                if ch is not None:
                    raise InputError(src, f"{fld}.channel", "interlock_open takes no channel")
                j = INTERLOCK
            elif isinstance(ch, str) and ch in names:
                j = names.index(ch)
            elif isinstance(ch, int) and not isinstance(ch, bool) and 0 <= ch < N_READING:
                j = ch
            else:
                raise InputError(
                    src, f"{fld}.channel", f"must be 0..{N_READING - 1} or one of {names}: {ch!r}"
                )
            if kind not in FAULT_KINDS:
                raise InputError(
                    src, f"{fld}.kind", f"must be one of {', '.join(FAULT_KINDS)}, got {kind!r}"
                )
            times = []
            # an open interlock stays open to the end of the run unless a duration is given
            lasting = MAX_DURATION_S if kind == "interlock_open" else self.period_s
            for key, default in (("at_s", None), ("duration_s", lasting)):
                v = entry.get(key, default)
                s = finite_number(v, src, f"{fld}.{key}", "a number (s)")
                if key == "at_s" and s < 0:
                    raise InputError(src, f"{fld}.{key}", f"must be >= 0, got {v!r}")
                if key == "duration_s" and s <= 0:
                    raise InputError(src, f"{fld}.{key}", f"must be positive, got {v!r}")
                times.append(s)
            start = round(times[0] / self.period_s)
            stop = start + max(1, round(times[1] / self.period_s))
            out.append(_Fault(j, kind, start, stop))
        return out

    # ------------------------------------------------------------ lifecycle

    def on_configure(self) -> None:
        """Validate, load the plant, build the exact discretization, excitation and buffers."""
        self._parse()
        if isinstance(self._plant_arg, PlantFile):
            plant = self._plant_arg
            self.plant_sha256 = hashlib.sha256(dump_plant(plant).encode()).hexdigest()
        else:
            assert self.plant_path is not None
            if not self.plant_path.is_file():
                raise InputError(
                    self.source, "driver.plant", f"plant file not found: {self.plant_path}"
                )
            plant = load_plant(self.plant_path)
            self.plant_sha256 = file_sha256(self.plant_path)
        self.plant_file = plant
        if self.force_constant_source == "controller file":
            recorded = plant.provenance.get("force_constant_n_per_a")
            if recorded is not None:  # the k_M the plant file was built with
                self.force_constant_n_per_a = number(
                    recorded,
                    self.plant_path or self.source,
                    "provenance.force_constant_n_per_a",
                    lo=0.0,
                    lo_open=True,
                )
                self.force_constant_source = "plant file"
        rig_plant = plant if self.realism is None else self.realism.plant_file(plant)
        self.plant = DiscretePlant(rig_plant, self.period_s)  # + anti-alias filter if set
        self.excitation = parse_excitation(
            self.config.get("excitation"),
            period_s=self.period_s,
            source=self.source,
            base_dir=self.base_dir,
            seed=self._exc_seed,
        )
        self.live_excitation = LiveExcitation(
            self.period_s, np.random.SeedSequence([self.seed, 13])
        )
        b = self.block_ticks  # two blocks: rows [0, b) and [b, 2b), read in turn
        self._block = np.zeros((2 * b, N_EXOGENOUS))  # [base xyz, wrench = 0] per tick
        self._rows = list(self._block)  # row views: indexing a list allocates nothing
        self._z: list[float] = [0.0] * (2 * b)
        self._noise = np.zeros((2 * b, N_READING))
        self._noise_rows = list(self._noise)
        self._i, self._edge = 0, b
        self._pending = None
        """The generator filling the other block (:meth:`_fill_steps`), or None: filled."""
        self._fill_tick = 0
        """The driver tick the next block to fill starts at."""
        # reading = M @ [x; w; u_held]: plant rows for legs + payload, then w's base accel,
        # pre-divided by the ADC step when quantizing (read then only rounds and rescales)
        P = self.plant
        M = np.zeros((N_READING, P.stacked.shape[0]))
        M[:_N_MEASURED] = P.output_matrix[:_N_MEASURED]
        for j in range(BASE_SLICE.stop - BASE_SLICE.start):
            M[BASE_SLICE.start + j, P.n_states + j] = 1.0
        if self.sensors.quantized:
            M *= 1.0 / self.sensors.quantization_step_mps2
        self._M = M
        if self.realism is not None:
            q = self.sensors.quantization_step_mps2
            self.realism.configure(
                self.plant, self.period_s, 1.0 / q if self.sensors.quantized else 1.0
            )
        self._stacked = P.stacked
        self._w = P.exogenous
        self._force_n = P.force_n
        self._hot = (P.exogenous, self._rows, M.dot, P.stacked, self._post())
        """What ``read`` touches every tick, fetched with one attribute lookup."""
        step = P.stepper()
        self._advance = (
            step if self.realism is None else (lambda act=self.realism.actuate: act(self._force_n))
        )
        """Hold the forces in :attr:`DiscretePlant.force_n` over the period (realism:
        k_M spread, latency) and step the plant."""
        self._y = np.zeros(N_READING)  # used when a reading buffer is not contiguous
        self._direct = True
        self._prev = np.zeros(N_READING)
        self._frozen = np.zeros(N_READING)
        self._stale: list[int] = []
        self._nan: list[int] = []
        self._bound: np.ndarray | None = None
        self._next_edge = 0
        self._kernel = None
        """The compiled read/write's arguments (:meth:`compiled_io`), or None."""
        self._kread = None
        """``(read, context address)`` of the compiled read (drivers/sim/plant_kernel.c),
        bound to the reading buffer (:meth:`_bind`), or None: the numpy calls."""
        self._kwrite = None
        """``(write, address, current_a)``: the compiled write bound to a command's current
        buffer, or None."""
        self._reset_run()

    tick = _Counter(C_TICK)
    """Index of the next tick ``read`` will produce."""
    _i = _Counter(C_ROW)
    """The next row ``read`` uses (0 .. 2 block_ticks)."""
    _edge = _Counter(C_EDGE)
    """The row where the block being read ends (block_ticks or 2 block_ticks)."""

    def _kernel_args(self):
        """The compiled read/write (drivers/sim/plant_kernel.c) and their context's arrays
        with the plant's buffers (the same products as ``read``/``write``, bit for bit), or
        None: realism, a subclass's own read or write, or the compiled tick not available
        (HILRT_KERNEL=0, no compiler)."""
        cls = type(self)
        own_io = cls.read is SimDriver.read and cls.write is SimDriver.write
        k = pk.load() if self.realism is None and own_io else None
        P = self.plant
        if k is None or P is None:
            return None
        p = np.zeros(len(pk.P), dtype=np.uintp)
        w, f = np.zeros(len(pk.W), dtype=np.int64), np.zeros(len(pk.F))
        p[pk.P.DGEMV], p[pk.P.WORDS], p[pk.P.DOUBLES] = k.dgemv, w.ctypes.data, f.ctypes.data
        p[pk.P.STACKED], p[pk.P.READM] = P.stacked.ctypes.data, self._M.ctypes.data
        p[pk.P.STEPM], p[pk.P.XNEXT] = P.step_matrix.ctypes.data, P.next_state.ctypes.data
        p[pk.P.EXO], p[pk.P.NOISE] = self._block.ctypes.data, self._noise.ctypes.data
        w[pk.W.NS], w[pk.W.NP], w[pk.W.NE] = len(P.stacked), P.n_states, N_EXOGENOUS
        w[pk.W.QUANT], w[pk.W.NOISY] = int(self.sensors.quantized), int(self.sensors.noisy)
        f[pk.F.Q] = self.sensors.quantization_step_mps2 if self.sensors.quantized else 0.0
        f[pk.F.KM] = self.force_constant_n_per_a
        return k, p, w, f, np.zeros(1)  # the last: the own read's excitation (unused)

    def _reset_run(self) -> None:
        assert self.plant is not None and self.excitation is not None
        self.plant.reset()
        self.excitation.reset()
        self.live_excitation.reset()
        self.sensors.reset()
        if self.realism is not None:
            self.realism.reset()
        self._force_n[:] = 0.0
        self.tick = 0
        b = self.block_ticks
        self._pending, self._fill_tick = None, 0
        for lo in (0, b):  # both blocks filled before the first tick (not in real time)
            for _ in self._fill_steps(lo):
                pass
        self._i, self._edge = 0, b
        self._stale, self._nan = [], []
        self._prev[:] = 0.0
        self._next_edge = min((f.start for f in self._faults), default=-1)
        self._has_faults = bool(self._faults)

    def on_activate(self) -> None:
        """Start the run at tick 0 (plant at rest); t0 is the tick clock now unless ``t0_ns``."""
        self._reset_run()
        self.t0_ns = self.context.clock_ns() if self._t0_cfg is None else self._t0_cfg

    def on_deactivate(self) -> None:
        """Leg forces 0 from now on."""
        self._force_n[:] = 0.0

    def set_live_parameter(self, name: str, value: float) -> float:
        """The online ``excitation.*`` parameters (drivers/sim/live_excitation.py), from
        the next block filled on: within two blocks of ``block_ticks`` ticks."""
        try:
            return self.live_excitation.set(name, value)
        except KeyError:
            raise NotImplementedError(name) from None

    def attachments(self) -> dict[str, Path]:
        return {} if self.plant_path is None else {"plant.yaml": self.plant_path.resolve()}

    def describe(self) -> dict[str, Any]:
        exc = self.excitation
        return {
            "driver": self.name,
            "plant_name": self.plant_file.name if self.plant_file else "",
            "plant_file": str(self.plant_path) if self.plant_path else "",
            "plant_sha256": self.plant_sha256,
            "excitation": exc.describe() if exc else "",
            "excitation_type": exc.kind if exc else "",
            "sensor_noise": self.sensors.describe(),
            "seed": self.seed,
            "force_constant_n_per_a": self.force_constant_n_per_a,
            "force_constant_source": self.force_constant_source,
            "block_ticks": self.block_ticks,
            "faults": len(self._faults),
            **(self.realism.describe() if self.realism is not None else {}),
        }

    # ------------------------------------------------------------ real-time path

    def _fill_steps(self, lo: int):
        """Fill the block at rows ``[lo, lo + block_ticks)`` with the next
        ``block_ticks`` ticks of excitation, the live overlay and sensor noise; a
        generator yielding between its numpy calls (a few per step)."""
        assert self.excitation is not None
        hi = lo + self.block_ticks
        block, noise, sensors = self._block[lo:hi], self._noise[lo:hi], self.sensors
        start, self._fill_tick = self._fill_tick, self._fill_tick + self.block_ticks
        yield
        yield from self.excitation.fill_steps(start, block[:, :3])
        yield
        for a in range(0, self.block_ticks, NOISE_STEP_ROWS):
            sensors.fill(noise[a : a + NOISE_STEP_ROWS])  # one seeded stream, row by row
            yield
        if sensors.quantized and sensors.noisy:
            noise *= 1.0 / sensors.quantization_step_mps2
            yield
        self.live_excitation.add(block[:, 2])  # last: a live change is heard soonest
        yield
        self._z[lo:hi] = block[:, 2].tolist()

    def between_ticks(self) -> None:
        """One step of the next block's fill (a few numpy calls); once it is filled and
        the block being read is used up, the switch to it (so the next ``read``, or the
        fused tick, finds its row ready). The loop calls it after each tick's record is
        handed off."""
        g = self._pending
        if g is not None:
            if next(g, _FILLED) is _FILLED:
                self._pending = None
        elif self._counts[C_ROW] == self._counts[C_EDGE]:
            self._counts[C_ROW] = self._next_block()

    def _next_block(self) -> int:
        """Switch to the other block (finishing its fill first when ``between_ticks``
        has not) and start filling the one just read; returns its first row."""
        if self._pending is not None:
            for _ in self._pending:
                pass
            self._pending = None
            self.counters["sim_blocks_finished_in_read"] += 1
        b = self.block_ticks
        done = self._edge - b  # the block just read
        self._edge = b if done else 2 * b
        self._pending = self._fill_steps(done)
        return self._edge - b

    def _bind(self, reading: Reading) -> None:
        """Cache views of a new reading buffer (only when the buffer changes)."""
        self._bound = reading.values
        self._direct = bool(reading.values.flags.c_contiguous)
        self._kread = None
        valid = reading.valid
        if self._kernel is not None and self._direct and valid.flags.c_contiguous:
            k, p, exc = self._kernel[0], self._kernel[1], self._kernel[4]
            p[pk.P.OUT], p[pk.P.VALID] = reading.values.ctypes.data, valid.ctypes.data
            p[pk.P.EXC] = exc.ctypes.data
            self._kread = (k.read, int(p.ctypes.data))
            self._kread_keep = (reading.values, valid)  # the buffers the pointers name

    def _update_faults(self, reading: Reading, k: int) -> None:
        """At a fault edge: recompute the active faults and the valid flags."""
        stale, nan = [], []
        closed = True
        for f in self._faults:
            if f.start <= k < f.stop:
                if f.kind == "interlock_open":
                    closed = False
                else:
                    (stale if f.kind == "stale" else nan).append(f.channel)
                if f.start == k:
                    self.counters["sim_faults_injected"] += 1
                    if f.kind == "stale":
                        self._frozen[f.channel] = self._prev[f.channel]
        self._stale, self._nan = stale, nan
        reading.interlock_closed = closed
        edges = [e for f in self._faults for e in (f.start, f.stop) if e > k]
        self._next_edge = min(edges, default=-1)

    def _apply_faults(self, reading: Reading, k: int) -> None:
        if k == self._next_edge:
            self._update_faults(reading, k)
        v = reading.values
        for j in self._stale:
            v[j] = self._frozen[j]
            reading.valid[j] = False
        for j in self._nan:
            v[j] = math.nan
        np.copyto(self._prev, v)

    def _post(self):
        """The sensor path after the plant product (realism's sensor errors, noise,
        quantization; in that order), as ``post(values, i)``, or None when the config has
        none of them (the common bench case: the reading is the product alone)."""
        sense = self.realism.sense if self.realism is not None and self.realism.senses else None
        sensors = self.sensors
        noisy, quantized = sensors.noisy, sensors.quantized
        if sense is None and not noisy and not quantized:
            return None
        rows, add, rint, mul = self._noise_rows, np.add, np.rint, np.multiply
        q = sensors.quantization_step_mps2

        def post(v: np.ndarray, i: int) -> None:
            if sense is not None:
                sense(v)
            if noisy:
                add(v, rows[i], out=v)
            if quantized:  # v is in ADC steps here (M and noise pre-divided)
                rint(v, out=v)
                mul(v, q, out=v)

        return post

    def compiled_io(self, reading: Reading) -> CompiledIO | None:
        """The plant's read and write in C (drivers/sim/plant_kernel.c, bit for bit the numpy
        calls) for the compiled tick, valid for this activation; from the next tick on
        ``read`` and ``write`` are one C call each too. None: realism, a subclass's own read
        or write, or the compiled modules not available."""
        self._kernel = self._kernel_args()
        self._bound, self._kread, self._kwrite = None, None, None  # rebound on the next tick
        if self._kernel is None:
            return None
        k, p = self._kernel[0], self._kernel[1]
        return CompiledIO(
            read=k.io_read,
            write=k.io_write,
            context=int(p.ctypes.data),
            counters=np.frombuffer(self._counts, dtype=np.int64),
            t0_ns=self.t0_ns,
            period_ns=self._period_ns,
            window=lambda: self._batch_window(reading),
            advance=lambda done: self._batch_advance(done, reading),
            faults_scheduled=self._has_faults,
        )

    def _batch_window(self, reading: Reading) -> tuple[int, int, int]:
        """``(block index, driver tick, ticks)`` the kernel may run from the next tick on
        (0 ticks while a fault is active, at a fault edge, or the interlock is open).
        Refills the block first when ``read`` would."""
        k = self.tick
        if self._stale or self._nan or not reading.interlock_closed:
            return 0, k, 0
        if self._has_faults and k == self._next_edge:
            return 0, k, 0  # a fault edge: read's own fault bookkeeping runs it
        if self._i == self._edge:
            self._i = self._next_block()
        i = self._i
        n = self._edge - i
        if self._has_faults and self._next_edge >= 0:
            n = min(n, self._next_edge - k)
        return i, k, n

    def _batch_advance(self, done: int, reading: Reading) -> None:
        """The kernel ran ``done`` ticks: the counters ``read`` keeps, and the stale-fault
        memory (the last reading)."""
        self._i += done
        self.tick += done
        if self._has_faults:
            np.copyto(self._prev, reading.values)

    def read(self, reading: Reading, tick: int, t_ns: int) -> None:
        """The driver's next tick's sample into ``reading`` (see module docstring; the sim
        counts its own ticks, so a free run and a paced run are identical). Real-time path:
        two numpy calls (exogenous row in, one product out) plus the configured sensor path."""
        counts = self._counts
        i = counts[C_ROW]
        if i == counts[C_EDGE]:
            i = self._next_block()
        v = reading.values
        if v is not self._bound:
            self._bind(reading)
        kread = self._kread
        if kread is not None:  # row in, product, noise, quantization, valid: one C call
            kread[0](kread[1], i)
        else:
            w, rows, m_dot, stacked, post = self._hot
            _copyto(w, rows[i])
            if self._direct:
                m_dot(stacked, out=v)
            else:
                m_dot(stacked, out=self._y)
                _copyto(v, self._y)
            if post is not None:
                post(v, i)
            reading.valid.fill(True)
        k = counts[C_TICK]
        if self._has_faults:
            self._apply_faults(reading, k)
        reading.timestamp_ns = self.t0_ns + k * self._period_ns
        reading.excitation_mps2 = self._z[i]
        reading.fault = FAULT_NONE
        counts[C_ROW] = i + 1
        counts[C_TICK] = k + 1

    def _bind_write(self, current_a: np.ndarray) -> None:
        """Point the compiled write at this command's current buffer (from the next tick)."""
        k, p = self._kernel[0], self._kernel[1]
        p[pk.P.CURRENT] = current_a.ctypes.data
        self._kwrite = (k.write, int(p.ctypes.data), current_a)

    def write(self, command: Command, tick: int, t_ns: int) -> None:
        """Hold ``k_M * current_a`` (0 unless enabled) over the period. Real-time path."""
        kw = self._kwrite
        if kw is not None and command.current_a is kw[2]:  # held force + plant step, in C
            kw[0](kw[1], command.enable)
            return
        if self._kernel is not None and command.current_a.flags.c_contiguous:
            self._bind_write(command.current_a)  # the first tick (or a new command)
        if command.enable:
            _multiply(command.current_a, self.force_constant_n_per_a, out=self._force_n)
        else:
            self._force_n.fill(0.0)
        self._advance()
