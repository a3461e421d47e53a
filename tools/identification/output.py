"""What `hilrt identify` writes: the identified platform file, plant files, CSV, plots, report.

``OUT/identified_platform.yaml`` (hilrt.platform/3) is the prior platform file's text with
the identified values replaced in place - per leg where they were identified (stiffness,
k_M, accelerometer sensitivity), each line's comment saying ``IDENTIFIED from LOG`` with
its standard deviation - and the ``tolerances:`` of what was identified replaced by what
the identification achieves (hilrt.tools.identification.tolerances), with the reasoning beside each;
``provenance.identified`` keeps the fit's numbers. ``OUT/plants/stewart_DAMPING.yaml`` are
its model (what `hilrt synth DIR/identified_platform.yaml` designs on and `hilrt check`
uses), ``OUT/plants/rig_identified.yaml`` the one in the configuration the rig was in.

Size: the report's writers (platform and plant files, CSV, Markdown, plots) share one
result object and its formatting; they are kept together so each figure is defined once.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import AXES
from hilrt.rt.formats.ssfile import save_plant
from hilrt.rt.formats.yamlio import atomic_write_text, load_yaml_mapping
from hilrt.tools.design.calibrate import replace_values
from hilrt.tools.design.margins import parse_tolerances
from hilrt.tools.design.platform import DAMPING_CONFIGS, PLATFORM_FORMAT, Platform, load_platform
from hilrt.tools.design.stewart import build_plant, for_controller_k_m
from hilrt.tools.identification.identify import Result, predicted_bands
from hilrt.tools.identification.rigmodel import (
    LEG_ROWS,
    PAYLOAD_ROWS,
    RigParameters,
    leg_frf,
    rig_plant,
)
from hilrt.tools.identification.tolerances import Entry, group_sigmas, identified_tolerances


def _g(v: float) -> str:
    return f"{v:.6g}"


def log_paths(result: Result) -> list[str]:
    """The logs identified from, once each (a log split by dropouts gives several records)."""
    return list(dict.fromkeys(r.path for r in result.records))


def k_m_per_leg(result: Result) -> tuple[np.ndarray, np.ndarray]:
    """Identified k_M per leg and its standard deviation, N/A."""
    k0 = result.records[0].force_constant_n_per_a
    return k0 * result.physical.params.actuator_gain, k0 * result.physical.std.actuator_gain


def _flow(values) -> str:
    return "[" + ", ".join(_g(float(v)) for v in values) + "]"


def tolerance_entries(
    result: Result, prior_data: Mapping[str, Any], prior_path: Path, damping: str
) -> list[Entry]:
    """The re-design's tolerance set (hilrt.tools.identification.tolerances) for this
    identification."""
    ph = result.physical
    prior = parse_tolerances(prior_data, str(prior_path))
    _, entries = identified_tolerances(
        prior,
        rel_sigma=group_sigmas(ph.params, ph.std),
        com_sigma_m=float(np.max(ph.std.payload_com_m)),
        damping_identified=damping == "undamped",  # the sweep perturbs the undamped plant
        sensitivity_identified=not ph.fixed_sensitivity,
        fit_gap_percent=result.blackbox.fit_percent - ph.fit_percent,
    )
    return entries


def _set_or_insert(
    text: str, data: Mapping[str, Any], path: tuple[str, str], value: str, comment: str, src
) -> str:
    """``section.key: value  # comment``: replaced in place when the key is in ``data``,
    else a new line under the section's header (the section appended when absent)."""
    section, key = path
    lines = text.splitlines(keepends=True)
    if isinstance(data.get(section), Mapping) and key in data[section]:
        lines = replace_values(text, {path: {None: value}}, src, {path: comment}).splitlines(True)
        return "".join(_drop_continued_comment(lines, section, key))
    line = f"  {key}: {value}  {comment}\n"
    for i, ln in enumerate(lines):
        if re.match(rf"^{section}:\s*(#.*)?$", ln.rstrip("\r\n")):
            return "".join(lines[: i + 1]) + line + "".join(lines[i + 1 :])
    return text.rstrip("\n") + f"\n\n{section}:\n" + line


def _drop_continued_comment(lines: list[str], section: str, key: str) -> list[str]:
    """Without the comment-only lines that continued ``section.key``'s old comment (they
    sit deeper than the key, right below it)."""
    inside = False
    for i, ln in enumerate(lines):
        if re.match(rf"^{section}:", ln):
            inside = True
        elif inside and re.match(rf"^(\s+){key}:", ln):
            j = i + 1
            while j < len(lines) and re.match(r"^\s{4,}#", lines[j]):
                j += 1
            return lines[: i + 1] + lines[j:]
    return lines


def platform_text(result: Result, prior_path: Path, damping: str, entries: list[Entry]) -> str:
    """The identified platform file, hilrt.platform/3 (module docstring)."""
    p, s = result.physical.params, result.physical.std
    logs = ", ".join(Path(r).name for r in log_paths(result))
    tag = f"IDENTIFIED from {logs}"
    km, km_std = k_m_per_leg(result)
    src = str(prior_path)
    data = load_yaml_mapping(prior_path)
    targets = {
        ("format",): {None: PLATFORM_FORMAT},
        ("legs", "stiffness_n_per_m"): {None: _flow(p.stiffness_n_per_m)},
        ("legs", "damping_n_s_per_m", damping): {None: _g(p.damping_n_s_per_m)},
        ("actuator", "force_constant_n_per_a"): {None: _flow(km)},
        ("payload", "com_offset_m"): {None: _flow(p.payload_com_m)},
    }
    comments = {
        ("format",): "# per-leg values (hilrt identify)",
        ("legs", "stiffness_n_per_m"): f"# {tag}, legs 1-6: +- "
        + ", ".join(f"{v:.3g}" for v in s.stiffness_n_per_m)
        + " N/m",
        ("legs", "damping_n_s_per_m", damping): f"# {tag}: +- {s.damping_n_s_per_m:.3g} N*s/m",
        ("actuator", "force_constant_n_per_a"): f"# {tag}, legs 1-6 (the controller uses "
        f"their mean {float(np.mean(km)):.4g}): +- " + ", ".join(f"{v:.2g}" for v in km_std),
        ("payload", "com_offset_m"): f"# {tag}: +- ["
        + ", ".join(f"{v * 1e3:.3g}" for v in s.payload_com_m)
        + "] mm",
    }
    text = replace_values(prior_path.read_text(encoding="utf-8"), targets, src, comments)
    text = re.sub(
        r"^(#.*\bformat: )hilrt\.platform/[12]\b",
        rf"\g<1>{PLATFORM_FORMAT}",
        text,
        count=1,
        flags=re.M,
    )
    if not result.physical.fixed_sensitivity:
        text = _set_or_insert(
            text,
            data,
            ("legs", "accelerometer_sensitivity"),
            _flow(p.sensitivity),
            f"# {tag}, measured / true, legs 1-6: +- "
            + ", ".join(f"{v:.2g}" for v in s.sensitivity),
            src,
        )
    for e in entries:
        value = _flow(e.value) if isinstance(e.value, tuple) else _g(e.value)
        text = _set_or_insert(text, data, ("tolerances", e.key), value, f"# {e.reason}", src)
    section = {
        "identified": {
            "from_logs": log_paths(result),
            "mode": "closed_loop" if result.estimate.closed_loop else "open_loop",
            "damping_config": damping,
            "legs": {
                "stiffness_n_per_m": [float(v) for v in p.stiffness_n_per_m],
                "stiffness_std_n_per_m": [float(v) for v in s.stiffness_n_per_m],
                "force_constant_n_per_a": [float(v) for v in km],
                "force_constant_std_n_per_a": [float(v) for v in km_std],
                "accelerometer_sensitivity": [float(v) for v in p.sensitivity],
                "accelerometer_sensitivity_std": [float(v) for v in s.sensitivity],
            },
            "damping_n_s_per_m": float(p.damping_n_s_per_m),
            "damping_std_n_s_per_m": float(s.damping_n_s_per_m),
            "payload_com_offset_m": [float(v) for v in p.payload_com_m],
            "payload_com_std_m": [float(v) for v in s.payload_com_m],
            "fit_percent": float(result.physical.fit_percent),
            "chi2_reduced": float(result.physical.chi2_reduced),
        }
    }
    comment = (
        f"# {tag} (hilrt identify): the fitted values and 1-sigma uncertainties (statistical\n"
        "# only, several times too small: the tolerances: above say what is used instead).\n"
    )
    return with_provenance(text, comment + yaml.safe_dump(section, sort_keys=False), prior_path)


def with_provenance(text: str, block: str, source: Path) -> str:
    """``text`` with the YAML ``block`` (top-level keys) inside its top-level ``provenance:``
    mapping (the platform format's free mapping), creating it when absent."""
    lines = text.splitlines(keepends=True)
    indented = "".join(("  " + ln if ln.strip() else ln) for ln in block.splitlines(keepends=True))
    for i, line in enumerate(lines):
        m = re.match(r"^provenance:\s*(#.*)?$", line.rstrip("\r\n"))
        if m:
            return "".join(lines[: i + 1]) + indented + "".join(lines[i + 1 :])
        if re.match(r"^provenance:", line):
            raise InputError(
                source, "provenance", "must be a block mapping to add the identification"
            )
    return text.rstrip("\n") + "\n\nprovenance:\n" + indented


def write_outputs(
    result: Result,
    platform: Platform,
    prior_path: Path,
    damping: str,
    out: Path,
    entries: list[Entry],
) -> dict[str, Path]:
    """Write every output into ``out`` (created); returns name -> path."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "plants").mkdir(exist_ok=True)
    paths: dict[str, Path] = {}
    text = platform_text(result, prior_path, damping, entries)
    paths["platform"] = out / "identified_platform.yaml"
    atomic_write_text(paths["platform"], text)
    ident = load_platform(paths["platform"])  # the file must parse as a platform
    prov = {"identified_from": log_paths(result), "platform": str(paths["platform"])}
    rig = RigParameters.nominal(ident, ident.damping_n_s_per_m[damping])
    paths["rig_plant"] = out / "plants" / "rig_identified.yaml"
    save_plant(rig_plant(ident, rig, "rig_identified", prov), paths["rig_plant"])
    for config in DAMPING_CONFIGS:
        paths[f"plant_{config}"] = out / "plants" / f"stewart_{config}.yaml"
        save_plant(build_plant(ident, config, prov), paths[f"plant_{config}"])
    paths["frf_csv"] = out / "frf.csv"
    atomic_write_text(paths["frf_csv"], frf_csv(result, platform))
    paths["parameters_csv"] = out / "parameters.csv"
    atomic_write_text(paths["parameters_csv"], parameters_csv(result))
    paths.update(plots(result, platform, out))
    return paths


def model_bands(
    result: Result, platform: Platform, params: RigParameters, rows: slice = LEG_ROWS
) -> np.ndarray:
    """The band FRF the estimator would give on a rig that is ``params`` (compare to G_iv,
    or to G_payload with ``rows=PAYLOAD_ROWS``)."""
    est = result.estimate
    G = leg_frf(platform, params, est.f_hz, est.period_s, est.base_dirs, rows)
    return predicted_bands(est, G)


def input_names(result: Result) -> list[str]:
    k = result.estimate.base_dirs.shape[1]
    return [f"leg{j}_force" for j in range(1, 7)] + [f"base_dir{j}" for j in range(1, k + 1)]


def frf_csv(result: Result, platform: Platform) -> str:
    """Long-format CSV: one row per band, output (leg, then payload accelerometers) and
    input; H1 and H2 only for leg force to leg accelerometer."""
    est = result.estimate
    ph = result.physical
    groups = [
        ([f"leg{i + 1}_accel" for i in range(6)], est.G_iv, est.coherence, LEG_ROWS),
        ([f"payload_accel_{a}" for a in "xyz"], est.G_payload, est.coherence_payload, PAYLOAD_ROWS),
    ]
    rows = [
        "f_hz,output,input,re,im,mag_db,phase_deg,coherence,identified_mag_db,"
        "identified_phase_deg,prior_mag_db,prior_phase_deg,h1_mag_db,h2_mag_db"
    ]
    names = input_names(result)

    def db(v):
        return 20 * np.log10(np.abs(v))

    for outputs, G, coh, plant_rows in groups:
        Gm = model_bands(result, platform, ph.params, plant_rows)
        Gp = model_bands(result, platform, ph.prior, plant_rows)
        legs = plant_rows == LEG_ROWS
        for b, f in enumerate(est.f_band_hz):
            for i, out in enumerate(outputs):
                for j, name in enumerate(names):
                    v, m, q = G[b, i, j], Gm[b, i, j], Gp[b, i, j]
                    h1 = db(est.H1[b, i, j]) if legs and j < 6 else np.nan
                    h2 = db(est.H2[b, i, j]) if legs and j < 6 else np.nan
                    rows.append(
                        f"{f:.4f},{out},{name},{v.real:.6g},{v.imag:.6g},{db(v):.4f},"
                        f"{np.degrees(np.angle(v)):.3f},{coh[b, i]:.6f},{db(m):.4f},"
                        f"{np.degrees(np.angle(m)):.3f},{db(q):.4f},{np.degrees(np.angle(q)):.3f},"
                        f"{h1:.4f},{h2:.4f}"
                    )
    return "\n".join(rows) + "\n"


def parameter_rows(result: Result) -> list[tuple[str, float, float, float, str]]:
    """(name, prior, identified, std, unit) for every fitted parameter."""
    ph = result.physical
    p, s, q = ph.params, ph.std, ph.prior
    k0 = result.records[0].force_constant_n_per_a
    rows = []
    for i in range(6):
        rows.append(
            (
                f"leg{i + 1}.stiffness",
                q.stiffness_n_per_m[i],
                p.stiffness_n_per_m[i],
                s.stiffness_n_per_m[i],
                "N/m",
            )
        )
    for i in range(6):
        rows.append(
            (
                f"leg{i + 1}.k_M",
                k0 * q.actuator_gain[i],
                k0 * p.actuator_gain[i],
                k0 * s.actuator_gain[i],
                "N/A",
            )
        )
    for i in range(6):
        rows.append(
            (
                f"leg{i + 1}.accelerometer_sensitivity",
                q.sensitivity[i],
                p.sensitivity[i],
                s.sensitivity[i],
                "1",
            )
        )
    rows.append(
        ("leg damping", q.damping_n_s_per_m, p.damping_n_s_per_m, s.damping_n_s_per_m, "N*s/m")
    )
    for a, ax in enumerate("xyz"):
        rows.append(
            (f"payload CoM {ax}", q.payload_com_m[a], p.payload_com_m[a], s.payload_com_m[a], "m")
        )
    return rows


def parameters_csv(result: Result) -> str:
    lines = ["parameter,prior,identified,std,unit"]
    for name, a, b, c, unit in parameter_rows(result):
        lines.append(f"{name},{a:.8g},{b:.8g},{c:.4g},{unit}")
    return "\n".join(lines) + "\n"


def plot_input_names(result: Result) -> list[str]:
    """Column titles of the Bode grids: 'leg N force', then each base input by direction."""
    names = [f"leg {j} force" for j in range(1, 7)]
    for d in result.estimate.base_dirs.T:
        axis = [a for a, v in zip(AXES, d, strict=True) if abs(v) > 1e-9]
        if len(axis) == 1:
            names.append(f"base {axis[0]} accel")
        else:
            names.append("base (" + ", ".join(f"{v:.2g}" for v in d) + ") accel")
    return names


def plots(result: Result, platform: Platform, out: Path) -> dict[str, Path]:
    """Bode magnitude and phase (force block 6x6, base columns), payload magnitude and
    coherence PNGs: measured, prior and identified model."""
    from matplotlib.ticker import NullLocator

    from hilrt.tools.analysis.plots import LEG_COLOURS, new_figure, save_figure

    est = result.estimate
    f = est.f_band_hz
    ph = result.physical
    names = plot_input_names(result)
    paths = {}
    legs = (est.G_iv, *(model_bands(result, platform, q) for q in (ph.params, ph.prior)))
    pay = (
        est.G_payload,
        *(model_bands(result, platform, q, PAYLOAD_ROWS) for q in (ph.params, ph.prior)),
    )
    leg_names = [f"leg {i + 1} accel" for i in range(6)]
    n_in = est.G_iv.shape[2]
    accel = "m/s²"
    panels = (
        ("forces", "leg forces to leg accelerations", legs, leg_names, [*range(6)], f"{accel}/N"),
        (
            "base",
            "base acceleration to leg accelerations",
            legs,
            leg_names,
            list(range(6, n_in)),
            f"{accel}/({accel})",
        ),
        (
            "payload",
            "leg forces and base to payload accelerations",
            pay,
            [f"payload {a} accel" for a in AXES],
            list(range(n_in)),
            f"{accel}/N, {accel}/({accel})",
        ),
    )
    kinds = {"forces": ("magnitude", "phase"), "base": ("magnitude", "phase")}
    for what, title, (G, Gm, Gp), out_names, cols, unit in panels:
        if not cols:
            continue
        n_out = len(out_names)
        for kind in kinds.get(what, ("magnitude",)):
            fig = new_figure(1.9 * len(cols) + 2.6, 1.5 * n_out + 1.2)
            axes = fig.subplots(n_out, len(cols), sharex=True, squeeze=False)
            for i in range(n_out):
                for c, j in enumerate(cols):
                    ax = axes[i, c]
                    for data, style, label in (
                        (G, "k-", "measured"),
                        (Gp, "c--", "prior model"),
                        (Gm, "r:", "identified model"),
                    ):
                        v = data[:, i, j]
                        y = (
                            20 * np.log10(np.abs(v))
                            if kind == "magnitude"
                            else np.degrees(np.angle(v))
                        )
                        ax.semilogx(f, y, style, lw=0.8, label=label)
                    ax.xaxis.set_minor_locator(NullLocator())  # minor log ticks cost seconds
                    ax.grid(True, alpha=0.3)
                    if i == 0:
                        ax.set_title(names[j], fontsize=8)
                    if c == 0:
                        unit_short = "dB" if kind == "magnitude" else "deg"
                        ax.set_ylabel(f"{out_names[i]}\n({unit_short})", fontsize=8)
                    if i < n_out - 1:
                        ax.tick_params(labelbottom=False)
                    ax.tick_params(labelsize=6)
            handles, labels = axes[0, 0].get_legend_handles_labels()
            fig.legend(handles, labels, loc="outside right lower", fontsize=8)
            fig.supxlabel("frequency (Hz)", fontsize=9)
            fig.supylabel(
                f"magnitude (dB re 1 {unit})" if kind == "magnitude" else "phase (deg)",
                fontsize=9,
            )
            fig.suptitle(f"FRF {kind}, {title}", fontsize=10)
            key = f"bode_{what}_{kind}"
            paths[key] = out / f"{key}.png"
            save_figure(fig, paths[key], dpi=90)
    fig = new_figure(9, 4)
    ax = fig.add_subplot()
    for i in range(6):
        ax.semilogx(f, est.coherence[:, i], lw=0.8, color=LEG_COLOURS[i], label=f"leg {i + 1}")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("multiple coherence (1)")
    ax.set_ylim(0, 1.02)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title("multiple coherence of each leg accelerometer with all inputs")
    paths["coherence"] = out / "coherence.png"
    save_figure(fig, paths["coherence"], dpi=100)
    return paths


def tolerance_lines(entries: list[Entry]) -> list[str]:
    """The report's table of the re-design's tolerance set."""
    lines = [
        "## Tolerance set for the re-design (`identified_platform.yaml` `tolerances:`)",
        "",
        "| tolerance | value | why |",
        "|---|---|---|",
    ]
    for e in entries:
        v = (
            f"[{e.value[0]:.4g}, {e.value[1]:.4g}]"
            if isinstance(e.value, tuple)
            else f"{e.value:.4g}"
        )
        lines.append(f"| {e.key} | {v} | {e.reason} |")
    lines += ["", "Every other tolerance is the prior's (not identified).", ""]
    return lines


def report_md(
    result: Result, paths: dict[str, Path], check_lines: list[str], entries: list[Entry]
) -> str:
    """The Markdown report."""
    est, ph, bb = result.estimate, result.physical, result.blackbox
    rec = result.records[0]
    t = rec.test
    seconds = sum(len(r.y) for r in result.records) / rec.rate_hz
    lines = [
        "# hilrt identify report",
        "",
        f"Logs: {', '.join(log_paths(result))} ({len(result.records)} steady stretch(es))",
        f"Test signal: {t.signal}, {t.mode}, {t.amplitude_n:g} N peak, {t.f0_hz:g}-{t.f1_hz:g} Hz, "
        f"legs {', '.join(str(j + 1) for j in t.legs)}; {seconds:.1f} s used at "
        f"{rec.rate_hz:g} Hz, {est.n_segments} segments of {t.period_s:g} s",
        f"Estimator: {'indirect (IV, closed loop)' if est.closed_loop else 'H1 (open loop)'}, "
        f"base inputs along {est.base_dirs.shape[1]} direction(s)",
        f"Coherence: median {np.median(est.coherence):.4f}, 5th percentile "
        f"{np.percentile(est.coherence, 5):.4f}; {int(result.band_ok.sum())} of "
        f"{len(est.f_band_hz)} bands used for the fit percentages",
        "",
        "## Parameters (1-sigma: statistical only; see docs/identification.md)",
        "",
        "| parameter | prior | identified | std | unit |",
        "|---|---:|---:|---:|---|",
    ]
    for name, a, b, c, unit in parameter_rows(result):
        lines.append(f"| {name} | {a:.6g} | {b:.6g} | {c:.3g} | {unit} |")
    lines += [
        "",
        "## Model fit",
        "",
        "| model | order | fit % |",
        "|---|---:|---:|",
        f"| prior (platform file) | 12 | {ph.prior_fit_percent:.1f} |",
        f"| physical, identified | 12 | {ph.fit_percent:.1f} |",
        f"| physical, at band centres | 12 | {ph.direct_fit_percent:.1f} |",
        f"| black box (frequency-domain subspace) | {bb.order} | {bb.fit_percent:.1f} |",
        "",
        "Cross-validation on the payload accelerometers (not used by the fit): prior "
        f"{ph.payload_prior_fit_percent:.1f} %, identified {ph.payload_fit_percent:.1f} %.",
        "",
        "Physical and prior fits compare the model seen through the same band averaging as "
        "the measurement; the black box and 'at band centres' evaluate at the band centres. "
        f"Reduced chi^2 of the physical fit: {ph.chi2_reduced:.3g}.",
        "",
        "Black-box orders tried: " + ", ".join(f"{n}: {v:.1f} %" for n, v in result.order_table),
        "",
        *tolerance_lines(entries),
        "## Shipped controller on the identified plant",
        "",
        *check_lines,
        "",
    ]
    if result.notes:
        lines += ["## Notes", "", *(f"- {n}" for n in result.notes), ""]
    lines += ["## Files", "", *(f"- `{p.name}`" for p in paths.values()), ""]
    return "\n".join(lines)


def controller_check(controller_path: Path, paths: dict[str, Path]) -> list[str]:
    """Report lines: the controller's sampled closed loop on the identified rig
    (hilrt.rt.core.sampled.closed_loop: stable iff every |eig| < 1), then `hilrt check` of it on
    the identified undamped plant with the identified platform's requirements and
    tolerance set (the requirements' reference plant is the undamped one)."""
    import subprocess
    import sys

    from hilrt.rt.core.sampled import closed_loop
    from hilrt.rt.formats.ssfile import load_controller, load_plant

    rig = paths["rig_plant"]
    ctrl = load_controller(controller_path)
    k_c = ctrl.saturation.force_constant_n_per_a if ctrl.saturation else None
    if k_c is None:
        return [f"`{controller_path.name}` has no saturation section (k_M): not checked"]
    _, plant, ratio = for_controller_k_m(load_platform(paths["platform"]), load_plant(rig), k_c)
    cl = closed_loop(plant, ctrl)
    rho = float(np.max(np.abs(np.linalg.eigvals(cl.A))))
    verdict = "stable" if rho < 1.0 else "UNSTABLE - do not arm it on this rig"
    lines = [
        f"`{controller_path.name}` on `plants/{rig.name}`: sampled closed loop "
        f"{verdict} (spectral radius {rho:.6f})."
    ]
    if ratio != 1.0:
        lines.append(
            f"Its k_M ({k_c:.4g} N/A) is not the identified {k_c * ratio:.4g} N/A: on this "
            f"rig every leg gives x{ratio:.3f} the force it commands (included above and below)."
        )
    plant, platform = paths["plant_undamped"], paths["platform"]
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "hilrt.tools.cli.main",
            "check",
            str(controller_path),
            "--plant",
            str(plant),
            "--platform",
            str(platform),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    verdict = {0: "meets every requirement", 1: "MISSES a requirement"}.get(
        done.returncode, f"could not be checked (exit {done.returncode})"
    )
    lines.append(
        f"`hilrt check {controller_path.name} --plant plants/{plant.name} --platform "
        f"{platform.name}` (the identified plant and tolerance set): the controller {verdict}."
    )
    lines += ["", "```", *(done.stdout + done.stderr).strip().splitlines(), "```"]
    return lines


def run(
    logs: list[str],
    out: str | Path,
    platform_path: str | Path,
    damping: str,
    controller: str | Path | None,
    settle_s: float,
    min_coherence: float,
    check: bool = True,
) -> int:
    """`hilrt identify`: estimate, fit, write everything into ``out``; print the summary.
    ``check``: run the controller check on the identified rig (else the report says it was
    skipped)."""
    from hilrt.tools.identification.identify import identify

    if damping not in DAMPING_CONFIGS:
        raise InputError(None, "--damping", f"must be one of {', '.join(DAMPING_CONFIGS)}")
    if not 0.0 <= min_coherence < 1.0:
        raise InputError(None, "--min-coherence", f"must be in [0, 1), got {min_coherence:g}")
    if not settle_s >= 0.0:
        raise InputError(None, "--settle", f"must be >= 0 s, got {settle_s:g}")
    platform_path = Path(platform_path)
    platform = load_platform(platform_path)
    result = identify(
        logs,
        platform,
        platform.damping_n_s_per_m[damping],
        settle_s=settle_s,
        min_coherence=min_coherence,
    )
    out = Path(out)
    entries = tolerance_entries(result, load_yaml_mapping(platform_path), platform_path, damping)
    paths = write_outputs(result, platform, platform_path, damping, out, entries)
    ctrl = Path(controller) if controller else Path(result.records[0].controller_path)
    if not check:
        lines = [f"controller check of `{ctrl.name}` skipped (--no-check)"]
    elif ctrl.is_file():
        lines = controller_check(ctrl, paths)
    else:
        lines = [f"controller file {ctrl} not found: no check"]
    paths["report"] = out / "report.md"
    atomic_write_text(paths["report"], report_md(result, paths, lines, entries))
    ph = result.physical
    p, s = ph.params, ph.std
    km, km_std = k_m_per_leg(result)
    print(
        f"identified from {len(log_paths(result))} log(s) ({len(result.records)} steady "
        f"stretch(es)), {result.estimate.n_segments} segments"
    )
    print(
        "stiffness N/m: "
        + ", ".join(
            f"{a:.5g}+-{b:.2g}"
            for a, b in zip(p.stiffness_n_per_m, s.stiffness_n_per_m, strict=True)
        )
    )
    print(
        "k_M N/A:       " + ", ".join(f"{a:.4g}+-{b:.2g}" for a, b in zip(km, km_std, strict=True))
    )
    print(f"payload CoM mm: {', '.join(f'{v * 1e3:.2f}' for v in p.payload_com_m)}")
    print(
        f"fit: physical {ph.fit_percent:.1f} % (prior {ph.prior_fit_percent:.1f} %), "
        f"black box order {result.blackbox.order} {result.blackbox.fit_percent:.1f} %"
    )
    for line in lines:
        print(line)
    print(f"report: {paths['report']}")
    return 0
