"""The bring-up folder's state: which steps are done, what each wrote and found.

``DIR/bringup.json`` is rewritten atomically after every step; ``--from STEP`` reads it
and starts at STEP once every step before it is recorded as done. A step that stops the
run raises :class:`StopError`; the runner records it and writes the report.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hilrt.rt.errors import InputError
from hilrt.rt.formats.yamlio import atomic_write_text

STATE_FILE = "bringup.json"
STATE_FORMAT = "hilrt.bringup/1"
EXIT_REQUIREMENT = 1
EXIT_SAFETY = 3


class StopError(Exception):
    """A step stops the bring-up: ``cause`` (what was found), ``fix`` (what to change);
    every run the step made has ended (0 A, log finished). ``exit_code``: 1 a requirement
    not met, 3 a safety stop (saturation, oscillation, a loop that does not match)."""

    def __init__(self, cause: str, fix: str = "", exit_code: int = EXIT_REQUIREMENT):
        super().__init__(cause)
        self.cause = cause
        self.fix = fix
        self.exit_code = exit_code


@dataclass
class StepRecord:
    """One step's outcome: done or stopped, its wall time, files and figures."""

    status: str
    wall_s: float
    artifacts: dict[str, str] = field(default_factory=dict)
    figures: dict[str, Any] = field(default_factory=dict)
    cause: str = ""


@dataclass
class State:
    """The folder's state (see the module docstring)."""

    out: Path
    run_config: str
    steps: dict[str, StepRecord] = field(default_factory=dict)

    @property
    def path(self) -> Path:
        return self.out / STATE_FILE

    def artifact(self, step: str, name: str) -> Path:
        """A file an earlier step wrote; InputError naming the state file when missing."""
        rec = self.steps.get(step)
        value = rec.artifacts.get(name) if rec is not None and rec.status == "done" else None
        if value is None or not Path(value).exists():
            raise InputError(self.path, f"steps.{step}.artifacts.{name}", "missing: run that step")
        return Path(value)

    def figure(self, step: str, name: str) -> Any:
        rec = self.steps.get(step)
        if rec is None or name not in rec.figures:
            raise InputError(self.path, f"steps.{step}.figures.{name}", "missing: run that step")
        return rec.figures[name]

    def save(self) -> None:
        data = {
            "format": STATE_FORMAT,
            "run_config": self.run_config,
            "steps": {k: vars(v) for k, v in self.steps.items()},
        }
        atomic_write_text(self.path, json.dumps(data, indent=2, default=str) + "\n")


def load_state(out: Path, run_config: str) -> State:
    """The state in ``out`` (a fresh one when there is none). InputError naming the file
    and field for a file that is not a bring-up state or belongs to another run config."""
    path = out / STATE_FILE
    if not path.is_file():
        return State(out, run_config)
    try:
        data = json.loads(path.read_text("utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(path, None, f"unreadable: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != STATE_FORMAT:
        raise InputError(path, "format", f"must be {STATE_FORMAT}")
    steps = data.get("steps")
    if not isinstance(steps, dict):
        raise InputError(path, "steps", "must be a mapping")
    try:
        records = {k: StepRecord(**v) for k, v in steps.items()}
    except TypeError as exc:
        raise InputError(path, "steps", f"malformed: {exc}") from None
    if data.get("run_config") != run_config:
        raise InputError(
            path,
            "run_config",
            f"this folder brought up {data.get('run_config')!r}, not {run_config!r}: "
            "use another --out",
        )
    return State(out, run_config, records)
