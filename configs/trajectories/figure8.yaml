# A figure-eight (lemniscate of Gerono) 8 m by 4 m, starting at the origin, facing along the path.
name: figure8
shape: figure8
size_m: 4.0
rate_rad_s: 0.05235987755982988    # pi / 60: one figure in 120 s
duration_s: 120.0
