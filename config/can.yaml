# hilrt run configuration (format hilrt.run/1, see docs/run-config.md): the rig over CAN.
# The loop at 1 kHz (classic CAN at 1 Mbit/s carries this DBC's layout at up to 1,072 Hz),
# the shipped 1 kHz H-infinity controller (`hilrt synth --rate 1000
# -o config/controllers/hinf_1khz.yaml --plants-dir config/plants`), frames per
# config/can/stewart.dbc. Paths are relative to this file.
#
# On the bench without the rig, the CAN rig simulator plays the platform on the other end
# of the same bus (`driver.rig` below is read only by it), e.g. on a virtual SocketCAN:
#     sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0
#     python -m hilrt.drivers.can.rigsim_cli config/can.yaml --bus-channel vcan0 &
#     hilrt run config/can.yaml
#     kill -USR1 <pid of hilrt run>     # arm: it starts DISARMED (0 A); -USR2 disarms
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
log:                           # no path: ./logs/ in the current directory
  min_free_mb: 200
  disk_policy: stop_loop
