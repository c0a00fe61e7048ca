"""Vehicle session state machine against a scripted ArduSub, in simulated time, no sockets."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.mavlink.link import MavlinkCodec, MavMessage
from rov_companion.mavlink.session import VehicleSession
from rov_companion.mavlink.session_types import (
    EventKind,
    Passthrough,
    Phase,
    SessionConfig,
    SessionEvent,
    SessionOutput,
)

PASSTHROUGH = (Passthrough(1, 11), Passthrough(2, 12), Passthrough(4, 14), Passthrough(3, 13))


def _good_params() -> dict[str, float]:
    return {
        "SERVO1_FUNCTION": 61.0,
        "SERVO2_FUNCTION": 62.0,
        "SERVO3_FUNCTION": 63.0,
        "SERVO4_FUNCTION": 64.0,
        "RC_OVERRIDE_TIME": 0.5,
        "MAV_GCS_SYSID": 255.0,
    }


@dataclass
class FakeArduSub:
    """Answers the session as ArduSub would: params, COMMAND_ACK, heartbeats, reboot."""

    params: dict[str, float] = field(default_factory=_good_params)
    drop_requests: int = 0
    ack_results: dict[int, int] = field(default_factory=dict)
    armed: bool = False
    custom_mode: int = 2  # ALT_HOLD
    boot_ms: int = 30_000
    streaming: bool = False
    rebooted: int = 0
    down_ticks: int = 0
    reboot_ticks: int = 20
    seen: list[MavMessage] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._tx = MavlinkCodec(1, 1)
        self._rx = MavlinkCodec(255, 191)

    def frame(self, msg: MavMessage, src: tuple[int, int] = (1, 1)) -> MavMessage:
        codec = self._tx if src == (1, 1) else MavlinkCodec(*src)
        (out,) = self._rx.decode(codec.encode(msg), datagram=True)
        return out

    def heartbeat(self, src: tuple[int, int] = (1, 1)) -> MavMessage:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        )
        return self.frame(
            mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_SUBMARINE,
                mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                base,
                self.custom_mode,
                3,
                3,
            ),
            src,
        )

    def position(self) -> MavMessage:
        return self.frame(
            mav.MAVLink_local_position_ned_message(self.boot_ms, 0.2, -0.5, 0.5, 0, 0, 0)
        )

    def attitude(self) -> MavMessage:
        return self.frame(mav.MAVLink_attitude_message(self.boot_ms, 0, 0, 0.17, 0, 0, 0))

    def answer(self, out: SessionOutput) -> list[MavMessage]:
        replies: list[MavMessage] = []
        for m in out.messages:
            self.seen.append(m)
            if self.drop_requests > 0:
                self.drop_requests -= 1
                continue
            kind = m.get_type()
            if kind == "PARAM_REQUEST_READ":
                name = m.param_id
                if name in self.params:
                    replies.append(self._param_value(name))
            elif kind == "PARAM_SET":
                self.params[m.param_id] = float(m.param_value)
                replies.append(self._param_value(m.param_id))
            elif kind == "COMMAND_LONG":
                result = self.ack_results.get(m.command, mav.MAV_RESULT_ACCEPTED)
                replies.append(self.frame(mav.MAVLink_command_ack_message(m.command, result)))
                if result != mav.MAV_RESULT_ACCEPTED:
                    continue
                if m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                    self.armed = m.param1 == 1.0
                elif m.command == mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
                    # Silent (2 s by default), then up again with a new clock and default rates.
                    self.rebooted += 1
                    self.boot_ms = 100
                    self.down_ticks = self.reboot_ticks
                    self.streaming = False
                elif m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                    self.streaming = True
        return replies

    def _param_value(self, name: str) -> MavMessage:
        return self.frame(
            mav.MAVLink_param_value_message(
                name.encode(), self.params[name], mav.MAV_PARAM_TYPE_REAL32, len(self.params), 0
            )
        )


class Harness:
    """Closes the loop session <-> fake autopilot in simulated time (0.1 s ticks)."""

    def __init__(self, config: SessionConfig, ardusub: FakeArduSub) -> None:
        self.session = VehicleSession(config)
        self.ardusub = ardusub
        self.now_s = 0.0
        self.events: list[SessionEvent] = []
        self.heartbeats = True

    def _feed(self, out: SessionOutput) -> None:
        pending = [out]
        while pending:
            o = pending.pop()
            self.events.extend(o.events)
            for reply in self.ardusub.answer(o):
                pending.append(self.session.handle(reply, self.now_s))

    def run(self, seconds: float, position: bool = True) -> None:
        end = self.now_s + seconds
        while self.now_s < end - 1e-9:
            self.now_s += 0.1
            self.ardusub.boot_ms += 100
            if self.ardusub.down_ticks > 0:
                self.ardusub.down_ticks -= 1
                self.ardusub.boot_ms = 0  # its clock starts when it is up again
                self._feed(self.session.poll(self.now_s))
                continue
            second = round(self.now_s * 10) % 10 == 0
            if not self.ardusub.streaming and second:
                # ArduSub's default rate of ATTITUDE (stream group EXTRA1): 1 Hz.
                self._feed(self.session.handle(self.ardusub.attitude(), self.now_s))
            if self.heartbeats and second:
                self._feed(self.session.handle(self.ardusub.heartbeat(), self.now_s))
            if self.ardusub.streaming:
                self._feed(self.session.handle(self.ardusub.attitude(), self.now_s))
                if position:
                    self._feed(self.session.handle(self.ardusub.position(), self.now_s))
            self._feed(self.session.poll(self.now_s))

    def kinds(self) -> list[EventKind]:
        return [e.kind for e in self.events]

    def texts(self, kind: EventKind) -> list[str]:
        return [e.text for e in self.events if e.kind is kind]


def _config(**kw: object) -> SessionConfig:
    return SessionConfig(passthrough=PASSTHROUGH, **kw)  # type: ignore[arg-type]


def test_locks_on_to_1_1_only() -> None:
    h = Harness(_config(), FakeArduSub())
    out = h.session.handle(h.ardusub.heartbeat(src=(1, 194)), 0.0)
    assert out.messages == () and out.events == ()
    assert h.session.phase is Phase.WAITING_HEARTBEAT
    out = h.session.handle(h.ardusub.heartbeat(), 0.0)
    assert [e.kind for e in out.events] == [EventKind.LOCKED]
    kinds = [m.get_type() for m in out.messages]
    assert kinds.count("PARAM_REQUEST_READ") == 6
    intervals = [m for m in out.messages if m.get_type() == "COMMAND_LONG"]
    assert {(m.command, m.param1, m.param2) for m in intervals} == {
        (mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 100_000.0),
        (mav.MAV_CMD_SET_MESSAGE_INTERVAL, 32.0, 100_000.0),
        (mav.MAV_CMD_SET_MESSAGE_INTERVAL, 65.0, 100_000.0),
        # SERVO_OUTPUT_RAW at its own interval: when an override acts.
        (mav.MAV_CMD_SET_MESSAGE_INTERVAL, 36.0, 20_000.0),
    }
    assert all(m.target_system == 1 and m.target_component == 1 for m in out.messages)


def test_happy_path_reaches_ready() -> None:
    h = Harness(_config(), FakeArduSub())
    h.run(3.0)
    assert h.session.ready
    assert h.session.found["SERVO4_FUNCTION"] == 64.0
    assert EventKind.READY in h.kinds()
    assert EventKind.WARNING not in h.kinds()
    assert h.texts(EventKind.PARAM)[-1].startswith("passthrough ok")


def test_waits_and_says_so_without_a_position_estimate() -> None:
    h = Harness(_config(position_report_s=10.0), FakeArduSub())
    h.run(25.0, position=False)
    assert h.session.phase is Phase.WAITING_POSITION and not h.session.ready
    waits = h.texts(EventKind.WAITING_POSITION)
    assert len(waits) == 3  # once on entry, then every 10 s
    assert "LOCAL_POSITION_NED" in waits[0]
    h.run(0.2)
    assert h.session.ready


def test_lost_requests_are_retried() -> None:
    ardusub = FakeArduSub(drop_requests=10)
    h = Harness(_config(retry_s=0.5, attempts=5), ardusub)
    h.run(5.0)
    assert h.session.ready
    reads = [m for m in ardusub.seen if m.get_type() == "PARAM_REQUEST_READ"]
    assert len(reads) > 6


def test_wrong_function_is_refused_with_the_reason() -> None:
    ardusub = FakeArduSub()
    ardusub.params["SERVO1_FUNCTION"] = 33.0
    h = Harness(_config(), ardusub)
    h.run(3.0)
    assert h.session.phase is Phase.REFUSED and not h.session.ready
    reason = h.session.refusal or ""
    assert "SERVO1_FUNCTION is 33 (Motor1)" in reason and "61 (RCIN11)" in reason
    assert not any(m.get_type() == "PARAM_SET" for m in ardusub.seen)


def test_set_params_without_reboot_permission_refuses_after_setting() -> None:
    ardusub = FakeArduSub()
    ardusub.params["SERVO3_FUNCTION"] = 35.0
    h = Harness(_config(set_params=True, allow_reboot=False), ardusub)
    h.run(3.0)
    assert ardusub.params["SERVO3_FUNCTION"] == 63.0
    assert h.session.phase is Phase.REFUSED
    assert "SERVO3_FUNCTION 35 -> 63" in (h.session.refusal or "")
    assert "reboot" in (h.session.refusal or "")
    assert ardusub.rebooted == 0


def test_set_params_and_reboot_when_allowed() -> None:
    ardusub = FakeArduSub()
    ardusub.params["SERVO1_FUNCTION"] = 33.0
    ardusub.params["RC_OVERRIDE_TIME"] = 3.0
    h = Harness(_config(set_params=True, allow_reboot=True, rc_override_time_s=0.5), ardusub)
    h.run(5.0)
    assert ardusub.rebooted == 1
    assert ardusub.params["SERVO1_FUNCTION"] == 61.0
    assert ardusub.params["RC_OVERRIDE_TIME"] == 0.5
    assert EventKind.REBOOT in h.kinds() and EventKind.REBOOTED in h.kinds()
    assert h.session.ready


def test_no_reboot_while_armed() -> None:
    ardusub = FakeArduSub(armed=True)
    ardusub.params["SERVO1_FUNCTION"] = 33.0
    h = Harness(_config(set_params=True, allow_reboot=True), ardusub)
    h.run(3.0)
    assert ardusub.rebooted == 0
    assert "armed" in (h.session.refusal or "")


@pytest.mark.parametrize(
    ("value", "warned"), [(-1.0, "forever"), (3.0, "3 s"), (0.5, None), (1.0, None)]
)
def test_override_time_warning(value: float, warned: str | None) -> None:
    ardusub = FakeArduSub()
    ardusub.params["RC_OVERRIDE_TIME"] = value
    h = Harness(_config(max_rc_override_time_s=1.0), ardusub)
    h.run(3.0)
    assert h.session.ready
    warnings = h.texts(EventKind.WARNING)
    if warned is None:
        assert warnings == []
    else:
        assert len(warnings) == 1 and warned in warnings[0]


def test_override_time_zero_is_refused() -> None:
    ardusub = FakeArduSub()
    ardusub.params["RC_OVERRIDE_TIME"] = 0.0
    h = Harness(_config(), ardusub)
    h.run(3.0)
    assert "RC_OVERRIDE_TIME is 0" in (h.session.refusal or "")


def test_gcs_id_mismatch_is_refused() -> None:
    h = Harness(_config(gcs_system_id=200), FakeArduSub())
    h.run(3.0)
    assert h.session.phase is Phase.REFUSED
    assert "GCS id is 255" in (h.session.refusal or "")


def test_old_firmware_gcs_id_name() -> None:
    ardusub = FakeArduSub()
    del ardusub.params["MAV_GCS_SYSID"]
    ardusub.params["SYSID_MYGCS"] = 255.0
    h = Harness(_config(retry_s=0.3, attempts=3), ardusub)
    h.run(4.0)
    assert h.session.ready
    assert h.session.found["SYSID_MYGCS"] == 255.0


def test_missing_servo_parameter_is_refused() -> None:
    ardusub = FakeArduSub()
    del ardusub.params["SERVO4_FUNCTION"]
    h = Harness(_config(retry_s=0.3, attempts=3), ardusub)
    h.run(3.0)
    assert "SERVO4_FUNCTION does not exist" in (h.session.refusal or "")


def test_heartbeat_loss_and_return() -> None:
    h = Harness(_config(heartbeat_timeout_s=3.0), FakeArduSub())
    h.run(3.0)
    assert h.session.ready
    h.heartbeats = False
    h.run(2.5)
    assert h.session.alive
    h.run(1.5)
    assert not h.session.alive and not h.session.ready
    assert h.kinds().count(EventKind.HEARTBEAT_LOST) == 1
    h.heartbeats = True
    h.run(3.0)
    assert EventKind.HEARTBEAT_BACK in h.kinds()
    assert h.session.ready


def test_arm_and_disarm_are_reported() -> None:
    h = Harness(_config(), FakeArduSub())
    h.run(3.0)
    h._feed(h.session.request_arm(True, h.now_s))
    h.run(1.1)
    assert h.session.armed and EventKind.ARMED in h.kinds()
    cmd = [m for m in h.ardusub.seen if m.get_type() == "COMMAND_LONG" and m.command == 400]
    assert cmd[0].param1 == 1.0
    h.ardusub.armed = False  # e.g. the pilot disarmed from QGroundControl
    h.run(1.1)
    assert not h.session.armed and EventKind.DISARMED in h.kinds()


def test_arm_refusal_is_reported() -> None:
    ardusub = FakeArduSub(ack_results={mav.MAV_CMD_COMPONENT_ARM_DISARM: mav.MAV_RESULT_DENIED})
    h = Harness(_config(), ardusub)
    h.run(3.0)
    h._feed(h.session.request_arm(True, h.now_s))
    h.run(1.1)
    assert not h.session.armed
    assert any("arm: refused" in t for t in h.texts(EventKind.COMMAND_FAILED))


def test_acks_for_other_systems_are_ignored() -> None:
    h = Harness(_config(), FakeArduSub())
    h.run(3.0)
    out = h.session.request_arm(True, h.now_s)
    assert len(out.messages) == 1
    other = h.ardusub.frame(
        mav.MAVLink_command_ack_message(400, mav.MAV_RESULT_DENIED, 0, 0, 250, 1)
    )
    assert h.session.handle(other, h.now_s).events == ()
    h._feed(out)
    h.run(1.1)
    assert h.session.armed and EventKind.COMMAND_FAILED not in h.kinds()


def test_reboot_seen_in_the_clock_restarts_the_set_up() -> None:
    h = Harness(_config(), FakeArduSub())
    h.run(3.0)
    assert h.session.ready
    h.ardusub.boot_ms = 500  # someone rebooted the autopilot; heartbeats never stopped
    h.run(0.1)
    assert EventKind.REBOOTED in h.kinds()
    h.run(3.0)
    assert h.session.ready


def test_quiet_stream_is_requested_again() -> None:
    h = Harness(_config(stream_quiet_s=3.0), FakeArduSub())
    h.run(3.0)
    before = sum(1 for m in h.ardusub.seen if m.get_type() == "COMMAND_LONG")
    h.run(4.0, position=False)  # a ground station reset the rates
    after = [m for m in h.ardusub.seen if m.get_type() == "COMMAND_LONG"][before:]
    assert any(m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL and m.param1 == 32.0 for m in after)


@pytest.mark.parametrize("name", ["SERVO2_FUNCTION", "RC_OVERRIDE_TIME", "MAV_GCS_SYSID"])
@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_parameter_is_refused_not_raised(name: str, value: float) -> None:
    ardusub = FakeArduSub()
    ardusub.params[name] = value
    h = Harness(_config(), ardusub)
    h.run(3.0)
    assert h.session.phase is Phase.REFUSED
    assert name.split("_")[0] in (h.session.refusal or "") or "GCS id" in (h.session.refusal or "")


def test_recheck_clears_a_refusal_once_the_parameters_are_right() -> None:
    ardusub = FakeArduSub()
    ardusub.params["MAV_GCS_SYSID"] = 1.4e-45  # one garbled value
    h = Harness(_config(), ardusub)
    h.run(3.0)
    assert h.session.phase is Phase.REFUSED and "GCS id" in (h.session.refusal or "")
    ardusub.params["MAV_GCS_SYSID"] = 255.0
    h.run(2.0)
    assert h.session.phase is Phase.REFUSED  # a refusal stands until asked
    out = h.session.recheck(h.now_s)
    assert [m.get_type() for m in out.messages].count("PARAM_REQUEST_READ") == 6
    assert out.events[0].text.startswith("reading the vehicle's parameters again (refused: ")
    h._feed(out)
    h.run(0.5)
    assert h.session.ready and h.session.refusal is None


def test_recheck_keeps_refusing_with_the_reason_while_still_wrong() -> None:
    h = Harness(_config(gcs_system_id=200), FakeArduSub())
    h.run(3.0)
    reason = h.session.refusal
    assert h.session.phase is Phase.REFUSED and reason is not None
    refusals = len(h.texts(EventKind.REFUSED))
    h._feed(h.session.recheck(h.now_s))
    h.run(1.0)
    assert h.session.phase is Phase.REFUSED and h.session.refusal == reason
    assert h.texts(EventKind.REFUSED)[refusals:] == [f"cannot track: {reason}"]


def test_recheck_does_nothing_unless_refused_and_alive() -> None:
    h = Harness(_config(), FakeArduSub())
    assert h.session.recheck(0.0) == SessionOutput()  # no autopilot yet
    h.run(3.0)
    assert h.session.ready
    assert h.session.recheck(h.now_s) == SessionOutput()
    assert h.session.ready


@pytest.mark.parametrize("src", [(1, 2), (2, 1), (255, 190)])
def test_parameters_and_clocks_from_others_change_nothing(src: tuple[int, int]) -> None:
    """A forged PARAM_VALUE or stepped-back clock from anyone but 1/1 is ignored."""
    h = Harness(_config(), FakeArduSub())
    h.run(3.0)
    assert h.session.ready
    forged = mav.MAVLink_param_value_message(
        b"MAV_GCS_SYSID", 1.4e-45, mav.MAV_PARAM_TYPE_REAL32, 6, 0
    )
    back = mav.MAVLink_attitude_message(h.ardusub.boot_ms - 5000, 0, 0, 0, 0, 0, 0)
    for msg in (forged, back, h.ardusub.heartbeat(src)):
        out = h.session.handle(h.ardusub.frame(msg, src), h.now_s)
        assert out == SessionOutput()
    h.run(1.0)
    assert h.session.ready and h.session.found["MAV_GCS_SYSID"] == 255.0
    assert EventKind.REBOOTED not in h.kinds()


def test_power_on_set_up_sees_its_reboot_however_short_the_uptime() -> None:
    """Powered on together: the set-up reboots the autopilot 1 s after its boot, the restart
    takes 0.5 s and the first sample comes 0.5 s after it: the clock steps back by 0.5 s
    only, and no heartbeat gap is longer than a normal one."""
    ardusub = FakeArduSub(boot_ms=0, reboot_ticks=5)
    ardusub.params["SERVO1_FUNCTION"] = 33.0
    h = Harness(_config(set_params=True, allow_reboot=True), ardusub)
    h.run(3.0)
    assert ardusub.rebooted == 1
    assert "autopilot rebooted (time_boot_ms stepped back)" in h.texts(EventKind.REBOOTED)
    assert h.session.ready


def test_unasked_short_restart_is_confirmed_and_its_first_samples_held() -> None:
    """Up 1.5 s, restarted by someone else: a 1.4 s step back, confirmed by the new clock."""
    h = Harness(_config(), FakeArduSub(boot_ms=0))
    h.run(1.5)
    assert h.session.ready
    ardusub, session = h.ardusub, h.session
    ardusub.boot_ms = 100
    currents = []
    for k in range(20):
        now = h.now_s + 0.1 * (k + 1)
        ardusub.boot_ms += 100
        out = session.handle(ardusub.attitude(), now)
        h.events.extend(out.events)
        currents.append(out.current)
        h.events.extend(session.poll(now).events)
    assert "autopilot restarted (time_boot_ms stepped back)" in h.texts(EventKind.REBOOTED)
    first = currents.index(True)
    assert 4 <= first <= 6  # held for 0.5 s, until the new clock confirmed the restart
    # Then the new boot's, but for a moment those that reach the last 0.5 s of the old boot
    # cannot be told from late datagrams of it and are dropped too.
    assert all(currents[first + 6 :])
    assert session.phase is Phase.CONFIGURING


def test_link_back_after_the_reboot_command_is_the_reboot() -> None:
    ardusub = FakeArduSub(boot_ms=50_000, reboot_ticks=0)
    ardusub.params["SERVO2_FUNCTION"] = 34.0
    h = Harness(_config(set_params=True, allow_reboot=True), ardusub)
    h.session.link_up(0.0)
    ardusub.boot_ms = 50_000
    while h.session.phase is not Phase.REBOOTING:
        h.run(0.1)
    ardusub.boot_ms = 60_000  # a clock that does not step back: only the link tells
    h.events.extend(h.session.link_up(h.now_s).events)
    assert "autopilot rebooted (the link came back)" in h.texts(EventKind.REBOOTED)
    h.run(2.0)
    assert h.session.ready


def test_a_reboot_that_left_no_trace_is_asked_for_again() -> None:
    ardusub = FakeArduSub(reboot_ticks=0)
    ardusub.params["SERVO2_FUNCTION"] = 34.0
    h = Harness(_config(set_params=True, allow_reboot=True, reboot_retry_s=5.0), ardusub)
    while h.session.phase is not Phase.REBOOTING:
        h.run(0.1)
    ardusub.boot_ms = 10**7  # its new clock starts past the old one, no gap, no link to drop
    h.run(6.0)
    assert ardusub.rebooted == 2
    assert any("asking again" in t for t in h.texts(EventKind.REBOOT))
    assert h.session.ready
