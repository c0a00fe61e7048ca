"""RC overrides and what the servo outputs send: the mixer, passthrough and held pulses.

RC_CHANNELS_OVERRIDE and MANUAL_CONTROL set the RC input channels (each override lapses
RC_OVERRIDE_TIME after it was set, evaluated when read); the outputs follow their
SERVOn_FUNCTION: a motor of the vectored mixer, an RC input passed through, or a pulse held
by MAV_CMD_DO_SET_SERVO. The output roles are those read at boot.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.dialects.v20.ardupilotmega import MAVLink_message as Message

from sitl.autopilot.clock import us
from sitl.autopilot.frame import MIX_CHANNELS, PWM_NEUTRAL_US, PWM_RANGE_US, VECTORED_MIX
from sitl.autopilot.messages import CommandResult, statustext
from sitl.autopilot.modes import MODES, Modes
from sitl.autopilot.motor_test import MotorTest
from sitl.autopilot.params import (
    FUNCTION_MOTOR1,
    FUNCTION_MOTOR8,
    FUNCTION_RC_PASSTHRU,
    FUNCTION_RCIN1,
    FUNCTION_RCIN16,
    NUM_OUTPUTS,
    Parameters,
)

NUM_RC_CHANNELS: Final = 16
OVERRIDE_IGNORE: Final = 65535
_OVERRIDE_RELEASE_EXT: Final = 65534

# MAV_CMD_DO_SET_SERVO is accepted only on these functions (ServoRelayEvents::do_set_servo).
_SERVO_SETTABLE: Final = frozenset({0, 1, 22, 23, *range(FUNCTION_RCIN1, FUNCTION_RCIN16 + 1)})
_HELD_FUNCTIONS: Final = frozenset({0, 22, 23})


@dataclass
class _Override:
    value_us: int
    set_us: int


def _is_motor(function: int) -> bool:
    return FUNCTION_MOTOR1 <= function <= FUNCTION_MOTOR8


class RcInputs:
    """The RC input channels as overridden from the GCS since the last boot."""

    def __init__(self, params: Parameters) -> None:
        self._params = params
        self._overrides: list[_Override | None] = [None] * NUM_RC_CHANNELS

    def set_override(self, channel: int, value_us: int, now_us: int) -> None:
        if 1 <= channel <= NUM_RC_CHANNELS:
            self._overrides[channel - 1] = _Override(value_us, now_us)

    def rc_in_us(self, channel: int, now_us: int) -> int:
        """RC input channel value (1-based) as the autopilot sees it: active override or 0."""
        override = self._overrides[channel - 1]
        if override is None or override.value_us == 0:
            return 0
        timeout_s = self._params["RC_OVERRIDE_TIME"]
        if timeout_s < 0.0:
            return override.value_us
        if timeout_s == 0.0 or now_us - override.set_us >= us(timeout_s):
            return 0
        return override.value_us

    def on_rc_override(self, msg: Message, now_us: int, mavlink2: bool) -> None:
        """RC_CHANNELS_OVERRIDE from the GCS."""
        for channel in range(1, 9):
            value = int(getattr(msg, f"chan{channel}_raw"))
            if value != OVERRIDE_IGNORE:
                self.set_override(channel, value, now_us)
        # A MAVLink 1 frame has no room for channels 9-18 (pymavlink would still decode a
        # full-length payload from one, so the frame version is checked here).
        if mavlink2:
            for channel in range(9, 19):
                value = int(getattr(msg, f"chan{channel}_raw"))
                if value in (0, OVERRIDE_IGNORE):
                    continue
                self.set_override(channel, 0 if value == _OVERRIDE_RELEASE_EXT else value, now_us)

    def on_manual_control(self, msg: Message, now_us: int) -> None:
        """MANUAL_CONTROL from the GCS: channels 1-8, as ArduSub's joystick handling sets them.

        `Sub::transform_manual_control_to_rc_override`: forward (x), lateral (y) and yaw (r)
        are 1500 + 0.4 gain stick, throttle (z, 0..1000) 1500 + 0.8 gain (z - 500), the gain
        JS_GAIN_DEFAULT kept within JS_GAIN_MIN..JS_GAIN_MAX; pitch and roll neutral, camera
        pan released, tilt centred. Lights and the video switch are not RC channels.
        """
        low = self._params["JS_GAIN_MIN"]
        high = max(low, self._params["JS_GAIN_MAX"])
        gain = max(low, min(high, self._params["JS_GAIN_DEFAULT"]))
        rpy_scale = 0.4 * gain
        throttle_scale = 0.8 * gain
        throttle_base = PWM_NEUTRAL_US - 500.0 * throttle_scale

        def clamp(pwm: float) -> int:
            return int(max(1100.0, min(1900.0, pwm)))

        channels = (
            PWM_NEUTRAL_US,
            PWM_NEUTRAL_US,
            clamp(msg.z * throttle_scale + throttle_base),
            clamp(msg.r * rpy_scale + PWM_NEUTRAL_US),
            clamp(msg.x * rpy_scale + PWM_NEUTRAL_US),
            clamp(msg.y * rpy_scale + PWM_NEUTRAL_US),
            0,
            PWM_NEUTRAL_US,
        )
        for channel, value in enumerate(channels, start=1):
            self.set_override(channel, value, now_us)


class ServoOutputs:
    """Outputs 1..16 with the roles read at boot and the pulses held by DO_SET_SERVO."""

    def __init__(
        self, params: Parameters, rc: RcInputs, modes: Modes, motor_test: MotorTest
    ) -> None:
        self._params = params
        self._rc = rc
        self._modes = modes
        self._motor_test = motor_test
        self._boot_functions = tuple(params.function(n) for n in range(1, NUM_OUTPUTS + 1))
        self._servo_hold_us: dict[int, int] = {}

    def _motor_pulses_us(self, now_us: int) -> tuple[int, ...]:
        """Pulses of ArduSub motors 1..6: neutral disarmed, the motor test, or the mixer."""
        if not self._modes.armed or self._modes.mode == MODES["MOTOR_DETECT"]:
            return (PWM_NEUTRAL_US,) * len(VECTORED_MIX)
        if self._motor_test.active:
            return tuple(
                self._motor_test.pwm.get(motor, PWM_NEUTRAL_US)
                for motor in range(len(VECTORED_MIX))
            )
        axes = []
        for channel in MIX_CHANNELS:
            pwm = self._rc.rc_in_us(channel, now_us) or PWM_NEUTRAL_US
            axes.append(max(-1.0, min(1.0, (pwm - PWM_NEUTRAL_US) / PWM_RANGE_US)))
        thrust = [sum(f * a for f, a in zip(row, axes, strict=True)) for row in VECTORED_MIX]
        # Scale each group (horizontal 1-4, vertical 5-6) into [-1, 1] keeping its direction.
        for group in (slice(0, 4), slice(4, 6)):
            peak = max(abs(t) for t in thrust[group])
            if peak > 1.0:
                thrust[group] = [t / peak for t in thrust[group]]
        pulses = []
        for motor, t in enumerate(thrust):
            direction = max(-1.0, min(1.0, self._params[f"MOT_{motor + 1}_DIRECTION"]))
            pulses.append(round(PWM_NEUTRAL_US + PWM_RANGE_US * direction * t))
        return tuple(pulses)

    def outputs_us(self, now_us: int) -> tuple[int, ...]:
        """Pulse width [us] on outputs 1..16 now; 0 = no pulse."""
        motors = self._motor_pulses_us(now_us)
        return tuple(self._output_us(n, now_us, motors) for n in range(1, NUM_OUTPUTS + 1))

    def _output_us(self, output: int, now_us: int, motors_us: tuple[int, ...]) -> int:
        function = self._params.function(output)
        boot_function = self._boot_functions[output - 1]
        if function != boot_function and (_is_motor(function) or _is_motor(boot_function)):
            return 0
        if _is_motor(function):
            motor = function - FUNCTION_MOTOR1
            # Motor7 and Motor8 are not part of the vectored frame.
            return motors_us[motor] if motor < len(motors_us) else 0
        if function == FUNCTION_RC_PASSTHRU:
            return self._rc.rc_in_us(output, now_us)
        if FUNCTION_RCIN1 <= function <= FUNCTION_RCIN16:
            return self._rc.rc_in_us(function - FUNCTION_RCIN1 + 1, now_us)
        if function in _HELD_FUNCTIONS:
            return self._servo_hold_us.get(output, 0)
        return 0

    def cmd_set_servo(self, p: tuple[float, ...], now_us: int) -> CommandResult:
        """MAV_CMD_DO_SET_SERVO: output p[0] (1-based) to p[1] [us]."""
        output, pwm = int(p[0]), round(p[1])
        if not 1 <= output <= NUM_OUTPUTS:
            return mavlink.MAV_RESULT_FAILED, [], []
        function = self._params.function(output)
        if function not in _SERVO_SETTABLE:
            text = f"ServoRelayEvent: Channel {output} is already in use"
            return mavlink.MAV_RESULT_FAILED, [statustext(mavlink.MAV_SEVERITY_INFO, text)], []
        # On passthrough outputs the next loop writes the RC input again, so only
        # outputs that nothing else drives keep the value.
        if function in _HELD_FUNCTIONS:
            self._servo_hold_us[output] = pwm
        return mavlink.MAV_RESULT_ACCEPTED, [], []
