"""Step 2, sensors alive: a short DISARMED run (0 A on every tick, shaker off); every
reading channel's DC offset and noise floor against the sensor specification.

The specification is the run config's ``supervisor.calibration`` (the largest offset and
noise the calibration window accepts before arming, docs/supervisor.md) and the
accelerometers' full scale. A channel is

* dead: a sample marked invalid or not finite (a lost channel, a driver fault);
* stuck: it never changes over the run while other channels move (a frozen ADC, a
  disconnected conditioner holding its last value);
* saturated: a sample at or beyond the full scale;
* out of specification: offset or noise beyond the calibration bounds (arming would be
  refused).

Any of these stops the bring-up naming the channel (leg N for the leg accelerometers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hilrt.rt.formats.channels import READING_CHANNELS
from hilrt.tools.bringup import defaults as df

FULL_SCALE_FRACTION = 0.99
"""A sample beyond this fraction of the full scale counts as saturated."""
FIELDS = (("leg_accel_mps2", 6), ("payload_accel_mps2", 3), ("base_accel_mps2", 3))


@dataclass(frozen=True)
class Spec:
    max_offset_mps2: float
    max_noise_rms_mps2: float
    full_scale_mps2: float = df.FULL_SCALE_MPS2


@dataclass(frozen=True)
class Channel:
    name: str
    label: str
    offset_mps2: float
    noise_rms_mps2: float
    invalid_ticks: int
    moving: bool
    peak_mps2: float
    problems: tuple[str, ...] = ()


def label(name: str) -> str:
    """'leg 3' for leg3_accel, else the channel's name."""
    if name.startswith("leg") and name.endswith("_accel"):
        return f"leg {name[3:-6]}"
    return name


def channel_stats(ticks: np.ndarray) -> list[Channel]:
    """Offset, noise, validity and movement of every reading channel (READING_CHANNELS)."""
    values = np.column_stack([ticks[f].reshape(len(ticks), n) for f, n in FIELDS])
    valid_mask = ticks["valid_mask"].astype(np.uint64)
    out = []
    for j, sig in enumerate(READING_CHANNELS):
        v = values[:, j]
        ok = ((valid_mask >> np.uint64(j)) & np.uint64(1)).astype(bool) & np.isfinite(v)
        good = v[ok]
        out.append(
            Channel(
                sig.name,
                label(sig.name),
                float(np.mean(good)) if good.size else float("nan"),
                float(np.std(good)) if good.size > 1 else float("nan"),
                int(np.count_nonzero(~ok)),
                bool(good.size > 1 and np.ptp(good) > 0),
                float(np.max(np.abs(good))) if good.size else float("nan"),
            )
        )
    return out


def judge(channels: list[Channel], spec: Spec, legs_only_spec: bool = True) -> list[Channel]:
    """The channels with their problems (see the module docstring). The offset and noise
    bounds apply to the leg accelerometers (what the calibration window checks)."""
    any_moving = any(c.moving for c in channels)
    judged = []
    for c in channels:
        p = []
        if c.invalid_ticks:
            p.append(f"dead: {c.invalid_ticks} samples invalid or not finite")
        elif not c.moving and any_moving:
            p.append("stuck: the reading never changes while other channels do")
        if c.peak_mps2 >= FULL_SCALE_FRACTION * spec.full_scale_mps2:
            p.append(
                f"saturated: |reading| reaches {c.peak_mps2:.4g} m/s^2 of the "
                f"{spec.full_scale_mps2:.4g} m/s^2 full scale"
            )
        leg = c.name.startswith("leg")
        if (leg or not legs_only_spec) and not c.invalid_ticks:
            if abs(c.offset_mps2) > spec.max_offset_mps2:
                p.append(
                    f"offset {c.offset_mps2:+.4g} m/s^2 beyond +-{spec.max_offset_mps2:g} m/s^2"
                )
            if c.noise_rms_mps2 > spec.max_noise_rms_mps2:
                p.append(
                    f"noise {c.noise_rms_mps2:.4g} m/s^2 RMS above "
                    f"{spec.max_noise_rms_mps2:g} m/s^2"
                )
        judged.append(Channel(**{**vars(c), "problems": tuple(p)}))
    return judged


def table_lines(channels: list[Channel], spec: Spec) -> list[str]:
    lines = [
        f"Specification: offset within +-{spec.max_offset_mps2:g} m/s^2 and noise below "
        f"{spec.max_noise_rms_mps2:g} m/s^2 RMS (the run config's supervisor.calibration, "
        f"leg accelerometers), full scale {spec.full_scale_mps2:.4g} m/s^2.",
        "",
        "| channel | DC offset (m/s^2) | noise RMS (m/s^2) | invalid samples | verdict |",
        "|---|---:|---:|---:|---|",
    ]
    for c in channels:
        verdict = "; ".join(c.problems) if c.problems else "ok"
        lines.append(
            f"| {c.label} | {c.offset_mps2:+.4g} | {c.noise_rms_mps2:.3g} | "
            f"{c.invalid_ticks} | {verdict} |"
        )
    if not any(c.moving for c in channels):
        lines += [
            "",
            "No channel moves at all: a simulation without sensor noise? A real accelerometer "
            "always shows some noise; 'stuck' cannot be told from it here.",
        ]
    return lines


def sensors_step(ctx, full_scale_mps2: float = df.FULL_SCALE_MPS2) -> None:
    """Step 2 (module docstring)."""
    from hilrt.rt.formats.runconfig import load_run_config
    from hilrt.tools.analysis.runlog import load_run
    from hilrt.tools.bringup import runs
    from hilrt.tools.bringup.state import StopError

    sup = load_run_config(ctx.base.path).supervisor
    spec = Spec(sup.max_offset_mps2, sup.max_noise_rms_mps2, full_scale_mps2)
    cfg = runs.step_config(ctx.base, None)
    runs.set_armed(cfg, False)
    shaker = runs.set_shaker(cfg, None)
    run = runs.run(ctx.out, "sensors", cfg, df.SENSORS_DURATION_S)
    log = load_run(run.log, progress=False)
    channels = judge(channel_stats(log.ticks), spec)
    ctx.lines += [
        f"A {df.SENSORS_DURATION_S:g} s DISARMED run (0 A on every tick"
        + (", shaker off" if shaker else "; keep the shaker off and the platform at rest")
        + f"): {run.describe()}.",
        "",
        *table_lines(channels, spec),
    ]
    legs = [c for c in channels if c.name.startswith("leg")]
    ctx.figures.update(
        offsets_mps2=[c.offset_mps2 for c in legs], noise_rms_mps2=[c.noise_rms_mps2 for c in legs]
    )
    ctx.artifacts["log"] = str(run.log)
    bad = [c for c in channels if c.problems]
    if bad:
        raise StopError(
            "; ".join(f"{c.label}: {', '.join(c.problems)}" for c in bad),
            "check that channel's sensor, cable and conditioner (and its DAQ input), then "
            "resume with --from sensors",
        )
