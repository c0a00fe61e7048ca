# The operating envelope: the paper's vehicle and circle with the BlueROV2's quadratic damping
# on (von Benzon et al. 2022: X_|u|u = -141, Y_|v|v = -217, N_|r|r = -1.5, SI units), steady
# currents from 0 to 1 m/s (past where the thrusters saturate: about 0.95 m/s of surge and
# 0.75 m/s of sway drag against 127 N of surge or sway thrust), and the truth's mass and
# damping 30 % below or above what the controller's model (and the paper's derivatives) say.
# 10 currents x 3 masses x 3 dampings x 2 seeds x 3 controllers = 540 runs of 120 s.
name: envelope
description: where each controller keeps the position RMS within 1 cm
controllers: [dobmpc, mpc, pid]
seeds: [1, 2]
seed: 2022
duration_s: 120.0
steady_window_s: [30.0, 120.0]
target_pos_rms_m: 0.01
world:
  X_uu: -141.0
  Y_vv: -217.0
  N_rr: -1.5
axes:
  current_speed_m_s: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 1.0]
  # The Gauss-Markov speed wanders within +-0.05 m/s of the nominal speed.
  current_band_m_s: 0.05
  # The circle turns the vehicle through every heading; the direction is drawn per seed.
  current_direction_rad: {uniform: [0.0, 6.283185307179586]}
  mass_scale: [0.7, 1.0, 1.3]
  damping_scale: [0.7, 1.0, 1.3]
report:
  axis: current_speed_m_s
