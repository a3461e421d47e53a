"""Every YAML loader goes through rt/formats/yamlio.py: undecodable or binary files, alias
bombs and oversized files are one-line InputErrors (exit 2), never a traceback or a hang."""

from __future__ import annotations

import time

import pytest
from loop_support import CONTROLLER_5KHZ, REPO, run_hilrt, write_config

from hilrt.rt.errors import InputError
from hilrt.rt.formats import yamlio
from hilrt.rt.formats.runconfig import load_run_config
from hilrt.rt.formats.ssfile import load_controller, load_plant
from hilrt.tools.design.platform import load_platform

BOMB = "\n".join(
    ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    + [
        f"{c}: &{c} [{','.join(['*' + p] * 9)}]"
        for p, c in zip("abcdefgh", "bcdefghi", strict=True)
    ]
    + ["name: *i", ""]
)

LOADERS = [load_run_config, load_controller, load_plant, load_platform]


@pytest.mark.parametrize("loader", LOADERS)
@pytest.mark.parametrize(
    ("content", "words"),
    [
        (
            b"format: hilrt.run/1\nname: \xff\xfe caf\xe9\n",
            "not UTF-8 text (byte 0xff at offset 26)",
        ),
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "binary file (NUL byte at offset 8)"),
        (BOMB.encode(), "aliases are not allowed (*a)"),
    ],
)
def test_loaders_refuse_undecodable_binary_and_aliased_yaml(tmp_path, loader, content, words):
    path = tmp_path / "f.yaml"
    path.write_bytes(content)
    t0 = time.monotonic()
    with pytest.raises(InputError) as err:
        loader(path)
    assert time.monotonic() - t0 < 5.0  # no expansion
    assert words in str(err.value) and str(path) in str(err.value)
    assert "\n" not in str(err.value)


def test_oversized_file_is_refused_before_parsing(tmp_path, monkeypatch):
    path = tmp_path / "big.yaml"
    path.write_text("".join(f"a{i:03d}: 1\n" for i in range(150)))  # 1500 bytes
    monkeypatch.setattr(yamlio, "MAX_INPUT_BYTES", 1000)
    with pytest.raises(InputError, match="larger than"):
        yamlio.load_yaml_mapping(path)
    monkeypatch.setattr(yamlio, "MAX_INPUT_BYTES", 2000)
    assert yamlio.load_yaml_mapping(path) == {f"a{i:03d}": 1 for i in range(150)}


def test_anchors_without_aliases_and_the_shipped_files_still_load():
    assert yamlio.parse_yaml("x: &k 1\ny: 2\n", "s") == {"x": 1, "y": 2}
    load_controller(CONTROLLER_5KHZ)
    load_run_config(REPO / "config" / "bench.yaml")


@pytest.mark.parametrize("which", ["config", "controller"])
def test_cli_binary_input_exits_2_with_one_line(tmp_path, which):
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(b"\xc3\x28 not utf-8 \x80\n")
    cfg = bad if which == "config" else write_config(tmp_path, {"controller": str(bad)})
    proc = run_hilrt(str(cfg), "--duration", "0.01", "--free-run", "--no-log")
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "not UTF-8" in lines[0] and str(bad) in lines[0]
