# Hardware rehearsal: the full loop through serial bytes, before a real unit is plugged in.
# camera image (planar rig) -> tracker -> controller -> FLIR PTU ASCII over a pseudo-terminal
# -> emulated PTU (banner, echo, verbose, limits, speed bounds) -> the rig's joints -> image.
# The actuator starts the emulator itself (emulate: rig) and drives the planar rig's joints;
# the loop runs on the wall clock, as it would with hardware. Swap the actuator section for
# the one in configs/ptu-flir.yaml to run the real unit. `--set rig.plugin=sapien` rehearses on
# the SAPIEN rig's PhysX joints instead; `--set loop.clock=sim` runs it in lockstep (io: sync).
name: ptu-emulated
rig:
  plugin: planar
  width: 320
  height: 240
  fov_deg: 60
  z0: 3.0
  trajectory:
    type: approach_recede
    z_far: 5.0
    z_near: 1.0
    period_s: 20.0
    lateral_amplitude: 0.3
    lateral_period_s: 3.333
    vertical_amplitude: 0.1
    vertical_period_s: 5.0
actuator:
  plugin: flir_ptu
  emulate: rig                 # start an emulator on a pty attached to the rig's joints
  baud: 115200                 # the emulator paces bytes at this rate; 9600 works, coalescing
  poll_hz: 60                  # PP/TP polling
  loop_hz: 30                  # checked against the link budget at configure
  timeout_s: 0.2
  retries: 2
  emulator:
    transport: pty
    faults: []                 # e.g. ["garbage@200", "delay@300:0.1", "disconnect@900"]
tracker:
  plugin: threshold
  mode: hsv
controller:
  law: depth_invariant
  k0: 3.0
  alpha_source: rectified
kinematics:
  mode: jacobian
safety:
  accel_max: [30.0, 30.0]
  soft_limits_deg: [-160, 160, -55, 55]
loop:
  rate_hz: 30
  clock: wall                  # real time, like hardware (io: thread)
  duration_s: 20
record:
  path: runs/ptu-emulated.mcap
  summary: runs/ptu-emulated.json
