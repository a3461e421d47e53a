"""``hilrt experiment sweep|fixed``: the paper's three configurations on the simulated plant.

Runs, free-running (as fast as the CPU allows, simulated time), the loop on:

* ``undamped`` - plant ``stewart_undamped``, controller off;
* ``passive``  - plant ``stewart_passive``, controller off;
* ``hinf``     - plant ``stewart_undamped`` with the run config's controller (``hinf_5khz``
  in config/bench.yaml, the default base);

every case on the base run config (``--config``, default config/bench.yaml): its loop rate
and its sim driver's realism (sensor bias, drift, sensitivity, k_M spread, latency, noise)
apply to all three; the plant, excitation and controller are the case's.

then analyses the logs (:mod:`hilrt.tools.analysis.report`) and prints the results beside
the paper's Tables 2-4: per axis resonance frequency, amplitude, magnification and
the reduction relative to the undamped case; and the peak leg current against the
amplifier limit (0.42 A, the paper's Figure 12 test at 15 Hz).

The loop is started by :func:`run_loop`, the only place that knows how.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import subprocess
import sys
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import AXES
from hilrt.rt.formats.runconfig import with_absolute_paths
from hilrt.rt.formats.ssfile import DEFAULT_CURRENT_LIMIT_A
from hilrt.rt.paths import BENCH_CONFIG, CONTROLLERS_DIR, PLANTS_DIR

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
PAPER_ERA_PREDICTED_REDUCTION_DB = 17.3
"""The z reduction the model predicts for the paper-era design (`hilrt synth --weights
paper`: 17.26 dB at 5 kHz, 17.27 dB at 1 kHz, docs/model.md), against the paper's measured
12.8 dB: the model's known overestimate with the paper's own kind of controller."""
MODEL_OVERESTIMATE_DB = PAPER_ERA_PREDICTED_REDUCTION_DB - PAPER_REDUCTION_DB["hinf"][2]


def expectation_text() -> str:
    """What a lab should expect on the rig, given the model's known overestimate."""
    measured = PAPER_REDUCTION_DB["hinf"][2]
    return (
        f"expectation on the rig: the model overestimates the paper's measured H-inf z "
        f"reduction by about {MODEL_OVERESTIMATE_DB:.1f} dB with the paper's own kind of "
        f"controller (the paper-era design is predicted at {PAPER_ERA_PREDICTED_REDUCTION_DB:g} "
        f"dB; the paper measured {measured:g} dB). Possible causes, none of them measured: "
        "the H-inf rows are predicted from a model fitted only to the undamped and passive "
        "rows (its damping is a fitted assumption), the paper's amplifiers at their "
        f"{DEFAULT_CURRENT_LIMIT_A:g} A limit near the resonance (its Figure 12), unmodelled "
        "dynamics (strut and joint modes, cables, amplifier bandwidth), and the real "
        "latency, k_M and sensor sensitivities. Until a rig shows otherwise, expect the "
        f"measured reduction about {MODEL_OVERESTIMATE_DB:.1f} dB below this run's predicted "
        "figure (12-13 dB for the shipped designs), not the figure itself."
    )


PAPER_CURRENT_LIMIT_A = DEFAULT_CURRENT_LIMIT_A
"""The paper's amplifier saturation, which the shipped controllers and hilrt's default share."""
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


def cases_for(base: Mapping[str, Any], base_dir: Path) -> tuple[Case, ...]:
    """:func:`cases` with the H-infinity case running the base run config's controller
    (relative to ``base_dir``), when it names one."""
    cs = cases()
    ctrl = base.get("controller")
    if not isinstance(ctrl, str) or not ctrl:
        return cs
    path = Path(ctrl) if Path(ctrl).is_absolute() else base_dir / ctrl
    return (*cs[:2], dataclasses.replace(cs[2], controller=path))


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
    plant and excitation and the controller (or none) replaced; absolute paths.

    The base's arming stays: its ``excitation.start_s`` (the shaker starts after arming)
    is kept in the case's excitation, and a ``supervisor:`` section starts armed with a
    controller, disarmed without (without the section the loop arms exactly when there is
    a controller). The live view is off: the cases run side by side, unwatched."""
    cfg = with_absolute_paths(copy.deepcopy(dict(base)), base_dir)
    drv = dict(cfg.get("driver") or {})
    drv["name"] = "sim"
    drv["plant"] = str(case.plant.resolve())
    drv["excitation"] = dict(excitation)
    base_exc = _base_excitation(base)
    if "start_s" in base_exc:
        drv["excitation"]["start_s"] = base_exc["start_s"]  # checked by the driver
    cfg["driver"] = drv
    cfg["controller"] = None if case.controller is None else str(case.controller.resolve())
    cfg["live"] = {"enabled": False}  # a batch run: no port for cases side by side to share
    if isinstance(cfg.get("supervisor"), Mapping):
        cfg["supervisor"] = dict(cfg["supervisor"])
        cfg["supervisor"]["start"] = "disarmed" if case.controller is None else "armed"
    return cfg


def excitation_start_s(base: Mapping[str, Any]) -> float:
    """A run config's ``driver.excitation.start_s``, s (0 without a number): the loop time
    before the excitation starts, run before an experiment's ``duration_s``."""
    start = _base_excitation(base).get("start_s", 0.0)
    return float(start) if isinstance(start, int | float) and not isinstance(start, bool) else 0.0


def _base_excitation(base: Mapping[str, Any]) -> Mapping[str, Any]:
    drv = base.get("driver")
    exc = drv.get("excitation") if isinstance(drv, Mapping) else None
    return exc if isinstance(exc, Mapping) else {}


def run_loop(config: Mapping[str, Any], log_path: Path, duration_s: float) -> None:
    """Run the loop free-running for ``duration_s`` of simulated time after the config's
    excitation starts (its ``start_s``), logging to ``log_path``: ``hilrt run CONFIG
    --free-run --duration S --log PATH`` in a subprocess (a real process, like on the
    bench). InputError if it fails."""
    with tempfile.NamedTemporaryFile(
        "w", suffix=".yaml", prefix="hilrt-experiment-", dir=log_path.parent, delete=False
    ) as f:
        yaml.safe_dump(dict(config), f, sort_keys=False)
        cfg_path = f.name
    try:
        cmd = [
            sys.executable,
            "-m",
            "hilrt.tools.cli.main",
            "run",
            cfg_path,
            "--free-run",
            "--duration",
            repr(excitation_start_s(config) + float(duration_s)),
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
    report: Any  # hilrt.tools.analysis.report.RunReport
    any_saturated_ticks: int = 0
    """Ticks with at least one leg saturated (the saturation mask non-zero)."""
    ticks: int = 0
    """Ticks logged."""


def run_cases(
    kind: str,
    excitation: Mapping[str, Any],
    duration_s: float,
    out_dir: Path,
    *,
    cs: tuple[Case, ...] | None = None,
    base_config: Mapping[str, Any] | None = None,
    base_dir: Path = BENCH_CONFIG.parent,
    progress: bool = False,
    jobs: int | None = 1,
) -> list[CaseResult]:
    """Run and analyse every case; logs in ``out_dir/NAME.mcap`` (``out_dir`` exists).
    ``base_config`` (default config/bench.yaml) is the run config every case starts from,
    its relative paths resolved against ``base_dir``. The cases run on ``jobs`` worker
    processes (None: every core, 1: one after the other) through
    :class:`hilrt.tools.design.parallel.Runner`; each case is its own seeded run, so the
    results are the same however many run at once. ``progress``: a line before and the
    Runner's progress lines (time elapsed, estimate of the time left)."""
    from hilrt.rt.formats.yamlio import load_yaml_mapping
    from hilrt.tools.design.parallel import Runner, check_jobs

    cs = cs or cases()
    missing = missing_files(cs)
    if missing:
        raise InputError(missing[0], None, "needed by the experiment but not found")
    jobs = check_jobs(jobs)
    base = base_config if base_config is not None else load_yaml_mapping(BENCH_CONFIG)
    work = [
        (kind, case, case_config(base, case, excitation, base_dir), out_dir, duration_s)
        for case in cs
    ]
    if progress:
        procs = "every core" if jobs is None else f"{jobs} process{'es' if jobs > 1 else ''}"
        print(
            f"running {len(cs)} cases ({', '.join(c.name for c in cs)}), {duration_s:g} s "
            f"simulated each, on {procs}",
            flush=True,
        )
    return Runner(jobs, progress=progress).map(_run_case, work, f"experiment {kind}", "cases")


def _run_case(work: tuple[str, Case, dict[str, Any], Path, float]) -> CaseResult:
    """One case of :func:`run_cases`: run its loop, load and analyse its log (in a worker
    process when the cases run in parallel)."""
    from hilrt.tools.analysis.report import analyze_log
    from hilrt.tools.analysis.runlog import load_run

    kind, case, config, out_dir, duration_s = work
    log_path = out_dir / f"{case.name}.mcap"
    run_loop(config, log_path, duration_s)
    log = load_run(log_path, progress=False)
    mask = np.asarray(log.ticks["saturated_mask"], dtype=np.uint64)
    any_sat = int(np.count_nonzero(mask))
    return CaseResult(case, log_path, analyze_log(log, kind=kind), any_sat, len(mask))


def _f(v: float, spec: str = ".3f") -> str:
    return "-" if not math.isfinite(v) else format(v, spec)


def comparison_rows(results: list[CaseResult], excitation_axis: str = "z") -> list[list[str]]:
    """Per axis and case: paper (Hz, m/s^2, dB, reduction) beside this run's. The paper's
    tables are for vertical excitation: under horizontal base motion its columns are empty."""
    vertical = excitation_axis == "z"
    by = {r.case.name: r.report for r in results}
    rows = []
    for j, axis in enumerate(AXES):
        ref = by.get("undamped")
        for r in results:
            name = r.case.name
            row = r.report.row(axis)
            paper = PAPER.get(name, {}).get(axis, (math.nan,) * 3) if vertical else (math.nan,) * 3
            red = (ref.row(axis).magnification_db - row.magnification_db) if ref else math.nan
            pred = PAPER_REDUCTION_DB.get(name, (0.0,) * 3)[j] if name != "undamped" else 0.0
            pred = pred if vertical else math.nan
            rows.append(
                [
                    axis,
                    r.case.label,
                    figure_kind(name, axis, excitation_axis),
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


def figure_kind(case: str, axis: str, excitation_axis: str = "z") -> str:
    """What a row of the comparison is: 'fitted' (undamped and passive: `hilrt calibrate`
    fits the model to the paper's rows, so they agree by construction) or 'predicted'
    (H-infinity: follows from the model); '+internal' for the axes other than the
    excitation's, whose response comes only from the fitted payload CoM offset (model-
    internal, not comparable with the paper's x/y figures).
    Under horizontal excitation every row is 'predicted': the model was fitted to vertical
    tables only."""
    kind = "predicted" if case == "hinf" or excitation_axis != "z" else "fitted"
    return kind if axis == excitation_axis else kind + "+internal"


COMPARISON_HEADER = (
    "axis",
    "configuration",
    "figure",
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
                _f(100.0 * r.any_saturated_ticks / r.ticks if r.ticks else math.nan, ".3f"),
                "/".join(str(int(n)) for n in c.saturated_ticks),
                str(r.ticks),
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
    "saturated_any_leg_pct",
    "saturated_ticks_per_leg",
    "ticks",
)


def report_text(kind: str, results: list[CaseResult], what: str, axis: str = "z") -> str:
    from hilrt.tools.tables import text_table

    lines = [f"experiment {kind}: {what}", ""]
    if axis != "z":
        lines.append(
            f"horizontal base motion along {axis}: the paper has no such test (its Tables 2-4 "
            "are for vertical excitation), so its columns are empty; every row is predicted"
        )
    elif kind == "sweep":
        lines.append("paper Tables 2-4 beside this run (reduction: relative to without damping)")
        lines.append(expectation_text())
    else:
        lines.append("amplitude at the fixed frequency; paper columns are its sweep resonances")
    lines.append(text_table(COMPARISON_HEADER, comparison_rows(results, axis)))
    lines.append(f"leg currents (paper: peak at the {PAPER_CURRENT_LIMIT_A} A limit at 15 Hz)")
    lines.append(text_table(CURRENT_HEADER, current_rows(results)))
    lines.append(
        "figure: fitted = `hilrt calibrate` fits the model to the paper's undamped and passive "
        "rows (agreement by construction); predicted = follows from the model (H-inf); "
        "+internal = an axis other than the excitation's (under vertical excitation: x/y from "
        "the fitted payload CoM offset only, model-internal, not comparable with the paper's "
        "x/y). saturated_any_leg_pct: "
        "ticks with at least one leg at the current limit."
    )
    return "\n".join(lines)


def sweep_excitation(
    f0_hz: float,
    f1_hz: float,
    law: str,
    amplitude_mps2: float,
    rate: float | None = None,
    duration_s: float | None = None,
    axis: str = "z",
) -> dict[str, Any]:
    """The sim driver's sweep along ``axis`` (``rate``: octaves/min (log) or Hz/s (linear);
    ``duration_s`` instead of ``rate``; neither: the excitation's default rate)."""
    exc: dict[str, Any] = {
        "type": "sweep",
        "law": law,
        "f0_hz": f0_hz,
        "f1_hz": f1_hz,
        "amplitude_mps2": amplitude_mps2,
        "axis": axis,
        "end": "hold",
    }
    if duration_s is not None:
        exc["duration_s"] = duration_s
    elif rate is not None:
        exc["rate"] = rate
    return exc


def sweep(
    *,
    f0_hz: float = 5.0,
    f1_hz: float = 100.0,
    law: str = "log",
    rate: float | None = None,
    sweep_duration_s: float | None = None,
    tail_s: float = 0.5,
    amplitude_mps2: float = PAPER_EXCITATION_MPS2,
    out: str | os.PathLike[str] | None = None,
    keep_logs: bool = False,
    config: str | os.PathLike[str] | None = None,
    axis: str = "z",
    jobs: int | None = None,
) -> str:
    """``hilrt experiment sweep`` (paper §4.2.1, Tables 2-4): the three cases under a
    sweep of the base along ``axis`` (z: vertical, the paper's; x or y: horizontal base
    motion), run for the sweep plus ``tail_s``, on the run config ``config`` (default
    config/bench.yaml), on ``jobs`` processes (default every core); returns the printed
    report."""
    from hilrt.rt.signals.excitation import parse_excitation

    exc = sweep_excitation(f0_hz, f1_hz, law, amplitude_mps2, rate, sweep_duration_s, axis)
    gen = parse_excitation(exc, period_s=2e-4, source="hilrt experiment", field="sweep")
    return run_experiment(
        "sweep",
        exc,
        gen.duration_s + tail_s,
        gen.describe(),
        out,
        keep_logs=keep_logs,
        config=config,
        axis=axis,
        jobs=jobs,
    )


def fixed(
    *,
    freq_hz: float = 15.0,
    duration_s: float = 10.0,
    amplitude_mps2: float = PAPER_EXCITATION_MPS2,
    out: str | os.PathLike[str] | None = None,
    keep_logs: bool = False,
    config: str | os.PathLike[str] | None = None,
    axis: str = "z",
    jobs: int | None = None,
) -> str:
    """``hilrt experiment fixed`` (paper §4.2.2, Figure 12): the three cases under a sine
    of the base along ``axis`` of ``freq_hz`` for ``duration_s`` on the run config
    ``config``, on ``jobs`` processes (default every core); returns the printed report."""
    from hilrt.rt.signals.excitation import parse_excitation

    exc = {"type": "sine", "frequency_hz": freq_hz, "amplitude_mps2": amplitude_mps2, "axis": axis}
    gen = parse_excitation(exc, period_s=2e-4, source="hilrt experiment", field="--freq")
    return run_experiment(
        "fixed",
        exc,
        duration_s,
        gen.describe(),
        out,
        keep_logs=keep_logs,
        config=config,
        axis=axis,
        jobs=jobs,
    )


def run_experiment(
    mode: str,
    exc: Mapping[str, Any],
    duration_s: float,
    what: str,
    out: str | os.PathLike[str] | None = None,
    *,
    keep_logs: bool = False,
    config: str | os.PathLike[str] | None = None,
    axis: str = "z",
    jobs: int | None = None,
) -> str:
    """Run, analyse and compare the three cases under ``exc`` (``mode`` sweep or fixed;
    base motion along ``axis``) on the run config ``config`` (default config/bench.yaml),
    on ``jobs`` worker processes (None: every core); write comparison.txt/.csv/.md, every
    case's results and plots into ``out`` (default ``experiment-MODE`` in the current
    directory, all or nothing); returns the comparison text and the files written."""
    from hilrt.rt.formats.runconfig import load_run_config
    from hilrt.rt.formats.yamlio import load_yaml_mapping
    from hilrt.tools.analysis import plots
    from hilrt.tools.analysis.results import write_report
    from hilrt.tools.analysis.runlog import load_run
    from hilrt.tools.design.parallel import check_jobs
    from hilrt.tools.staging import staged_output, wrote_text
    from hilrt.tools.tables import csv_text, markdown_table

    kind = "sweep" if mode == "sweep" else "sine"
    folder = Path(out or f"experiment-{mode}")
    cfg_path = Path(config) if config is not None else BENCH_CONFIG
    load_run_config(cfg_path)  # bad input names the user's file, before any case runs
    check_jobs(jobs)
    base = load_yaml_mapping(cfg_path)
    base_dir = cfg_path.resolve().parent
    cs = cases_for(base, base_dir)
    with staged_output(folder) as tmp:
        results = run_cases(
            kind,
            exc,
            duration_s,
            tmp,
            cs=cs,
            base_config=base,
            base_dir=base_dir,
            progress=True,
            jobs=jobs,
        )
        text = report_text(mode, results, f"{what}; run config {cfg_path}", axis)
        rows = comparison_rows(results, axis)
        (tmp / "comparison.txt").write_text(text)
        (tmp / "comparison.csv").write_text(csv_text(COMPARISON_HEADER, rows))
        (tmp / "currents.csv").write_text(csv_text(CURRENT_HEADER, current_rows(results)))
        (tmp / "comparison.md").write_text(
            markdown_table(COMPARISON_HEADER, rows)
            + "\n"
            + markdown_table(CURRENT_HEADER, current_rows(results))
        )
        for r in results:
            log = load_run(r.log_path, progress=False)
            paper = PAPER.get(r.case.name) if kind == "sweep" and axis == "z" else None
            write_report(r.report, log, tmp, stem=r.case.name, label=r.case.label, paper=paper)
            if not keep_logs:
                r.log_path.unlink()
        if kind == "sweep":
            plots.overlay_curves(
                [(r.case.label, r.report.curves) for r in results],
                tmp / "compare.png",
                title="payload acceleration re excitation amplitude, three configurations",
                paper={r.case.label: PAPER[r.case.name] for r in results if r.case.name in PAPER}
                if axis == "z"
                else None,
            )
        names = sorted(p.name for p in tmp.iterdir())
    return text + "\n" + wrote_text(folder, names)
