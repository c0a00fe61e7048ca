# The BlueOS extension's configuration: put into /config (the host's
# /usr/blueos/extensions/rov-companion) on the extension's first start, kept after that.
# As configs/service.yaml, apart from the web page, the step log and the telemetry rate.
# Paths are relative to this file. Every key is optional unless marked required.

vehicle: vehicle.yaml             # required: the vehicle file (or the vehicle mapping inline)

identity:                         # who this service is on the MAVLink network
  system_id: 255                  # ArduSub acts on RC overrides from its GCS id (MAV_GCS_SYSID) only
  component_id: 191               # MAV_COMP_ID_ONBOARD_COMPUTER

autopilot:
  endpoint: udpin:127.0.0.1:14770 # required. BlueOS: a mavlink-router "UDP Client" to 127.0.0.1:14770
  system_id: 1
  component_id: 1

ground:                           # ground tools (rov-companion status/start/hold/stop/upload)
  endpoint: udpin:127.0.0.1:14771 # the web page's way in; udpin:0.0.0.0:14771 also serves the surface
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
  realtime_priority: 20           # SCHED_FIFO 1..99 for the control loop; null: the default scheduler

safety:
  stale_periods: 5                # neutral after this many periods without a fresh valid state
  max_solver_failures: 3          # neutral after this many consecutive solver fallbacks
  heartbeat_timeout_s: 3.0        # neutral when the autopilot's heartbeat is silent this long
  neutral_hold_s: 0.5             # neutral pulses for this long, then the channels are released
  arm_timeout_s: 5.0
  on_link_return: idle            # after a lost link comes back: idle | hold | resume
  link_return_window_s: 10.0      # ... only when it comes back within this long

estimator:
  pos_std_m: 0.02
  vel_std_m_s: 0.05
  yaw_std_rad: 0.0087
  yaw_rate_std_rad_s: 0.02
  max_age_ms: 500

tracking:
  trajectory: {shape: circle, radius_m: 5.0, duration: 120.0}   # the paper's circle (eq. 24)
  autostart: false                # start without waiting for a start command
  on_end: hold                    # hold | neutral

telemetry:
  period_s: 0.5                   # NAMED_VALUE_FLOAT rate (errors, D_hat, solver, link): the plots

web:                              # the page, a process beside the daemon (BlueOS lists it)
  listen: 0.0.0.0:9200            # the vehicle's network reaches it; 127.0.0.1:9200: this host only
  token_file: web.token           # commands and uploads need it; made (random, mode 600) if missing

log:
  csv_path: logs/steps.csv        # per-step CSV log (rewritten at each start)
  level: info
