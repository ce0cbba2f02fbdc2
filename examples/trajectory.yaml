# A trajectory for `gimbal-ctl track --file examples/trajectory.yaml`: timed attitude samples, interpolated
# on SO(3) by a C2 rotation spline; the feed-forward body rate is the spline's angular rate. t in s from
# the moment the daemon accepts the trajectory; euler_deg = gimbal angles [pitch, roll, yaw] (eq. 41), or
# euler_rad, or quaternion [w, x, y, z]. After the last sample the last attitude is held.
# (It starts where the demo's antipodal setpoint ends, yaw 180 deg, and sweeps yaw once more by 180 deg.)
samples:
  - {t: 0.0, euler_deg: [0, 0, 180]}
  - {t: 1.5, euler_deg: [20, 10, 225]}
  - {t: 3.0, euler_deg: [-15, -15, 270]}
  - {t: 4.5, euler_deg: [10, 20, 315]}
  - {t: 6.0, euler_deg: [0, 0, 360]}
