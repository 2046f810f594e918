# The main job (`make run`): the SAPIEN rig (a PhysX pan-tilt with a rendered camera, CPU
# rendering through lavapipe where there is no GPU) servoing a target along the paper's
# approach-then-recede trajectory (5 m -> 1 m -> 5 m with lateral and vertical motion) with the
# depth-invariant law K = k0*sqrt(alpha), colour-threshold tracker, 20 s at 30 Hz, 320x240.
# Writes the MCAP record, the summary JSON and Fig. 7-style PNG snapshots under runs/.
name: sim
rig:
  plugin: sapien
  width: 320
  height: 240
  fov_deg: 60
  z0: 3.0                      # template distance: K = k0 at 3 m
  texture: default             # or plain:B,G,R, or a PNG path relative to this file
  trajectory:
    type: approach_recede
    z_far: 5.0
    z_near: 1.0
    period_s: 20.0
    lateral_amplitude: 0.3
    lateral_period_s: 3.333
    vertical_amplitude: 0.1
    vertical_period_s: 5.0
  joints:
    pan_min_deg: -170
    pan_max_deg: 170
    tilt_min_deg: -60
    tilt_max_deg: 60
    rate_max: 3.0
  physics_dt: 0.001            # 1 kHz physics, stepped in lockstep with the loop's clock
tracker:
  plugin: threshold
  mode: hsv
controller:
  law: depth_invariant
  k0: 3.0
  alpha_source: rectified      # falls back to raw for trackers without a warp
kinematics:
  mode: jacobian
safety:
  accel_max: [30.0, 30.0]
  soft_limits_deg: [-160, 160, -55, 55]
loop:
  rate_hz: 30
  clock: auto                  # simulated: the SAPIEN rig runs in lockstep; `wall` for real time
  duration_s: 20
record:
  path: runs/sim.mcap
  summary: runs/sim.json
  snapshots: 6
  snapshot_dir: runs/sim-snapshots
  video: runs/sim.mp4          # the camera view with the track drawn
