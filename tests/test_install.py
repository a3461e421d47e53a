"""A regular (non-editable) install works from any folder: the wheel carries config/ and the
systemd unit, `hilrt run` finds them and logs to ./logs, never into site-packages.

Slow: builds the wheel (python -m build) from a copy of the checkout and installs it, with its
dependencies (from the local pip cache/index: about 15-20 s here), into a fresh venv.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import yaml
from loop_support import REPO, read_mcap, run_metadata

pytestmark = pytest.mark.slow

RATE_HZ = 5000  # config/bench.yaml's loop.rate_hz
IGNORED = (".venv", ".git", "build", "dist", "logs", "out", "__pycache__", "*.egg-info", ".*cache")
IGNORED += ("_kernel*.so",)  # the editable install's in-place build: the wheel builds its own


def _tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` except byte code (os.walk), relative path -> bytes."""
    out = {}
    for top, dirs, names in os.walk(folder):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        for name in names:
            out[str(Path(top, name).relative_to(folder))] = Path(top, name).read_bytes()
    return out


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("src") / "hilrt"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(*IGNORED))  # keep the checkout clean
    dist = src.parent / "dist"
    done = subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--outdir", str(dist), str(src)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    (path,) = dist.glob("hilrt-*.whl")
    return path


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh venv with the wheel and its dependencies installed (no --no-deps)."""
    env_dir = tmp_path_factory.mktemp("venv") / "v"
    subprocess.run([sys.executable, "-m", "venv", str(env_dir)], check=True, timeout=300)
    done = subprocess.run(
        [str(env_dir / "bin" / "python"), "-m", "pip", "install", "-q", str(wheel)],
        capture_output=True,
        text=True,
        timeout=900,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return env_dir


def _site_hilrt(venv: Path) -> Path:
    (path,) = venv.glob("lib/python*/site-packages/hilrt")
    return path


def _hilrt(
    venv: Path, cwd: Path, *args: str, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess:
    env = dict(os.environ if env is None else env)
    env = {k: v for k, v in env.items() if k not in ("LOGS_DIRECTORY", "PYTHONPATH")}
    return subprocess.run(
        [str(venv / "bin" / "hilrt"), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def test_wheel_carries_the_config_files_and_the_unit(wheel):
    shipped = _tree(REPO / "config")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for rel, data in shipped.items():
            assert z.read(f"hilrt/config/{rel}") == data, rel
        assert (
            z.read("hilrt/systemd/hilrt.service") == (REPO / "systemd/hilrt.service").read_bytes()
        )
    assert not any(n.startswith(("hilrt/logs", "logs/", "config/")) for n in names)


def test_installed_run_uses_the_shipped_config_and_logs_to_cwd(venv, tmp_path):
    site = _site_hilrt(venv)
    before = _tree(site)
    done = _hilrt(venv, tmp_path, "run", "--duration", "2", "--free-run", "--quiet")
    assert done.returncode == 0, done.stderr
    (log,) = (tmp_path / "logs").glob("hilrt-*.mcap")
    assert set(os.listdir(tmp_path)) == {"logs"}
    n = 2 * RATE_HZ
    ticks = read_mcap(log)["ticks"]["tick"]  # mcap's reader and mcap_ros2's decoder
    assert len(ticks) == n + 1 and ticks[-1] == n  # computed ticks, then the stop record
    assert re.search(rf"{n + 1} ticks written, 0 dropped", done.stdout)
    meta = run_metadata(log)
    assert Path(meta["run_config_path"]) == site / "config" / "bench.yaml"
    assert Path(meta["controller_path"]) == site / "config" / "controllers" / "hinf_5khz.yaml"
    assert _tree(site) == before  # nothing written into the install


def test_installed_init_then_run_the_working_set(venv, tmp_path):
    done = _hilrt(venv, tmp_path, "init", "ws")
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-1] == "next: hilrt run ws/bench.yaml"
    shipped = _tree(_site_hilrt(venv) / "config")
    written = _tree(tmp_path / "ws")
    assert {k: written[k] for k in shipped} == shipped and "README.md" in written
    run = _hilrt(venv, tmp_path, "run", "ws/bench.yaml", "--duration", "2", "--free-run", "--quiet")
    assert run.returncode == 0, run.stderr
    (log,) = (tmp_path / "logs").glob("hilrt-*.mcap")
    assert len(read_mcap(log)["ticks"]["tick"]) == 2 * RATE_HZ + 1
    ctrl = (tmp_path / run_metadata(log)["controller_path"]).resolve()
    assert ctrl == (tmp_path / "ws" / "controllers" / "hinf_5khz.yaml").resolve()


def test_installed_synth_help_and_install_service(venv, tmp_path):
    done = _hilrt(venv, tmp_path, "synth", "--help")
    assert done.returncode == 0 and "usage: hilrt synth" in done.stdout
    assert _hilrt(venv, tmp_path, "init", "ws").returncode == 0
    root = tmp_path / "root"  # a staging root without etc/passwd: no user is created
    done = _hilrt(
        venv, tmp_path, "install-service", "--root", str(root), "--config", "ws/bench.yaml"
    )
    assert done.returncode == 0, done.stderr  # the unit template shipped in the wheel
    unit = (root / "etc/systemd/system/hilrt.service").read_text()
    assert f"ExecStart={venv / 'bin' / 'hilrt'} run /etc/hilrt/run.yaml" in unit
    installed = yaml.safe_load((root / "etc/hilrt/run.yaml").read_text())
    assert installed["controller"] == str((tmp_path / "ws/controllers/hinf_5khz.yaml").resolve())


def test_wheel_carries_the_compiled_tick_and_a_run_compiles_and_caches_nothing(
    wheel, venv, tmp_path
):
    with zipfile.ZipFile(wheel) as z:
        built = [n for n in z.namelist() if re.fullmatch(r"hilrt/rt/core/_kernel\..+\.so", n)]
        assert len(built) == 1, sorted(z.namelist())
    home, cache, work = tmp_path / "home", tmp_path / "cache", tmp_path / "work"
    for folder in (home, cache, work):
        folder.mkdir()
    home.chmod(0o555)
    cache.chmod(0o555)
    env = {  # no compiler on PATH, nothing writable at home
        "PATH": str(venv / "bin"),
        "HOME": str(home),
        "XDG_CACHE_HOME": str(cache),
        "CC": "/nonexistent/cc",
        "OPENBLAS_NUM_THREADS": "1",
    }
    done = _hilrt(venv, work, "run", "--duration", "1", "--free-run", "--no-log", env=env)
    assert done.returncode == 0, done.stderr
    assert "tick: compiled tick, driver read/write compiled" in done.stderr
    assert "free run: compiled batch kernel" in done.stderr
    assert os.listdir(home) == [] and os.listdir(cache) == [] and os.listdir(work) == []


def test_the_documented_wheel_step_has_its_build_tool_in_the_dev_extra():
    import tomllib

    doc = (REPO / "docs" / "commands.md").read_text()
    extra = re.search(r"pip install -e '\.\[(\w+)\]'[^\n]*\s[^\n]*python -m build --wheel", doc)
    assert extra, "docs/commands.md names the extra before python -m build"
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    needs = project["optional-dependencies"][extra.group(1)]
    assert any(re.match(r"build\b", req) for req in needs)
