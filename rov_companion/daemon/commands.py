"""Commands and trajectory uploads from ground tools, on either link.

COMMAND_LONG to this component (start, identify, hold, hold here, continue, stop, status,
vehicle; see
`rov_companion.ground.protocol`) is answered with COMMAND_ACK; uploads use the mission protocol
(`rov_companion.mavlink.mission`) and are checked against this vehicle's limits. Both are accepted
only from `ground.allowed_system_ids` and, with a signing key, only when signed with it; a
refused frame or message changes nothing: it is counted and reported, the sender gets no answer.
"""

from __future__ import annotations

from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.daemon.config import ServiceConfig
from rov_companion.daemon.modes import Modes
from rov_companion.daemon.outputs import CoreOutput, Destination, Send
from rov_companion.daemon.safety import Safety
from rov_companion.daemon.state import CoreState
from rov_companion.ground.protocol import (
    CMD_HOLD,
    CMD_IDENTIFY,
    CMD_START,
    CMD_STATUS,
    CMD_STOP,
    CMD_VEHICLE,
    HOLD_HERE,
    Mode,
)
from rov_companion.mavlink.link import MavMessage
from rov_companion.mavlink.mission import MissionReceiver, status_texts
from rov_companion.mavlink.session_types import Severity
from rov_companion.mavlink.signing import RefusedFrame, SenderPolicy
from rov_companion.trajectory.sampled import SampledTrajectory
from rov_companion.trajectory.validate import FeasibilityLimits, validate_trajectory


def feasibility_limits(c: ServiceConfig) -> FeasibilityLimits:
    """What an uploaded trajectory is checked against: this vehicle's thrust limits and model."""
    cp = c.vehicle.controller
    return FeasibilityLimits(
        thrust_min_n=cp.mpc.thrust_min_n,
        thrust_max_n=cp.mpc.thrust_max_n,
        rigid_body=cp.rigid_body,
        geometry=cp.geometry,
    )


class GroundCommands:
    """The ground tools' side of the core: who may command, commands, uploads.

    status_text: the one-line status a CMD_STATUS request is answered with.
    vehicle: the `vehicle` command's handler (`rov_companion.daemon.vehicle_files`).
    """

    def __init__(
        self,
        s: CoreState,
        modes: Modes,
        safety: Safety,
        status_text: Callable[[], str],
        hold_here: Callable[[CoreOutput, float], tuple[int, str]],
        vehicle: Callable[[float, CoreOutput], tuple[int, str]],
    ) -> None:
        self.s = s
        self._vehicle = vehicle
        self._hold_here = hold_here
        self.modes = modes
        self.safety = safety
        self._status_text = status_text
        c = s.config
        self.mission = MissionReceiver(
            c.identity.system_id,
            c.identity.component_id,
            clock=lambda: s.now_s,
            validator=self._validate_upload,
        )
        self._mission_origin: Destination = "ground"
        self.senders = SenderPolicy(
            frozenset(c.ground.allowed_system_ids),
            require_signature=c.signing.key_file is not None,
        )

    def poll(self, out: CoreOutput) -> None:
        """The upload's retries and time-outs; a trajectory uploaded to its end is taken."""
        for m in self.mission.poll():
            out.sends.append(Send(m, self._mission_origin))
        self._take_upload(out)

    def _for_this_component(self, msg: MavMessage) -> bool:
        """A command or mission message the daemon would act on (see `_on_command`)."""
        own = self.s.config.identity
        target = (getattr(msg, "target_system", None), getattr(msg, "target_component", None))
        if target == (own.system_id, own.component_id):
            return True
        broadcast = 0 in target
        return broadcast and msg.get_type() == "COMMAND_LONG" and int(msg.command) == CMD_STOP

    def note_refusal(
        self, refused: RefusedFrame, origin: Destination, now_s: float, out: CoreOutput
    ) -> None:
        text = self.s.refusals.record(refused, origin, now_s)
        if text is not None:
            self.s.say(out, Severity.WARNING, "refused", text)

    def on_tool_message(
        self, msg: MavMessage, origin: Destination, now_s: float, out: CoreOutput
    ) -> None:
        kind = msg.get_type()
        if kind != "COMMAND_LONG" and not kind.startswith("MISSION_"):
            return
        if not self._for_this_component(msg):
            return
        refusal = self.senders.check(msg)
        if refusal is not None:
            self.note_refusal(RefusedFrame.of_message(msg, refusal), origin, now_s, out)
            return
        if kind == "COMMAND_LONG":
            self._on_command(msg, origin, now_s, out)
            return
        replies = self.mission.handle(msg)
        if replies:
            self._mission_origin = origin
        out.sends.extend(Send(m, origin) for m in replies)
        self._take_upload(out)

    def _on_command(
        self, msg: MavMessage, origin: Destination, now_s: float, out: CoreOutput
    ) -> None:
        s = self.s
        own = s.config.identity
        cmd = int(msg.command)
        broadcast = msg.target_system == 0 or msg.target_component == 0
        addressed = msg.target_system == own.system_id and msg.target_component == own.component_id
        if not addressed and not (cmd == CMD_STOP and broadcast):
            return
        text = ""
        if cmd in (CMD_START, CMD_IDENTIFY):
            result, text = self.modes.start(out, now_s, identify=cmd == CMD_IDENTIFY)
        elif cmd == CMD_HOLD:
            if msg.param1 == 1.0:
                result, text = self.modes.continue_tracking(out)
            elif msg.param1 == HOLD_HERE:
                result, text = self._hold_here(out, now_s)
            else:
                result, text = self.modes.hold(out)
        elif cmd == CMD_STOP:
            result, text = mav.MAV_RESULT_ACCEPTED, "stopping"
            self.modes.end_recheck(out, mav.MAV_RESULT_FAILED, "cancelled by a stop command")
            self.safety.cancel_link_return(out, "stop command")
            if s.mode is Mode.IDLE and s.start_deadline_s is None:
                text = "idle"
            else:
                self.safety.begin_stop(out, "stop command", now_s, fault=False)
        elif cmd == CMD_VEHICLE:
            result, text = self._vehicle(float(msg.param1), out)
        elif cmd == CMD_STATUS and msg.param1 == float(mav.MAVLINK_MSG_ID_STATUSTEXT):
            result = mav.MAV_RESULT_ACCEPTED
            s.text_id = s.text_id % 65535 + 1
            for m in status_texts(self._status_text(), s.text_id):
                m.severity = mav.MAV_SEVERITY_INFO
                out.sends.append(Send(m, origin))
        else:
            result = mav.MAV_RESULT_UNSUPPORTED
        if not addressed:
            return
        if result == mav.MAV_RESULT_IN_PROGRESS:
            s.recheck_reply = (msg.get_srcSystem(), msg.get_srcComponent(), origin)
        elif result != mav.MAV_RESULT_ACCEPTED and text:
            # Before the ACK: a tool that stops listening at the ACK has the reason already.
            s.say(
                out,
                Severity.WARNING,
                "command_refused",
                f"command {cmd} refused: {text}",
                to=origin,
            )
        out.sends.append(
            Send(
                mav.MAVLink_command_ack_message(
                    cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                ),
                origin,
            )
        )
        s.log(out, "info", "command", f"command {cmd}: result {result}", command=cmd, result=result)

    def _validate_upload(self, trajectory: SampledTrajectory) -> None:
        # The vehicle flown may have changed since (`vehicle load`): its limits.
        validate_trajectory(trajectory, feasibility_limits(self.s.config))

    def _take_upload(self, out: CoreOutput) -> None:
        s = self.s
        new = self.mission.take_completed()
        if new is None:
            return
        s.trajectory = new
        self.safety.cancel_link_return(out, f"trajectory {new.name} uploaded")
        when = "at the next start" if s.active else "on start"
        s.say(
            out,
            Severity.INFO,
            "trajectory",
            f"trajectory {new.name} loaded ({new.duration_s:g} s); used {when}",
        )
