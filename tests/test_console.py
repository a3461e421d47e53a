"""The console guides: help and suggestions, start-up lines before the status line, messages
on lines of their own, one overrun hint then counts, the next step, exit codes."""

from __future__ import annotations

import argparse
import logging
import os
import pty
import select
import shlex
import subprocess
import sys
import time
from pathlib import Path

from loop_support import BENCH, hilrt_run_argv

from hilrt.rt.core.console import HintThenCounts
from hilrt.tools.cli.main import build_parser


def _hilrt(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hilrt.tools.cli.main", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_bare_hilrt_prints_the_help_and_succeeds():
    done = _hilrt()
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: hilrt") and "analyze" in done.stdout


def test_a_mistyped_command_or_option_gets_the_closest_match():
    done = _hilrt("anlyze", "x.mcap")
    assert done.returncode == 2 and done.stderr.count("\n") == 1
    assert "did you mean 'analyze'?" in done.stderr
    done = _hilrt("run", "--duratoin", "1")
    assert done.returncode == 2 and done.stderr.count("\n") == 1
    assert "did you mean '--duration'?" in done.stderr
    done = _hilrt("experiment", "swep")
    assert done.returncode == 2 and "did you mean 'sweep'?" in done.stderr


def _parsers(parser: argparse.ArgumentParser, name: str = "hilrt"):
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for word, sub in action.choices.items():
                yield from _parsers(sub, f"{name} {word}")


def test_every_help_states_every_default():
    missing = []
    for name, parser in _parsers(build_parser()):
        text = " ".join(parser.format_help().split())
        for a in parser._actions:
            if a.default in (None, False, argparse.SUPPRESS) or a.nargs == 0:
                continue
            shown = " ".join(str(a.help).split())
            if "default" not in shown and f"(default: {a.default})" not in text:
                missing.append(f"{name} {a.option_strings or a.dest}")
    assert not missing
    done = _hilrt("run", "--help")
    text = " ".join(done.stdout.split())
    assert done.returncode == 0 and "60 in bench.yaml" in text and "bench.yaml)" in text


def test_ctl_with_no_server_exits_4():
    done = _hilrt("ctl", "--url", "ws://127.0.0.1:1", "--timeout", "2", "status")
    assert done.returncode == 4 and "no live server" in done.stderr


def test_overruns_one_hint_then_counts_only(caplog):
    log = logging.getLogger("test-console-hint")
    hints = []
    say = HintThenCounts(log, lambda: hints.append(1) or "see hilrt doctor", window_s=0.05)
    with caplog.at_level(logging.WARNING, logger=log.name):
        say(logging.WARNING, "overrun: 1")
        say(logging.WARNING, "overrun: 2")
        time.sleep(0.06)
        say(logging.WARNING, "overrun: 3")
    lines = [r.getMessage() for r in caplog.records]
    assert lines == ["overrun: 1. see hilrt doctor", "2 more messages in the last 0 s (3 in all)"]
    assert hints == [1]


def test_overrun_counts_add_up_what_each_event_stands_for(caplog):
    """One overrun event per interval names how many deadlines it stands for: the counts
    printed are deadlines, not events."""
    log = logging.getLogger("test-console-count")
    say = HintThenCounts(log, lambda: "see hilrt doctor", window_s=0.05, what="overruns")
    with caplog.at_level(logging.WARNING, logger=log.name):
        say(logging.WARNING, "7 overruns", 7)
        say(logging.WARNING, "5 overruns", 5)
        time.sleep(0.06)
        say(logging.WARNING, "4 overruns", 4)
    lines = [r.getMessage() for r in caplog.records]
    assert lines == ["7 overruns. see hilrt doctor", "9 more overruns in the last 0 s (16 in all)"]


def _render(raw: str) -> list[str]:
    """What a terminal shows: carriage returns rewrite the line, ESC[K erases its rest."""
    lines, cur, col, i = [], [], 0, 0
    while i < len(raw):
        if raw.startswith("\033[K", i):
            del cur[col:]
            i += 3
            continue
        ch = raw[i]
        i += 1
        if ch == "\n":
            lines.append("".join(cur))
            cur, col = [], 0
        elif ch == "\r":
            col = 0
        else:
            cur[col : col + 1] = [ch]
            col += 1
    return lines + (["".join(cur)] if cur else [])


def _run_on_terminal(args: list[str], timeout_s: float = 120.0) -> tuple[int, list[str]]:
    """A real ``hilrt run`` with its stdout and stderr on a pseudo-terminal: (status, screen)."""
    master, slave = pty.openpty()
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", COLUMNS="200")
    proc = subprocess.Popen(args, stdout=slave, stderr=slave, stdin=subprocess.DEVNULL, env=env)
    os.close(slave)
    out, deadline = b"", time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 1.0)
        if ready:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # the other side closed
                break
            if not chunk:
                break
            out += chunk
        elif proc.poll() is not None:
            break
    os.close(master)
    rc = proc.wait(timeout=30)
    return rc, _render(out.decode("utf-8", "replace").replace("\r\n", "\n"))


def test_a_run_on_a_terminal_reads_in_order_and_ends_with_the_next_step(tmp_path):
    log = tmp_path / "run.mcap"
    rc, screen = _run_on_terminal(
        hilrt_run_argv(str(BENCH), "--duration", "2.5", "--log", str(log))
    )
    assert rc in (0, 3), screen
    status = [i for i, line in enumerate(screen) if line.startswith("t=")]
    start_up = [i for i, line in enumerate(screen) if "Hz, driver sim" in line]
    assert status and start_up and max(start_up) < min(status), screen
    # every message stands on its own line: nothing glued behind a status line
    assert all(line.startswith(("hilrt run:", "t=")) for line in screen[: max(status) + 1]), screen
    assert sum("hilrt doctor" in line for line in screen) == (
        1 if any("overruns:" in line for line in screen) else 0
    )
    next_step = shlex.split(screen[-1].removeprefix("next: "))
    assert screen[-1].startswith("next: hilrt analyze ") and next_step[2] == str(log), screen
    assert next_step[3] == "--out" and not Path(next_step[4]).exists()


def test_no_log_says_nothing_about_the_live_view_unless_asked():
    base = [sys.executable, "-m", "hilrt.tools.cli.main", "run", str(BENCH)]
    quiet = [*base, "--duration", "0.2", "--free-run", "--no-log"]
    done = subprocess.run(quiet, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "live view" not in done.stderr and "next:" not in done.stdout
    done = subprocess.run(
        [*quiet, "--live", "127.0.0.1:0"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0 and "live view off" in done.stderr
