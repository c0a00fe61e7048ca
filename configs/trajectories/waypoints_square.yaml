# A 6 m square flown rest-to-rest at 0.3 m/s: the vehicle turns in place to face each leg,
# waits 5 s at the far corner, and ends facing north.
name: square
shape: waypoints
speed_m_s: 0.3
yaw_rate_rad_s: 0.3
ramp_s: 2.0
waypoints:
  - {x_m: 0.0, y_m: 0.0}
  - {x_m: 6.0, y_m: 0.0}
  - {x_m: 6.0, y_m: 6.0, dwell_s: 5.0}
  - {x_m: 0.0, y_m: 6.0}
  - {x_m: 0.0, y_m: 0.0, yaw_rad: 0.0}
