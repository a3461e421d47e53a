"""What `hilrt identify` and an identification run tell the operator: the DC offset per
channel the logs held, which field differs between logs that cannot be combined, and, on
an open-loop run's start-up line, that the controller is not run."""

from __future__ import annotations

import numpy as np
import pytest
from loop_support import run_hilrt

from hilrt.rt.errors import InputError
from hilrt.rt.formats.identification import parse_identification
from hilrt.tools.identification.identify import Record, _check_compatible, dc_offset_note

RATE_HZ = 5000.0
SIGNAL = {"signal": "multisine", "amplitude_n": 1.0, "f0_hz": 2.0, "f1_hz": 200.0, "period_s": 1.0}


def _record(path: str, k_m: float = 4.95, offset: float = 0.0, **signal) -> Record:
    test = parse_identification({**SIGNAL, **signal}, path, RATE_HZ)
    rng = np.random.default_rng(1)
    y = rng.standard_normal((400, 6)) * 0.1 + offset * np.arange(1, 7)
    payload = rng.standard_normal((400, 3)) * 0.1 - offset
    z6, z3 = np.zeros((400, 6)), np.zeros((400, 3))
    return Record(path, RATE_HZ, y, z6, z6, z3, payload, test, k_m)


def test_the_dc_offset_note_is_the_mean_per_channel_over_all_records():
    a, b = _record("a.mcap", offset=0.01), _record("b.mcap", offset=0.03)
    note = dc_offset_note([a, b])
    legs = np.vstack([a.y, b.y]).mean(axis=0)
    values = [float(v.split()[1]) for v in note.split(": ", 1)[1].split(", ")]
    np.testing.assert_allclose(values[:6], legs, rtol=5e-3)
    np.testing.assert_allclose(
        values[6:], np.vstack([a.payload, b.payload]).mean(axis=0), rtol=5e-3
    )
    assert note.split(": ", 1)[1].startswith("leg1_accel +")


def test_mixed_logs_are_refused_naming_the_field_that_differs():
    with pytest.raises(InputError, match=r"b\.mcap: identification\.amplitude_n: 2\.0, but a"):
        _check_compatible([_record("a.mcap"), _record("b.mcap", amplitude_n=2.0)])
    with pytest.raises(InputError, match=r"saturation\.force_constant_n_per_a: 4\.5 N/A, but"):
        _check_compatible([_record("a.mcap"), _record("b.mcap", k_m=4.5)])


def test_an_open_loop_run_says_the_controller_is_not_run(run_config, tmp_path):
    cfg = run_config(
        {
            "loop": {"duration_s": 0.2, "free_run": True},
            "realtime": {"priority": None},
            "identification": {**SIGNAL, "mode": "open_loop"},
            "driver": {"excitation": "<delete>"},
        }
    )
    done = run_hilrt(str(cfg), "--no-log", "--no-live")
    assert done.returncode == 0, done.stderr
    line = next(ln for ln in done.stderr.splitlines() if " Hz, driver sim, controller " in ln)
    assert "not run: open-loop identification" in line
