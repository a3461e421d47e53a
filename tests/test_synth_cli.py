"""`hilrt synth` and `hilrt calibrate` as real processes: bad input gives one line on stderr
naming the file and field, exit status 2 and no file written; calibrate fits and rewrites
only its values. (The one successful full synthesis runs in test_synthesis.py.)
"""

from __future__ import annotations

import dataclasses
import math
import re
import subprocess
import sys
import time
from typing import Any

import numpy as np
import pytest
import yaml
from test_platform import edited

from hilrt.rt.formats.ssfile import to_statespace
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.paths import PLANTS_DIR, PLATFORM_FILE, PROJECT_ROOT
from hilrt.tools.design.calibrate import (
    PARAMETERS,
    calibrate,
    cost_of,
    current_values,
    match,
    update_text,
    with_values,
    write_values,
)


def hilrt(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hilrt.tools.cli.main", *args],
        capture_output=True,
        text=True,
        cwd=PROJECT_ROOT,
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def data() -> dict[str, Any]:
    return load_yaml_mapping(PLATFORM_FILE)


BAD_PLATFORMS = [
    ("payload.mass_kg", ..., "payload.mass_kg"),
    ("top_platform.mass_kg", -3.29, "top_platform.mass_kg"),
    ("legs.stiffness_n_per_m", 0.0, "legs.stiffness_n_per_m"),
    ("geometry.leg_length_m", 0.06, "geometry.leg_length_m"),
    (
        "payload.inertia_kgm2",
        [[0.0056, 0.001, 0.0], [0.0, 0.0056, 0.0], [0.0, 0.0, 0.0087]],
        "payload.inertia_kgm2",
    ),
    (
        "top_platform.inertia_kgm2",
        [[0.041, 0.0, 0.0], [0.0, 0.044, 0.0], [0.0, 0.0, -0.08]],
        "top_platform.inertia_kgm2",
    ),
    # strictly proper Wu: D12 = 0 breaks hinfsyn's rank condition (refused before synthesis)
    (
        "synthesis.weights.Wu",
        {"num": [80.0, 8.0], "den": [1.0, 500.0, 50.0]},
        "synthesis.weights.Wu",
    ),
    # passes parsing, but Wn(0) = 0 and the accelerations' zeros at s = 0 make
    # [A - jwI, B1; C2, D21] lose rank at w = 0: hinfsyn itself fails (fast)
    ("synthesis.weights.Wn", {"num": [1.0, 0.0], "den": [1.0, 3000.0]}, "synthesis.weights"),
    ("synthesis.order", 100, "synthesis.order"),
    ("synthesis.rate_hz", 150.0, "synthesis.rate_hz"),
    ("synthesis.discretization", "euler", "synthesis.discretization"),
]


def _assert_refused(proc: subprocess.CompletedProcess, command: str, *names: str) -> str:
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"hilrt {command}: error: ")
    for name in names:
        assert name in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize(
    ("key", "value", "field"), BAD_PLATFORMS, ids=[b[0] for b in BAD_PLATFORMS]
)
def test_synth_refuses_bad_platform(tmp_path, data, key, value, field):
    platform = tmp_path / "platform.yaml"
    platform.write_text(yaml.safe_dump(edited(data, key, value)))
    out = tmp_path / "out"
    out.mkdir()
    proc = hilrt("synth", str(platform), "-o", str(out / "hinf.yaml"))
    _assert_refused(proc, "synth", f"{platform}: {field}: ")
    assert list(out.iterdir()) == []


@pytest.mark.parametrize(
    ("flags", "field"),
    [(["--order", "100"], "--order"), (["--order", "0"], "--order"), (["--rate", "150"], "--rate")],
)
def test_synth_refuses_bad_flags(tmp_path, flags, field):
    out = tmp_path / "out"
    out.mkdir()
    proc = hilrt("synth", str(PLATFORM_FILE), "-o", str(out / "hinf.yaml"), *flags)
    line = _assert_refused(proc, "synth", f"{field}: ")
    if flags[1] == "100":  # the full order: plant 12 + 6 copies of the weights + 6 Pade
        from hilrt.tools.design.synthesis import parse_settings

        settings = parse_settings(yaml.safe_load(PLATFORM_FILE.read_text()), None)
        nw = sum(len(settings.weights[k].den) - 1 for k in ("W1", "Wu", "Wn"))
        assert f"larger than the full order {12 + 6 * nw + 6}" in line
    assert list(out.iterdir()) == []


def test_synth_refuses_missing_and_malformed_files(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    missing = tmp_path / "nope.yaml"
    _assert_refused(hilrt("synth", str(missing), "-o", str(out / "c.yaml")), "synth", str(missing))
    broken = tmp_path / "broken.yaml"
    broken.write_text("format: hilrt.platform/1\ngeometry: {height_m: [\n")
    line = _assert_refused(hilrt("synth", str(broken), "-o", str(out / "c.yaml")), "synth")
    assert str(broken) in line and "malformed YAML" in line
    assert list(out.iterdir()) == []


def test_synth_plant_only_writes_the_plant_files_of_the_platform(tmp_path, data):
    """--plant-only: the two plant files of the given platform in seconds, no controller;
    the leg-force -> stroke DC gain is E6 / k of the edited springs (python-control)."""
    k = 5.2e4
    platform = tmp_path / "platform.yaml"
    platform.write_text(yaml.safe_dump(edited(data, "legs.stiffness_n_per_m", k)))
    plants = tmp_path / "plants"
    plants.mkdir()
    t0 = time.monotonic()
    proc = hilrt("synth", str(platform), "--plant-only", "--plants-dir", str(plants))
    assert proc.returncode == 0, proc.stderr
    assert time.monotonic() - t0 < 60
    assert sorted(p.name for p in plants.iterdir()) == [
        "stewart_passive.yaml",
        "stewart_undamped.yaml",
    ]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plants", "platform.yaml"]
    assert "H-infinity" not in proc.stdout and "no controller" in proc.stdout
    for name in ("stewart_undamped.yaml", "stewart_passive.yaml"):
        sys_ = to_statespace(plants / name)
        names = [sys_.input_labels, sys_.output_labels]
        forces = [i for i, n in enumerate(names[0]) if n.startswith("leg") and "force" in n]
        strokes = [i for i, n in enumerate(names[1]) if n.startswith("leg") and "stroke" in n]
        dc = np.asarray(sys_.dcgain())[np.ix_(strokes, forces)]
        np.testing.assert_allclose(dc, np.eye(6) / k, atol=1e-12)
    both = hilrt("synth", str(platform), "--plant-only", "-o", str(tmp_path / "k.yaml"))
    _assert_refused(both, "synth", "--output: ")


# ---------------------------------------------------------------- hilrt calibrate


def test_match_agrees_with_python_control(data):
    """The calibration's model peaks, against a dense python-control grid of the plant file."""
    rows = {(r.config, r.axis): r for r in match(data, "p.yaml")}
    P = to_statespace(PLANTS_DIR / "stewart_undamped.yaml")
    f = np.geomspace(5.0, 100.0, 20000)
    T = P["payload_accel_z", "base_accel_z"]
    mag = np.abs(T.frequency_response(2 * np.pi * f).complex).ravel()
    z = rows[("undamped", "z")]
    assert z.model_db == pytest.approx(20 * np.log10(mag.max()), abs=0.01)
    assert z.model_hz == pytest.approx(f[mag.argmax()], abs=0.01)
    assert z.model_amplitude_mps2 == pytest.approx(0.5 * z.model_gain)
    assert (z.paper_hz, z.paper_amplitude_mps2, z.paper_db) == (14.562, 10.878, 26.752)


def test_calibrate_recovers_from_perturbed_values(data):
    shipped_cost = cost_of(data, "p.yaml")
    start = current_values(data, "p.yaml")
    start[:3] += [-0.003, 0.004, -0.008]  # payload CoM, m
    start[3] -= 0.01  # base joint radius, m
    start[4] -= 4.0  # top joint half angle, deg
    start[5:] *= [0.6, 1.5]  # damping, N*s/m
    fit = calibrate(data, "p.yaml", start=start, max_nfev=20)
    assert fit.start_cost > 10 * shipped_cost
    assert fit.cost <= shipped_cost
    # the reported cost is that of the returned (rounded) values
    assert cost_of(with_values(data, fit.values)) == pytest.approx(fit.cost, rel=1e-12)
    for p, v in zip(PARAMETERS, fit.values, strict=True):
        assert p.lower <= v <= p.upper


def test_update_text_keeps_everything_else():
    text = PLATFORM_FILE.read_text()
    data = yaml.safe_load(text)
    values = [0.0123, -0.0045, 0.0333, 0.2701, 20.5, 18.8, 61.2]
    new = update_text(text, values)
    old_lines, new_lines = text.splitlines(), new.splitlines()
    assert len(old_lines) == len(new_lines)
    changed = [(a, b) for a, b in zip(old_lines, new_lines, strict=True) if a != b]
    assert len(changed) == 5  # com list, radius, half angle, two damping lines
    for a, b in changed:
        assert a.split(":")[0] == b.split(":")[0]  # same key, same indentation
        if "#" in a:  # comments kept verbatim
            assert a[a.index("#") :] == b[b.index("#") :]
    assert yaml.safe_load(new) == with_values(data, values)
    assert yaml.safe_load(new)["top_platform"]["com_offset_m"] == [0.0, 0.0, 0.0]


def test_calibrate_cli_writes_only_its_values(tmp_path, data):
    platform = tmp_path / "platform.yaml"
    original = PLATFORM_FILE.read_text()
    platform.write_text(original)
    proc = hilrt("calibrate", str(platform), "--write", "--max-nfev", "3")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    for axis in ("x", "y", "z"):
        assert re.search(rf"^undamped\s+{axis}\s", proc.stdout, re.MULTILINE)
        assert re.search(rf"^passive\s+{axis}\s", proc.stdout, re.MULTILINE)
    assert "26.752" in proc.stdout and "17.739" in proc.stdout  # the paper's z column
    m = re.search(r"fitted (\S+)$", proc.stdout, re.MULTILINE)
    written = load_yaml_mapping(platform)
    assert cost_of(written) == pytest.approx(float(m.group(1)), abs=1e-4)
    assert float(m.group(1)) <= cost_of(data) + 1e-4
    # the comments are all still there, nothing else changed
    comments = [ln for ln in original.splitlines() if ln.lstrip().startswith("#")]
    assert comments == [
        ln for ln in platform.read_text().splitlines() if ln.lstrip().startswith("#")
    ]
    keep = with_values(written, current_values(data, "p"))
    assert keep == data
    assert sorted(p.name for p in tmp_path.iterdir()) == ["platform.yaml"]
    # printed fitted values are the written ones
    for p in PARAMETERS:
        line = re.search(rf"^{re.escape(p.name)}\s+\S+\s+(\S+)$", proc.stdout, re.MULTILINE)
        node: Any = written
        for k in p.path:
            node = node[k]
        assert float(line.group(1)) == pytest.approx(node, abs=10.0**-p.decimals)


def test_calibrate_cli_refuses_bad_platform(tmp_path, data):
    platform = tmp_path / "platform.yaml"
    text = yaml.safe_dump(edited(data, "payload.mass_kg", -1.0))
    platform.write_text(text)
    proc = hilrt("calibrate", str(platform), "--write")
    _assert_refused(proc, "calibrate", f"{platform}: payload.mass_kg: ")
    assert platform.read_text() == text
    # a valid platform whose payload CoM height lies outside the fit's 0..0.08 m bounds
    platform.write_text(yaml.safe_dump(edited(data, "payload.com_offset_m", [0.0, 0.0, 0.09])))
    proc = hilrt("calibrate", str(platform))
    _assert_refused(proc, "calibrate", f"{platform}: payload.com_offset_m[2]: ", "bounds")


def test_write_values_refuses_flow_style_sections(tmp_path, data):
    """A file whose legs section is a flow mapping can't be edited textually: refused, unchanged."""
    platform = tmp_path / "platform.yaml"
    text = yaml.safe_dump(data, default_flow_style=True)
    platform.write_text(text)
    from hilrt.rt.errors import InputError

    with pytest.raises(InputError) as info:
        write_values(platform, current_values(data, "p"))
    assert info.value.source == str(platform)
    assert platform.read_text() == text


def test_calibrate_report_prints_the_files_values_and_writes_nothing(tmp_path, data):
    platform = tmp_path / "platform.yaml"
    platform.write_text(PLATFORM_FILE.read_text())
    proc = hilrt("calibrate", str(platform), "--report")
    assert proc.returncode == 0, proc.stderr
    assert platform.read_text() == PLATFORM_FILE.read_text()
    m = re.search(r"of the file's values: (\S+)$", proc.stdout, re.MULTILINE)
    assert float(m.group(1)) == pytest.approx(cost_of(data), abs=1e-4)
    for r in match(data):
        line = re.search(rf"^{r.config}\s+{r.axis}\s+(.+)$", proc.stdout, re.MULTILINE)
        f_model, f_paper, a_model, a_paper, db_model, db_paper = map(float, line.group(1).split())
        assert (f_paper, a_paper, db_paper) == (r.paper_hz, r.paper_amplitude_mps2, r.paper_db)
        assert f_model == pytest.approx(r.model_hz, abs=5e-4)
        assert db_model == pytest.approx(r.model_db, abs=5e-4)
        assert a_model == pytest.approx(r.model_amplitude_mps2, abs=5e-4)


# ---------------------------------------------------------------- requirements


def test_synth_paper_weights_at_1khz_is_refused_naming_the_margin(tmp_path):
    """The paper-era design misses the requirements: exit 1, each named, nothing written."""
    out = tmp_path / "out"
    out.mkdir()
    proc = hilrt(
        "synth", "--weights", "paper", "--rate", "1000", "--no-robustness",
        "-o", str(out / "k.yaml"), timeout=900,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    # over the CAN window (0.6-1.0 ticks) it is unstable or below the gain margin somewhere
    assert re.search(r"requirement missed: (stability|gain margin up)", proc.stderr)
    assert "requirement missed: latency" in proc.stderr or "unstable at" in proc.stderr
    assert "refused, nothing written" in proc.stderr
    assert list(out.iterdir()) == []
    assert "uniform gain margin up" in proc.stdout  # the table is printed


def test_check_passes_the_shipped_1khz_and_fails_a_hand_edited_one(tmp_path):
    from hilrt.rt.formats.ssfile import load_controller, save_controller
    from hilrt.rt.paths import CONTROLLERS_DIR

    shipped = CONTROLLERS_DIR / "hinf_1khz.yaml"
    ok = hilrt("check", str(shipped), "--no-robustness")

    def missed(proc) -> set[str]:
        lines = proc.stderr.splitlines()
        return {ln.split("requirement missed: ")[1].split(":")[0] for ln in lines}

    # it passes every margin; the nominal misses it was shipped with are its provenance's
    c = load_controller(shipped)
    recorded = {
        f.split(":")[0]
        for f in c.provenance.get("requirements_overridden", [])
        if not f.startswith("robustness")
    }
    assert missed(ok) == recorded, ok.stdout + ok.stderr
    assert ok.returncode == (1 if recorded else 0)
    assert "latency window 0.6-1 ticks" in ok.stdout and "nominal 0.8)" in ok.stdout
    hot = tmp_path / "hot.yaml"  # three times the gain: beyond its margin
    assert c.provenance["margins"]["gain_up_db"] < 20 * math.log10(3.0)
    save_controller(dataclasses.replace(c, C=c.C * 3.0, D=c.D * 3.0), hot)
    bad = hilrt("check", str(hot), "--no-robustness")
    assert bad.returncode == 1
    assert "gain margin up" in missed(bad) or "stability" in missed(bad), bad.stderr
    missing = hilrt("check", str(tmp_path / "nope.yaml"))
    assert missing.returncode == 2 and "nope.yaml" in missing.stderr
