"""Step 7, verify and hand over: a swept sine on the rig with the controller off (0 A,
disarmed) and on (armed through the calibration window and the soft start); the measured
z reduction (open-loop minus closed-loop peak magnification of payload z over base z, as
`hilrt experiment` measures it, :func:`hilrt.tools.analysis.report.analyze_log`) against
the design's prediction on the identified plant. Within ``tolerance_db`` the bring-up
writes the service's run config (``DIR/service.yaml``: the user's run config with the new
controller, arming through the calibration window and the soft start); beyond it, it stops.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import yaml

from hilrt.tools.bringup import defaults as df
from hilrt.tools.bringup import runs
from hilrt.tools.bringup.state import StopError

START_DELAY_S = 0.5
TAIL_S = 0.5


@dataclass(frozen=True)
class Settings:
    sweep_s: float = df.VERIFY_SWEEP_S
    amplitude_mps2: float = df.VERIFY_AMPLITUDE_MPS2
    tolerance_db: float = df.VERIFY_TOLERANCE_DB


def _sweep_run(ctx, s: Settings, name: str, controller, band_hz):
    from hilrt.rt.formats.channels import AXES
    from hilrt.tools.analysis.fits import find_resonance
    from hilrt.tools.analysis.report import analyze_log
    from hilrt.tools.analysis.runlog import load_run

    cfg = runs.step_config(ctx.base, controller)
    runs.set_armed(cfg, controller is not None)
    start = runs.active_from_s(cfg) + START_DELAY_S
    if controller is None:  # the same start as the armed run: the same sweep samples
        start = runs.CALIBRATE_S + runs.RAMP_S + START_DELAY_S
    runs.set_shaker(
        cfg,
        {
            "type": "sweep",
            "f0_hz": band_hz[0],
            "f1_hz": band_hz[1],
            "law": "log",
            "amplitude_mps2": s.amplitude_mps2,
            "duration_s": s.sweep_s,
            "end": "hold",
            "start_s": start,
        },
    )
    run = runs.run(ctx.out, name, cfg, start + s.sweep_s + TAIL_S)
    log = load_run(run.log, progress=False)
    # the resolution check for z alone: the horizontal modes (z-coupled only through the
    # CoM offset) are sharper than the vertical one and are not what is verified here
    rep = analyze_log(log, kind="sweep", check_resolution=False)
    z = find_resonance(rep.curves, AXES.index("z"), check_resolution=True, source=log.path)
    return run, rep, z


def service_config(base, controller) -> dict:
    """The user's run config with the new controller, arming through the calibration
    window and the soft start (whether it starts armed stays the user's choice)."""
    cfg = copy.deepcopy(base.data)
    cfg["controller"] = str(controller)
    sup = dict(cfg.get("supervisor") or {"start": "disarmed"})
    sup["calibrate_s"] = max(float(sup.get("calibrate_s", 0.0)), runs.CALIBRATE_S)
    sup["ramp_s"] = max(float(sup.get("ramp_s", 0.0)), runs.RAMP_S)
    cfg["supervisor"] = sup
    return cfg


def verify_step(ctx, s: Settings) -> None:
    from hilrt.rt.formats.runconfig import load_run_config
    from hilrt.rt.formats.yamlio import atomic_write_text, load_yaml_mapping
    from hilrt.tools.analysis.plots import overlay_curves
    from hilrt.tools.design.synthesis import parse_settings

    controller = ctx.state.artifact("design", "controller")
    platform = ctx.state.artifact("fit", "platform")
    band = parse_settings(load_yaml_mapping(platform), str(platform)).band_hz
    predicted = float(ctx.state.figure("design", "z_reduction_db"))
    ctx.say(f"verify: {s.sweep_s:g} s sweep, controller off")
    open_run, open_rep, z_open = _sweep_run(ctx, s, "verify_open", None, band)
    ctx.say(f"verify: {s.sweep_s:g} s sweep, controller on")
    closed_run, closed_rep, z_closed = _sweep_run(ctx, s, "verify_closed", controller, band)
    measured = z_open.magnification_db - z_closed.magnification_db
    diff = measured - predicted
    within = abs(diff) <= s.tolerance_db
    (ctx.out / "verify").mkdir(parents=True, exist_ok=True)
    plot = ctx.out / "verify" / "sweeps.png"
    overlay_curves(
        [("controller off", open_rep.curves), ("controller on", closed_rep.curves)],
        plot,
        title="payload acceleration re base, the rig with the new controller off and on",
    )
    peak_a = float(closed_rep.currents.peak_a.max())
    ctx.figures.update(
        measured_z_reduction_db=float(measured),
        predicted_z_reduction_db=predicted,
        difference_db=float(diff),
        within=bool(within),
        open_peak_db=float(z_open.magnification_db),
        closed_peak_db=float(z_closed.magnification_db),
        peak_current_a=peak_a,
    )
    ctx.artifacts.update(plot=str(plot), open_log=str(open_run.log), closed_log=str(closed_run.log))
    ctx.lines += [
        f"Swept sine {band[0]:g}-{band[1]:g} Hz, {s.amplitude_mps2:g} m/s^2, {s.sweep_s:g} s.",
        f"Runs: {open_run.describe()}; {closed_run.describe()}.",
        "",
        "| | z peak magnification | at |",
        "|---|---:|---:|",
        f"| controller off | {z_open.magnification_db:.2f} dB | {z_open.freq_hz:.2f} Hz |",
        f"| controller on | {z_closed.magnification_db:.2f} dB | {z_closed.freq_hz:.2f} Hz |",
        "",
        f"**Measured z reduction {measured:.2f} dB, predicted {predicted:.2f} dB: "
        f"{diff:+.2f} dB, {'within' if within else 'NOT within'} {s.tolerance_db:g} dB.** "
        f"Peak leg current with the controller on: {peak_a:.3f} A. Plot: `verify/sweeps.png`.",
    ]
    if not within:
        raise StopError(
            f"measured z reduction {measured:.2f} dB is {diff:+.2f} dB from the predicted "
            f"{predicted:.2f} dB (tolerance {s.tolerance_db:g} dB)",
            "the identified model does not predict this rig well enough: re-identify "
            "(--from identify) with a longer run; no service config written",
        )
    service = ctx.out / "service.yaml"
    atomic_write_text(
        service, yaml.safe_dump(service_config(ctx.base, controller), sort_keys=False)
    )
    load_run_config(service)  # it must load as `hilrt run` loads it
    ctx.artifacts["service"] = str(service)
    ctx.lines += [
        "",
        f"Service run config: `service.yaml` (`hilrt run {service}`, or `hilrt install-service "
        f"--config {service}`).",
    ]
