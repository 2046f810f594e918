# configs/planar.yaml with a printed ArUco marker as the target and the aruco tracker
# (detection, then intensity refinement of the homography; rectified alpha by eq. 27).
# The texture: DICT_4X4_50 id 0, 16 px cells, a one-cell white margin, edges softened by a
# Gaussian of 1.5 px. The marker is 0.6 m: the renderer averages texels over each pixel (mip
# levels, edge coverage) as a camera does, and a 0.5 m marker at 5 m (28 px, 3.5 px a cell) is
# at the edge of what ArUco detection resolves.
name: planar-aruco
rig:
  plugin: planar
  width: 320
  height: 240
  fov_deg: 60
  z0: 3.0                      # template distance: K = k0 at 3 m
  texture: textures/aruco-4x4_50-id0.png
  target_size: [0.6, 0.6]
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
  plugin: aruco                # marker corners -> homography -> rectified alpha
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
  path: runs/planar-aruco.mcap
  summary: runs/planar-aruco.json
  snapshots: 4
  snapshot_dir: runs/planar-aruco-snapshots
