# The companion daemon (`rov-companion run --config configs/service.yaml`).
# Paths are relative to this file. Every key is optional unless marked required.

vehicle: vehicles/bluerov2.yaml   # required: the vehicle file (or the vehicle mapping inline)

identity:                         # who this service is on the MAVLink network
  system_id: 255                  # ArduSub acts on RC overrides from its GCS id (MAV_GCS_SYSID) only
  component_id: 191               # MAV_COMP_ID_ONBOARD_COMPUTER

autopilot:
  endpoint: udpin:127.0.0.1:14770 # required. BlueOS: add a mavlink-router UDP client endpoint to it
  system_id: 1
  component_id: 1

ground:                           # ground tools (rov-companion status/start/hold/stop/upload)
  endpoint: udpin:127.0.0.1:14771 # udpin:0.0.0.0:14771 to serve the surface computer; null: none
  allowed_system_ids: [255]       # commands and uploads only from these (on either link)

signing:                          # MAVLink 2: with a key, all sent is signed and commands and
                                  # uploads must be signed (the tools: --signing-key FILE)
  key_file: null                  # 64 hex digits or a passphrase (SHA-256, as MAVProxy), mode 600
  link_id: 0                      # autopilot link; the ground link signs as +1, neutral as +2
  require_ground: true            # with a key: refuse every unsigned frame on the ground link
  require_autopilot: false        # with a key: ... on the autopilot link (if the autopilot signs)

setup:
  set_params: false               # write SERVOn_FUNCTION / RC_OVERRIDE_TIME when they are wrong
  allow_reboot: false             # reboot the autopilot when a re-assigned output needs it
  rc_override_time_s: null        # value to write when set_params is on (null: leave it)
  max_rc_override_time_s: 1.0     # warn above this (how long a thruster keeps its last command)
  arm_on_start: true
  mode_on_start: ALT_HOLD         # depth hold keeps the vertical thrusters busy; null: leave it
  disarm_on_stop: false
  retry_s: 1.0
  attempts: 5
  position_report_s: 10.0

loop:
  controller: dobmpc              # dobmpc | mpc (the paper's baseline) | pid
  period_s: 0.1                   # must equal the vehicle's mpc.dt_s
  realtime_priority: null         # SCHED_FIFO 1..99 for the control loop; null: the default scheduler

safety:
  stale_periods: 5                # neutral after this many periods without a fresh valid state
  max_solver_failures: 3          # neutral after this many consecutive solver fallbacks
  heartbeat_timeout_s: 3.0        # neutral when the autopilot's heartbeat is silent this long
  neutral_hold_s: 0.5             # neutral pulses for this long, then the channels are released
  arm_timeout_s: 5.0
  on_link_return: idle            # after a lost link comes back: idle | hold | resume
  link_return_window_s: 10.0      # ... only when it comes back within this long

guard:                            # a loop that is not tracking (rov_companion/control/guard.py)
  enabled: true
  on_detect: stop                 # stop: neutral, "control unstable: ..." | warn: message only
  saturation_window_s: 5.0        # a thruster at a thrust limit on this share of the steps
  saturation_fraction: 0.9
  saturation_error_m: 0.1         # ... while the position error stays above this
  alternation_window_s: 3.0       # a force or D_hat axis reversing its change step to step
  alternation_fraction: 0.8       # on this share of the steps (a limit cycle), each change
  alternation_thrust_n: 10.0      # at least this [N] (forces)
  alternation_d_hat: 2.0          # or this [m/s^2, rad/s^2] (D_hat)
  error_limit_m: 1.0              # position error beyond this and growing over the window
  error_limit_rad: 0.5            # yaw error beyond this and growing

estimator:
  pos_std_m: 0.02
  vel_std_m_s: 0.05
  yaw_std_rad: 0.0087
  yaw_rate_std_rad_s: 0.02
  max_age_ms: 1000                # a position may be this old (vehicle clock) and the state still
                                  # valid: a DVL's (Water Linked A50: 4-15 Hz, 150-200 ms late,
                                  # a report lost now and then); above safety.stale_periods, it
                                  # is the position's stale limit

compensation:                     # position samples that describe the past (rov_companion/control/delay.py)
  pairing: true                   # observer fed at each sample's instant with the forces then
  prediction: true                # state predicted over the sample's age, the measured transport
                                  # and actuation latency (`delays`), with eq. 6 and D_hat
  actuation_latency_s: null       # override sent -> pulses out [s]; null: measured (SERVO_OUTPUT_RAW)
  history_s: 3.0                  # how far back the forces sent are kept
  # A slower position source (e.g. an acoustic fix at 1 Hz) needs estimator.max_age_ms above
  # its longest gap plus its latency.

delays:                           # measured continuously (rov_companion/daemon/delays.py)
  timesync_period_s: 1.0          # TIMESYNC to the autopilot: transport latency of what it sends
  servo_output_interval_s: 0.02   # SERVO_OUTPUT_RAW asked at this interval: when an override acts
                                  # (timed to half of it; a 115200-baud serial link may want 0.05)
  window: 15                      # each figure: the median of this many latest samples

tracking:
  trajectory: {shape: circle, radius_m: 5.0, duration: 120.0}   # the paper's circle (eq. 24)
  autostart: false                # start without waiting for a start command
  on_end: hold                    # hold | neutral

telemetry:
  period_s: 1.0                   # NAMED_VALUE_FLOAT rate (errors, D_hat, solver, link)

web:                              # the web page, a process beside the daemon (`pip install '.[web]'`)
  listen: null                    # HOST:PORT, e.g. 0.0.0.0:9200 (the vehicle's network); null: none
  token_file: null                # required with listen: commands and uploads need this token

log:
  csv_path: null                  # per-step CSV log, e.g. /var/lib/rov-companion/steps.csv
  level: info
