"""Step 1, readiness: the checks of `hilrt doctor` that matter for this run.

* real-time scheduling (kernel preemption, RLIMIT_RTPRIO, RLIMIT_MEMLOCK): a real-time run
  at SCHED_FIFO cannot meet its deadlines without them, so a FIX row stops the bring-up;
  on a simulated rig (free-running, no deadline) they are reported, not needed;
* the compiled tick: without it the Python tick runs (slower); a FIX row stops the run
  only when the run config asks for it (``realtime.require_kernel``);
* the driver's self-test with the run config's driver section: a FIX row stops.

Each row keeps the doctor's fix text.
"""

from __future__ import annotations

from pathlib import Path

from hilrt.rt.ops.doctor import FIX, Check, format_table


def rows(base) -> list[tuple[Check, bool]]:
    """(row, whether a FIX in it stops the bring-up) for the run config ``base``."""
    from hilrt.rt.core import kernel as kn
    from hilrt.rt.core.realtime import capability_mask
    from hilrt.rt.driver.interface import DriverContext
    from hilrt.rt.driver.registry import driver_class
    from hilrt.rt.formats.runconfig import load_run_config
    from hilrt.rt.formats.ssfile import load_controller
    from hilrt.rt.ops.doctor import (
        check_compiled_tick,
        check_kernel,
        check_memlock,
        check_rtprio,
        driver_checks,
    )

    cfg = load_run_config(base.path)
    real_time = not base.simulated and not cfg.free_run
    cap = capability_mask("CapEff")
    out: list[tuple[Check, bool]] = [(check_kernel(), False)]
    if cfg.priority is not None:
        out.append((check_rtprio(cfg.priority, cap), real_time))
    if cfg.lock_memory:
        out.append((check_memlock(cap), real_time))
    out.append((check_compiled_tick(kn.load(), kn.unavailable_reason), cfg.require_kernel))
    sat = load_controller(cfg.controller_path).saturation if cfg.controller_path else None
    context = DriverContext(
        period_ns=cfg.period_ns,
        source=str(base.path),
        base_dir=Path(base.path).parent,
        **(
            {
                "current_limit_a": sat.current_limit_a,
                "force_constant_n_per_a": sat.force_constant_n_per_a,
            }
            if sat is not None
            else {}
        ),
        free_run=cfg.free_run or base.simulated,
    )
    section = {k: v for k, v in cfg.driver.items() if k != "name"}
    for row in driver_checks(driver_class(cfg.driver["name"], str(base.path)), section, context):
        out.append((row, True))
    return out


def blocking(checked: list[tuple[Check, bool]]) -> list[Check]:
    """The FIX rows that stop the bring-up."""
    return [r for r, stops in checked if stops and r.status == FIX]


def section_lines(checked: list[tuple[Check, bool]], simulated: bool) -> list[str]:
    lines = ["```", format_table([r for r, _ in checked]), "```", ""]
    warned = [r for r, stops in checked if not stops and r.status == FIX]
    if warned:
        why = "a simulated rig runs free, with no deadline" if simulated else "this run needs none"
        lines.append(
            f"Not blocking here, as {why}: " + "; ".join(f"{r.name}: {r.fix}" for r in warned)
        )
    return lines


def readiness_step(ctx) -> None:
    """Step 1 (module docstring)."""
    from hilrt.tools.bringup.state import StopError

    checked = rows(ctx.base)
    ctx.lines += section_lines(checked, ctx.base.simulated)
    stops = blocking(checked)
    for r, _ in checked:
        if r.status == FIX:
            ctx.say(f"  {r.name}: {r.value} - {r.fix}")
    if stops:
        raise StopError(
            "not ready: " + "; ".join(f"{r.name}: {r.value}" for r in stops),
            "; ".join(r.fix for r in stops if r.fix) or "see the table",
        )
