"""The emulated ArduSub parameters: the table, the aliases, coercion and the PARAM_* messages."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Final

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.dialects.v20.ardupilotmega import MAVLink_message as Message

NUM_OUTPUTS: Final = 16

FUNCTION_DISABLED: Final = 0
FUNCTION_RC_PASSTHRU: Final = 1
FUNCTION_MOTOR1: Final = 33
FUNCTION_MOTOR8: Final = 40
FUNCTION_RCIN1: Final = 51
FUNCTION_RCIN16: Final = 66

FS_GCS_WARN_ONLY, FS_GCS_DISARM, FS_GCS_HOLD, FS_GCS_SURFACE = 1, 2, 3, 4
FS_PILOT_DISARM: Final = 2


@dataclass(frozen=True)
class ParamSpec:
    """One emulated parameter: its 16-character id, MAV_PARAM_TYPE and ArduSub default."""

    name: str
    param_type: int
    default: float


def _param_table() -> tuple[ParamSpec, ...]:
    int8, int16, real32 = (
        mavlink.MAV_PARAM_TYPE_INT8,
        mavlink.MAV_PARAM_TYPE_INT16,
        mavlink.MAV_PARAM_TYPE_REAL32,
    )
    servo_defaults = {1: 33, 2: 34, 3: 35, 4: 36, 5: 37, 6: 38, 9: 59}
    specs = [
        ParamSpec(f"SERVO{n}_FUNCTION", int16, float(servo_defaults.get(n, FUNCTION_DISABLED)))
        for n in range(1, NUM_OUTPUTS + 1)
    ]
    specs += [
        ParamSpec("RC_OVERRIDE_TIME", real32, 3.0),
        ParamSpec("MAV_GCS_SYSID", int16, 255.0),
        ParamSpec("FS_GCS_ENABLE", int8, float(FS_GCS_DISARM)),
        ParamSpec("FS_GCS_TIMEOUT", real32, 5.0),
        ParamSpec("FS_PILOT_INPUT", int8, float(FS_PILOT_DISARM)),
        ParamSpec("FS_PILOT_TIMEOUT", real32, 3.0),
        ParamSpec("JS_GAIN_DEFAULT", real32, 0.5),
        ParamSpec("JS_GAIN_MIN", real32, 0.25),
        ParamSpec("JS_GAIN_MAX", real32, 1.0),
    ]
    specs += [ParamSpec(f"MOT_{n}_DIRECTION", int8, 1.0) for n in range(1, 9)]
    # Joystick buttons (AP_JSButton): none mapped here unless configured.
    specs += [ParamSpec(f"BTN{n}_FUNCTION", int8, 0.0) for n in range(16)]
    specs.append(ParamSpec("FRAME_CONFIG", int8, 1.0))  # 1 = vectored (BlueROV2)
    return tuple(specs)


PARAMS: Final = _param_table()
PARAM_INDEX: Final = MappingProxyType({spec.name: i for i, spec in enumerate(PARAMS)})
# ArduPilot 4.7 renamed SYSID_MYGCS to MAV_GCS_SYSID; the old id still reads and writes it.
PARAM_ALIASES: Final = MappingProxyType({"SYSID_MYGCS": "MAV_GCS_SYSID"})
_INT_RANGES: Final = MappingProxyType(
    {
        mavlink.MAV_PARAM_TYPE_INT8: (-128, 127),
        mavlink.MAV_PARAM_TYPE_INT16: (-32768, 32767),
    }
)


def canonical_param(name: str) -> str | None:
    """The emulated parameter a (possibly aliased) id refers to, or None if unknown."""
    name = PARAM_ALIASES.get(name, name)
    return name if name in PARAM_INDEX else None


def _coerce(spec: ParamSpec, value: float) -> float:
    """The value as the parameter's type stores it (integers rounded and clamped)."""
    bounds = _INT_RANGES.get(spec.param_type)
    if bounds is None:
        return float(value)
    return float(min(max(round(value), bounds[0]), bounds[1]))


@dataclass(frozen=True)
class AutopilotConfig:
    """Settings of the emulated autopilot that are not ArduSub parameters.

    `params` overrides parameter defaults at power-on (ids or aliases as keys), e.g.
    SERVO1_FUNCTION: 59 to start with output 1 already in RCIN9 passthrough.
    """

    ekf_position_delay_s: float = 40.0
    """LOCAL_POSITION_NED starts this long after boot, once the EKF has a position (ArduSub: about
    40 s from cold) [s]."""
    reboot_duration_s: float = 0.8
    """How long a reboot keeps the autopilot silent [s]."""
    stream_rate_hz: float = 1.0
    """Default rate of each stream until a rate is requested [Hz]."""
    home_lat_deg: float = 43.2951
    """Latitude of the local origin (GLOBAL_POSITION_INT) [deg]."""
    home_lon_deg: float = 5.3561
    """Longitude of the local origin [deg]."""
    home_alt_m: float = 0.0
    """Altitude of the local origin [m]."""
    battery_voltage_v: float = 16.0
    """Battery voltage reported in SYS_STATUS [V]."""
    params: Mapping[str, float] = field(default_factory=dict)
    """ArduSub parameters' values at power-on, by name (e.g. SERVO1_FUNCTION: 59)."""

    def __post_init__(self) -> None:
        for name in ("ekf_position_delay_s", "reboot_duration_s"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"{name}: must be >= 0 s")
        if not math.isfinite(self.stream_rate_hz) or self.stream_rate_hz < 0.0:
            raise ValueError("stream_rate_hz: must be >= 0 Hz")
        if not -90.0 <= self.home_lat_deg <= 90.0:
            raise ValueError("home_lat_deg: must be in [-90, 90]")
        if not -180.0 <= self.home_lon_deg <= 180.0:
            raise ValueError("home_lon_deg: must be in [-180, 180]")
        resolved: dict[str, float] = {}
        for name, value in self.params.items():
            canonical = canonical_param(name)
            if canonical is None:
                raise ValueError(f"params.{name}: not an emulated parameter")
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"params.{name}: must be a number")
            if not math.isfinite(value):
                raise ValueError(f"params.{name}: must be finite")
            resolved[canonical] = _coerce(PARAMS[PARAM_INDEX[canonical]], float(value))
        object.__setattr__(self, "params", MappingProxyType(resolved))


class Parameters:
    """The present parameter values (kept over reboots) and the PARAM_* messages on them."""

    def __init__(self, overrides: Mapping[str, float]) -> None:
        self._params = {spec.name: spec.default for spec in PARAMS}
        self._params.update(overrides)

    def __getitem__(self, name: str) -> float:
        """Present value of an emulated parameter by its canonical id."""
        return self._params[name]

    @property
    def gcs_sysid(self) -> int:
        return int(self._params["MAV_GCS_SYSID"])

    def function(self, output: int) -> int:
        """SERVOn_FUNCTION of output `output` (1-based) as it reads now."""
        return int(self._params[f"SERVO{output}_FUNCTION"])

    def _param_value(self, name: str, reply_id: str | None = None) -> Message:
        index = PARAM_INDEX[name]
        return mavlink.MAVLink_param_value_message(
            (reply_id or name).encode(),
            self._params[name],
            PARAMS[index].param_type,
            len(PARAMS),
            index,
        )

    def on_request_list(self, msg: Message, now_us: int, mavlink2: bool) -> list[Message]:
        return [self._param_value(spec.name) for spec in PARAMS]

    def on_request_read(self, msg: Message, now_us: int, mavlink2: bool) -> list[Message]:
        if msg.param_index >= 0:
            if msg.param_index >= len(PARAMS):
                return []
            return [self._param_value(PARAMS[msg.param_index].name)]
        name = canonical_param(msg.param_id)
        return [] if name is None else [self._param_value(name, msg.param_id)]

    def on_set(self, msg: Message, now_us: int, mavlink2: bool) -> list[Message]:
        name = canonical_param(msg.param_id)
        if name is None or not math.isfinite(msg.param_value):
            return []
        self._params[name] = _coerce(PARAMS[PARAM_INDEX[name]], msg.param_value)
        return [self._param_value(name, msg.param_id)]
