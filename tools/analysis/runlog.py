"""A logged run as the analysis needs it: tick records, run config, controller, timing.

:func:`load_run` reads a hilrt MCAP log (docs/log-format.md) into a :class:`RunLog`.
The fields the analyses need are checked here, so every analysis error names the
file and the missing or bad field (InputError, CLI exit 2).
"""

from __future__ import annotations

import math
import os
import struct
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hilrt.rt.errors import InputError
from hilrt.rt.formats import logschema as ls
from hilrt.rt.formats.ssfile import DEFAULT_CURRENT_LIMIT_A
from hilrt.rt.formats.yamlio import decode_input, parse_yaml

PROGRESS_MIN_BYTES = 20 * 1024 * 1024
"""Files at least this large get a progress bar even when stderr is not a TTY."""


@dataclass
class RunLog:
    """One run's records (TICK_DTYPE, in tick order) and what the log says about it."""

    path: str
    ticks: np.ndarray
    period_s: float
    run_config: dict[str, Any] = field(default_factory=dict)
    controller: dict[str, Any] = field(default_factory=dict)
    metadata: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def t_s(self) -> np.ndarray:
        """Sample times ``tick * period_s`` in s (the loop's time base; tick 0 at 0 s)."""
        return self.ticks["tick"].astype(float) * self.period_s

    @property
    def current_limit_a(self) -> float:
        """The controller's per-leg current limit in A (0.42 A if not recorded)."""
        sat = self.controller.get("saturation")
        if isinstance(sat, Mapping) and isinstance(sat.get("current_limit_a"), int | float):
            return float(sat["current_limit_a"])
        return DEFAULT_CURRENT_LIMIT_A

    @property
    def force_constant_n_per_a(self) -> float | None:
        """The controller's VCM force constant in N/A (None if not recorded)."""
        sat = self.controller.get("saturation")
        if isinstance(sat, Mapping) and isinstance(sat.get("force_constant_n_per_a"), int | float):
            return float(sat["force_constant_n_per_a"])
        return None

    @property
    def excitation_config(self) -> Mapping[str, Any] | None:
        """The ``driver.excitation`` mapping of the run config, if any."""
        drv = self.run_config.get("driver")
        if isinstance(drv, Mapping) and isinstance(drv.get("excitation"), Mapping):
            return drv["excitation"]
        return None

    def valid(self, channel: int) -> np.ndarray:
        """Per-tick validity of Reading channel ``channel`` (0-5 legs, 6-8 payload, 9-11 base)."""
        return ((self.ticks["valid_mask"] >> np.uint64(channel)) & np.uint64(1)).astype(bool)

    def require(self, what: str) -> None:
        """InputError unless the log has at least a few ticks (for analysis ``what``)."""
        if self.ticks.size < 2:
            raise InputError(
                self.path,
                ls.TICK_TOPIC,
                f"{what} needs tick records; the log has {self.ticks.size}",
            )


class Progress:
    """A plain stderr progress bar (no dependency); silent unless ``enabled``."""

    def __init__(self, total: int, label: str, enabled: bool, stream=None) -> None:
        self.total = max(int(total), 1)
        self.label = label
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self._last = -1

    def update(self, done: int) -> None:
        if not self.enabled:
            return
        pct = min(100, int(100 * done / self.total))
        if pct == self._last:
            return
        self._last = pct
        bar = "#" * (pct // 4) + "-" * (25 - pct // 4)
        self.stream.write(f"\r{self.label} [{bar}] {pct:3d}%")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self._last >= 0:
            self.stream.write("\n")
            self.stream.flush()


def want_progress(path: str | os.PathLike[str], force: bool | None = None) -> bool:
    """Show a bar if forced, or if stderr is a TTY, or if the file is large."""
    if force is not None:
        return force
    try:
        size = os.path.getsize(path)
    except OSError:
        size = 0
    return sys.stderr.isatty() or size >= PROGRESS_MIN_BYTES


def _yaml_mapping(data: bytes, path: str, name: str) -> dict[str, Any]:
    try:
        value = parse_yaml(decode_input(data, path), path)
    except InputError:
        raise InputError(path, f"attachment {name}", "malformed YAML") from None
    return dict(value) if isinstance(value, Mapping) else {}


def load_run(path: str | os.PathLike[str], *, progress: Progress | bool | None = None) -> RunLog:
    """Read a hilrt MCAP log (through :func:`hilrt.rt.formats.logread.read_log`, which also
    reads unfinished files up to their last complete chunk). InputError (file, field)
    for anything unusable. ``progress``: a :class:`Progress` to advance, or whether to
    show one (default: :func:`want_progress`)."""
    from hilrt.rt.formats.logread import read_log

    path = Path(path)
    if path.is_dir():
        raise InputError(path, None, "is a directory, not an MCAP file")
    own = not isinstance(progress, Progress)
    bar = Progress(100, f"reading {path.name}", want_progress(path, progress)) if own else progress
    bar.update(1)
    try:
        data = read_log(path)
    except (ValueError, EOFError, struct.error) as exc:
        raise InputError(path, None, f"unreadable MCAP: {exc}") from None
    finally:
        if own:
            bar.update(100)
            bar.close()
    tick_meta: dict[str, str] = {}
    for ch in data.channels.values():
        if ch.topic == ls.TICK_TOPIC:
            tick_meta = dict(ch.metadata)
    version = tick_meta.get("hilrt_schema_version")
    if version is not None and version not in [str(v) for v in ls.READABLE_VERSIONS]:
        raise InputError(
            path,
            ls.TICK_TOPIC,
            f"tick schema version {version}, this hilrt reads {ls.READABLE_VERSIONS}",
        )
    run_meta = data.run or {}
    period_ns = tick_meta.get("period_ns") or run_meta.get("period_ns")
    try:
        period_s = float(period_ns) * 1e-9
    except (TypeError, ValueError):
        raise InputError(path, "period_ns", "the log does not record the loop period") from None
    if not (period_s > 0 and math.isfinite(period_s)):
        raise InputError(path, "period_ns", f"must be positive, got {period_ns}")
    ticks = data.ticks
    if ticks.size:
        ticks = ticks[np.argsort(ticks["tick"], kind="stable")]
        last = ticks[-1]
        if (
            last["valid_mask"] == 0
            and last["mode"] == ls.MODE_OFF
            and np.isnan(last["leg_accel_mps2"]).all()
        ):
            ticks = ticks[:-1]  # the loop's stop record (0 A after deactivation), no sample
    run_att = data.attachment("run_config.yaml")
    ctrl_att = data.attachment("controller.yaml")
    run_cfg = _yaml_mapping(run_att, str(path), "run_config.yaml") if run_att else {}
    ctrl = _yaml_mapping(ctrl_att, str(path), "controller.yaml") if ctrl_att else {}
    log = RunLog(str(path), ticks, period_s, run_cfg, ctrl, run_meta)
    if not data.complete:
        log.notes.append(f"log not finished: {data.report()}")
    return log


def load_runs(
    paths: list[str | os.PathLike[str]], *, progress: Progress | bool | None = None
) -> RunLog:
    """One run from the files of a rotated log (``hilrt run --log-dir`` with rotation), in any
    order: ticks joined in tick order. InputError when the files are not parts of one run
    (different run config or period) or overlap (a tick in two files)."""
    logs = [load_run(p, progress=progress) for p in paths]
    first = logs[0]
    if len(logs) == 1:
        return first
    for other in logs[1:]:
        if other.period_s != first.period_s:
            raise InputError(other.path, "period_ns", f"differs from {Path(first.path).name}'s")
        if other.run_config != first.run_config:
            raise InputError(
                other.path, "run_config.yaml", f"not the run of {Path(first.path).name}"
            )
    ticks = np.concatenate([lg.ticks for lg in logs])
    ticks = ticks[np.argsort(ticks["tick"], kind="stable")]
    dup = np.flatnonzero(np.diff(ticks["tick"].astype(np.int64)) == 0)
    if dup.size:
        raise InputError(None, "LOG", f"tick {int(ticks['tick'][dup[0]])} is in two of the files")
    notes = [n for lg in logs for n in lg.notes]
    gaps = int(np.count_nonzero(np.diff(ticks["tick"].astype(np.int64)) > 1))
    if gaps:
        notes.append(f"{gaps} gaps between the joined files' ticks")
    joined = ", ".join(Path(lg.path).name for lg in logs)
    return RunLog(
        joined, ticks, first.period_s, first.run_config, first.controller, first.metadata, notes
    )
