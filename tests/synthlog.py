"""Write small hilrt MCAP logs with known signals for the analysis tests.

The layout is the logger's (docs/log-format.md): ``/hilrt/tick`` ros2msg/cdr
``hilrt_msgs/msg/Tick`` records, the run config and controller YAML as
attachments and a ``hilrt.run`` metadata record, written with the real ``mcap``
Writer and :mod:`hilrt.rt.formats.logschema`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml
from mcap.writer import CompressionType, Writer

from hilrt.rt.formats import logschema as ls

PERIOD_NS = 200_000  # 5 kHz


def empty_ticks(n: int, period_ns: int = PERIOD_NS) -> np.ndarray:
    """n zeroed records, ticks 0..n-1, every channel valid, excitation NaN."""
    t = np.zeros(n, dtype=ls.TICK_DTYPE)
    t["tick"] = np.arange(n)
    t["t_ns"] = 10**9 + np.arange(n) * period_ns
    t["valid_mask"] = (1 << 12) - 1
    t["excitation_mps2"] = np.nan
    return t


def write_log(
    path: str | Path,
    ticks: np.ndarray,
    run_config: dict[str, Any] | None,
    *,
    period_ns: int = PERIOD_NS,
    controller: dict[str, Any] | None = None,
    version: int = ls.SCHEMA_VERSION,
) -> Path:
    path = Path(path)
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="hilrt-tests")
        sid = w.register_schema(ls.SCHEMA_NAME, "ros2msg", ls.ros2msg_text().encode())
        ch = w.register_channel(
            ls.TICK_TOPIC,
            "cdr",
            sid,
            {"hilrt_schema_version": str(version), "period_ns": str(period_ns)},
        )
        # an older version's record is a prefix of the current one (fields appended)
        size = ls.record_size(version)
        raw = ticks.view(np.uint8).reshape(len(ticks), ls.RECORD_SIZE)[:, :size].tobytes()
        for i, tns in enumerate(ticks["t_ns"].tolist()):
            w.add_message(ch, tns, ls.CDR_HEADER + raw[i * size : (i + 1) * size], tns, i)
        if run_config is not None:
            w.add_attachment(
                0, 0, "run_config.yaml", "application/yaml", yaml.safe_dump(run_config).encode()
            )
        if controller is not None:
            w.add_attachment(
                0, 0, "controller.yaml", "application/yaml", yaml.safe_dump(controller).encode()
            )
        w.add_metadata(ls.RUN_METADATA_NAME, {"period_ns": str(period_ns)})
        w.finish()
    return path
