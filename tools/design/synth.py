"""`hilrt synth`: platform file -> plant files and the H-infinity controller file, with
the design's figures printed beside the paper's and its robustness margins against the
platform file's requirements (:func:`synth`). A design that misses a requirement is
refused (exit 1, each miss named on stderr, nothing written) unless ``accept_failures``."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from hilrt.rt.errors import InputError
from hilrt.rt.paths import CONTROLLERS_DIR, PLANTS_DIR, PLATFORM_FILE
from hilrt.tools.design.calibrate import EXCITATION_MPS2
from hilrt.tools.design.pipeline import PAPER_TABLES, design, write_design


def _progress(msg: str) -> None:
    """Progress goes to stdout with the report: stderr carries only the one-line error."""
    print(msg, flush=True)


def _plants_only(platform, plants_dir, output, t0: float) -> int:
    """`hilrt synth --plant-only`: the plant files of ``platform``, nothing else."""
    from hilrt.tools.design.pipeline import plant_design, write_plants

    if output is not None:
        raise InputError(None, "--output", "writes a controller: not with --plant-only")
    texts = plant_design(platform)
    for path in write_plants(texts, Path(plants_dir) if plants_dir else PLANTS_DIR):
        print(f"wrote {path}")
    print(f"done in {time.monotonic() - t0:.1f} s (plant files only, no controller)")
    return 0


def synth(
    platform: str | Path = PLATFORM_FILE,
    *,
    rate_hz: float | None = None,
    order: int | None = None,
    output: str | Path | None = None,
    plants_dir: str | Path | None = None,
    weights: str = "file",
    robustness: bool = True,
    accept_failures: bool = False,
    jobs: int | None = None,
    dask: str | None = None,
    plant_only: bool = False,
) -> int:
    """`hilrt synth`: design from ``platform``, print the figures beside the paper's and
    write the controller (``output``, default config/controllers/NAME.yaml) and the plant
    files (``plants_dir``, default config/plants/, or beside ``output`` when given).
    ``weights``: 'file' or 'paper'; ``robustness``: run the tolerance sweep; exit 1 and
    write nothing when a requirement is missed, unless ``accept_failures``. The tolerance
    sweep runs on ``jobs`` processes (None: every core) or the Dask scheduler ``dask``.
    ``plant_only``: write just the plant files (``plants_dir``, default config/plants/),
    no synthesis."""
    from hilrt.tools.design.margins import table
    from hilrt.tools.design.parallel import Runner, check_jobs

    if order is not None and order < 1:
        raise InputError(None, "--order", f"must be a positive integer, got {order}")
    t0 = time.monotonic()
    if plant_only:
        return _plants_only(platform, plants_dir, output, t0)
    d = design(
        platform,
        rate_hz=rate_hz,
        order=order,
        progress=_progress,
        weights=weights,
        robustness=robustness,
        runner=Runner(check_jobs(jobs), dask, progress=True),
    )
    out = Path(output) if output else CONTROLLERS_DIR / f"{d.controller.name}.yaml"
    plants = Path(plants_dir) if plants_dir else (PLANTS_DIR if output is None else out.parent)
    red = d.reduction
    print(f"gamma: {d.gamma:.4f}  (paper: 0.9158; see docs/model.md for why ours differs)")
    print(f"vertical mode: {d.vertical_mode_hz:.2f} Hz (paper: 14.5 Hz)")
    hsv = " ".join(f"{v:.3g}" for v in red.hankel_singular_values)
    print(
        f"full order {red.full_order}: {red.residualized_fast_modes} modes above the Nyquist rate "
        f"residualized, {red.unstable_modes} unstable kept"
    )
    print(f"Hankel singular values: {hsv}")
    print(f"chosen order: {red.order}")
    print(
        f"\npeak magnification, {EXCITATION_MPS2} m/s^2 vertical base excitation, "
        f"{d.settings.band_hz[0]:g}-{d.settings.band_hz[1]:g} Hz (model | paper):"
    )
    print(f"{'':>20} {'x*':>22} {'y*':>22} {'z':>22}")
    rows = (
        ("undamped (fitted)", "undamped"),
        ("passive (fitted)", "passive"),
        ("H-inf (predicted)", "hinf_discrete"),
    )
    for label, key in rows:
        paper = PAPER_TABLES["hinf" if key.startswith("hinf") else key]
        cells = []
        for pk, pp in zip(d.figures[key].payload, paper, strict=True):
            cells.append(f"{pk.db:6.2f} dB {pk.frequency_hz:5.2f}Hz|{pp[2]:6.2f}")
        print(f"{label:>20} " + " ".join(f"{c:>22}" for c in cells))
    red_db = [
        a - b
        for a, b in zip(
            d.figures["undamped"].magnification_db(),
            d.figures["hinf_discrete"].magnification_db(),
            strict=True,
        )
    ]
    print(
        f"{'H-inf reduction':>20} "
        + " ".join(f"{v:>19.2f} dB" for v in red_db)
        + "   (paper: 17.9 15.2 12.8 dB)"
    )
    print(
        "fitted: `hilrt calibrate` fits the model to these rows, so they match by construction; "
        "predicted: the H-inf row follows from the model.\n"
        "* x/y under vertical excitation are model-internal: they come from the fitted payload "
        "CoM offset, not comparable with the paper's x/y figures."
    )
    limit = d.controller.saturation.current_limit_a
    km = d.controller.saturation.force_constant_n_per_a
    rb = d.margins.robustness
    spread = (
        f"; over the tolerance set (per-leg k_M and springs, runtime k_M nominal) p95 "
        f"{rb.peak_current_p95_a:.3f} A, max {rb.peak_current_max_a:.3f} A"
        if rb is not None
        else ""
    )
    print(
        f"peak leg current over the sweep: {d.peak_current_a:.3f} A at the nominal "
        f"k_M = {km:g} N/A (an ASSUMPTION, not fitted){spread} (limit {limit:g} A)"
    )
    print()
    print("\n".join(table(d.margins, d.requirements)))
    if d.margins.failures and not accept_failures:
        for f in d.margins.failures:
            print(f"hilrt synth: requirement missed: {f}", file=sys.stderr)
        print(
            f"hilrt synth: refused, nothing written (--accept-failures writes it anyway); "
            f"{time.monotonic() - t0:.1f} s",
            file=sys.stderr,
        )
        return 1
    for f in d.margins.failures:  # only reached with accept_failures
        print(f"requirement overridden (recorded in the provenance): {f}")
    for path in write_design(d, out, plants, override=accept_failures):
        print(f"wrote {path}")
    print(f"done in {time.monotonic() - t0:.1f} s")
    return 0
