"""The daemon's interface to ground tools, and the tools' side of it.

The daemon (`rov_companion.daemon.service`) and the ground tools (`rov-companion status`, `start`,
`hold`, `stop`, `upload`) share these definitions; the tools need nothing else of the daemon,
so they start without loading the controller.

Commands, COMMAND_LONG to the daemon's component, answered with COMMAND_ACK:

    start     MAV_CMD_MISSION_START (300)           track the loaded trajectory from its start
    hold      MAV_CMD_DO_PAUSE_CONTINUE (193), p1=0  hold at the present reference point
    hold-here MAV_CMD_DO_PAUSE_CONTINUE (193), p1=2  hold the present pose (also from manual)
    continue  MAV_CMD_DO_PAUSE_CONTINUE (193), p1=1  resume the trajectory where it was held
    stop      MAV_CMD_DO_FLIGHTTERMINATION (185), p1=1  neutral, release (also when broadcast)
    identify  MAV_CMD_USER_1 (31010)                fly the identification programme, then fit
    status    MAV_CMD_REQUEST_MESSAGE (512), p1=253  a STATUSTEXT summary in reply
    vehicle   MAV_CMD_USER_2 (31011), p1 = VEHICLE_*  the vehicle file the daemon flies:
              load the one its identification wrote, store it (commission.vehicle_file),
              go back to the one it started with, or ask whether it can commission

Telemetry: HEARTBEAT at 1 Hz (type ONBOARD_CONTROLLER, custom_mode = `Mode`), STATUSTEXT on
every change, NAMED_VALUE_FLOAT for each of `TELEMETRY_NAMES`.
"""

from __future__ import annotations

import asyncio
import enum
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.mavlink.link import MavlinkCodec, MavlinkLink, MavMessage, open_link
from rov_companion.mavlink.signing import LinkSigning

CMD_START = mav.MAV_CMD_MISSION_START
CMD_HOLD = mav.MAV_CMD_DO_PAUSE_CONTINUE
CMD_STOP = mav.MAV_CMD_DO_FLIGHTTERMINATION
CMD_STATUS = mav.MAV_CMD_REQUEST_MESSAGE
CMD_IDENTIFY = mav.MAV_CMD_USER_1
CMD_VEHICLE = mav.MAV_CMD_USER_2
# CMD_VEHICLE's param1 (`rov_companion.daemon.vehicle_files`).
VEHICLE_LOAD = 0.0  # load identify.output: checked, flown from the next start
VEHICLE_STORE = 1.0  # write the loaded file to commission.vehicle_file: flown at every start
VEHICLE_REVERT = 2.0  # fly the vehicle file the daemon started with again
VEHICLE_CHECK = 3.0  # accepted when a commissioning can run (idle, both files configured)
# CMD_HOLD's param1: 0 hold the reference, 1 continue, HOLD_HERE hold the present pose.
HOLD_HERE = 2.0
# How long a start waits for a refused vehicle's parameters to be read again and found
# right [s]; the reads take one retry period when answered, attempts x retry when not. The
# start's COMMAND_ACK is MAV_RESULT_IN_PROGRESS until then, and the final one follows.
RECHECK_START_S = 10.0
TELEMETRY_NAMES = (
    "mode",  # service mode (0 idle, 1 tracking, 2 holding, 3 stopping, 4 identifying, 5 manual)
    "pilot",  # 1 when the pilot's sticks (RC_CHANNELS) came within the stale limit
    "ready",  # 1 when the vehicle is set up and has a position estimate
    "traj_t",  # trajectory (or identification programme) time [s]
    "traj_dur",  # trajectory duration [s]
    "err_xy",  # horizontal position error [m]
    "err_x",  # x error [m]
    "err_y",  # y error [m]
    "err_yaw",  # yaw error [rad]
    "dhat_x",  # disturbance estimate, earth frame [m/s^2]
    "dhat_y",
    "dhat_yaw",  # [rad/s^2]
    "solve_ms",  # QP solve time of the last step [ms]
    "fails",  # consecutive solver fallbacks
    "fallbacks",  # solver fallbacks since start
    "state_age",  # age of the position sample at the last step (transport included) [ms]
    "pos_rate",  # position samples per second over the last steps [Hz]
    "transport",  # transport latency of what the autopilot sends, measured (TIMESYNC) [ms]
    "rtt",  # TIMESYNC round trip on the daemon's clock [ms]
    "actuation",  # override sent -> its pulses output, measured (SERVO_OUTPUT_RAW) [ms]
    "horizon",  # how far ahead the compensation predicts: transport + actuation [ms]
    "margin_ms",  # delay the loop still takes before it goes unstable [ms] (-1: not computed)
    "loop_dly",  # total loop delay the margin was computed for [ms] (-1: not computed)
    "mrg_act",  # actuation delay the margin was computed for [ms]
    "act_src",  # its source: 0 unmeasured, 1 measured, 2 margin.actuation_delay_s, 3 compensation
    "mrg_lag",  # thruster lag the margin was computed for [ms]
    "lag_src",  # its source: 0 unknown, 1 margin.thruster_lag_s, 2 vehicle file, 3 identified
    "hb_age",  # seconds since the autopilot's last heartbeat
    "rejects",  # state samples rejected since start
    "rx_errors",  # undecodable bytes on the links since start
    "refused",  # frames and messages refused by the signing and sender checks since start
    "ref_x",  # reference point of the last step, NED [m]
    "ref_y",
    "ref_yaw",  # [rad]
    "est_x",  # state estimate of the last step, NED [m]
    "est_y",
    "est_yaw",  # [rad]
)
# Sent to the ground link only, not towards the autopilot: four NAMED_VALUE_FLOAT more a
# second on that link took a lockstep SITL's flight out of step at its arming (the latency
# flight with the position 150 ms late, tests/integration/test_latency_flights.py).
GROUND_TELEMETRY_NAMES = frozenset({"mrg_act", "act_src", "mrg_lag", "lag_src"})

# Where the actuation delay the margin takes came from (telemetry `act_src` is the index): not
# measured yet and nothing set, measured, margin.actuation_delay_s, or (before the first
# measurement) compensation.actuation_latency_s (`rov_companion.daemon.margin_watch`).
ACTUATION_SOURCES = ("unmeasured", "measured", "margin_override", "compensation_setting")
# Where the thruster lag came from (telemetry `lag_src`): not known, margin.thruster_lag_s,
# the vehicle file's thrusters.lag_s written by hand, or by an identification.
LAG_SOURCES = ("unknown", "config", "vehicle_file", "identified")


class Mode(enum.IntEnum):
    """Service modes; the values are the HEARTBEAT custom_mode of this component."""

    IDLE = 0
    TRACKING = 1
    HOLDING = 2
    STOPPING = 3
    IDENTIFYING = 4
    MANUAL = 5


@dataclass(frozen=True)
class DaemonStatus:
    """What `rov-companion status` shows."""

    mode: str
    system_status: int
    values: dict[str, float]
    text: str


GROUND_TOOL_IDS = (255, mav.MAV_COMP_ID_MISSIONPLANNER)
CONTROL_COMMANDS: dict[str, tuple[int, float]] = {
    "start": (CMD_START, 0.0),
    "hold": (CMD_HOLD, 0.0),
    "continue": (CMD_HOLD, 1.0),
    "hold-here": (CMD_HOLD, HOLD_HERE),
    "stop": (CMD_STOP, 1.0),
    "identify": (CMD_IDENTIFY, 0.0),
    "vehicle-load": (CMD_VEHICLE, VEHICLE_LOAD),
    "vehicle-store": (CMD_VEHICLE, VEHICLE_STORE),
    "vehicle-revert": (CMD_VEHICLE, VEHICLE_REVERT),
    "vehicle-check": (CMD_VEHICLE, VEHICLE_CHECK),
}


# The link id a ground tool signs with (a stream of its own per tool component).
TOOL_LINK_ID = 0


def tool_signing(key: bytes | None) -> LinkSigning | None:
    """How a ground tool signs: with a key it signs and believes only signed answers."""
    return None if key is None else LinkSigning(key, TOOL_LINK_ID, require_signed=True)


async def _tool_link(
    endpoint: str, inbox: asyncio.Queue[MavMessage], signing_key: bytes | None
) -> MavlinkLink:
    return await open_link(
        endpoint,
        MavlinkCodec(*GROUND_TOOL_IDS, signing=tool_signing(signing_key)),
        lambda m, t: inbox.put_nowait(m),
    )


def signing_hint(signing_key: bytes | None) -> str:
    """Why a daemon may be silent to a ground tool, as far as signing goes."""
    return (
        "signed: does the daemon have the same key?"
        if signing_key is not None
        else "a daemon with a signing key ignores unsigned messages"
    )


async def control_command(
    endpoint: str,
    action: str,
    target: tuple[int, int] = (255, 191),
    timeout_s: float = 5.0,
    *,
    signing_key: bytes | None = None,
) -> tuple[bool, str]:
    """Send start / hold / continue / stop to the daemon and wait for its COMMAND_ACK.

    With `signing_key` the command is signed and only signed answers count. After a
    MAV_RESULT_IN_PROGRESS (a start that reads a refused vehicle's parameters again) the
    command is not sent again, and the final answer is awaited for RECHECK_START_S more.
    """
    command, param1 = CONTROL_COMMANDS[action]
    inbox: asyncio.Queue[MavMessage] = asyncio.Queue()
    link = await _tool_link(endpoint, inbox, signing_key)
    loop = asyncio.get_running_loop()
    try:
        end = loop.time() + timeout_s
        texts: dict[int, str] = {}
        refusal = ""
        in_progress = False
        while loop.time() < end:
            if not in_progress:
                link.send(
                    mav.MAVLink_command_long_message(*target, command, 0, param1, 0, 0, 0, 0, 0, 0)
                )
            resend_at = min(end, loop.time() + 0.5)
            while loop.time() < resend_at:
                try:
                    msg = await asyncio.wait_for(inbox.get(), resend_at - loop.time())
                except TimeoutError:
                    break
                if msg.get_type() == "STATUSTEXT":
                    # Reassemble MAVLink 2 chunks (same id); id 0 is a single-chunk text.
                    key = int(msg.id)
                    texts[key] = (texts.get(key, "") if key else "") + str(msg.text)
                    if "refused:" in texts[key]:
                        refusal = texts[key].split("refused: ", 1)[1]
                if msg.get_type() == "COMMAND_ACK" and int(msg.command) == command:
                    if int(msg.result) == mav.MAV_RESULT_IN_PROGRESS:
                        if not in_progress:
                            in_progress = True
                            end = max(end, loop.time() + RECHECK_START_S + 1.0)
                        continue
                    if int(msg.result) == mav.MAV_RESULT_ACCEPTED:
                        return True, f"{action}: accepted"
                    # The STATUSTEXT with the reason is sent just before the ACK.
                    entry = mav.enums["MAV_RESULT"].get(int(msg.result))
                    name = entry.name if entry is not None else f"result {msg.result}"
                    return False, f"{action}: {name}" + (f" ({refusal})" if refusal else "")
        return False, (
            f"{action}: no answer from the daemon at {endpoint} ({signing_hint(signing_key)})"
        )
    finally:
        await link.close()


async def read_status(
    endpoint: str,
    target: tuple[int, int] = (255, 191),
    timeout_s: float = 3.0,
    *,
    signing_key: bytes | None = None,
) -> DaemonStatus | None:
    """Collect the daemon's HEARTBEAT, NAMED_VALUE_FLOATs and status text; None if silent.

    With `signing_key` the request is signed and only signed messages count.
    """
    inbox: asyncio.Queue[MavMessage] = asyncio.Queue()
    link = await _tool_link(endpoint, inbox, signing_key)
    loop = asyncio.get_running_loop()
    heartbeat: MavMessage | None = None
    values: dict[str, float] = {}
    text = ""
    chunks: dict[int, list[str]] = {}
    try:
        end = loop.time() + timeout_s
        next_request = 0.0
        while loop.time() < end:
            if not text and loop.time() >= next_request:
                next_request = loop.time() + 0.5
                link.send(
                    mav.MAVLink_command_long_message(
                        *target, CMD_STATUS, 0, mav.MAVLINK_MSG_ID_STATUSTEXT, 0, 0, 0, 0, 0, 0
                    )
                )
            try:
                msg = await asyncio.wait_for(inbox.get(), 0.1)
            except TimeoutError:
                continue
            if (msg.get_srcSystem(), msg.get_srcComponent()) != target:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                heartbeat = msg
            elif kind == "NAMED_VALUE_FLOAT":
                values[str(msg.name)] = float(msg.value)
            elif kind == "STATUSTEXT":
                # MAVLink 2 chunks: same id, chunk_seq 0, 1, ...; a short chunk ends the text.
                piece = str(msg.text)
                if msg.id == 0:
                    if piece.startswith("mode="):
                        text = piece
                else:
                    parts = chunks.setdefault(int(msg.id), [])
                    if int(msg.chunk_seq) == len(parts):
                        parts.append(piece)
                    whole = "".join(parts)
                    if len(piece) < 50 and whole.startswith("mode="):
                        text = whole
            if heartbeat is not None and text and set(TELEMETRY_NAMES) <= set(values):
                break
        if heartbeat is None:
            return None
        mode = (
            Mode(int(heartbeat.custom_mode)).name.lower()
            if heartbeat.custom_mode < len(Mode)
            else "?"
        )
        return DaemonStatus(mode, int(heartbeat.system_status), values, text)
    finally:
        await link.close()
