# A small sweep for tests and a first look (12 short runs, a few seconds on two cores): the
# first 12 s of the paper's circle, two current speeds, a random mass mismatch per seed, the
# sensor noise on or off, and one control step of measurement latency.
name: quick
description: smoke test of the sweep machinery
controllers: [dobmpc, mpc, pid]
seeds: [1, 2]
seed: 3
duration_s: 12.0
steady_window_s: [6.0, 12.0]
target_pos_rms_m: 0.05
axes:
  current_speed_m_s: [0.05, 0.3]
  mass_scale: {uniform: [0.8, 1.2]}
  sensor_noise_scale: {choice: [0.0, 0.5]}
  latency_steps: 1
