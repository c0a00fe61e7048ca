"""The telemetry the autopilot sends: each message made from the present state, and the
streams that decide when (REQUEST_DATA_STREAM groups, SET_MESSAGE_INTERVAL, the defaults)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from types import MappingProxyType
from typing import Final

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.dialects.v20.ardupilotmega import MAVLink_message as Message

from sitl.autopilot.clock import BootClock, us
from sitl.autopilot.failsafes import Failsafes
from sitl.autopilot.messages import CommandResult, statustext
from sitl.autopilot.modes import GUIDED_FLAG_MODES, Modes
from sitl.autopilot.outputs import NUM_RC_CHANNELS, OVERRIDE_IGNORE, RcInputs, ServoOutputs
from sitl.autopilot.params import AutopilotConfig
from sitl.navigation import NavReport
from sitl.sensors import NavMeasurement

_FIRMWARE_VERSION: Final = (4 << 24) | (7 << 16) | (0 << 8) | mavlink.FIRMWARE_VERSION_TYPE_DEV

_SENSORS: Final = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)

MSG_HEARTBEAT: Final = mavlink.MAVLINK_MSG_ID_HEARTBEAT
MSG_SYS_STATUS: Final = mavlink.MAVLINK_MSG_ID_SYS_STATUS
MSG_SYSTEM_TIME: Final = mavlink.MAVLINK_MSG_ID_SYSTEM_TIME
MSG_ATTITUDE: Final = mavlink.MAVLINK_MSG_ID_ATTITUDE
MSG_LOCAL_POSITION_NED: Final = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_GLOBAL_POSITION_INT: Final = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_SERVO_OUTPUT_RAW: Final = mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW
MSG_RC_CHANNELS: Final = mavlink.MAVLINK_MSG_ID_RC_CHANNELS
MSG_VFR_HUD: Final = mavlink.MAVLINK_MSG_ID_VFR_HUD
MSG_AUTOPILOT_VERSION: Final = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION

# ArduPilot's stream groups (REQUEST_DATA_STREAM ids) restricted to the messages emulated here.
STREAM_GROUPS: Final = MappingProxyType(
    {
        mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (MSG_SYS_STATUS,),
        mavlink.MAV_DATA_STREAM_RC_CHANNELS: (MSG_SERVO_OUTPUT_RAW, MSG_RC_CHANNELS),
        mavlink.MAV_DATA_STREAM_POSITION: (MSG_GLOBAL_POSITION_INT, MSG_LOCAL_POSITION_NED),
        mavlink.MAV_DATA_STREAM_EXTRA1: (MSG_ATTITUDE,),
        mavlink.MAV_DATA_STREAM_EXTRA2: (MSG_VFR_HUD,),
        mavlink.MAV_DATA_STREAM_EXTRA3: (MSG_SYSTEM_TIME,),
    }
)
_STREAMED: Final = (MSG_HEARTBEAT, *(m for group in STREAM_GROUPS.values() for m in group))
# Seen on ArduSub: LOCAL_POSITION_NED is not streamed until a client asks for it.
_OFF_BY_DEFAULT: Final = frozenset({MSG_LOCAL_POSITION_NED})
_NAV_MESSAGES: Final = frozenset({MSG_ATTITUDE, MSG_LOCAL_POSITION_NED})


class Telemetry:
    """Each emulated message made from the state now; `nav` is the latest navigation."""

    def __init__(
        self,
        config: AutopilotConfig,
        clock: BootClock,
        nav: NavMeasurement,
        modes: Modes,
        failsafes: Failsafes,
        rc: RcInputs,
        outputs: ServoOutputs,
    ) -> None:
        self._config = config
        self._clock = clock
        self.nav = nav
        self._modes = modes
        self._failsafes = failsafes
        self._rc = rc
        self._outputs = outputs
        self._factories = self._factory_table()

    def make(self, msg_id: int, now_us: int) -> Message | None:
        """The message `msg_id` now, or None if not emulated or not available yet."""
        factory = self._factories.get(msg_id)
        return None if factory is None else factory(now_us)

    def reported(self, msg_id: int, reports: Sequence[NavReport], now_us: int) -> list[Message]:
        """ATTITUDE or LOCAL_POSITION_NED once per navigation report since boot, stamped with
        the instant each describes."""
        kind = "position" if msg_id == MSG_LOCAL_POSITION_NED else "attitude"
        out = []
        for r in reports:
            if r.kind != kind or r.instant_us < self._clock.boot_us:
                continue
            present = self.nav
            self.nav = r.nav
            msg = self.make(msg_id, now_us)
            self.nav = present
            if msg is not None:
                msg.time_boot_ms = self._clock.time_boot_ms(r.instant_us)
                out.append(msg)
        return out

    def _factory_table(self) -> dict[int, Callable[[int], Message | None]]:
        return {
            MSG_HEARTBEAT: self._heartbeat,
            MSG_SYS_STATUS: self._sys_status,
            MSG_SYSTEM_TIME: self._system_time,
            MSG_ATTITUDE: self._attitude,
            MSG_LOCAL_POSITION_NED: self._local_position,
            MSG_GLOBAL_POSITION_INT: self._global_position,
            MSG_SERVO_OUTPUT_RAW: self._servo_output_raw,
            MSG_RC_CHANNELS: self._rc_channels,
            MSG_VFR_HUD: self._vfr_hud,
            MSG_AUTOPILOT_VERSION: self.autopilot_version,
        }

    def _heartbeat(self, now_us: int) -> Message:
        base_mode = (
            mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        )
        armed, mode = self._modes.armed, self._modes.mode
        if mode in GUIDED_FLAG_MODES:
            base_mode |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if armed:
            base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self._failsafes.active():
            status = mavlink.MAV_STATE_CRITICAL
        elif armed:
            status = mavlink.MAV_STATE_ACTIVE
        else:
            status = mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_SUBMARINE,
            mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode,
            mode,
            status,
            3,
        )

    def _sys_status(self, now_us: int) -> Message:
        return mavlink.MAVLink_sys_status_message(
            _SENSORS,
            _SENSORS,
            _SENSORS,
            200,
            round(self._config.battery_voltage_v * 1000.0),
            -1,
            -1,
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _system_time(self, now_us: int) -> Message:
        # No GNSS time under water: ArduPilot reports 0 until it has one.
        return mavlink.MAVLink_system_time_message(0, self._clock.time_boot_ms(now_us))

    def _attitude(self, now_us: int) -> Message:
        nav = self.nav
        return mavlink.MAVLink_attitude_message(
            self._clock.time_boot_ms(now_us),
            nav.roll_rad,
            nav.pitch_rad,
            nav.yaw_rad,
            0.0,
            0.0,
            nav.yaw_rate_rad_s,
        )

    def _local_position(self, now_us: int) -> Message | None:
        if not self._clock.ekf_has_position(now_us):
            return None
        (x, y, z), (vx, vy, vz) = self.nav.pos_ned_m, self.nav.vel_ned_m_s
        return mavlink.MAVLink_local_position_ned_message(
            self._clock.time_boot_ms(now_us), x, y, z, vx, vy, vz
        )

    def _global_position(self, now_us: int) -> Message:
        nav = self.nav
        lat_e7 = lon_e7 = 0
        if self._clock.ekf_has_position(now_us):
            earth_radius_m = 6_378_137.0
            lat_deg = self._config.home_lat_deg + math.degrees(nav.pos_ned_m[0] / earth_radius_m)
            lon_deg = self._config.home_lon_deg + math.degrees(
                nav.pos_ned_m[1] / (earth_radius_m * math.cos(math.radians(lat_deg)))
            )
            lat_e7, lon_e7 = round(lat_deg * 1e7), round(lon_deg * 1e7)
        depth_m = nav.pos_ned_m[2]
        heading_cdeg = round(math.degrees(nav.yaw_rad) * 100.0) % 36000
        return mavlink.MAVLink_global_position_int_message(
            self._clock.time_boot_ms(now_us),
            lat_e7,
            lon_e7,
            round((self._config.home_alt_m - depth_m) * 1000.0),
            round(-depth_m * 1000.0),
            round(nav.vel_ned_m_s[0] * 100.0),
            round(nav.vel_ned_m_s[1] * 100.0),
            round(nav.vel_ned_m_s[2] * 100.0),
            heading_cdeg,
        )

    def _servo_output_raw(self, now_us: int) -> Message:
        return mavlink.MAVLink_servo_output_raw_message(
            max(0, now_us - self._clock.boot_us) % 2**32, 0, *self._outputs.outputs_us(now_us)
        )

    def _rc_channels(self, now_us: int) -> Message:
        values = [self._rc.rc_in_us(ch, now_us) for ch in range(1, NUM_RC_CHANNELS + 1)]
        return mavlink.MAVLink_rc_channels_message(
            self._clock.time_boot_ms(now_us),
            NUM_RC_CHANNELS,
            *values,
            OVERRIDE_IGNORE,
            OVERRIDE_IGNORE,
            0,
        )

    def _vfr_hud(self, now_us: int) -> Message:
        nav = self.nav
        return mavlink.MAVLink_vfr_hud_message(
            0.0,
            math.hypot(nav.vel_ned_m_s[0], nav.vel_ned_m_s[1]),
            round(math.degrees(nav.yaw_rad)) % 360,
            0,
            -nav.pos_ned_m[2],
            -nav.vel_ned_m_s[2],
        )

    def autopilot_version(self, now_us: int) -> Message:
        """AUTOPILOT_VERSION: MAVLink 2, float parameters, COMMAND_INT; ArduSub 4.7.0-dev."""
        return mavlink.MAVLink_autopilot_version_message(
            mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
            _FIRMWARE_VERSION,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            0,
        )


class Streams:
    """Which messages are streamed at what interval since the last boot, and when each is due."""

    def __init__(self, config: AutopilotConfig, telemetry: Telemetry, now_us: int) -> None:
        self._config = config
        self._telemetry = telemetry
        self._intervals_us: dict[int, int | None] = {
            m: self._default_interval(m) for m in _STREAMED
        }
        self._next_due_us: dict[int, int] = dict.fromkeys(_STREAMED, now_us)

    def _default_interval(self, msg_id: int) -> int | None:
        if msg_id == MSG_HEARTBEAT:
            return 1_000_000
        rate = self._config.stream_rate_hz
        if msg_id in _OFF_BY_DEFAULT or rate <= 0.0:
            return None
        return us(1.0 / rate)

    def next_due_us(self, now_us: int, nav_reported: bool) -> int | None:
        """When the next message streamed at an interval is due after `now_us`
        (`nav_reported`: ATTITUDE and LOCAL_POSITION_NED follow `sitl.navigation` instead)."""
        due = [
            self._next_due_us[m]
            for m, i in self._intervals_us.items()
            if i is not None and not (nav_reported and m in _NAV_MESSAGES)
        ]
        later = [d for d in due if d > now_us]
        return min(later) if later else None

    def due(self, now_us: int, reports: Sequence[NavReport] | None) -> list[Message]:
        """The streamed messages due at `now_us`; with `reports`, ATTITUDE and
        LOCAL_POSITION_NED follow them (when their stream is on) instead of their intervals."""
        out = []
        for msg_id in _STREAMED:
            interval = self._intervals_us[msg_id]
            if reports is not None and msg_id in _NAV_MESSAGES:
                if interval is not None:
                    out += self._telemetry.reported(msg_id, reports, now_us)
                continue
            if interval is None or now_us < self._next_due_us[msg_id]:
                continue
            msg = self._telemetry.make(msg_id, now_us)
            if msg is None:
                continue
            out.append(msg)
            due = self._next_due_us[msg_id] + interval
            self._next_due_us[msg_id] = due if due > now_us else now_us + interval
        return out

    def restart(self, since_us: int) -> None:
        """Every stream next due one interval after `since_us`, as if each had just been sent
        then: the streams start with the world when a lockstep simulator lets it move again
        (`sitl.vehicle.Simulator.step`), whatever their phase while it was held."""
        for msg_id, interval in self._intervals_us.items():
            if interval is not None:
                self._next_due_us[msg_id] = since_us + interval

    def on_request_data_stream(self, msg: Message, now_us: int, mavlink2: bool) -> list[Message]:
        if msg.start_stop not in (0, 1):
            return []
        rate_hz = msg.req_message_rate if msg.start_stop == 1 else 0
        if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL:
            groups = tuple(STREAM_GROUPS.values())
        else:
            groups = (STREAM_GROUPS.get(msg.req_stream_id, ()),)
        interval = us(1.0 / rate_hz) if rate_hz > 0 else None
        for group in groups:
            for msg_id in group:
                self._set_interval(msg_id, interval, now_us)
        return []

    def _set_interval(self, msg_id: int, interval_us: int | None, now_us: int) -> None:
        self._intervals_us[msg_id] = interval_us
        self._next_due_us[msg_id] = now_us

    def cmd_set_message_interval(self, p: tuple[float, ...], now_us: int) -> CommandResult:
        msg_id, interval = int(p[0]), p[1]
        if msg_id not in self._intervals_us:
            text = f"No ap_message for mavlink id ({msg_id})"
            return mavlink.MAV_RESULT_DENIED, [statustext(mavlink.MAV_SEVERITY_INFO, text)], []
        if interval == -1.0:
            self._set_interval(msg_id, None, now_us)
        elif interval == 0.0:
            self._set_interval(msg_id, self._default_interval(msg_id), now_us)
        elif interval > 0.0:
            self._set_interval(msg_id, round(interval), now_us)
        else:
            return mavlink.MAV_RESULT_DENIED, [], []
        return mavlink.MAV_RESULT_ACCEPTED, [], []

    def cmd_get_message_interval(self, p: tuple[float, ...], now_us: int) -> CommandResult:
        msg_id = int(p[0])
        if msg_id not in self._intervals_us:
            return mavlink.MAV_RESULT_DENIED, [], []
        interval = self._intervals_us[msg_id]
        reply = mavlink.MAVLink_message_interval_message(
            msg_id, -1 if interval is None else interval
        )
        return mavlink.MAV_RESULT_ACCEPTED, [], [reply]
