"""The bring-up's declared defaults (SI units), in one place; imports nothing heavy, so the
command line can show them without loading numpy."""

from __future__ import annotations

G_MPS2 = 9.80665
# step 2, sensors alive
SENSORS_DURATION_S = 2.0
FULL_SCALE_MPS2 = 5.0 * G_MPS2
"""Accelerometer full scale, m/s^2: a +-5 g range (config/bench-realistic.yaml)."""
# step 3, identification
ID_CURRENT_FRACTION = 0.5
"""Peak test current, as a fraction of the amplifier limit."""
ID_DURATION_S = 14.0
"""Test-signal time after the soft start: 13 s recover every leg's stiffness and k_M within
0.4 % on the simulated rig (docs/identification.md)."""
ID_BASE_RMS_MPS2 = 0.2
ID_MIN_COHERENCE = 0.5
"""`hilrt identify`'s default --min-coherence."""
ID_MIN_PRIOR_FIT_PERCENT = 40.0
"""Below this fit of the prior model to the measured FRF the rig is not the platform file's
(a swapped cable, a leg's sign, a wrong payload): stop before fitting a model to it."""
# step 6, arming
ARM_SCALES = (0.25, 0.5, 1.0)
ARM_TEST_S = 16.0
"""Closed-loop test time at each output scale, after ACTIVE, s: seven 4 s H1 segments."""
ARM_TOLERANCE_DB = 2.0
ARM_SHAKER_RMS_MPS2 = 0.2
# step 7, verification
VERIFY_SWEEP_S = 150.0
"""Sweep duration, s: 5-100 Hz, log, 1.7 octaves/min (the paper's 1 octave/min takes 259 s).
The undamped rig's vertical resonance (0.85 Hz of half-power bandwidth at 14.5 Hz) needs at
least 110 s; the sweep analysis refuses a faster sweep."""
VERIFY_AMPLITUDE_MPS2 = 0.5
"""The paper's sweep amplitude, which the current requirements are stated for."""
VERIFY_TOLERANCE_DB = 1.0
