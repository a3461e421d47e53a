# hilrt platform description: the VCM Stewart platform of Chi et al. 2015, Table 1, in SI units.
# format: hilrt.platform/2 (see docs/file-formats.md). Values marked ASSUMPTION are not in the paper;
# each says how it was chosen. `hilrt synth` builds the plant and controller files from this file.
format: hilrt.platform/2
name: chi2015-vcm-stewart

geometry:
  top_joint_radius_m: 0.165        # Table 1 "Top Platform Radius" (taken as the top joints' circle)
  height_m: 0.079                  # Table 1: base-joint plane to top-joint plane
  leg_length_m: 0.162              # Table 1: joint-to-joint length at rest
  # ASSUMPTION: the base joints' circle radius, fitted by `hilrt calibrate` (bounds 0.15-0.35 m)
  # to Tables 2-4. With Table 1's height and leg length each leg spans 0.1414 m horizontally, so
  # the base radius must lie within 0.1414 m of the top radius (legs leaning in towards the top).
  base_joint_radius_m: 0.2665
  # ASSUMPTION: top joints in pairs at 60, 180, 300 deg, each joint this angle from its pair's
  # centre (fitted by `hilrt calibrate`, bounds 1-45 deg); base joints in pairs at 0, 120, 240 deg.
  # The base pairs' half-angle is solved from the radii, height and leg length (so every leg has
  # exactly the Table 1 length): 19.9 deg with the values here.
  top_joint_half_angle_deg: 12.9

top_platform:
  mass_kg: 3.29                                   # Table 1
  inertia_kgm2: [[4.1e-2, 0, 0], [0, 4.4e-2, 0], [0, 0, 8.0e-2]]   # Table 1, about its centre of mass
  # ASSUMPTION: the top plate's centre of mass lies at the centre of the top-joint circle.
  com_offset_m: [0.0, 0.0, 0.0]

payload:
  mass_kg: 4.85                                   # Table 1
  # ASSUMPTION: a steel cylinder (the paper's "cylindrical mass") of radius 0.06 m and height
  # 0.055 m (7850 kg/m^3 gives 4.85 kg): Ixx = Iyy = m(3r^2+h^2)/12, Izz = m r^2/2.
  inertia_kgm2: [[0.005588, 0, 0], [0, 0.005588, 0], [0, 0, 0.00873]]
  # ASSUMPTION: centre of mass relative to the centre of the top-joint circle. The height is the
  # half cylinder plus a 5 mm plate; the horizontal offset (machining and mounting asymmetry, the
  # paper's explanation for its unbalanced leg forces) is fitted by `hilrt calibrate` so that
  # the x and y magnifications under vertical excitation match Tables 2-4 (see docs/model.md).
  com_offset_m: [0.0099, 0.0110, 0.0299]

legs:
  count: 6
  stiffness_n_per_m: 4.8e+4        # Table 1: diaphragm spring, per leg, along the leg
  stroke_limit_m: 0.005            # Table 1: leg extension range +-5 mm
  upper_mass_kg: 0.0793            # Table 1 (moving coil and bobbin)
  upper_inertia_kgm2: [1.895e-5, 1.03e-3, 1.03e-3]   # Table 1, leg frame (axial, transverse, transverse)
  lower_mass_kg: 1.16              # Table 1 (magnet and iron yoke)
  lower_inertia_kgm2: [9.63e-4, 1.54e-2, 1.54e-2]    # Table 1, leg frame
  # ASSUMPTION: the legs' own inertia is left out of the dynamics (include_leg_inertia: false).
  # Swinging with the platform, Table 1's leg parts would add about 3.5 kg of effective vertical
  # mass and put the vertical mode at 12.3 Hz, against the 14.5 Hz natural frequency that Table 1
  # states and Tables 2-4 measure; 6 k sin^2(theta) over the top platform plus payload gives 14.6 Hz.
  # Set true to study the legs' effect (parts' centres of mass at the distances below).
  include_leg_inertia: false
  lower_com_from_base_joint_m: 0.04   # ASSUMPTION, used only when include_leg_inertia is true
  upper_com_from_top_joint_m: 0.03    # ASSUMPTION, used only when include_leg_inertia is true
  # ASSUMPTION: viscous damping per leg. "Without damping" is the diaphragm's structural damping,
  # "passive damping" the added passive damper; both fitted by `hilrt calibrate` to the
  # z magnifications of Table 4 (26.752 dB and 17.739 dB at 0.5 m/s^2 vertical excitation).
  damping_n_s_per_m:
    undamped: 22.3
    passive: 56.7

actuator:
  # ASSUMPTION: VCM force constant k_M (F = k_M i, eq. 33). The paper does not give it (only the
  # 0.42 A peak current of Figure 12, with its own controller). 4.95 N/A is a nominal value, NOT
  # fitted to make a check pass (it was once chosen from the paper controller's sweep peak; it
  # is kept, unfitted, as the centre of the band): the design treats k_M as uncertain, +-20 %
  # per leg (tolerances.force_constant_rel below), and must stay stable and isolating over the
  # whole band. The identification issue will measure it on the rig.
  force_constant_n_per_a: 4.95
  current_limit_a: 0.42            # the amplifier saturation of Figure 10 / Figure 12

gravity_mps2: 9.80665              # not used by the linear model (small-motion, preloaded springs)

# H-infinity design (paper §3.2): weights as polynomials in s, coefficients highest power first,
# each applied to all six channels (times the 6x6 identity).
synthesis:
  # The shipped design's weights: the paper's Wu, Wn, Wd; W1 is ours (docs/model.md, "The
  # shipped weights"):  W1 = 0.14 (s + 1000)/(s + 10)  (times I6)
  # i.e. 1/s-like ("velocity") from 1.6 Hz to 160 Hz: 1.56 at the 14.3 Hz vertical mode, 14
  # at DC, 0.14 at high frequency. Why: the paper's W1 (flat 1.1 from 0.16 to 16 Hz, falling
  # to 0.11 above) weighs the payload's ACCELERATION response to the wrench w; the cheapest
  # way for hinfsyn to lower it above the resonance is added apparent mass, which moves the
  # mode down, costs leg current and leaves the loop turning through 180 deg just below the
  # resonance (the gain margin was set at 7.7 Hz). Weighing the VELOCITY response instead
  # asks for damping (the classic sky-hook): against the paper's W1 at 5 kHz, +2.4 dB of z
  # reduction and +3.3 dB of gain margin for 4 % more leg current. Measured alternatives,
  # all with the paper's Wu (5 kHz, margin set to +6.15 dB by the backoff; z reduction /
  # MC p5 / peak current):
  # paper W1 14.7/11.5/0.35 A; paper W1 x a resonant factor at 90 rad/s 17.0/<14.0/0.74 A;
  # 0.11 x resonant factor only 14.4/<11.6/0.37 A; 0.07 (s+1000)/(s+10) 17.3/13.8/0.41 A;
  # this one with backoff 1.55 (+9.5 dB) 17.1/13.6/0.36 A. The factor 0.14 (not 0.07) is set
  # by the 1 kHz CAN loop: with the paper's Wu, 0.07 gives it p5 11.4 dB, 0.14 13.5 dB.
  weights:
    W1: {num: [0.14, 140.0], den: [1.0, 10.0]}                    # 0.14 (s+1000)/(s+10)
    # Wu = the paper's 0.8 (s^2+100s+10)/(s^2+500s+50)
    #      x (s^2 + 75 s + 75^2)/(s^2 + 22.5 s + 75^2)   x3.3 at 75 rad/s (11.9 Hz)
    #      x (s + 19)/(s + 3)                            x6.3 below 0.5 Hz, x1.17 at 5 Hz
    # (multiplied out below). Why (docs/model.md, "Leg current"): the leg current peaks at
    # 11.5-12.5 Hz, where the paper's Wu let the controller pull the closed-loop mode down
    # from 14.3 Hz (the force that holds the payload at a resonance goes as 1/f^2 of it);
    # the x3.3 factor there keeps the mode up. The (s+19)/(s+3) factor weighs the controller's
    # gain below the band, which a sensor offset step meets (its response peaks at 0.1-0.2 s).
    Wu:
      num: [0.8, 155.2, 13168.0, 650252.0, 8606400.0, 855000.0]
      den: [1.0, 525.5, 18492.5, 2864400.0, 8722125.0, 843750.0]
    Wn: {num: [1.0, 300.0], den: [1.0, 3000.0]}                   # (s+300)/(s+3000)
    Wd: 1.0                                                       # I (6x6)
  # The paper's design exactly (`hilrt synth --weights paper`): these weights, no sensor
  # high-pass, no gain backoff. Refused by the requirements below (docs/model.md says why).
  paper_weights:
    W1: {num: [0.11, 110.011, 11.0], den: [1.0, 101.0, 100.0]}
    Wu: {num: [0.8, 80.0, 8.0], den: [1.0, 500.0, 50.0]}
    Wn: {num: [1.0, 300.0], den: [1.0, 3000.0]}
    Wd: 1.0
  # First-order high-pass s/(s + 2 pi 1 Hz) on each measured acceleration, folded into the
  # controller (hilrt.platform/2): zero DC gain, so a static accelerometer offset costs no
  # current; 4 deg of phase at the 14.5 Hz resonance. Below the 5 Hz band edge.
  sensor_high_pass_hz: 1.0
  # Nominal extra actuation latency of the loop by rate (periods, hilrt.platform/2): the DAQ/sim
  # loop writes right after the sample (0); on CAN at 1 kHz the commands land 0.6-1.0 ms after
  # SYNC (the driver waits for sensor frames until deadline_fraction 0.6, then computes and
  # sends 6 command frames; the rig applies them on receipt, or at the next SYNC = 1.0): the
  # design uses the middle of that window, and the latency requirement covers all of it.
  actuation_latency_ticks: {5000: 0.0, 1000: 0.8}
  # Declared window of that latency by rate (periods, [low, high]): every margin requirement
  # holds at every latency in it (`hilrt check` prints the worst point and where it is).
  # 1 kHz CAN: 0.6-1.0 ms after SYNC (above: legs 1-3 land at 0.72 ms, legs 4-6 at 0.855 ms
  # at worst-case bit stuffing, an amplifier that latches at the next SYNC at 1.0).
  # 5 and 10 kHz DAQ: `ao_timing: on_demand` (docs/nidaq-driver.md) writes the currents right
  # after the controller ran, so they land after the sample by the compute time plus the
  # analog output's update; no DAQ datasheet figure is in docs/, so the window is declared as
  # 0-50 us, the realistic bench's PCIe AO update (config/bench-realistic.yaml, 0.25 periods
  # at 5 kHz): 0-0.25 periods at 5 kHz, 0-0.5 at 10 kHz. `ao_timing: sample_clock` (exactly
  # one period) is outside these windows: a controller for it needs its own design.
  actuation_latency_window_ticks: {5000: [0.0, 0.25], 1000: [0.6, 1.0], 10000: [0.0, 0.5]}
  # Gain backoff by rate (hilrt.platform/2): the final controller's output is divided by this.
  # With the paper's Wu the gamma-optimal K leaves +5.7 dB (5 kHz), +2.5 dB (1 kHz with the
  # CAN latency), +6.4 dB (10 kHz) of uniform gain margin, set below the resonance (5-7 Hz).
  # The backoff buys margin at a known price in z reduction.
  # 1 kHz: 2.2, not 1.55. Over the CAN window a 1.55 design's gain margin falls from 7.3 dB
  # (0.6) to 3.17 dB just below 1.0 period (commands landing just before the next SYNC; the
  # sample then sees them through the accelerometers' direct response); 2.2 (+3.0 dB of
  # gain) is the round value that gives >= 6 dB there. Backoff does not lower the leg
  # current: at the closed-loop resonance the controller's force holds the payload against
  # the springs' transmitted force, whatever its gain (1 kHz with the Wu above: p95 0.439 A
  # at 2.2, 0.443 A at 2.6); the weights set it (docs/model.md). The 1 kHz loop misses the
  # 0.42 A p95 with these weights; a 1 kHz Wu x1.3 (synthesis.weights_by_rate) draws more
  # (p95 0.456 A, z 10.5 dB): the less damped resonance comes back in the tolerance set.
  gain_backoff: {5000: 1.55, 1000: 2.2, 10000: 1.55}
  band_hz: [5.0, 100.0]          # the isolation band (checks and reported peaks)
  rate_hz: 5000.0                # loop rate of the shipped controller
  discretization: tustin         # tustin (prewarped at prewarp_hz) or zoh
  prewarp_hz: 14.5               # the vertical resonance
  order: auto                    # reduced order: auto = smallest that passes the checks

# Design requirements (hilrt.platform/2): `hilrt synth` refuses a design that misses one (exit
# 1, nothing written, unless --accept-failures), `hilrt check` reports them for any controller.
# All on the exact sampled loop against the undamped plant; the margins (gain up/down, disk,
# extra latency beyond the window) over the whole latency window, the rest at the nominal.
requirements:
  gain_margin_up_db: 6.0          # uniform gain on all six legs (k_M, amplifier, sensor scale)
  gain_down_to: 0.0               # ... and stable all the way down to zero gain
  latency_ticks: 1.5              # extra actuation latency, periods (fractional, exact)
  offset_mps2: 0.0980665          # 10 mg static offset on any one accelerometer ...
  offset_current_fraction: 0.1    # ... costs at most 10 % of the current limit (0.042 A)
  # ... and as a step while ACTIVE: the peak leg current of the sampled loop's response
  # (linear, every tick for 3 s, worst channel, leg and latency of the window) at most this
  # fraction of the limit: 0.8 x 0.42 = 0.336 A, so that a leg whose k_M is at the low end
  # of tolerances.force_constant_rel (x0.8: 1/0.8 = 1.25 x the nominal current) still stays
  # within the clip.
  offset_step_current_fraction: 0.8
  # z resonance reduction vs undamped: DESIGN TARGETS in the model, not agreement with the
  # paper. The model predicts the paper-era design at 17.3 dB where the paper measured
  # 12.8 dB: it overestimates by about 4.5 dB (docs/model.md). The targets ask that a design
  # still beats the paper's passive damper on the rig (Table 4: 26.75 - 17.74 = 9.0 dB):
  # nominal 9.0 + 4.5 = 13.5 dB in the model; p5 9.0 dB, with the overestimate not taken
  # off again (the tolerance set already holds its candidate causes: damping, k_M, latency).
  z_reduction_design_target_db: 13.5
  z_reduction_p5_design_target_db: 9.0
  stable_fraction: 1.0            # every member of the tolerance set stable
  disk_margin: 0.0                # reported (alpha); no requirement beyond the above
  # Peak leg current in the paper's 0.5 m/s^2 vertical sweep (the commanded force over the
  # runtime's nominal k_M, whatever each leg's true k_M): nominal at most this fraction of
  # current_limit_a (0.9: 0.378 A, headroom for what the tolerance set leaves out: sensor
  # offset transients at arming, noise, the shaker's harmonics) ...
  peak_current_nominal_fraction: 0.9
  peak_current_p95_fraction: 1.0  # ... and its p95 over the tolerance set within the limit

# Tolerance set of the robustness sweep (hilrt.platform/2): 128 corners (each group at its
# bounds) plus seeded Monte Carlo draws (uniform, every leg independent). Reasoning:
tolerances:
  force_constant_rel: 0.2         # k_M is an assumption (above); VCM datasheets quote +-10 %,
                                  # amplifier transconductance another few %: +-20 % per leg
  leg_stiffness_rel: 0.15         # diaphragm springs, per leg (a rig measured 15 % softer)
  damping_factor: [0.67, 1.5]     # the leg damping is one number fitted to one measured peak
                                  # (Table 4's undamped z, 26.75 dB at 0.5 m/s^2); the fit pins it
                                  # only as well as that peak and the damping law are known. Not
                                  # ruled out: (1) the reading: two accelerometers of +-5 %
                                  # calibration put +-0.9 dB on the measured ratio, and a swept
                                  # sine reads a light peak low, never high; (2) the law
                                  # (ASSUMPTION): the diaphragm's damping is structural, fitted
                                  # as viscous at 14.5 Hz and that test's ~11 m/s^2 response;
                                  # under control the legs move 10-30x less, where friction-like
                                  # damping grows, unmeasured: allowed +-2.6 dB more. The peak
                                  # goes as 1/damping: x0.67..x1.5 is +-3.5 dB on the measured
                                  # peak (log-uniform draws). Each sample's z reduction is
                                  # against its own undamped plant, so the band lowers its p5.
  payload_mass_rel: 0.1           # payloads change; +-10 % (inertia scales with it)
  payload_com_m: 0.01             # +-10 mm per axis around the fitted CoM offset
  accel_sensitivity_rel: 0.05     # piezo accelerometer calibration +-5 % per channel
  latency_spread_ticks: 0.2       # actuation latency nominal +-0.2 periods (total >= 0): the CAN
                                  # landing window 0.6-1.0 ms at 1 kHz; 0-40 us DAQ at 5 kHz
  samples: 200                    # Monte Carlo draws
  seed: 11
