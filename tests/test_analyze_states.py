"""`hilrt analyze` shows the supervisor: per-state tick counts in its summary, the state
timeline in its plots; a version-1 log (no state recorded) still analyzes."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from synthlog import PERIOD_NS, empty_ticks, write_log

from hilrt.rt.core import supervisor as sv
from hilrt.rt.formats import logschema as ls
from hilrt.rt.signals.excitation import parse_excitation
from hilrt.tools.analysis.fits import supervisor_summary
from hilrt.tools.cli.main import main

PERIOD_S = PERIOD_NS * 1e-9
SINE = {"type": "sine", "frequency_hz": 15.0, "amplitude_mps2": 0.5, "ramp_s": 0.0}
SEGMENTS = [(sv.DISARMED, 500), (sv.ARMING, 250), (sv.ACTIVE, 12000), (sv.FAULT, 7250)]


def _sine_ticks(n: int) -> np.ndarray:
    gen = parse_excitation(SINE, period_s=PERIOD_S)
    t = np.arange(n) * PERIOD_S
    ticks = empty_ticks(n)
    ticks["base_accel_mps2"] = gen.generate(n)
    ticks["payload_accel_mps2"][:, 2] = 2.0 * np.sin(2 * np.pi * 15.0 * t - 0.3)
    return ticks


def _png_height(path: Path) -> int:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">I", head[20:24])[0]


def test_summary_counts_each_state_and_plots_show_the_timeline(tmp_path, capsys):
    n = sum(m for _, m in SEGMENTS)
    ticks = _sine_ticks(n)
    ticks["supervisor_state"] = np.concatenate([np.full(m, s) for s, m in SEGMENTS])
    log = write_log(tmp_path / "run.mcap", ticks, {"driver": {"excitation": SINE}})
    out = tmp_path / "out"
    assert main(["analyze", str(log), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    want = ", ".join(f"{sv.STATE_NAMES[s]} {m}" for s, m in SEGMENTS)
    assert f"supervisor ticks: {want}; 3 transitions" in text
    # the timeline: one span per segment, in order
    starts = np.cumsum([0] + [m for _, m in SEGMENTS])
    spans = supervisor_summary(ticks["supervisor_state"]).spans
    assert spans == [
        (int(starts[i]), int(starts[i + 1]), sv.STATE_NAMES[s]) for i, (s, _) in enumerate(SEGMENTS)
    ]
    # the leg-current figure grows a state strip (8 x 5 in instead of 8 x 4 in)
    from hilrt.tools.analysis import plots

    t = np.arange(n) * PERIOD_S
    plots.leg_currents(t, ticks["current_cmd_a"], 0.42, tmp_path / "plain.png")
    h2, h1 = _png_height(out / "leg_currents.png"), _png_height(tmp_path / "plain.png")
    assert h2 == round(h1 * 5 / 4)


def _v1_log(tmp_path: Path) -> Path:
    n = 5000
    ticks = _sine_ticks(n)
    ticks["mode"] = ls.MODE_ACTIVE
    return write_log(tmp_path / "v1.mcap", ticks, {"driver": {"excitation": SINE}}, version=1)


def test_a_version_1_log_still_analyzes(tmp_path, capsys):
    log = _v1_log(tmp_path)
    out = tmp_path / "out"
    assert main(["analyze", str(log), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    # v1 knew only off/active: the state is derived from the mode (all active here)
    assert "supervisor ticks: ACTIVE 5000; 0 transitions" in text
    assert (out / "leg_currents.png").is_file() and (out / "timing.png").is_file()


def test_summary_of_an_empty_column():
    s = supervisor_summary(np.zeros(0, dtype=np.uint8))
    assert s.spans == [] and s.transitions == 0 and set(s.ticks.values()) == {0}
