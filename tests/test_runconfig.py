"""hilrt.run/1: the bench demo's values, defaults, relative paths, command-line overrides."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from loop_support import BENCH, CONTROLLER_5KHZ, PLANT_UNDAMPED, run_hilrt, write_config

from hilrt.rt.errors import InputError
from hilrt.rt.formats.runconfig import load_run_config, parse_run_config
from hilrt.rt.run.cli import overrides
from hilrt.rt.run.session import effective_config_text, load_config
from hilrt.tools.cli.main import build_parser

MINIMAL = {"format": "hilrt.run/1", "driver": {"name": "sim", "plant": "p.yaml"}}


def test_bench_config_values():
    cfg = load_run_config(BENCH)
    assert cfg.rate_hz == 5000.0 and cfg.period_ns == 200_000
    assert cfg.controller_path == CONTROLLER_5KHZ.resolve() and cfg.supervisor.start == "armed"
    assert cfg.duration_s == 60.0 and cfg.free_run is False
    assert (cfg.overrun_policy, cfg.overrun_stop_after, cfg.overrun_grace_s) == ("skip", 10, 0.5)
    assert cfg.sensor_stop_after == 500
    assert (cfg.priority, cfg.cpus, cfg.lock_memory) == (80, None, True)
    assert cfg.driver["name"] == "sim" and cfg.driver["plant"] == "plants/stewart_undamped.yaml"
    assert (BENCH.parent / cfg.driver["plant"]).resolve() == PLANT_UNDAMPED.resolve()
    assert cfg.log_enabled and cfg.log_path is None  # default: ./logs (paths.default_log_dir)
    assert cfg.log_min_free_bytes == 200_000_000 and cfg.log_disk_policy == "stop_loop"
    assert cfg.text == BENCH.read_text()


def test_defaults_of_a_minimal_config(tmp_path):
    cfg = parse_run_config(MINIMAL, "run.yaml", tmp_path)
    assert cfg.rate_hz == 5000.0 and cfg.controller_path is None
    assert cfg.supervisor.start == "disarmed"
    assert cfg.duration_s is None and cfg.free_run is False
    assert (cfg.overrun_policy, cfg.overrun_stop_after, cfg.overrun_grace_s) == ("skip", 10, 0.5)
    assert cfg.sensor_stop_after == 500 and cfg.priority == 80 and cfg.lock_memory
    assert cfg.log_enabled and cfg.log_path is None and cfg.log_rotate_s is None
    assert cfg.log_rotate_bytes is None and cfg.log_min_free_bytes == 0


def test_paths_are_relative_to_the_config_folder(tmp_path):
    data = dict(MINIMAL, controller="k/ctrl.yaml", log={"path": "out/run.mcap", "rotate_mb": 2})
    cfg = parse_run_config(data, str(tmp_path / "run.yaml"), tmp_path)
    assert cfg.controller_path == (tmp_path / "k" / "ctrl.yaml").resolve()
    assert cfg.supervisor.start == "armed"  # no supervisor section: armed with a controller
    assert cfg.log_path == str(tmp_path / "out/run.mcap") and cfg.log_rotate_bytes == 2_000_000


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"format": "hilrt.run/2"}, "format"),
        ({"mode": "active"}, "mode"),  # not a key: supervisor.start says it
        ({"controller": 5}, "controller"),
        ({"driver": {"plant": "p.yaml"}}, "driver.name"),
        ({"driver": "sim"}, "driver"),
        ({"loop": {"rate_hz": 200000}}, "loop.rate_hz"),
        ({"loop": {"rate_hz": True}}, "loop.rate_hz"),
        ({"loop": {"duration_s": 0}}, "loop.duration_s"),
        ({"loop": {"overrun": {"stop_after": 2.5}}}, "loop.overrun.stop_after"),
        ({"loop": {"overrun": {"when": 1}}}, "loop.overrun.when"),
        ({"loop": {"overrun": []}}, "loop.overrun"),
        ({"realtime": {"cpus": [0, -1]}}, "realtime.cpus"),
        ({"realtime": {"cpus": [True]}}, "realtime.cpus"),
        ({"realtime": {"prio": 80}}, "realtime.prio"),
        ({"log": {"enabled": 1}}, "log.enabled"),
        ({"log": {"path": 3}}, "log.path"),
        ({"log": {"rotate_mb": -1}}, "log.rotate_mb"),
        ({"log": {"min_free_mb": -5}}, "log.min_free_mb"),
        ({"log": {"keep": 3}}, "log.keep"),
        ({"realtime": {"spin_us": -1}}, "realtime.spin_us"),
        ({"realtime": {"spin_us": 100}}, "realtime.spin_us"),  # half the 200 us period
        ({"realtime": {"cpu_dma_latency_us": 1.5}}, "realtime.cpu_dma_latency_us"),
        ({"realtime": {"cpu_dma_latency_us": -1}}, "realtime.cpu_dma_latency_us"),
        ({"realtime": {"cpu_dma_latency_us": 1 << 31}}, "realtime.cpu_dma_latency_us"),
    ],
)
def test_bad_fields_name_the_field(tmp_path, changes, field):
    data = dict(MINIMAL)
    for k, v in changes.items():
        data[k] = v
    with pytest.raises(InputError) as e:
        parse_run_config(data, "run.yaml", tmp_path)
    assert e.value.source == "run.yaml" and e.value.field == field, str(e.value)


@pytest.mark.parametrize("mode", ["active", "off"])
def test_hilrt_run_refuses_a_mode_key_naming_file_field_and_the_supervisor_spelling(tmp_path, mode):
    """Whether the outputs are armed at start is supervisor.start alone: `hilrt run` on a
    file that says it with ``mode`` exits 2 with one line naming the file, the field and
    the spelling to use, before anything runs or is logged."""
    cfg = write_config(tmp_path, {"mode": mode, "supervisor": {"start": "disarmed"}})
    done = run_hilrt(str(cfg), "--log", str(tmp_path / "x.mcap"), "--duration", "1")
    assert done.returncode == 2, done.stdout + done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith(f"hilrt run: error: {cfg}: mode: not a run-config key: "), line
    assert "supervisor: {start: armed}" in line and "supervisor: {start: disarmed}" in line
    assert done.stdout == "" and not (tmp_path / "x.mcap").exists()
    spelled = write_config(tmp_path, {"supervisor": {"start": "disarmed"}}, name="ok.yaml")
    assert load_run_config(spelled).supervisor.start == "disarmed"  # the spelling it names


def _args(*argv: str):
    return build_parser().parse_args(["run", *argv])


def test_command_line_overrides(tmp_path):
    def load(*argv: str):  # as `hilrt run` does: the parsed options into load_config
        a = _args(str(BENCH), *argv)
        return load_config(a.config, **overrides(a))

    cfg = load("--rate", "4000", "--duration", "2.5", "--free-run", "--no-log")
    assert cfg.rate_hz == 4000.0 and cfg.period_ns == 250_000
    assert cfg.duration_s == 2.5 and cfg.free_run and not cfg.log_enabled
    cfg = load("--log", str(tmp_path / "a.mcap"))
    assert cfg.log_path == str(tmp_path / "a.mcap")
    cfg = load("--log-dir", str(tmp_path / "d"))
    assert cfg.log_path == str(tmp_path / "d") + "/"
    # the embedded run config is the one that ran: file plus overrides
    text = effective_config_text(load("--rate", "4000", "--duration", "3"))
    loop = yaml.safe_load(text)["loop"]
    assert loop["rate_hz"] == 4000.0 and loop["duration_s"] == 3.0
    assert loop["overrun"]["stop_after"] == 10  # the rest as in the file


def test_default_config_is_the_bench_demo():
    assert Path(_args().config).resolve() == BENCH.resolve()
