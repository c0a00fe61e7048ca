"""Strict configuration: YAML -> frozen dataclasses for the whole service.

Two files by default (`configs/service.yaml` names `configs/vehicles/bluerov2.yaml`): the vehicle
file holds what belongs to the vehicle (the controller's model, gains and weights, the thrust curve
and which RC channel drives which thruster); the service file holds links, ids, set-up,
safety limits, estimator, trajectory, telemetry and logging. The service file's `vehicle` key
is a path relative to it, or the vehicle mapping inline.

Every mapping loads strictly into one of the frozen dataclasses here
(`rov_companion.daemon.strict_yaml`: an unknown key, a missing required key, a wrong type or a
wrong number of values is a `ConfigError` that names the key path,
``vehicle.controller.mpc.Q_diag[2]``). `rov_companion.daemon.config_files` reads the files and
makes the checks across keys: positive-definite (diagonal) weights, ranges, thrust limits
against the thrust curve and the loop period against the MPC's discretization step.

Paths, everywhere in this project: a path written in a configuration file is relative to the
folder of that file (service file: `vehicle`, `tracking.trajectory_file`, `signing.key_file`,
`log.csv_path`; vehicle file: `thrusters.curve`; SITL file: `truth_log`); a path given on the
command line (`--config`, `--csv`, `--out`, `--trajectory`, `--truth-log`, `--signing-key`,
...) is relative to the working directory. Absolute paths mean themselves. A tool that writes
a configuration file for another process (`rov_companion.lab.sim_mavlink.write_service_config`)
writes absolute paths into it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from rov_companion.control.controllers import ControllerParams
from rov_companion.control.delay import CompensationParams
from rov_companion.control.estimator import EstimatorParams
from rov_companion.control.excitation import ExcitationLimits
from rov_companion.control.guard import GuardConfig
from rov_companion.control.thrusters import ThrustCurve, ThrusterOutput
from rov_companion.daemon.strict_yaml import ConfigError
from rov_companion.mavlink.signing import SigningKeyError, load_key
from rov_companion.trajectory.shapes import Circle, FigureEight, Hold, Line

# ArduSub's modes by name (custom_mode numbers).
ARDUSUB_MODES = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "CIRCLE": 7,
    "SURFACE": 9,
    "POSHOLD": 16,
    "MANUAL": 19,
}
ModeName = Literal[
    "STABILIZE", "ACRO", "ALT_HOLD", "AUTO", "GUIDED", "CIRCLE", "SURFACE", "POSHOLD", "MANUAL"
]
ControllerName = Literal["dobmpc", "mpc", "pid"]


@dataclass(frozen=True)
class OutputConfig:
    """One model thruster (paper numbering, list order): its autopilot output and RC channel.

    SERVO<servo_output>_FUNCTION must be RCIN<rc_channel> (= 50 + rc_channel); `direction`
    is -1 when a positive model force needs a pulse below 1500 us.
    """

    servo_output: int
    """The autopilot's output (SERVO<n>) that drives this thruster; its SERVO<n>_FUNCTION must be
    RCIN<rc_channel>."""
    rc_channel: int
    """The RC channel the daemon overrides for this thruster (9-16; SERVO<n>_FUNCTION = 50 +
    rc_channel)."""
    direction: int = 1
    """1, or -1 when a positive model force needs a pulse below 1500 us."""

    def output(self) -> ThrusterOutput:
        return ThrusterOutput(rc_channel=self.rc_channel, direction=self.direction)


@dataclass(frozen=True)
class ThrustersConfig:
    """The thrust curve (`t200_16v` or a CSV path relative to the vehicle file) and outputs."""

    outputs: tuple[OutputConfig, ...]
    """One entry per model thruster, in the paper's order: its output, RC channel and direction."""
    curve: str = "t200_16v"
    """The thrust curve: `t200_16v` (the shipped T200 curve at 16 V) or a CSV (pwm_us, thrust_n)
    relative to the vehicle file."""
    lag_s: float | None = None
    """The thrusters' first-order time constant, command to thrust [s] (`rov-companion identify`
    writes the one it fits); null: not known (the delay margin takes 0 unless
    margin.thruster_lag_s is set)."""

    def __post_init__(self) -> None:
        lag = self.lag_s
        if lag is not None and not (math.isfinite(lag) and 0.0 <= lag <= 1.0):
            raise ValueError(f"lag_s: must be in [0, 1] s or null, not {lag}")


@dataclass(frozen=True)
class VehicleConfig:
    """What belongs to the vehicle: the controller's model and tuning, and its thrusters."""

    controller: ControllerParams
    """The controller's model and tuning: rigid body, thruster geometry, observer, MPC and PID."""
    thrusters: ThrustersConfig
    """The thrust curve and which output and RC channel drive each model thruster."""


@dataclass(frozen=True)
class IdentityConfig:
    """This service's ids: 255 is ArduSub's default GCS id (overrides are accepted from it
    only), 191 is MAV_COMP_ID_ONBOARD_COMPUTER."""

    system_id: int = 255
    """This service's MAVLink system id; ArduSub acts on RC overrides from its GCS id
    (MAV_GCS_SYSID) only."""
    component_id: int = 191
    """This service's MAVLink component id (191: MAV_COMP_ID_ONBOARD_COMPUTER)."""


@dataclass(frozen=True)
class AutopilotConfig:
    """Where the autopilot is (endpoint string) and who it is."""

    endpoint: str
    """Required: the autopilot link (pymavlink endpoint, e.g. `udpin:127.0.0.1:14770`,
    `tcp:HOST:PORT`); BlueOS: a mavlink-router UDP client endpoint to it."""
    system_id: int = 1
    """The autopilot's MAVLink system id."""
    component_id: int = 1
    """The autopilot's MAVLink component id."""


@dataclass(frozen=True)
class GroundConfig:
    """Optional second link for ground tools (status, start/hold/stop, upload), and who they
    are: commands and uploads (on either link) are accepted only from `allowed_system_ids`
    (255: the shipped tools and most ground stations), and with a signing key only signed."""

    endpoint: str | None = None
    """The ground tools' link (`udpin:0.0.0.0:14771` to serve the surface computer); null: none."""
    allowed_system_ids: tuple[int, ...] = (255,)
    """Commands and uploads are accepted only from these system ids (on either link)."""


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 signing (`rov_companion.mavlink.signing`).

    key_file: the 32-byte key as 64 hex digits, or a passphrase whose SHA-256 is the key (as
    MAVProxy's ``signing setup``), in a file only its owner may read, relative to the service
    file; none: no signing. With a key the daemon signs everything it sends, and commands
    and uploads are accepted only when signed with it. link_id: the link id the daemon signs
    with on the autopilot link; the ground link signs as link_id + 1 and
    `rov-companion neutral` as link_id + 2 (each is a stream of its own to a receiver).
    require_ground / require_autopilot: with a key, refuse every unsigned frame on that link,
    not only commands (on the ground link only signed peers then get telemetry; on the
    autopilot link set it when the autopilot signs as well, after SETUP_SIGNING).
    """

    key_file: str | None = None
    """MAVLink 2 signing key file: 64 hex digits, or a passphrase hashed with SHA-256 as MAVProxy
    does (mode 600), relative to the service file; null: no signing."""
    link_id: int = 0
    """The link id the daemon signs with on the autopilot link; the ground link signs as link_id +
    1, `rov-companion neutral` as link_id + 2."""
    require_ground: bool = True
    """With a key: refuse every unsigned frame on the ground link, not only commands."""
    require_autopilot: bool = False
    """With a key: refuse every unsigned frame on the autopilot link (if the autopilot signs)."""


@dataclass(frozen=True)
class SetupConfig:
    """Vehicle set-up on connect (see the session module)."""

    set_params: bool = False
    """Write SERVOn_FUNCTION and RC_OVERRIDE_TIME when they are wrong (off: report what is wrong and
    refuse to track)."""
    allow_reboot: bool = False
    """Reboot the autopilot when a re-assigned output needs it (never while armed)."""
    rc_override_time_s: float | None = None
    """The RC_OVERRIDE_TIME to write when set_params is on; null: leave it [s]."""
    max_rc_override_time_s: float = 1.0
    """Warn when RC_OVERRIDE_TIME is longer than this: how long a thruster keeps its last command
    [s]."""
    arm_on_start: bool = True
    """Arm the autopilot on a start command (off: a start is refused while disarmed)."""
    mode_on_start: ModeName | None = "ALT_HOLD"
    """The ArduSub mode set on a start (ALT_HOLD keeps the depth with the vertical thrusters); null:
    leave it."""
    disarm_on_stop: bool = False
    """Disarm the autopilot after a stop."""
    retry_s: float = 1.0
    """Time between retries of an unanswered set-up request [s]."""
    attempts: int = 5
    """How many times a set-up request is sent before the daemon gives up and says so."""
    position_report_s: float = 10.0
    """While waiting for the autopilot's position, say so this often [s]."""
    record_file: str | None = "ardusub-outputs.json"
    """Where the set-up saves the SERVOn_FUNCTION values it changes, before it changes them,
    for `rov-companion restore` (relative to the service file; null: not saved) [path]."""


@dataclass(frozen=True)
class LoopConfig:
    """The control loop: controller name and period [s] on the vehicle's clock, and the
    real-time priority (SCHED_FIFO, 1-99) the daemon asks for; None: the default scheduler."""

    controller: ControllerName = "dobmpc"
    """The controller: `dobmpc`, `mpc` (the paper's baseline) or `pid`."""
    period_s: float = 0.1
    """The control period on the vehicle's clock; must equal the vehicle file's mpc.dt_s [s]."""
    realtime_priority: int | None = None
    """SCHED_FIFO priority (1-99) the control loop asks for; null: the default scheduler."""
    lockstep_echo: bool = False
    """Before each step's override, name the state it answers (a NAMED_VALUE_INT "LOCKSTEP" with
    its time_boot_ms) for a lockstep simulator (`sitl`), whose clock stands still while the daemon
    computes: the delay meter then counts no local time as the autopilot's; and answer each
    state the simulator marks complete that no override answers with a NAMED_VALUE_INT
    "LOCKWAIT" (step on, or, while idle, the state is handled); off on a vehicle."""


@dataclass(frozen=True)
class SafetyConfig:
    """Limits that send the thrusters to neutral.

    stale_periods: control periods without a fresh, valid state; max_solver_failures:
    consecutive fallback commands; heartbeat_timeout_s: autopilot silence; neutral_hold_s:
    how long neutral (1500 us) is sent before the channels are released.

    on_link_return: after a stop for a lost link (stale state or the autopilot's heartbeat
    lost), what to do when fresh state comes back within link_return_window_s of the loss
    while the autopilot is still armed: stay idle until told (`idle`), hold the point where
    tracking stopped (`hold`; `hold --resume` goes on), or go on along the trajectory from
    there (`resume`). A stop command, a start, a hold or an upload in between cancels it.
    """

    stale_periods: int = 5
    """Neutral after this many control periods without a fresh, valid state (or, for the
    position, when it is older than estimator.max_age_ms, if that is longer)."""
    max_solver_failures: int = 3
    """Neutral after this many consecutive solver fallbacks."""
    heartbeat_timeout_s: float = 3.0
    """Neutral when the autopilot's heartbeat is silent this long [s]."""
    neutral_hold_s: float = 0.5
    """Neutral pulses (1500 us) are sent this long before the channels are released [s]."""
    arm_timeout_s: float = 5.0
    """A start fails when the autopilot is not armed within this long [s]."""
    on_link_return: Literal["idle", "hold", "resume"] = "idle"
    """After a stop for a lost link, once it is back and the autopilot still armed: `idle`, `hold`
    the point where tracking stopped, or `resume` along the trajectory."""
    link_return_window_s: float = 10.0
    """on_link_return acts only when the link comes back within this long of the loss [s]."""


@dataclass(frozen=True)
class MarginConfig:
    """The loop's delay margin (`rov_companion.daemon.margin_watch`)."""

    enabled: bool = True
    """Compute the margin at start-up and at each start; off: not computed, never refused."""
    on_outside: Literal["refuse", "warn"] = "refuse"
    """A start whose loop is outside its delay margin: `refuse` it with the reason and the
    settings that would keep it inside, or `warn` and fly."""
    actuation_delay_s: float | None = None
    """The actuation delay the margin assumes (override sent to thrust) [s]; null: the one the
    daemon measures (SERVO_OUTPUT_RAW), or before any the compensation's actuation_latency_s
    (0 when that is null too)."""
    thruster_lag_s: float | None = None
    """The thrusters' first-order time constant the margin assumes [s]; null: the vehicle
    file's thrusters.lag_s (0 when that is not known)."""
    recompute_threshold_s: float = 0.01
    """Recompute (at a start, and once a second while flying) when the position's age, the
    transport or the actuation latency moved by more than this [s]."""

    def __post_init__(self) -> None:
        d = self.actuation_delay_s
        if d is not None and not 0.0 <= d <= 1.0:
            raise ValueError("actuation_delay_s: must be in [0, 1] s")
        lag = self.thruster_lag_s
        if lag is not None and not 0.0 <= lag <= 1.0:
            raise ValueError("thruster_lag_s: must be in [0, 1] s or null")
        if not self.recompute_threshold_s > 0.0:
            raise ValueError("recompute_threshold_s: must be > 0")
        if self.on_outside not in ("refuse", "warn"):
            raise ValueError("on_outside: must be 'refuse' or 'warn'")


@dataclass(frozen=True)
class ManualConfig:
    """Manual flight through the daemon (`rov_companion.daemon.manual`)."""

    enabled: bool = True
    """Fly the horizontal thrusters from the pilot's sticks (RC_CHANNELS) when not tracking,
    and let a stick take over from tracking, holding or identifying [bool]."""
    dead_band: float = 0.1
    """Stick deflection (share of full stick, from JS_GAIN_DEFAULT) at or below which the
    sticks count as centred: no takeover, neutral thrust [0..1)."""

    engage_mode: ModeName | None = "POSHOLD"
    """The ArduSub mode a joystick button selects to mean "hold here" (POSHOLD: map a button
    to k_mode_poshold, BTNn_FUNCTION = 8); seen in the autopilot's HEARTBEAT, the daemon then
    holds the present pose and asks for setup.mode_on_start again; null: no button [mode]."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.dead_band < 1.0:
            raise ValueError("dead_band: must be in [0, 1)")


TrajectorySpec = Circle | FigureEight | Line | Hold


@dataclass(frozen=True)
class TrackingConfig:
    """What to track before any upload, when to start and what to do at the end.

    `trajectory` is a shape (`shape: circle | figure8 | line | hold` plus its parameters);
    `trajectory_file` a trajectory file relative to the service file. `on_end`: hold at the
    last point, or neutral and release.
    """

    trajectory: TrajectorySpec | None = None
    """A shape to track before any upload (`shape: circle | figure8 | line | hold` and its
    parameters); null: none."""
    trajectory_file: str | None = None
    """A trajectory file to track before any upload, relative to the service file; null: none."""
    autostart: bool = False
    """Start tracking once the vehicle is ready, without a start command."""
    on_end: Literal["hold", "neutral"] = "hold"
    """At the trajectory's end: `hold` the last point, or `neutral` and release."""


@dataclass(frozen=True)
class DelaysConfig:
    """The delays the daemon measures (`rov_companion.daemon.delays`): transport from the
    autopilot (TIMESYNC round trips) and actuation (overrides seen in SERVO_OUTPUT_RAW)."""

    timesync_period_s: float = 1.0
    """Time between TIMESYNC requests to the autopilot [s]."""
    servo_output_interval_s: float = 0.02
    """SERVO_OUTPUT_RAW interval asked of the autopilot: an override's pulses are timed to half
    of it (a serial link at 115200 baud may want 0.05) [s]."""
    window: int = 15
    """Each figure is the median of this many latest samples."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timesync_period_s) and 0.1 <= self.timesync_period_s <= 60.0):
            raise ValueError("timesync_period_s: must be in [0.1, 60] s")
        interval = self.servo_output_interval_s
        if not (math.isfinite(interval) and 0.005 <= interval <= 1.0):
            raise ValueError("servo_output_interval_s: must be in [0.005, 1] s")
        if not 1 <= self.window <= 1000:
            raise ValueError("window: must be in 1..1000")


@dataclass(frozen=True)
class TelemetryConfig:
    """NAMED_VALUE_FLOAT period [s] (tracking errors, D_hat, solver and link health)."""

    period_s: float = 1.0
    """NAMED_VALUE_FLOAT period (errors, D_hat, solver and link health) [s]."""


@dataclass(frozen=True)
class WebConfig:
    """The web page (`rov_companion.web`), a process beside the daemon: none: no page.

    listen: HOST:PORT it serves on (0.0.0.0 reaches the whole vehicle network). token_file:
    the access token commands and uploads must carry (relative to the service file; created
    with a random token, mode 600, when missing). The page talks to the daemon at
    ground.endpoint, as the ground tools do.
    """

    listen: str | None = None
    """HOST:PORT the web page serves on (0.0.0.0 reaches the vehicle's network); null: no page."""
    token_file: str | None = None
    """The access token file commands and uploads must carry (relative to the service file; created
    with a random token, mode 600); required with listen."""


@dataclass(frozen=True)
class IdentifyConfig:
    """The `identify` section of the service file.

    output: the vehicle file the fit writes (relative to the service file; none: the
    identify command is refused). The bounds are those of `ExcitationLimits`; abort_factor:
    a speed or yaw rate this many times its limit stops the programme. pos_std_m,
    max_relative_std and min_explained: the fit's (`rov_companion.control.identify.fit`).
    """

    output: str | None = None
    """The vehicle file the identification fit writes, relative to the service file; null:
    `identify` is refused."""
    duration_s: float = 120.0
    """Length of the excitation programme [s]."""
    amplitude: tuple[float, float, float] = (30.0, 30.0, 1.5)
    """Peak wrench of the programme at scale 1: surge, sway [N], yaw [N m]; the programme
    scales it per axis between 0.05 and 2 to stay inside the speed, yaw-rate and distance
    bounds."""
    max_speed_m_s: float = 0.5
    """Speed bound of the programme [m/s]."""
    max_yaw_rate_rad_s: float = 1.2
    """Yaw-rate bound of the programme [rad/s]."""
    max_distance_m: float = 4.0
    """How far from the start the programme may take the vehicle [m]."""
    abort_factor: float = 1.5
    """A speed or yaw rate this many times its bound stops the programme."""
    pos_std_m: float = 0.01
    """Position noise the fit assumes [m]."""
    max_relative_std: float = 0.1
    """The fit is refused when a parameter's relative standard deviation exceeds this."""
    min_explained: float = 0.6
    """The fit is refused when on an axis (surge, sway, yaw) the model explains less than this
    share of the held-out segments' motion (`rov_companion.control.identify.explained_motion`)."""

    def __post_init__(self) -> None:
        self.limits()  # ValueError naming the key
        if not 0.0 <= self.min_explained < 1.0:
            raise ValueError("min_explained: must be in [0, 1)")
        if not self.abort_factor >= 1.0:
            raise ValueError("abort_factor: must be >= 1")
        if not self.pos_std_m > 0.0:
            raise ValueError("pos_std_m: must be > 0")
        if not 0.0 < self.max_relative_std <= 1.0:
            raise ValueError("max_relative_std: must be in (0, 1]")

    def limits(self) -> ExcitationLimits:
        return ExcitationLimits(
            duration_s=self.duration_s,
            amplitude=self.amplitude,
            max_speed_m_s=self.max_speed_m_s,
            max_yaw_rate_rad_s=self.max_yaw_rate_rad_s,
            max_distance_m=self.max_distance_m,
        )


@dataclass(frozen=True)
class CommissionConfig:
    """The `commission` section of the service file: where a commissioning stores its vehicle."""

    vehicle_file: str | None = None
    """The vehicle file a validated commissioning stores (`rov-companion commission`), relative to
    the service file; when it exists the daemon flies it at every start in place of `vehicle`
    (which stays the file to go back to: delete this one). It must be writable by the daemon
    (e.g. /var/lib/rov-companion/commissioned.yaml under systemd); null: a commissioning can
    validate a model but not store it."""


@dataclass(frozen=True)
class LogConfig:
    """Per-step CSV log (path relative to the service file's folder; none: no file), level."""

    csv_path: str | None = None
    """Per-step CSV log (reference, estimate, errors, D_hat, forces, PWM, solver, timings), relative
    to the service file; null: none."""
    level: Literal["debug", "info", "warning", "error"] = "info"
    """Log level of the JSON log lines on stderr."""


@dataclass(frozen=True)
class ServiceConfig:
    """The whole daemon's configuration."""

    vehicle: VehicleConfig
    """Required: the vehicle file, relative to the service file (or the vehicle mapping inline)."""
    autopilot: AutopilotConfig
    """Where the autopilot is and who it is."""
    identity: IdentityConfig = field(default_factory=IdentityConfig)
    """This service's MAVLink ids."""
    ground: GroundConfig = field(default_factory=GroundConfig)
    """The ground tools' link and who may command."""
    signing: SigningConfig = field(default_factory=SigningConfig)
    """MAVLink 2 signing."""
    setup: SetupConfig = field(default_factory=SetupConfig)
    """Vehicle set-up on connect: parameters, reboot, arming, mode."""
    loop: LoopConfig = field(default_factory=LoopConfig)
    """The control loop: controller, period, priority."""
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    """Limits that send the thrusters to neutral, and what happens when a lost link returns."""
    manual: ManualConfig = field(default_factory=ManualConfig)
    """Manual flight from the pilot's sticks, and the pilot's takeover."""
    guard: GuardConfig = field(default_factory=GuardConfig)
    """The loop guard: stops a loop that is not tracking (rov_companion/control/guard.py)."""
    margin: MarginConfig = field(default_factory=MarginConfig)
    """The loop's delay margin: computed at start-up and at each start; a loop outside it is
    refused."""
    identify: IdentifyConfig = field(default_factory=IdentifyConfig)
    """The identification programme and fit (`rov-companion identify`)."""
    commission: CommissionConfig = field(default_factory=CommissionConfig)
    """Where `rov-companion commission` stores the validated vehicle file."""
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    """The state estimator's noise model and acceptance limits."""
    compensation: CompensationParams = field(default_factory=CompensationParams)
    """Delay compensation for late position samples (pairing, prediction)."""
    delays: DelaysConfig = field(default_factory=DelaysConfig)
    """The transport and actuation latency the daemon measures (they feed the compensation)."""
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    """What to track before any upload, autostart and the end behaviour."""
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)
    """NAMED_VALUE_FLOAT telemetry."""
    web: WebConfig = field(default_factory=WebConfig)
    """The web page beside the daemon."""
    log: LogConfig = field(default_factory=LogConfig)
    """The per-step CSV log and the log level."""
    base_dir: str = "."
    """Set by the loader: the service file's folder, against which its paths are read (not written
    in the file)."""
    vehicle_file: str = ""
    """The vehicle file the service file names (set from it; "" for a vehicle given inline)."""
    vehicle_identified: str = ""
    """Where and when that file was identified ("from steps.csv on 2026-12-22 14:00 UTC", as
    its `rov-companion identify` header says); "" for a file not written by an identification."""

    def vehicle_description(self) -> str:
        """Which vehicle file the service flies and whether it was identified (said at start)."""
        name = Path(self.vehicle_file).name if self.vehicle_file else "inline in the service file"
        if self.vehicle_identified:
            return f"vehicle {name}: identified {self.vehicle_identified}"
        return f"vehicle {name}: not identified on this vehicle (its model as published/weighed)"

    @property
    def outputs(self) -> tuple[ThrusterOutput, ...]:
        return tuple(o.output() for o in self.vehicle.thrusters.outputs)

    def thrust_curve(self) -> ThrustCurve:
        return load_thrust_curve(self.vehicle.thrusters.curve, Path(self.base_dir))

    def signing_key(self) -> bytes | None:
        """The signing key (read from `signing.key_file`), None without one."""
        if self.signing.key_file is None:
            return None
        try:
            return load_key(self.resolve(self.signing.key_file))
        except SigningKeyError as exc:
            raise ConfigError("signing.key_file", str(exc)) from None

    def resolve(self, relative: str) -> Path:
        """A path named in the service file, relative to that file's folder."""
        p = Path(relative)
        return p if p.is_absolute() else Path(self.base_dir) / p


def load_thrust_curve(curve: str, base_dir: Path) -> ThrustCurve:
    if curve == "t200_16v":
        return ThrustCurve.t200_16v()
    p = Path(curve)
    return ThrustCurve.from_csv(p if p.is_absolute() else base_dir / p)
