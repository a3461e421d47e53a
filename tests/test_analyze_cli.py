"""`hilrt analyze`, `compare`, `export` on synthetic MCAP logs with known signals."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from synthlog import PERIOD_NS, empty_ticks, write_log

from hilrt.rt.signals.excitation import parse_excitation
from hilrt.tools.cli.main import main

PERIOD_S = PERIOD_NS * 1e-9
SWEEP = {
    "type": "sweep",
    "f0_hz": 5.0,
    "f1_hz": 40.0,
    "duration_s": 20.0,
    "amplitude_mps2": 0.5,
    "ramp_s": 0.0,
    "axis": "z",
}


def _amplitudes(f: np.ndarray, peak_z: float = 4.0) -> np.ndarray:
    """Closed-form payload amplitudes (x, y, z) in m/s^2 against frequency in Hz."""
    return np.column_stack(
        [
            0.3 + 0.01 * f,
            0.2 + 0.6 * np.exp(-(((f - 12.0) / 4.0) ** 2)),
            0.5 + peak_z * np.exp(-(((f - 15.0) / 3.0) ** 2)),
        ]
    )


def _sweep_log(path: Path, peak_z: float = 4.0, sweep=SWEEP, tail_s: float = 0.5) -> Path:
    gen = parse_excitation(sweep, period_s=PERIOD_S)
    n = int((gen.duration_s + tail_s) / PERIOD_S)
    t = np.arange(n) * PERIOD_S
    ticks = empty_ticks(n)
    ticks["base_accel_mps2"] = gen.generate(n)
    f, ph = gen.frequency_hz(t), gen.phase(t)
    ticks["payload_accel_mps2"] = _amplitudes(f, peak_z) * np.sin(ph - 0.4)[:, None]
    ticks["current_cmd_a"] = 0.05 * np.sin(ph)[:, None] * np.arange(1, 7)
    ticks["wake_latency_ns"] = 20_000 + (np.arange(n) % 97) * 100
    ticks["overruns"] = (np.arange(n) > n // 2).astype(np.uint64)
    return write_log(
        path,
        ticks,
        {"driver": {"name": "sim", "excitation": dict(sweep)}},
        controller={"saturation": {"current_limit_a": 0.42}},
    )


@pytest.fixture(scope="module")
def sweep_log(tmp_path_factory) -> Path:
    return _sweep_log(tmp_path_factory.mktemp("logs") / "sweep.mcap")


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_analyze_sweep_tables_and_plots(sweep_log, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["analyze", str(sweep_log), "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "resonance_hz" in printed and "magnification_db" in printed
    rows = {r["axis"]: r for r in _read_csv(out / "results.csv")}
    # z: Gaussian peak of 4.5 m/s^2 at 15 Hz; y: 0.8 m/s^2 at 12 Hz
    assert float(rows["z"]["amplitude_mps2"]) == pytest.approx(4.5, rel=0.01)
    assert float(rows["z"]["resonance_hz"]) == pytest.approx(15.0, abs=0.05)
    assert float(rows["z"]["magnification_db"]) == pytest.approx(
        20 * math.log10(4.5 / 0.5), abs=0.09
    )
    assert float(rows["y"]["amplitude_mps2"]) == pytest.approx(0.8, rel=0.01)
    assert float(rows["y"]["resonance_hz"]) == pytest.approx(12.0, abs=0.05)
    # the tracked curve against the closed form, everywhere within 1 %
    curve = _read_csv(out / "curves.csv")
    f = np.array([float(r["freq_hz"]) for r in curve])
    amp = np.array([[float(r[f"payload_{a}_mps2"]) for a in "xyz"] for r in curve])
    assert np.max(np.abs(amp / _amplitudes(f) - 1)) < 0.01
    md = (out / "results.md").read_text()
    assert f"| z | {float(rows['z']['resonance_hz']):.3f} |" in md
    for png in ("amplitude_frequency.png", "leg_currents.png", "timing.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp left


def test_analyze_fixed_sine_amplitude_and_phase(tmp_path, capsys):
    sine = {"type": "sine", "frequency_hz": 15.0, "amplitude_mps2": 0.5, "ramp_s": 0.0}
    gen = parse_excitation(sine, period_s=PERIOD_S)
    n = int(4.0 / PERIOD_S)
    t = np.arange(n) * PERIOD_S
    ticks = empty_ticks(n)
    ticks["base_accel_mps2"] = gen.generate(n)
    w = 2 * np.pi * 15.0
    ticks["payload_accel_mps2"] = np.column_stack(
        [0.9 * np.sin(w * t - 0.5), 0.3 * np.sin(w * t + 1.0), 2.5 * np.sin(w * t - 1.2)]
    )
    ticks["current_cmd_a"][:, 3] = 0.42 * np.sin(w * t)
    log = write_log(tmp_path / "fixed.mcap", ticks, {"driver": {"excitation": sine}})
    out = tmp_path / "out"
    assert main(["analyze", str(log), "--out", str(out)]) == 0
    rows = {r["axis"]: r for r in _read_csv(out / "results.csv")}
    for axis, amp, ph in (("x", 0.9, -0.5), ("y", 0.3, 1.0), ("z", 2.5, -1.2)):
        assert float(rows[axis]["amplitude_mps2"]) == pytest.approx(amp, rel=1e-3)
        assert float(rows[axis]["phase_deg"]) == pytest.approx(math.degrees(ph), abs=0.1)
        assert float(rows[axis]["resonance_hz"]) == 15.0
    assert "0.420" in capsys.readouterr().out  # peak current of leg 4


def test_analyze_random_h1(tmp_path):
    import scipy.signal

    rnd = {"type": "random", "f0_hz": 5.0, "f1_hz": 100.0, "rms_mps2": 0.5, "ramp_s": 0.0}
    gen = parse_excitation(rnd, period_s=PERIOD_S, seed=3)
    n = int(40.0 / PERIOD_S)
    base = gen.generate(n)
    ticks = empty_ticks(n)
    ticks["base_accel_mps2"] = base
    wn, z = 2 * np.pi * 20.0, 0.1  # known 2nd-order filter, peak ~ 1/(2 z) at 20 Hz
    b, a = scipy.signal.bilinear([wn * wn], [1, 2 * z * wn, wn * wn], fs=1 / PERIOD_S)
    ticks["payload_accel_mps2"] = np.column_stack(
        [0.5 * base[:, 2], 0.1 * base[:, 2], scipy.signal.lfilter(b, a, base[:, 2])]
    )
    log = write_log(tmp_path / "rnd.mcap", ticks, {"driver": {"excitation": rnd}})
    out = tmp_path / "out"
    assert main(["analyze", str(log), "--out", str(out)]) == 0
    rows = {r["axis"]: r for r in _read_csv(out / "results.csv")}
    _, h = scipy.signal.freqz(b, a, worN=np.linspace(5, 100, 20000), fs=1 / PERIOD_S)
    assert float(rows["z"]["amplitude_mps2"]) == pytest.approx(np.abs(h).max(), rel=0.05)
    assert float(rows["z"]["resonance_hz"]) == pytest.approx(19.8, abs=1.5)
    assert float(rows["x"]["amplitude_mps2"]) == pytest.approx(0.5, rel=1e-6)
    assert (out / "h1.png").is_file()


def test_compare_overlays_runs(sweep_log, tmp_path, capsys):
    other = _sweep_log(tmp_path / "damped.mcap", peak_z=1.0)
    out = tmp_path / "cmp"
    assert main(["compare", str(sweep_log), str(other), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    rows = _read_csv(out / "compare.csv")
    assert [r["run"] for r in rows] == ["sweep", "damped"]
    # z reduction: 20 log10(4.5 / 1.5)
    assert float(rows[0]["z_db"]) - float(rows[1]["z_db"]) == pytest.approx(
        20 * math.log10(4.5 / 1.5), abs=0.1
    )
    assert "reduction" in text and (out / "compare.png").is_file()


def _hilrt(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hilrt.tools.cli.main", *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def _listed(stdout: str, folder: Path) -> list[Path]:
    """The files a command says it wrote into ``folder``: the lines after its
    'wrote N files into FOLDER/:' line, N checked."""
    lines = stdout.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("wrote "))
    n = int(lines[head].split()[1])
    assert lines[head] == f"wrote {n} files into {folder}/:", lines[head]
    listed = [Path(line.strip()) for line in lines[head + 1 :]]
    assert len(listed) == n and all(line.startswith("  ") for line in lines[head + 1 :])
    return listed


def _notes(stdout: str) -> list[str]:
    return [line for line in stdout.splitlines() if " note (" in f" {line}"]


def test_analyze_lists_every_file_it_wrote(sweep_log, tmp_path):
    out = tmp_path / "out"
    done = _hilrt("analyze", str(sweep_log), "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stderr
    listed = _listed(done.stdout, out)
    assert sorted(listed) == sorted(out.iterdir())  # every file, and only those
    assert {p.suffix for p in listed} == {".csv", ".md", ".png"}


def test_compare_warns_of_a_maximum_at_the_range_edge_as_analyze_does(sweep_log, tmp_path):
    """A run swept from 20 Hz, above its 15 Hz z resonance: its z maximum is at the range's
    lower end. compare prints, per run, the very note lines analyze prints for it."""
    high = _sweep_log(tmp_path / "high.mcap", sweep={**SWEEP, "f0_hz": 20.0})
    analyzed = {}
    for log in (sweep_log, high):
        done = _hilrt("analyze", str(log), "--out", str(tmp_path / log.stem), "--no-progress")
        assert done.returncode == 0, done.stderr
        analyzed[log.stem] = _notes(done.stdout)
    assert any(n.startswith("note (z): maximum at the end") for n in analyzed["high"])
    assert not any(n.startswith("note (z)") for n in analyzed["sweep"])  # z peak inside
    out = tmp_path / "cmp"
    done = _hilrt("compare", str(sweep_log), str(high), "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stderr
    expected = [f"{stem}: {n}" for stem, notes in analyzed.items() for n in notes]
    assert _notes(done.stdout) == expected
    assert sorted(_listed(done.stdout, out)) == sorted(out.iterdir())


def test_export_csv_reads_back(sweep_log, tmp_path):
    out = tmp_path / "e.csv"
    assert (
        main(
            [
                "export",
                str(sweep_log),
                "--channels",
                "payload_accel_mps2,current_cmd_a",
                "--format",
                "csv",
                "-o",
                str(out),
            ]
        )
        == 0
    )
    with open(out, newline="") as f:
        r = csv.reader(f)
        header = next(r)
        rows = [list(map(float, row)) for _, row in zip(range(50), r, strict=False)]
    assert header[:2] == ["tick", "t_ns"]
    assert header[2:5] == ["payload_accel_mps2_x", "payload_accel_mps2_y", "payload_accel_mps2_z"]
    assert header[5:] == [f"current_cmd_a_{i}" for i in range(1, 7)]
    from hilrt.rt.formats.logread import read_log

    ticks = read_log(sweep_log).ticks[:50]
    got = np.array(rows)
    assert np.array_equal(got[:, 0], ticks["tick"])
    assert np.array_equal(got[:, 2:5], ticks["payload_accel_mps2"])  # repr round-trips
    assert np.array_equal(got[:, 5:], ticks["current_cmd_a"])


def test_export_parquet_when_pyarrow_present(sweep_log, tmp_path):
    out = tmp_path / "e.parquet"
    try:
        import pyarrow.parquet as pq
    except ImportError:
        assert (
            main(
                [
                    "export",
                    str(sweep_log),
                    "--channels",
                    "mode",
                    "--format",
                    "parquet",
                    "-o",
                    str(out),
                ]
            )
            == 2
        )
        assert not out.exists()
        return
    assert (
        main(
            ["export", str(sweep_log), "--channels", "mode", "--format", "parquet", "-o", str(out)]
        )
        == 0
    )
    assert pq.read_table(out).num_rows > 0


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hilrt.tools.cli.main", *args],
        capture_output=True,
        text=True,
        check=False,
    )


def _bad_inputs(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("hello, not a log\n")
    no_ticks = write_log(
        tmp_path / "noticks.mcap", empty_ticks(0), {"driver": {"excitation": SWEEP}}
    )
    n = 20000
    nan_payload = empty_ticks(n)
    nan_payload["payload_accel_mps2"] = np.nan
    nan_log = write_log(tmp_path / "nan.mcap", nan_payload, {"driver": {"excitation": SWEEP}})
    short = dict(SWEEP, duration_s=0.4)
    short_log = _sweep_log(tmp_path / "short.mcap", sweep=short, tail_s=0.0)
    no_cfg = write_log(tmp_path / "nocfg.mcap", empty_ticks(100), None)
    # a sharp mode swept far too fast: 0.05 Hz wide at 15 Hz, 5-40 Hz in 20 s
    sharp = _sweep_log(tmp_path / "sharp.mcap")
    from hilrt.rt.formats.logread import read_log

    t = read_log(sharp).ticks
    gen = parse_excitation(SWEEP, period_s=PERIOD_S)
    ts = t["tick"] * PERIOD_S
    f, ph = gen.frequency_hz(ts), gen.phase(ts)
    amp = 0.5 + 5.0 / (1 + ((f - 15.0) / 0.025) ** 2)
    t["payload_accel_mps2"] = (amp * np.sin(ph))[:, None]
    sharp = write_log(tmp_path / "sharp.mcap", t, {"driver": {"excitation": SWEEP}})
    return {
        "not mcap": (not_mcap, "not an MCAP file"),
        "missing": (tmp_path / "nope.mcap", "file not found"),
        "no ticks": (no_ticks, "tick"),
        "no payload": (nan_log, "payload_accel_mps2"),
        "too short": (short_log, "too short"),
        "no config": (no_cfg, "cannot tell what to analyse"),
        "too coarse/fast": (sharp, "sweep too"),
    }


def test_bad_inputs_exit_2_one_line_no_outputs(tmp_path, capsys):
    cases = _bad_inputs(tmp_path)
    for name, (log, message) in cases.items():
        out = tmp_path / f"out-{name.replace(' ', '_').replace('/', '_')}"
        assert main(["analyze", str(log), "--out", str(out)]) == 2, name
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], (name, lines)
        assert lines[0].startswith("hilrt analyze: error: ") and log.name in lines[0]
        assert not out.exists(), name
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]
    # the real command, in its own process: exit status 2 and one line
    out = tmp_path / "out-proc"
    p = _run_cli("analyze", str(cases["too short"][0]), "--out", str(out))
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert "too short" in p.stderr and not out.exists()
    # export: unknown channel, and bad input file
    out = tmp_path / "x.csv"
    assert (
        main(["export", str(cases["no config"][0]), "--channels", "nonsense", "-o", str(out)]) == 2
    )
    assert "unknown channel" in capsys.readouterr().err and not out.exists()
    assert main(["export", str(cases["not mcap"][0]), "--channels", "mode", "-o", str(out)]) == 2
    assert not out.exists()
    assert (
        main(
            [
                "compare",
                str(cases["not mcap"][0]),
                str(cases["too short"][0]),
                "--out",
                str(tmp_path / "cmp"),
            ]
        )
        == 2
    )
    assert not (tmp_path / "cmp").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_unknown_kind_is_refused_before_the_log_is_read(sweep_log, tmp_path, capsys):
    out = tmp_path / "o"
    for log in (sweep_log, tmp_path / "missing.mcap"):  # the log is not looked at
        assert main(["analyze", str(log), "--kind", "step", "--out", str(out)]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and "--kind" in lines[0] and "'step'" in lines[0], lines
        assert "missing.mcap" not in lines[0]
    assert not out.exists()


def test_progress_bar_on_request(sweep_log, tmp_path, capsys):
    assert main(["analyze", str(sweep_log), "--out", str(tmp_path / "o"), "--progress"]) == 0
    err = capsys.readouterr().err
    assert "100%" in err and "[" in err
