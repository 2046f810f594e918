# configs/planar.yaml with the segmentation tracker (paper eq. 28): the depth-invariant law
# scheduled on the rectified area ratio from the aligned indicator (eq. 26).
name: planar-segmentation
rig:
  plugin: planar
  width: 320
  height: 240
  fov_deg: 60
  z0: 3.0                      # template distance: K = k0 at 3 m
  trajectory:
    type: approach_recede
    z_far: 5.0
    z_near: 1.0
    period_s: 20.0
    lateral_amplitude: 0.3
    lateral_period_s: 3.333
    vertical_amplitude: 0.1
    vertical_period_s: 5.0
tracker:
  plugin: segmentation         # eq. 28: indicator alignment, eq. 26 from the segmented area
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
  clock: auto                  # simulated: the planar rig runs in lockstep
  duration_s: 20
record:
  path: runs/planar-segmentation.mcap
  summary: runs/planar-segmentation.json
  snapshots: 4
  snapshot_dir: runs/planar-segmentation-snapshots
