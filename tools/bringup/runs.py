"""The bring-up's runs: the user's run config with one step's changes, run through the
session API (:func:`hilrt.rt.run.session.execute`), as ``hilrt run`` runs it.

Every run has a log in ``DIR/logs/``; its run config is kept beside it in ``DIR/runs/``.
On the simulated drivers every run is free-running (simulated time, as fast as the CPU
allows); on a rig it runs in real time. Each run ends with the driver deactivated (0 A)
and the log finished; :class:`Run` says so, and a run that does not finish its log stops
the bring-up.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from hilrt.rt.formats.runconfig import with_absolute_paths
from hilrt.rt.formats.yamlio import atomic_write_text, load_yaml_mapping
from hilrt.tools.bringup.state import EXIT_SAFETY, StopError

SIM_DRIVERS = ("sim",)
"""Drivers whose plant (and shaker) is simulated: their runs are free-running."""
CALIBRATE_S = 0.5
"""Calibration window of every armed run (docs/supervisor.md): offsets measured at 0 A."""
RAMP_S = 1.0
"""Soft start of every armed run."""
SATURATION_S = 0.02
"""The supervisor's saturation watchdog in the bring-up's armed runs: a leg clipped for
this long latches FAULT (0 A in that tick), far shorter than a service run's default."""


@dataclass(frozen=True)
class Base:
    """The user's run config: its mapping with absolute paths, where it is, its loop rate."""

    path: Path
    data: dict[str, Any]
    rate_hz: float

    @property
    def driver(self) -> str:
        return str((self.data.get("driver") or {}).get("name", ""))

    @property
    def simulated(self) -> bool:
        return self.driver in SIM_DRIVERS

    @property
    def controller(self) -> Path | None:
        c = self.data.get("controller")
        return Path(c) if isinstance(c, str) and c else None


def load_base(path: str | Path) -> Base:
    """The run config at ``path``, validated as ``hilrt run`` would (InputError: one line
    naming the file and field), with its relative paths made absolute."""
    from hilrt.rt.formats.runconfig import load_run_config

    path = Path(path)
    cfg = load_run_config(path)
    data = with_absolute_paths(load_yaml_mapping(path), path.resolve().parent)
    return Base(path.resolve(), data, float(cfg.rate_hz))


def set_armed(cfg: dict[str, Any], armed: bool, *, calibrate_s: float = CALIBRATE_S) -> None:
    """Arm at tick 0 through the calibration window and the soft start, or stay disarmed
    (0 A on every tick): ``supervisor.start`` says which (a top-level ``mode`` of the
    user's file is dropped, so the two never disagree)."""
    sup = dict(cfg.get("supervisor") or {})
    sup["start"] = "armed" if armed else "disarmed"
    sup["calibrate_s"] = calibrate_s if armed else 0.0
    sup["ramp_s"] = RAMP_S
    sup["on_fault"] = "latch"
    limits = dict(sup.get("limits") or {})
    limits["saturation_s"] = SATURATION_S
    sup["limits"] = limits
    cfg["supervisor"] = sup
    cfg.pop("mode", None)


def active_from_s(cfg: Mapping[str, Any]) -> float:
    """Loop time at which an armed run of :func:`set_armed` is ACTIVE, s."""
    sup = cfg.get("supervisor") or {}
    return float(sup.get("calibrate_s", 0.0)) + float(sup.get("ramp_s", 0.0))


def set_shaker(cfg: dict[str, Any], excitation: Mapping[str, Any] | None) -> bool:
    """The simulated shaker's excitation (``None``: off); False when the driver has no
    simulated shaker (a rig: the lab drives its shaker as the step says)."""
    drv = dict(cfg.get("driver") or {})
    exc = dict(excitation) if excitation is not None else {"type": "none"}
    if drv.get("name") in SIM_DRIVERS:
        drv["excitation"] = exc
    elif isinstance(drv.get("rig"), Mapping):  # the CAN rig simulator
        drv["rig"] = {**drv["rig"], "excitation": exc}
    else:
        return False
    cfg["driver"] = drv
    return True


def step_config(base: Base, controller: Path | None) -> dict[str, Any]:
    """A copy of the base config for one step: its controller, no live view, one log file,
    no identification unless the step adds one; a simulated rig free-running."""
    cfg = copy.deepcopy(base.data)
    cfg["controller"] = str(controller) if controller is not None else None
    cfg.pop("identification", None)
    cfg["live"] = {"enabled": False}
    log = cfg.get("log") or {}  # one file per run: no rotation; the disk guard stays
    cfg["log"] = {
        "enabled": True,
        **{k: log[k] for k in ("min_free_mb", "disk_policy") if k in log},
    }
    loop = dict(cfg.get("loop") or {})
    if base.simulated:
        loop["free_run"] = True
        cfg["realtime"] = {"priority": None, "lock_memory": False, "cpu_dma_latency_us": None}
    cfg["loop"] = loop
    return cfg


@dataclass
class Run:
    """One finished run: its log, config, and what the loop reported."""

    name: str
    log: Path
    config: Path
    result: Any  # hilrt.rt.core.loop.LoopResult

    @property
    def saturated_legs(self) -> list[int]:
        return [i + 1 for i, n in enumerate(self.result.saturations) if n]

    def describe(self) -> str:
        r = self.result
        cause = f" ({r.fault_cause})" if r.fault_cause else ""
        return (
            f"`{self.name}`: {r.ticks} ticks, stopped: {r.stop_name}, final state "
            f"{r.final_state}{cause}; driver deactivated (0 A); log `{self.log.name}` finished"
        )


def run(out: Path, name: str, cfg: Mapping[str, Any], duration_s: float) -> Run:
    """Run ``cfg`` for ``duration_s`` of loop time, logging to ``out/logs/NAME.mcap``."""
    from hilrt.rt.run.session import execute, load_config

    (out / "runs").mkdir(parents=True, exist_ok=True)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    path = out / "runs" / f"{name}.yaml"
    log = out / "logs" / f"{name}.mcap"
    atomic_write_text(path, yaml.safe_dump(dict(cfg), sort_keys=False))
    loaded = load_config(
        path, duration_s=duration_s, log_path=str(log), overwrite=True, live_enabled=False
    )
    result = execute(loaded, status=False)
    done = Run(name, log, path, result)
    if not result.log.get("finished"):
        raise StopError(
            f"run {name}: the log was not finished ({result.log.get('reason', '?')})",
            f"run `hilrt recover {log}`, then resume with --from",
            EXIT_SAFETY,
        )
    return done
