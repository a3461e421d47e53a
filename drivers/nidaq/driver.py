"""NI-DAQmx driver: hardware-timed single-point AI (10 accelerometers) and AO (6 amplifiers).

The ``nidaqmx`` package (and through it the NI-DAQmx C library) is imported in
:meth:`NidaqDriver.configure` only, so hilrt runs without it unless this driver
is configured. Config: :mod:`hilrt.drivers.nidaq.config`; docs/nidaq-driver.md.

Timing: the AI task runs a hardware sample clock at the loop rate in
``HW_TIMED_SINGLE_POINT`` mode, so :meth:`read` blocks until the next sample
clock edge and returns that sample: the driver paces the loop
(``paces_loop = True``). A sample clock the program missed is reported by
NI-DAQmx (error/warning -209802/209802, -209803, -201027) from the read, or by
``wait_for_next_sample_clock``'s ``is_late`` where the installed nidaqmx exposes
it; either is counted (``late_samples``) and flagged ``FAULT_HARDWARE``.

Not tested on hardware (see docs/nidaq-driver.md).
"""

from __future__ import annotations

import contextlib
import math
import time
import warnings
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar

import numpy as np

from hilrt.drivers.nidaq.config import CONFIG_KEYS, NidaqConfig, parse_config
from hilrt.drivers.nidaq.interlock import InterlockInput
from hilrt.drivers.nidaq.scaling import AiScaling, AoScaling, fit_gain_offset
from hilrt.rt.driver.interface import (
    FAULT_HARDWARE,
    FAULT_NONE,
    Command,
    DaqDriver,
    DriverContext,
    Reading,
    SelfTestRow,
)
from hilrt.rt.errors import InputError

LATE_CODES = frozenset({-209802, 209802, -209803, -201027})
"""NI-DAQmx status codes meaning the program missed a hardware-timed sample clock
(nidaqmx.error_codes: WAIT_FOR_NEXT_SAMP_CLK_DETECTED_MISSED_SAMP_CLK -209802 and its
warning 209802, WAIT_FOR_NEXT_SAMP_CLK_DETECTED_3_OR_MORE_SAMP_CLKS -209803,
WAIT_FOR_NEXT_SAMPLE_CLOCK_OR_READ_DETECTED_3_OR_MORE_MISSED_SAMP_CLKS -201027)."""

COUNTER_NAMES = ("late_samples", "daq_errors", "write_errors", "ai_rail", "ticks")


def import_nidaqmx(source: str | None):
    """The nidaqmx module, or InputError saying how to get it."""
    try:
        import nidaqmx
        import nidaqmx.constants
        import nidaqmx.errors
        import nidaqmx.stream_readers
        import nidaqmx.stream_writers
    except ImportError as exc:
        raise InputError(
            source,
            "driver.name",
            f"the nidaq driver needs the nidaqmx package and NI-DAQmx ({exc}); "
            "install with: pip install 'hilrt[nidaq]'",
        ) from None
    return nidaqmx


def _error_code(exc: BaseException) -> int | None:
    code = getattr(exc, "error_code", None)
    return int(code) if isinstance(code, int) else None


class NidaqDriver(DaqDriver):
    """NI-DAQmx hardware-timed single-point driver (see module docstring)."""

    name: ClassVar[str] = "nidaq"
    paces_loop: ClassVar[bool] = True

    CONFIG_KEYS: ClassVar[tuple[str, ...]] = CONFIG_KEYS

    def __init__(self, config: Mapping[str, Any]):
        super().__init__(config)
        self.counters = dict.fromkeys(COUNTER_NAMES, 0)
        self._ai_task = None
        self._ao_task = None
        self._di_task = None
        self.interlock: InterlockInput | None = None
        """The interlock DI line (None: not configured; the reading stays closed)."""
        self._pending_fault = FAULT_NONE

    def _parse(self) -> None:
        """Validate the driver section against the context and build the scalings."""
        self.cfg: NidaqConfig = parse_config(self.config, self.context)
        c = self.cfg
        self.ai_scaling = AiScaling(
            [ch.index for ch in c.ai],
            [ch.sensitivity_mv_per_mps2 for ch in c.ai],
            [ch.offset_v for ch in c.ai],
            c.ai_range_v,
        )
        self.ao_scaling = AoScaling(
            [ch.transconductance_a_per_v for ch in c.ao],
            [ch.offset_v for ch in c.ao],
            c.current_limit_a,
        )
        measured = {ch.index for ch in c.ai}
        self.unmeasured = [j for j in range(12) if j not in measured]
        self._ai_v = np.zeros(len(c.ai))
        self._ao_v = np.zeros(len(c.ao))

    @property
    def current_limit_a(self) -> float:
        """The clip the AO scaling enforces, A: the controller file's, or the driver
        section's when lower."""
        return self.cfg.current_limit_a

    # ------------------------------------------------------------ lifecycle

    def on_configure(self) -> None:
        """Validate, create the AI/AO tasks (not started); AO at 0 A. InputError on DAQmx
        errors (the tasks made so far are closed by the base class)."""
        self._parse()
        nidaqmx = import_nidaqmx(self.source)
        const = nidaqmx.constants
        c = self.cfg
        self._daq_error = nidaqmx.errors.DaqError
        self._daq_warning = nidaqmx.errors.DaqWarning
        # late-sample warnings become exceptions we catch in read() (process-wide filter
        # for DaqWarning only)
        warnings.filterwarnings("error", category=self._daq_warning)
        rate_hz = 1e9 / self.period_ns
        try:
            ai = nidaqmx.Task()
            self._ai_task = ai
            for ch in c.ai:
                ai.ai_channels.add_ai_voltage_chan(
                    ch.physical,
                    terminal_config=const.TerminalConfiguration[c.terminal_config],
                    min_val=-c.ai_range_v,
                    max_val=c.ai_range_v,
                )
            ai.timing.cfg_samp_clk_timing(
                rate_hz,
                source=c.sample_clock_source,
                sample_mode=const.AcquisitionType.HW_TIMED_SINGLE_POINT,
            )
            ao = nidaqmx.Task()
            self._ao_task = ao
            for ch in c.ao:
                ao.ao_channels.add_ao_voltage_chan(
                    ch.physical, min_val=-c.ao_range_v, max_val=c.ao_range_v
                )
            if c.ao_timing == "sample_clock":
                ao.timing.cfg_samp_clk_timing(
                    rate_hz,
                    source=f"/{c.device}/ai/SampleClock",
                    sample_mode=const.AcquisitionType.HW_TIMED_SINGLE_POINT,
                )
            if c.interlock is not None:  # on-demand DI, read once per tick after the AI
                di = nidaqmx.Task()
                self._di_task = di
                di.di_channels.add_di_chan(
                    c.interlock.line, line_grouping=const.LineGrouping.CHAN_PER_LINE
                )
                di_reader = nidaqmx.stream_readers.DigitalSingleChannelReader(di.in_stream)
                timeout = c.read_timeout_s
                self.interlock = InterlockInput(
                    c.interlock, lambda: di_reader.read_one_sample_one_line(timeout=timeout)
                )
            self._reader = nidaqmx.stream_readers.AnalogMultiChannelReader(ai.in_stream)
            self._writer = nidaqmx.stream_writers.AnalogMultiChannelWriter(ao.out_stream)
            if c.ao_timing == "on_demand":
                self.ao_scaling.zero(self._ao_v)
                self._writer.write_one_sample(self._ao_v, timeout=c.read_timeout_s)
        except Exception as exc:
            text = " ".join(str(exc).split())
            raise InputError(self.source, "driver", f"NI-DAQmx configure failed: {text}") from None
        self._wait = getattr(ai, "wait_for_next_sample_clock", None)
        self._t_last_ns = 0

    def on_activate(self) -> None:
        """Start AO (0 A) then AI (the clock)."""
        if self.cfg.ao_timing == "sample_clock":
            self._ao_task.start()
        self.ao_scaling.zero(self._ao_v)
        self._writer.write_one_sample(self._ao_v, timeout=self.cfg.read_timeout_s)
        self._ai_task.start()

    def on_deactivate(self) -> None:
        """0 A on every leg, stop the clock."""
        if self._ao_task is not None:
            with contextlib.suppress(Exception):
                self.ao_scaling.zero(self._ao_v)
                self._writer.write_one_sample(self._ao_v, timeout=self.cfg.read_timeout_s)
        for task in (self._ai_task, self._ao_task):
            if task is not None:
                with contextlib.suppress(Exception):
                    task.stop()

    def on_close(self) -> None:
        """Close the tasks."""
        for attr in ("_ai_task", "_ao_task", "_di_task"):
            task = getattr(self, attr)
            setattr(self, attr, None)
            if task is not None:
                with contextlib.suppress(Exception):
                    task.close()

    def describe(self) -> dict[str, Any]:
        c = self.cfg
        rng = self.ai_scaling.range_mps2(c.ai_range_v)
        return {
            "driver": self.name,
            "device": c.device,
            "ai_channels": ",".join(f"{ch.signal}={ch.physical}" for ch in c.ai),
            "ao_channels": ",".join(f"{ch.signal}={ch.physical}" for ch in c.ao),
            "ai_range_v": c.ai_range_v,
            "ao_range_v": c.ao_range_v,
            "ao_timing": c.ao_timing,
            "min_accel_range_mps2": float(rng.min()),
            "unmeasured_channels": ",".join(str(j) for j in self.unmeasured),
            "interlock": "none" if c.interlock is None else c.interlock.line,
        }

    # ------------------------------------------------------------ real-time path

    def read(self, reading: Reading, tick: int, t_ns: int) -> None:
        """Block until the next hardware sample clock; scale volts to m/s^2."""
        fault = self._pending_fault
        self._pending_fault = FAULT_NONE
        data_ok = True
        try:
            if self._wait is not None and self._wait(self.cfg.read_timeout_s):
                self.counters["late_samples"] += 1
                fault = FAULT_HARDWARE
            self._reader.read_one_sample(self._ai_v, timeout=self.cfg.read_timeout_s)
        except Exception as exc:  # DaqError, or DaqWarning (filtered into an exception)
            code = _error_code(exc)
            if code in LATE_CODES:
                self.counters["late_samples"] += 1
                data_ok = code > 0  # a warning: the sample was read, late
            else:
                self.counters["daq_errors"] += 1
                data_ok = False
            fault = FAULT_HARDWARE
        now = time.monotonic_ns()
        reading.timestamp_ns = now
        self._t_last_ns = now
        self.counters["ticks"] += 1
        n_bad = self.ai_scaling.apply(self._ai_v, reading.values, reading.valid)
        if n_bad:
            self.counters["ai_rail"] += n_bad
        for j in self.unmeasured:
            reading.values[j] = math.nan
            reading.valid[j] = False
        if not data_ok:
            reading.valid[:] = False
        reading.fault = fault
        if self.interlock is not None:
            reading.interlock_closed = self.interlock.closed()

    def write(self, command: Command, tick: int, t_ns: int) -> None:
        """Write the six amplifier voltages (0 A when disabled)."""
        self.ao_scaling.apply(command.current_a, command.enable, self._ao_v)
        try:
            self._writer.write_one_sample(self._ao_v, timeout=self.cfg.read_timeout_s)
        except Exception:
            self.counters["write_errors"] += 1
            self._pending_fault = FAULT_HARDWARE

    # ------------------------------------------------------------ doctor

    @classmethod
    def self_test(cls, config: Mapping[str, Any], context: DriverContext) -> Iterator[SelfTestRow]:
        """Rows for ``hilrt doctor --driver nidaq``: config, nidaqmx, devices, and a wired
        AO -> AI loopback per ``self_test.pairs`` (gain and offset within tolerance)."""
        source = context.source
        cfg = parse_config({k: v for k, v in config.items() if k != "name"}, context)
        yield ("nidaq config", "ok", f"{len(cfg.ai)} AI, {len(cfg.ao)} AO channels", "")
        try:
            nidaqmx = import_nidaqmx(source)
        except InputError as exc:
            yield ("nidaqmx", "fix", "not importable", exc.message)
            return
        try:
            devices = [d.name for d in nidaqmx.system.System.local().devices]
        except Exception as exc:
            yield (
                "NI-DAQmx driver",
                "fix",
                " ".join(str(exc).split())[:120],
                "install NI-DAQmx for Linux and load its kernel modules",
            )
            return
        status = "ok" if cfg.device in devices else "fix"
        yield (
            "NI-DAQmx device",
            status,
            ", ".join(devices) or "none",
            "" if status == "ok" else f"device {cfg.device} not found",
        )
        if status != "ok":
            return
        st = cfg.self_test
        if not st.pairs:
            yield (
                "nidaq loopback",
                "info",
                "no self_test.pairs configured",
                "wire an AO to an AI and list it in driver.self_test.pairs",
            )
            return
        for ao_ch, ai_ch in st.pairs:
            yield _loopback_row(nidaqmx, ao_ch, ai_ch, cfg)


def _loopback_row(nidaqmx, ao_ch: str, ai_ch: str, cfg: NidaqConfig):
    """On-demand AO level -> mean of ``samples`` AI reads, per level; fit gain/offset."""
    st = cfg.self_test
    name = f"loopback {ao_ch} -> {ai_ch}"
    try:
        with nidaqmx.Task() as ao, nidaqmx.Task() as ai:
            ao.ao_channels.add_ao_voltage_chan(
                ao_ch, min_val=-cfg.ao_range_v, max_val=cfg.ao_range_v
            )
            ai.ai_channels.add_ai_voltage_chan(
                ai_ch, min_val=-cfg.ai_range_v, max_val=cfg.ai_range_v
            )
            measured = []
            for v in st.levels_v:
                ao.write(v)
                time.sleep(0.01)
                measured.append(float(np.mean([ai.read() for _ in range(st.samples)])))
            ao.write(0.0)
    except Exception as exc:
        return (name, "fix", " ".join(str(exc).split())[:120], "check wiring and channel names")
    return loopback_verdict(name, st.levels_v, measured, st.gain_tolerance, st.offset_tolerance_v)


def loopback_verdict(name, levels_v, measured_v, gain_tol, offset_tol_v):
    """Doctor row for a loopback: ``measured = gain * level + offset`` within tolerance."""
    gain, offset, rms = fit_gain_offset(np.asarray(levels_v), np.asarray(measured_v))
    ok = abs(gain - 1.0) <= gain_tol and abs(offset) <= offset_tol_v
    value = f"gain {gain:.5f}, offset {offset * 1e3:+.2f} mV, residual {rms * 1e3:.2f} mV rms"
    fix = (
        ""
        if ok
        else (
            f"expected |gain-1| <= {gain_tol:g} and |offset| <= {offset_tol_v * 1e3:g} mV: "
            "check wiring, terminal configuration (DIFF/RSE) and ground"
        )
    )
    return (name, "ok" if ok else "fix", value, fix)
