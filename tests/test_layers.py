"""The layering contracts (pyproject's [tool.importlinter]) hold, and they would catch a
backward import: import-linter run on the real tree, then on a staged copy with one
deliberate upward import added."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")
LAYERS = ("rt", "drivers", "tools")

pytestmark = pytest.mark.skipif(not LINT_IMPORTS.exists(), reason="import-linter not installed")


def _lint(cwd: Path, pythonpath: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    return subprocess.run(
        [str(LINT_IMPORTS)], cwd=cwd, env=env, capture_output=True, text=True, timeout=120
    )


def _stage(tmp_path: Path) -> Path:
    """A copy of the three layers as the package ``hilrt`` under tmp/src, first on the path."""
    pkg = tmp_path / "src" / "hilrt"
    for layer in LAYERS:
        shutil.copytree(ROOT / layer, pkg / layer, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    return pkg


def test_the_tree_keeps_every_contract():
    done = _lint(ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "BROKEN" not in done.stdout
    assert "Contracts: 3 kept, 0 broken" in done.stdout


@pytest.mark.parametrize(
    ("module", "line", "contract"),
    [
        ("rt/core/controller.py", "import hilrt.tools.cli.main", "Layers"),
        ("rt/core/loop.py", "from hilrt.drivers.sim import SimDriver", "Layers"),
        ("drivers/sim/plant.py", "from hilrt.tools import design", "Layers"),
        ("rt/formats/ssfile.py", "import hilrt.rt.core.loop", "File formats"),
        ("rt/formats/logschema.py", "import hilrt.rt.driver.interface", "File formats"),
        ("rt/core/controller.py", "import argparse", "argparse only in CLI modules"),
    ],
)
def test_a_backward_import_breaks_its_contract(tmp_path, module, line, contract):
    pkg = _stage(tmp_path)
    with open(pkg / module, "a", encoding="utf-8") as f:
        f.write(f"\n{line}  # noqa: E402, F401 - deliberately against the layering\n")
    done = _lint(tmp_path, tmp_path / "src")
    assert done.returncode == 1, done.stdout + done.stderr
    broken = [ln for ln in done.stdout.splitlines() if " BROKEN" in ln]
    assert len(broken) == 1 and broken[0].startswith(contract), done.stdout
    assert f"hilrt.{module[:-3].replace('/', '.')} ->" in done.stdout


def test_the_argparse_allowlist_is_exactly_the_cli_modules():
    """The argparse contract's ignore list names every CLI module and nothing else, so a new
    CLI module is added there on purpose and a logic module cannot hide in it."""
    import tomllib

    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text("utf-8"))["tool"]["importlinter"][
        "contracts"
    ]
    (argparse_contract,) = [c for c in contracts if "argparse" in c.get("forbidden_modules", ())]
    allowed = {line.split(" -> ")[0] for line in argparse_contract["ignored_imports"]}
    cli_files = {
        "hilrt." + ".".join(p.relative_to(ROOT).with_suffix("").parts)
        for layer in LAYERS
        for p in (ROOT / layer).rglob("*_cli.py")
    }
    # the command line's own folder (tools/cli/) and the run command (rt/run/cli.py)
    assert allowed == cli_files | {"hilrt.tools.cli.**", "hilrt.rt.run.cli"}
    assert not (ROOT / "tools" / "cli" / "__init__.py").read_text("utf-8").count("import")


def test_the_formats_contract_forbids_every_other_rt_module():
    """The formats may use rt.errors and rt.validate only: the contract's forbidden list is
    every other module of rt, so a new rt module cannot be imported by a format unnoticed."""
    import tomllib

    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text("utf-8"))["tool"]["importlinter"][
        "contracts"
    ]
    (formats,) = [c for c in contracts if c.get("source_modules") == ["hilrt.rt.formats"]]
    allowed = {"formats", "errors", "validate", "__init__"}
    rt_modules = {p.stem for p in (ROOT / "rt").iterdir() if p.suffix == ".py" or p.is_dir()}
    rt_modules -= {"__pycache__"}
    assert set(formats["forbidden_modules"]) == {f"hilrt.rt.{m}" for m in rt_modules - allowed}
