# hilrt run configuration (format hilrt.run/1, see docs/run-config.md): the rig over CAN, with the
# CAN rig simulator playing a realistic rig. As can.yaml, plus driver.rig.realism
# (drivers/sim/realism.py), read by the rig simulator only:
#   command_timing (drivers/can/rigsim.py): the rig applies each current command frame on
#     receipt. The time is modelled from the bus: SYNC, the three sensor frames and (worst
#     case) the status frame, 50 us of controller compute in the driver, then the command
#     frames in order, at worst-case stuffed bits and 1 Mbit/s: legs 1-3 land 0.72 ms and legs
#     4-6 0.855 ms after SYNC (the design assumes 0.8 +- 0.2 periods). `apply: next_sync`
#     models an amplifier that latches commands at the next SYNC (1.0 period).
#   anti_alias 2-pole Butterworth at 300 Hz: the accelerometer interface samples at the 1 kHz
#     SYNC and must filter below its 500 Hz Nyquist frequency; 300 Hz keeps the phase lag at
#     14.5 Hz to 4 deg (group delay ~0.75 ms, which the latency margin must also cover).
#   sensor errors and k_M spread: as config/bench-realistic.yaml (reasoning there).
format: hilrt.run/1
controller: controllers/hinf_1khz.yaml
supervisor:                    # docs/supervisor.md
  start: disarmed              # 0 A until armed (SIGUSR1, hilrt ctl arm); also as a service
  calibrate_s: 0.5             # on arm: 0.5 s at 0 A, leg accelerometer offsets measured and
                               # subtracted (shaker off: the platform must be at rest)
  ramp_s: 1.0                  # soft start
  stop_ramp_s: 0.5             # category-1 stop on disarm
  on_fault: latch              # a fault (interlock open, sensors lost, ...) holds 0 A until reset
  limits:
    saturation_s: 0.5          # clipped that long in a row: controller diverging -> FAULT
loop:
  rate_hz: 1000
  duration_s: null             # until Ctrl-C / SIGTERM
  overrun: {policy: stop, stop_after: 5, grace_s: 1.0}
  sensor_stop_after: 50        # 50 ms of missing/invalid leg frames -> safe stop
realtime:
  priority: 80
  cpus: null
  lock_memory: true
driver:
  name: can
  bus: {interface: socketcan, channel: can0, bitrate: 1000000}   # python-can's own keys
  dbc: can/stewart.dbc
  deadline_fraction: 0.6       # wait for sensor frames until 0.6 ms into the cycle
  interlock_timeout_s: 0.03    # HILRT_STATUS older than 30 ms (3 of its 10 ms cycles): open
  rig:                         # the rig simulator's side (ignored by the driver)
    plant: plants/stewart_undamped.yaml
    force_constant_n_per_a: 4.95
    excitation: {type: sweep, f0_hz: 5.0, f1_hz: 100.0, amplitude_mps2: 0.5, law: log}
    seed: 1
    realism:
      accel_bias_mps2: 0.05
      accel_drift_mps2_per_s: 1.0e-4
      accel_sensitivity_rel: 0.03
      force_constant_rel: 0.1
      anti_alias: {cutoff_hz: 300.0, order: 2}
    command_timing: {apply: on_receipt, compute_s: 5.0e-5}
log:                           # no path: ./logs/ in the current directory
  min_free_mb: 200
  disk_policy: stop_loop
