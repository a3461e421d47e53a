"""The systemd service: render and install the unit, and launch a command as the unit would.

``install_service`` (``hilrt install-service``) writes systemd/hilrt.service with
the venv's real ``hilrt`` path in ExecStart to ``ROOT/etc/systemd/system/``,
creates the unprivileged system user if missing, and copies the run config to
``ROOT/etc/hilrt/run.yaml``; every write is atomic, ``dry_run`` only describes.

The service starts DISARMED (0 A, amplifiers off) unless the run config says otherwise
in its ``supervisor:`` section (``start: armed``, warned about: with
``Restart=on-failure`` the rig then arms itself after every crash). A config without the
section (the bare loop: armed from tick 0 at full output when it names a controller) is
installed with ``supervisor: {start: disarmed}`` added: soft start and controlled stop at
their defaults. A lab arms it with :data:`ARM_STEP` (or ``hilrt ctl arm`` through the
live view, when the run config enables it).

``unit_launch_argv`` turns the unit's user, capability, limit and affinity
settings into a ``prlimit … setpriv … taskset …`` command line (util-linux), so
tests can run a process exactly as systemd would run ExecStart — without systemd.
"""

from __future__ import annotations

import os
import pwd
import resource
import shlex
import shutil
import stat
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from hilrt.rt.core.realtime import has_capability
from hilrt.rt.errors import InputError
from hilrt.rt.formats.yamlio import atomic_write_bytes, atomic_write_text, load_yaml_mapping
from hilrt.rt.paths import BENCH_CONFIG, PROJECT_ROOT

CAP_SYS_RESOURCE = 24
UNIT_TEMPLATE = PROJECT_ROOT / "systemd" / "hilrt.service"
UNIT_NAME = "hilrt.service"
UNIT_DIR = Path("etc/systemd/system")
CONFIG_DIR = Path("etc/hilrt")
RUN_CONFIG_NAME = "run.yaml"
DEFAULT_USER = "hilrt"
ENABLE_STEP = "systemctl daemon-reload && systemctl enable --now hilrt"
ARM_STEP = "systemctl kill -s SIGUSR1 --kill-whom=main hilrt"
"""Arm the running service (SIGUSR1 to the loop process; SIGUSR2 disarms)."""
DISARM_STEP = "systemctl kill -s SIGUSR2 --kill-whom=main hilrt"


# --------------------------------------------------------------------------- unit files


def parse_unit(text: str) -> dict[str, dict[str, list[str]]]:
    """A unit file as {section: {key: [values in order]}} (comments, continuations handled)."""
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] | None = None
    pending = ""
    for raw in text.splitlines():
        line = pending + raw.strip()
        pending = ""
        if line.endswith("\\"):
            pending = line[:-1] + " "
            continue
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
            continue
        if current is None or "=" not in line:
            continue
        key, value = line.split("=", 1)
        current.setdefault(key.strip(), []).append(value.strip())
    return sections


def unit_setting(unit: dict[str, dict[str, list[str]]], key: str, section: str = "Service") -> str:
    """The last value of ``key`` (systemd: later assignments win), '' if absent."""
    values = unit.get(section, {}).get(key, [])
    return values[-1] if values else ""


def render_unit(template: str, hilrt_path: str | os.PathLike[str], user: str = DEFAULT_USER) -> str:
    """The unit text with ExecStart's program replaced by ``hilrt_path`` and User/Group set."""
    out = []
    for line in template.splitlines():
        if line.startswith("ExecStart="):
            _, rest = line.split("=", 1)
            args = rest.split(None, 1)
            tail = f" {args[1]}" if len(args) > 1 else ""
            line = f"ExecStart={shlex.quote(str(hilrt_path))}{tail}"
        elif line.startswith("User="):
            line = f"User={user}"
        elif line.startswith("Group="):
            line = f"Group={user}"
        out.append(line)
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- launching


_CAP_SPLIT = str.maketrans({",": " "})


def _caps(value: str) -> list[str]:
    return [c.lower().removeprefix("cap_") for c in value.translate(_CAP_SPLIT).split()]


def launch_limit(value: str, res: int) -> str:
    """The unit's ``Limit*=`` value as prlimit takes it; clamped to this process's hard
    limit when it cannot raise limits (no CAP_SYS_RESOURCE, e.g. root in a container),
    where systemd itself could."""
    wanted = resource.RLIM_INFINITY if value in ("infinity", "") else int(value)
    if not has_capability(CAP_SYS_RESOURCE):
        hard = resource.getrlimit(res)[1]
        if hard != resource.RLIM_INFINITY and (wanted == resource.RLIM_INFINITY or wanted > hard):
            wanted = hard
    return "unlimited" if wanted == resource.RLIM_INFINITY else str(wanted)


def unit_launch_argv(
    unit_text: str, command: Sequence[str], *, setpriv: str = "setpriv", prlimit: str = "prlimit"
) -> list[str]:
    """argv that runs ``command`` with the unit's User/Group, ambient and bounding
    capabilities, NoNewPrivileges, LimitRTPRIO/LimitMEMLOCK and CPUAffinity.

    Must be started as root (it drops to the user); limits are clamped as in
    :func:`launch_limit`. Uses util-linux ``prlimit``,
    ``setpriv`` and ``taskset``; every tool execs the next, so the PID is the command's.
    """
    unit = parse_unit(unit_text)
    user = unit_setting(unit, "User") or "root"
    group = unit_setting(unit, "Group") or user
    argv: list[str] = [prlimit]
    for key, opt, res in (
        ("LimitRTPRIO", "--rtprio", resource.RLIMIT_RTPRIO),
        ("LimitMEMLOCK", "--memlock", resource.RLIMIT_MEMLOCK),
    ):
        value = unit_setting(unit, key)
        if value:
            limit = launch_limit(value, res)
            argv.append(f"{opt}={limit}:{limit}")
    argv += [setpriv, f"--reuid={user}", f"--regid={group}", "--init-groups"]
    ambient = _caps(" ".join(unit.get("Service", {}).get("AmbientCapabilities", [])))
    bounding = _caps(" ".join(unit.get("Service", {}).get("CapabilityBoundingSet", [])))
    if ambient:
        plus = ",".join(f"+{c}" for c in ambient)
        argv += [f"--inh-caps=-all,{plus}", f"--ambient-caps=-all,{plus}"]
    else:
        argv += ["--inh-caps=-all"]
    if bounding:
        argv.append("--bounding-set=-all," + ",".join(f"+{c}" for c in bounding))
    if unit_setting(unit, "NoNewPrivileges") in ("yes", "true", "1", "on"):
        argv.append("--no-new-privs")
    affinity = unit_setting(unit, "CPUAffinity")
    if affinity:
        argv += ["--", "taskset", "--cpu-list", affinity.replace(" ", ",")]
    else:
        argv.append("--")
    return [*argv, *command]


# --------------------------------------------------------------------------- install


@dataclass
class InstallPlan:
    """What install_service did (or, dry run, would do): one line per action."""

    actions: list[str] = field(default_factory=list)
    """Changes made (dry run: that would be made), imperative ("write X")."""
    notes: list[str] = field(default_factory=list)
    """Facts found that need no change."""
    warnings: list[str] = field(default_factory=list)
    next_step: str = ENABLE_STEP
    unit_path: Path | None = None
    config_path: Path | None = None


def venv_hilrt() -> Path:
    """The ``hilrt`` script next to this interpreter (the venv's), else the one on PATH."""
    candidate = Path(sys.executable).parent / "hilrt"
    if candidate.is_file() and os.access(candidate, os.X_OK):
        return candidate.absolute()
    found = shutil.which("hilrt")
    if found:
        return Path(found).absolute()
    raise InputError(None, "hilrt", f"no hilrt executable next to {sys.executable} or on PATH")


def _world_traversable(path: Path) -> str | None:
    """The first directory above ``path`` that others cannot enter, or None."""
    for parent in [path, *path.parents][::-1]:
        try:
            mode = parent.stat().st_mode
        except OSError:
            return str(parent)
        if stat.S_ISDIR(mode) and not mode & stat.S_IXOTH:
            return str(parent)
    return None


def _interpreter(script: Path) -> Path | None:
    """The real path of the interpreter in ``script``'s #! line (symlinks resolved)."""
    try:
        with open(script, "rb") as f:
            first = f.readline(4096)
    except OSError:
        return None
    if not first.startswith(b"#!"):
        return None
    words = first[2:].decode(errors="replace").split()
    return Path(words[0]).resolve() if words else None


def _user_exists(root: Path, user: str) -> bool:
    if root == Path("/"):
        try:
            pwd.getpwnam(user)
        except KeyError:
            return False
        return True
    passwd = root / "etc" / "passwd"
    if not passwd.is_file():
        return False
    return any(line.split(":", 1)[0] == user for line in passwd.read_text().splitlines())


def _useradd_argv(root: Path, user: str) -> list[str] | None:
    base = ["useradd", "--system", "--user-group", "--no-create-home"]
    base += ["--home-dir", "/var/lib/hilrt", "--shell", "/usr/sbin/nologin"]
    if root == Path("/"):
        return [*base, user]
    if not (root / "etc" / "passwd").is_file():
        return None
    return [*base, "--prefix", str(root), user]


@dataclass(frozen=True)
class InstalledConfig:
    """The run config as the service will read it."""

    data: bytes
    start: str
    """The supervisor's start state of the service: ``disarmed`` or ``armed``."""
    added_section: bool
    """True when the source had no ``supervisor:`` section and one was added."""


def _installed_config(run_config: str | os.PathLike[str]) -> InstalledConfig:
    """The run config as installed: fully validated (InputError before anything is written),
    with relative paths (controller, plant, DBC, ...) made absolute so they still resolve
    from /etc/hilrt, and starting DISARMED unless its ``supervisor:`` section says armed."""
    import yaml

    from hilrt.rt.formats.runconfig import load_run_config, parse_run_config, with_absolute_paths

    src = Path(run_config)
    load_run_config(src)
    data = with_absolute_paths(load_yaml_mapping(src), src.resolve().parent)
    added = data.get("supervisor") is None
    if added:  # the bare loop would arm at every (re)start, at full output
        data["supervisor"] = {"start": "disarmed"}
    cfg = parse_run_config(data, str(src), src.resolve().parent)
    header = f"# Installed by `hilrt install-service` from {src.resolve()}; paths made absolute"
    header += "; supervisor: {start: disarmed} added.\n" if added else ".\n"
    text = header + yaml.safe_dump(data, sort_keys=False)
    return InstalledConfig(text.encode("utf-8"), cfg.supervisor.start, added)


def install_service(
    *,
    root: str | os.PathLike[str] = "/",
    run_config: str | os.PathLike[str] | None = None,
    hilrt_path: str | os.PathLike[str] | None = None,
    user: str = DEFAULT_USER,
    dry_run: bool = False,
    force: bool = False,
    template: str | os.PathLike[str] = UNIT_TEMPLATE,
) -> InstallPlan:
    """Install the unit, the user and the run config under ``root``; see the module docstring.

    The run config is checked to be a YAML mapping first (InputError, nothing written).
    An existing, different /etc/hilrt/run.yaml is kept unless ``force``; ``user`` root
    is refused unless ``force``.
    """
    if user == "root" and not force:
        raise InputError(
            None,
            "--user",
            "root: the service would run as root (any bug then owns the machine); use a "
            f"dedicated user (default {DEFAULT_USER}) or pass --force",
        )
    root = Path(root)
    plan = InstallPlan()
    exe = Path(hilrt_path) if hilrt_path is not None else venv_hilrt()
    if not exe.is_absolute():
        raise InputError(None, "--hilrt", f"{exe} is not an absolute path")
    config_bytes: bytes | None = None
    if run_config is None and not (root / CONFIG_DIR / RUN_CONFIG_NAME).is_file():
        raise InputError(
            None,
            "--config",
            f"{root / CONFIG_DIR / RUN_CONFIG_NAME} does not exist, and the unit reads it: name "
            f"the run config to install (e.g. --config {BENCH_CONFIG}, the simulated bench)",
        )
    if run_config is not None:
        installed = _installed_config(run_config)
        config_bytes = installed.data
        if installed.added_section:
            plan.notes.append(
                f"{run_config} has no supervisor: section: installed with "
                "supervisor: {start: disarmed} added (soft start and stop ramps at their "
                "defaults, docs/supervisor.md)"
            )
        if installed.start == "armed":
            plan.warnings.append(
                f"{run_config} says supervisor.start: armed: the service arms the rig at "
                "every start and after every restart (Restart=on-failure)"
            )
        else:
            plan.notes.append(
                f"the service starts DISARMED (0 A); arm it with: {ARM_STEP} "
                f"(disarm: {DISARM_STEP}), or hilrt ctl arm when the live view is enabled"
            )
    unit_text = render_unit(Path(template).read_text(encoding="utf-8"), exe, user)

    needed = [exe, PROJECT_ROOT]
    interpreter = _interpreter(exe)
    if interpreter is not None:
        needed.append(interpreter)
    for hidden in ("/home", "/root", "/run/user"):  # one warning per folder, naming its paths
        under = [str(p) for p in needed if str(p).startswith(hidden + "/")]
        if under:
            plan.warnings.append(
                f"{', '.join(under)} under {hidden}, which ProtectHome=yes hides from the "
                "service: install python and the venv elsewhere (e.g. /opt/hilrt) or set "
                "ProtectHome=read-only"
            )
    blocked: dict[str, list[str]] = {}
    for path in needed:
        folder = _world_traversable(path)
        if folder:
            blocked.setdefault(folder, []).append(str(path))
    for folder, paths in blocked.items():
        plan.warnings.append(
            f"{folder} is not searchable by other users: user {user} cannot reach "
            + ", ".join(paths)
        )

    if root.resolve() != Path("/"):  # a staging root: enable offline, start once booted
        plan.next_step = (
            f"systemctl --root={root} enable hilrt (then, booted: systemctl start hilrt)"
        )
    plan.unit_path = root / UNIT_DIR / UNIT_NAME
    plan.actions.append(f"write {plan.unit_path} (ExecStart={exe} ...)")
    if not dry_run:
        atomic_write_text(plan.unit_path, unit_text)
        os.chmod(plan.unit_path, 0o644)

    if _user_exists(root, user):
        plan.notes.append(f"user {user} exists")
    else:
        argv = _useradd_argv(root, user)
        if argv is None:
            plan.warnings.append(f"user {user} not created: {root / 'etc/passwd'} does not exist")
        else:
            plan.actions.append("create system user: " + shlex.join(argv))
            if not dry_run:
                done = subprocess.run(argv, capture_output=True, text=True, check=False)
                if done.returncode != 0:
                    raise InputError(None, "user", f"useradd failed: {done.stderr.strip()}")

    if config_bytes is not None:
        plan.config_path = root / CONFIG_DIR / RUN_CONFIG_NAME
        if (
            plan.config_path.exists()
            and plan.config_path.read_bytes() != config_bytes
            and not force
        ):
            plan.notes.append(f"kept existing {plan.config_path} (differs; --force replaces it)")
        else:
            plan.actions.append(f"copy {run_config} -> {plan.config_path}")
            if not dry_run:
                atomic_write_bytes(plan.config_path, config_bytes)
                os.chmod(plan.config_path, 0o644)

    return plan
