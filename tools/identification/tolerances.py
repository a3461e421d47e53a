"""The robustness sweep's tolerance set after an identification (`hilrt identify`).

A parameter the identification measured is no longer uncertain by its prior tolerance
(k_M +-20 % was "an assumption"); it is uncertain by what the identification demonstrably
achieves. For each identified group the tolerance is

    max(ROUND_TRIP_BOUND, SIGMA_MULTIPLE x the largest 1-sigma of the group)

* ROUND_TRIP_BOUND is the accuracy tests/test_identify.py asserts on the perturbed
  simulated rig, open and closed loop (the test imports these numbers, so the claim and
  the check are one figure; the errors actually measured are several times smaller,
  docs/identification.md). It is the method's accuracy with an exact model structure:
  on a rig the model does not describe (the report's physical fit well below the black
  box's) it is not demonstrated, and :func:`identified_tolerances` keeps the prior.
* SIGMA_MULTIPLE x sigma covers a noisier rig than the simulated one. The statistical
  1-sigma (Gauss-Newton, scaled by the reduced chi^2) leaves out the bias of windowed
  estimation at the lightly damped resonances, so it is far too small: in the round trip
  (13 s, open and closed loop) the actual errors reached SIGMA_ACTUAL_RATIO sigma (k 13,
  k_M 5, sensitivity 4, CoM 14, damping 74: the damping comes out 1.4 % high, a
  systematic smoothing of the resonance peak). Each group's multiple is twice its ratio.

Not identified, so the prior's tolerance stays: the payload mass (weighed; and a payload
may change), the actuation latency, the damping of the configuration not identified, the
sensitivities without base excitation (held at 1; k_M then carries their common error).
Nothing here covers drift after the identification (magnet temperature, spring ageing):
identify again when the rig changes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from hilrt.tools.design.margins import Tolerances

ROUND_TRIP_BOUND = {
    "force_constant_rel": 0.03,
    "leg_stiffness_rel": 0.03,
    "accel_sensitivity_rel": 0.03,
    "damping_rel": 0.05,
    "payload_com_m": 0.001,
}
"""What tests/test_identify.py asserts per leg (relative) and per CoM (m, the distance)."""
SIGMA_ACTUAL_RATIO = {
    "force_constant_rel": 5.0,
    "leg_stiffness_rel": 13.0,
    "accel_sensitivity_rel": 4.5,
    "damping_rel": 75.0,
    "payload_com_m": 14.0,
}
"""Largest |actual error| / 1-sigma in the round trip (benchmarks/bench_identify.py prints it)."""
SIGMA_MULTIPLE = {k: 2.0 * v for k, v in SIGMA_ACTUAL_RATIO.items()}
MAX_FIT_GAP_PERCENT = 5.0
"""Physical fit % this far below the black box's: the model misses something; keep the prior."""


@dataclass(frozen=True)
class Entry:
    """One tolerance key: its new value and the reasoning written beside it."""

    key: str
    value: float | tuple[float, float]
    reason: str


def identified_tolerances(
    prior: Tolerances,
    *,
    rel_sigma: dict[str, float],
    com_sigma_m: float,
    damping_identified: bool,
    sensitivity_identified: bool,
    fit_gap_percent: float,
) -> tuple[Tolerances, list[Entry]]:
    """The tolerance set after identification and one Entry per key it changes (or keeps,
    with why). ``rel_sigma``: largest relative 1-sigma of ``force_constant_rel``,
    ``leg_stiffness_rel``, ``accel_sensitivity_rel``, ``damping_rel``."""
    if fit_gap_percent > MAX_FIT_GAP_PERCENT:
        why = (
            f"prior kept: the physical fit is {fit_gap_percent:.1f} points below the black "
            f"box (> {MAX_FIT_GAP_PERCENT:g}), the identification is not demonstrated"
        )
        return prior, [Entry("force_constant_rel", prior.force_constant_rel, why)]

    def derived(key: str, sigma: float, unit: float = 1.0, fmt: str = "{:.3g} %") -> Entry:
        bound = ROUND_TRIP_BOUND[key]
        value = max(bound, SIGMA_MULTIPLE[key] * sigma)
        text = fmt.format(bound * (100 if unit == 1.0 else 1e3))
        sig = fmt.format(sigma * (100 if unit == 1.0 else 1e3))
        return Entry(
            key,
            float(value),
            f"IDENTIFIED: max(round-trip bound {text}, {SIGMA_MULTIPLE[key]:g} x 1-sigma {sig})",
        )

    entries = [
        derived("force_constant_rel", rel_sigma["force_constant_rel"]),
        derived("leg_stiffness_rel", rel_sigma["leg_stiffness_rel"]),
        derived("payload_com_m", com_sigma_m, unit=1e-3, fmt="{:.3g} mm"),
    ]
    if sensitivity_identified:
        entries.append(derived("accel_sensitivity_rel", rel_sigma["accel_sensitivity_rel"]))
    if damping_identified:
        d = derived("damping_rel", rel_sigma["damping_rel"])
        entries.append(Entry("damping_factor", (1.0 - d.value, 1.0 + d.value), d.reason))
    values = {e.key: e.value for e in entries}
    return dataclasses.replace(prior, **values), entries


def group_sigmas(params, std) -> dict[str, float]:
    """Largest relative 1-sigma per group from the fit's RigParameters and their std."""
    return {
        "force_constant_rel": float(np.max(std.actuator_gain / params.actuator_gain)),
        "leg_stiffness_rel": float(np.max(std.stiffness_n_per_m / params.stiffness_n_per_m)),
        "accel_sensitivity_rel": float(np.max(std.sensitivity / params.sensitivity)),
        "damping_rel": float(std.damping_n_s_per_m / params.damping_n_s_per_m),
    }
