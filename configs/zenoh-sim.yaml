# The planar rig's camera published over Zenoh and consumed through the `zenoh` camera plugin;
# the actuator stays the rig's. The camera's `rig_publisher` starts the publisher inside this
# process with its own Zenoh session, connected over tcp/127.0.0.1: every frame crosses a real
# Zenoh link (header, sequence, stamps, liveliness) before the loop sees it. In lockstep (the
# simulated clock) each camera read renders and publishes exactly one frame, so the run is
# deterministic; with `--set loop.clock=wall` the publisher runs freely at rate_hz.
#
# To consume a publisher in another process instead, delete `rig_publisher` and run, e.g.,
#   dvs-hw camera-publish --source rig:planar --rig-config configs/zenoh-sim.yaml \
#       --connect tcp/127.0.0.1:7447 --key dvs/camera/sim
# (that rig's pan-tilt is not the loop's, so it is a camera feed, not a closed loop).
name: zenoh-sim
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
camera:
  plugin: zenoh
  key: dvs/camera/sim
  session:
    mode: peer
    listen: [tcp/127.0.0.1:7447]   # nothing leaves the machine
    scouting: false
  lost_after_s: 1.0
  rig_publisher:
    mode: auto                     # lockstep with the simulated clock, free with the wall clock
    rate_hz: 30
    encoding: bgr8                 # or jpeg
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
  clock: sim                       # the camera is the network plugin: say lockstep explicitly
  duration_s: 20
  frame_timeout_s: 1.0
record:
  path: runs/zenoh-sim.mcap
  summary: runs/zenoh-sim.json
