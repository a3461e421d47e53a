# hilrt run configuration (format hilrt.run/1, see docs/run-config.md): the bench demo with a
# realistic rig. Same loop, controller and sweep as bench.yaml; the simulated plant
# gets what a real rig adds (drivers/sim/realism.py, docs/sim-driver.md), drawn once from the
# seed, so a controller that only works on the ideal model shows it here. Values and reasoning:
#   accel_bias_mps2 0.05 (1 sigma, ~5 mg): IEPE accelerometers have no DC output, but the signal
#     conditioner and ADC add offsets of a few mV; at 100 mV/g that is a few mg. One channel in
#     twenty is then beyond 10 mg, the offset the design requirement is stated for.
#   accel_drift_mps2_per_s 1.0e-4 (1 sigma, ~0.6 mg/min): conditioner thermal drift while the
#     electronics warm up.
#   accel_sensitivity_rel 0.03: calibration certificates give +-2..5 % per channel.
#   force_constant_rel 0.1: VCMs of one batch differ by +-10 % in k_M (the design's tolerance
#     set allows +-20 %).
#   actuation_latency_ticks 0.25 (50 us at 5 kHz): a PCIe DAQ's analog output update lands some
#     tens of us after the sample is read, once the controller has run.
#   anti_alias 2-pole Butterworth at 1 kHz: the signal conditioner's low-pass ahead of the ADC
#     (the 5 kHz loop's Nyquist frequency is 2.5 kHz); 1.2 deg of phase at 14.5 Hz, 8 deg at
#     100 Hz, a group delay of ~0.23 ms (1.1 periods) at low frequency.
#   sensor_noise legs/payload 0.005 m/s^2 RMS (~0.5 mg): ~10 ug/sqrt(Hz) over the 2.5 kHz
#     Nyquist band; quantization 0.0015 m/s^2: a 16-bit ADC over +-5 g.
format: hilrt.run/1
controller: controllers/hinf_5khz.yaml
supervisor:                  # arm as a lab does (docs/supervisor.md, "The arming sequence")
  start: armed               # arm at tick 0: the controller drives the legs (disarmed: 0 A)
  calibrate_s: 0.5           # leg accelerometer offsets measured at 0 A, the platform at rest
  ramp_s: 1.0                # soft start; ACTIVE from 1.5 s
loop:
  rate_hz: 5000              # must equal the controller's 1/sample_time_s
  duration_s: 60             # null: run until Ctrl-C / SIGTERM
  free_run: false            # true: as fast as possible (simulation only), same code path
  overrun:
    policy: skip             # skip missed cycles (counted), or stop after stop_after in a row
    stop_after: 10
    grace_s: 0.5             # start-up period: overruns counted, not acted on
  sensor_stop_after: 500     # consecutive ticks of invalid/NaN leg data or faults -> safe stop
realtime:
  priority: 80               # SCHED_FIFO priority (null: normal scheduling)
  cpus: null                 # null: at SCHED_FIFO the loop picks its CPU (an isolated one,
                             # else the last) and keeps the logger and live view off it;
                             # e.g. [1] to choose it (isolcpus=1), [] never to pin
  lock_memory: true          # mlockall when permitted
  cpu_dma_latency_us: 0      # hold /dev/cpu_dma_latency (no deep C-states), as cyclictest does
driver:
  name: sim
  plant: plants/stewart_undamped.yaml
  seed: 1
  realism:
    accel_bias_mps2: 0.05
    accel_drift_mps2_per_s: 1.0e-4
    accel_sensitivity_rel: 0.03
    force_constant_rel: 0.1
    actuation_latency_ticks: 0.25
    anti_alias: {cutoff_hz: 1000.0, order: 2}
  sensor_noise: {legs_rms_mps2: 0.005, payload_rms_mps2: 0.005, base_rms_mps2: 0.005,
                 quantization_step_mps2: 0.0015}
  excitation:
    type: sweep
    f0_hz: 5.0
    f1_hz: 100.0
    amplitude_mps2: 0.5
    law: log
    duration_s: 58.0         # ends with the run (loop.duration_s)
    axis: z
    start_s: 2.0             # the shaker starts 0.5 s after ACTIVE, as in a lab
log:
  enabled: true
  # path: omitted: ./logs/hilrt-<UTC start>.mcap in the current directory ($LOGS_DIRECTORY
  # under systemd); a folder/ for time-named files, or a .mcap file, relative to this file
  rotate_s: null              # new file every N s (folder only)
  rotate_mb: null             # new file every M MB (folder only)
  min_free_mb: 200            # disk guard threshold
  disk_policy: stop_loop      # stop_loop (0 A, safe stop) or stop_logging
