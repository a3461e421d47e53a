"""The compiled tick is verified before it drives anything, and a bad kernel file never
crashes the loop: a wrong kernel (built here from a modified copy of rt/core/kernel.c) is
refused by the known-answer check and the run's currents stay within the limit; truncated
files and foreign libraries give the Python tick and a reason; ``realtime.require_kernel``
without a kernel is exit 2 before the driver exists.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from loop_support import REPO, hilrt_run_argv, read_mcap, write_config

from hilrt.rt.core import kernel, kernel_check
from hilrt.rt.core.controller import Amplifier
from hilrt.rt.formats.ssfile import load_controller

SOURCE = REPO / "rt" / "core" / "kernel.c"
HEADER = REPO / "rt" / "core" / "kernel_args.h"
CONTROLLER = REPO / "config" / "controllers" / "hinf_5khz.yaml"
PERIOD_NS = 200_000  # hinf_5khz's sample time
CLIP = """                current[c] = current[c] < -limit ? -limit
                             : (current[c] > limit ? limit : current[c]);
"""
SCALE = "    for (c = 0; c < N_LEGS; c++) current[c] = force[c] * inv_km;\n"

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler to build with")

# Load a kernel file given on the command line, then run `hilrt run` on the rest.
RUN_WITH = """import sys
from pathlib import Path
from hilrt.rt.core import kernel
print("loaded:", kernel.load(Path(sys.argv[1])) is not None, kernel.unavailable_reason,
      file=sys.stderr)
from hilrt.tools.cli.main import main
sys.exit(main(sys.argv[2:]))
"""


def _build(tmp_path: Path, source: str, name: str, header: str | None = None) -> Path:
    """``source`` compiled as the kernel is at install (setup.py's flags), with ``header`` as
    its kernel_args.h (None: the checkout's)."""
    folder = tmp_path / name
    folder.mkdir()
    c = folder / "kernel.c"
    c.write_text(source)
    (folder / HEADER.name).write_text(HEADER.read_text() if header is None else header)
    so = tmp_path / f"{name}.so"
    flags = ["-O2", "-ffp-contract=off", "-fno-fast-math", "-fPIC", "-shared"]
    subprocess.run(["cc", *flags, "-o", str(so), str(c), "-lm"], check=True, timeout=120)
    return so


def _wrong_source() -> str:
    """kernel.c with the amplifier doubling the current and never clipping."""
    text = SOURCE.read_text()
    assert text.count(CLIP) == 1 and text.count(SCALE) == 1  # the lines this test changes
    return text.replace(SCALE, SCALE.replace("* inv_km", "* inv_km * 2.0")).replace(CLIP, "")


FUSED_GATE = "current, f[F_GATE], f[F_INVKM]"
"""The fused tick's own amplifier call (its output scale)."""


def _run_amplifier():
    cf = load_controller(CONTROLLER)
    return cf, Amplifier(cf.saturation.force_constant_n_per_a, cf.saturation.current_limit_a)


def _run_with(kernel_file: Path, cfg: Path, *args: str) -> subprocess.CompletedProcess:
    argv = hilrt_run_argv(str(cfg), "--quiet", "--no-live", *args)
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, "-c", RUN_WITH, str(kernel_file), *argv[3:]],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )


@needs_cc
def test_known_answer_passes_the_true_source_and_refuses_a_wrong_amplifier(tmp_path):
    cf, amp = _run_amplifier()
    good = kernel.load(_build(tmp_path, SOURCE.read_text(), "good"))
    assert good is not None, kernel.unavailable_reason
    assert kernel_check.known_answer(good, cf, amp, PERIOD_NS) is None
    wrong = kernel.load(_build(tmp_path, _wrong_source(), "wrong"))
    assert wrong is not None, kernel.unavailable_reason  # loads: only its arithmetic is wrong
    why = kernel_check.known_answer(wrong, cf, amp, PERIOD_NS)
    assert why is not None and "tick 0" in why
    assert kernel_check.verify(cf, amp, PERIOD_NS) == why
    assert kernel.load() is None and "known-answer" in kernel.unavailable_reason
    kernel.load(kernel.module_path())  # this process's kernel back for later tests


BATCH_OFFSETS = (
    "as the Python tick */\n            for (c = 0; c < N_LEGS; c++) v[c] = v[c] - off[c];"
)
"""The batch kernel's subtraction of the calibration window's offsets."""
BATCH_SAT_STOP = "if (sat) { reason = R_SATURATED; j++; goto out; }"
"""The batch kernel's stop after a clipped tick (the supervisor must hear of it)."""


@needs_cc
@pytest.mark.parametrize(
    ("line", "wrong_line", "path"),
    [
        (FUSED_GATE, "current, 1.0, f[F_INVKM]", "fused tick"),
        (BATCH_OFFSETS, BATCH_OFFSETS.replace("- off", "+ off"), "batch"),
        (BATCH_SAT_STOP, "(void)sat;", "batch"),
    ],
    ids=["fused-scale-ignored", "batch-offsets-added", "batch-no-stop-at-saturation"],
)
def test_a_fault_only_in_one_compiled_path_is_refused(tmp_path, line, wrong_line, path):
    text = SOURCE.read_text()
    assert text.count(line) == 1  # the line this test changes
    wrong = kernel.load(_build(tmp_path, text.replace(line, wrong_line), "b"))
    assert wrong is not None, kernel.unavailable_reason
    cf, amp = _run_amplifier()
    why = kernel_check.known_answer(wrong, cf, amp, PERIOD_NS)
    assert why is not None and why.startswith(path), why
    reference = kernel_check.reference_controller(PERIOD_NS * 1e-9)
    assert kernel_check.known_answer(wrong, *reference, PERIOD_NS) is not None
    kernel.load(kernel.module_path())


@needs_cc
def test_a_wrong_kernel_never_commands_more_than_the_limit(tmp_path):
    wrong = _build(tmp_path, _wrong_source(), "wrong")
    log = tmp_path / "run.mcap"
    cfg = write_config(
        tmp_path,
        {
            "driver": {"excitation": {"amplitude_mps2": 20.0, "duration_s": 1.0}},
            "supervisor": {"start": "armed", "ramp_s": 0.01, "limits": {"saturation_s": 10.0}},
        },
    )
    done = _run_with(wrong, cfg, "--duration", "0.5", "--free-run", "--log", str(log))
    assert "loaded: True" in done.stderr, done.stderr
    assert done.returncode in (0, 3), done.stderr
    assert "failed its known-answer check" in done.stderr
    assert "tick: Python tick (slower:" in done.stderr
    ticks = read_mcap(log)["ticks"]
    current = np.abs(np.stack(ticks["current_cmd_a"]))
    limit = load_controller(CONTROLLER).saturation.current_limit_a
    assert len(current) >= 2500  # 0.5 s at 5 kHz (and the stop record)
    assert current.max() <= limit
    assert np.any(np.stack(ticks["saturated_mask"]) != 0)  # the clip was reached: and held


@needs_cc
@pytest.mark.parametrize(
    ("pair", "where"),
    [("X(CM) X(CV)", "POINTERS slot 5 is CV"), ("X(LIMIT) X(LIMIT2)", "DOUBLES slot 1 is LIMIT2")],
)
def test_a_kernel_built_with_two_slots_swapped_is_refused_at_load(tmp_path, pair, where):
    text = HEADER.read_text()
    assert text.count(pair) == 1  # the pair this test swaps
    first, second = pair.split()
    swapped = _build(
        tmp_path, SOURCE.read_text(), "swapped", text.replace(pair, f"{second} {first}")
    )
    assert kernel.load(swapped) is None
    assert "another argument layout" in kernel.unavailable_reason
    assert where in kernel.unavailable_reason, kernel.unavailable_reason
    assert kernel.load(_build(tmp_path, SOURCE.read_text(), "same")) is not None  # the control
    kernel.load(kernel.module_path())


def test_the_layout_is_read_from_the_lists_of_the_header(tmp_path):
    header = tmp_path / "args.h"
    header.write_text(
        "/* #define HILRT_NOT(X) X(A) */\n#define HILRT_KERNEL_ARGS_H\n"
        "#define HILRT_ONE(X) \\\n    X(A) X(B) \\\n    X(C)\n#define HILRT_TWO(X) X(D)\n"
    )
    assert kernel.read_layout(header) == {"ONE": ("A", "B", "C"), "TWO": ("D",)}
    assert kernel.parse_layout("ONE A B C\nTWO D\n") == kernel.read_layout(header)
    assert {s.name: int(s) for s in kernel.P} == {
        n: i for i, n in enumerate(kernel.LAYOUT["POINTERS"])
    }
    assert [int(r) for r in kernel.FUSED] == [-1, -2, -3]
    assert all(len(set(entries)) == len(entries) > 0 for entries in kernel.LAYOUT.values())


def _truncated(tmp_path: Path) -> Path:
    src = kernel.module_path()
    if src is None:
        pytest.skip("the compiled tick is not built")
    data = src.read_bytes()
    out = tmp_path / "truncated.so"
    out.write_bytes(data[: len(data) * 2 // 3])
    return out


def test_a_truncated_kernel_file_is_refused_before_it_is_loaded(tmp_path):
    path = _truncated(tmp_path)
    assert kernel.load(path) is None
    assert "truncated" in kernel.unavailable_reason
    kernel.load(kernel.module_path())


def test_a_foreign_library_is_refused_with_a_reason(tmp_path):
    import ctypes.util

    name = ctypes.util.find_library("z") or ctypes.util.find_library("m")
    found = [p for p in ("/lib/x86_64-linux-gnu", "/usr/lib/x86_64-linux-gnu", "/usr/lib64")
             if name and Path(p, name).is_file()]  # fmt: skip
    if not found:
        pytest.skip("no system library file to try")
    assert kernel.load(Path(found[0], name)) is None
    assert "not the hilrt kernel: no hilrt_kernel_layout" in kernel.unavailable_reason
    kernel.load(kernel.module_path())


def test_an_unloadable_kernel_gives_the_python_tick_not_a_crash(tmp_path):
    path = _truncated(tmp_path)
    cfg = write_config(tmp_path, {"supervisor": {"start": "armed"}})
    done = _run_with(path, cfg, "--duration", "0.2", "--free-run", "--no-log")
    assert done.returncode == 0, done.stderr
    assert "loaded: False" in done.stderr
    assert "tick: Python tick (slower: the compiled tick is unusable:" in done.stderr
    assert "truncated" in done.stderr


def test_require_kernel_without_one_is_exit_2_before_the_driver_exists(tmp_path):
    log = tmp_path / "run.mcap"
    cfg = write_config(tmp_path, {"realtime": {"require_kernel": True, "priority": None}})
    env = dict(os.environ, HILRT_KERNEL="0")
    done = subprocess.run(
        hilrt_run_argv(str(cfg), "--duration", "0.1", "--log", str(log), "--quiet", "--no-live"),
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert lines[-1].endswith(
        "realtime.require_kernel: true, but the compiled tick is disabled (HILRT_KERNEL=0)"
    ), done.stderr
    assert str(cfg) in lines[-1]
    assert not log.exists()  # nothing written
    assert not any("tick:" in line for line in lines)  # never started


def test_require_kernel_must_be_a_flag(tmp_path):
    cfg = write_config(tmp_path, {"realtime": {"require_kernel": "yes"}})
    done = subprocess.run(
        hilrt_run_argv(str(cfg), "--duration", "0.1", "--no-log", "--quiet", "--no-live"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2
    assert "realtime.require_kernel: must be true or false, got 'yes'" in done.stderr
