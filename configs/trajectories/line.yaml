# A straight 12 m run north-east at 0.2 m/s, with a 5 s smooth start from rest.
name: line-ne
shape: line
start_m: [0.0, 0.0]
heading_rad: 0.7853981633974483    # pi / 4
speed_m_s: 0.2
ramp_s: 5.0
duration_s: 60.0
