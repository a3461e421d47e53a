"""The whole offline design: platform file -> plant files + checked discrete controller.

:func:`design` runs every step and every check and returns the files' contents without
writing anything; :func:`write_design` then writes them atomically. `hilrt synth` is a thin
CLI over these two.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hilrt.rt.core.sampled import closed_loop
from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import CONTROLLER_INPUTS, CONTROLLER_OUTPUTS
from hilrt.rt.formats.ssfile import (
    ControllerFile,
    PlantFile,
    Saturation,
    dump_controller,
    dump_plant,
    file_sha256,
)
from hilrt.rt.formats.yamlio import atomic_write_text, load_yaml_mapping
from hilrt.rt.paths import hilrt_version
from hilrt.tools.design.margins import (
    Margins,
    Requirements,
    Tolerances,
    compute_margins,
    offset_step,
    parse_requirements,
    parse_tolerances,
    sweep_figures,
)
from hilrt.tools.design.parallel import Runner
from hilrt.tools.design.platform import Platform, parse_platform
from hilrt.tools.design.stewart import build_plant, modal_frequencies_hz
from hilrt.tools.design.synthesis import (
    LoopFigures,
    Reduction,
    SynthesisSettings,
    check_rate,
    closed_loop_stable,
    continuous_closed_loop,
    discretize,
    fold_sensor_high_pass,
    generalized_plant,
    parse_settings,
    reduce_controller,
    residualize_fast,
    sampled_figures,
    synthesize,
    vertical_figures,
    with_input_delay,
)

STIFF_FACTOR = 100.0
"""Modes of the full-order K faster than this times the Nyquist rate (time constants below
1 % of a period) are residualized before the full-order checks."""
CURRENT_SEARCH_ORDERS = 3
"""Orders above the first that passes the structural checks tried for the leg-current
requirements (sweep peak, offset step) before that first one is taken (and the margins
then name the requirement it misses)."""
MAX_PEAK_DEVIATION_DB = 1.0
"""Reduced vs full-order controller: peak magnification per axis may differ by at most this."""

# Tables 2-4 of the paper: (resonance Hz, amplitude m/s^2, magnification dB) per axis x, y, z.
PAPER_TABLES = {
    "undamped": ((14.524, 2.000, 12.041), (14.524, 2.539, 14.114), (14.562, 10.878, 26.752)),
    "passive": ((14.117, 0.916, 5.259), (14.905, 0.815, 4.244), (14.905, 3.854, 17.739)),
    "hinf": ((15.375, 0.253, -5.917), (11.650, 0.442, -1.071), (15.576, 2.502, 13.986)),
}


@dataclass
class Design:
    """Everything `hilrt synth` computes, before anything is written."""

    platform: Platform
    settings: SynthesisSettings
    plants: dict[str, PlantFile]
    plant_texts: dict[str, str]
    controller: ControllerFile
    controller_text: str
    gamma: float
    reduction: Reduction
    figures: dict[str, LoopFigures]
    """undamped, passive (open loop), hinf_full, hinf (reduced, continuous), hinf_discrete."""
    peak_current_a: float
    vertical_mode_hz: float
    margins: Margins
    requirements: Requirements
    tolerances: Tolerances


def _plants(platform: Platform, src: str, platform_sha: str):
    """The undamped and passive plant files of ``platform`` and their texts."""
    prov = {
        "platform_file": Path(src).name,
        "platform_sha256": platform_sha,
        "hilrt_version": hilrt_version(),
    }
    plants = {k: build_plant(platform, k, prov) for k in ("undamped", "passive")}
    return plants, {k: dump_plant(p) for k, p in plants.items()}


def plant_design(platform_path: str | Path) -> dict[str, str]:
    """The plant files' texts of a platform file ({'undamped': ..., 'passive': ...}), no
    synthesis: the model of :func:`design` alone. Writes nothing."""
    src = str(platform_path)
    platform = parse_platform(load_yaml_mapping(platform_path), src)
    return _plants(platform, src, file_sha256(platform_path))[1]


def write_plants(plant_texts: dict[str, str], plants_dir: str | Path) -> list[Path]:
    """Write the plant files (stewart_<damping>.yaml), each atomically."""
    written = []
    for k, text in plant_texts.items():
        path = Path(plants_dir) / f"stewart_{k}.yaml"
        atomic_write_text(path, text)
        written.append(path)
    return written


def _hash_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _final(matrices, sens, ts: float, platform: Platform) -> ControllerFile:
    """The controller file of discrete (A, B, C, D) for calibrated readings: each reading
    divided by its accelerometer sensitivity, the platform's saturation."""
    Ad, Bd, Cd, Dd = matrices
    return ControllerFile(
        Ad,
        Bd / sens,
        Cd,
        Dd / sens,
        CONTROLLER_INPUTS,
        CONTROLLER_OUTPUTS,
        sample_time_s=ts,
        saturation=Saturation(platform.current_limit_a, platform.force_constant_n_per_a),
    )


def _current_miss(plant, ctrl, settings, req: Requirements, km: float) -> str | None:
    """The leg-current requirements one reduced order can be judged on at once, at the
    nominal latency: the sweep's nominal peak and a sensor offset step. The reason it
    misses one, or None."""
    limit = ctrl.saturation.current_limit_a
    _, rho, current = sweep_figures(plant, ctrl, settings.band_hz, settings.latency_ticks)
    if rho >= 1.0:
        return "the sampled loop is unstable"
    if current > req.peak_current_nominal_fraction * limit:
        return f"peak leg current {current:.3f} A in the sweep"
    step = offset_step(plant, ctrl, settings.latency_ticks, req.offset_mps2, km)
    if step.peak_a > req.offset_step_current_fraction * limit:
        return f"sensor offset step {step.peak_a:.3f} A"
    return None


def _check_reduced(plant, design_plant, red: Reduction, ts, settings, full: LoopFigures):
    """Checks of one reduced order; (discrete matrices, figures) or a reason string.

    The continuous checks use ``design_plant`` (the plant with the synthesis's delay
    model), the sampled ones the plant itself with the loop's nominal latency.
    """
    Acl = continuous_closed_loop(design_plant, red.A, red.B, red.C, red.D)[0]
    if not closed_loop_stable(Acl):
        return "the reduced continuous loop is unstable"
    Ad, Bd, Cd, Dd = discretize(
        red.A, red.B, red.C, red.D, ts, settings.discretization, settings.prewarp_hz
    )
    if Ad.size and np.max(np.abs(np.linalg.eigvals(Ad))) >= 1.0:
        return "the discrete controller is unstable"
    if settings.sensor_high_pass_hz is not None:
        Ad, Bd, Cd, Dd = fold_sensor_high_pass(
            Ad,
            Bd,
            Cd,
            Dd,
            ts,
            settings.sensor_high_pass_hz,
            settings.discretization,
            settings.prewarp_hz,
        )
    Cd, Dd = Cd / settings.backoff, Dd / settings.backoff
    ctrl = ControllerFile(Ad, Bd, Cd, Dd, CONTROLLER_INPUTS, CONTROLLER_OUTPUTS, sample_time_s=ts)
    sampled = closed_loop(plant, ctrl, delay_ticks=settings.latency_ticks)
    if not closed_loop_stable(sampled.A, ts):
        return "the sampled loop with the plant is unstable"
    red_fig = vertical_figures(design_plant, (red.A, red.B, red.C, red.D), settings.band_hz, True)
    disc_fig = sampled_figures(sampled, settings.band_hz, ts)
    dev = max(
        abs(a - b) for a, b in zip(red_fig.magnification_db(), full.magnification_db(), strict=True)
    )
    if dev > MAX_PEAK_DEVIATION_DB:
        return f"the reduced controller's peak magnification deviates {dev:.2f} dB from full order"
    return (Ad, Bd, Cd, Dd), red_fig, disc_fig


def design(
    platform_path: str | Path,
    rate_hz: float | None = None,
    order: int | None = None,
    progress: Callable[[str], None] = lambda s: None,
    weights: str = "file",
    robustness: bool = True,
    runner: Runner | None = None,
) -> Design:
    """Run model, synthesis, reduction, discretization and checks. Writes nothing.

    ``weights``: 'file' (synthesis.weights) or 'paper' (synthesis.paper_weights). The
    margins (:mod:`hilrt.tools.design.margins`, with the tolerance sweep unless ``robustness``
    is False) are computed on the final controller; ``Design.margins.failures`` lists
    the requirements it misses (the CLI refuses to write it then).
    """
    src = str(platform_path)
    data = load_yaml_mapping(platform_path)
    platform = parse_platform(data, src)
    settings = parse_settings(data, src).with_weights(weights, src)
    requirements = parse_requirements(data, src)
    tolerances = parse_tolerances(data, src)
    if rate_hz is not None:
        settings = replace(settings, rate_hz=float(rate_hz))
        check_rate(settings.rate_hz, settings.band_hz, None, "--rate")
    else:
        check_rate(settings.rate_hz, settings.band_hz, src, "synthesis.rate_hz")
    if order is not None:
        settings = replace(settings, order=order)
    settings = settings.at_rate()
    ts = 1.0 / settings.rate_hz
    platform_sha = file_sha256(platform_path)
    plants, plant_texts = _plants(platform, src, platform_sha)
    undamped = plants["undamped"]
    # platform/3 accelerometer sensitivities are a calibration: the controller divides each
    # reading by s_i, so the synthesis and its checks before that see calibrated readings.
    sens = platform.accel_sensitivity
    calibrated = build_plant(replace(platform, accel_sensitivity=np.ones(6)), "undamped")

    delay_s = ts * (1.0 + (settings.latency_ticks if settings.design_for_latency else 0.0))
    P = generalized_plant(platform, calibrated, settings, delay_s=delay_s)
    design_plant = with_input_delay(calibrated, delay_s)  # the model the synthesis saw
    if settings.order is not None and settings.order > P.nstates:  # hinfsyn's K has P's order
        raise InputError(
            None if order is not None else src,
            "--order" if order is not None else "synthesis.order",
            f"order {settings.order} is larger than the full order {P.nstates}",
        )
    t0 = time.monotonic()
    progress("H-infinity synthesis (python-control hinfsyn) ...")
    K, gamma = synthesize(P, src)
    progress(f"  gamma = {gamma:.4f}, full order {K.nstates} ({time.monotonic() - t0:.1f} s)")

    fast_limit = math.pi * settings.rate_hz  # the loop's Nyquist rate, rad/s
    # The full-order loop without hinfsyn's numerically infinite modes (up to 1e12 rad/s):
    # with them the closed loop's eigenvalues are noise (at 10 kHz: +0.33 1/s, "unstable").
    Kf = residualize_fast(K, STIFF_FACTOR * fast_limit)
    Acl = continuous_closed_loop(design_plant, *Kf)[0]
    if not closed_loop_stable(Acl):
        raise InputError(src, "synthesis.weights", "the full-order H-infinity loop is unstable")
    full_fig = vertical_figures(design_plant, Kf, settings.band_hz, True)

    probe = None
    if settings.order is None:  # all stable modes kept: the HSVs and the unstable count
        with warnings.catch_warnings():  # slycot: "order greater than a minimal realization"
            warnings.simplefilter("ignore")
            probe = reduce_controller(K, K.nstates, fast_limit)
    max_order = K.nstates - (probe.residualized_fast_modes if probe else 0)
    if settings.order is not None:
        candidates = [settings.order]
    else:  # start where the balanced-truncation error bound 2 * sum(tail HSV) is 5 % of HSV 1
        hsv = probe.hankel_singular_values
        tail = 2 * (np.sum(hsv) - np.cumsum(hsv))
        first = int(np.argmax(tail <= 0.05 * hsv[0])) + 1 + probe.unstable_modes
        candidates = range(min(first, max_order), max_order + 1)
    t1 = time.monotonic()
    progress("Order reduction (Hankel singular values, balanced truncation) and checks ...")
    reasons = {}
    km = platform.force_constant_n_per_a
    chosen = None  # (red, result) of the order taken
    for r in candidates:
        if chosen is not None and r > chosen[0].order + CURRENT_SEARCH_ORDERS:
            break
        try:
            red = reduce_controller(K, r, fast_limit)
        except (ValueError, ArithmeticError) as exc:
            reasons[r] = str(exc)
            continue
        result = _check_reduced(calibrated, design_plant, red, ts, settings, full_fig)
        if isinstance(result, str):
            reasons[r] = result
            continue
        miss = _current_miss(
            undamped, _final(result[0], sens, ts, platform), settings, requirements, km
        )
        if chosen is None:
            chosen = (red, result)
        if miss is None:
            chosen = (red, result)
            break
        reasons[r] = miss
        progress(f"  order {r}: {miss}")
    if chosen is not None:
        red, ((Ad, Bd, Cd, Dd), red_fig, disc_fig) = chosen
    else:
        last = max(reasons) if reasons else None
        where = "--order" if order is not None else "synthesis.order"
        raise InputError(
            src if order is None else None,
            where,
            f"no reduced order passes the checks (order {last}: {reasons.get(last)})",
        )
    progress(f"  order {red.order} of {K.nstates} ({time.monotonic() - t1:.1f} s)")

    figures = {}
    for k, p in plants.items():
        figures[k] = vertical_figures(p, None, settings.band_hz)
    figures.update(hinf_full=full_fig, hinf=red_fig, hinf_discrete=disc_fig)
    t2 = time.monotonic()
    progress("Margins on the sampled loop" + (" and tolerance sweep ..." if robustness else " ..."))
    final = _final((Ad, Bd, Cd, Dd), sens, ts, platform)
    margins = compute_margins(
        undamped,
        final,
        band_hz=settings.band_hz,
        requirements=requirements,
        nominal_latency_ticks=settings.latency_ticks,
        latency_window_ticks=settings.latency_window,
        platform=platform if robustness else None,
        tolerances=tolerances if robustness else None,
        runner=runner,
    )
    progress(f"  ({time.monotonic() - t2:.1f} s)")
    peak_current = margins.peak_current_a

    name = f"hinf_{settings.rate_hz / 1000:g}khz"
    if settings.weights_name != "file":
        name += f"_{settings.weights_name}"
    now = _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()
    provenance = {
        "generated_by": "hilrt synth",
        "created_utc": now,
        "hilrt_version": hilrt_version(),
        "platform_file": Path(src).name,
        "platform_sha256": platform_sha,
        "plant_file": "stewart_undamped.yaml",
        "plant_sha256": _hash_text(plant_texts["undamped"]),
        "gamma": gamma,
        "weights": settings.provenance(),
        "generalized_plant": "eq. 31: w = payload wrench (Wd), n = sensor noise (Wn), u = leg "
        "forces; z1 = W1 * payload task-space acceleration, z2 = Wu * u, y = H_p^T a + Wn n",
        "full_order": int(K.nstates),
        "residualized_fast_modes": int(red.residualized_fast_modes),
        "unstable_modes_kept": int(red.unstable_modes),
        "reduced_order": int(red.order),
        "hankel_singular_values": [float(v) for v in red.hankel_singular_values],
        "discretization": {
            "method": settings.discretization,
            "sample_time_s": ts,
            **({"prewarp_hz": settings.prewarp_hz} if settings.discretization == "tustin" else {}),
        },
        "sensor_high_pass_hz": settings.sensor_high_pass_hz,
        "gain_backoff": settings.backoff,
        "nominal_latency_ticks": settings.latency_ticks,
        "design_delay_s": delay_s,
        "checks": {
            "peak_magnification_db_full": full_fig.magnification_db(),
            "peak_magnification_db_discrete": disc_fig.magnification_db(),
            "peak_leg_current_a_at_0p5_mps2": peak_current,
        },
        "margins": margins.provenance(),
        "requirements": dataclasses.asdict(requirements),
        "tolerances": tolerances.as_dict(),
    }
    controller = dataclasses.replace(
        final,
        name=name,
        description=f"H-infinity isolation controller for {platform.name}, order {Ad.shape[0]}, "
        f"{settings.rate_hz:g} Hz, u = leg forces [N] from y = leg accelerations [m/s^2].",
        provenance=provenance,
    )
    return Design(
        platform=platform,
        settings=settings,
        plants=plants,
        plant_texts=plant_texts,
        controller=controller,
        controller_text=dump_controller(controller),
        gamma=gamma,
        reduction=red,
        figures=figures,
        peak_current_a=peak_current,
        vertical_mode_hz=float(_vertical_mode_hz(undamped)),
        margins=margins,
        requirements=requirements,
        tolerances=tolerances,
    )


def _vertical_mode_hz(plant: PlantFile) -> float:
    """The mode that dominates the payload z response to base z (its peak frequency)."""
    freqs = modal_frequencies_hz(plant.A)
    from hilrt.rt.formats.channels import PLANT_BASE_Z, PLANT_PAYLOAD_Z
    from hilrt.tools.design.freqresp import peak

    pk = peak(plant.A, plant.B, plant.C, plant.D, PLANT_PAYLOAD_Z, PLANT_BASE_Z, 1.0, 200.0)
    return float(freqs[np.argmin(np.abs(freqs - pk.frequency_hz))])


def write_design(
    d: Design, controller_path: str | Path, plants_dir: str | Path, *, override: bool = False
) -> list[Path]:
    """Write the two plant files and the controller file, each atomically.

    A design that misses a requirement (``d.margins.failures``) is written only with
    ``override``, and then its provenance says so (``requirements_overridden``).
    """
    if d.margins.failures and not override:
        raise ValueError("the design misses requirements: " + "; ".join(d.margins.failures))
    if d.margins.failures:
        prov = dict(d.controller.provenance, requirements_overridden=list(d.margins.failures))
        d.controller = dataclasses.replace(d.controller, provenance=prov)
        d.controller_text = dump_controller(d.controller)
    written = write_plants(d.plant_texts, plants_dir)
    atomic_write_text(controller_path, d.controller_text)
    written.append(Path(controller_path))
    return written
