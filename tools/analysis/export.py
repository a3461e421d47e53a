"""``hilrt export``: tick fields of a run log as CSV or Parquet.

Multi-valued fields become one column each: ``NAME_x|y|z`` for three values, else
``NAME_1..n``; ``tick`` and ``t_ns`` always come first. The file is written atomically.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from hilrt.rt.errors import InputError
from hilrt.rt.formats.channels import AXES
from hilrt.rt.formats.yamlio import atomic_path


def _columns(ticks: np.ndarray, channels: Sequence[str], source: str) -> dict[str, np.ndarray]:
    from hilrt.rt.formats.logschema import TICK_FIELDS

    counts = {f.name: f.count for f in TICK_FIELDS}
    out: dict[str, np.ndarray] = {"tick": ticks["tick"], "t_ns": ticks["t_ns"]}
    for ch in channels:
        if ch not in counts:
            raise InputError(
                source, "--channels", f"unknown channel {ch!r} (one of {', '.join(counts)})"
            )
        v = ticks[ch]
        n = counts[ch]
        if n == 1:
            out[ch] = v
        else:
            labels = AXES if n == 3 else [str(i + 1) for i in range(n)]
            for i, lab in enumerate(labels):
                out[f"{ch}_{lab}"] = v[:, i]
    return out


def export(log, channels: Sequence[str], fmt: str, path: str | os.PathLike[str]) -> int:
    """Write the chosen tick fields as CSV or Parquet (atomically); returns rows written."""
    cols = _columns(log.ticks, channels, log.path)
    with atomic_path(path) as tmp:
        if fmt == "parquet":
            try:
                import pyarrow as pa
                import pyarrow.parquet as pq
            except ImportError:
                raise InputError(
                    None,
                    "--format",
                    "parquet needs the optional dependency pyarrow "
                    "(pip install pyarrow); use --format csv",
                ) from None
            pq.write_table(pa.table(cols), tmp)
        else:
            names = list(cols)
            mat = np.column_stack(
                [
                    cols[n].astype(float) if cols[n].dtype.kind == "f" else cols[n].astype(object)
                    for n in names
                ]
            )
            with open(tmp, "w", encoding="utf-8") as f:
                f.write(",".join(names) + "\n")
                for row in mat:
                    f.write(
                        ",".join(repr(float(v)) if isinstance(v, float) else str(v) for v in row)
                        + "\n"
                    )
    return int(log.ticks.size)


def export_log(
    log_path: str,
    channels: str | Sequence[str],
    fmt: str,
    output: str | os.PathLike[str],
    *,
    progress: bool | None = None,
) -> int:
    """Load ``log_path`` and export ``channels`` (a comma-separated string or a list of
    tick field names) to ``output``; returns the rows written."""
    from hilrt.tools.analysis.runlog import load_run

    names = channels.split(",") if isinstance(channels, str) else list(channels)
    names = [c.strip() for c in names if c.strip()]
    if not names:
        raise InputError(None, "--channels", "give at least one tick field")
    return export(load_run(log_path, progress=progress), names, fmt, output)
