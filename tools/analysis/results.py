"""``hilrt analyze`` and ``hilrt compare``: result folders of analysed run logs.

:func:`analyze` writes ``results.csv``, ``results.md``, ``curves.csv`` (sweep) and PNG
plots of one run into DIR (default ``LOG.analysis/`` beside the log); :func:`compare`
overlays the sweep curves of several runs and tabulates their resonances and the
reduction relative to the first. Outputs are written into a temporary folder and moved
into DIR only when everything succeeded (:mod:`hilrt.tools.staging`): bad input leaves
nothing behind. Both return the text the command prints.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import AXES
from hilrt.tools.analysis.report import (
    TABLE_HEADER,
    RunReport,
    analyze_log,
    check_kind,
    note_lines,
    summary_text,
    table_rows,
)
from hilrt.tools.staging import staged_output, wrote_text
from hilrt.tools.tables import csv_text, fmt, markdown_table, text_table


def write_report(
    report: RunReport,
    log,
    folder: Path,
    stem: str = "",
    *,
    label: str = "",
    paper: Mapping[str, tuple[float, float, float]] | None = None,
) -> list[Path]:
    """results.csv, results.md, curves.csv (sweep), plots; returns the paths written.
    ``label`` names the run in plot titles (default: the log's file name); ``paper``
    (per axis resonance Hz, amplitude m/s^2, magnification dB) is marked on the sweep plot."""
    from hilrt.tools.analysis import plots

    p = folder
    name = label or Path(report.path).name
    pre = f"{stem}_" if stem else ""
    written = []
    header = [*TABLE_HEADER, "notes"]
    rows = [[*r, "; ".join(x.notes)] for r, x in zip(table_rows(report), report.rows, strict=True)]
    (p / f"{pre}results.csv").write_text(
        csv_text(
            [*TABLE_HEADER, *sorted({k for r in report.rows for k in r.extra})],
            [
                [
                    r.axis,
                    r.freq_hz,
                    r.amplitude_mps2,
                    r.magnification_db,
                    *(
                        r.extra.get(k, "")
                        for k in sorted({k for x in report.rows for k in x.extra})
                    ),
                ]
                for r in report.rows
            ],
        )
    )
    md = [f"# {Path(report.path).name}: {report.kind}", "", f"Excitation: {report.excitation}.", ""]
    md.append(markdown_table(header, rows))
    c = report.currents
    md.append(
        "Peak leg currents (A): "
        + ", ".join(f"{v:.3f}" for v in c.peak_a)
        + f" (limit ±{c.limit_a:g} A).\n"
    )
    (p / f"{pre}results.md").write_text("\n".join(md))
    written += [p / f"{pre}results.csv", p / f"{pre}results.md"]
    t = log.t_s
    if report.kind == "sweep":
        cv = report.curves
        cols = [
            "freq_hz",
            "t_s",
            "reference_mps2",
            *(f"payload_{a}_mps2" for a in AXES),
            *(f"transmissibility_{a}_db" for a in AXES),
        ]
        data = np.column_stack(
            [
                cv.freq_hz,
                cv.t_s,
                np.abs(cv.reference),
                cv.amplitude_mps2,
                20 * np.log10(np.abs(cv.transmissibility)),
            ]
        )
        (p / f"{pre}curves.csv").write_text(
            csv_text(cols, [[f"{v:.6g}" for v in row] for row in data])
        )
        written.append(p / f"{pre}curves.csv")
        from hilrt.tools.analysis.fits import Resonance

        res = [
            Resonance(
                r.axis,
                r.freq_hz,
                r.amplitude_mps2,
                r.magnification_db,
                math.nan,
                False,
                report.excitation_amplitude_mps2,
            )
            for r in report.rows
        ]
        plots.amplitude_frequency(
            cv,
            res,
            p / f"{pre}amplitude_frequency.png",
            title=f"payload acceleration against base excitation frequency: {name}",
            paper=paper,
        )
        written.append(p / f"{pre}amplitude_frequency.png")
    elif report.kind == "random":
        plots.h1_magnitude(
            report.curves.freq_hz,
            report.curves.h,
            AXES,
            p / f"{pre}h1.png",
            title=f"H1, base z acceleration to payload acceleration: {name}",
        )
        written.append(p / f"{pre}h1.png")
    else:
        plots.fixed_sine(
            t,
            log.ticks["payload_accel_mps2"],
            AXES,
            p / f"{pre}payload.png",
            title=f"payload acceleration, {report.excitation}: {name}",
        )
        written.append(p / f"{pre}payload.png")
    spans = report.supervisor.spans if report.supervisor is not None else None
    plots.leg_currents(
        t,
        log.ticks["current_cmd_a"],
        c.limit_a,
        p / f"{pre}leg_currents.png",
        title=f"leg current commands against the ±{c.limit_a:g} A limit: {name}",
        spans=spans,
        scale=log.ticks["output_scale"],
    )
    plots.timing(
        t,
        log.ticks["wake_latency_ns"],
        log.ticks["overruns"],
        log.period_s * 1e9,
        p / f"{pre}timing.png",
        title=f"loop timing, wake-up latency: {name}",
        spans=spans,
    )
    written += [p / f"{pre}leg_currents.png", p / f"{pre}timing.png"]
    return written


def default_out_dir(log_path: str | os.PathLike[str]) -> Path:
    p = Path(log_path)
    return p.with_name(p.stem + ".analysis")


def analyze(
    logs: Sequence[str],
    out: str | None = None,
    *,
    kind: str = "auto",
    freq_hz: float | None = None,
    cycles: float = 4.0,
    progress: bool | None = None,
) -> str:
    """Analyse one run (a log, or all the files of a rotated run) into the folder ``out``
    (default: beside the first log); returns the summary and where it was written.
    ``cycles`` (sweep tracking window, excitation cycles) applies to sweeps only."""
    from hilrt.tools.analysis.runlog import load_runs

    check_kind(kind)  # before the (slow) load
    log = load_runs(list(logs), progress=progress)
    kw = {"cycles": cycles} if kind in ("auto", "sweep") else {}
    report = analyze_log(log, kind=kind, freq_hz=freq_hz, **kw)
    folder = Path(out) if out else default_out_dir(logs[0])
    with staged_output(folder) as tmp:
        written = write_report(report, log, tmp)
    return summary_text(report) + wrote_text(folder, [p.name for p in written])


def compare(logs: Sequence[str], out: str, *, progress: bool | None = None) -> str:
    """Sweep analyses of two or more logs: compare.png/.csv/.md in ``out``; returns the
    tables (resonances, and the reduction in dB relative to the first run)."""
    from hilrt.tools.analysis import plots
    from hilrt.tools.analysis.runlog import load_run

    if len(logs) < 2:
        raise InputError(None, "LOG", "compare needs at least two logs")
    reports, curves = [], []
    for path in logs:
        rep = analyze_log(load_run(path, progress=progress), kind="sweep")
        reports.append(rep)
        curves.append((Path(path).stem, rep.curves))
    header = ["run", *(f"{a}_{k}" for a in AXES for k in ("hz", "mps2", "db"))]
    rows = [
        [Path(rep.path).stem]
        + [
            fmt(v, ".3f")
            for r in rep.rows
            for v in (r.freq_hz, r.amplitude_mps2, r.magnification_db)
        ]
        for rep in reports
    ]
    base = reports[0]
    red_header = ["run", *(f"{a}_reduction_db" for a in AXES)]
    red_rows = [
        [Path(rep.path).stem]
        + [fmt(base.row(a).magnification_db - rep.row(a).magnification_db, ".1f") for a in AXES]
        for rep in reports
    ]
    folder = Path(out)
    names = ["compare.png", "compare.csv", "compare.md"]
    with staged_output(folder) as tmp:
        plots.overlay_curves(
            curves,
            tmp / names[0],
            title="payload acceleration re excitation amplitude: "
            + ", ".join(c[0] for c in curves),
        )
        (tmp / names[1]).write_text(csv_text(header, rows))
        (tmp / names[2]).write_text(
            markdown_table(header, rows)
            + "\nReduction relative to the first run:\n\n"
            + markdown_table(red_header, red_rows)
        )
    notes = [f"{Path(rep.path).stem}: {line}" for rep in reports for line in note_lines(rep)]
    return (
        text_table(header, rows)
        + "reduction relative to "
        + Path(base.path).stem
        + ":\n"
        + text_table(red_header, red_rows)
        + "".join(line + "\n" for line in notes)
        + wrote_text(folder, names)
    )
