"""The DAQ driver interface every hardware or simulated driver implements.

Lifecycle, as in ros2_control's hardware interfaces; the base class holds the state
and refuses calls out of order (:class:`LifecycleError`)::

    driver = DriverClass(config)      # UNCONFIGURED: keys checked against CONFIG_KEYS
    driver.configure(context)         # INACTIVE: validated, resources open, outputs off
    driver.activate()                 # ACTIVE: outputs enabled, commanding 0 A
    loop: driver.read(reading, k, t_ns); ...; driver.write(command, k, t_ns)
    driver.deactivate()               # INACTIVE: 0 A, outputs disabled; never raises
    driver.close()                    # FINALIZED: resources released; never raises

or ``with DriverClass(config) as driver: ...`` (``close`` on exit, after ``deactivate``
when still active). A driver implements the hooks ``on_configure``, ``on_activate``,
``on_deactivate`` (optional ``on_close``) and the two real-time calls ``read`` and
``write``. ``read`` is allowed once configured (a self-test may sample with the outputs
off); ``write`` only while active. The check costs nothing per tick: until the state
allows them, ``read``/``write`` are shadowed on the instance by functions that raise.

Everything a driver needs beyond its own ``driver:`` section arrives in a typed
:class:`DriverContext` (period, the run config's folder, the controller file's amplifier
facts, the tick clock) — nothing is pushed into the user's config mapping.

``configure`` raises :class:`~hilrt.rt.errors.InputError` for bad configuration (one line
naming file and field) and never touches an output. ``read`` and ``write`` are on the
real-time path: they fill preallocated buffers, never allocate arrays, never log, never
raise for sensor or bus faults — they mark channels invalid or set ``reading.fault`` and
count the event instead.

Optional capabilities are declared here with their defaults, as hooks a driver may
override: :attr:`DaqDriver.between_ticks` (default None: not called),
:meth:`DaqDriver.set_live_parameter` (default: no online parameter) and
:meth:`DaqDriver.compiled_io` (default None: the loop calls ``read`` and ``write``).
"""

from __future__ import annotations

import contextlib
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import (
    BASE_SLICE,
    LEG_SLICE,
    N_LEGS,
    N_READING,
    PAYLOAD_SLICE,
)
from hilrt.rt.formats.logschema import (  # the fault codes a driver sets in Reading.fault
    DRIVER_FAULT_NAMES as FAULT_NAMES,
)
from hilrt.rt.formats.logschema import (
    FAULT_BUS_ERROR,
    FAULT_BUS_OFF,
    FAULT_HARDWARE,
    FAULT_NONE,
)
from hilrt.rt.formats.ssfile import DEFAULT_CURRENT_LIMIT_A


class Reading:
    """One tick's sensor sample, preallocated and filled in place by ``read``.

    ``values`` holds, in this order (all m/s^2): the six leg accelerations along
    the leg axes (feedback), the three payload accelerations at the centre of
    mass (evaluation), the three base accelerations (excitation reference).
    ``leg_accel_mps2`` etc. are views into it. ``valid[j]`` is False when channel
    j was not fresh or not decodable this tick. ``timestamp_ns`` is the
    CLOCK_MONOTONIC time of the sample. ``excitation_mps2`` is the commanded
    shaker acceleration (vertical) where the driver knows it, else NaN.
    """

    __slots__ = (
        "base_accel_mps2",
        "excitation_mps2",
        "fault",
        "interlock_closed",
        "leg_accel_mps2",
        "payload_accel_mps2",
        "timestamp_ns",
        "valid",
        "values",
    )

    def __init__(self, values: np.ndarray | None = None) -> None:
        """``values``: optional float64 buffer of N_READING to fill (e.g. a view into a
        log record), so a reading costs no copy."""
        self.values = np.zeros(N_READING) if values is None else values
        if self.values.shape != (N_READING,) or self.values.dtype != np.float64:
            raise ValueError(f"Reading buffer must be float64[{N_READING}]")
        self.valid = np.ones(N_READING, dtype=bool)
        self.leg_accel_mps2 = self.values[LEG_SLICE]
        self.payload_accel_mps2 = self.values[PAYLOAD_SLICE]
        self.base_accel_mps2 = self.values[BASE_SLICE]
        self.timestamp_ns = 0
        self.excitation_mps2 = float("nan")
        self.fault = FAULT_NONE
        self.interlock_closed = True
        """The interlock (emergency stop, door) input: False while open. Drivers without
        one leave it True; the supervisor faults within the tick it opens."""


class Command:
    """One tick's amplifier command: six leg currents in A, and the enable flag."""

    __slots__ = ("current_a", "enable")

    def __init__(self) -> None:
        self.current_a = np.zeros(N_LEGS)
        self.enable = False

    def zero(self) -> None:
        """0 A on every leg, amplifiers disabled."""
        self.current_a[:] = 0.0
        self.enable = False


__all__ = [
    "BASE_SLICE",
    "FAULT_BUS_ERROR",
    "FAULT_BUS_OFF",
    "FAULT_HARDWARE",
    "FAULT_NAMES",
    "FAULT_NONE",
    "LEG_SLICE",
    "N_READING",
    "PAYLOAD_SLICE",
    "Command",
    "CompiledIO",
    "DaqDriver",
    "DriverContext",
    "DriverState",
    "LifecycleError",
    "Reading",
    "SelfTestRow",
]


class LifecycleError(RuntimeError):
    """A driver call out of lifecycle order (a bug in the caller, never bad user input)."""


class DriverState(Enum):
    """ros2_control's lifecycle states, as the base class tracks them."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FINALIZED = "finalized"


@dataclass(frozen=True)
class DriverContext:
    """What the loop hands a driver in :meth:`DaqDriver.configure`.

    ``period_ns`` is the loop period; ``source`` names the run config for error messages;
    ``base_dir`` is its folder (relative paths in the driver section resolve against it;
    None: the current directory); ``current_limit_a`` (per-leg clip, A) and
    ``force_constant_n_per_a`` (VCM k_M, N/A) come from the controller file — with no
    controller every command is 0 A and k_M is 1; ``clock_ns`` is the loop's tick clock
    (CLOCK_MONOTONIC, ns). ``free_run`` is True in a free run (``--free-run``: simulated
    time, no deadline): a driver whose answers come from a peer (a rig on a bus) may then
    wait for each answer, bounded by its own timeout, instead of the real-time deadline.
    Default False: real time.
    """

    period_ns: int
    source: str | None = None
    base_dir: Path | None = None
    current_limit_a: float = DEFAULT_CURRENT_LIMIT_A
    force_constant_n_per_a: float = 1.0
    clock_ns: Callable[[], int] = time.monotonic_ns
    free_run: bool = False

    def resolve(self, path: str | Path) -> Path:
        """``path`` as given when absolute, else relative to :attr:`base_dir`."""
        p = Path(path)
        return p if p.is_absolute() or self.base_dir is None else self.base_dir / p

    @property
    def period_s(self) -> float:
        return self.period_ns * 1e-9


@dataclass(frozen=True)
class CompiledIO:
    """A driver's read and write as C functions, for the compiled tick to call
    (:meth:`DaqDriver.compiled_io`; rt/core/kernel_args.h declares their types).

    ``read(context, row, values, valid, excitation)`` (``hilrt_io_read``) fills the 12
    reading values, their valid flags (1: valid) and the excitation for the driver's block
    row ``row``, and may be repeated for the same row; ``write(context, current_a)``
    (``hilrt_io_write``) holds the six currents (A; NULL: 0 A) over the period and steps.
    The driver precomputes its inputs a block of rows at a time; :attr:`counters` are its
    own int64 words (kernel_args.h's counters) that the compiled tick advances exactly as the
    driver's ``read`` does, so ``read`` / ``write`` and the compiled tick can alternate tick
    by tick. Everything the addresses name stays alive while the driver is active.
    """

    read: int
    """Address of the ``hilrt_io_read`` function."""
    write: int
    """Address of the ``hilrt_io_write`` function."""
    context: int
    """The ``context`` pointer both are called with."""
    counters: np.ndarray
    """int64[3]: the next row ``read`` uses, the row where the block being read ends (the
    compiled tick hands that tick back: ``read`` refills), the driver's next tick."""
    t0_ns: int
    """The driver's tick 0 time; tick j's sample time is ``t0_ns + j * period_ns``."""
    period_ns: int
    window: Callable[[], tuple[int, int, int]]
    """``window()``: (next row, driver tick, ticks the compiled tick may run from the next
    tick on without the driver's Python: to the block's end or the next fault edge; 0 while
    it may not). Refills the block first when ``read`` would."""
    advance: Callable[[int], None]
    """``advance(n)``: the compiled tick ran the driver's next ``n`` ticks from
    ``window()``'s row on (the counters and whatever else ``read`` keeps)."""
    faults_scheduled: bool = False
    """Readings change at scheduled ticks the compiled read does not know of (injected
    faults): no tick-by-tick fused call, only ``window()``'s stretches."""


SelfTestRow = tuple[str, str, str, str]
"""(check name, status ``ok``/``warn``/``fix``/``info``, what was found, how to fix it)."""


def _refuse(what: str, state_of: Callable[[], DriverState], allowed: str) -> Callable[..., None]:
    def refused(*_args: Any) -> None:
        raise LifecycleError(f"{what} while {state_of().value}; allowed only {allowed}")

    return refused


def between_ticks_by(period_ns: int) -> int:
    """The time into a tick (ns, wake-up latency + body) before which the loop runs the
    driver's ``between_ticks`` step: a quarter of the period. A step right after the body
    runs on cold caches, at several times its warm cost (the sim driver's largest: 40-80 us
    on a shared VM against 9 us warm), so it must fit in the rest of the period even at
    10 kHz; a skipped step only delays the background work."""
    return period_ns // 4


class DaqDriver(ABC):
    """Base class of DAQ drivers; found by name through :mod:`hilrt.rt.driver.registry`.

    ``config`` is the driver's mapping from the run config (the ``driver:`` section; its
    ``name`` key is the registry's). Subclasses declare :attr:`CONFIG_KEYS`; any other key
    is refused in :meth:`configure` naming ``driver.KEY``.
    """

    name: ClassVar[str] = ""
    CONFIG_KEYS: ClassVar[tuple[str, ...]] = ()
    """Keys of the ``driver:`` section this driver reads (``name`` is always allowed)."""
    paces_loop: ClassVar[bool] = False
    """True for hardware-timed drivers whose ``read`` blocks until the next sample:
    the loop then does not sleep itself."""

    def __init__(self, config: Mapping[str, Any]):
        self.config = {k: v for k, v in dict(config).items() if k != "name"}
        self.counters: dict[str, int] = {}
        """Monotonic event counters (drops, faults, ...) read by the loop's statistics."""
        self._state = DriverState.UNCONFIGURED
        self._context: DriverContext | None = None
        self._shadow(read=True, write=True)

    # ------------------------------------------------------------------ lifecycle
    @property
    def state(self) -> DriverState:
        return self._state

    @property
    def context(self) -> DriverContext:
        if self._context is None:
            raise LifecycleError("the driver has no context before configure()")
        return self._context

    @property
    def period_ns(self) -> int:
        return self.context.period_ns

    @property
    def source(self) -> str | None:
        return self.context.source

    @property
    def current_limit_a(self) -> float:
        """The per-leg current clip this driver enforces, A (the controller file's)."""
        return self.context.current_limit_a

    def _shadow(self, *, read: bool, write: bool) -> None:
        """Shadow (or unshadow) ``read``/``write`` on the instance with refusing functions."""
        for attr, on, allowed in (
            ("read", read, "after configure()"),
            ("write", write, "while active"),
        ):
            if on:
                setattr(self, attr, _refuse(f"{attr}()", lambda: self._state, allowed))
            else:
                self.__dict__.pop(attr, None)

    def _expect(self, call: str, *states: DriverState) -> None:
        if self._state not in states:
            names = " or ".join(s.value for s in states)
            raise LifecycleError(f"{call} while {self._state.value}; allowed only when {names}")

    def configure(self, context: DriverContext) -> None:
        """Check the keys, then :meth:`on_configure`; outputs stay off. InputError on bad
        config (the driver stays unconfigured)."""
        self._expect("configure()", DriverState.UNCONFIGURED)
        if context.period_ns <= 0:
            raise InputError(context.source, "period", f"must be positive, got {context.period_ns}")
        unknown = [k for k in self.config if k not in self.CONFIG_KEYS]
        if unknown:
            allowed = ", ".join(self.CONFIG_KEYS) or "none"
            raise InputError(
                context.source, f"driver.{unknown[0]}", f"unknown key (allowed: {allowed})"
            )
        self._context = context
        try:
            self.on_configure()
        except BaseException:
            self._context = None
            with contextlib.suppress(Exception):
                self.on_close()
            raise
        self._state = DriverState.INACTIVE
        self._shadow(read=False, write=True)

    def activate(self) -> None:
        """Enable outputs at 0 A."""
        self._expect("activate()", DriverState.INACTIVE)
        self.on_activate()
        self._state = DriverState.ACTIVE
        self._shadow(read=False, write=False)

    def deactivate(self) -> None:
        """Command 0 A and disable outputs. Never raises; a no-op unless active."""
        if self._state is not DriverState.ACTIVE:
            return
        self._state = DriverState.INACTIVE
        self._shadow(read=False, write=True)
        try:
            self.on_deactivate()
        except Exception:
            self.counters["deactivate_errors"] = self.counters.get("deactivate_errors", 0) + 1

    def close(self) -> None:
        """Deactivate if active, then release resources. Never raises; idempotent."""
        if self._state is DriverState.FINALIZED:
            return
        self.deactivate()
        was_configured = self._state is DriverState.INACTIVE
        self._state = DriverState.FINALIZED
        self._shadow(read=True, write=True)
        if was_configured:
            try:
                self.on_close()
            except Exception:
                self.counters["close_errors"] = self.counters.get("close_errors", 0) + 1

    def __enter__(self) -> DaqDriver:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ hooks
    @abstractmethod
    def on_configure(self) -> None:
        """Validate :attr:`config` against :attr:`context`, open and check resources;
        outputs stay disabled. InputError on bad config."""

    @abstractmethod
    def on_activate(self) -> None:
        """Enable outputs at 0 A."""

    @abstractmethod
    def on_deactivate(self) -> None:
        """Command 0 A and disable outputs."""

    def on_close(self) -> None:  # noqa: B027 - optional: a driver with no resources has none
        """Release resources (also called when ``on_configure`` failed part way)."""

    @abstractmethod
    def read(self, reading: Reading, tick: int, t_ns: int) -> None:
        """Fill ``reading`` for tick ``tick``, whose body started at ``t_ns`` (the tick
        clock, CLOCK_MONOTONIC ns). Real-time path."""

    @abstractmethod
    def write(self, command: Command, tick: int, t_ns: int) -> None:
        """Send ``command`` for tick ``tick`` (started at ``t_ns``). Real-time path; only
        while active."""

    between_ticks: ClassVar[Callable[[DaqDriver], None] | None] = None
    """Optional ``between_ticks(self)``: a short, bounded step of the driver's own
    background work (the sim driver's next excitation block), called by the loop after a
    tick's command is written and its record handed off, outside the body's timing and
    before the next wake-up, in every tick that has used less than
    :func:`between_ticks_by` (wake-up latency + body): a late tick skips it. Never for
    I/O the tick depends on: a driver must stay correct when it is not called (the batch
    path, a free run, a test calling read and write alone). None (the default): not
    called at all."""

    def compiled_io(self, reading: Reading) -> CompiledIO | None:
        """Optional: this driver's read and write as C functions (:class:`CompiledIO`), for
        the compiled tick (rt/core/kernel.c) to call in place of :meth:`read` and
        :meth:`write` on quiet ticks, bit for bit the same. The loop asks once per run, after
        :meth:`activate` and only when its own tick is compiled, with the reading it reads
        into; a driver may then also run its own ``read`` / ``write`` through the C
        functions. Return None when this run's config is not served by them. Default: None
        (the loop calls ``read`` and ``write``, the Python tick or the compiled per-tick
        step around them)."""
        return None

    def set_live_parameter(self, name: str, value: float) -> float:
        """Change one online parameter between two ticks (the loop's thread; the live view's
        ``excitation.*`` names, hilrt.rt.live.params); returns the value applied. Raise
        ``ValueError`` for a value the driver cannot take, ``NotImplementedError`` (the
        default) when it has no such parameter."""
        raise NotImplementedError(name)

    # ------------------------------------------------------------------ facts
    def describe(self) -> dict[str, Any]:
        """Facts about the driver for the log's metadata (strings and numbers)."""
        return {"driver": self.name}

    def attachments(self) -> dict[str, Path]:
        """Files the driver reads that belong in the log (attachment name -> path);
        the sim driver's plant file. Default: none."""
        return {}

    @classmethod
    def self_test(cls, config: Mapping[str, Any], context: DriverContext) -> Iterable[SelfTestRow]:
        """Rows for ``hilrt doctor --driver NAME``. Default: the driver configures with
        this config (InputError propagates, so the doctor reports it) and is released."""
        with cls(config) as driver:
            driver.configure(context)
            yield (f"driver {cls.name or cls.__name__}", "ok", "configures", "")
