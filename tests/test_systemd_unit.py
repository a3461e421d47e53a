"""systemd/hilrt.service: read back with configparser (an independent reader), checked
by systemd-analyze verify, installed into a staging root by the real CLI, and a
real process launched the way the unit runs ExecStart (user, caps, limits)."""

from __future__ import annotations

import configparser
import json
import os
import pwd
import resource
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from hilrt.rt.ops.service import (
    ENABLE_STEP,
    UNIT_TEMPLATE,
    _world_traversable,
    parse_unit,
    render_unit,
    unit_launch_argv,
)
from hilrt.rt.paths import PROJECT_ROOT

IS_ROOT = os.geteuid() == 0
VENV_HILRT = Path(sys.executable).parent / "hilrt"
ANALYZE = shutil.which("systemd-analyze")
CAP_IPC_LOCK, CAP_SYS_NICE = 14, 23
TWO_CAPS = (1 << CAP_IPC_LOCK) | (1 << CAP_SYS_NICE)
REALTIME_PY = PROJECT_ROOT / "rt" / "core" / "realtime.py"


def read_unit(text: str) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=False, interpolation=None, delimiters=("=",))
    cp.optionxform = str  # keys are case-sensitive
    cp.read_string(text)
    return cp


@pytest.fixture(scope="module")
def unit() -> configparser.SectionProxy:
    return read_unit(UNIT_TEMPLATE.read_text())["Service"]


def test_unit_has_the_required_service_settings(unit):
    assert unit["Type"] == "notify"
    assert unit["NotifyAccess"] == "all"  # pings come from the logger child
    assert unit["WatchdogSec"].rstrip("s").isdigit()
    assert unit["Restart"] == "on-failure"
    assert unit["User"] == "hilrt" and "DynamicUser" not in unit
    assert unit["KillSignal"] == "SIGTERM"
    assert unit["ExecReload"].split()[-2:] == ["-HUP", "$MAINPID"]
    exec_args = unit["ExecStart"].split()
    assert exec_args[1:] == ["run", "/etc/hilrt/run.yaml", "--log-dir", "/var/log/hilrt"]


def test_unit_grants_exactly_the_two_real_time_capabilities(unit):
    assert set(unit["AmbientCapabilities"].split()) == {"CAP_SYS_NICE", "CAP_IPC_LOCK"}
    assert set(unit["CapabilityBoundingSet"].split()) == {"CAP_SYS_NICE", "CAP_IPC_LOCK"}
    assert unit["LimitMEMLOCK"] == "infinity"
    assert int(unit["LimitRTPRIO"]) >= 80
    assert unit["NoNewPrivileges"] == "yes"
    assert unit["CPUAffinity"]


def test_unit_hardening_keeps_sched_fifo_and_can(unit):
    assert unit["ProtectSystem"] == "strict"
    assert unit["ProtectHome"] == "yes" and unit["PrivateTmp"] == "yes"
    for key in ("ProtectKernelTunables", "ProtectKernelModules", "ProtectKernelLogs"):
        assert unit[key] == "yes"
    assert {"AF_CAN", "AF_UNIX", "AF_NETLINK"} <= set(unit["RestrictAddressFamilies"].split())
    assert unit.get("RestrictRealtime", "no") == "no"
    assert unit["LogsDirectory"] == "hilrt" and unit["StateDirectory"] == "hilrt"


def test_parse_unit_agrees_with_configparser():
    text = UNIT_TEMPLATE.read_text()
    ours = parse_unit(text)
    theirs = read_unit(text)
    for section in theirs.sections():
        for key, value in theirs[section].items():
            # configparser keeps the last of repeated keys, as systemd's "last wins".
            assert ours[section][key][-1] == value, key
    assert len(ours["Service"]["SystemCallFilter"]) == 2  # repeats are all kept


def test_render_substitutes_the_real_hilrt_and_the_user():
    text = render_unit(UNIT_TEMPLATE.read_text(), "/srv/x y/hilrt", user="lab")
    svc = read_unit(text)["Service"]
    assert svc["ExecStart"].startswith("'/srv/x y/hilrt' run /etc/hilrt/run.yaml")
    assert svc["User"] == "lab" and svc["Group"] == "lab"


def _verify(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [ANALYZE, "verify", str(path)], capture_output=True, text=True, timeout=120, check=False
    )


@pytest.mark.skipif(
    ANALYZE is None, reason="systemd-analyze not installed (apt-get install systemd)"
)
def test_systemd_analyze_verify_is_silent(tmp_path):
    # verify needs ExecStart to exist: render the unit with the venv's real hilrt.
    # It does not resolve User= (the user is looked up only when systemd starts the
    # service), so no user is needed here; the launch test below covers the user.
    unit_file = tmp_path / "hilrt.service"
    unit_file.write_text(render_unit(UNIT_TEMPLATE.read_text(), VENV_HILRT))
    done = _verify(unit_file)
    assert done.returncode == 0 and done.stderr == "", done.stderr


@pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze not installed")
def test_systemd_analyze_verify_does_catch_a_broken_unit(tmp_path):
    unit_file = tmp_path / "hilrt.service"
    text = render_unit(UNIT_TEMPLATE.read_text(), tmp_path / "missing" / "hilrt")
    unit_file.write_text(text.replace("Type=notify", "Type=notify\nRestrictRealtim=yes"))
    done = _verify(unit_file)
    assert "RestrictRealtim" in done.stderr and "missing/hilrt" in done.stderr


# --------------------------------------------------------------------------- install-service


def hilrt_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hilrt.tools.cli.main", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def staging_root(tmp_path: Path) -> Path:
    root = tmp_path / "root"
    (root / "etc").mkdir(parents=True)
    (root / "etc" / "passwd").write_text("root:x:0:0:root:/root:/bin/bash\n")
    (root / "etc" / "group").write_text("root:x:0:\n")
    (root / "etc" / "shadow").write_text("root:*:19000:0:99999:7:::\n")
    (root / "etc" / "gshadow").write_text("root:*::\n")
    for name in ("shadow", "gshadow"):
        os.chmod(root / "etc" / name, 0o600)
    return root


def tree(path: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()
    }


@pytest.fixture
def run_config(tmp_path) -> Path:
    """A valid run config with paths relative to its own folder (as config/bench.yaml)."""
    src = tmp_path / "lab"
    (src / "controllers").mkdir(parents=True)
    (src / "plants").mkdir()
    shipped = PROJECT_ROOT / "config"
    shutil.copy(shipped / "controllers/hinf_5khz.yaml", src / "controllers/k.yaml")
    shutil.copy(shipped / "plants/stewart_undamped.yaml", src / "plants/p.yaml")
    cfg = src / "run.yaml"
    cfg.write_text(
        "format: hilrt.run/1\ncontroller: controllers/k.yaml\nloop: {rate_hz: 5000}\n"
        "driver: {name: sim, plant: plants/p.yaml}\n"
    )
    return cfg


def _installed_resolves_to_source(installed: Path, source: Path) -> None:
    """The installed copy validates where it lies and names the same files, absolutely."""
    from hilrt.rt.formats.runconfig import load_run_config

    cfg = load_run_config(installed)
    assert cfg.controller_path == (source.parent / "controllers/k.yaml").resolve()
    assert Path(cfg.driver["plant"]) == (source.parent / "plants/p.yaml").resolve()


def test_install_service_into_a_staging_root(tmp_path, run_config):
    root = staging_root(tmp_path)
    done = hilrt_cli("install-service", "--root", str(root), "--config", str(run_config))
    assert done.returncode == 0, done.stderr
    unit_text = (root / "etc/systemd/system/hilrt.service").read_text()
    svc = read_unit(unit_text)["Service"]
    assert svc["ExecStart"].split()[0] == str(VENV_HILRT)
    _installed_resolves_to_source(root / "etc/hilrt/run.yaml", run_config)
    # a staging root: enabled offline there, never `systemctl enable --now` on this machine
    assert ENABLE_STEP not in done.stdout
    assert done.stdout.splitlines()[-1].startswith(f"next: systemctl --root={root} enable hilrt")
    if IS_ROOT and shutil.which("useradd"):
        users = [line.split(":") for line in (root / "etc/passwd").read_text().splitlines()]
        hilrt = [u for u in users if u[0] == "hilrt"]
        assert hilrt and hilrt[0][2] != "0" and hilrt[0][6] == "/usr/sbin/nologin"
    # A second run keeps everything (idempotent) and finds the user.
    again = hilrt_cli("install-service", "--root", str(root), "--config", str(run_config))
    assert again.returncode == 0 and (root / "etc/hilrt/run.yaml").exists()


def test_install_service_refuses_a_unit_without_its_run_config(tmp_path):
    root = staging_root(tmp_path)
    before = tree(root)
    done = hilrt_cli("install-service", "--root", str(root))
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1
    assert "--config" in done.stderr and str(root / "etc/hilrt/run.yaml") in done.stderr
    assert tree(root) == before
    target = root / "etc/hilrt/run.yaml"  # one already installed: kept, the unit written
    target.parent.mkdir(parents=True)
    target.write_text("format: hilrt.run/1\n# the lab's own\n")
    done = hilrt_cli("install-service", "--root", str(root))
    assert done.returncode == 0, done.stderr
    assert (root / "etc/systemd/system/hilrt.service").is_file()
    assert "the lab's own" in target.read_text()


def test_install_service_refuses_a_run_config_that_does_not_exist(tmp_path):
    """--config naming no file: exit 2, one line naming it, nothing installed or printed."""
    root = staging_root(tmp_path)
    before = tree(root)
    missing = tmp_path / "lab" / "can.yaml"
    done = hilrt_cli("install-service", "--root", str(root), "--config", str(missing))
    assert done.returncode == 2, done.stdout + done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert str(missing) in line and line.startswith("hilrt install-service: error: ")
    assert done.stdout == "" and tree(root) == before


def test_install_service_says_each_warning_once(tmp_path, run_config):
    """An executable and its interpreter behind one closed folder: one warning naming both."""
    closed = tmp_path / "closed"
    (closed / "bin").mkdir(parents=True)
    python = closed / "bin" / "python"
    python.write_text("")
    exe = closed / "bin" / "hilrt"
    exe.write_text(f"#!{python}\n")
    closed.chmod(0o700)
    root = staging_root(tmp_path)
    args = ("install-service", "--root", str(root), "--config", str(run_config))
    done = hilrt_cli(*args, "--hilrt", str(exe))
    assert done.returncode == 0, done.stderr
    warnings = [line for line in done.stderr.splitlines() if line.startswith("warning: ")]
    assert len(warnings) == len(set(warnings))
    about = [w for w in warnings if str(exe) in w]
    assert len(about) == 1 and str(python) in about[0] and "not searchable" in about[0]


def test_install_service_dry_run_writes_nothing(tmp_path, run_config):
    root = staging_root(tmp_path)
    before = tree(root)
    done = hilrt_cli(
        "install-service", "--dry-run", "--root", str(root), "--config", str(run_config)
    )
    assert done.returncode == 0, done.stderr
    assert tree(root) == before
    assert "would write" in done.stdout and "hilrt.service" in done.stdout
    assert "would copy" in done.stdout


def test_install_service_bad_config_is_bad_input_and_writes_nothing(tmp_path):
    root = staging_root(tmp_path)
    bad = tmp_path / "bad.yaml"
    bad.write_text("- a list\n- not a mapping\n")
    before = tree(root)
    done = hilrt_cli("install-service", "--root", str(root), "--config", str(bad))
    assert done.returncode == 2
    assert str(bad) in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert tree(root) == before


def test_install_service_keeps_a_different_run_config_unless_forced(tmp_path, run_config):
    root = staging_root(tmp_path)
    target = root / "etc/hilrt/run.yaml"
    target.parent.mkdir(parents=True)
    target.write_text("format: hilrt.run/1\n# the lab's own\n")
    done = hilrt_cli("install-service", "--root", str(root), "--config", str(run_config))
    assert done.returncode == 0 and "kept existing" in done.stdout
    assert "the lab's own" in target.read_text()
    done = hilrt_cli("install-service", "--root", str(root), "--config", str(run_config), "--force")
    assert done.returncode == 0
    _installed_resolves_to_source(target, run_config)


# --------------------------------------------------------------------------- launch as the unit


def _ensure_user(name: str) -> None:
    try:
        pwd.getpwnam(name)
    except KeyError:
        subprocess.run(
            [
                "useradd",
                "--system",
                "--user-group",
                "--no-create-home",
                "--shell",
                "/usr/sbin/nologin",
                name,
            ],
            check=True,
        )


def _status(pid: int) -> dict[str, str]:
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        out[key] = value.strip()
    return out


def _limits(pid: int) -> dict[str, list[str]]:
    out = {}
    for line in Path(f"/proc/{pid}/limits").read_text().splitlines()[1:]:
        name = line[:26].strip()
        out[name] = line[26:].split()
    return out


def _python_for_the_user() -> str | None:
    """An interpreter user hilrt can execute: the venv's when its real path is readable
    by others, else the system python3 (the probes below need only the stdlib)."""
    for candidate in (sys.executable, "/usr/bin/python3"):
        if Path(candidate).exists():
            real = Path(candidate).resolve()
            if _world_traversable(real.parent) is None and os.stat(real).st_mode & 0o001:
                return candidate
    return None


USER_PYTHON = _python_for_the_user()
launchable = pytest.mark.skipif(
    not (
        IS_ROOT and shutil.which("useradd") and shutil.which("setpriv") and shutil.which("prlimit")
    )
    or USER_PYTHON is None
    or _world_traversable(PROJECT_ROOT) is not None,
    reason="needs root, useradd, setpriv, prlimit, a python and a checkout others can read",
)


@launchable
def test_launch_as_the_unit_runs_unprivileged_with_only_the_two_caps():
    _ensure_user("hilrt")
    argv = unit_launch_argv(
        UNIT_TEMPLATE.read_text(), [USER_PYTHON, "-c", "import time; time.sleep(60)"]
    )
    proc = subprocess.Popen(argv)
    try:
        deadline = time.monotonic() + 20
        while True:  # until prlimit/setpriv/taskset have exec'd into the probe
            assert proc.poll() is None, "the launched command exited"
            st = _status(proc.pid)
            # Between fork and exec the child is still a copy of this python: wait for the
            # probe's own command line, not just the name.
            cmdline = Path(f"/proc/{proc.pid}/cmdline").read_bytes().split(b"\0")
            if st["Name"].startswith("python") and b"import time; time.sleep(60)" in cmdline:
                break
            assert time.monotonic() < deadline, st["Name"]
            time.sleep(0.02)
        uid = pwd.getpwnam("hilrt").pw_uid
        assert st["Uid"].split() == [str(uid)] * 4
        assert int(st["CapEff"], 16) == TWO_CAPS
        assert int(st["CapAmb"], 16) == TWO_CAPS
        assert int(st["CapBnd"], 16) == TWO_CAPS
        assert st["NoNewPrivs"] == "1"
        limits = _limits(proc.pid)
        rtprio = read_unit(UNIT_TEMPLATE.read_text())["Service"]["LimitRTPRIO"]
        memlock = "unlimited"
        if not int(_status(os.getpid())["CapEff"], 16) >> 24 & 1:
            # No CAP_SYS_RESOURCE here (root in a container): limits cannot be raised
            # above our hard ones, as systemd could; the caps above make them moot.
            hard_rt = resource.getrlimit(resource.RLIMIT_RTPRIO)[1]
            hard_ml = resource.getrlimit(resource.RLIMIT_MEMLOCK)[1]
            if hard_rt != resource.RLIM_INFINITY:
                rtprio = str(min(int(rtprio), hard_rt))
            if hard_ml != resource.RLIM_INFINITY:
                memlock = str(hard_ml)
        assert limits["Max realtime priority"][:2] == [rtprio, rtprio]
        assert limits["Max locked memory"][:2] == [memlock, memlock]
    finally:
        proc.kill()
        proc.wait()


PROBE = textwrap.dedent(
    """
    import importlib.util, json, os, sys
    spec = importlib.util.spec_from_file_location("realtime", sys.argv[1])
    realtime = sys.modules["realtime"] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(realtime)  # stdlib-only module: any python3 can load it
    configure_realtime = realtime.configure_realtime
    r = configure_realtime(80, [os.cpu_count() - 1], lock_memory=True)
    print(json.dumps({"warnings": r.warnings, "fifo": r.sched_fifo_priority,
                      "locked": r.memory_locked, "uid": os.getuid()}))
    """
)


@launchable
def test_the_units_caps_and_limits_suffice_for_configure_realtime():
    _ensure_user("hilrt")
    text = UNIT_TEMPLATE.read_text()
    done = subprocess.run(
        unit_launch_argv(text, [USER_PYTHON, "-c", PROBE, str(REALTIME_PY)]),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["uid"] != 0 and out["warnings"] == []
    assert out["fifo"] == 80 and out["locked"]
    # Control: without the ambient capabilities and limits the same probe is refused.
    stripped = "\n".join(
        line
        for line in text.splitlines()
        if not line.startswith(("AmbientCapabilities", "LimitRTPRIO", "LimitMEMLOCK"))
    )
    done = subprocess.run(
        unit_launch_argv(stripped, [USER_PYTHON, "-c", PROBE, str(REALTIME_PY)]),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    out = json.loads(done.stdout)
    assert out["fifo"] is None and not out["locked"] and len(out["warnings"]) == 2


def test_install_service_refuses_user_root_unless_forced(tmp_path, run_config):
    root = staging_root(tmp_path)
    before = tree(root)
    args = ("install-service", "--root", str(root), "--config", str(run_config), "--user", "root")
    done = hilrt_cli(*args)
    assert done.returncode == 2, done.stdout
    assert "--user: root" in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert tree(root) == before
    forced = hilrt_cli(*args, "--force")
    assert forced.returncode == 0, forced.stderr
    svc = read_unit((root / "etc/systemd/system/hilrt.service").read_text())["Service"]
    assert svc["User"] == "root"
