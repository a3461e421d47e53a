"""`hilrt export --format mat|mf4`: files read back with readers other than the writer and
compared sample by sample with the MCAP log as hilrt's reader reads it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from synthlog import empty_ticks, write_log

from hilrt.rt.formats.logschema import TICK_FIELDS
from hilrt.rt.paths import BENCH_CONFIG
from hilrt.tools.analysis.runlog import load_run
from hilrt.tools.cli.main import main


def _read(path: Path) -> tuple[np.ndarray, float]:
    """The log's ticks and period in s, as hilrt's reader gives them."""
    log = load_run(path, progress=False)
    return log.ticks, log.period_s


def _expected(ticks: np.ndarray, fields: list[str]) -> dict[str, np.ndarray]:
    """Signal name -> samples, as the export format is documented (vectors split)."""
    count = {f.name: f.count for f in TICK_FIELDS}
    out = {}
    for name in fields:
        if count[name] == 1:
            out[name] = ticks[name]
        else:
            labels = "xyz" if count[name] == 3 else [str(i + 1) for i in range(count[name])]
            for i, lab in enumerate(labels):
                out[f"{name}_{lab}"] = ticks[name][:, i]
    return out


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
    return a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")


@pytest.fixture(scope="module")
def demo_log(tmp_path_factory) -> Path:
    """One simulated second of the shipped bench demo, logged by the real loop."""
    path = tmp_path_factory.mktemp("demo") / "demo.mcap"
    cmd = [sys.executable, "-m", "hilrt.tools.cli.main", "run", str(BENCH_CONFIG)]
    cmd += ["--free-run", "--duration", "1", "--log", str(path), "--quiet", "--no-live"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    return path


@pytest.fixture(scope="module")
def odd_log(tmp_path_factory) -> Path:
    """Random values in every float field, NaNs, and integers past 2**53."""
    rng = np.random.default_rng(7)
    t = empty_ticks(3000)
    for f in TICK_FIELDS:
        if t.dtype[f.name].base.kind == "f":
            t[f.name] = rng.standard_normal(t[f.name].shape)
    t["payload_accel_mps2"][::17, 1] = np.nan
    t["t_ns"] += 2**60
    t["saturated_mask"] = rng.integers(0, 64, t.size)
    path = tmp_path_factory.mktemp("odd") / "odd.mcap"
    return write_log(path, t, {"driver": {"name": "sim"}})


def _mat_signals(path: Path) -> tuple[np.ndarray, dict[str, tuple[np.ndarray, str]]]:
    m = scipy.io.loadmat(path)
    names = [k for k in m if not k.startswith("__")]
    assert names == [path.stem]
    rec = m[path.stem][0, 0]
    x = rec["X"][0, 0]
    assert x["Name"][0] == "Time" and x["Unit"][0] == "s"
    y = rec["Y"]
    assert y.shape[0] == 1
    sig = {}
    for k in range(y.shape[1]):
        s = y[0, k]
        unit = s["Unit"][0] if s["Unit"].size else ""
        sig[str(s["Name"][0])] = (s["Data"], unit)
    return x["Data"], sig


@pytest.mark.parametrize("which", ["demo_log", "odd_log"])
def test_mat_round_trips_every_sample(which, request, tmp_path):
    log = request.getfixturevalue(which)
    out = tmp_path / "rec.mat"
    assert main(["export", str(log), "--format", "mat", "-o", str(out)]) == 0
    ticks, period_s = _read(log)
    time, sig = _mat_signals(out)
    assert _same(time, ticks["tick"].astype(float) * period_s)
    want = _expected(ticks, [f.name for f in TICK_FIELDS])
    assert list(sig) == list(want)
    for name, v in want.items():
        assert sig[name][0].shape == (1, ticks.size), name
        assert _same(sig[name][0], v), name
    assert sig["current_cmd_a_3"][1] == "A" and sig["leg_accel_mps2_1"][1] == "m/s^2"
    assert sig["t_ns"][1] == "ns" and sig["mode"][1] == ""


def _mf4_reader(path: Path):
    """(signal -> samples, signal -> unit, time) through mdfreader, an MDF reader that
    shares no code with the writer; else asammdf opening the file afresh."""
    try:
        import mdfreader
    except ImportError:
        from asammdf import MDF

        with MDF(path) as mdf:
            names = [c.name for c in mdf.groups[0].channels if c.name != "time"]
            sigs = {n: mdf.get(n) for n in names}
            time = next(iter(sigs.values())).timestamps
            return (
                {n: s.samples for n, s in sigs.items()},
                {n: s.unit for n, s in sigs.items()},
                time,
            )
    m = mdfreader.Mdf(str(path))
    names = [n for n in list(m) if n != m.get_channel_master(n)]
    time = m.get_channel_data(m.get_channel_master(names[0]))
    return (
        {n: m.get_channel_data(n) for n in names},
        {n: m.get_channel_unit(n) for n in names},
        time,
    )


@pytest.mark.parametrize("which", ["demo_log", "odd_log"])
def test_mf4_round_trips_every_sample(which, request, tmp_path):
    pytest.importorskip("asammdf")
    log = request.getfixturevalue(which)
    out = tmp_path / "rec.mf4"
    assert main(["export", str(log), "--format", "mf4", "-o", str(out)]) == 0
    ticks, period_s = _read(log)
    data, units, time = _mf4_reader(out)
    assert _same(time, ticks["tick"].astype(float) * period_s)
    want = _expected(ticks, [f.name for f in TICK_FIELDS])
    assert sorted(data) == sorted(want)
    for name, v in want.items():
        assert _same(data[name], v), name
    assert units["force_cmd_n_2"] == "N" and units["base_accel_mps2_z"] == "m/s^2"


def _read_back(fmt: str, path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(time in s, signal -> samples) of an exported file, read by another reader."""
    if fmt == "mat":
        time, sig = _mat_signals(path)
        return time, {n: v[0] for n, v in sig.items()}
    data, _, time = _mf4_reader(path)
    return time, data


@pytest.mark.parametrize(
    ("fmt", "fields", "start", "end"),
    [
        ("mat", ["current_cmd_a", "excitation_mps2"], 0.25, 0.5),
        ("mf4", ["payload_accel_mps2"], 0.1, 0.3),
    ],
)
def test_time_window_and_channels(demo_log, tmp_path, fmt, fields, start, end):
    if fmt == "mf4":
        pytest.importorskip("asammdf")
    out = tmp_path / f"win.{fmt}"
    args = ["export", str(demo_log), "--format", fmt, "-o", str(out)]
    args += ["--channels", ",".join(fields), "--start", str(start), "--end", str(end)]
    assert main(args) == 0
    ticks, period_s = _read(demo_log)
    t = ticks["tick"] * period_s
    kept = ticks[(t >= start) & (t <= end)]
    assert 0 < kept.size < ticks.size
    time, data = _read_back(fmt, out)
    assert _same(time, kept["tick"] * period_s)
    want = _expected(kept, ["tick", "t_ns", *fields])
    assert sorted(data) == sorted(want)
    for name, v in want.items():
        assert _same(data[name], v), name


def test_mf4_without_asammdf_is_bad_input(odd_log, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "asammdf", None)  # import fails as if not installed
    out = tmp_path / "x.mf4"
    assert main(["export", str(odd_log), "--format", "mf4", "-o", str(out)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--format" in lines[0] and "asammdf" in lines[0], lines
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        (["--start", "5"], "--start"),
        (["--start", "0.4", "--end", "0.2"], "--end"),
        (["--end", "nan"], "--end"),
        (["--format", "xls"], "--format"),
        (["--channels", "nonsense"], "--channels"),
    ],
)
def test_bad_window_or_format_exit_2_nothing_written(odd_log, tmp_path, capsys, extra, field):
    out = tmp_path / "x.mat"
    args = ["export", str(odd_log), "-o", str(out)]
    if "--format" not in extra:
        args += ["--format", "mat"]
    assert main(args + extra) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and field in lines[0], lines
    assert list(tmp_path.iterdir()) == []
