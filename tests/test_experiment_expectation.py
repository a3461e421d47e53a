"""`hilrt experiment`'s statement of what a lab should expect: the model's known
overestimate against the paper's measurement, from the paper-era design's prediction."""

from __future__ import annotations

import re

from hilrt.rt.paths import PROJECT_ROOT
from hilrt.tools.analysis.experiment import (
    MODEL_OVERESTIMATE_DB,
    PAPER_ERA_PREDICTED_REDUCTION_DB,
    expectation_text,
    report_text,
)


def test_the_overestimate_is_the_paper_era_prediction_minus_the_paper_measurement():
    text = " ".join((PROJECT_ROOT / "docs" / "model.md").read_text().split())
    m = re.search(
        r"paper-era design's nominal z reduction is predicted at ([\d.]+) dB \(5 kHz\) and "
        r"([\d.]+) dB \(1 kHz\)",
        text,
    )
    assert m, "docs/model.md states the paper-era design's predicted z reduction"
    paper_era = [float(m.group(1)), float(m.group(2))]
    assert all(abs(v - PAPER_ERA_PREDICTED_REDUCTION_DB) < 0.05 for v in paper_era), paper_era
    assert 4.0 < MODEL_OVERESTIMATE_DB < 5.0


def test_the_sweep_report_says_what_to_expect_on_the_rig(monkeypatch):
    from hilrt.tools.analysis import experiment

    for rows, header in (
        ("comparison_rows", "COMPARISON_HEADER"),
        ("current_rows", "CURRENT_HEADER"),
    ):
        n = len(getattr(experiment, header))
        monkeypatch.setattr(experiment, rows, lambda *a, n=n: [["-"] * n])  # no case run
    text = report_text("sweep", [], "a sweep")
    assert expectation_text() in text
    assert f"about {MODEL_OVERESTIMATE_DB:.1f} dB" in text and "12.8 dB" in text
    assert "expect the measured reduction" in text
    assert expectation_text() not in report_text("sweep", [], "a sweep", axis="x")
