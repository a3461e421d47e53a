"""``hilrt export``: tick fields of a run log as CSV, Parquet, MATLAB MAT or ASAM MDF4.

Multi-valued fields become one signal each: ``NAME_x|y|z`` for three values, else
``NAME_1..n``; ``tick`` and ``t_ns`` always come first. A MAT file is the
ControlDesk recording struct (``X.Data`` time in s, ``Y(k).Name`` / ``Y(k).Data`` per
signal), an MF4 file one channel group on the time base ``tick * period`` in s. A time
window (``start_s``/``end_s``, run time in s) keeps the ticks with ``start_s <= t <= end_s``.
The file is written atomically: bad input leaves nothing behind.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence

import numpy as np

from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import AXES
from hilrt.rt.formats.yamlio import atomic_path

FORMATS = ("csv", "parquet", "mat", "mf4")
"""Formats ``hilrt export`` writes (parquet needs pyarrow, mf4 the ``mdf`` extra)."""
UNIT_SUFFIXES = {"_mps2": "m/s^2", "_n": "N", "_a": "A", "_ns": "ns"}
"""Unit of a tick field from its name's suffix (fields without one are plain numbers)."""
MAT_TIME_NAME = "Time"
"""``X.Name`` of a MAT export: the time axis of every ``Y(k)``."""


def field_unit(field: str) -> str:
    """The SI unit of tick field ``field`` ('' for counts, codes and masks)."""
    return next((u for s, u in UNIT_SUFFIXES.items() if field.endswith(s)), "")


def _columns(
    ticks: np.ndarray, channels: Sequence[str], source: str
) -> dict[str, tuple[np.ndarray, str]]:
    """Signal name -> (samples, unit) of the chosen fields, vectors split per element."""
    from hilrt.rt.formats.logschema import TICK_FIELDS

    counts = {f.name: f.count for f in TICK_FIELDS}
    out: dict[str, tuple[np.ndarray, str]] = {}
    for ch in channels:
        if ch not in counts:
            raise InputError(
                source, "--channels", f"unknown channel {ch!r} (one of {', '.join(counts)})"
            )
        v, n, unit = ticks[ch], counts[ch], field_unit(ch)
        if n == 1:
            out[ch] = (v, unit)
        else:
            labels = AXES if n == 3 else [str(i + 1) for i in range(n)]
            for i, lab in enumerate(labels):
                out[f"{ch}_{lab}"] = (v[:, i], unit)
    return out


def window(log, start_s: float | None, end_s: float | None) -> np.ndarray:
    """The ticks of ``log`` with ``start_s <= tick * period <= end_s`` (None: open end)."""
    t = log.t_s
    for name, v in (("--start", start_s), ("--end", end_s)):
        if v is not None and not np.isfinite(v):
            raise InputError(log.path, name, f"must be a finite time in s, got {v}")
    if start_s is not None and end_s is not None and end_s < start_s:
        raise InputError(log.path, "--end", f"{end_s:g} s is before --start {start_s:g} s")
    keep = np.ones(t.size, dtype=bool)
    if start_s is not None:
        keep &= t >= start_s
    if end_s is not None:
        keep &= t <= end_s
    if not np.any(keep):
        span = f"{t[0]:g}..{t[-1]:g} s" if t.size else "no ticks"
        raise InputError(log.path, "--start", f"no tick in the time window (the log has {span})")
    return log.ticks[keep]


def mat_variable_name(stem: str) -> str:
    """A MATLAB identifier from a file stem (the name ControlDesk gives a recording)."""
    name = re.sub(r"\W", "_", stem, flags=re.ASCII)
    if not name or not name[0].isalpha():
        name = "rec_" + name
    return name[:63]


def _write_mat(tmp, cols, t_s: np.ndarray, variable: str, description: str) -> None:
    import scipy.io

    y = np.empty((1, len(cols)), dtype=[(k, object) for k in ("Name", "Type", "Unit", "Data")])
    for k, (name, (v, unit)) in enumerate(cols.items()):
        y[0, k] = (name, "Value", unit, np.asarray(v).reshape(1, -1))
    x = np.empty((1, 1), dtype=[(k, object) for k in ("Name", "Type", "Unit", "Data")])
    x[0, 0] = (MAT_TIME_NAME, "Time", "s", t_s.reshape(1, -1))
    rec = {"X": x, "Y": y, "Description": description}
    with open(tmp, "wb") as f:
        scipy.io.savemat(f, {variable: rec}, do_compression=True, long_field_names=True)


def _write_mf4(tmp, cols, t_s: np.ndarray, description: str) -> None:
    try:
        from asammdf import MDF, Signal
    except ImportError:
        raise InputError(
            None,
            "--format",
            "mf4 needs the optional dependency asammdf (pip install 'hilrt[mdf]')",
        ) from None
    mdf = MDF(version="4.10")
    mdf.append(
        [Signal(np.ascontiguousarray(v), t_s, name=n, unit=u) for n, (v, u) in cols.items()],
        comment=description,
        common_timebase=True,
    )
    with open(tmp, "wb") as f:
        mdf.save(f, overwrite=True)
    mdf.close()


def _write_csv(tmp, cols) -> None:
    names = list(cols)
    mat = np.column_stack(
        [v.astype(float) if v.dtype.kind == "f" else v.astype(object) for v, _ in cols.values()]
    )
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(",".join(names) + "\n")
        for row in mat:
            f.write(
                ",".join(repr(float(v)) if isinstance(v, float) else str(v) for v in row) + "\n"
            )


def _write_parquet(tmp, cols) -> None:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise InputError(
            None,
            "--format",
            "parquet needs the optional dependency pyarrow (pip install pyarrow); use --format csv",
        ) from None
    pq.write_table(pa.table({n: v for n, (v, _) in cols.items()}), tmp)


def export(
    log,
    channels: Sequence[str],
    fmt: str,
    path: str | os.PathLike[str],
    *,
    start_s: float | None = None,
    end_s: float | None = None,
) -> int:
    """Write the chosen tick fields of the ticks in the time window as ``fmt`` (one of
    :data:`FORMATS`), atomically; returns the rows (ticks) written."""
    from pathlib import Path

    if fmt not in FORMATS:
        raise InputError(None, "--format", f"unknown format {fmt!r} (one of {', '.join(FORMATS)})")
    ticks = window(log, start_s, end_s)
    first = [c for c in ("tick", "t_ns") if c not in channels]
    cols = _columns(ticks, [*first, *channels], log.path)
    t_s = ticks["tick"].astype(float) * log.period_s
    description = f"hilrt run log {Path(log.path).name}, period {log.period_s:g} s"
    with atomic_path(path) as tmp:
        if fmt == "mat":
            _write_mat(tmp, cols, t_s, mat_variable_name(Path(path).stem), description)
        elif fmt == "mf4":
            _write_mf4(tmp, cols, t_s, description)
        elif fmt == "parquet":
            _write_parquet(tmp, cols)
        else:
            _write_csv(tmp, cols)
    return int(ticks.size)


def export_log(
    log_path: str,
    channels: str | Sequence[str] | None,
    fmt: str,
    output: str | os.PathLike[str],
    *,
    start_s: float | None = None,
    end_s: float | None = None,
    progress: bool | None = None,
) -> int:
    """Load ``log_path`` and export ``channels`` (a comma-separated string or a list of
    tick field names; None: every field) in the window ``start_s..end_s`` (s) to
    ``output``; returns the rows written."""
    from hilrt.rt.formats.logschema import TICK_FIELDS
    from hilrt.tools.analysis.runlog import load_run

    if channels is None:
        names = [f.name for f in TICK_FIELDS if f.name not in ("tick", "t_ns")]
    else:
        names = channels.split(",") if isinstance(channels, str) else list(channels)
        names = [c.strip() for c in names if c.strip()]
    if not names:
        raise InputError(None, "--channels", "give at least one tick field")
    log = load_run(log_path, progress=progress)
    return export(log, names, fmt, output, start_s=start_s, end_s=end_s)
