# The paper's reference (eq. 24): a 5 m circle at pi/60 rad/s, starting at the origin heading
# north, yaw along the tangent. One lap takes 120 s at about 0.26 m/s.
name: paper-circle
shape: circle
radius_m: 5.0
rate_rad_s: 0.05235987755982988    # pi / 60
phase0_rad: -1.5707963267948966    # -pi / 2
center_offset_m: [0.0, 0.0]
duration_s: 120.0
