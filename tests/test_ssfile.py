"""hilrt.plant/1 and hilrt.controller/1 (rt/formats/ssfile.py): exact round trips, python-control
conversion, and every validation error naming the file and the field."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import control
import numpy as np
import pytest
import yaml

from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import (
    CONTROLLER_INPUTS,
    CONTROLLER_OUTPUTS,
    PLANT_INPUTS,
    PLANT_OUTPUTS,
)
from hilrt.rt.formats.ssfile import (
    ControllerFile,
    PlantFile,
    Saturation,
    dump_controller,
    dump_plant,
    load_controller,
    load_plant,
    parse_controller,
    parse_plant,
    save_controller,
    save_plant,
    to_statespace,
)
from hilrt.rt.paths import CONTROLLERS_DIR, PLANTS_DIR

CONTROLLER = CONTROLLERS_DIR / "hinf_5khz.yaml"
PLANTS = [PLANTS_DIR / "stewart_undamped.yaml", PLANTS_DIR / "stewart_passive.yaml"]
SRC = "ctrl.yaml"


def _awkward(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """Floats that a lossy writer would get wrong: 1/3, wide exponents, -0.0, subnormals.
    (Exponents up to 1e60 only: larger gains overflow a float and the validator refuses
    them, see test_safety_faults.)"""
    m = rng.normal(size=shape) * 10.0 ** rng.integers(-300, 60, size=shape)
    m.flat[0] = 1.0 / 3.0
    if m.size > 2:
        m.flat[1] = -0.0
        m.flat[2] = 5e-324
    return m


def _random_controller(rng: np.random.Generator, n: int = 5) -> ControllerFile:
    A = rng.normal(size=(n, n))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))  # stable: spectral radius 0.9
    return ControllerFile(
        A,
        _awkward(rng, (n, 6)),
        _awkward(rng, (6, n)),
        _awkward(rng, (6, 6)),
        CONTROLLER_INPUTS,
        CONTROLLER_OUTPUTS,
        name="rt",
        description="round trip",
        provenance={"gamma": np.float64(1.25), "hsv": np.array([3.0, 2.0]), "n": np.int64(3)},
        sample_time_s=1.0 / 3000.0,
        saturation=Saturation(0.3, 2.5),
    )


def _valid_mapping(rng: np.random.Generator | None = None) -> dict[str, Any]:
    c = _random_controller(rng or np.random.default_rng(1), n=2)
    return yaml.safe_load(dump_controller(c))


# ---------------------------------------------------------------- round trips


def test_shipped_controller_round_trip_is_bit_exact(tmp_path):
    c = load_controller(CONTROLLER)
    again = parse_controller(yaml.safe_load(dump_controller(c)), "mem")
    out = tmp_path / "c.yaml"
    save_controller(c, out)
    from_file = load_controller(out)
    for other in (again, from_file):
        for key in "ABCD":
            assert np.array_equal(getattr(c, key), getattr(other, key)), key
        assert other.sample_time_s == c.sample_time_s
        assert other.saturation == c.saturation
        assert other.provenance == c.provenance
        assert other.inputs == CONTROLLER_INPUTS and other.outputs == CONTROLLER_OUTPUTS


@pytest.mark.parametrize("path", PLANTS, ids=lambda p: p.stem)
def test_shipped_plant_round_trip_is_bit_exact(tmp_path, path):
    p = load_plant(path)
    out = tmp_path / "p.yaml"
    save_plant(p, out)
    q = load_plant(out)
    for key in "ABCD":
        assert np.array_equal(getattr(p, key), getattr(q, key)), key
    assert (q.name, q.description, q.provenance) == (p.name, p.description, p.provenance)
    # the text itself is a fixed point of load -> dump
    assert out.read_text() == dump_plant(q)


def test_awkward_floats_round_trip_bit_exact(tmp_path):
    rng = np.random.default_rng(42)
    c = _random_controller(rng)
    out = tmp_path / "c.yaml"
    save_controller(c, out)
    back = load_controller(out)
    for key in "ABCD":
        a, b = getattr(c, key), getattr(back, key)
        assert a.tobytes() == b.tobytes(), key  # bit for bit, including the sign of -0.0
    assert back.sample_time_s == 1.0 / 3000.0
    assert back.provenance == {"gamma": 1.25, "hsv": [3.0, 2.0], "n": 3}
    # an independent reader: plain PyYAML sees the same numbers
    raw = yaml.safe_load(out.read_text())
    assert np.array_equal(np.array(raw["B"]), c.B)

    p = PlantFile(
        np.array([[-1.0, 1.0 / 3.0], [0.0, -2.0]]),
        _awkward(rng, (2, 15)),
        _awkward(rng, (15, 2)),
        _awkward(rng, (15, 15)),
        PLANT_INPUTS,
        PLANT_OUTPUTS,
    )
    save_plant(p, tmp_path / "p.yaml")
    q = load_plant(tmp_path / "p.yaml")
    for key in "ABCD":
        assert getattr(p, key).tobytes() == getattr(q, key).tobytes(), key


# ---------------------------------------------------------------- python-control


def test_to_statespace_controller_in_one_call():
    K = to_statespace(str(CONTROLLER))
    c = load_controller(CONTROLLER)
    assert control.isdtime(K, strict=True)
    assert K.dt == c.sample_time_s == 1.0 / 5000.0
    assert K.input_labels == [f"leg{i}_accel" for i in range(1, 7)]
    assert K.output_labels == [f"leg{i}_force" for i in range(1, 7)]
    for key in "ABCD":
        assert np.array_equal(getattr(K, key), getattr(c, key))
    # Path objects and already loaded files work too
    assert to_statespace(CONTROLLER).nstates == to_statespace(c).nstates == c.n_states


@pytest.mark.parametrize("path", PLANTS, ids=lambda p: p.stem)
def test_to_statespace_plant(path):
    P = to_statespace(path)
    assert control.isctime(P, strict=True)
    assert P.input_labels == [s.name for s in PLANT_INPUTS]
    assert P.output_labels == [s.name for s in PLANT_OUTPUTS]
    assert P.nstates == 12
    assert np.array_equal(P.A, load_plant(path).A)


# ---------------------------------------------------------------- validation errors


def _set(m: dict[str, Any], key: str, value: Any) -> dict[str, Any]:
    out = copy.deepcopy(m)
    *path, last = key.split(".")
    node = out
    for k in path:
        node = node[int(k)] if isinstance(node, list) else node[k]
    if value is ...:
        del node[last]
    elif isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return out


UNSTABLE = [[1.0, 0.0], [0.0, 0.5]]

CONTROLLER_ERRORS = [
    ("format", "hilrt.controller/2", "format", "expected 'hilrt.controller/1'"),
    ("format", ..., "format", "expected"),
    ("B", ..., "B", "missing matrix"),
    ("A", [[0.1, 0.0], [0.0]], "A", "different lengths"),
    ("A", [[0.1, 0.0, 0.0], [0.0, 0.1, 0.0]], "A", "square"),
    ("A", "0.5", "A", "list of lists"),
    ("B", [[0.0] * 5, [0.0] * 5], "B", "expected 2x6"),
    ("C", [[0.0, 0.0]] * 5, "C", "expected 6x2"),
    ("D", [[0.0] * 6] * 5, "D", "expected 6x6"),
    ("C", [[0.0, 0.0]] + [[0.0, float("nan")]] + [[0.0, 0.0]] * 4, "C[1][1]", "non-finite"),
    ("D", [[float("inf")] + [0.0] * 5] + [[0.0] * 6] * 5, "D[0][0]", "non-finite"),
    ("B", [["x"] * 6, [0.0] * 6], "B", "numbers"),
    ("A", UNSTABLE, "A", "not stable"),
    ("sample_time_s", 0.0, "sample_time_s", "positive"),
    ("sample_time_s", ..., "sample_time_s", "number"),
    ("sample_time_s", 2.0, "sample_time_s", "at most 1"),
    ("sample_time_s", "fast", "sample_time_s", "number"),
    ("saturation", ..., "saturation", "missing mapping"),
    ("saturation.current_limit_a", 6.0, "saturation.current_limit_a", "at most 5"),
    ("saturation.current_limit_a", -0.42, "saturation.current_limit_a", "positive"),
    ("saturation.current_limit_a", float("nan"), "saturation.current_limit_a", "finite"),
    ("saturation.force_constant_n_per_a", 0, "saturation.force_constant_n_per_a", "positive"),
    ("saturation.force_constant_n_per_a", True, "saturation.force_constant_n_per_a", "number"),
    ("inputs.2.name", "leg3_force", "inputs[2]", "expected leg3_accel [m/s^2]"),
    ("inputs.0.unit", "g", "inputs[0]", "expected leg1_accel [m/s^2]"),
    ("inputs.0", "leg1_accel", "inputs[0]", "name"),
    ("outputs.5.name", "leg6_current", "outputs[5]", "expected leg6_force [N]"),
    ("inputs", ..., "inputs", "non-empty list"),
    ("provenance", "by hand", "provenance", "must be a mapping"),
]


@pytest.mark.parametrize(
    ("key", "value", "field", "words"),
    CONTROLLER_ERRORS,
    ids=[f"{e[0]}-{e[2]}" for e in CONTROLLER_ERRORS],
)
def test_controller_errors_name_file_and_field(key, value, field, words):
    bad = _set(_valid_mapping(), key, value)
    with pytest.raises(InputError) as info:
        parse_controller(bad, SRC)
    err = info.value
    assert (err.source, err.field) == (SRC, field)
    assert words in err.message, err.message
    assert "\n" not in str(err)


def test_controller_signal_count():
    bad = _valid_mapping()
    bad["outputs"] = bad["outputs"][:5]
    bad["C"], bad["D"] = bad["C"][:5], bad["D"][:5]
    with pytest.raises(InputError) as info:
        parse_controller(bad, SRC)
    assert info.value.field == "outputs"
    assert "expected 6 entries, got 5" in info.value.message


def test_static_gain_controller_has_no_states():
    ok = _valid_mapping()
    ok["A"], ok["B"], ok["C"] = [], [], []
    c = parse_controller(ok, SRC)
    assert c.n_states == 0 and c.D.shape == (6, 6)
    assert to_statespace(c).nstates == 0


def _plant_mapping() -> dict[str, Any]:
    return yaml.safe_load(PLANTS[0].read_text())


PLANT_ERRORS = [
    ("format", "hilrt.controller/1", "format", "expected 'hilrt.plant/1'"),
    ("outputs.6.name", "payload_x", "outputs[6]", "expected payload_accel_x [m/s^2]"),
    ("inputs.9.unit", "A", "inputs[9]", "expected leg1_force [N]"),
    ("D", ..., "D", "missing matrix"),
    ("B", [[0.0] * 14] * 12, "B", "expected 12x15"),
    ("provenance", [1, 2], "provenance", "must be a mapping"),
]


@pytest.mark.parametrize(
    ("key", "value", "field", "words"), PLANT_ERRORS, ids=[e[2] for e in PLANT_ERRORS]
)
def test_plant_errors_name_file_and_field(key, value, field, words):
    with pytest.raises(InputError) as info:
        parse_plant(_set(_plant_mapping(), key, value), "plant.yaml")
    assert (info.value.source, info.value.field) == ("plant.yaml", field)
    assert words in info.value.message


def test_unstable_plant_is_refused():
    m = _plant_mapping()
    m["A"] = (np.array(m["A"]) + 1e3 * np.eye(12)).tolist()
    with pytest.raises(InputError) as info:
        parse_plant(m, "plant.yaml")
    assert info.value.field == "A" and "not stable" in info.value.message


def _write(path: Path, mapping: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump(mapping))
    return path


def test_file_errors_name_the_path(tmp_path):
    path = _write(tmp_path / "bad.yaml", _set(_valid_mapping(), "A", UNSTABLE))
    with pytest.raises(InputError) as info:
        load_controller(path)
    assert str(info.value).startswith(f"{path}: A: controller is not stable")
    with pytest.raises(InputError) as info:
        to_statespace(path)
    assert info.value.source == str(path)

    broken = tmp_path / "broken.yaml"
    broken.write_text("format: hilrt.controller/1\nA: [[1, 2]\n")
    with pytest.raises(InputError) as info:
        load_controller(broken)
    assert info.value.source == str(broken) and "malformed YAML" in info.value.message

    with pytest.raises(InputError) as info:
        load_plant(tmp_path / "missing.yaml")
    assert "file not found" in str(info.value)


def test_save_refuses_invalid_and_writes_nothing(tmp_path):
    c = load_controller(CONTROLLER)
    c.A = c.A * 2.0  # spectral radius ~2: unstable
    out = tmp_path / "c.yaml"
    with pytest.raises(InputError) as info:
        save_controller(c, out)
    assert info.value.source == str(out) and info.value.field == "A"
    assert list(tmp_path.iterdir()) == []


def test_a_typo_in_the_saturation_keys_is_refused(tmp_path):
    """A misspelt amplifier key must not silently fall back to nothing (issue: typos)."""
    text = (CONTROLLERS_DIR / "hinf_5khz.yaml").read_text("utf-8")
    assert "{current_limit_a:" in text
    bad = tmp_path / "ctrl.yaml"
    bad.write_text(text.replace("{current_limit_a:", "{current_limt_a:"), "utf-8")
    with pytest.raises(InputError) as err:
        load_controller(bad)
    assert err.value.field == "saturation.current_limt_a"
    assert "unknown key" in err.value.message
