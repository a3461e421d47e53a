"""A run never silently replaces data (issue 10, items 6, 7, 12, 19): an existing log file
is refused unless --overwrite, a file the run reads always; an unwritable log folder or
--timing-out path is exit 2 before the run; the embedded run config is the effective one."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import yaml
from loop_support import CONTROLLER_5KHZ, run_hilrt, write_config

from hilrt.rt.formats.logread import read_log

ARGS = ("--duration", "0.05", "--free-run", "--quiet")


def _one_line_exit_2(proc, *words: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    for w in words:
        assert w in lines[0], lines[0]


def test_existing_file_is_refused_unless_overwrite(tmp_path):
    cfg = write_config(tmp_path)
    notes = tmp_path / "notes.txt"
    notes.write_text("my lab notes\n")
    _one_line_exit_2(run_hilrt(str(cfg), *ARGS, "--log", str(notes)), "file exists", "--overwrite")
    assert notes.read_text() == "my lab notes\n"
    done = run_hilrt(str(cfg), *ARGS, "--log", str(notes), "--overwrite")
    assert done.returncode == 0, done.stderr
    assert len(read_log(notes).ticks) > 0


def test_a_file_the_run_reads_is_refused_even_with_overwrite(tmp_path):
    ctrl = tmp_path / "ctrl.yaml"
    ctrl.write_bytes(CONTROLLER_5KHZ.read_bytes())
    cfg = write_config(tmp_path, {"controller": str(ctrl)})
    for target in (ctrl, cfg):
        before = target.read_bytes()
        proc = run_hilrt(str(cfg), *ARGS, "--log", str(target), "--overwrite")
        _one_line_exit_2(proc, "a file this run reads")
        assert target.read_bytes() == before


def test_unwritable_targets_are_exit_2(tmp_path):
    cfg = write_config(tmp_path)
    _one_line_exit_2(run_hilrt(str(cfg), *ARGS, "--log", "/dev/null"), "not a regular file")
    _one_line_exit_2(run_hilrt(str(cfg), *ARGS, "--log", "/proc/hilrt.mcap"), "not writable")
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    _one_line_exit_2(run_hilrt(str(cfg), *ARGS, "--log", f"{blocker}/sub/"), "not writable")


def test_bad_timing_out_is_refused_before_the_run(tmp_path):
    cfg = write_config(tmp_path)
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    log = tmp_path / "run.mcap"
    proc = run_hilrt(str(cfg), *ARGS, "--log", str(log), "--timing-out", f"{blocker}/t.npz")
    _one_line_exit_2(proc, "--timing-out", "not writable")
    assert not log.exists()  # nothing ran


def test_embedded_run_config_is_the_effective_one(tmp_path):
    cfg = write_config(tmp_path, {"log": {"path": "somewhere/else.mcap"}})
    log = tmp_path / "cli.mcap"
    done = run_hilrt(str(cfg), *ARGS, "--log", str(log), "--rate", "5000")
    assert done.returncode == 0, done.stderr
    embedded = yaml.safe_load(read_log(log).attachment("run_config.yaml"))
    assert embedded["log"]["path"] == str(log)
    assert embedded["loop"]["duration_s"] == 0.05 and embedded["loop"]["free_run"] is True
    assert not (tmp_path / "somewhere").exists()


def test_default_log_names_never_collide(tmp_path, monkeypatch):
    import datetime as dt

    from hilrt.rt.run import session

    fixed = dt.datetime(2026, 1, 2, 3, 4, 5, tzinfo=dt.UTC)

    class FixedNow:
        @staticmethod
        def now(tz):
            return fixed

    clock = SimpleNamespace(UTC=dt.UTC, datetime=FixedNow)

    monkeypatch.setattr(session, "default_log_dir", lambda: tmp_path)
    monkeypatch.setattr(session, "_dt", clock)
    first = Path(session._default_log_path())
    assert first == tmp_path / "hilrt-20260102T030405Z.mcap"
    first.write_bytes(b"a run")
    second = Path(session._default_log_path())
    assert second == tmp_path / "hilrt-20260102T030405Z_01.mcap"
