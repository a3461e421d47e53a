"""Steps 3 and 4: open-loop identification at a safe amplitude, then the fit.

Step 3 runs the loop with an open-loop multisine test force on the legs (the controller
not run; docs/identification.md) and, on a simulated rig, band-limited random base
excitation so that the accelerometer sensitivities are identifiable. The test force's
peak is ``current_fraction`` of the amplifier limit through the controller file's k_M (the
runtime refuses more). It stops on any saturated tick, on coherence too low to fit
(saying what to change) and on a rig whose response is far from the prior model (the
prior platform's fit to the measured FRF below ``min_prior_fit_percent``).

Step 4 writes what `hilrt identify` writes (:mod:`hilrt.tools.identification.output`: the
identified platform with its tolerances, plant files, FRF and parameter CSV, plots, its
report) and one table of what changed against the prior platform.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hilrt.tools.bringup import defaults as df
from hilrt.tools.bringup import runs
from hilrt.tools.bringup.state import EXIT_SAFETY, StopError

F0_HZ, F1_HZ, PERIOD_S = 2.0, 200.0, 4.0
DAMPING = "undamped"


@dataclass(frozen=True)
class Settings:
    current_fraction: float = df.ID_CURRENT_FRACTION
    duration_s: float = df.ID_DURATION_S
    base_rms_mps2: float = df.ID_BASE_RMS_MPS2
    min_coherence: float = df.ID_MIN_COHERENCE
    min_prior_fit_percent: float = df.ID_MIN_PRIOR_FIT_PERCENT
    damping: str = DAMPING
    mode: str = "open_loop"
    """open_loop (the controller not run) or closed_loop (the run config's controller on,
    the test force added to its output: docs/identification.md)."""


def amplifier(controller: Path):
    """(k_M N/A, current limit A) of the controller file the runtime converts with."""
    from hilrt.rt.formats.ssfile import load_controller

    sat = load_controller(controller).saturation
    if sat is None:
        from hilrt.rt.errors import InputError

        raise InputError(controller, "saturation", "needed: k_M and the current limit")
    return sat.force_constant_n_per_a, sat.current_limit_a


def run_identification(ctx, s: Settings) -> tuple[runs.Run, float]:
    """The identification run; (run, test-force amplitude N)."""
    ctrl = ctx.base.controller
    if ctrl is None:
        from hilrt.rt.errors import InputError

        raise InputError(ctx.base.path, "controller", "needed: its amplifier facts bound the test")
    k_m, limit = amplifier(ctrl)
    amplitude_n = s.current_fraction * limit * k_m
    cfg = runs.step_config(ctx.base, ctrl)
    runs.set_armed(cfg, True)
    start = runs.active_from_s(cfg)
    cfg["identification"] = {
        "signal": "multisine",
        "mode": s.mode,
        "amplitude_n": float(amplitude_n),
        "f0_hz": F0_HZ,
        "f1_hz": min(F1_HZ, 0.4 * ctx.base.rate_hz),
        "period_s": PERIOD_S,
        "start_s": start,
        "current_fraction": s.current_fraction,
    }
    shaker = runs.set_shaker(
        cfg,
        {
            "type": "random",
            "f0_hz": 1.0,
            "f1_hz": 300.0,
            "rms_mps2": s.base_rms_mps2,
            "start_s": start,
        }
        if s.base_rms_mps2 > 0
        else None,
    )
    ctx.say(
        f"identification: {s.mode.replace('_', '-')} multisine {F0_HZ:g}-"
        f"{cfg['identification']['f1_hz']:g} Hz, "
        f"{amplitude_n:.3g} N peak per leg = {s.current_fraction:g} x {limit:g} A at "
        f"k_M {k_m:g} N/A, {s.duration_s:g} s"
        + ("" if shaker else "; start the shaker (random, ~0.2 m/s^2 RMS) when ACTIVE")
    )
    return runs.run(ctx.out, "identify", cfg, start + s.duration_s), amplitude_n


def identify_step(ctx, s: Settings) -> None:
    """Step 3 (module docstring)."""
    from hilrt.tools.identification.identify import (
        DEFAULT_SETTLE_S,
        estimate,
        load_records,
    )

    run, amplitude_n = run_identification(ctx, s)
    ctx.lines += [f"Run: {run.describe()}.", ""]
    r = run.result
    fault = f"; FAULT latched ({r.fault_cause}), 0 A from then on" if r.fault_cause else ""
    if run.saturated_legs:
        legs = ", ".join(f"leg {i}" for i in run.saturated_legs)
        raise StopError(
            f"saturation during identification: {legs} clipped "
            f"({', '.join(str(n) for n in r.saturations)} ticks per leg){fault}",
            f"lower --id-fraction (now {s.current_fraction:g})"
            + (" or the base excitation (--id-base-rms)" if s.mode == "closed_loop" else "")
            + "; the current must stay below the amplifier limit",
            EXIT_SAFETY,
        )
    if r.final_state == "FAULT":
        raise StopError(
            f"the identification run faulted ({r.fault_cause}); 0 A from that tick",
            "see the log's events; fix the cause and resume with --from identify",
            EXIT_SAFETY,
        )
    est = estimate(load_records(run.log, DEFAULT_SETTLE_S))
    coh = est.coherence
    med = float(np.median(coh))
    worst = int(np.argmin(np.median(coh, axis=0))) + 1
    ctx.figures.update(coherence_median=med, amplitude_n=float(amplitude_n))
    ctx.lines += [
        f"Test force {amplitude_n:.3g} N peak per leg ({s.current_fraction:g} x the current "
        f"limit); no tick saturated.",
        f"Multiple coherence: median {med:.3f} (5th percentile {np.percentile(coh, 5):.3f}; "
        f"lowest leg {worst}), required median >= {s.min_coherence:g}.",
    ]
    if not med >= s.min_coherence:
        more = min(1.0, 2 * s.current_fraction)
        raise StopError(
            f"coherence too low to fit: median {med:.2f} < {s.min_coherence:g} "
            f"(lowest on leg {worst})",
            f"raise the test amplitude (--id-fraction {more:g}) or the run length "
            f"(--id-duration {2 * s.duration_s:g}); look for noise, a loose sensor or "
            "rattling joints on that leg",
        )
    result = _identify(run.log, ctx.platform, s.damping)
    prior_fit = float(result.physical.prior_fit_percent)
    ctx.figures["prior_fit_percent"] = prior_fit
    ctx.lines.append(
        f"Prior model's fit to the measured FRF: {prior_fit:.1f} % "
        f"(required >= {s.min_prior_fit_percent:g} %)."
    )
    if not prior_fit >= s.min_prior_fit_percent:
        raise StopError(
            f"the rig's response is far from the prior model: the prior platform fits the "
            f"measured FRF to {prior_fit:.1f} % < {s.min_prior_fit_percent:g} %",
            "check the wiring (leg order, signs), the payload and the platform file before "
            "identifying again",
        )
    ctx.artifacts.update(log=str(run.log))


def _identify(log: Path, platform_path, damping: str):
    """``hilrt identify``'s result for one identification log against the prior platform
    (``damping`` the passive set it assumes), whatever its coherence (step 3 judges it)."""
    from hilrt.tools.design.platform import load_platform
    from hilrt.tools.identification.identify import identify

    platform = load_platform(platform_path)
    return identify([str(log)], platform, platform.damping_n_s_per_m[damping], min_coherence=0.0)


def fit_step(ctx, s: Settings) -> None:
    """Step 4 (module docstring)."""
    from hilrt.rt.formats.yamlio import atomic_write_text, load_yaml_mapping
    from hilrt.tools.design.platform import load_platform
    from hilrt.tools.identification import output

    # the identification again from step 3's log (deterministic: the same result), so that
    # nothing but the log is carried between the steps
    result = _identify(ctx.state.artifact("identify", "log"), ctx.platform, s.damping)
    prior = Path(ctx.platform)
    platform = load_platform(prior)
    out = ctx.out / "identified"
    entries = output.tolerance_entries(result, load_yaml_mapping(prior), prior, s.damping)
    paths = output.write_outputs(result, platform, prior, s.damping, out, entries)
    check = ["Checked in the bring-up's design step on the identified plant (report.md)."]
    paths["report"] = out / "report.md"
    atomic_write_text(paths["report"], output.report_md(result, paths, check, entries))
    ph = result.physical
    ctx.figures.update(
        fit_percent=float(ph.fit_percent),
        prior_fit_percent=float(ph.prior_fit_percent),
        blackbox_fit_percent=float(result.blackbox.fit_percent),
    )
    ctx.artifacts.update(
        platform=str(paths["platform"]),
        plant_undamped=str(paths["plant_undamped"]),
        rig_plant=str(paths["rig_plant"]),
        report=str(paths["report"]),
    )
    ctx.lines += [
        f"Physical fit {ph.fit_percent:.1f} % (prior {ph.prior_fit_percent:.1f} %), black box "
        f"order {result.blackbox.order} {result.blackbox.fit_percent:.1f} %. Files as "
        f"`hilrt identify` writes them: `{out.name}/` (its `report.md`, "
        "`identified_platform.yaml`, `plants/`, plots).",
        "",
        *change_table(output.parameter_rows(result)),
        "",
        *output.tolerance_lines(entries),
    ]


def change_table(rows) -> list[str]:
    """What changed against the prior platform: one row per identified parameter."""
    lines = [
        "| parameter | prior | identified | change | 1 sigma | unit |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for name, prior, ident, std, unit in rows:
        if unit == "m":  # a position: its shift
            change = f"{1e3 * (ident - prior):+.2f} mm"
        elif prior != 0:
            change = f"{100 * (ident / prior - 1):+.1f} %"
        else:
            change = f"{ident - prior:+.3g} {unit}"
        lines.append(f"| {name} | {prior:.5g} | {ident:.5g} | {change} | {std:.2g} | {unit} |")
    return lines
