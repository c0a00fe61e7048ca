"""The daemon's modes: starting (arming, the parameter re-read), tracking, holding, continuing,
and the identification programme (`rov_companion.daemon.identify_mode`).

A command's handler returns the COMMAND_ACK result and its text; stopping is
`rov_companion.daemon.safety`'s.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.control.identify import KnownRigidBody
from rov_companion.daemon import identify_mode
from rov_companion.daemon.config import ARDUSUB_MODES
from rov_companion.daemon.outputs import CoreOutput, Send
from rov_companion.daemon.state import ApplySession, CoreState
from rov_companion.ground.protocol import CMD_START, RECHECK_START_S, Mode
from rov_companion.mavlink.session_types import Phase, Severity
from rov_companion.trajectory.base import ReferencePoint, Trajectory, at_rest


class Modes:
    """Start, track, hold, continue, identify: the mode changes a command or the vehicle asks for.

    apply_session: sends what the vehicle session produced and acts on its events.
    """

    def __init__(self, s: CoreState, apply_session: ApplySession) -> None:
        self.s = s
        self._apply_session = apply_session

    def start(self, out: CoreOutput, now_s: float, *, identify: bool = False) -> tuple[int, str]:
        s = self.s
        if s.mode is Mode.STOPPING:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED, "stopping"
        refusal = self._identify_request(identify)
        if refusal:
            return mav.MAV_RESULT_DENIED, refusal
        if s.session.phase is Phase.REFUSED and s.session.alive:
            # The refusal may rest on a reading that is wrong no longer (a forged PARAM_VALUE,
            # a parameter put right since): read again, start if they are right now.
            self._apply_session(s.session.recheck(now_s), out)
            s.recheck_until_s = now_s + RECHECK_START_S
            return mav.MAV_RESULT_IN_PROGRESS, "reading the vehicle's parameters again"
        if not s.session.ready:
            why = s.session.refusal or f"vehicle {s.session.phase.value}"
            if not s.session.alive and s.session.phase.value != "waiting_heartbeat":
                why = "autopilot heartbeat lost"
            return mav.MAV_RESULT_TEMPORARILY_REJECTED, why
        last = s.last_pos_wall_s
        if last is None or now_s - last > s.stale_limit_s:
            age = "none yet" if last is None else f"last {now_s - last:.1f} s ago"
            return mav.MAV_RESULT_TEMPORARILY_REJECTED, f"no fresh position ({age})"
        refusal = s.margin.refusal(s.position_ages_s)
        if refusal and s.config.margin.on_outside == "refuse":
            return mav.MAV_RESULT_DENIED, refusal
        if refusal:
            s.say(out, Severity.WARNING, "margin", refusal)
        setup = s.config.setup
        if setup.mode_on_start is not None:
            wanted = ARDUSUB_MODES[setup.mode_on_start]
            if s.session.custom_mode != wanted:
                self._apply_session(s.session.request_mode(wanted, now_s), out)
        if setup.arm_on_start and not s.session.armed:
            # The arm command goes out after the next neutral override (`ControlLoop`).
            s.arm_pending = True
            s.start_deadline_s = now_s + s.config.safety.arm_timeout_s
            s.say(out, Severity.INFO, "arming", "arming the autopilot to start")
            return mav.MAV_RESULT_ACCEPTED, "arming"
        if not s.session.armed:
            return mav.MAV_RESULT_DENIED, "autopilot not armed (setup.arm_on_start is off)"
        self.begin_tracking(out, "start")
        return mav.MAV_RESULT_ACCEPTED, "tracking"

    def start_after_recheck(self, now_s: float, out: CoreOutput) -> None:
        """The start that asked for a re-read: goes ahead when the vehicle is ready, fails
        with the reason when it is refused again or not ready within RECHECK_START_S."""
        s = self.s
        deadline = s.recheck_until_s
        if deadline is None:
            return
        if s.mode is not Mode.IDLE or s.start_deadline_s is not None:
            self.end_recheck(out, mav.MAV_RESULT_FAILED, f"superseded ({s.mode.name.lower()})")
            return
        if s.session.ready:
            result, text = self.start(out, now_s)
            self.end_recheck(out, result, "" if result == mav.MAV_RESULT_ACCEPTED else text)
            return
        if s.session.phase is Phase.REFUSED or now_s > deadline:
            why = s.session.refusal or f"vehicle still {s.session.phase.value}"
            self.end_recheck(out, mav.MAV_RESULT_TEMPORARILY_REJECTED, why)

    def end_recheck(self, out: CoreOutput, result: int, why: str) -> None:
        """No start waits any more: the final COMMAND_ACK to the tool that asked (the reason
        first, as for any refused command). Nothing when no start waits."""
        s = self.s
        if s.recheck_until_s is None:
            return
        s.recheck_until_s = None
        reply, s.recheck_reply = s.recheck_reply, None
        if reply is None:
            if why:
                s.say(out, Severity.ERROR, "start_failed", f"start failed: {why}")
            return
        system_id, component_id, origin = reply
        if why:
            s.say(
                out,
                Severity.WARNING,
                "command_refused",
                f"command {CMD_START} refused: {why}",
                to=origin,
            )
        ack = mav.MAVLink_command_ack_message(CMD_START, result, 0, 0, system_id, component_id)
        out.sends.append(Send(ack, origin))
        s.log(out, "info", "command", f"command {CMD_START}: result {result}", result=result)

    # -- the identification programme (rov_companion.daemon.identify_mode) -----------------------

    def _identify_request(self, identify: bool) -> str:
        """A start (identify or track) asked for: why it cannot be, or ""."""
        s = self.s
        s.identify_run = None
        if not identify:
            return "" if s.trajectory is not None else "no trajectory loaded"
        if s.config.identify.output is None:
            return "identify.output not set: nowhere to write the vehicle file"
        if s.fit_job is not None:
            return "the last programme's fit is still running"
        controller = s.config.vehicle.controller
        s.identify_run = identify_mode.IdentifyRun(
            s.config.identify, controller.geometry, controller.rigid_body
        )
        return ""

    def _begin_identify(self, out: CoreOutput, why: str) -> None:
        s = self.s
        s.link_return = None
        s.fails = 0
        s.fault = False
        s.active_since_s = s.now_s
        s.traj_time_s = 0.0
        duration = s.config.identify.duration_s
        s.set_mode(out, Mode.IDENTIFYING, f"{why}; identification programme ({duration:g} s)")

    def end_identify(self, out: CoreOutput) -> None:
        """The mode ends (any stop): a run flown to its end goes to the fit, others are dropped."""
        s = self.s
        run, s.identify_run = s.identify_run, None
        c = s.config
        output = c.identify.output
        if run is None or not run.complete or output is None:
            return
        rb = c.vehicle.controller.rigid_body
        request = identify_mode.FitRequest(
            run.log(), c.vehicle.controller.geometry,
            KnownRigidBody(rb.mass_kg, rb.cg_body_m), identify_mode.vehicle_mapping(c.vehicle),
            str(c.resolve(output)), c.identify.pos_std_m, c.identify.max_relative_std,
            c.identify.min_explained,
        )  # fmt: skip
        s.fit_job = identify_mode.FitJob(request)
        s.say(out, Severity.NOTICE, "identify_fit", "identify: fitting the flown log")

    def poll_fit(self, out: CoreOutput) -> None:
        s = self.s
        job = s.fit_job
        report = job.poll() if job is not None else None
        if report is None:
            return
        s.fit_job = None
        severity = Severity.NOTICE if report.accepted else Severity.WARNING
        for text in report.texts:
            s.say(out, severity, "identify_result", text, accepted=report.accepted)

    # -- tracking and holding ------------------------------------------------------------------

    def begin_tracking(self, out: CoreOutput, why: str) -> None:
        if self.s.identify_run is not None:
            self._begin_identify(out, why)
            return
        traj = self.s.trajectory
        if traj is None:
            return
        self.engage(
            out, traj, 0.0, Mode.TRACKING, f"{why}; following {traj.name} ({traj.duration_s:g} s)"
        )

    def engage(
        self, out: CoreOutput, traj: Trajectory, traj_time_s: float, mode: Mode, why: str
    ) -> None:
        """Track (or hold) `traj` from trajectory time `traj_time_s` with a fresh controller."""
        s = self.s
        s.link_return = None
        s.active_traj = traj
        s.t0_ms = None
        s.traj_offset_s = s.traj_time_s = traj_time_s
        # The tick keeps its phase from the arming overrides: one override per state goes on.
        self._fresh_loop()
        s.set_mode(out, mode, why)

    def hold_at(self, out: CoreOutput, point: ReferencePoint, why: str) -> None:
        """Hold `point` with a fresh controller, from whatever was flown (hold here)."""
        s = self.s
        s.link_return = None
        s.active_traj = None
        s.hold_ref = s.last_ref = point
        s.t0_ms = None
        s.traj_offset_s = s.traj_time_s = 0.0
        self._fresh_loop()
        s.set_mode(out, Mode.HOLDING, why)

    def _fresh_loop(self) -> None:
        """A fresh controller, guard and compensator, no failures counted, active from now."""
        s = self.s
        s.fails = 0
        s.fault = False
        s.active_since_s = s.now_s
        s.controller.reset()
        s.guard.reset()
        s.compensator.restart()

    def hold(self, out: CoreOutput) -> tuple[int, str]:
        s = self.s
        if s.mode is Mode.HOLDING:
            return mav.MAV_RESULT_ACCEPTED, "holding"
        if s.mode is not Mode.TRACKING or s.last_ref is None:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED, "not tracking"
        s.hold_ref = at_rest(s.last_ref.eta)
        s.traj_offset_s = s.traj_time_s
        s.set_mode(out, Mode.HOLDING, f"hold command at t = {s.traj_time_s:.1f} s")
        return mav.MAV_RESULT_ACCEPTED, "holding"

    def continue_tracking(self, out: CoreOutput) -> tuple[int, str]:
        s = self.s
        traj = s.active_traj
        if s.mode is not Mode.HOLDING or traj is None:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED, "not holding"
        if s.traj_offset_s >= traj.duration_s:
            return mav.MAV_RESULT_DENIED, f"{traj.name} has ended"
        s.t0_ms = None
        s.set_mode(out, Mode.TRACKING, f"continue {traj.name} at t = {s.traj_offset_s:.1f} s")
        return mav.MAV_RESULT_ACCEPTED, "tracking"
