# SITL world: a BlueROV2 Heavy whose thrusters follow the curve of the kind generic underwater
# simulators use instead of the T200 data: thrust proportional to the square of the propeller speed
# with the ESC command linear in it (sitl/data/quadratic_40n.csv, a MODEL: 40 N x s|s|), an ESC dead
# band, a first-order lag, units that differ and push less in reverse.
# - dead band +-30 us: the T200 data's own dead band is 1472-1528 us at 16 V and 1464-1536 us at
#   12 V (Blue Robotics T200 Public Performance Data, 2019).
# - lag 0.05 s: a T200-class thruster has a thrust time constant of several tens of ms (spin-up of
#   the propeller and the ESC's ramp); no measured figure is cited here, the value is assumed.
# - efficiency 1.0, 0.9, 0.95, 0.85: units that are not alike (a worn bearing, a fouled guard, the
#   tether lying across a duct); assumed.
# - reverse 0.78: the T200's own reverse-to-forward ratio at 16 V (39.9 N / 51.5 N, Blue Robotics'
#   data), which the symmetric simulator curve lacks.
# Hull: M. von Benzon, F. F. Sorensen, E. Uth, J. Jouffroy, J. Liniger, S. Pedersen, "An Open-Source
# Benchmark Simulator: Control of a BlueROV2 Underwater Robot", J. Mar. Sci. Eng. 10(12), 1898, 2022,
# doi:10.3390/jmse10121898, Table A1 (Heavy), as in configs/worlds/bluerov2.yaml. Keys as in
# configs/sitl.yaml (world.thruster_model: sitl.dynamics.ThrusterModelConfig).

world:
  thruster_model:
    curve: quadratic_40n
    dead_band_us: 30.0
    reverse_ratio: [0.78, 0.78, 0.78, 0.78]
  vehicle:
    mass_kg: 13.5                     # von Benzon et al. 2022, Table A1 (Heavy)
    inertia_z_kg_m2: 0.37             # Table A1
    cg_body_m: [0.0, 0.0]             # Table A1 (r_g = 0)
    X_udot: -6.36                     # Table A1, added mass [kg]
    Y_vdot: -7.12                     # Table A1
    N_rdot: -0.222                    # Table A1, added inertia [kg m^2]
    X_u: -13.7                        # Table A1, linear damping [N s/m]
    Y_v: 0.0
    N_r: 0.0
    X_uu: -141.0                      # Table A1, quadratic damping [N s^2/m^2]
    Y_vv: -217.0
    N_rr: -1.5                        # [N m s^2/rad^2]
    thruster_positions_body_m: [[0.156, 0.111], [0.156, -0.111], [-0.156, -0.111], [-0.156, 0.111]]
    thruster_time_constant_s: 0.05
    thruster_efficiency: [1.0, 0.9, 0.95, 0.85]
