# Template for a real Pelco-D pan-tilt (RS-485 through a USB adapter) and a local camera.
# Pelco speed bytes are vendor-specific: calibrate rad_s_per_step first with
#   dvs-hw ptu-probe --protocol pelco --port /dev/ttyUSB0 --baud 2400 --move
# (where the unit answers the 0x51/0x53 position queries it measures the speed and prints
# the rad_s_per_step to set, and which *_sign to flip if an axis turns the wrong way).
# Positive pan turns the optical axis LEFT, positive tilt turns it DOWN.
# Then: dvs-hw run configs/ptu-pelco.yaml --set actuator.port=/dev/serial/by-id/...
name: ptu-pelco
camera:
  plugin: opencv
  source: 0
  width: 640
  height: 480
  fps: 30
  fov_deg: 60
actuator:
  plugin: pelco_d
  port: /dev/ttyUSB0
  baud: 2400                   # the receiver's DIP-switch rate: 240 bytes/s, 7 per speed update,
                               # 28 per position poll (both axes): 20 x 7 + 2 x 28 = 196 fits
  address: 1                   # the receiver's address (1-based); a wrong one is silence
  rad_s_per_step: 0.0159       # CALIBRATE: rad/s per speed step (0x3F = 63 steps)
  query_position: true         # false for receivers that ignore 0x51/0x53 (dead reckoning)
  ack: false                   # true only if the receiver ACKs every command
  timeout_s: 0.3
  retries: 2
  poll_hz: 2
  loop_hz: 20                  # the loop rate below: what 2400 baud carries with the polls
  pan_min_deg: -170
  pan_max_deg: 170
  tilt_min_deg: -90
  tilt_max_deg: 30
tracker:
  plugin: threshold
  mode: hsv
template:
  source: first_frame
  corners: [[270, 190], [370, 190], [370, 290], [270, 290]]
  z0: 2.0
controller:
  law: depth_invariant
  k0: 1.5
  k_max: 10.0                  # K_max / rate_hz < 1: the discrete loop stays stable at 20 Hz
  alpha_source: rectified
kinematics:
  mode: jacobian
safety:
  accel_max: [5.0, 5.0]
  soft_limits_deg: [-160, 160, -80, 25]
  on_lost: hold
loop:
  rate_hz: 20                  # 2400 baud: raise with the baud rate (9600 carries 30 Hz + 5 Hz polls)
  clock: wall
record:
  path: runs/ptu-pelco-{time}.mcap
  summary: runs/ptu-pelco-{time}.json
