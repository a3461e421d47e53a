"""Shared pieces of the loop tests: run configs, the real `hilrt run` process, readers.

The independent reader is the ``mcap`` package's reader with ``mcap_ros2``'s decoder
(not hilrt.rt.formats.logread); the independent controller reference is scipy.signal.dlsim.
"""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg
import yaml

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO / "config" / "bench.yaml"
CONTROLLER_5KHZ = REPO / "config" / "controllers" / "hinf_5khz.yaml"
PLANT_UNDAMPED = REPO / "config" / "plants" / "stewart_undamped.yaml"
TICK_TOPIC = "/hilrt/tick"
EVENTS_TOPIC = "/hilrt/events"
LIVE_ANY = "127.0.0.1:0"
"""--live bind on a port the system picks (free)."""


FROM_TICK0 = {"supervisor": "<delete>", "driver": {"excitation": {"start_s": "<delete>"}}}
"""Changes to the shipped bench that arm at tick 0 with the excitation from tick 0: no
``supervisor:`` section (armed with no ramps, the loop stops on a fault) and no
``excitation.start_s``, the base most loop tests need (one tick's command is that tick's)."""


def bench_data(as_shipped: bool = False) -> dict[str, Any]:
    """config/bench.yaml as a mapping with its file paths made absolute: with
    :data:`FROM_TICK0` applied, or ``as_shipped`` (calibration window, soft start, the
    excitation starting after ACTIVE)."""
    from hilrt.rt.formats.runconfig import with_absolute_paths

    data = with_absolute_paths(yaml.safe_load(BENCH.read_text()), BENCH.parent)
    return data if as_shipped else merge(data, FROM_TICK0)


def merge(base: Mapping[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    """Deep copy of ``base`` with ``changes`` merged in (nested mappings merge; None deletes
    a key only when the value is the string ``"<delete>"``)."""
    out = copy.deepcopy(dict(base))
    for k, v in changes.items():
        if v == "<delete>":
            out.pop(k, None)
        elif isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def write_config(folder: Path, changes: Mapping[str, Any] | None = None, name="run.yaml") -> Path:
    """A run config in ``folder``: the bench demo with ``changes`` merged in."""
    path = folder / name
    path.write_text(yaml.safe_dump(merge(bench_data(), changes or {}), sort_keys=False))
    return path


def hilrt_run_argv(*args: str) -> list[str]:
    """`hilrt run ARGS`; the live view on a free port unless ARGS choose (parallel runs
    must not compete for 8765)."""
    live = () if any(a.startswith(("--live", "--no-live")) for a in args) else ("--live", LIVE_ANY)
    return [sys.executable, "-m", "hilrt.tools.cli.main", "run", *args, *live]


def run_hilrt(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """`hilrt run ARGS` as a real process; OPENBLAS threads pinned like the service."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    return subprocess.run(
        hilrt_run_argv(*args), capture_output=True, text=True, timeout=timeout, env=env
    )


def popen_hilrt(*args: str, new_session: bool = False) -> subprocess.Popen:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    return subprocess.Popen(
        hilrt_run_argv(*args),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=new_session,
    )


def wait_for_file(path: Path, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not (path.is_file() and path.stat().st_size > 0):
        if time.monotonic() > deadline:
            raise AssertionError(f"{path} did not appear within {timeout_s} s")
        time.sleep(0.05)


# ---------------------------------------------------------------- independent reader


def read_mcap(path: Path) -> dict[str, Any]:
    """Every message of a finished log through mcap's reader and mcap_ros2's decoder.

    Returns ``summary`` (mcap Summary), ``ticks`` (dict of field -> array, decoded by
    mcap_ros2 from the ros2msg schema), ``tick_log_time_ns`` and ``events`` (JSON dicts).
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    fields: dict[str, list] = {}
    log_times: list[int] = []
    events: list[dict] = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for schema, _channel, message, decoded in reader.iter_decoded_messages(
            topics=[TICK_TOPIC], log_time_order=False
        ):
            assert schema.name == "hilrt_msgs/msg/Tick"
            log_times.append(message.log_time)
            for name in decoded.__slots__:
                fields.setdefault(name, []).append(getattr(decoded, name))
        f.seek(0)
        reader = make_reader(f)
        for _, _channel, message in reader.iter_messages(topics=[EVENTS_TOPIC]):
            events.append(json.loads(message.data))
    ticks = {k: np.asarray(v) for k, v in fields.items()}
    return {
        "summary": summary,
        "ticks": ticks,
        "tick_log_time_ns": np.asarray(log_times, dtype=np.int64),
        "events": events,
    }


def run_metadata(path: Path) -> dict[str, str]:
    """The log's ``hilrt.run`` metadata record (run config, controller, plant paths), by mcap."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "hilrt.run")


def event_names(events: list[dict]) -> list[str]:
    return [e.get("event") for e in events]


# ---------------------------------------------------------------- controller references


def dlsim_forces(cf, leg_accel: np.ndarray) -> np.ndarray:
    """scipy.signal.dlsim of the controller file's (A, B, C, D) from zero state."""
    import scipy.signal

    _, u, _ = scipy.signal.dlsim(
        (cf.A, cf.B, cf.C, cf.D, cf.sample_time_s), leg_accel, x0=np.zeros(cf.n_states)
    )
    return u


def rediscretize(cf, sample_time_s: float, name: str):
    """The controller at another sample time: its continuous ZOH equivalent (matrix
    logarithm of [[A, B], [0, I]]) sampled again with ZOH. C and D are unchanged."""
    from hilrt.rt.formats.ssfile import ControllerFile

    n, m = cf.n_states, cf.B.shape[1]
    blk = np.zeros((n + m, n + m))
    blk[:n, :n], blk[:n, n:], blk[n:, n:] = cf.A, cf.B, np.eye(m)
    log = scipy.linalg.logm(blk) / cf.sample_time_s
    assert np.abs(np.imag(log)).max() < 1e-9, "no real continuous equivalent"
    e = scipy.linalg.expm(np.real(log) * sample_time_s)
    return ControllerFile(
        e[:n, :n],
        e[:n, n:],
        cf.C.copy(),
        cf.D.copy(),
        cf.inputs,
        cf.outputs,
        name=name,
        description=f"{cf.name} re-discretized at {sample_time_s:g} s (tests)",
        sample_time_s=sample_time_s,
        saturation=cf.saturation,
    )


def start_logging_run(
    folder: Path,
    changes: Mapping[str, Any] | None = None,
    excitation: Mapping[str, Any] | None = None,
    timeout_s: float = 30.0,
) -> tuple[subprocess.Popen, Path, Path]:
    """`hilrt run` in real time on the bench demo with ``changes`` (and the sim driver's
    ``excitation`` replaced whole), until stopped by a signal; returns (process, run config,
    log) once the log holds data (the loop is ticking)."""
    data = merge(bench_data(), merge({"loop": {"duration_s": None}}, changes or {}))
    if excitation is not None:
        data["driver"]["excitation"] = dict(excitation)
    cfg = folder / "run.yaml"
    cfg.write_text(yaml.safe_dump(data, sort_keys=False))
    log = folder / "run.mcap"
    proc = popen_hilrt(str(cfg), "--log", str(log), "--quiet")
    deadline = time.monotonic() + timeout_s
    # The header and attachments are written during the logger's start-up; a file that grows
    # past them has a chunk of ticks: the logger is running and the loop is ticking.
    first_size = None
    while True:
        size = log.stat().st_size if log.exists() else 0
        if first_size is None and size > 4096:
            first_size = size
        elif first_size is not None and size > first_size:
            break
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"hilrt run did not start logging: {proc.communicate()[1]}")
        time.sleep(0.05)
    return proc, cfg, log
