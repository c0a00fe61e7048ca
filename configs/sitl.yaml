# Simulated BlueROV2 + ArduSub (rov-sitl / python -m sitl). Every key is optional: what is
# left out keeps the built-in default (the paper's vehicle, ArduSub's parameter defaults).
# Run: rov-sitl --config configs/sitl.yaml [--lockstep] [--truth-log out/sitl/truth.csv]

seed: 0

world:
  initial_pos_ned_m: [0.2, -0.5]      # the paper's start
  initial_yaw_rad: 0.17453292519943   # pi/18
  depth_m: 2.0                        # held by the simulated depth hold
  vehicle:                            # sitl.dynamics.TruthParams; the paper's values
    mass_kg: 10.0
    inertia_z_kg_m2: 2.0
    X_uu: 0.0                         # quadratic damping; BlueROV2 about -141, -217, -1.5
    Y_vv: 0.0
    N_rr: 0.0
    thruster_time_constant_s: 0.0     # first-order thruster lag
    thruster_efficiency: [1.0, 1.0, 1.0, 1.0]
    current:
      speed_min_m_s: 0.0
      speed_max_m_s: 0.1
      speed_initial_m_s: 0.05
      noise_variance: 0.01
      direction_rad: 0.78539816339745 # towards north-east (the paper gives no beta)
  mismatch: {mass: 1.0, inertia: 1.0, damping: 1.0, added_mass: 1.0}

# Servo output -> the paper's thruster and sign (ArduSub motors 1..4 of the vectored frame).
thrusters:
  - {output: 1, paper_thruster: 1, direction: -1}
  - {output: 2, paper_thruster: 2, direction: -1}
  - {output: 3, paper_thruster: 4, direction: -1}
  - {output: 4, paper_thruster: 3, direction: -1}

sensors: {pos_m: 0.0, vel_m_s: 0.0, yaw_rad: 0.0, yaw_rate_rad_s: 0.0}

# When ATTITUDE and LOCAL_POSITION_NED are sent and which instant they describe (sitl/navigation.py;
# flags --navigation dvl, --nav-pos-rate-hz, --nav-pos-latency-s, ...). Off: each describes the
# present at its stream's rate. `preset: dvl` = a Water Linked DVL A50 into ArduSub's EKF3:
# position 6 Hz +-50 % (A50 rate 5-6 Hz at 1.5-14 m altitude: Water Linked docs, range mode),
# 150 ms + U[0, 50 ms] late (time_of_transmission - time_of_validity = 189 ms in the DVL
# protocol document's example; TCP adds about 4 ms), 2 % lost; attitude 10 Hz on time.
navigation:
  enabled: false
  position: {rate_hz: 10.0, irregularity: 0.0, latency_s: 0.0, jitter_s: 0.0, dropout_probability: 0.0}
  attitude: {rate_hz: 10.0, irregularity: 0.0, latency_s: 0.0, jitter_s: 0.0, dropout_probability: 0.0}

autopilot:
  ekf_position_delay_s: 2.0           # ArduSub needs about 40 s from a cold boot
  reboot_duration_s: 0.8              # ArduPilot restarts within about a second
  stream_rate_hz: 1.0
  home_lat_deg: 43.2951
  home_lon_deg: 5.3561
  params: {}                          # e.g. {SERVO1_FUNCTION: 59, RC_OVERRIDE_TIME: 0.5}

clock:
  lockstep: false
  lockstep_step_s: 0.1
  lockstep_reply_s: 1.0               # how long a reply is awaited (longer: a counted time-out)
  realtime_step_s: 0.1
  speed: 1.0

network:
  listen: 127.0.0.1:5760
  out: [127.0.0.1:14550]              # like ArduPilot's SITL sending to a ground station

# MAVLink 2 signing as ArduPilot does it. key: 64 hex digits stored at power-on (or null:
# none until a SETUP_SIGNING sets one; also --signing-key-file). With a key, frames sent are
# signed and unsigned or wrongly signed ones are refused (RADIO_STATUS and RADIO excepted);
# require: false accepts them, as ArduPilot does on its channel 0 (USB, SERIAL0).
signing:
  key: null
  require: true

truth_log: null
