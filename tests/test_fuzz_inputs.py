"""Fuzzing every loader: run config, controller, plant, platform, DBC, MCAP (the
reader behind analyze and recover), raw YAML bytes and `hilrt run`'s flags. The one
property: a loader returns a valid object or raises InputError with a one-line message,
never any other exception. Bounded (examples and a per-example deadline) so the whole file
runs in well under 2 minutes on a loaded CI machine; derandomized, so CI is repeatable.
"""

from __future__ import annotations

import copy
import math
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from loop_support import BENCH, CONTROLLER_5KHZ, PLANT_UNDAMPED, REPO, run_hilrt, write_config

from hilrt.rt.errors import InputError
from hilrt.rt.formats.logread import read_log
from hilrt.rt.formats.runconfig import load_run_config
from hilrt.rt.formats.ssfile import parse_controller, parse_plant
from hilrt.rt.formats.yamlio import load_yaml_mapping
from hilrt.rt.paths import PLATFORM_FILE

FUZZ = settings(
    max_examples=120,
    deadline=None,  # a loaded 2-core machine: bounded by max_examples, not by time
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

# Values a careless or hostile file may hold where a number, name or list was expected.
SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1e-300, 1e300, "six", "", "nan", "1e400", ".inf", "-0"]),
    st.sampled_from([1e308, -1e308, 2**63, -(2**64), 10**30, 1.7976931348623157e308]),
    st.text(max_size=12),
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


def _paths(obj: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path of nested dicts/lists (the places a mutation can hit)."""
    out = [prefix] if prefix else []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:8]):
            out += _paths(v, (*prefix, i))
    return out


@st.composite
def mutated(draw, base: dict) -> dict:
    """``base`` with 1-4 mutations: a value replaced, a key deleted or an unknown key added."""
    data = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 4))):
        paths = _paths(data)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = data
        for k in path[:-1]:
            parent = parent[k]
        action = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
        if action == "replace":
            parent[path[-1]] = draw(VALUES)
        elif action == "delete" and isinstance(parent, dict):
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(st.text(min_size=1, max_size=8))] = draw(VALUES)
    return data


def _input_error_or_value(fn: Callable[[], Any]) -> Any:
    """Call ``fn``: a value, or an InputError of one line; anything else fails the test."""
    try:
        return fn()
    except InputError as exc:
        text = str(exc)
        assert text and "\n" not in text, repr(text)
        return None


def _load(path: Path) -> dict:
    return load_yaml_mapping(path)


# ---------------------------------------------------------------- YAML-mapping loaders

CONTROLLER = _load(CONTROLLER_5KHZ)
PLANT = _load(PLANT_UNDAMPED)
PLATFORM = _load(PLATFORM_FILE)
RUN = _load(BENCH)


@FUZZ
@given(mutated(CONTROLLER))
def test_fuzz_controller(data):
    _input_error_or_value(lambda: parse_controller(data, "c.yaml"))


@FUZZ
@given(mutated(PLANT))
def test_fuzz_plant(data):
    _input_error_or_value(lambda: parse_plant(data, "p.yaml"))


@FUZZ
@given(mutated(PLATFORM))
def test_fuzz_platform(data):
    from hilrt.tools.design.platform import parse_platform

    _input_error_or_value(lambda: parse_platform(data, "platform.yaml"))


def _yaml_text(data: dict) -> str | None:
    try:
        return yaml.safe_dump(data, sort_keys=False, allow_unicode=False)
    except yaml.YAMLError:
        return None


@FUZZ
@given(mutated(RUN))
def test_fuzz_run_config(data):
    text = _yaml_text(data)
    if text is None:
        return
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "run.yaml"
        path.write_text(text)
        # relative paths in the bench config resolve from config/: point them there
        text = text.replace("controllers/", f"{REPO}/config/controllers/")
        text = text.replace("plants/", f"{REPO}/config/plants/")
        path.write_text(text)
        _input_error_or_value(lambda: load_run_config(path))


@FUZZ
@given(st.binary(max_size=400) | st.text(max_size=200).map(str.encode))
def test_fuzz_raw_yaml_bytes(raw):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "f.yaml"
        path.write_bytes(raw)
        for loader in (
            load_yaml_mapping,
            load_run_config,
            lambda p: parse_controller(load_yaml_mapping(p), str(p)),
        ):
            _input_error_or_value(lambda loader=loader: loader(path))


BENCH_TEXT = (
    BENCH.read_text()
    .replace("controllers/", f"{REPO}/config/controllers/")
    .replace("plants/", f"{REPO}/config/plants/")
)
HUGE_LITERALS = st.sampled_from(
    ["9" * 5000, "-" + "7" * 4400, "0x" + "f" * 5000, "1e308", "-1e308"]
)


@FUZZ
@given(
    st.integers(0, 10_000),
    st.sampled_from(["duplicate", "huge", "nest", "list"]),
    HUGE_LITERALS,
)
def test_fuzz_run_config_text(line_pick, action, literal):
    """Edits only text can make: a key given twice, a 5000-digit integer, a value moved
    one level deeper, a section turned into a list."""
    lines = BENCH_TEXT.splitlines()
    keyed = [i for i, ln in enumerate(lines) if ":" in ln and not ln.lstrip().startswith("#")]
    i = keyed[line_pick % len(keyed)]
    key, _, value = lines[i].partition(":")
    if action == "duplicate":
        lines.insert(i + 1, lines[i])
    elif action == "huge":
        lines[i] = f"{key}: {literal}"
    elif action == "nest":
        lines[i] = f"{key}:\n{' ' * (len(key) - len(key.lstrip()) + 2)}x:{value}"
    else:
        lines[i] = f"{key}: [{value.strip() or 1}]"
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "run.yaml"
        path.write_text("\n".join(lines) + "\n")
        cfg = _input_error_or_value(lambda: load_run_config(path))
    if action == "duplicate" and not lines[i].lstrip().startswith("-"):
        assert cfg is None  # a duplicate key is never accepted


# ---------------------------------------------------------------- DBC

DBC_TEXT = (REPO / "config" / "can" / "stewart.dbc").read_text(encoding="cp1252")


@FUZZ
@given(st.integers(0, len(DBC_TEXT)), st.text(max_size=30), st.integers(0, 200))
def test_fuzz_dbc(cut, insert, drop):
    from hilrt.drivers.can.dbc import load_layout

    text = DBC_TEXT[:cut] + insert + DBC_TEXT[cut + drop :]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "x.dbc"
        path.write_bytes(text.encode("utf-8", "surrogatepass"))
        _input_error_or_value(lambda: load_layout(path, current_limit_a=0.42))


# ---------------------------------------------------------------- MCAP (analyze, recover)


@pytest.fixture(scope="module")
def small_log(tmp_path_factory) -> bytes:
    folder = tmp_path_factory.mktemp("fuzzlog")
    log = folder / "run.mcap"
    done = run_hilrt(
        str(write_config(folder)), "--duration", "0.2", "--free-run", "--log", str(log), "--quiet"
    )
    assert done.returncode == 0, done.stderr
    return log.read_bytes()


@settings(FUZZ, max_examples=60)
@given(
    cut=st.integers(0, 1 << 20),
    flips=st.lists(st.tuples(st.integers(0, 1 << 20), st.integers(1, 255)), max_size=6),
    tail=st.binary(max_size=64),
)
def test_fuzz_mcap_read_analyze_recover(small_log, cut, flips, tail):
    from hilrt.tools.analysis.recover import recover
    from hilrt.tools.analysis.runlog import load_run

    raw = bytearray(small_log[: cut % (len(small_log) + 1)])
    for pos, x in flips:
        if raw:
            raw[pos % len(raw)] ^= x
    raw += tail
    with tempfile.TemporaryDirectory() as d:
        src, out = Path(d) / "in.mcap", Path(d) / "out.mcap"
        src.write_bytes(bytes(raw))
        _input_error_or_value(lambda: read_log(src))
        _input_error_or_value(lambda: load_run(src, progress=False))
        report = _input_error_or_value(lambda: recover(src, out))
        if report is None:
            assert not out.exists()  # refused: nothing written
        else:
            assert read_log(out).complete


# ---------------------------------------------------------------- `hilrt run` flags

FLAG_VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["5000", "1e-300", "-1", "0", "nan", "inf", "1e400", "abc", "", "/dev/null"]),
    st.text(max_size=10),
)


@FUZZ
@given(
    st.lists(
        st.tuples(st.sampled_from(["--rate", "--duration", "--log", "--log-dir"]), FLAG_VALUES),
        max_size=3,
    ),
    st.lists(st.sampled_from(["--no-log", "--free-run", "--quiet", "--overwrite"]), max_size=3),
)
def test_fuzz_run_flags(options, switches):
    """Parse the flags as `hilrt run` does and load the config with them (the run itself
    is not started: a valid combination returns a RunConfig)."""
    from hilrt.rt.run.cli import overrides
    from hilrt.rt.run.session import load_config
    from hilrt.tools.cli.main import build_parser

    argv = ["run", str(BENCH)]
    for flag, value in options:
        argv += [flag, value]
    argv += switches
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: usage and one error line, exit 2
        assert exc.code == 2
        return
    cfg = _input_error_or_value(lambda: load_config(args.config, **overrides(args)))
    if cfg is not None:
        assert 1 <= cfg.rate_hz <= 100_000
        assert cfg.duration_s is None or 0 < cfg.duration_s < math.inf
