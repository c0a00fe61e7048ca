# A Monte Carlo qualification of DOBMPC against the MPC baseline on the paper's scenario:
# 100 seeds, each with its own draw of the current and of the errors of the controller's
# model and of the thrusters; both controllers meet the same draws. 200 runs of 120 s (the
# throughput reference: see the README's sweep section). Navigation errors: navigation.yaml.
name: monte-carlo
description: paper scenario under random current, model and thruster errors
controllers: [dobmpc, mpc]
seeds: {first: 1, count: 100}
seed: 7
duration_s: 120.0
steady_window_s: [30.0, 120.0]
target_pos_rms_m: 0.01
axes:
  current_speed_m_s: {uniform: [0.0, 0.3]}
  current_direction_rad: {uniform: [0.0, 6.283185307179586]}
  mass_scale: {uniform: [0.8, 1.2]}
  inertia_scale: {uniform: [0.8, 1.2]}
  damping_scale: {uniform: [0.7, 1.3]}
  added_mass_scale: {uniform: [0.7, 1.3]}
  cg_scale: {uniform: [0.0, 2.0]}
  thruster_efficiency: {uniform: [0.85, 1.0]}
