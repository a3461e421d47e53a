"""Step 5, design and check: `hilrt synth`'s design (:func:`hilrt.tools.design.pipeline.design`)
at the run's loop rate on the identified platform, with the platform's requirements;
its margins are `hilrt check`'s (:func:`hilrt.tools.design.margins.compute_margins` over
the declared latency window and the identified tolerance set). A design that misses any
requirement stops the bring-up with the table of what failed, and nothing is armed.
"""

from __future__ import annotations

from pathlib import Path

SYNTHESIS_FAILURES = ("synthesis.weights", "synthesis.order")
"""Fields of the InputErrors by which the design says it found no controller (the
full-order loop unstable, no reduced order passing): a stop, not bad input."""


def design_step(ctx, jobs: int | None) -> None:
    from hilrt.rt.errors import InputError
    from hilrt.rt.formats.yamlio import atomic_write_text
    from hilrt.tools.bringup.state import StopError
    from hilrt.tools.design.margins import table
    from hilrt.tools.design.parallel import Runner, check_jobs
    from hilrt.tools.design.pipeline import design, write_design

    platform = ctx.state.artifact("fit", "platform")
    runner = Runner(check_jobs(jobs), None, progress=False)
    try:
        d = design(
            platform, rate_hz=ctx.base.rate_hz, progress=lambda m: ctx.say(m.strip()), runner=runner
        )
    except InputError as exc:
        if exc.field not in SYNTHESIS_FAILURES:
            raise
        ctx.lines.append(f"The synthesis failed: {exc}")
        raise StopError(
            f"no controller: {exc}",
            "nothing armed; change the synthesis weights in the platform file, then resume "
            "with --from fit (the identified platform is written from it)",
        ) from None
    folder = ctx.out / "design"
    folder.mkdir(parents=True, exist_ok=True)
    lines = table(d.margins, d.requirements)
    atomic_write_text(folder / "check.txt", "\n".join(lines) + "\n")
    m = d.margins
    rb = m.robustness
    ctx.figures.update(
        z_reduction_db=float(m.z_reduction_db),
        z_reduction_p5_db=float(rb.z_reduction_p5_db) if rb else None,
        gain_margin_up_db=float(m.gain_up_db),
        peak_current_a=float(m.peak_current_a),
        nominal_latency_ticks=float(m.nominal_latency_ticks),
        order=int(d.reduction.order),
        gamma=float(d.gamma),
    )
    ctx.lines += [
        f"Synthesis at {ctx.base.rate_hz:g} Hz on `{Path(platform).name}`: gamma {d.gamma:.4f}, "
        f"reduced order {d.reduction.order} of {d.reduction.full_order}. Checks on the "
        "identified plant over the declared latency window and the identified tolerance set "
        "(`design/check.txt`):",
        "",
        "```",
        *lines,
        "```",
    ]
    if m.failures:
        ctx.lines += ["", "Requirements missed:", *(f"- {f}" for f in m.failures)]
        raise StopError(
            f"the design misses {len(m.failures)} requirement(s): " + "; ".join(m.failures),
            "nothing armed; change the synthesis weights or the requirements in the platform "
            "file (or the rig), then resume with --from design",
        )
    ctrl = folder / "controller.yaml"
    written = write_design(d, ctrl, folder / "plants")
    ctx.artifacts.update(
        controller=str(ctrl),
        check=str(folder / "check.txt"),
        plant_undamped=str(next(p for p in written if p.name == "stewart_undamped.yaml")),
    )
    ctx.lines += ["", f"Every requirement met: wrote `design/{ctrl.name}`."]
