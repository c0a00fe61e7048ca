"""What the daemon's core hands its shell: messages to send, log lines, the step's record.

Also the RC_CHANNELS_OVERRIDE messages every path of the daemon ends with (neutral, then the
channels released), shared by the core and by `rov-companion neutral`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.control.controllers import ControlStep
from rov_companion.control.estimator import EstimatedState
from rov_companion.control.thrusters import PWM_NEUTRAL_US
from rov_companion.mavlink.link import MavMessage
from rov_companion.mavlink.session_record import OutputsRecord
from rov_companion.trajectory.base import ReferencePoint

UINT16_MAX = 65535
# RC_CHANNELS_OVERRIDE, MAVLink 2 extension channels 9-18: 0 ignores the field, this releases it.
RC_RELEASE_EXT = UINT16_MAX - 1
RELEASE_REPEATS = 3
Destination = Literal["autopilot", "ground", "both"]


@dataclass(frozen=True)
class Send:
    """A message for one link (or both)."""

    msg: MavMessage
    to: Destination


@dataclass(frozen=True)
class LogLine:
    """A structured log record (one JSON line on stderr)."""

    level: str
    event: str
    text: str
    fields: tuple[tuple[str, float | int | str | bool], ...] = ()


@dataclass(frozen=True)
class StepRecord:
    """One control step, as written to the CSV log (units in the column names)."""

    time_boot_ms: int
    traj_time_s: float
    mode: str
    reference: ReferencePoint
    estimate: EstimatedState
    step: ControlStep
    pwm_us: tuple[int, ...]
    rx_ns: int
    # The delays measured at the step [ms] (-1: none yet) and the compensation's horizon.
    transport_ms: float = -1.0
    actuation_ms: float = -1.0
    horizon_ms: int = 0


@dataclass
class CoreOutput:
    """Everything one call into the core produced."""

    sends: list[Send] = field(default_factory=list)
    logs: list[LogLine] = field(default_factory=list)
    step: StepRecord | None = None
    # ArduSub's output functions before the set-up changed them: the shell writes them to
    # `setup.record_file` before it sends anything of this output.
    record: OutputsRecord | None = None


def override_message(
    target_system: int, target_component: int, pwm_by_channel: Mapping[int, int]
) -> MavMessage:
    """RC_CHANNELS_OVERRIDE setting channels 9-18 from {rc_channel: pwm_us}; others ignored."""
    ext = [pwm_by_channel.get(ch, 0) for ch in range(9, 19)]
    return mav.MAVLink_rc_channels_override_message(
        target_system, target_component, *([UINT16_MAX] * 8), *ext
    )


# NAMED_VALUE_INT sent just before an override by `loop.lockstep_echo`: its time_boot_ms is the
# state the override answers (sitl.server reads it; ArduSub ignores it). Of value
# LOCKSTEP_HANDLED, last of a call that handled a state and sent no override on it.
LOCKSTEP_ECHO_NAME = "LOCKSTEP"
LOCKSTEP_HANDLED = 1


def lockstep_echo_message(time_boot_ms: int, handled: bool = False) -> MavMessage:
    """The NAMED_VALUE_INT naming the state [time_boot_ms] the next override answers, or
    (`handled`) a state handled with no override on it."""
    return mav.MAVLink_named_value_int_message(
        time_boot_ms & 0xFFFFFFFF, LOCKSTEP_ECHO_NAME.encode(), LOCKSTEP_HANDLED if handled else 0
    )


def neutral_pwm(channels: tuple[int, ...]) -> dict[int, int]:
    return {ch: PWM_NEUTRAL_US for ch in channels}


def release_pwm(channels: tuple[int, ...]) -> dict[int, int]:
    return {ch: RC_RELEASE_EXT for ch in channels}
