"""The vehicle session's vocabulary: its configuration, phases, events and outputs.

`rov_companion.mavlink.session` is the state machine that uses them; the service, the
preflight check and the probe use the names and constants (SERVOn_FUNCTION values, the
GCS id parameter) to speak of the vehicle's set-up the same way.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav
from pymavlink.dialects.v20.ardupilotmega import MAVLink_message as MavMessage

from rov_companion.mavlink.boot import Verdict

# SERVOn_FUNCTION values: RCIN1..RCIN16 passthrough are 51..66 (ArduPilot SRV_Channel).
RCIN_FUNCTION_BASE = 50
MOTOR_FUNCTION_BASE = 32
MSG_ID_ATTITUDE = mav.MAVLINK_MSG_ID_ATTITUDE
MSG_ID_LOCAL_POSITION_NED = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_ID_RC_CHANNELS = mav.MAVLINK_MSG_ID_RC_CHANNELS
MSG_ID_SERVO_OUTPUT_RAW = mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW
# Messages stamped with the autopilot's time_boot_ms that the session follows.
TIMED_MESSAGES = ("ATTITUDE", "LOCAL_POSITION_NED", "SYSTEM_TIME", "GLOBAL_POSITION_INT")
# ArduSub renamed SYSID_MYGCS to MAV_GCS_SYSID (4.7); older firmware answers the old name.
GCS_SYSID_PARAMS = ("MAV_GCS_SYSID", "SYSID_MYGCS")
# The pilot's joystick gain at start-up (ArduSub scales the sticks' RC overrides with it).
JS_GAIN_PARAM = "JS_GAIN_DEFAULT"


def function_name(value: int) -> str:
    """Readable SERVOn_FUNCTION value (for messages to the operator)."""
    if RCIN_FUNCTION_BASE < value <= RCIN_FUNCTION_BASE + 16:
        return f"RCIN{value - RCIN_FUNCTION_BASE}"
    if MOTOR_FUNCTION_BASE < value <= MOTOR_FUNCTION_BASE + 8:
        return f"Motor{value - MOTOR_FUNCTION_BASE}"
    return {0: "Disabled", 1: "RCPassThru"}.get(value, f"function {value}")


class Phase(enum.Enum):
    """Where the session is in its set-up."""

    WAITING_HEARTBEAT = "waiting_heartbeat"
    CONFIGURING = "configuring"
    REBOOTING = "rebooting"
    WAITING_POSITION = "waiting_position"
    READY = "ready"
    REFUSED = "refused"


@dataclass(frozen=True)
class Passthrough:
    """One thruster output: SERVO<servo_output>_FUNCTION must be RCIN<rc_channel>."""

    servo_output: int
    rc_channel: int

    @property
    def param_id(self) -> str:
        return f"SERVO{self.servo_output}_FUNCTION"

    @property
    def function(self) -> int:
        return RCIN_FUNCTION_BASE + self.rc_channel


@dataclass(frozen=True)
class SessionConfig:
    """How the session sets the vehicle up.

    `state_interval_s` is the period requested for ATTITUDE and LOCAL_POSITION_NED,
    `servo_output_interval_s` the one for SERVO_OUTPUT_RAW (the actuation latency's timing).
    `rc_override_time_s`: the value to write when `set_params` is on (None: leave it).
    RC_OVERRIDE_TIME above `max_rc_override_time_s`, or -1 (never), draws a warning.
    `gcs_system_id` is the id this service sends as; ArduSub's MAV_GCS_SYSID must equal it.
    """

    passthrough: tuple[Passthrough, ...]
    gcs_system_id: int = 255
    target_system: int = 1
    target_component: int = 1
    state_interval_s: float = 0.1
    servo_output_interval_s: float = 0.02
    set_params: bool = False
    allow_reboot: bool = False
    rc_override_time_s: float | None = None
    max_rc_override_time_s: float = 1.0
    heartbeat_timeout_s: float = 3.0
    retry_s: float = 1.0
    attempts: int = 5
    reboot_timeout_s: float = 60.0
    reboot_retry_s: float = 5.0
    reboot_gap_s: float = 1.5
    position_report_s: float = 10.0
    stream_quiet_s: float = 3.0


class Severity(enum.IntEnum):
    """MAV_SEVERITY values, for STATUSTEXT and log levels."""

    CRITICAL = mav.MAV_SEVERITY_CRITICAL
    ERROR = mav.MAV_SEVERITY_ERROR
    WARNING = mav.MAV_SEVERITY_WARNING
    NOTICE = mav.MAV_SEVERITY_NOTICE
    INFO = mav.MAV_SEVERITY_INFO


class EventKind(enum.Enum):
    LOCKED = "locked"
    RATES = "rates"
    PARAM = "param"
    WARNING = "warning"
    REFUSED = "refused"
    REBOOT = "reboot"
    REBOOTED = "rebooted"
    WAITING_POSITION = "waiting_position"
    READY = "ready"
    HEARTBEAT_LOST = "heartbeat_lost"
    HEARTBEAT_BACK = "heartbeat_back"
    ARMED = "armed"
    DISARMED = "disarmed"
    COMMAND_FAILED = "command_failed"
    # The output functions about to be changed (`VehicleSession.originals`): record them.
    ORIGINALS = "originals"
    # The autopilot's flight mode (HEARTBEAT custom_mode) changed; `custom_mode` is the new one.
    MODE_CHANGED = "mode_changed"


@dataclass(frozen=True)
class SessionEvent:
    """Something the operator should hear about."""

    kind: EventKind
    text: str
    severity: Severity = Severity.INFO


@dataclass(frozen=True)
class SessionOutput:
    """What one `handle` / `poll` call produced.

    `sample` is the boot clock's verdict on a timed message (None for any other): HELD (its
    clock stepped back: late, or a restart not yet confirmed) and LATE (from the boot before)
    are not of the autopilot's present boot, and not to be used (`current` is False).
    """

    messages: tuple[MavMessage, ...] = ()
    events: tuple[SessionEvent, ...] = ()
    sample: Verdict | None = None

    @property
    def current(self) -> bool:
        return self.sample not in (Verdict.HELD, Verdict.LATE)
