"""``DIR/report.md``: the verdict first, a table of the steps, then each step's section
(``DIR/sections/N-STEP.md``, written when the step ends, done or stopped)."""

from __future__ import annotations

from pathlib import Path

from hilrt.rt.formats.yamlio import atomic_write_text


def section_path(out: Path, number: int, name: str) -> Path:
    return out / "sections" / f"{number}-{name}.md"


def write_section(out: Path, number: int, name: str, title: str, rec, lines, fix: str) -> None:
    head = [f"## {number}. {title}", "", f"Wall time {rec.wall_s:.1f} s.", ""]
    tail = []
    if rec.status != "done":
        tail = ["", f"**STOPPED: {rec.cause}**", ""] + (
            [f"What to change: {fix}", ""] if fix else []
        )
    path = section_path(out, number, name)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, "\n".join([*head, *lines, *tail]) + "\n")


def verdict(state, steps) -> list[str]:
    names = [s.name for s in steps]
    stopped = [
        (i, s)
        for i, s in enumerate(steps, 1)
        if state.steps.get(s.name, None) is not None and state.steps[s.name].status != "done"
    ]
    if stopped:
        i, s = stopped[0]
        return [
            f"**STOPPED at step {i} ({s.title}): {state.steps[s.name].cause}** "
            f"Every run ended at 0 A with its log finished. Resume with `--from {s.name}` once "
            "the cause is fixed."
        ]
    if all(state.steps.get(n) is not None for n in names):
        v = state.steps["verify"].figures
        ctrl = state.steps["design"].artifacts.get("controller")
        return [
            f"**ARMED and verified: `{ctrl}`.** Measured z reduction "
            f"{v['measured_z_reduction_db']:.2f} dB against the predicted "
            f"{v['predicted_z_reduction_db']:.2f} dB ({v['difference_db']:+.2f} dB, within "
            f"the tolerance). Service run config: `{state.steps['verify'].artifacts['service']}`."
        ]
    done = [n for n in names if n in state.steps]
    return [f"In progress: done {', '.join(done) or 'nothing yet'}."]


def write_report(state, steps, platform: Path) -> Path:
    out = state.out
    lines = [
        "# hilrt bringup report",
        "",
        f"Run config `{state.run_config}`, prior platform `{platform}`, folder `{out}`.",
        "",
        *verdict(state, steps),
        "",
        "| step | status | wall time |",
        "|---|---|---:|",
    ]
    total = 0.0
    for i, s in enumerate(steps, 1):
        rec = state.steps.get(s.name)
        if rec is None:
            lines.append(f"| {i}. {s.title} | not run | |")
            continue
        total += rec.wall_s
        lines.append(f"| {i}. {s.title} | {rec.status} | {rec.wall_s:.1f} s |")
    lines += [f"| total | | {total:.1f} s |", ""]
    for i, s in enumerate(steps, 1):
        path = section_path(out, i, s.name)
        if s.name in state.steps and path.is_file():
            lines += [path.read_text("utf-8"), ""]
    report = out / "report.md"
    atomic_write_text(report, "\n".join(lines))
    return report
