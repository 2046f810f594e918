# Template for a real FLIR / Directed Perception PTU (D46/E46/D48E) and a local camera.
# First run `dvs-hw ptu-probe --protocol flir --port /dev/ttyUSB0 --move` to check the unit
# (resolution, limits, speeds, and that +pan/+tilt move the way dvs-hw expects: positive pan
# turns the optical axis LEFT, positive tilt turns it DOWN; flip pan_sign/tilt_sign if not).
# Then: dvs-hw run configs/ptu-flir.yaml --set actuator.port=/dev/serial/by-id/...
# The target's corners in the first frame define the template (edit template.corners).
name: ptu-flir
camera:
  plugin: opencv
  source: 0                    # /dev/video0; give calibrated intrinsics for real numbers
  width: 640
  height: 480
  fps: 30
  fov_deg: 60
actuator:
  plugin: flir_ptu
  port: /dev/ttyUSB0           # or socket://host:4000 (a D48E on Ethernet), rfc2217://host:port
  baud: 9600                   # the unit's rate: 960 bytes/s, 22 per speed update, 24 per poll
  timeout_s: 0.1               # reply time allowed beyond the wire time (raise if replies time out)
  retries: 2                   # a timed-out or garbled exchange is retried this often
  poll_hz: 5                   # PP/TP polling: 30 x 22 + 5 x 24 = 780 bytes/s fits 9600 baud
  loop_hz: 30                  # the rate below; warned about at configure if the link is short
  acceleration: null           # PA/TA in positions/s^2; null keeps the unit's setting
  max_rate: 1.5                # rad/s cap below the unit's PU (R-flir #9: factory speeds skip)
  pan_sign: 1
  tilt_sign: -1                # D46: positive tilt is up, dvs-hw's is down (check: ptu-probe)
  echo: false                  # true: keep echo on and match replies to commands (2x bytes)
tracker:
  plugin: threshold
  mode: hsv
template:
  source: first_frame
  corners: [[270, 190], [370, 190], [370, 290], [270, 290]]  # TL, TR, BR, BL (px)
  z0: 2.0                      # nominal distance (m) of that first view
controller:
  law: depth_invariant
  k0: 2.0
  alpha_source: rectified
kinematics:
  mode: jacobian
safety:
  accel_max: [10.0, 10.0]
  soft_limits_deg: [-150, 150, -40, 25]
  on_lost: hold
loop:
  rate_hz: 30
  clock: wall
record:
  path: runs/ptu-flir-{time}.mcap
  summary: runs/ptu-flir-{time}.json
