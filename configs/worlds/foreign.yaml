# SITL world "foreign": every way the other worlds differ from the controller's image at once.
# - thrusters (configs/worlds/t200_12v.yaml): the T200 on a battery sagged to 12 V
#   (sitl/data/t200_12v_scaled.csv, a MODEL scaled from the 16 V data; see its header);
# - (configs/worlds/sim_thrusters.yaml) an ESC dead band of +-40 us, a 0.05 s thruster lag, units
#   of unlike efficiency and a weaker reverse (the 12 V curve's own 28.6 / 36.4 times a further
#   0.9: propellers fitted for forward thrust);
# - hydrodynamics (configs/worlds/bluff_body.yaml): bluff-body drag on the body's areas, sway-yaw
#   coupling, off-diagonal added mass, the centre of gravity off the origin.
# Why each is plausible, and the sources, are in those files.
# Hull: M. von Benzon, F. F. Sorensen, E. Uth, J. Jouffroy, J. Liniger, S. Pedersen, "An Open-Source
# Benchmark Simulator: Control of a BlueROV2 Underwater Robot", J. Mar. Sci. Eng. 10(12), 1898, 2022,
# doi:10.3390/jmse10121898, Table A1 (Heavy), as in configs/worlds/bluerov2.yaml. Keys as in
# configs/sitl.yaml (world.thruster_model: sitl.dynamics.ThrusterModelConfig).

world:
  thruster_model:
    curve: t200_12v_scaled
    dead_band_us: 40.0
    reverse_ratio: [0.9, 0.9, 0.9, 0.9]
  vehicle:
    mass_kg: 13.5                     # von Benzon et al. 2022, Table A1 (Heavy)
    inertia_z_kg_m2: 0.37             # Table A1
    X_udot: -6.36                     # Table A1, added mass [kg]
    Y_vdot: -7.12                     # Table A1
    N_rdot: -0.222                    # Table A1, added inertia [kg m^2]
    X_u: -13.7                        # Table A1, linear damping [N s/m]
    Y_v: 0.0
    N_r: 0.0
    N_rr: -1.5                        # [N m s^2/rad^2]
    thruster_positions_body_m: [[0.156, 0.111], [0.156, -0.111], [-0.156, -0.111], [-0.156, 0.111]]
    thruster_time_constant_s: 0.05
    thruster_efficiency: [1.0, 0.9, 0.95, 0.85]
    # Drag 1/2 rho C_d A |nu_r| nu_r on the body's projected areas, in place of the per-axis
    # quadratic derivatives: Blue Robotics gives the BlueROV2 Heavy as 457 mm long, 575 mm wide,
    # 254 mm high, so 0.575 x 0.254 = 0.146 m^2 facing surge and 0.457 x 0.254 = 0.116 m^2 facing
    # sway; C_d = 1.2 is a box-like bluff body's (Hoerner, Fluid-Dynamic Drag, 1965: 1.05 for a cube
    # face-on, more for an open frame). In straight surge this is 88 N s^2/m^2 against Table A1's
    # 141, in sway 70 against 217: a less damped vehicle than the published one.
    X_uu: 0.0
    Y_vv: 0.0
    drag_coefficients: [1.2, 1.2]
    drag_areas_m2: [0.146, 0.116]
    water_density_kg_m3: 1025.0       # sea water
    # Sway-yaw coupling of a hull that is not symmetric fore and aft (the tether, the battery tube
    # and a payload are not): the side drag acts 4 cm behind the origin, small linear coupling
    # terms, and M_A's off-diagonal Y_rdot = N_vdot. No identified values were at hand: assumed,
    # of the order a 0.46 m body gives (|Y_rdot| < sqrt(Y_vdot N_rdot) = 1.26 kg m is required).
    centre_of_pressure_x_m: -0.04
    Y_rdot: -0.3
    Y_r: -0.5
    N_v: -0.3
    # The centre of gravity 2 cm ahead of and 1 cm to starboard of the origin: a payload (camera,
    # gripper, sonar) on the front of the frame; assumed.
    cg_body_m: [0.02, 0.01]
