"""A run never silently replaces data: an existing log file
is refused unless --overwrite, a file the run reads always; an unwritable log folder or
--timing-out path is exit 2 before the run; the embedded run config is the effective one."""

from __future__ import annotations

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


def test_default_log_name_taken_at_open_gives_the_next_free_name(tmp_path, monkeypatch):
    """No --log: the default time-named file is created with O_EXCL, so a name taken
    at the moment of opening (here: a dangling link, which "exists" only to open(2))
    gives the next free name instead of a refusal."""
    import datetime as dt
    import time

    from mcap.reader import make_reader

    logs = tmp_path / "logs"
    logs.mkdir()
    now = time.time()
    taken = []
    for s in range(-5, 300):  # every name of the next minutes: held by someone else
        stamp = dt.datetime.fromtimestamp(now + s, dt.UTC).strftime("%Y%m%dT%H%M%SZ")
        link = logs / f"hilrt-{stamp}.mcap"
        link.symlink_to(tmp_path / "elsewhere" / link.name)
        taken.append(link)
    monkeypatch.setenv("LOGS_DIRECTORY", str(logs))
    done = run_hilrt(str(write_config(tmp_path)), *ARGS)
    assert done.returncode == 0, done.stderr
    made = [p for p in logs.iterdir() if not p.is_symlink()]
    assert len(made) == 1 and made[0].name.endswith("_01.mcap"), made
    assert made[0].with_name(made[0].name.replace("_01", "")) in taken
    with open(made[0], "rb") as f:
        assert make_reader(f).get_summary() is not None  # finished
    assert all(p.is_symlink() for p in taken) and not (tmp_path / "elsewhere").exists()
