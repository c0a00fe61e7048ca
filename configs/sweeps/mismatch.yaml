# Model mismatch past where the loop breaks: the paper's vehicle file (the controller's model)
# against a truth whose yaw inertia, added mass, mass and damping are scaled, with the
# BlueROV2's quadratic damping on (von Benzon et al. 2022, Table A1: X_|u|u = -141,
# Y_|v|v = -217, N_|r|r = -1.5) and the paper's 0.05-0.1 m/s current. A real BlueROV2 has a
# fraction of the paper's 2 kg m^2 of yaw inertia (0.37 kg m^2 + 0.22 kg m^2 added, Table A1):
# the low end of the inertia axis with the added mass off is where DOBMPC with the paper's
# model breaks. 4 x 3 x 3 x 3 conditions x 1 seed, DOBMPC only: 108 runs of 60 s. Each run
# records where the daemon's loop guard would have stopped it (the run itself goes on); the
# table has a row per inertia and added mass.
name: mismatch
description: where DOBMPC with the paper's model holds and where it breaks
controllers: [dobmpc]
seeds: [1]
seed: 16
duration_s: 60.0
steady_window_s: [30.0, 60.0]
target_pos_rms_m: 0.01
world:
  X_uu: -141.0
  Y_vv: -217.0
  N_rr: -1.5
axes:
  inertia_scale: [0.1, 0.3, 1.0, 3.0]
  added_mass_scale: [0.0, 1.0, 2.0]
  mass_scale: [0.5, 1.0, 2.0]
  damping_scale: [0.3, 1.0, 3.0]
report:
  axis: inertia_scale
  split: added_mass_scale
