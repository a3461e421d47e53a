"""A simulated rig that differs from config/platform.yaml the way a real one does, as a run
config for `hilrt bringup`: per-leg stiffness and k_M, the payload's CoM, one accelerometer's
sensitivity (in the plant file), accelerometer offsets and sensor noise (the sim driver's
realism and sensor_noise, docs/sim-driver.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hilrt.rt.formats.ssfile import save_plant
from hilrt.rt.paths import CONTROLLERS_DIR, PLATFORM_FILE
from hilrt.tools.design.platform import load_platform
from hilrt.tools.identification.rigmodel import RigParameters, rig_plant

STIFFNESS_FACTORS = np.array([1.06, 0.95, 1.04, 0.96, 1.02, 0.97])
K_M_FACTORS = np.array([1.12, 1.15, 1.10, 1.14, 1.11, 1.13])
COM_SHIFT_M = np.array([0.003, -0.002, 0.0])
SENSITIVITY = np.array([1.0, 1.0, 1.0, 1.0, 0.95, 1.0])
"""Leg 5's accelerometer reads 5 % low."""
BIAS_MPS2 = [0.03, -0.02, 0.05, -0.04, 0.01, 0.02, 0.0, 0.0, 0.0]
"""Accelerometer offsets, legs 1-6 and payload x, y, z (m/s^2; up to 5 mg)."""
NOISE = {"legs_rms_mps2": 0.002, "payload_rms_mps2": 0.002, "base_rms_mps2": 0.002}


def truth(k_m_factors=K_M_FACTORS):
    """(prior platform, the rig's true RigParameters)."""
    platform = load_platform(PLATFORM_FILE)
    return platform, RigParameters(
        platform.leg_stiffness_n_per_m * STIFFNESS_FACTORS,
        platform.damping_n_s_per_m["undamped"],
        np.array(platform.payload_com_m) + COM_SHIFT_M,
        np.array(k_m_factors, dtype=float),
        SENSITIVITY.copy(),
    )


def write_rig(
    folder: Path, *, driver: dict[str, Any] | None = None, k_m_factors=K_M_FACTORS, **top
) -> Path:
    """The rig's plant and run config in ``folder``; the run config's path. ``driver``
    keys replace the sim driver's (faults, sensor_noise, ...), ``top`` the config's;
    ``k_m_factors`` each leg's applied force over the platform file's k_M."""
    platform, rig = truth(k_m_factors)
    save_plant(
        rig_plant(platform, rig, "bringup_rig", {"test": "hilrt bringup"}), folder / "rig.yaml"
    )
    cfg = {
        "format": "hilrt.run/1",
        "controller": str(CONTROLLERS_DIR / "hinf_5khz.yaml"),
        "supervisor": {"start": "disarmed", "calibrate_s": 0.5, "ramp_s": 1.0},
        "loop": {"rate_hz": 5000, "duration_s": None, "free_run": True},
        "realtime": {"priority": None, "lock_memory": False, "cpu_dma_latency_us": None},
        "driver": {
            "name": "sim",
            "plant": "rig.yaml",
            "seed": 5,
            "realism": {"accel_bias_mps2": BIAS_MPS2},
            "sensor_noise": NOISE,
            **(driver or {}),
        },
        "live": {"enabled": False},
        **top,
    }
    path = folder / "rig-run.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path
