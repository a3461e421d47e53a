"""`hilrt init DIR`: the working set is the shipped files byte for byte, runs from anywhere,
refuses a non-empty folder, and writes nothing outside DIR."""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from loop_support import read_mcap, run_metadata

from hilrt.rt.formats.runconfig import load_run_config
from hilrt.rt.paths import CONFIG_DIR


def _files(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (os.walk, not the code under test), relative path -> bytes."""
    out = {}
    for top, _dirs, names in os.walk(folder):
        for name in names:
            p = Path(top, name)
            out[str(p.relative_to(folder))] = p.read_bytes()
    return out


def _hilrt(cwd: Path, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    if env is None:  # the caller's systemd LOGS_DIRECTORY must not leak in
        env = {k: v for k, v in os.environ.items() if k != "LOGS_DIRECTORY"}
    return subprocess.run(
        [sys.executable, "-m", "hilrt.tools.cli.main", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        check=False,
    )


def _shipped() -> dict[str, bytes]:
    return {k: v for k, v in _files(CONFIG_DIR).items() if "__pycache__" not in k}


def test_init_writes_the_shipped_files_and_a_readme(tmp_path):
    done = _hilrt(tmp_path, "init", "ws")
    assert done.returncode == 0, done.stderr
    written = _files(tmp_path / "ws")
    shipped = _shipped()
    assert set(written) == {*shipped, "README.md"}
    assert all(written[k] == v for k, v in shipped.items())
    readme = written["README.md"].decode()
    for rel in shipped:  # every file, or its folder, is explained
        assert rel in readme or f"{Path(rel).parts[0]}/" in readme, rel
    assert "hilrt run ws/bench.yaml" in readme
    assert done.stdout.splitlines()[-1] == f"next: hilrt run {Path('ws') / 'bench.yaml'}"
    assert set(_files(tmp_path)) == {f"ws/{k}" for k in written}  # nothing beside ws/


def test_working_set_paths_resolve_inside_it(tmp_path):
    assert _hilrt(tmp_path, "init", "ws").returncode == 0
    ws = (tmp_path / "ws").resolve()
    bench = load_run_config(ws / "bench.yaml")
    assert bench.controller_path == ws / "controllers" / "hinf_5khz.yaml"
    assert bench.log_path is None  # the default: ./logs of the current directory
    assert (ws / bench.driver["plant"]).resolve() == ws / "plants" / "stewart_undamped.yaml"
    can = load_run_config(ws / "can.yaml")
    assert can.controller_path == ws / "controllers" / "hinf_1khz.yaml"
    assert (ws / can.driver["dbc"]).is_file() and (ws / can.driver["rig"]["plant"]).is_file()


def test_the_printed_next_command_runs_and_logs_under_the_current_directory(tmp_path):
    done = _hilrt(tmp_path, "init", "ws")
    argv = shlex.split(done.stdout.splitlines()[-1].removeprefix("next: "))
    assert argv[:2] == ["hilrt", "run"]
    run = _hilrt(tmp_path, *argv[1:], "--duration", "0.2", "--free-run", "--quiet")
    assert run.returncode == 0, run.stderr
    logs = sorted((tmp_path / "logs").glob("hilrt-*.mcap"))
    assert len(logs) == 1
    log = read_mcap(logs[0])
    assert len(log["ticks"]["tick"]) == round(0.2 * 5000) + 1  # computed ticks + stop record
    meta = run_metadata(logs[0])
    ws = (tmp_path / "ws").resolve()  # paths as given: relative to the run's directory
    assert (tmp_path / meta["run_config_path"]).resolve() == ws / "bench.yaml"
    assert (tmp_path / meta["controller_path"]).resolve() == ws / "controllers" / "hinf_5khz.yaml"


def test_logs_directory_from_systemd_is_the_default(tmp_path):
    target = tmp_path / "var-log-hilrt"
    env = dict(os.environ, LOGS_DIRECTORY=f"{target}:{tmp_path / 'second'}")
    run = _hilrt(tmp_path, "run", "--duration", "0.1", "--free-run", "--quiet", env=env)
    assert run.returncode == 0, run.stderr
    assert len(list(target.glob("hilrt-*.mcap"))) == 1
    assert not (tmp_path / "logs").exists() and not (tmp_path / "second").exists()


@pytest.mark.parametrize("existing", ["file", "nonempty"])
def test_refuses_a_file_or_a_non_empty_folder_writing_nothing(tmp_path, existing):
    ws = tmp_path / "ws"
    if existing == "file":
        ws.write_text("mine\n")
    else:
        ws.mkdir()
        (ws / "notes.txt").write_text("mine\n")
    before = _files(tmp_path)
    done = _hilrt(tmp_path, "init", "ws")
    assert done.returncode == 2
    assert len(done.stderr.splitlines()) == 1 and "ws" in done.stderr
    assert _files(tmp_path) == before


def test_force_replaces_the_working_set_files_and_keeps_the_rest(tmp_path):
    ws = tmp_path / "ws"
    ws.mkdir()
    (ws / "notes.txt").write_text("mine\n")
    (ws / "bench.yaml").write_text("edited: true\n")
    done = _hilrt(tmp_path, "init", "ws", "--force")
    assert done.returncode == 0, done.stderr
    assert (ws / "notes.txt").read_text() == "mine\n"
    assert (ws / "bench.yaml").read_bytes() == (CONFIG_DIR / "bench.yaml").read_bytes()


def test_force_never_writes_through_a_symlink_out_of_the_folder(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    ws = tmp_path / "ws"
    ws.mkdir()
    (ws / "plants").symlink_to(outside, target_is_directory=True)
    before = _files(tmp_path)
    done = _hilrt(tmp_path, "init", "ws", "--force")
    assert done.returncode == 2 and "outside the folder" in done.stderr
    assert _files(tmp_path) == before and not any(outside.iterdir())
