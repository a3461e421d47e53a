"""The controller's design margins travel with every run: the log's run metadata carries
the margins and any requirement the controller was shipped without, exactly as its file's
provenance states them (read back with the mcap library)."""

from __future__ import annotations

import json
import math

import yaml
from loop_support import CONTROLLER_5KHZ, run_hilrt, run_metadata


def _refuse(name: str):
    raise AssertionError(f"not strict JSON: {name}")


def test_the_log_carries_the_controllers_margins(tmp_path, run_config):
    cfg = run_config(
        {"loop": {"duration_s": 0.1, "free_run": True}, "realtime": {"priority": None}}
    )
    log = tmp_path / "run.mcap"
    done = run_hilrt(str(cfg), "--log", str(log), "--quiet")
    assert done.returncode == 0, done.stderr
    meta = run_metadata(log)
    provenance = yaml.safe_load(CONTROLLER_5KHZ.read_text("utf-8"))["provenance"]
    margins = json.loads(meta["controller_margins"], parse_constant=_refuse)  # strict JSON
    want = provenance["margins"]
    for key, value in want.items():
        if isinstance(value, float) and math.isinf(value):
            assert margins[key] == "inf"
        else:
            assert margins[key] == value, key
    assert margins["gain_up_db"] > 0 and 0 < margins["disk_margin"] < 1
    failed = provenance.get("requirements_overridden")
    if failed:
        assert json.loads(meta["controller_requirements_failed"]) == failed
    else:
        assert "controller_requirements_failed" not in meta
