"""Step 6, arm carefully: the designed controller through the calibration window and the
soft start, then its output in steps (``defaults.ARM_SCALES``), with a short closed-loop
test at each.

At each step the controller's output is scaled (a copy of the controller file with its
output rows times the scale: the force the supervisor's output scale would give), the loop
arms through the calibration window and the soft start, and the simulated shaker drives
band-limited random base acceleration once ACTIVE. The measured transmissibility from
base z to payload z (H1 over ``SEGMENT_S`` Hann segments,
:func:`hilrt.tools.analysis.fits.h1_estimate`, fine enough for the resonance) is compared,
where its coherence is high, with the prediction: the sampled closed loop
(:func:`hilrt.rt.core.sampled.closed_loop`) of the identified rig and the scaled
controller. The step stops (the run already at 0 A) on

* saturation: any clipped tick (the supervisor latches FAULT after ``SATURATION_S``);
* a growing oscillation: the leg forces' RMS in the last third of the test above
  ``GROWTH_FACTOR`` times the middle third's, or the run ending in FAULT;
* a mismatch: the measured transmissibility more than ``tolerance_db`` from the predicted
  at any well-measured frequency of the band.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hilrt.rt.formats.channels import PLANT_BASE_Z, PLANT_PAYLOAD_Z
from hilrt.tools.bringup import defaults as df
from hilrt.tools.bringup import runs
from hilrt.tools.bringup.state import EXIT_SAFETY, StopError

SHAKER_DELAY_S = 0.2
"""The shaker starts this long after ACTIVE."""
MIN_COHERENCE = 0.9
SEGMENT_S = 4.0
"""H1 segment length, s: 0.25 Hz resolution, a third of the undamped resonance's half-power
bandwidth (coarser segments smear the peak and read it low)."""
GROWTH_FACTOR = 2.0


@dataclass(frozen=True)
class Settings:
    scales: tuple[float, ...] = df.ARM_SCALES
    test_s: float = df.ARM_TEST_S
    tolerance_db: float = df.ARM_TOLERANCE_DB
    shaker_rms_mps2: float = df.ARM_SHAKER_RMS_MPS2


def scaled(controller, scale: float):
    """The controller with its output (C, D rows) times ``scale``."""
    return dataclasses.replace(
        controller,
        C=controller.C * scale,
        D=controller.D * scale,
        name=f"{controller.name}_x{scale:g}",
        description=f"{controller.description} Output x{scale:g} (hilrt bringup arming step).",
    )


def predicted_transmissibility(plant, controller, f_hz, latency_ticks: float) -> np.ndarray:
    """Complex payload z / base z of the sampled closed loop at ``f_hz``."""
    from hilrt.rt.core.sampled import closed_loop
    from hilrt.tools.design.freqresp import points, response

    cl = closed_loop(plant, controller, delay_ticks=latency_ticks)
    H = response(
        cl.A,
        cl.B[:, [PLANT_BASE_Z]],
        cl.C[[PLANT_PAYLOAD_Z]],
        cl.D[[PLANT_PAYLOAD_Z]][:, [PLANT_BASE_Z]],
        points(f_hz, controller.sample_time_s),
    )
    return H[0, 0]


@dataclass
class StepTest:
    scale: float
    run: runs.Run
    f_hz: np.ndarray
    measured_db: np.ndarray
    predicted_db: np.ndarray
    used: np.ndarray
    worst_db: float
    worst_hz: float
    growth: float
    peak_current_a: float


def _growth(log, start_s: float) -> float:
    """RMS of the leg forces in the last third of the test over the middle third's."""
    t = log.t_s
    f = log.ticks["force_cmd_n"][t >= start_s]
    n = len(f) // 3
    if n < 2:
        return float("nan")
    mid, last = f[n : 2 * n], f[2 * n :]
    return float(np.sqrt(np.mean(last**2)) / max(np.sqrt(np.mean(mid**2)), 1e-12))


def test_at(ctx, s: Settings, controller_file, plant, band_hz, latency: float, scale: float):
    from hilrt.rt.formats.ssfile import dump_controller
    from hilrt.rt.formats.yamlio import atomic_write_text
    from hilrt.tools.analysis.fits import h1_estimate
    from hilrt.tools.analysis.runlog import load_run

    ctrl = scaled(controller_file, scale)
    path = ctx.out / "arm" / f"controller_x{scale:g}.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, dump_controller(ctrl))
    cfg = runs.step_config(ctx.base, path)
    runs.set_armed(cfg, True)
    start = runs.active_from_s(cfg) + SHAKER_DELAY_S
    lo, hi = band_hz
    runs.set_shaker(
        cfg,
        {
            "type": "random",
            "f0_hz": lo,
            "f1_hz": hi,
            "rms_mps2": s.shaker_rms_mps2,
            "start_s": start,
        },
    )
    run = runs.run(ctx.out, f"arm_x{scale:g}", cfg, start + s.test_s)
    log = load_run(run.log, progress=False)
    keep = log.t_s >= start + 0.5  # the shaker's start transient left out
    base_z, payload_z = log.ticks["base_accel_mps2"][keep, 2], log.ticks["payload_accel_mps2"][keep]
    fs = 1.0 / log.period_s
    est = h1_estimate(base_z, payload_z, fs, nperseg=round(SEGMENT_S * fs), source=str(run.log))
    f = est.freq_hz
    band = (f >= lo) & (f <= hi)
    meas = 20 * np.log10(np.abs(est.h[:, 2]) + 1e-300)
    pred = 20 * np.log10(np.abs(predicted_transmissibility(plant, ctrl, f, latency)) + 1e-300)
    used = band & (est.coherence[:, 2] >= MIN_COHERENCE)
    dev = np.where(used, np.abs(meas - pred), 0.0)
    k = int(np.argmax(dev))
    return StepTest(
        scale,
        run,
        f,
        meas,
        pred,
        used,
        float(dev[k]) if used.any() else float("nan"),
        float(f[k]),
        _growth(log, start),
        float(np.max(np.abs(log.ticks["current_cmd_a"]))),
    )


def arm_step(ctx, s: Settings) -> None:
    from hilrt.rt.formats.ssfile import load_controller, load_plant
    from hilrt.rt.formats.yamlio import load_yaml_mapping
    from hilrt.tools.design.synthesis import parse_settings

    controller = load_controller(ctx.state.artifact("design", "controller"))
    plant = load_plant(ctx.state.artifact("fit", "rig_plant"))
    platform = ctx.state.artifact("fit", "platform")
    band = parse_settings(load_yaml_mapping(platform), str(platform)).band_hz
    latency = float(ctx.state.figure("design", "nominal_latency_ticks"))
    ctx.lines += [
        f"Each step: calibration window {runs.CALIBRATE_S:g} s at 0 A, soft start "
        f"{runs.RAMP_S:g} s, then {s.test_s:g} s of random base excitation "
        f"({s.shaker_rms_mps2:g} m/s^2 RMS, {band[0]:g}-{band[1]:g} Hz). Measured payload z / "
        f"base z (H1, coherence >= {MIN_COHERENCE:g}) against the sampled closed loop of the "
        f"identified rig; tolerance {s.tolerance_db:g} dB.",
        "",
        "| output scale | worst deviation | at | peak current | force RMS growth | run |",
        "|---:|---:|---:|---:|---:|---|",
    ]
    tests = []
    for scale in s.scales:
        ctx.say(f"arming: output x{scale:g}")
        t = test_at(ctx, s, controller, plant, band, latency, scale)
        tests.append(t)
        r = t.run.result
        ctx.lines.append(
            f"| {scale:g} | {t.worst_db:.2f} dB | {t.worst_hz:.1f} Hz | {t.peak_current_a:.3f} A "
            f"| x{t.growth:.2f} | {r.final_state}, {r.stop_name} |"
        )
        ctx.figures[f"x{scale:g}"] = {
            "worst_deviation_db": t.worst_db,
            "at_hz": t.worst_hz,
            "peak_current_a": t.peak_current_a,
            "growth": t.growth,
        }
        if t.run.saturated_legs or r.final_state == "FAULT":
            legs = ", ".join(f"leg {i}" for i in t.run.saturated_legs) or "none"
            _plot(ctx, tests)
            raise StopError(
                f"at output x{scale:g}: "
                + (f"saturation (clipped: {legs})" if t.run.saturated_legs else "")
                + (f"; FAULT latched ({r.fault_cause})" if r.final_state == "FAULT" else ""),
                "the loop drew more current than predicted: re-identify (--from identify) "
                "or lower the design's gain",
                EXIT_SAFETY,
            )
        if not t.growth <= GROWTH_FACTOR:
            _plot(ctx, tests)
            raise StopError(
                f"at output x{scale:g}: growing oscillation (leg-force RMS x{t.growth:.2f} "
                f"from the middle to the last third of the test, limit x{GROWTH_FACTOR:g})",
                "the loop is near instability on this rig: re-identify (--from identify)",
                EXIT_SAFETY,
            )
        if not t.worst_db <= s.tolerance_db:
            _plot(ctx, tests)
            raise StopError(
                f"at output x{scale:g}: loop-response mismatch: measured payload z / base z "
                f"{t.worst_db:.2f} dB from the prediction at {t.worst_hz:.1f} Hz "
                f"(tolerance {s.tolerance_db:g} dB)",
                "the rig is not the identified model (k_M, latency, a sensor): "
                "re-identify (--from identify)",
                EXIT_SAFETY,
            )
    ctx.artifacts["plot"] = str(_plot(ctx, tests))
    ctx.lines += [
        "",
        "Every step within tolerance: armed at full output. Plot: `arm/transmissibility.png`.",
    ]


def _plot(ctx, tests: list[StepTest]) -> Path:
    from hilrt.tools.analysis.plots import new_figure, save_figure

    fig = new_figure(8, 4.5)
    ax = fig.add_subplot()
    for i, t in enumerate(tests):
        colour = f"C{i}"
        lo, hi = (t.f_hz[t.used].min(), t.f_hz[t.used].max()) if t.used.any() else (1, 1e3)
        band = (t.f_hz >= 0.5 * lo) & (t.f_hz <= 1.5 * hi)
        ax.semilogx(
            t.f_hz[band],
            t.measured_db[band],
            "-",
            color=colour,
            lw=0.8,
            label=f"x{t.scale:g} measured",
        )
        ax.semilogx(
            t.f_hz[band],
            t.predicted_db[band],
            "--",
            color=colour,
            lw=1.2,
            label=f"x{t.scale:g} predicted",
        )
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("payload z / base z (dB)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("closed-loop transmissibility at each output scale")
    path = ctx.out / "arm" / "transmissibility.png"
    save_figure(fig, path)
    return path
