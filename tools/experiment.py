"""``hilrt experiment sweep|fixed``: the paper's three configurations on the simulated plant.

Runs, free-running (as fast as the CPU allows, simulated time), the loop on:

* ``undamped`` - plant ``stewart_undamped``, controller off;
* ``passive``  - plant ``stewart_passive``, controller off;
* ``hinf``     - plant ``stewart_undamped`` with the ``hinf_5khz`` controller;

then analyses the logs (:mod:`hilrt.tools.analyze_cli`) and prints the results beside
the paper's Tables 2-4: per axis resonance frequency, amplitude, magnification and
the reduction relative to the undamped case; and the peak leg current against the
amplifier limit (0.42 A, the paper's Figure 12 test at 15 Hz).

The loop is started by :func:`run_loop`, the only place that knows how.
"""

from __future__ import annotations

import copy
import math
import os
import subprocess
import sys
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from hilrt.rt.errors import InputError
from hilrt.rt.formats.runconfig import with_absolute_paths
from hilrt.rt.paths import BENCH_CONFIG, CONTROLLERS_DIR, PLANTS_DIR

AXES = ("x", "y", "z")

# The paper's Tables 2-4: (resonance Hz, amplitude m/s^2, magnification dB) per axis.
PAPER = {
    "undamped": {
        "x": (14.524, 2.000, 12.041),
        "y": (14.524, 2.539, 14.114),
        "z": (14.562, 10.878, 26.752),
    },
    "passive": {
        "x": (14.117, 0.916, 5.259),
        "y": (14.905, 0.815, 4.244),
        "z": (14.905, 3.854, 17.739),
    },
    "hinf": {
        "x": (15.375, 0.253, -5.917),
        "y": (11.650, 0.442, -1.071),
        "z": (15.576, 2.502, 13.986),
    },
}
PAPER_REDUCTION_DB = {"passive": (6.8, 9.8, 9.0), "hinf": (17.9, 15.2, 12.8)}
"""Reductions at the first resonance relative to the undamped case, as stated in §4.2.1."""
PAPER_CURRENT_LIMIT_A = 0.42
PAPER_EXCITATION_MPS2 = 0.5


@dataclass(frozen=True)
class Case:
    """One of the paper's configurations."""

    name: str
    label: str
    plant: Path
    controller: Path | None


def cases(
    plants_dir: Path = PLANTS_DIR, controllers_dir: Path = CONTROLLERS_DIR
) -> tuple[Case, ...]:
    undamped = plants_dir / "stewart_undamped.yaml"
    return (
        Case("undamped", "without damping", undamped, None),
        Case("passive", "passive damping", plants_dir / "stewart_passive.yaml", None),
        Case("hinf", "H∞ control", undamped, controllers_dir / "hinf_5khz.yaml"),
    )


def missing_files(cs: tuple[Case, ...] | None = None) -> list[Path]:
    """Shipped files the experiment needs that are not there (yet)."""
    cs = cs or cases()
    need = {BENCH_CONFIG, *(c.plant for c in cs), *(c.controller for c in cs if c.controller)}
    return sorted(p for p in need if not p.is_file())


# ------------------------------------------------------------------ the runner


def case_config(
    base: Mapping[str, Any],
    case: Case,
    excitation: Mapping[str, Any],
    base_dir: Path = BENCH_CONFIG.parent,
) -> dict[str, Any]:
    """The run config of ``case``: ``base`` (config/bench.yaml) with the sim driver's
    plant and excitation and the controller (or none) replaced; absolute paths."""
    cfg = with_absolute_paths(copy.deepcopy(dict(base)), base_dir)
    drv = dict(cfg.get("driver") or {})
    drv["name"] = "sim"
    drv["plant"] = str(case.plant.resolve())
    drv["excitation"] = dict(excitation)
    cfg["driver"] = drv
    cfg["controller"] = None if case.controller is None else str(case.controller.resolve())
    cfg["mode"] = "off" if case.controller is None else "active"
    return cfg


def run_loop(config: Mapping[str, Any], log_path: Path, duration_s: float) -> None:
    """Run the loop free-running for ``duration_s`` of simulated time, logging to
    ``log_path``: ``hilrt run CONFIG --free-run --duration S --log PATH`` in a
    subprocess (a real process, like on the bench). InputError if it fails."""
    with tempfile.NamedTemporaryFile(
        "w", suffix=".yaml", prefix="hilrt-experiment-", dir=log_path.parent, delete=False
    ) as f:
        yaml.safe_dump(dict(config), f, sort_keys=False)
        cfg_path = f.name
    try:
        cmd = [
            sys.executable,
            "-m",
            "hilrt.tools.cli",
            "run",
            cfg_path,
            "--free-run",
            "--duration",
            repr(float(duration_s)),
            "--log",
            str(log_path),
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    finally:
        os.unlink(cfg_path)
    if proc.returncode != 0 or not log_path.is_file():
        last = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise InputError(log_path.name, None, f"hilrt run failed (exit {proc.returncode}): {last}")


# ------------------------------------------------------------------ the experiment


@dataclass
class CaseResult:
    case: Case
    log_path: Path
    report: Any  # analyze_cli.RunReport


def run_cases(
    kind: str,
    excitation: Mapping[str, Any],
    duration_s: float,
    out_dir: Path,
    *,
    cs: tuple[Case, ...] | None = None,
    base_config: Mapping[str, Any] | None = None,
    progress: bool = False,
) -> list[CaseResult]:
    """Run and analyse every case; logs in ``out_dir/NAME.mcap`` (``out_dir`` exists)."""
    from hilrt.rt.formats.yamlio import load_yaml_mapping
    from hilrt.tools import analyze_cli
    from hilrt.tools.runlog import load_run

    cs = cs or cases()
    missing = missing_files(cs)
    if missing:
        raise InputError(missing[0], None, "needed by the experiment but not found")
    base = base_config if base_config is not None else load_yaml_mapping(BENCH_CONFIG)
    results = []
    for case in cs:
        if progress:
            print(f"running {case.name} ({duration_s:g} s simulated)...", file=sys.stderr)
        log_path = out_dir / f"{case.name}.mcap"
        run_loop(case_config(base, case, excitation), log_path, duration_s)
        log = load_run(log_path, progress=False)
        results.append(CaseResult(case, log_path, analyze_cli.analyze_log(log, kind=kind)))
    return results


def _f(v: float, spec: str = ".3f") -> str:
    return "-" if not math.isfinite(v) else format(v, spec)


def comparison_rows(results: list[CaseResult]) -> list[list[str]]:
    """Per axis and case: paper (Hz, m/s^2, dB, reduction) beside this run's."""
    by = {r.case.name: r.report for r in results}
    rows = []
    for j, axis in enumerate(AXES):
        ref = by.get("undamped")
        for r in results:
            name = r.case.name
            row = r.report.row(axis)
            paper = PAPER.get(name, {}).get(axis, (math.nan,) * 3)
            red = (ref.row(axis).magnification_db - row.magnification_db) if ref else math.nan
            pred = PAPER_REDUCTION_DB.get(name, (0.0,) * 3)[j] if name != "undamped" else 0.0
            rows.append(
                [
                    axis,
                    r.case.label,
                    _f(paper[0]),
                    _f(paper[1]),
                    _f(paper[2]),
                    _f(pred, ".1f"),
                    _f(row.freq_hz),
                    _f(row.amplitude_mps2),
                    _f(row.magnification_db),
                    _f(red, ".1f"),
                ]
            )
    return rows


COMPARISON_HEADER = (
    "axis",
    "configuration",
    "paper_hz",
    "paper_mps2",
    "paper_db",
    "paper_reduction_db",
    "run_hz",
    "run_mps2",
    "run_db",
    "run_reduction_db",
)


def current_rows(results: list[CaseResult]) -> list[list[str]]:
    rows = []
    for r in results:
        c = r.report.currents
        worst = int(c.peak_a.argmax())
        demand = math.nan if c.demand_peak_a is None else float(c.demand_peak_a.max())
        rows.append(
            [
                r.case.label,
                _f(float(c.peak_a[worst])),
                str(worst + 1),
                _f(demand),
                _f(c.limit_a, ".2f"),
                "yes" if c.within_limit else "NO",
                str(int(c.saturated_ticks.sum())),
            ]
        )
    return rows


CURRENT_HEADER = (
    "configuration",
    "peak_current_a",
    "leg",
    "peak_demand_a",
    "limit_a",
    "within",
    "saturated_ticks",
)


def report_text(kind: str, results: list[CaseResult], what: str) -> str:
    from hilrt.tools.analyze_cli import text_table

    lines = [f"experiment {kind}: {what}", ""]
    if kind == "sweep":
        lines.append("paper Tables 2-4 beside this run (reduction: relative to without damping)")
    else:
        lines.append("amplitude at the fixed frequency; paper columns are its sweep resonances")
    lines.append(text_table(COMPARISON_HEADER, comparison_rows(results)))
    lines.append(f"leg currents (paper: peak at the {PAPER_CURRENT_LIMIT_A} A limit at 15 Hz)")
    lines.append(text_table(CURRENT_HEADER, current_rows(results)))
    return "\n".join(lines)


def sweep_excitation(args) -> dict[str, Any]:
    exc: dict[str, Any] = {
        "type": "sweep",
        "law": args.law,
        "f0_hz": args.f0,
        "f1_hz": args.f1,
        "amplitude_mps2": args.amplitude,
        "axis": "z",
        "end": "hold",
    }
    if args.sweep_duration is not None:
        exc["duration_s"] = args.sweep_duration
    elif args.rate is not None:
        exc["rate"] = args.rate
    return exc


def main(args) -> int:
    """Entry of ``hilrt experiment``."""
    from hilrt.rt.formats.excitation import parse_excitation
    from hilrt.tools import analyze_cli, plots

    if args.mode == "sweep":
        exc = sweep_excitation(args)
        gen = parse_excitation(exc, period_s=2e-4, source="hilrt experiment", field="sweep")
        duration = gen.duration_s + args.tail
        kind = "sweep"
    else:
        exc = {
            "type": "sine",
            "frequency_hz": args.freq,
            "amplitude_mps2": args.amplitude,
            "axis": "z",
        }
        gen = parse_excitation(exc, period_s=2e-4, source="hilrt experiment", field="--freq")
        duration = args.duration
        kind = "sine"
    out = Path(args.out or f"experiment-{args.mode}")
    with analyze_cli.staged_output(out) as tmp:
        results = run_cases(kind, exc, duration, tmp, progress=True)
        text = report_text(args.mode, results, gen.describe())
        (tmp / "comparison.txt").write_text(text)
        (tmp / "comparison.csv").write_text(
            analyze_cli.csv_text(COMPARISON_HEADER, comparison_rows(results))
        )
        (tmp / "comparison.md").write_text(
            analyze_cli.markdown_table(COMPARISON_HEADER, comparison_rows(results))
            + "\n"
            + analyze_cli.markdown_table(CURRENT_HEADER, current_rows(results))
        )
        from hilrt.tools.runlog import load_run

        for r in results:
            log = load_run(r.log_path, progress=False)
            analyze_cli.write_report(r.report, log, tmp, stem=r.case.name)
            if not args.keep_logs:
                r.log_path.unlink()
        if kind == "sweep":
            plots.overlay_curves(
                [(r.case.label, r.report.curves) for r in results],
                tmp / "compare.png",
                title="payload amplitude, three configurations",
            )
    sys.stdout.write(text)
    sys.stdout.write(f"wrote {out}/\n")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "experiment",
        help="run the paper's three configurations on the simulated plant",
        description=__doc__.splitlines()[0],
    )
    sub = p.add_subparsers(dest="mode", required=True, parser_class=type(p))
    s = sub.add_parser("sweep", help="sinusoidal sweep (paper §4.2.1, Tables 2-4)")
    s.add_argument("--f0", type=float, default=5.0, help="start frequency, Hz (default 5)")
    s.add_argument("--f1", type=float, default=100.0, help="stop frequency, Hz (default 100)")
    s.add_argument("--law", choices=("log", "linear"), default="log")
    s.add_argument(
        "--rate",
        type=float,
        default=None,
        help="octaves/min (log) or Hz/s (linear); default 1 octave/min",
    )
    s.add_argument(
        "--sweep-duration",
        type=float,
        default=None,
        metavar="S",
        help="sweep duration in s (instead of --rate)",
    )
    s.add_argument("--tail", type=float, default=0.5, help="seconds run after the sweep")
    f = sub.add_parser("fixed", help="fixed-frequency test (paper §4.2.2, Figure 12)")
    f.add_argument("--freq", type=float, default=15.0, help="frequency, Hz (default 15)")
    f.add_argument("--duration", type=float, default=10.0, help="run length, s (default 10)")
    for q in (s, f):
        q.add_argument(
            "--amplitude",
            type=float,
            default=PAPER_EXCITATION_MPS2,
            help="excitation amplitude, m/s^2 (default 0.5)",
        )
        q.add_argument("--out", metavar="DIR", help="output folder (default ./experiment-MODE)")
        q.add_argument("--keep-logs", action="store_true", help="keep the three MCAP logs")
    p.set_defaults(func=main)
