"""`hilrt synth`: platform file -> plant files and the H-infinity controller file, with
the design's figures printed beside the paper's (:func:`synth`)."""

from __future__ import annotations

import time
from pathlib import Path

from hilrt.rt.errors import InputError
from hilrt.rt.paths import CONTROLLERS_DIR, PLANTS_DIR, PLATFORM_FILE
from hilrt.tools.design import EXCITATION_MPS2, PAPER_TABLES, design, write_design


def _progress(msg: str) -> None:
    """Progress goes to stdout with the report: stderr carries only the one-line error."""
    print(msg, flush=True)


def synth(
    platform: str | Path = PLATFORM_FILE,
    *,
    rate_hz: float | None = None,
    order: int | None = None,
    output: str | Path | None = None,
    plants_dir: str | Path | None = None,
) -> int:
    """`hilrt synth`: design from ``platform``, print the figures beside the paper's and
    write the controller (``output``, default config/controllers/NAME.yaml) and the plant
    files (``plants_dir``, default config/plants/, or beside ``output`` when given)."""
    if order is not None and order < 1:
        raise InputError(None, "--order", f"must be a positive integer, got {order}")
    t0 = time.monotonic()
    d = design(platform, rate_hz=rate_hz, order=order, progress=_progress)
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
    print(f"{'':>14} {'x':>22} {'y':>22} {'z':>22}")
    rows = (("undamped", "undamped"), ("passive", "passive"), ("H-inf", "hinf_discrete"))
    for label, key in rows:
        paper = PAPER_TABLES["hinf" if key.startswith("hinf") else key]
        cells = []
        for pk, pp in zip(d.figures[key].payload, paper, strict=True):
            cells.append(f"{pk.db:6.2f} dB {pk.frequency_hz:5.2f}Hz|{pp[2]:6.2f}")
        print(f"{label:>14} " + " ".join(f"{c:>22}" for c in cells))
    red_db = [
        a - b
        for a, b in zip(
            d.figures["undamped"].magnification_db(),
            d.figures["hinf_discrete"].magnification_db(),
            strict=True,
        )
    ]
    print(
        f"{'H-inf reduction':>14} "
        + " ".join(f"{v:>19.2f} dB" for v in red_db)
        + "   (paper: 17.9 15.2 12.8 dB)"
    )
    limit = d.controller.saturation.current_limit_a
    print(
        f"peak leg current: {d.peak_current_a:.3f} A (limit {limit:g} A, "
        f"k_M = {d.controller.saturation.force_constant_n_per_a:g} N/A)"
    )
    for path in write_design(d, out, plants):
        print(f"wrote {path}")
    print(f"done in {time.monotonic() - t0:.1f} s")
    return 0
