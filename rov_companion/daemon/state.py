"""The state the daemon core's concerns share, and how they tell the operator.

`CoreState` holds the vehicle's collaborators (session, estimator, controller, guard,
compensation), the mode and what is being flown, and the helpers every concern uses to log,
send a STATUSTEXT, change mode and send an override. It does no I/O and reads no clock: `now_s`
is the monotonic time [s] of the call into the core that is under way.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any

from rov_companion.control.controllers import Controller, make_controller
from rov_companion.control.delay import DelayCompensator
from rov_companion.control.estimator import StateEstimator
from rov_companion.control.guard import LoopGuard
from rov_companion.control.model import HorizontalModel
from rov_companion.daemon import identify_mode
from rov_companion.daemon.config import ServiceConfig
from rov_companion.daemon.delays import DelayMeter, horizon_ms
from rov_companion.daemon.margin_watch import MarginWatch
from rov_companion.daemon.outputs import (
    LOCKSTEP_WAIT_NAME,
    CoreOutput,
    Destination,
    LogLine,
    Send,
    StepRecord,
    lockstep_echo_message,
    override_message,
)
from rov_companion.ground.protocol import Mode
from rov_companion.mavlink.mission import status_texts
from rov_companion.mavlink.session import VehicleSession
from rov_companion.mavlink.session_types import Passthrough, SessionConfig, SessionOutput, Severity
from rov_companion.mavlink.signing import RefusalReport
from rov_companion.trajectory.base import ReferencePoint, Trajectory

# The margin reads the median of this many position ages (one sample's jitter moves it little).
POSITION_AGES = 20
# At most one STATUSTEXT about refused frames per this many seconds: a flood costs one text.
REFUSAL_REPORT_S = 5.0

# Sends what the vehicle session produced and acts on its events (`ServiceCore`).
ApplySession = Callable[[SessionOutput, CoreOutput], None]

_SEVERITY_LEVEL = {
    Severity.CRITICAL: "critical",
    Severity.ERROR: "error",
    Severity.WARNING: "warning",
    Severity.NOTICE: "info",
    Severity.INFO: "info",
}


def make_compensator(c: ServiceConfig, controller: Controller) -> DelayCompensator:
    """The delay compensation the configuration asks for (the paired observer for DOBMPC)."""
    cp = c.vehicle.controller
    return DelayCompensator(
        HorizontalModel(cp.rigid_body, cp.geometry),
        c.estimator,
        c.compensation,
        cp.observer if getattr(controller, "observer", None) is not None else None,
    )


def _session_config(c: ServiceConfig) -> SessionConfig:
    return SessionConfig(
        passthrough=tuple(
            Passthrough(o.servo_output, o.rc_channel) for o in c.vehicle.thrusters.outputs
        ),
        gcs_system_id=c.identity.system_id,
        target_system=c.autopilot.system_id,
        target_component=c.autopilot.component_id,
        state_interval_s=c.loop.period_s,
        servo_output_interval_s=c.delays.servo_output_interval_s,
        set_params=c.setup.set_params,
        allow_reboot=c.setup.allow_reboot,
        rc_override_time_s=c.setup.rc_override_time_s,
        max_rc_override_time_s=c.setup.max_rc_override_time_s,
        heartbeat_timeout_s=c.safety.heartbeat_timeout_s,
        retry_s=c.setup.retry_s,
        attempts=c.setup.attempts,
        position_report_s=c.setup.position_report_s,
    )


@dataclass(frozen=True)
class LinkReturn:
    """What a stop for a lost link interrupted, to take up again when the link returns.

    lost_s: when the stop began (monotonic) [s]; traj_time_s: trajectory time reached [s];
    hold_ref: the point to hold (where tracking stopped, or the hold that was flown).
    """

    lost_s: float
    trajectory: Trajectory
    traj_time_s: float
    hold_ref: ReferencePoint
    was_holding: bool


class CoreState:
    """The collaborators and the state shared by the core's concerns (see module docstring)."""

    def __init__(
        self,
        config: ServiceConfig,
        trajectory: Trajectory | None,
        margin_executor: Executor | None = None,
    ) -> None:
        """`margin_executor`: where the margin is computed while flying (`MarginWatch`)."""
        c = config
        self.margin_executor = margin_executor
        self.outputs = c.outputs
        self.channels = tuple(o.rc_channel for o in self.outputs)
        self.delays = DelayMeter(
            tuple(Passthrough(o.servo_output, o.rc_channel) for o in c.vehicle.thrusters.outputs),
            c.delays.timesync_period_s,
            c.delays.window,
            # Three SERVO_OUTPUT_RAW intervals: one lost message still times an override.
            max_bracket_ms=3000.0 * c.delays.servo_output_interval_s,
            local_clock_is_vehicle_time=not c.loop.lockstep_echo,
        )
        # The config, thrust curve, controller, guard, compensation and the loop's delay margin
        # (computed there, off the control step, from what `delays` measures).
        self.use_vehicle(c)
        self.estimator = StateEstimator(c.estimator)
        # The positions' ages on arrival, on the vehicle's clock [s] (`ControlLoop.on_position`).
        self.position_ages_s: deque[float] = deque(maxlen=POSITION_AGES)
        self.session = VehicleSession(_session_config(c))
        self.now_s = 0.0
        # The newest state an override named (`loop.lockstep_echo`), [time_boot_ms].
        self.answered_ms: int | None = None
        self.trajectory: Trajectory | None = trajectory
        self.mode = Mode.IDLE
        self.finished = False
        self.stop_reason = ""
        # Without a fresh position this long [s], the state is stale: stale_periods periods, or
        # the age a position may have (estimator.max_age_ms: a slow, late source) if longer.
        self.stale_limit_s = max(c.safety.stale_periods * c.loop.period_s,
                                 c.estimator.max_age_ms * 1e-3)  # fmt: skip
        # What is flown: the trajectory, where its time started on the vehicle's clock, the
        # trajectory time reached [s], the point held, the last reference used.
        self.active_traj: Trajectory | None = None
        self.t0_ms: int | None = None
        self.traj_offset_s = 0.0
        self.traj_time_s = 0.0
        self.hold_ref: ReferencePoint | None = None
        self.last_ref: ReferencePoint | None = None
        self.last_pos_wall_s: float | None = None
        self.active_since_s = 0.0
        self.fails = 0
        self.fallbacks = 0
        self.last_step: StepRecord | None = None
        self.start_deadline_s: float | None = None
        self.recheck_until_s: float | None = None
        # The tool whose start waits for the re-read: its final COMMAND_ACK goes there.
        self.recheck_reply: tuple[int, int, Destination] | None = None
        self.shutdown = False
        self.fault = False
        self.text_id = 0
        self.link_return: LinkReturn | None = None
        self.arm_pending = False
        self.fresh_since_s: float | None = None
        self.rx_errors = 0
        # Samples the session found not of the autopilot's present boot (held, late).
        self.other_boot = 0
        self.refusals = RefusalReport(REFUSAL_REPORT_S)
        # The identification programme (`rov_companion.daemon.identify_mode`): the run asked for or
        # flying, and the fit of a run flown to its end.
        self.identify_run: identify_mode.IdentifyRun | None = None
        self.fit_job: identify_mode.FitJob | None = None

    def use_vehicle(self, config: ServiceConfig) -> None:
        """Fly `config` (another vehicle file, the same outputs) from the next start: its
        controller, guard, thrust curve and compensation replace the present ones. Only while
        idle (`rov_companion.daemon.vehicle_files` refuses otherwise)."""
        self.config = c = config
        self.curve = c.thrust_curve()
        self.controller = make_controller(c.loop.controller, c.vehicle.controller)
        mpc = c.vehicle.controller.mpc
        self.guard = LoopGuard(
            c.guard,
            thrust_min_n=mpc.thrust_min_n,
            thrust_max_n=mpc.thrust_max_n,
            period_s=c.loop.period_s,
        )
        self.compensator = make_compensator(c, self.controller)
        # The vehicle's thruster lag and model enter the margin: computed again for it.
        self.margin = MarginWatch(c, self.delays, self.margin_executor)

    @property
    def active(self) -> bool:
        return self.mode in (Mode.TRACKING, Mode.HOLDING, Mode.IDENTIFYING)

    @property
    def target(self) -> tuple[int, int]:
        return self.config.autopilot.system_id, self.config.autopilot.component_id

    def log(self, out: CoreOutput, level: str, event: str, text: str, **fields: Any) -> None:
        out.logs.append(LogLine(level, event, text, tuple(fields.items())))

    def say(
        self,
        out: CoreOutput,
        severity: Severity,
        event: str,
        text: str,
        to: Destination = "both",
        **fields: Any,
    ) -> None:
        """Tell the operator: a STATUSTEXT (ground stations) and a log line (journald)."""
        self.log(out, _SEVERITY_LEVEL[severity], event, text, **fields)
        self.text_id = self.text_id % 65535 + 1
        for m in status_texts(text, self.text_id):
            m.severity = int(severity)
            out.sends.append(Send(m, to))

    def set_mode(self, out: CoreOutput, mode: Mode, why: str) -> None:
        if mode is self.mode:
            return
        old = self.mode
        self.mode = mode
        severity = Severity.WARNING if self.fault and mode is Mode.STOPPING else Severity.NOTICE
        self.say(
            out, severity, "mode", f"mode {mode.name.lower()}: {why}", previous=old.name.lower()
        )

    def echo_answered_state(self, out: CoreOutput, time_boot_ms: int) -> None:
        """With `loop.lockstep_echo`: the next override answers the state at `time_boot_ms`."""
        if self.config.loop.lockstep_echo:
            self.answered_ms = time_boot_ms
            out.sends.append(Send(lockstep_echo_message(time_boot_ms), "autopilot"))

    def on_lockstep_state_end(self, out: CoreOutput, time_boot_ms: int) -> None:
        """With `loop.lockstep_echo`: the simulator's state at `time_boot_ms` is all in. Not
        answered by a step (the loop waits for a later sample: a late position), it is
        answered with a wait, so the simulator steps on the outputs as they are at once
        rather than after its wall-clock time-out (`sitl.lockstep` rule 5)."""
        if not self.config.loop.lockstep_echo:
            return
        if self.answered_ms == time_boot_ms:
            return
        wait = lockstep_echo_message(time_boot_ms, LOCKSTEP_WAIT_NAME)
        out.sends.append(Send(wait, "autopilot"))

    def send_override(self, out: CoreOutput, pwm: Mapping[int, int]) -> None:
        target_system, target_component = self.target
        out.sends.append(Send(override_message(target_system, target_component, pwm), "autopilot"))
        self.delays.on_override(pwm, self.now_s)

    def latency_ms(self) -> int:
        """How far ahead of the newest stamp a force sent now acts [ms]: the transport latency
        measured plus the actuation latency (`compensation.actuation_latency_s`, or measured),
        within [0, MAX_HORIZON_MS] (`daemon.delays.horizon_ms`)."""
        d = self.delays
        fixed_s = self.config.compensation.actuation_latency_s
        return horizon_ms(d.transport_ms, d.actuation_ms, fixed_s)
