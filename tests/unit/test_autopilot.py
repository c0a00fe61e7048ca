"""The ArduSub emulation as a pure state machine: messages in, simulated time, messages out.

Every inbound message goes through real MAVLink framing (pymavlink pack + parse) so the
sender's system id and the frame version are what a socket would deliver. The pure parts of
the SITL's shell are here too: the lockstep rule (`sitl.lockstep`) against a modelled client,
and the link's signing rules (`sitl.link`).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.core import ArduSubAutopilot
from sitl.autopilot.modes import MODES
from sitl.autopilot.params import PARAMS, AutopilotConfig
from sitl.config import ConfigError, build_config
from sitl.link import (
    LinkCounts,
    MavlinkLink,
    SigningConfig,
    SigningKey,
    decode_datagram,
    signing_timestamp,
)
from sitl.sensors import NavMeasurement

Message = mavlink.MAVLink_message
NAV = NavMeasurement(
    pos_ned_m=(1.0, -2.0, 2.5),
    vel_ned_m_s=(0.1, 0.2, 0.0),
    roll_rad=0.0,
    pitch_rad=0.0,
    yaw_rad=0.5,
    yaw_rate_rad_s=0.05,
)
STEP_US = 100_000
IGNORE = 65535


class Bench:
    """An autopilot, a simulated clock and a GCS-side codec."""

    def __init__(self, *, ekf_delay_s: float = 1.0, **params: float) -> None:
        config = AutopilotConfig(
            ekf_position_delay_s=ekf_delay_s, reboot_duration_s=0.5, params=params
        )
        self.ap = ArduSubAutopilot(config, NAV, now_us=0)
        self.now_us = 0
        self.out: list[Message] = self.ap.start() + self.ap.update(0, NAV)

    def send(
        self, msg: Message, src: int = 255, comp: int = 190, mavlink1: bool = False
    ) -> list[Message]:
        codec = mavlink.MAVLink(None, srcSystem=src, srcComponent=comp)
        frame = msg.pack(codec, force_mavlink1=mavlink1)
        ((decoded, mavlink2),) = decode_datagram(frame)
        replies = self.ap.receive(decoded, self.now_us, mavlink2)
        self.out += replies
        return replies

    def run(self, seconds: float) -> list[Message]:
        """Advance the clock in 0.1 s steps; the messages emitted meanwhile."""
        emitted: list[Message] = []
        for _ in range(round(seconds * 1e6 / STEP_US)):
            self.now_us += STEP_US
            emitted += self.ap.update(self.now_us, NAV)
        self.out += emitted
        return emitted

    def command(self, command: int, *params: float, **kw: Any) -> Message:
        p = [*params, *([0.0] * (7 - len(params)))]
        replies = self.send(mavlink.MAVLink_command_long_message(1, 1, command, 0, *p), **kw)
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == command
        return acks[0]

    def override(self, channels: dict[int, int], **kw: Any) -> None:
        values = [IGNORE] * 8 + [0] * 10
        for ch, pwm in channels.items():
            values[ch - 1] = pwm
        self.send(mavlink.MAVLink_rc_channels_override_message(1, 1, *values), **kw)

    def outputs(self) -> tuple[int, ...]:
        return self.ap.servo_outputs_us(self.now_us)

    def arm(self) -> None:
        assert self.command(400, 1).result == mavlink.MAV_RESULT_ACCEPTED


def of_type(messages: Iterable[Message], name: str) -> list[Message]:
    return [m for m in messages if m.get_type() == name]


def texts(messages: Iterable[Message]) -> list[str]:
    return [m.text for m in of_type(messages, "STATUSTEXT")]


# ---------------------------------------------------------------------- identity, telemetry
def test_heartbeat_identifies_an_ardusub_submarine_and_its_state() -> None:
    b = Bench()
    (hb,) = of_type(b.out, "HEARTBEAT")
    assert (hb.type, hb.autopilot) == (
        mavlink.MAV_TYPE_SUBMARINE,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    )
    assert hb.custom_mode == MODES["MANUAL"]
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    b.override({5: 1500})
    b.arm()
    (hb,) = of_type(b.run(1.0), "HEARTBEAT")
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE


def test_default_streams_are_1_hz_and_local_position_waits_to_be_asked() -> None:
    b = Bench(ekf_delay_s=0.0)
    emitted = b.run(10.0)
    for name in ("HEARTBEAT", "SYS_STATUS", "ATTITUDE", "GLOBAL_POSITION_INT",
                 "SERVO_OUTPUT_RAW", "RC_CHANNELS", "SYSTEM_TIME", "VFR_HUD"):  # fmt: skip
        assert len(of_type(emitted, name)) == 10, name
    assert of_type(emitted, "LOCAL_POSITION_NED") == []


def test_local_position_comes_at_the_requested_rate_only_once_the_ekf_has_a_position() -> None:
    b = Bench(ekf_delay_s=2.0)
    ack = b.command(511, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert ack.target_system == 255 and ack.target_component == 190
    assert of_type(b.run(1.9), "LOCAL_POSITION_NED") == []
    positions = of_type(b.run(3.1), "LOCAL_POSITION_NED")
    assert len(positions) == 31  # 2.0 s to 5.0 s
    times = [m.time_boot_ms for m in positions]
    assert times[0] == 2000 and {b - a for a, b in itertools.pairwise(times)} == {100}
    p = positions[0]
    assert (p.x, p.y, p.z, p.vx, p.vy) == pytest.approx((1.0, -2.0, 2.5, 0.1, 0.2))
    (att,) = of_type(b.run(1.0), "ATTITUDE")
    assert (att.yaw, att.yawspeed, att.roll, att.pitch) == pytest.approx((0.5, 0.05, 0.0, 0.0))


def test_message_interval_disable_default_and_unknown_ids() -> None:
    b = Bench()
    assert b.command(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1).result == mavlink.MAV_RESULT_ACCEPTED
    assert of_type(b.run(3.0), "ATTITUDE") == []
    assert b.command(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, 0).result == mavlink.MAV_RESULT_ACCEPTED
    assert len(of_type(b.run(3.0), "ATTITUDE")) == 4  # one at once, then every second
    assert b.command(511, 9999, 1000).result == mavlink.MAV_RESULT_DENIED
    b.command(510, mavlink.MAVLINK_MSG_ID_ATTITUDE)
    (interval,) = of_type(b.out, "MESSAGE_INTERVAL")
    assert interval.interval_us == 1_000_000


def test_request_data_stream_sets_whole_groups_and_stops_them() -> None:
    b = Bench(ekf_delay_s=0.0)
    b.send(
        mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 5, 1)
    )
    emitted = b.run(2.0)
    # One at once, then every 0.2 s: 0.1, 0.2, 0.4, ..., 2.0 s.
    assert len(of_type(emitted, "GLOBAL_POSITION_INT")) == 11
    assert len(of_type(emitted, "LOCAL_POSITION_NED")) == 11
    b.send(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_ALL, 0, 0))
    assert of_type(b.run(2.0), "ATTITUDE") == []


def test_global_position_is_home_plus_the_ned_offset() -> None:
    b = Bench(ekf_delay_s=0.0)
    (gp,) = of_type(b.run(1.0), "GLOBAL_POSITION_INT")
    config = AutopilotConfig()
    assert gp.lat / 1e7 == pytest.approx(config.home_lat_deg + 1.0 / 111_319.5, abs=2e-7)
    assert gp.lon / 1e7 < config.home_lon_deg
    assert gp.relative_alt == -2500 and gp.hdg == round(28.6479 * 100)


# ---------------------------------------------------------------------- commands
def test_every_command_long_is_acknowledged_unknown_ones_as_unsupported() -> None:
    b = Bench()
    assert b.command(31337).result == mavlink.MAV_RESULT_UNSUPPORTED
    assert (
        b.command(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 7).result
        == mavlink.MAV_RESULT_UNSUPPORTED
    )
    assert b.command(400, 5).result == mavlink.MAV_RESULT_UNSUPPORTED


def test_commands_for_another_system_or_component_are_not_ours() -> None:
    b = Bench()
    for target in ((2, 1), (1, 191)):
        msg = mavlink.MAVLink_command_long_message(*target, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        assert b.send(msg) == []
    assert not b.ap.armed


def test_arm_and_disarm_with_acks_and_status_texts() -> None:
    b = Bench()
    b.arm()
    assert b.ap.armed and "Arming motors" in texts(b.out)
    assert b.command(400, 1).result == mavlink.MAV_RESULT_ACCEPTED  # already armed
    assert b.command(400, 0).result == mavlink.MAV_RESULT_ACCEPTED
    assert not b.ap.armed and "Disarming motors" in texts(b.out)


def test_modes_by_set_mode_and_do_set_mode() -> None:
    b = Bench(ekf_delay_s=5.0)
    replies = b.send(mavlink.MAVLink_set_mode_message(1, 1, MODES["ALT_HOLD"]))
    (ack,) = of_type(replies, "COMMAND_ACK")
    assert (ack.command, ack.result) == (
        mavlink.MAVLINK_MSG_ID_SET_MODE,
        mavlink.MAV_RESULT_ACCEPTED,
    )
    assert b.ap.mode == MODES["ALT_HOLD"]
    assert b.command(176, 1, MODES["STABILIZE"]).result == mavlink.MAV_RESULT_ACCEPTED
    assert b.ap.mode == MODES["STABILIZE"]
    # Position modes need the EKF's position; unknown modes fail; a base mode without the
    # custom-mode flag is refused.
    assert b.command(176, 1, MODES["GUIDED"]).result == mavlink.MAV_RESULT_FAILED
    assert b.command(176, 1, 42).result == mavlink.MAV_RESULT_FAILED
    assert b.command(176, 0, MODES["MANUAL"]).result == mavlink.MAV_RESULT_DENIED
    b.run(5.0)
    assert b.command(176, 1, MODES["GUIDED"]).result == mavlink.MAV_RESULT_ACCEPTED
    (hb,) = of_type(b.run(1.0), "HEARTBEAT")
    assert hb.custom_mode == MODES["GUIDED"] and hb.base_mode & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED


def test_preflight_calibration_is_temporarily_rejected_while_armed() -> None:
    b = Bench()
    b.arm()
    ack = b.command(mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, 1)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED


def test_request_message_answers_with_the_message() -> None:
    b = Bench()
    b.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    (version,) = of_type(b.out, "AUTOPILOT_VERSION")
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert version.flight_sw_version >> 24 == 4
    ack = b.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert ack.result == mavlink.MAV_RESULT_FAILED  # no EKF position yet


# ---------------------------------------------------------------------- parameters
def test_param_list_read_and_set_use_float_values_and_ardusub_defaults() -> None:
    b = Bench()
    values = of_type(b.send(mavlink.MAVLink_param_request_list_message(1, 1)), "PARAM_VALUE")
    assert len(values) == len(PARAMS) == values[0].param_count
    assert [v.param_index for v in values] == list(range(len(PARAMS)))
    table = {v.param_id: v.param_value for v in values}
    assert [table[f"SERVO{n}_FUNCTION"] for n in range(1, 10)] == [33, 34, 35, 36, 37, 38, 0, 0, 59]
    assert table["RC_OVERRIDE_TIME"] == 3.0 and table["MAV_GCS_SYSID"] == 255.0
    assert all(len(name) <= 16 for name in table)

    read = b.send(mavlink.MAVLink_param_request_read_message(1, 1, b"SYSID_MYGCS", -1))
    assert [(v.param_id, v.param_value) for v in read] == [("SYSID_MYGCS", 255.0)]
    (by_index,) = b.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", 16))
    assert by_index.param_id == "RC_OVERRIDE_TIME"
    assert b.send(mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1)) == []

    (set_reply,) = b.send(mavlink.MAVLink_param_set_message(1, 1, b"SERVO1_FUNCTION", 59.4, 4))
    assert (set_reply.param_id, set_reply.param_value) == ("SERVO1_FUNCTION", 59.0)
    assert set_reply.param_type == mavlink.MAV_PARAM_TYPE_INT16
    (alias,) = b.send(mavlink.MAVLink_param_set_message(1, 1, b"SYSID_MYGCS", 254, 4))
    assert b.ap.param("MAV_GCS_SYSID") == 254.0 and alias.param_id == "SYSID_MYGCS"
    assert b.send(mavlink.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1, 9)) == []


def test_param_defaults_come_from_the_configuration_and_unknown_names_are_refused() -> None:
    b = Bench(SERVO1_FUNCTION=59, SYSID_MYGCS=254)
    assert b.ap.param("SERVO1_FUNCTION") == 59.0 and b.ap.gcs_sysid == 254
    with pytest.raises(ConfigError, match=r"^autopilot\.params\.SERVO99_FUNCTION: "):
        build_config({"autopilot": {"params": {"SERVO99_FUNCTION": 1}}})
    with pytest.raises(
        ConfigError, match=r"^autopilot\.params\.RC_OVERRIDE_TIME: expected a number"
    ):
        build_config({"autopilot": {"params": {"RC_OVERRIDE_TIME": "three"}}})


# ---------------------------------------------------------------------- overrides, outputs
def test_passthrough_follows_overrides_from_the_gcs_also_disarmed_and_times_out() -> None:
    b = Bench()
    assert b.outputs()[8] == 0  # SERVO9 = RCIN9 (lights): no pulse before any override
    b.override({9: 1700})
    assert not b.ap.armed and b.outputs()[8] == 1700
    b.run(2.9)
    assert b.outputs()[8] == 1700
    b.run(0.1)  # RC_OVERRIDE_TIME = 3 s after the last override
    assert b.outputs()[8] == 0


def test_override_time_minus_one_holds_forever_and_zero_disables() -> None:
    b = Bench(RC_OVERRIDE_TIME=-1)
    b.override({9: 1600})
    b.run(600.0)
    assert b.outputs()[8] == 1600
    b = Bench(RC_OVERRIDE_TIME=0)
    b.override({9: 1600})
    assert b.outputs()[8] == 0


def test_override_field_values_follow_ardusub() -> None:
    b = Bench(SERVO1_FUNCTION=51, SERVO2_FUNCTION=60)  # RCIN1, RCIN10
    b.override({1: 1600, 10: 1400})
    assert b.outputs()[:2] == (1600, 1400)
    b.override({1: IGNORE, 10: IGNORE})  # 65535 leaves both alone
    b.override({10: 0})  # 0 on channels 9+ is "ignore" too
    assert b.outputs()[:2] == (1600, 1400)
    b.override({1: 0, 10: 65534})  # release: 0 on 1-8, UINT16_MAX-1 on 9+
    assert b.outputs()[:2] == (0, 0)


def test_overrides_from_another_system_or_mavlink1_channels_9_up_are_ignored() -> None:
    b = Bench(SERVO1_FUNCTION=51)
    b.override({9: 1700, 1: 1600}, src=7)
    assert b.outputs()[8] == 0 and b.outputs()[0] == 0
    b.override({9: 1700, 1: 1600}, mavlink1=True)
    assert b.outputs()[8] == 0  # pymavlink decodes the field, the autopilot must not use it
    assert b.outputs()[0] == 1600  # channels 1-8 are in MAVLink 1 and do count
    b.send(mavlink.MAVLink_param_set_message(1, 1, b"MAV_GCS_SYSID", 7, 4))
    b.override({9: 1750}, src=7)
    assert b.outputs()[8] == 1750


def test_manual_control_writes_pilot_channels_1_to_8_only() -> None:
    b = Bench()
    b.override({9: 1800})
    b.send(mavlink.MAVLink_manual_control_message(1, 500, -250, 500, 0, 0))
    rc = [b.ap.rc_in_us(ch, b.now_us) for ch in range(1, 12)]
    # JS gain 0.5: x 500 -> 1500 + 0.2 * 500; throttle 500 -> 1500; ArduSub 4.7 sets channels
    # 1-8 only (lights are servo functions on buttons), so channel 9 keeps its override.
    assert rc == [1500, 1500, 1500, 1500, 1600, 1450, 0, 1500, 1800, 0, 0]
    assert b.outputs()[8] == 1800


def test_motor_outputs_mix_pilot_axes_when_armed_and_sit_at_neutral_otherwise() -> None:
    b = Bench(MOT_2_DIRECTION=-1)
    assert b.outputs()[:6] == (1500,) * 6
    b.override({5: 1700})
    assert b.outputs()[:6] == (1500,) * 6  # disarmed: forward input does nothing
    b.arm()
    # Vectored frame, forward factors (-1, -1, +1, +1); motor 2 reversed by MOT_2_DIRECTION.
    assert b.outputs()[:6] == (1300, 1700, 1700, 1700, 1500, 1500)
    b.override({5: 1500, 3: 1900})
    assert b.outputs()[4:6] == (1100, 1100)
    assert b.outputs()[6:8] == (0, 0)


def test_a_motor_output_reassigned_at_run_time_is_silent_until_a_reboot() -> None:
    b = Bench()
    b.send(mavlink.MAVLink_param_set_message(1, 1, b"SERVO1_FUNCTION", 59, 4))
    assert b.ap.param("SERVO1_FUNCTION") == 59.0
    b.override({9: 1650})
    assert b.outputs()[0] == 0 and b.outputs()[8] == 1650
    b.arm()
    assert b.command(246, 1).result == mavlink.MAV_RESULT_FAILED  # not while armed
    b.command(400, 0)
    assert b.command(246, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert b.outputs() == (0,) * 16  # all outputs stop while rebooting
    b.override({9: 1650})
    quiet = b.run(0.4)
    assert quiet == [] and b.outputs() == (0,) * 16
    booted = b.run(0.2)
    assert "Frame: VECTORED" in texts(booted)
    assert len(of_type(booted, "HEARTBEAT")) == 1
    (stime,) = of_type(booted, "SYSTEM_TIME")
    assert stime.time_boot_ms < 200  # the clock restarted at the reboot
    assert b.ap.param("SERVO1_FUNCTION") == 59.0  # parameters survive
    assert b.outputs()[0] == 0  # the old override did not survive
    b.override({9: 1650})
    assert b.outputs()[0] == 1650


def test_ekf_position_delay_restarts_at_reboot() -> None:
    b = Bench(ekf_delay_s=1.0)
    b.run(2.0)
    assert b.ap.ekf_has_position(b.now_us)
    b.command(246, 1)
    b.run(0.6)
    assert not b.ap.ekf_has_position(b.now_us)
    b.run(1.0)
    assert b.ap.ekf_has_position(b.now_us)


def test_do_set_servo_works_only_on_free_and_passthrough_outputs() -> None:
    b = Bench()
    ack = b.command(183, 1, 1600)  # output 1 is Motor1
    assert ack.result == mavlink.MAV_RESULT_FAILED
    assert b.command(183, 7, 1600).result == mavlink.MAV_RESULT_ACCEPTED  # function 0
    assert b.outputs()[6] == 1600
    assert b.command(183, 9, 1600).result == mavlink.MAV_RESULT_ACCEPTED  # RCIN9
    assert b.command(183, 17, 1600).result == mavlink.MAV_RESULT_FAILED


def setup_signing(secret: bytes, timestamp: int, target: int = 1) -> Message:
    return mavlink.MAVLink_setup_signing_message(target, 1, list(secret), timestamp)


def test_setup_signing_stores_the_key_over_reboots_and_is_refused_when_armed() -> None:
    b = Bench(FS_PILOT_INPUT=0)
    assert b.ap.signing_key is None
    assert b.send(setup_signing(b"\x07" * 32, 123_456, target=2)) == []  # not for us
    assert b.ap.signing_key is None
    assert b.send(setup_signing(b"\x07" * 32, 123_456)) == []  # ArduPilot does not reply
    assert b.ap.signing_key == SigningKey(b"\x07" * 32, 123_456)
    b.command(246, 1)
    b.run(1.0)
    assert b.ap.signing_key == SigningKey(b"\x07" * 32, 123_456)  # kept as in FRAM
    b.arm()
    refused = b.send(setup_signing(b"\x09" * 32, 999))
    assert texts(refused) == ["ERROR: Won't setup signing when armed"]
    assert b.ap.signing_key == SigningKey(b"\x07" * 32, 123_456)


def test_setup_signing_with_a_timestamp_no_frame_can_carry_is_ignored() -> None:
    b = Bench()
    b.send(setup_signing(b"\x07" * 32, 2**48))
    assert b.ap.signing_key is None


# ---------------------------------------------------------------------- failsafes
def test_gcs_heartbeat_failsafe_disarms_only_armed_and_after_a_gcs_was_seen() -> None:
    b = Bench(FS_PILOT_INPUT=0)
    b.arm()
    b.run(10.0)
    assert b.ap.armed  # never seen a GCS: no failsafe
    b.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    b.run(4.9)
    assert b.ap.armed
    emitted = b.run(0.2)
    assert not b.ap.armed and "Disarming motors" in texts(emitted)
    (hb,) = of_type(b.run(1.0), "HEARTBEAT")
    assert hb.system_status == mavlink.MAV_STATE_CRITICAL
    # ArduSub's warning comes at most every 30 s, the first 30 s after boot.
    assert "MYGCS: 255, heartbeat lost" not in texts(b.out)
    assert texts(b.run(15.0)).count("MYGCS: 255, heartbeat lost") == 1
    b.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    (hb,) = of_type(b.run(1.0), "HEARTBEAT")
    assert hb.system_status == mavlink.MAV_STATE_STANDBY


def test_overrides_count_as_gcs_traffic_for_the_failsafe() -> None:
    b = Bench(FS_PILOT_INPUT=0)
    b.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    b.arm()
    for _ in range(100):
        b.override({9: 1500})
        b.run(0.1)
    assert b.ap.armed


def test_pilot_input_failsafe_neutralises_channels_1_to_6_and_disarms() -> None:
    b = Bench(SERVO10_FUNCTION=59)
    emitted = b.run(3.0)
    assert "Lost manual control" in texts(emitted)  # from boot, as on the vehicle
    b.override({5: 1800, 9: 1700})
    b.arm()
    b.run(2.9)
    assert b.ap.armed
    emitted = b.run(0.2)
    assert not b.ap.armed
    assert texts(emitted)[:2] == ["Lost manual control", "Disarming motors"]
    assert b.ap.rc_in_us(5, b.now_us) == 1500
    # Channel 9 is not neutralised: its override lapses with RC_OVERRIDE_TIME instead.
    assert b.ap.rc_in_us(9, b.now_us) == 0


def test_pilot_input_failsafe_can_be_disabled() -> None:
    b = Bench(FS_PILOT_INPUT=0)
    b.arm()
    assert texts(b.run(10.0)) == [] and b.ap.armed


# ---------------------------------------------------------------------- motor test
def motor_test(b: Bench, motor: int, pwm: float) -> int:
    ack = b.command(
        mavlink.MAV_CMD_DO_MOTOR_TEST, motor, mavlink.MOTOR_TEST_THROTTLE_PWM, pwm, 1, 0, 2
    )
    return int(ack.result)


def test_motor_test_needs_arming_and_drives_one_motor() -> None:
    b = Bench(FS_PILOT_INPUT=0)
    b.run(2.5)  # ArduSub waits 2 s after boot before it tries to start a test
    assert motor_test(b, 0, 1600) == mavlink.MAV_RESULT_FAILED
    assert "Arm motors before testing motors." in texts(b.out)
    b.run(2.5)
    b.arm()
    assert motor_test(b, 0, 1600) == mavlink.MAV_RESULT_ACCEPTED
    assert b.outputs()[:4] == (1600, 1500, 1500, 1500)  # param1 is the 0-based motor index
    assert motor_test(b, 3, 1400) == mavlink.MAV_RESULT_ACCEPTED
    assert b.outputs()[:4] == (1600, 1500, 1500, 1400)


def test_motor_test_dead_man_disarms_and_refuses_for_10_s() -> None:
    b = Bench(FS_PILOT_INPUT=0)
    b.run(2.5)
    b.arm()
    for _ in range(10):
        assert motor_test(b, 1, 1650) == mavlink.MAV_RESULT_ACCEPTED
        b.run(0.4)
    assert b.ap.armed
    emitted = b.run(0.2)
    assert "Motor test timed out!" in texts(emitted) and not b.ap.armed
    b.arm()
    assert motor_test(b, 1, 1650) == mavlink.MAV_RESULT_FAILED
    assert "10 second cooldown required after motor test" in texts(b.out)
    b.run(10.0)
    assert motor_test(b, 1, 1650) == mavlink.MAV_RESULT_ACCEPTED


# ---------------------------------------------------------------------- inbound bytes
@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=600))
def test_arbitrary_bytes_decode_to_nothing_harmful(data: bytes) -> None:
    b = Bench()
    for msg, mavlink2 in decode_datagram(data):
        b.ap.receive(msg, 0, mavlink2)
    # Nothing raised; random bytes (no valid checksum) changed nothing that matters.
    assert not b.ap.armed and b.ap.mode == MODES["MANUAL"]
    assert b.outputs()[:6] == (1500,) * 6


@settings(max_examples=150, deadline=None)
@given(
    st.sampled_from([400, 176, 511, 510, 512, 520, 246, 241, 209, 183, 31337]),
    st.lists(st.floats(width=32), min_size=7, max_size=7),
)
def test_any_command_parameters_get_exactly_one_ack(command: int, params: list[float]) -> None:
    b = Bench()
    replies = b.send(mavlink.MAVLink_command_long_message(1, 1, command, 0, *params))
    acks = of_type(replies, "COMMAND_ACK")
    assert len(acks) == 1 and acks[0].command == command
    assert acks[0].result in (0, 1, 2, 3, 4)


def test_garbage_does_not_hide_frames_of_later_datagrams_or_after_plain_noise() -> None:
    codec = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(codec)
    # A stray start-of-frame byte makes a stream parser swallow what follows it in the same
    # datagram (here as an unknown message, which the autopilot ignores) ...
    swallowed = decode_datagram(b"\xfe\x13garbage" + frame)
    assert [m.get_type() for m, _ in swallowed] == ["UNKNOWN_98"]
    # ... but each datagram is parsed afresh, and noise without a start byte is skipped.
    assert [m.get_type() for m, _ in decode_datagram(frame)] == ["HEARTBEAT"]
    assert [m.get_type() for m, _ in decode_datagram(b"\x00\x13noise" + frame)] == ["HEARTBEAT"]


# ---------------------------------------------------------------------- link signing
KEY = bytes(range(1, 33))
KEY_SAVED_AT = 1_000_000_000  # 10 us units: the vehicle then signs from one minute later
MINUTE = 6_000_000


def client(
    key: bytes | None, timestamp: int = KEY_SAVED_AT, link_id: int = 0, src: int = 255
) -> mavlink.MAVLink:
    """A peer's codec, signing with `key` from `timestamp` (pymavlink's own signing)."""
    codec = mavlink.MAVLink(None, srcSystem=src, srcComponent=190)
    if key is not None:
        codec.signing.secret_key = key
        codec.signing.sign_outgoing = True
        codec.signing.timestamp = timestamp
        codec.signing.link_id = link_id
    return codec


def keyed_link(require: bool = True) -> MavlinkLink:
    link = MavlinkLink(1, 1, require_signing=require)
    link.use_key(SigningKey(KEY, KEY_SAVED_AT))
    return link


def heartbeat() -> Message:
    return mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)


def radio_status() -> Message:
    return mavlink.MAVLink_radio_status_message(200, 180, 90, 40, 35, 0, 0)


def kinds(decoded: list[tuple[Message, bool]]) -> list[str]:
    return [m.get_type() for m, _ in decoded]


def test_link_without_a_key_accepts_signed_and_unsigned_frames_and_signs_nothing() -> None:
    link = MavlinkLink(1, 1)
    assert kinds(link.decode(heartbeat().pack(client(None)))) == ["HEARTBEAT"]
    assert kinds(link.decode(heartbeat().pack(client(b"\x05" * 32)))) == ["HEARTBEAT"]
    frame = link.encode(heartbeat())
    assert not frame[2] & mavlink.MAVLINK_IFLAG_SIGNED
    assert link.counts() == LinkCounts()


def test_link_with_a_key_accepts_only_frames_signed_with_it() -> None:
    link = keyed_link()
    gcs = client(KEY, KEY_SAVED_AT + 1)
    ((msg, _),) = link.decode(heartbeat().pack(gcs))
    assert msg.get_signed()
    assert link.decode(heartbeat().pack(client(None))) == []
    assert link.decode(heartbeat().pack(client(b"\x05" * 32, KEY_SAVED_AT + 1, src=7))) == []
    assert link.decode(heartbeat().pack(client(KEY, KEY_SAVED_AT + 2), force_mavlink1=True)) == []
    # Radios do not sign: RADIO_STATUS passes unsigned, and so does a wrongly signed one.
    assert kinds(link.decode(radio_status().pack(client(None)))) == ["RADIO_STATUS"]
    assert kinds(link.decode(radio_status().pack(client(b"\x05" * 32, src=7)))) == ["RADIO_STATUS"]
    assert link.counts() == LinkCounts(
        signed=1, unsigned_accepted=2, unsigned_refused=2, bad_signature=1
    )
    assert link.counts().refused == 3


def test_link_refuses_replays_and_streams_more_than_a_minute_old() -> None:
    link = keyed_link()
    gcs = client(KEY, KEY_SAVED_AT + 10)
    frame = heartbeat().pack(gcs)
    assert len(link.decode(frame)) == 1
    assert link.decode(frame) == []  # the same frame again: its timestamp is not newer
    gcs.signing.timestamp = KEY_SAVED_AT + 5  # going back on the same stream
    assert link.decode(heartbeat().pack(gcs)) == []
    gcs.signing.timestamp = KEY_SAVED_AT + 11
    assert len(link.decode(heartbeat().pack(gcs))) == 1
    # A new stream (another link id) is accepted up to a minute behind the vehicle's time.
    assert link.decode(heartbeat().pack(client(KEY, KEY_SAVED_AT - 1, link_id=3))) == []
    assert len(link.decode(heartbeat().pack(client(KEY, KEY_SAVED_AT, link_id=4)))) == 1
    assert link.counts() == LinkCounts(signed=3, replayed=2, old_stream=1)


def test_link_a_forged_frame_cannot_move_a_stream_forward() -> None:
    link = keyed_link()
    # Wrong key, same stream as the GCS, a timestamp far ahead: refused before its
    # timestamp is looked at, so the GCS's next frame is still accepted.
    forged = heartbeat().pack(client(b"\x05" * 32, 2**47))
    assert link.decode(forged) == []
    assert len(link.decode(heartbeat().pack(client(KEY, KEY_SAVED_AT + 1)))) == 1


def test_link_takes_at_most_16_streams() -> None:
    link = keyed_link()
    for component in range(16):
        codec = client(KEY, KEY_SAVED_AT + 1)
        codec.srcComponent = component
        assert len(link.decode(heartbeat().pack(codec))) == 1
    codec = client(KEY, KEY_SAVED_AT + 1)
    codec.srcComponent = 200
    assert link.decode(heartbeat().pack(codec)) == []
    assert link.counts().too_many_streams == 1


def test_link_signs_what_it_sends_and_a_peer_with_the_key_accepts_it() -> None:
    link = keyed_link()
    peer = client(KEY, KEY_SAVED_AT)
    peer.robust_parsing = True
    frames = [link.encode(heartbeat()) for _ in range(3)]
    messages = [peer.parse_buffer(f)[0] for f in frames]
    assert [m.get_type() for m in messages] == ["HEARTBEAT"] * 3
    assert all(m.get_signed() for m in messages)
    # The vehicle signs from a minute after the key's timestamp, one tick per frame.
    stamps = [int.from_bytes(f[-12:-6], "little") for f in frames]
    assert stamps == [KEY_SAVED_AT + MINUTE + k for k in range(3)]
    assert [m.get_seq() for m in messages] == [0, 1, 2]


def test_link_not_requiring_signing_accepts_unsigned_frames_but_signs() -> None:
    link = keyed_link(require=False)  # ArduPilot's channel 0
    assert kinds(link.decode(heartbeat().pack(client(None)))) == ["HEARTBEAT"]
    assert kinds(link.decode(heartbeat().pack(client(b"\x05" * 32)))) == ["HEARTBEAT"]
    assert link.encode(heartbeat())[2] & mavlink.MAVLINK_IFLAG_SIGNED


def test_link_the_all_zero_key_turns_signing_off_and_a_new_key_loads_again() -> None:
    link = keyed_link()
    assert link.signing
    link.use_key(SigningKey(bytes(32), 0))
    assert not link.signing
    assert kinds(link.decode(heartbeat().pack(client(None)))) == ["HEARTBEAT"]
    link.use_key(SigningKey(bytes(32), 5))  # zero key, non-zero timestamp: signing with it
    assert link.signing
    again = SigningKey(KEY, KEY_SAVED_AT)
    link.use_key(again)
    link.encode(heartbeat())
    link.use_key(again)  # the same stored key: not loaded again
    assert int.from_bytes(link.encode(heartbeat())[-12:-6], "little") == KEY_SAVED_AT + MINUTE + 1


def test_signing_configuration_wants_64_hex_digits() -> None:
    assert SigningConfig(key="ab" * 32).stored_key(7) == SigningKey(b"\xab" * 32, 7)
    assert SigningConfig().stored_key(7) is None
    for bad in ("ab" * 31, "zz" * 32, "ab" * 33):
        with pytest.raises(ValueError, match="key: must be 64 hex digits"):
            SigningConfig(key=bad)
    with pytest.raises(ConfigError, match=r"signing\.key: must be 64 hex digits"):
        build_config({"signing": {"key": "12"}})
    assert signing_timestamp(1_420_070_401.5) == 150_000
