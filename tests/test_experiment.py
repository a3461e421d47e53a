"""The experiment on the simulated plant against the exact sampled closed loop.

These run the lead's loop (`hilrt run --free-run`) on the shipped plant and
controller files; they skip, naming what is missing, only while those files are
not in the checkout.
"""

from __future__ import annotations

import contextlib
import csv
import importlib.util
import math
import re
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hilrt.rt.driver.interface import DriverContext
from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import (
    AXES,
    BASE_ACCEL,
    LEG_FORCE,
    PAYLOAD_ACCEL,
    PLANT_OUTPUTS,
    index_of,
)
from hilrt.rt.formats.ssfile import zero_controller
from hilrt.tools.analysis import experiment


def _missing() -> str | None:
    missing = [str(p) for p in experiment.missing_files()]
    if importlib.util.find_spec("hilrt.rt.run.cli") is None:
        missing.append("hilrt.rt.run.cli (hilrt run)")
    return ", ".join(missing) if missing else None


needs_loop = pytest.mark.skipif(
    _missing() is not None, reason=f"experiment prerequisites not built yet: {_missing()}"
)


def _exact_response(
    case: experiment.Case, period_s: float, f_hz: np.ndarray, base_axis: int = 2
) -> np.ndarray:
    """|payload accel / base accel along ``base_axis``| (len(f), 3) of the sampled closed
    loop (plant.closed_loop)."""
    from hilrt.rt.core.sampled import closed_loop
    from hilrt.rt.formats.ssfile import load_controller, load_plant

    plant = load_plant(case.plant)
    ctrl = load_controller(case.controller) if case.controller else zero_controller(period_s)
    cl = closed_loop(plant, ctrl)
    pay = index_of(PLANT_OUTPUTS, PAYLOAD_ACCEL)
    zin = BASE_ACCEL.index(BASE_ACCEL[base_axis])
    z = np.exp(2j * np.pi * f_hz * cl.dt)
    A, B, C, D = (np.asarray(m) for m in (cl.A, cl.B, cl.C, cl.D))
    n = A.shape[0]
    out = np.empty((f_hz.size, 3))
    for k, zk in enumerate(z):
        x = np.linalg.solve(zk * np.eye(n) - A, B[:, zin])
        out[k] = np.abs(C[pay] @ x + D[pay, zin])
    assert len(LEG_FORCE) == 6
    return out


def _period_s() -> float:
    from hilrt.rt.formats.yamlio import load_yaml_mapping
    from hilrt.rt.paths import BENCH_CONFIG

    cfg = load_yaml_mapping(BENCH_CONFIG)
    for key in ("period_ns", "rate_hz"):
        for where in (cfg, cfg.get("loop") or {}):
            if key in where:
                return where[key] * 1e-9 if key == "period_ns" else 1.0 / where[key]
    return 2e-4


def _min_bandwidth_hz(h: np.ndarray, f: np.ndarray) -> tuple[float, float]:
    """Smallest half-power bandwidth among the axes' interior peaks (inf if none), and the
    highest peak frequency, Hz."""
    best, f_top = math.inf, float(f[0])
    for j in range(h.shape[1]):
        k = int(np.argmax(h[:, j]))
        if 0 < k < f.size - 1:
            lo = k
            while lo > 0 and h[lo, j] >= h[k, j] / math.sqrt(2):
                lo -= 1
            hi = k
            while hi < f.size - 1 and h[hi, j] >= h[k, j] / math.sqrt(2):
                hi += 1
            best = min(best, float(f[hi] - f[lo]))
            f_top = max(f_top, float(f[k]))
    return best, f_top


def _band_and_duration(case: experiment.Case, period_s: float, band=None):
    """A log sweep band around the undamped z resonance (or ``band``) and a duration that
    keeps the sweep rate at every peak below 0.4 B^2 (B: exact half-power bandwidth)."""
    if band is None:
        f = np.geomspace(5.0, 100.0, 4000)
        hz = _exact_response(case, period_s, f)[:, 2]
        fz = float(f[int(np.argmax(hz))])
        band = (max(5.0, fz - 4.0), min(100.0, fz + 6.0))
    f0, f1 = band
    f = np.geomspace(f0, f1, 4000)
    h = _exact_response(case, period_s, f)
    bw, f_top = _min_bandwidth_hz(h, f)
    rate_hz_s = 0.4 * bw * bw  # tracked peaks then low by about 0.2 dB (docs/analysis.md)
    duration = f_top * math.log(f1 / f0) / rate_hz_s if math.isfinite(bw) else 10.0
    return f0, f1, max(duration, 10.0)


@needs_loop
def test_simulated_sweep_matches_exact_closed_loop(tmp_path):
    """H∞ case: the tracked payload amplitudes match |T(e^{jωT})| within 0.5 dB at the peak."""
    from hilrt.tools.analysis.report import analyze_log
    from hilrt.tools.analysis.runlog import load_run

    period = _period_s()
    undamped, _, hinf = experiment.cases()
    f0, f1, _ = _band_and_duration(undamped, period)
    # the H∞ loop is better damped: its own bandwidths set the sweep rate
    f0, f1, duration = _band_and_duration(hinf, period, band=(f0, f1))
    f = np.geomspace(f0, f1, 3000)
    h = _exact_response(hinf, period, f)
    exc = {
        "type": "sweep",
        "f0_hz": f0,
        "f1_hz": f1,
        "law": "log",
        "amplitude_mps2": 0.5,
        "axis": "z",
        "duration_s": duration,
    }
    base = load_yaml_mapping_bench()
    log_path = tmp_path / "hinf.mcap"
    experiment.run_loop(experiment.case_config(base, hinf, exc), log_path, duration + 0.5)
    log = load_run(log_path, progress=False)
    rep = analyze_log(log, kind="sweep")
    for j, axis in enumerate(AXES):
        exact_peak = 0.5 * h[:, j].max()
        got = rep.row(axis).amplitude_mps2
        assert abs(20 * math.log10(got / exact_peak)) < 0.5, (axis, got, exact_peak)
    # and along the curve (after the start transient), the median error is small
    c = rep.curves
    late = c.t_s > 2.0 + experiment.excitation_start_s(base)
    exact = 0.5 * _exact_response(hinf, period, c.freq_hz[late])
    err_db = 20 * np.log10(c.amplitude_mps2[late] / exact)
    assert np.all(np.median(np.abs(err_db), axis=0) < 0.3)


def load_yaml_mapping_bench():
    from hilrt.rt.formats.yamlio import load_yaml_mapping
    from hilrt.rt.paths import BENCH_CONFIG

    return load_yaml_mapping(BENCH_CONFIG)


@needs_loop
def test_experiment_sweep_reductions_and_currents(tmp_path, capsys):
    """`hilrt experiment sweep`: H∞ reductions at least the paper's in every axis whose
    undamped response has a resonance above 0 dB; every leg current within 0.42 A."""
    from hilrt.tools.cli.main import main

    period = _period_s()
    undamped = experiment.cases()[0]
    f0, f1, duration = _band_and_duration(undamped, period)
    out = tmp_path / "exp"
    rc = main(
        [
            "experiment",
            "sweep",
            "--f0",
            f"{f0:.4f}",
            "--f1",
            f"{f1:.4f}",
            "--sweep-duration",
            f"{duration:.3f}",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "paper_db" in text and "peak_current_a" in text
    with open(out / "comparison.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    by = {(r["axis"], r["configuration"]): r for r in rows}
    checked = 0
    for j, axis in enumerate(AXES):
        und = by[(axis, "without damping")]
        if float(und["run_db"]) <= 0.0:
            continue
        hinf = by[(axis, "H∞ control")]
        assert float(hinf["run_reduction_db"]) >= experiment.PAPER_REDUCTION_DB["hinf"][j], axis
        # the reduction column is the difference of the magnifications
        assert float(hinf["run_reduction_db"]) == pytest.approx(
            float(und["run_db"]) - float(hinf["run_db"]), abs=0.06
        )
        checked += 1
    assert checked >= 1
    with open(out / "hinf_results.csv", newline="") as fh:
        assert len(list(csv.DictReader(fh))) == 3
    with open(out / "currents.csv", newline="") as fh:
        currents = list(csv.DictReader(fh))
    assert [c["configuration"] for c in currents] == [c.label for c in experiment.cases()]
    for c in currents:
        assert c["within"] == "yes", c  # every configuration within the limit
        per_leg = [int(n) for n in c["saturated_ticks_per_leg"].split("/")]
        any_pct = float(c["saturated_any_leg_pct"])
        # any-leg ticks lie between the worst leg's count and the sum over legs
        assert max(per_leg) <= any_pct / 100 * int(c["ticks"]) + 0.5
        assert any_pct / 100 * int(c["ticks"]) <= sum(per_leg) + 0.5
    hinf_rows = [r for r in rows if r["configuration"] == "H∞ control"]
    assert {r["axis"]: r["figure"] for r in hinf_rows} == {
        "x": "predicted+internal",
        "y": "predicted+internal",
        "z": "predicted",
    }
    assert {r["figure"] for r in rows if r["configuration"] == "passive damping"} == {
        "fitted",
        "fitted+internal",
    }


@needs_loop
def test_experiment_fixed_15hz_currents_within_limit(tmp_path, capsys):
    from hilrt.tools.cli.main import main

    out = tmp_path / "fixed"
    assert (
        main(
            [
                "experiment",
                "fixed",
                "--freq",
                "15",
                "--duration",
                "4",
                "--out",
                str(out),
                "--keep-logs",
            ]
        )
        == 0
    )
    from hilrt.rt.formats.logread import read_log

    ticks = read_log(out / "hinf.mcap").ticks
    assert np.max(np.abs(ticks["current_cmd_a"])) <= 0.42 + 1e-12
    assert np.any(np.abs(ticks["current_cmd_a"]) > 0)  # the controller did act
    with open(out / "comparison.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["run_hz"] for r in rows} == {"15.000"}


def test_missing_shipped_file_is_bad_input(tmp_path):
    cs = experiment.cases(plants_dir=tmp_path, controllers_dir=tmp_path)
    with pytest.raises(InputError, match="not found"):
        experiment.run_cases("sweep", {"type": "sweep"}, 1.0, tmp_path, cs=cs, base_config={})
    assert list(Path(tmp_path).iterdir()) == []


def test_case_config_replaces_plant_controller_and_excitation(tmp_path):
    base = {
        "driver": {"name": "sim", "plant": "plants/x.yaml", "seed": 3},
        "controller": "controllers/k.yaml",
        "loop": {"rate_hz": 5000},
    }
    und, _, hinf = experiment.cases(plants_dir=tmp_path, controllers_dir=tmp_path)
    exc = {"type": "sine", "frequency_hz": 15.0}
    c = experiment.case_config(base, und, exc)
    assert c["controller"] is None and c["driver"]["seed"] == 3
    assert Path(c["driver"]["plant"]).is_absolute() and c["driver"]["excitation"] == exc
    assert experiment.case_config(base, hinf, exc)["controller"].endswith("hinf_5khz.yaml")
    assert base["driver"]["plant"] == "plants/x.yaml"  # the base is not modified


def test_sim_driver_sweep_of_platform_plant_matches_exact_response(tmp_path):
    """The real sim driver replaying the platform's undamped plant (built from
    config/platform.yaml), swept through its resonances at 0.4 B^2: the analysed peaks
    match the exact sampled response within 0.5 dB, the frequencies within B/2."""
    from synthlog import empty_ticks, write_log

    from hilrt.drivers.sim.driver import SimDriver
    from hilrt.rt.driver.interface import Command, Reading
    from hilrt.rt.formats.ssfile import save_plant
    from hilrt.rt.paths import PLATFORM_FILE
    from hilrt.tools.analysis.report import analyze_log
    from hilrt.tools.analysis.runlog import load_run
    from hilrt.tools.design.platform import load_platform
    from hilrt.tools.design.stewart import build_plant

    plant_path = tmp_path / "stewart_undamped.yaml"
    save_plant(build_plant(load_platform(PLATFORM_FILE), "undamped"), plant_path)
    case = experiment.Case("undamped", "without damping", plant_path, None)
    period_ns = 200_000
    f0, f1, duration = _band_and_duration(case, period_ns * 1e-9)
    sweep = {
        "type": "sweep",
        "f0_hz": f0,
        "f1_hz": f1,
        "duration_s": duration,
        "amplitude_mps2": 0.5,
        "axis": "z",
    }
    cfg = {"plant": str(plant_path), "excitation": sweep, "force_constant_n_per_a": 1.0}
    drv = SimDriver(cfg)
    drv.configure(DriverContext(period_ns=period_ns))
    drv.activate()
    n = int((duration + 0.2) / (period_ns * 1e-9))
    ticks = empty_ticks(n, period_ns)
    values = np.zeros(12)
    reading, command = Reading(values), Command()
    acc = np.empty((n, 12))
    for k in range(n):
        drv.read(reading, k, k * period_ns)
        acc[k] = values
        drv.write(command, k, k * period_ns)
    drv.deactivate()
    ticks["leg_accel_mps2"] = acc[:, :6]
    ticks["payload_accel_mps2"] = acc[:, 6:9]
    ticks["base_accel_mps2"] = acc[:, 9:12]
    log = write_log(
        tmp_path / "sim.mcap", ticks, {"driver": {"name": "sim", **cfg}}, period_ns=period_ns
    )
    rep = analyze_log(load_run(log, progress=False))
    f = np.geomspace(f0, f1, 20000)
    h = 0.5 * _exact_response(case, period_ns * 1e-9, f)
    for j, axis in enumerate(AXES):
        k = int(np.argmax(h[:, j]))
        row = rep.row(axis)
        assert abs(20 * math.log10(row.amplitude_mps2 / h[k, j])) < 0.5, (axis, row, h[k, j])
        above = f[h[:, j] >= h[k, j] / math.sqrt(2)]
        assert abs(row.freq_hz - f[k]) < 0.5 * (above.max() - above.min()), axis


def test_cases_for_takes_the_run_configs_controller(tmp_path):
    base = {"controller": "controllers/k.yaml", "driver": {"name": "sim"}}
    und, passive, hinf = experiment.cases_for(base, tmp_path)
    assert hinf.controller == tmp_path / "controllers" / "k.yaml"
    assert (und.controller, passive.controller) == (None, None)
    assert experiment.cases_for({"driver": {}}, tmp_path)[2] == experiment.cases()[2]


@needs_loop
def test_experiment_config_flag_runs_every_case_on_that_config(tmp_path, capsys):
    """--config: the loop rate, the realism and the controller come from the run config
    (here the shipped 10 kHz bench with k_M spread added), for all three cases."""
    import yaml

    from hilrt.rt.formats.logread import read_log
    from hilrt.rt.paths import CONFIG_DIR
    from hilrt.tools.cli.main import main

    cfg = yaml.safe_load((CONFIG_DIR / "bench-10khz.yaml").read_text())
    cfg["controller"] = str(CONFIG_DIR / "controllers" / "hinf_10khz.yaml")
    cfg["driver"]["plant"] = str(CONFIG_DIR / "plants" / "stewart_undamped.yaml")
    cfg["driver"]["realism"] = {"force_constant_rel": 0.1}
    path = tmp_path / "run.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "exp"
    args = ["experiment", "fixed", "--freq", "15", "--duration", "1"]
    assert main([*args, "--out", str(out), "--keep-logs", "--config", str(path)]) == 0
    assert str(path) in capsys.readouterr().out
    for name in ("undamped", "passive", "hinf"):
        assert read_log(out / f"{name}.mcap").run["period_ns"] == "100000", name  # 10 kHz
        assert "force_constant_rel" in read_log(out / f"{name}.mcap").run["driver"], name
    assert read_log(out / "hinf.mcap").run["controller_path"].endswith("hinf_10khz.yaml")


@needs_loop
def test_experiment_fixed_horizontal_base_motion_is_predicted_and_exact(tmp_path, capsys):
    """`--axis x`: the base moves along x; payload amplitudes equal the exact sampled loop's
    response to base x, and no paper figure is printed beside them (the paper has no such test)."""
    from hilrt.tools.cli.main import main

    out, f_hz = tmp_path / "fixed-x", 30.0
    assert main(["experiment", "fixed", "--axis", "x", "--freq", str(f_hz), "--duration", "3",
                 "--out", str(out)]) == 0  # fmt: skip
    text = capsys.readouterr().out
    assert "horizontal base motion along x" in text
    with open(out / "comparison.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    period = _period_s()
    by_case = {c.label: c for c in experiment.cases()}
    for r in rows:
        assert r["paper_db"] == "-" and r["paper_reduction_db"] == "-"
        assert r["figure"] == ("predicted" if r["axis"] == "x" else "predicted+internal")
        if r["axis"] == "x":
            exact = 0.5 * _exact_response(by_case[r["configuration"]], period, np.array([f_hz]), 0)
            got = float(r["run_mps2"])
            assert abs(20 * math.log10(got / exact[0, 0])) < 0.2, (r, exact)


def _experiment(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hilrt.tools.cli.main", "experiment", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=900,
        check=False,
    )


# A short sweep with no resonance inside it (every maximum at an end of the range): quick,
# and nothing for the analysis to resolve.
QUICK_SWEEP = ("sweep", "--f0", "60", "--f1", "90", "--sweep-duration", "1.5", "--tail", "0.2")
PROGRESS = re.compile(r"^experiment sweep: (\d+)/3 cases, \d+ s elapsed, about \d+ s left$")


@needs_loop
def test_experiment_sweep_writes_into_the_current_folder_and_jobs_agree(tmp_path):
    """No --out: experiment-sweep/ in the current folder (none in the checkout), every file
    written listed at the end; progress lines with the time left; the cases on two worker
    processes give byte for byte the files of one after the other. The live view's default
    port is held meanwhile (by this test, or another run): the cases, side by side, need none."""
    from hilrt.rt.formats.runconfig import LIVE_DEFAULT_HOST, LIVE_DEFAULT_PORT
    from hilrt.rt.paths import PROJECT_ROOT

    holder = socket.socket()
    with contextlib.suppress(OSError):  # taken already: held by someone else, as well
        holder.bind((LIVE_DEFAULT_HOST, LIVE_DEFAULT_PORT))
        holder.listen()
    outs = {}
    with holder:
        for jobs in ("1", "2"):
            cwd = tmp_path / f"jobs{jobs}"
            cwd.mkdir()
            done = _experiment(cwd, *QUICK_SWEEP, "--jobs", jobs)
            assert done.returncode == 0, done.stderr
            lines = done.stdout.splitlines()
            assert f"on {jobs} process" in lines[0] and lines[0].startswith("running 3 cases")
            steps = [int(m.group(1)) for line in lines if (m := PROGRESS.match(line))]
            assert steps == [1, 2, 3], done.stdout
            folder = cwd / "experiment-sweep"
            assert [p.name for p in cwd.iterdir()] == ["experiment-sweep"]
            head = lines.index(next(line for line in lines if line.startswith("wrote ")))
            listed = [cwd / line.strip() for line in lines[head + 1 :]]
            assert lines[head] == f"wrote {len(listed)} files into experiment-sweep/:"
            assert sorted(listed) == sorted(folder.iterdir())  # every file, and only those
            names = {p.name for p in listed}
            assert {"comparison.csv", "currents.csv", "hinf_results.csv"} <= names
            outs[jobs] = {p.name: p.read_bytes() for p in listed if p.suffix in (".csv", ".md")}
    assert not (PROJECT_ROOT / "experiment-sweep").exists()
    assert outs["1"] == outs["2"]


def test_experiment_jobs_must_be_positive(tmp_path):
    done = _experiment(tmp_path, *QUICK_SWEEP, "--jobs", "0")
    assert done.returncode == 2 and done.stdout == ""
    (line,) = done.stderr.strip().splitlines()
    assert "--jobs: must be a positive integer" in line
    assert list(tmp_path.iterdir()) == []
