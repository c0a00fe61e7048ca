"""The companion daemon's core: modes, the control loop on the vehicle's clock, safety paths,
telemetry, without I/O.

`ServiceCore` takes decoded messages and the passage of time and returns what to send, log and
record (`CoreOutput`); it never touches a socket or reads a clock. The asyncio shell around it
is `rov_companion.daemon.service`. The core composes one part per concern, over one shared
`CoreState`: `Modes` (start, track, hold, identify), `ControlLoop` (samples and the step),
`Safety` (stops, stale state, link loss), `GroundCommands` (commands and uploads),
`VehicleFiles` (the vehicle file flown, its validation flight) and `Telemetry`; here the
vehicle session's events are routed to them and the housekeeping is paced.

Modes (also the HEARTBEAT custom_mode of this component):

    0 idle      no overrides are sent
    1 tracking  one RC_CHANNELS_OVERRIDE per control period, following the trajectory
    2 holding   station keeping at the last reference point
    3 stopping  neutral (1500 us) for `safety.neutral_hold_s`, then the channels are released
    4 identifying  the identification programme (`rov_companion.daemon.identify_mode`)
    5 manual    the pilot's sticks (RC_CHANNELS) fly the horizontal thrusters
                (`rov_companion.daemon.manual`); a stick beyond the dead band while
                tracking, holding or identifying takes over at once

Every exit from tracking or holding goes through stopping: a stop command, the trajectory's end
(if so configured), SIGTERM / SIGINT, stale state (no fresh position for `safety.stale_periods`
periods, on the vehicle's clock or, when nothing arrives at all, the wall clock), a non-finite
state, repeated solver fallbacks, autopilot heartbeat loss and disarming. After a stop for a
lost link (stale state, heartbeat loss) the daemon stays idle, or holds or resumes once the
link is back, as `safety.on_link_return` says.

Commands and uploads, on either link, are accepted only from `ground.allowed_system_ids`
and, with a signing key, only when signed with it (`mavlink.signing`); with a key the daemon
signs all it sends. A refused frame or message changes nothing: it is counted (telemetry
`refused`) and reported in a STATUSTEXT at most every `REFUSAL_REPORT_S`; the sender gets
no answer.
"""

from __future__ import annotations

from concurrent.futures import Executor

from rov_companion.control.controllers import Controller
from rov_companion.control.estimator import StateEstimator
from rov_companion.daemon import identify_mode
from rov_companion.daemon.commands import GroundCommands, feasibility_limits
from rov_companion.daemon.config import ServiceConfig
from rov_companion.daemon.manual import Manual
from rov_companion.daemon.modes import Modes
from rov_companion.daemon.outputs import LOCKSTEP_ECHO_NAME, CoreOutput, Destination, Send
from rov_companion.daemon.safety import Safety
from rov_companion.daemon.state import CoreState
from rov_companion.daemon.step import ControlLoop
from rov_companion.daemon.telemetry import Telemetry
from rov_companion.daemon.vehicle_files import VehicleFiles
from rov_companion.ground.protocol import Mode
from rov_companion.mavlink.link import MavMessage
from rov_companion.mavlink.mission import MissionReceiver
from rov_companion.mavlink.session import VehicleSession
from rov_companion.mavlink.session_record import OutputsRecord
from rov_companion.mavlink.session_types import EventKind, SessionEvent, SessionOutput, Severity
from rov_companion.mavlink.signing import RefusedFrame
from rov_companion.trajectory.base import Trajectory
from rov_companion.trajectory.validate import validate_trajectory


class ServiceCore:
    """The daemon's logic, without I/O (see module docstring).

    Entry points: `on_autopilot(msg, rx_ns, now_s)`, `on_ground(msg, now_s)`,
    `tick(now_s)`, `request_shutdown(reason, now_s)`. `now_s` is a monotonic clock [s]
    used only for link supervision, retries and pacing neutral when the vehicle is silent;
    control runs on the vehicle's time_boot_ms.
    """

    def __init__(
        self,
        config: ServiceConfig,
        trajectory: Trajectory | None = None,
        margin_executor: Executor | None = None,
    ) -> None:
        """`margin_executor`: where the delay margin is computed while flying (the shell's
        thread; None: in the call, `rov_companion.daemon.margin_watch.MarginWatch`)."""
        s = self._s = CoreState(config, trajectory, margin_executor)
        self._modes = Modes(s, self._apply_session)
        self._safety = Safety(s, self._modes, self._apply_session)
        self._loop = ControlLoop(s, self._safety, self._apply_session)
        self._manual = Manual(s, self._modes, self._safety, self._apply_session)
        self._telemetry = Telemetry(s, lambda: self._manual.pilot_seen)
        self._vehicles = VehicleFiles(s)
        self._commands = GroundCommands(
            s, self._modes, self._safety, self._telemetry.status_text, self._manual.hold_here,
            self._vehicles.command,
        )  # fmt: skip
        self._autostart_pending = config.tracking.autostart

    # -- what the shell and the tests read -----------------------------------------------

    @property
    def config(self) -> ServiceConfig:
        return self._s.config

    @property
    def mode(self) -> Mode:
        return self._s.mode

    @property
    def trajectory(self) -> Trajectory | None:
        """The trajectory a start follows (the config's, or the last one uploaded)."""
        return self._s.trajectory

    @property
    def session(self) -> VehicleSession:
        return self._s.session

    @property
    def estimator(self) -> StateEstimator:
        return self._s.estimator

    @property
    def controller(self) -> Controller:
        return self._s.controller

    @controller.setter
    def controller(self, controller: Controller) -> None:
        self._s.controller = controller

    @property
    def mission(self) -> MissionReceiver:
        return self._commands.mission

    @property
    def channels(self) -> tuple[int, ...]:
        """The thrusters' RC channels, in output order."""
        return self._s.channels

    @property
    def finished(self) -> bool:
        """Stopped for a shutdown: the thrusters are neutral and the channels released."""
        return self._s.finished

    @property
    def stop_reason(self) -> str:
        return self._s.stop_reason

    @property
    def fit_job(self) -> identify_mode.FitJob | None:
        return self._s.fit_job

    @property
    def rx_errors(self) -> int:
        """MAVLink parse errors on the links (the shell counts them)."""
        return self._s.rx_errors

    @rx_errors.setter
    def rx_errors(self, count: int) -> None:
        self._s.rx_errors = count

    @property
    def shutting_down(self) -> bool:
        return self._s.shutdown

    def telemetry_values(self, now_s: float) -> dict[str, float]:
        """The NAMED_VALUE_FLOAT values (see TELEMETRY_NAMES)."""
        return self._telemetry.values(now_s)

    def status_text(self) -> str:
        """One line for `rov-companion status`."""
        return self._telemetry.status_text()

    # -- entry points ----------------------------------------------------------------------

    def on_autopilot(self, msg: MavMessage, rx_ns: int, now_s: float) -> CoreOutput:
        """A message from the autopilot link (the autopilot, or a GCS behind a router)."""
        s = self._s
        out = CoreOutput()
        s.now_s = now_s
        so = s.session.handle(msg, now_s)
        self._apply_session(so, out)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == s.target:
            kind = msg.get_type()
            if kind in ("LOCAL_POSITION_NED", "ATTITUDE") and not so.current:
                # Not of the autopilot's present boot, as its clock says: never used.
                s.other_boot += 1
                reason = so.sample.value if so.sample is not None else ""
                s.log(out, "warning", "sample_rejected", f"{kind} rejected: {reason}",
                      reason=reason)  # fmt: skip
            elif kind == "LOCAL_POSITION_NED":
                self._loop.on_position(msg, rx_ns, now_s, out)
                self._vehicles.after_step(out)
            elif kind == "ATTITUDE":
                self._loop.on_attitude(msg, rx_ns, now_s, out)
                self._vehicles.after_step(out)
            elif kind == "RC_CHANNELS":
                self._manual.on_rc_channels(msg, now_s, out)
            elif kind == "SERVO_OUTPUT_RAW" and so.current:
                s.delays.on_servo_output_raw(msg)
            elif kind == "TIMESYNC":
                s.delays.on_timesync(msg, now_s)
            elif kind == "NAMED_VALUE_INT" and str(msg.name).rstrip("\x00") == LOCKSTEP_ECHO_NAME:
                s.on_lockstep_state_end(out, int(msg.time_boot_ms))
        else:
            self._commands.on_tool_message(msg, "autopilot", now_s, out)
        return out

    def on_autopilot_link(self, now_s: float) -> CoreOutput:
        """The autopilot link (TCP) has connected: the first time, or again after a drop."""
        out = CoreOutput()
        self._s.now_s = now_s
        self._apply_session(self._s.session.link_up(now_s), out)
        return out

    def on_ground(self, msg: MavMessage, now_s: float) -> CoreOutput:
        """A message from the ground link (status, commands, uploads)."""
        out = CoreOutput()
        self._s.now_s = now_s
        self._commands.on_tool_message(msg, "ground", now_s, out)
        return out

    def on_refused(self, refused: RefusedFrame, origin: Destination, now_s: float) -> CoreOutput:
        """A frame a link's signing checks refused: counted and reported, nothing else."""
        out = CoreOutput()
        self._s.now_s = now_s
        self._commands.note_refusal(refused, origin, now_s, out)
        return out

    def request_shutdown(self, reason: str, now_s: float) -> CoreOutput:
        """SIGTERM / SIGINT: neutral, release, then `finished` (a fit under way is ended)."""
        s = self._s
        if s.fit_job is not None:
            s.fit_job.cancel()
            s.fit_job = None
        out = CoreOutput()
        s.now_s = now_s
        s.shutdown = True
        s.link_return = None
        if s.mode is not Mode.STOPPING:
            self._safety.begin_stop(out, reason, now_s, fault=False)
        return out

    def tick(self, now_s: float) -> CoreOutput:
        """Housekeeping on the monotonic clock; call it every few tens of milliseconds."""
        s = self._s
        out = CoreOutput()
        s.now_s = now_s
        self._apply_session(s.session.poll(now_s), out)
        self._commands.poll(out)
        refusals = s.refusals.poll(now_s)
        if refusals is not None:
            s.say(out, Severity.WARNING, "refused", refusals)
        self._telemetry.poll(now_s, out)
        if s.start_deadline_s is not None and now_s > s.start_deadline_s:
            s.start_deadline_s = None
            s.say(
                out,
                Severity.ERROR,
                "start_failed",
                f"start failed: not armed within {s.config.safety.arm_timeout_s:g} s",
            )
        if s.recheck_until_s is not None:
            self._modes.start_after_recheck(now_s, out)
        if self._autostart_pending and s.session.ready and s.mode is Mode.IDLE:
            # Once: after a stop, tracking starts again only on command.
            self._autostart_pending = False
            result, text = self._modes.start(out, now_s)
            s.log(out, "info", "autostart", f"autostart: {text}", result=result)
        if s.active:
            self._safety.check_wall_staleness(now_s, out)
        if s.active and s.mode is not Mode.IDENTIFYING:
            self._watch_margin(now_s, out)
        self._manual.tick(now_s, out)
        if s.link_return is not None and s.mode is Mode.IDLE:
            self._safety.try_link_return(now_s, out)
        if s.fit_job is not None:
            self._modes.poll_fit(out)
        if s.mode is not Mode.TRACKING:
            self._vehicles.report(out)
        if s.mode is Mode.STOPPING:
            self._safety.stopping(now_s, out)
        elif s.shutdown:
            s.finished = True
        return out

    def _watch_margin(self, now_s: float, out: CoreOutput) -> None:
        """A delay that grew while flying and took the loop outside its margin: stop (or warn)."""
        s = self._s
        why = s.margin.watch(now_s, s.position_ages_s)
        if not why:
            return
        if s.config.margin.on_outside == "refuse":
            self._safety.begin_stop(out, why, now_s, fault=True)
        else:
            s.say(out, Severity.WARNING, "margin", why)

    # -- the vehicle session's events ------------------------------------------------------

    def _apply_session(self, so: SessionOutput, out: CoreOutput) -> None:
        out.sends.extend(Send(m, "autopilot") for m in so.messages)
        for e in so.events:
            self._on_session_event(e, out)

    def _on_session_event(self, e: SessionEvent, out: CoreOutput) -> None:
        s = self._s
        s.say(out, e.severity, f"vehicle_{e.kind.value}", e.text)
        if e.kind is EventKind.LOCKED:
            # Said once an autopilot hears it: what the controller's model is, and its origin.
            c = s.config
            s.say(out, Severity.INFO, "vehicle_file", c.vehicle_description(), path=c.vehicle_file)
        now_s = s.now_s
        if e.kind is EventKind.ARMED and s.start_deadline_s is not None:
            s.start_deadline_s = None
            self._modes.begin_tracking(out, "armed")
        elif e.kind is EventKind.DISARMED:
            if s.start_deadline_s is not None:
                s.start_deadline_s = None
                s.say(out, Severity.ERROR, "start_failed", "start failed: autopilot disarmed")
            if s.active:
                self._safety.begin_stop(out, "autopilot disarmed", now_s, fault=True)
        elif e.kind is EventKind.HEARTBEAT_LOST:
            s.start_deadline_s = None
            if s.active:
                self._safety.begin_stop(
                    out, "autopilot heartbeat lost", now_s, fault=True, link_lost=True
                )
        elif e.kind in (EventKind.REFUSED, EventKind.REBOOTED) and s.active:
            self._safety.begin_stop(out, e.text, now_s, fault=True)
        if e.kind in (EventKind.REFUSED, EventKind.REBOOTED):
            self._safety.cancel_link_return(out, e.text)
        if e.kind is EventKind.REBOOTED:
            self._loop.forget_clock()
        if e.kind is EventKind.MODE_CHANGED:
            self._manual.on_autopilot_mode(s.session.custom_mode, now_s, out)
        if e.kind is EventKind.ORIGINALS:
            out.record = OutputsRecord(s.target, dict(s.session.originals))


def initial_trajectory(config: ServiceConfig) -> Trajectory | None:
    """The trajectory of the config file (shape or file), validated like an upload."""
    t = config.tracking
    traj: Trajectory | None = t.trajectory
    if t.trajectory_file is not None:
        from rov_companion.trajectory.files import load_trajectory

        traj = load_trajectory(config.resolve(t.trajectory_file))
    if traj is not None:
        validate_trajectory(traj, feasibility_limits(config))
    return traj
