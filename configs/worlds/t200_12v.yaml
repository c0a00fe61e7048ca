# SITL world: a BlueROV2 Heavy at the end of a dive, its thrusters on a battery sagged to 12 V, while
# the controller's vehicle files assume the T200 at 16 V. The BlueROV2's 4S lithium battery runs from
# about 16.8 V full to about 12-13 V near empty (3.0-3.2 V a cell), so 12 V is its low end.
# Thrusters: sitl/data/t200_12v_scaled.csv, a MODEL derived by scaling the 16 V curve to the extremes
# and dead band of Blue Robotics' 12 V sheet (T200 Public Performance Data, 2019: 36.4 N forward,
# 28.6 N reverse, dead band 1464-1536 us); see the file's header.
# Hull: M. von Benzon, F. F. Sorensen, E. Uth, J. Jouffroy, J. Liniger, S. Pedersen, "An Open-Source
# Benchmark Simulator: Control of a BlueROV2 Underwater Robot", J. Mar. Sci. Eng. 10(12), 1898, 2022,
# doi:10.3390/jmse10121898, Table A1 (Heavy), as in configs/worlds/bluerov2.yaml. Keys as in
# configs/sitl.yaml (world.thruster_model: sitl.dynamics.ThrusterModelConfig).
# Everything else (rigid body, added mass, damping, geometry) is the bluerov2 world's.

world:
  thruster_model:
    curve: t200_12v_scaled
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
