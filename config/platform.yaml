# hilrt platform description: the VCM Stewart platform of Chi et al. 2015, Table 1, in SI units.
# format: hilrt.platform/1 (see docs/file-formats.md). Values marked ASSUMPTION are not in the paper;
# each says how it was chosen. `hilrt synth` builds the plant and controller files from this file.
format: hilrt.platform/1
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
  # ASSUMPTION: VCM force constant k_M (F = k_M i, eq. 33). The paper gives only the 0.42 A peak
  # current of Figure 12 at the 15 Hz fixed-frequency test (0.5 m/s^2); k_M is chosen so that the
  # H-infinity controller's peak leg force over the 5-100 Hz sweep at 0.5 m/s^2 needs 0.40 A,
  # leaving 5 % below the amplifier's 0.42 A limit (see `hilrt synth`, which reports the figure).
  force_constant_n_per_a: 4.95
  current_limit_a: 0.42            # the amplifier saturation of Figure 10 / Figure 12

gravity_mps2: 9.80665              # not used by the linear model (small-motion, preloaded springs)

# H-infinity design (paper §3.2): weights as polynomials in s, coefficients highest power first,
# each applied to all six channels (times the 6x6 identity).
synthesis:
  weights:
    W1: {num: [0.11, 110.011, 11.0], den: [1.0, 101.0, 100.0]}    # 0.11 (s+0.1)(s+1000)/((s+1)(s+100))
    Wu: {num: [0.8, 80.0, 8.0], den: [1.0, 500.0, 50.0]}          # 0.8 (s^2+100s+10)/(s^2+500s+50)
    Wn: {num: [1.0, 300.0], den: [1.0, 3000.0]}                   # (s+300)/(s+3000)
    Wd: 1.0                                                       # I (6x6)
  band_hz: [5.0, 100.0]          # the isolation band (checks and reported peaks)
  rate_hz: 5000.0                # loop rate of the shipped controller
  discretization: tustin         # tustin (prewarped at prewarp_hz) or zoh
  prewarp_hz: 14.5               # the vertical resonance
  order: auto                    # reduced order: auto = smallest that passes the checks
