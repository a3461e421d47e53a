"""The ``hilrt`` command itself: help without heavy imports, what it says, --version, the
math-thread pinning of ``hilrt run`` before numpy loads, CLI modules only parse arguments,
no import cycle among the tools modules."""

from __future__ import annotations

import ast
import importlib.metadata
import inspect
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from loop_support import BENCH, REPO

from hilrt.rt.run.session import MATH_THREADS_ENV

HEAVY = ("numpy", "scipy", "matplotlib", "control", "yaml", "mcap", "can", "cantools")
"""Modules `hilrt --help` must not load (numpy alone is ~0.1 s and pins nothing)."""


def _python(code: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=REPO,
    )


def _loaded_after(argv: list[str]) -> tuple[int, str, list[str]]:
    """(exit status, stdout, heavy modules loaded) of ``hilrt ARGV`` in a fresh process."""
    code = f"""
import contextlib, io, json, sys
from hilrt.tools.cli.main import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    try:
        rc = main({argv!r})
    except SystemExit as e:
        rc = e.code
heavy = sorted(m for m in sys.modules if m.split(".")[0] in {HEAVY!r})
print(json.dumps([rc, out.getvalue(), heavy]))
"""
    done = _python(code)
    assert done.returncode == 0, done.stderr
    rc, text, heavy = json.loads(done.stdout.splitlines()[-1])
    return rc, text, heavy


def _commands() -> list[str]:
    from hilrt.tools.cli.main import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    return list(sub.choices)


def test_help_loads_no_heavy_module_and_says_what_hilrt_is():
    rc, text, heavy = _loaded_after(["--help"])
    assert rc == 0 and heavy == []
    words = " ".join(text.split())  # argparse wraps the description
    assert "VCM Stewart platform" in words and "real-time loop" in words
    assert "registered in COMMANDS" not in text  # the implementation note is not the help
    for name in ("synth", "calibrate", "run", "analyze", "experiment", "recover", "doctor"):
        assert name in text


@pytest.mark.parametrize("command", ["run", "analyze", "experiment", "calibrate", "recover"])
def test_command_help_loads_no_heavy_module(command):
    rc, text, heavy = _loaded_after([command, "--help"])
    assert rc == 0 and heavy == [] and f"hilrt {command}" in text


def test_every_command_registers():
    assert set(_commands()) >= {
        *("synth", "calibrate", "run", "analyze", "compare", "export"),
        *("experiment", "recover", "doctor", "install-service"),
    }


def test_version_prints_the_installed_version():
    done = subprocess.run(
        [sys.executable, "-m", "hilrt.tools.cli.main", "--version"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout == f"hilrt {importlib.metadata.version('hilrt')}\n"


def test_run_pins_math_threads_before_numpy_loads():
    """An import hook records the environment when numpy is first imported by `hilrt run`:
    every thread variable is 1 there (unset before), and a value the user set is kept."""
    code = f"""
import importlib.abc, json, os, sys
seen = {{}}
class Spy(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "numpy" and not seen:
            seen.update({{k: os.environ.get(k) for k in {MATH_THREADS_ENV!r}}})
        return None
sys.meta_path.insert(0, Spy())
from hilrt.tools.cli.main import main
rc = main(["run", {str(BENCH)!r}, "--free-run", "--duration", "0.01", "--no-log", "--quiet"])
print(json.dumps([rc, seen]))
"""
    env = {k: v for k, v in os.environ.items() if k not in MATH_THREADS_ENV}
    kept = MATH_THREADS_ENV[1]
    env[kept] = "2"
    done = _python(code, env)
    assert done.returncode == 0, done.stderr
    rc, seen = json.loads(done.stdout.splitlines()[-1])
    assert rc == 0
    assert seen, "numpy was never imported: the spy saw nothing"
    assert seen == {k: ("2" if k == kept else "1") for k in MATH_THREADS_ENV}


# ---------------------------------------------------------------- module structure

TOOLS = REPO / "tools"


def _tools_imports(path: Path) -> set[str]:
    """hilrt.tools modules that ``path`` imports anywhere (top level or in a function)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text("utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module:
            if node.module == "hilrt.tools":
                out |= {a.name for a in node.names}
            elif node.module.startswith("hilrt.tools."):
                out.add(node.module.split(".")[2])
        elif isinstance(node, ast.Import):
            out |= {a.name.split(".")[2] for a in node.names if a.name.startswith("hilrt.tools.")}
    return out


def test_no_import_cycle_among_tools_modules_and_no_logic_imports_a_cli():
    graph = {p.stem: _tools_imports(p) for p in TOOLS.glob("*.py")}
    for mod, deps in graph.items():
        if not (mod == "cli" or mod.endswith("_cli")):
            assert not {d for d in deps if d == "cli" or d.endswith("_cli")}, mod

    def cycle_from(start: str) -> list[str] | None:
        stack = [(start, [start])]
        while stack:
            node, path = stack.pop()
            for nxt in graph.get(node, ()):
                if nxt == start:
                    return [*path, nxt]
                if nxt not in path:
                    stack.append((nxt, [*path, nxt]))
        return None

    cycles = [c for m in graph if (c := cycle_from(m))]
    assert cycles == []


def test_experiment_cli_passes_the_given_options_only():
    """`hilrt experiment` passes exactly the options given, under the parameter names of
    experiment.sweep / fixed (so left-out options take the functions' defaults)."""
    from hilrt.tools.analysis import experiment
    from hilrt.tools.cli.main import build_parser

    calls: dict[str, dict] = {}
    real = {n: inspect.signature(getattr(experiment, n)) for n in ("sweep", "fixed")}

    def spy(name):
        def f(**kw):
            real[name].bind(**kw)  # TypeError unless every keyword is a parameter
            calls[name] = kw
            return ""

        return f

    parser = build_parser()
    mp = pytest.MonkeyPatch()
    try:
        mp.setattr(experiment, "sweep", spy("sweep"))
        mp.setattr(experiment, "fixed", spy("fixed"))
        args = parser.parse_args(["experiment", "sweep"])
        assert args.func(args) == 0 and calls["sweep"] == {"keep_logs": False}
        argv = ["experiment", "sweep", "--f0", "3", "--f1", "50", "--law", "linear"]
        argv += ["--rate", "2", "--tail", "1", "--amplitude", "0.25", "--out", "o"]
        args = parser.parse_args(argv)
        assert args.func(args) == 0
        assert calls["sweep"] == {
            "f0_hz": 3.0,
            "f1_hz": 50.0,
            "law": "linear",
            "rate": 2.0,
            "tail_s": 1.0,
            "amplitude_mps2": 0.25,
            "out": "o",
            "keep_logs": False,
        }
        args = parser.parse_args(["experiment", "fixed", "--freq", "12", "--keep-logs"])
        assert args.func(args) == 0 and calls["fixed"] == {"freq_hz": 12.0, "keep_logs": True}
    finally:
        mp.undo()
