# hilrt run configuration (format hilrt.run/1, see docs/run-config.md): the bench demo at
# 10 kHz. As bench.yaml (simulated plant, the paper's sweep 5-100 Hz at 0.5 m/s^2, vertical)
# but with the H-infinity controller synthesised for a 10 kHz loop (`hilrt synth --rate
# 10000`): the real-time benchmarks' 10 kHz rows run this file.
# Paths are relative to this file.
format: hilrt.run/1
controller: controllers/hinf_10khz.yaml
supervisor:                  # arm as a lab does (docs/supervisor.md, "The arming sequence")
  start: armed               # arm at tick 0: the controller drives the legs (disarmed: 0 A)
  calibrate_s: 0.5           # leg accelerometer offsets measured at 0 A, the platform at rest
  ramp_s: 1.0                # soft start; ACTIVE from 1.5 s
loop:
  rate_hz: 10000             # must equal the controller's 1/sample_time_s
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
  require_kernel: true       # refuse to start without the compiled tick (built at install)
driver:
  name: sim
  plant: plants/stewart_undamped.yaml
  seed: 1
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
