# hilrt run configuration (format hilrt.run/1, see docs/run-config.md): the rig over CAN, with the
# CAN rig simulator playing a realistic rig (issue 11). As can.yaml, plus driver.rig.realism
# (drivers/sim/realism.py), read by the rig simulator only:
#   actuation_latency_ticks 0.8: the rig applies the current commands on receipt; they leave the
#     driver after its 0.6 ms sensor deadline plus the controller's compute time and take the
#     bus time of the command frames, so they land 0.6-1.0 ms after SYNC. 0.8 is the middle
#     (1.0 models an amplifier that applies commands at the next SYNC).
#   sensor errors and k_M spread: as config/bench-realistic.yaml (reasoning there).
format: hilrt.run/1
controller: controllers/hinf_1khz.yaml
supervisor:                    # docs/supervisor.md
  start: disarmed              # 0 A until armed (SIGUSR1, hilrt ctl arm); also as a service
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
      actuation_latency_ticks: 0.8
log:                           # no path: ./logs/ in the current directory
  min_free_mb: 200
  disk_policy: stop_loop
