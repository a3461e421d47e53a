"""`hilrt check`: the design's margin checks on any controller file (:func:`check`).

The same checks as `hilrt synth` (:mod:`hilrt.tools.design.margins`): stability, uniform gain
margin up and down, disk margin, latency tolerance, sensor-offset current, z reduction
and the tolerance sweep over the platform file's ``tolerances:``, compared with its
``requirements:``.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from hilrt.rt.errors import InputError
from hilrt.rt.formats.ssfile import load_controller, load_plant, tick_cost
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.paths import PLANTS_DIR, PLATFORM_FILE
from hilrt.tools.design.margins import compute_margins, parse_requirements, parse_tolerances, table
from hilrt.tools.design.parallel import Runner, check_jobs
from hilrt.tools.design.platform import parse_platform
from hilrt.tools.design.stewart import for_controller_k_m
from hilrt.tools.design.synthesis import parse_settings


def nominal_latency(controller, settings, given: float | None) -> float:
    """--latency-ticks, else the controller's recorded nominal, else the platform's by rate."""
    if given is not None:
        return given
    recorded = (controller.provenance or {}).get("margins", {})
    if isinstance(recorded, dict) and "nominal_latency_ticks" in recorded:
        return float(recorded["nominal_latency_ticks"])
    return float(settings.actuation_latency_ticks.get(round(1.0 / controller.sample_time_s), 0.0))


def latency_window(controller, settings, nominal: float, given: float | None):
    """--latency-ticks alone, else the controller's recorded window, else the platform's
    declared window for its rate, else the nominal alone."""
    if given is not None:
        return (given, given)
    recorded = (controller.provenance or {}).get("margins", {})
    if isinstance(recorded, dict) and isinstance(recorded.get("latency_window_ticks"), list):
        lo, hi = (float(x) for x in recorded["latency_window_ticks"])
        return (lo, hi)
    rate = float(round(1.0 / controller.sample_time_s))
    return settings.actuation_latency_window_ticks.get(rate, (nominal, nominal))


def check(
    controller_path: str | Path,
    *,
    plant_path: str | Path = PLANTS_DIR / "stewart_undamped.yaml",
    platform_path: str | Path = PLATFORM_FILE,
    latency_ticks: float | None = None,
    robustness: bool = True,
    jobs: int | None = None,
    dask: str | None = None,
) -> int:
    """Print the margins table of one controller file; 0 when every requirement is met,
    1 when one is missed (each named on stderr). Bad input: InputError. The tolerance
    sweep runs on ``jobs`` processes (None: every core) or the Dask scheduler ``dask``."""
    t0 = time.monotonic()
    if latency_ticks is not None and not (math.isfinite(latency_ticks) and latency_ticks >= 0):
        raise InputError(None, "--latency-ticks", f"must be >= 0, got {latency_ticks}")
    controller = load_controller(controller_path)
    if controller.saturation is None:
        raise InputError(controller_path, "saturation", "needed (k_M and the current limit)")
    plant = load_plant(plant_path)
    data = load_yaml_mapping(platform_path)
    platform = parse_platform(data, str(platform_path))
    settings = parse_settings(data, str(platform_path))
    requirements = parse_requirements(data, str(platform_path))
    tolerances = parse_tolerances(data, str(platform_path))
    latency = nominal_latency(controller, settings, latency_ticks)
    window = latency_window(controller, settings, latency, latency_ticks)
    k_c = controller.saturation.force_constant_n_per_a
    platform, plant, ratio = for_controller_k_m(platform, plant, k_c)
    try:
        m = compute_margins(
            plant,
            controller,
            band_hz=settings.band_hz,
            requirements=requirements,
            nominal_latency_ticks=latency,
            latency_window_ticks=window,
            platform=platform if robustness else None,
            tolerances=tolerances if robustness else None,
            runner=Runner(check_jobs(jobs), dask, progress=True),
        )
    except np.linalg.LinAlgError as exc:  # e.g. gains so large the loop is singular
        raise InputError(
            controller_path, None, f"the closed loop cannot be computed with it ({exc})"
        ) from None
    print(f"{controller_path} on {plant_path} ({1.0 / controller.sample_time_s:g} Hz):")
    print(f"tick cost: {tick_cost(controller.n_states, controller.sample_time_s).describe()}")
    if ratio != 1.0:
        print(
            f"k_M: platform {platform.force_constant_n_per_a * ratio:.4g} N/A, controller "
            f"{k_c:.4g} N/A: every leg's force is x{ratio:.4f} the commanded (checked so)"
        )
    print("\n".join(table(m, requirements)))
    print(f"done in {time.monotonic() - t0:.1f} s")
    for f in m.failures:
        print(f"hilrt check: requirement missed: {f}", file=sys.stderr)
    return 1 if m.failures else 0
