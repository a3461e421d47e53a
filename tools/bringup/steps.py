"""`hilrt bringup`: the seven steps in order, each timed, each writing its artifacts and
its report section into the folder, each able to stop the bring-up (every run it made
then has ended at 0 A with its log finished). ``from_step`` resumes at a step once every
step before it is recorded as done in ``DIR/bringup.json``.
"""

from __future__ import annotations

import itertools
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hilrt.rt.errors import InputError
from hilrt.tools.bringup import arming, ident, verify
from hilrt.tools.bringup import defaults as df
from hilrt.tools.bringup.state import StepRecord, StopError, load_state


@dataclass(frozen=True)
class Step:
    name: str
    title: str
    commands_current: bool
    run: Callable[[Any, Any], None]


def _readiness(ctx, o):
    from hilrt.tools.bringup.readiness import readiness_step

    readiness_step(ctx)


def _sensors(ctx, o):
    from hilrt.tools.bringup.sensors import sensors_step

    sensors_step(ctx, o.full_scale_mps2)


def _design(ctx, o):
    from hilrt.tools.bringup.design_step import design_step

    design_step(ctx, o.jobs)


STEPS = (
    Step("readiness", "Readiness", False, _readiness),
    Step("sensors", "Sensors alive", False, _sensors),
    Step(
        "identify", "Open-loop identification", True, lambda c, o: ident.identify_step(c, o.ident)
    ),
    Step("fit", "Fit", False, lambda c, o: ident.fit_step(c, o.ident)),
    Step("design", "Design and check", False, _design),
    Step("arm", "Arm carefully", True, lambda c, o: arming.arm_step(c, o.arm)),
    Step("verify", "Verify and hand over", True, lambda c, o: verify.verify_step(c, o.verify)),
)
STEP_NAMES = tuple(s.name for s in STEPS)


@dataclass(frozen=True)
class Options:
    platform: Path
    ident: ident.Settings = field(default_factory=ident.Settings)
    arm: arming.Settings = field(default_factory=arming.Settings)
    verify: verify.Settings = field(default_factory=verify.Settings)
    full_scale_mps2: float = df.FULL_SCALE_MPS2
    jobs: int | None = None


@dataclass
class Context:
    """What a step gets: the folder, the run config, the state of earlier steps, the prior
    platform; it fills its report lines, figures and artifacts."""

    out: Path
    base: Any
    state: Any
    platform: Path
    say: Callable[[str], None]
    lines: list[str] = field(default_factory=list)
    figures: dict[str, Any] = field(default_factory=dict)
    artifacts: dict[str, str] = field(default_factory=dict)


def say(msg: str) -> None:
    print(msg, flush=True)


def _confirm(step: Step, number: int) -> bool:
    sys.stdout.write(
        f"step {number} ({step.title}) drives the legs (armed through the calibration window "
        "and the soft start). Go on? [y/N] "
    )
    sys.stdout.flush()
    return sys.stdin.readline().strip().lower() in ("y", "yes")


def check_options(o: Options) -> None:
    """InputError naming the option for values the steps cannot use (nothing run yet)."""
    s = o.ident
    if not 0.0 < s.current_fraction <= 1.0:
        raise InputError(None, "--id-fraction", f"must be in (0, 1], got {s.current_fraction:g}")
    if not s.duration_s >= 11.0:
        raise InputError(
            None,
            "--id-duration",
            f"must be >= 11 s (2.5 periods after settling), got {s.duration_s:g}",
        )
    if not 0.0 <= s.min_coherence < 1.0:
        raise InputError(None, "--min-coherence", f"must be in [0, 1), got {s.min_coherence:g}")
    sc = o.arm.scales
    if not sc or sc[0] <= 0 or any(b <= a for a, b in itertools.pairwise(sc)) or sc[-1] != 1.0:
        raise InputError(
            None,
            "--scales",
            f"must increase within (0, 1] and end at 1, got {','.join(map(str, sc))}",
        )
    for name, v in (
        ("--arm-tolerance-db", o.arm.tolerance_db),
        ("--tolerance-db", o.verify.tolerance_db),
        ("--arm-test-s", o.arm.test_s),
        ("--sweep-s", o.verify.sweep_s),
    ):
        if not v > 0:
            raise InputError(None, name, f"must be > 0, got {v:g}")
    if not o.platform.is_file():
        raise InputError(o.platform, None, "platform file not found")


def check_platform(path: Path) -> None:
    """The prior platform file parses as the design reads it: platform, synthesis settings,
    requirements and tolerances (InputError naming the file and field)."""
    from hilrt.rt.formats.yamlio import load_yaml_mapping
    from hilrt.tools.design.margins import parse_requirements, parse_tolerances
    from hilrt.tools.design.platform import parse_platform
    from hilrt.tools.design.synthesis import parse_settings

    data = load_yaml_mapping(path)
    for parse in (parse_platform, parse_settings, parse_requirements, parse_tolerances):
        parse(data, str(path))


def bringup(
    run_config: str | Path,
    out: str | Path,
    o: Options,
    *,
    from_step: str | None = None,
    yes: bool = False,
) -> int:
    """Run the steps from ``from_step`` (default the first); 0 armed and verified, 1 or 3
    stopped (the report says why), InputError for bad input (nothing run or written)."""
    from hilrt.tools.bringup.report import write_report, write_section
    from hilrt.tools.bringup.runs import load_base

    if from_step is not None and from_step not in STEP_NAMES:
        raise InputError(
            None, "--from", f"must be one of {', '.join(STEP_NAMES)}, got {from_step!r}"
        )
    check_options(o)
    interactive = not yes
    if interactive and not sys.stdin.isatty():
        raise InputError(None, "--yes", "needed when stdin is not a terminal (no one to ask)")
    base = load_base(run_config)
    check_platform(o.platform)
    out = Path(out).resolve()
    state = load_state(out, str(base.path)) if (out / "bringup.json").is_file() else None
    first = STEP_NAMES.index(from_step) if from_step else 0
    if state is not None:
        for name in STEP_NAMES[:first]:
            rec = state.steps.get(name)
            if rec is None or rec.status != "done":
                raise InputError(
                    state.path, f"steps.{name}", f"not done: resume with --from {name}"
                )
    elif first:
        raise InputError(
            out / "bringup.json", None, f"not found: nothing to resume --from {from_step}"
        )
    out.mkdir(parents=True, exist_ok=True)
    state = state or load_state(out, str(base.path))
    for name in STEP_NAMES[first:]:
        state.steps.pop(name, None)
    t_all = time.monotonic()
    for number, step in enumerate(STEPS[first:], first + 1):
        say(f"== step {number}/{len(STEPS)}: {step.title}")
        ctx = Context(out, base, state, o.platform, say)
        fix = ""
        t0 = time.monotonic()
        try:
            if interactive and step.commands_current and not _confirm(step, number):
                raise StopError(
                    "declined at the prompt (nothing run)", f"resume with --from {step.name}"
                )
            step.run(ctx, o)
            stop = None
        except StopError as exc:
            stop, fix = exc, exc.fix
        except BaseException as exc:
            rec = StepRecord(
                "stopped",
                time.monotonic() - t0,
                ctx.artifacts,
                ctx.figures,
                f"error: {type(exc).__name__}: {exc}",
            )
            state.steps[step.name] = rec
            write_section(out, number, step.name, step.title, rec, ctx.lines, "")
            state.save()
            write_report(state, STEPS, o.platform)
            raise
        wall = time.monotonic() - t0
        rec = StepRecord(
            "done" if stop is None else "stopped",
            wall,
            ctx.artifacts,
            ctx.figures,
            "" if stop is None else stop.cause,
        )
        state.steps[step.name] = rec
        write_section(out, number, step.name, step.title, rec, ctx.lines, fix)
        state.save()
        report = write_report(state, STEPS, o.platform)
        say(f"   step {number} {step.name}: {rec.status} in {wall:.1f} s")
        if stop is not None:
            say(f"STOPPED at step {number} ({step.title}): {stop.cause}")
            if fix:
                say(f"what to change: {fix}")
            say(f"report: {report}")
            return stop.exit_code
    say(f"armed and verified in {time.monotonic() - t_all:.1f} s; report: {out / 'report.md'}")
    return 0
