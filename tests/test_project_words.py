"""The project speaks of the product, not of its own making: no tracked file (code, docs,
configs, tests, benchmark output) refers to issue numbers or to the development history
(which session measured what, what an earlier version did, what was fixed). A lab user
reads these files."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
HISTORY = re.compile(
    r"\bissues? ?#?\d+"
    r"|\bitems? \d+(?:[-–,] ?\d+)*\b"
    r"|\b(?:this|earlier|previous|last|next|other) sessions?\b"
    r"|\bprevious code\b"
    r"|\bfault campaign\b"
    r"|\((?:now )?fixed\)"
    r"|\bwas fixed\b",
    re.IGNORECASE,
)
TEXT = {".py", ".md", ".yaml", ".yml", ".toml", ".json", ".service", ".c", ".h", ".cfg", ".txt"}


def _tracked_text_files() -> list[Path]:
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=60
        ).stdout
    except (OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"not a git checkout: {exc}")
    names = [n for n in out.decode().split("\0") if n]
    return [ROOT / n for n in names if Path(n).suffix in TEXT or Path(n).name == "run"]


def find_history_words(text: str) -> list[str]:
    """The phrases of ``text`` that speak of issues or of the development history."""
    return [m.group(0) for m in HISTORY.finditer(text)]


def test_the_pattern_catches_what_it_is_for():
    # the phrases are split in the source, so that this file does not speak of them itself
    issue, session, code = "issue" + " 14", "this" + " session", "previous" + " code"
    others = "other" + " sessions"
    text = f"as {issue} says; items 6, 7 of it; measured {session}; a bug (fixed); {others};"
    caught = find_history_words(text + f" the {code}")
    assert caught == [issue, "items 6, 7", session, "(fixed)", others, code]
    assert find_history_words("the run session; an issue of the log; 6 items per row") == []


def test_no_tracked_file_speaks_of_issues_or_its_history():
    this = Path(__file__).resolve()
    hits = []
    for path in _tracked_text_files():
        if path.resolve() == this or not path.is_file():
            continue
        try:
            text = path.read_text("utf-8")
        except UnicodeDecodeError:
            continue
        for n, line in enumerate(text.splitlines(), 1):
            for phrase in find_history_words(line):
                hits.append(f"{path.relative_to(ROOT)}:{n}: {phrase!r}")
    assert not hits, "\n".join(hits)
