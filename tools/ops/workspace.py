"""A working set: editable copies of the shipped configuration files in a folder (`hilrt init`).

The shipped files (``hilrt.rt.paths.CONFIG_DIR``: run configs, platform, plants, controllers,
DBC) are copied byte for byte with their relative layout, so the run configs' relative paths
(``controllers/…``, ``plants/…``, ``can/…``) resolve inside the working set, plus a README.md
saying what each file is. Invariants: a non-empty existing folder is refused unless ``force``
(then only the working-set files are replaced; other files are kept); every check happens
before the first write; every write is atomic and lands inside the folder.
"""

from __future__ import annotations

import os
from pathlib import Path

from hilrt.rt.errors import InputError
from hilrt.rt.formats.yamlio import atomic_write_bytes
from hilrt.rt.paths import CONFIG_DIR

README_NAME = "README.md"
SHIPPED_SUFFIXES = (".yaml", ".dbc", ".json")
"""What CONFIG_DIR ships (pyproject.toml's package-data for hilrt.config)."""


def shipped_files(config_dir: Path = CONFIG_DIR) -> list[Path]:
    """The shipped configuration files, relative to ``config_dir``, sorted."""
    return sorted(
        p.relative_to(config_dir)
        for p in config_dir.rglob("*")
        if p.is_file() and p.suffix in SHIPPED_SUFFIXES
    )


def readme_text(folder: str) -> str:
    """The working set's README.md: what each file is and what to run (``folder`` as typed)."""
    d = folder.rstrip("/") or "."
    return f"""# hilrt working set

Editable copies of the files shipped with hilrt (`hilrt init {d}`). Paths inside the run
configs are relative to the run config's folder; logs go to `./logs/` in the directory you
run from (set `log.path` to change that).

| file | what it is |
|---|---|
| `bench.yaml` | run config (hilrt.run/1): the bench demo, H-infinity at 5 kHz, simulated plant |
| `bench-10khz.yaml` | as `bench.yaml` at 10 kHz (its own H-infinity controller) |
| `can.yaml` | run config: the rig over CAN at 1 kHz (its header shows the rig simulator) |
| `bench-realistic.yaml`, `can-realistic.yaml` | as above on a realistic simulated rig |
| `platform.yaml` | the platform (hilrt.platform/2): Table 1, assumptions, weights, requirements |
| `plants/*.yaml` | plant models (hilrt.plant/1) the simulated driver plays |
| `controllers/*.yaml` | discrete controllers (hilrt.controller/1) the loop runs |
| `can/stewart.dbc` | the CAN frame layout of the rig |
| `foxglove/hilrt-layout.json` | a Foxglove layout for the live view (Import layout) |
| `foxglove/hilrt-log-layout.json` | the same signals for an MCAP log opened in Foxglove |

Run the bench demo (60 s real time; `--duration 2 --free-run` for a quick check):

    hilrt run {d}/bench.yaml

Redesign the controller after editing `platform.yaml`:

    hilrt synth {d}/platform.yaml -o {d}/controllers/hinf_5khz.yaml --plants-dir {d}/plants

Formats: docs/file-formats.md and docs/run-config.md of the hilrt repository.
"""


def _inside(path: Path, folder: Path) -> bool:
    """Whether ``path`` (following symlinks) lies in ``folder``."""
    return os.path.realpath(path).startswith(os.path.realpath(folder) + os.sep)


def init_workspace(
    folder: str | os.PathLike[str], force: bool = False, config_dir: Path = CONFIG_DIR
) -> list[Path]:
    """Write the working set into ``folder``; returns the files written (absolute paths).

    InputError (nothing written) when ``folder`` is a file, non-empty without ``force``, or a
    target would land outside it (a symlinked sub-folder).
    """
    folder_text = str(folder)
    target = Path(folder)
    if target.exists() and not target.is_dir():
        raise InputError(folder_text, None, "exists and is not a folder")
    if target.is_dir() and not force and any(target.iterdir()):
        raise InputError(folder_text, None, "is not empty (--force replaces the working-set files)")
    contents = {rel: (config_dir / rel).read_bytes() for rel in shipped_files(config_dir)}
    contents[Path(README_NAME)] = readme_text(folder_text).encode("utf-8")
    for rel in contents:
        if target.exists() and not _inside(target / rel, target):
            raise InputError(folder_text, str(rel), "would be written outside the folder")
    written = []
    for rel, data in contents.items():
        atomic_write_bytes(target / rel, data)
        written.append((target / rel).resolve())
    return written
