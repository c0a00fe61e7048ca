"""The preflight's verdicts (rov_companion.ground.check) on observations written out by hand."""

from __future__ import annotations

import dataclasses

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.ground.check import (
    EXIT_FAIL,
    EXIT_OK,
    EXIT_WARN,
    Expectations,
    Item,
    Level,
    Observation,
    Stream,
    evaluate,
    exit_code,
    firmware_text,
    format_text,
    measured_ms,
)
from rov_companion.ground.protocol import GROUND_TELEMETRY_NAMES
from rov_companion.mavlink.session_types import Passthrough

EXPECTED = Expectations(passthrough=(Passthrough(1, 11), Passthrough(2, 12)))
SUB = {"type": mav.MAV_TYPE_SUBMARINE, "autopilot": mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
       "base_mode": 0, "system_status": 3}  # fmt: skip
GOOD_PARAMS = {
    "SERVO1_FUNCTION": 61.0, "SERVO2_FUNCTION": 62.0, "RC_OVERRIDE_TIME": 0.5,
    "MAV_GCS_SYSID": 255.0, "FRAME_CONFIG": 1.0, "FS_GCS_ENABLE": 2.0, "FS_GCS_TIMEOUT": 5.0,
    "FS_PILOT_INPUT": 2.0, "FS_PILOT_TIMEOUT": 3.0,
}  # fmt: skip
GOOD = Observation(
    listen_s=3.0,
    heartbeat=SUB,
    flight_sw_version=(4 << 24) | (1 << 16) | (2 << 8) | 255,
    params=GOOD_PARAMS,
    streams={"ATTITUDE": Stream(31, 10.0, 0.05), "LOCAL_POSITION_NED": Stream(30, 9.9, 0.08)},
    frames=200,
    transport_ms=1.0,
    round_trip_ms=2.0,
)


def _by_name(items: list[Item]) -> dict[str, Item]:
    return {i.name: i for i in items}


def _with(**params: float) -> Observation:
    return dataclasses.replace(GOOD, params={**GOOD_PARAMS, **params})


def test_a_vehicle_set_up_for_the_daemon_is_all_ok() -> None:
    items = evaluate(GOOD, EXPECTED)
    assert [i.level for i in items] == [Level.OK] * len(items)
    assert exit_code(items) == EXIT_OK
    assert len(items) == 15  # 13 points and one per output
    assert _by_name(items)["firmware"].found == "ArduSub 4.1.2 (official)"


def test_silence_is_one_fail_naming_what_to_check() -> None:
    items = evaluate(Observation(listen_s=5.0), EXPECTED)
    assert [(i.name, i.level) for i in items] == [("vehicle", Level.FAIL)]
    assert "--connect" in items[0].fix and exit_code(items) == EXIT_FAIL


def test_motor_output_is_a_fail_with_the_value_to_set() -> None:
    item = _by_name(evaluate(_with(SERVO2_FUNCTION=34.0), EXPECTED))["SERVO2_FUNCTION"]
    assert item.level is Level.FAIL
    assert item.found == "34 (Motor2); RC channel 12 passthrough needs 62 (RCIN12)"
    assert item.fix.startswith("set SERVO2_FUNCTION = 62 and reboot the autopilot")


@pytest.mark.parametrize(
    ("value", "level"), [(0.0, Level.FAIL), (-1.0, Level.WARN), (3.0, Level.WARN), (1.0, Level.OK)]
)
def test_override_time(value: float, level: Level) -> None:
    assert _by_name(evaluate(_with(RC_OVERRIDE_TIME=value), EXPECTED))["RC_OVERRIDE_TIME"].level \
        is level  # fmt: skip


def test_other_gcs_id_is_a_fail_and_the_old_parameter_name_is_read() -> None:
    params = {k: v for k, v in GOOD_PARAMS.items() if k != "MAV_GCS_SYSID"}
    obs = dataclasses.replace(GOOD, params={**params, "SYSID_MYGCS": 254.0})
    item = _by_name(evaluate(obs, EXPECTED))["SYSID_MYGCS"]
    assert item.level is Level.FAIL and "set SYSID_MYGCS = 255" in item.fix


def test_failsafes_off_are_warnings() -> None:
    items = _by_name(evaluate(_with(FS_GCS_ENABLE=0.0, FS_PILOT_INPUT=0.0), EXPECTED))
    assert items["FS_GCS_ENABLE"].level is Level.WARN
    assert items["FS_PILOT_INPUT"].level is Level.WARN
    assert exit_code(list(items.values())) == EXIT_WARN


def test_rates_are_those_received_against_the_controller_period() -> None:
    slow = dataclasses.replace(GOOD, streams={"ATTITUDE": Stream(4, 1.0, 0.4)})
    items = _by_name(evaluate(slow, EXPECTED))
    rate = items["ATTITUDE rate"]
    assert rate.level is Level.WARN and "needs 10 Hz" in rate.found
    assert items["position"].level is Level.WARN
    assert items["position"].found.startswith("no LOCAL_POSITION_NED")
    stale = dataclasses.replace(
        GOOD, streams={**GOOD.streams, "LOCAL_POSITION_NED": Stream(30, 10.0, 1.5)}
    )
    assert _by_name(evaluate(stale, EXPECTED))["position"].level is Level.WARN


def test_signing_against_the_configuration() -> None:
    keyed = dataclasses.replace(EXPECTED, signing_key=True, require_autopilot_signing=True)
    assert _by_name(evaluate(GOOD, keyed))["signing"].level is Level.FAIL  # autopilot unsigned
    signed = dataclasses.replace(GOOD, frames_signed=200, frames_verified=200)
    assert _by_name(evaluate(signed, keyed))["signing"].level is Level.OK
    assert _by_name(evaluate(signed, EXPECTED))["signing"].level is Level.FAIL  # we have no key
    refused = dataclasses.replace(GOOD, frames_refused=5)
    assert _by_name(evaluate(refused, keyed))["signing"].level is Level.FAIL


def test_not_an_ardusub_is_a_fail() -> None:
    rover = dataclasses.replace(GOOD, heartbeat={**SUB, "type": mav.MAV_TYPE_GROUND_ROVER})
    assert _by_name(evaluate(rover, EXPECTED))["vehicle"].level is Level.FAIL
    old = dataclasses.replace(GOOD, flight_sw_version=3 << 24)
    assert _by_name(evaluate(old, EXPECTED))["firmware"].level is Level.FAIL


def test_text_report_puts_each_fix_under_its_line() -> None:
    items = evaluate(_with(SERVO1_FUNCTION=33.0), EXPECTED)
    text = format_text(items, "header").splitlines()
    fail = next(k for k, line in enumerate(text) if line.startswith("FAIL"))
    assert "SERVO1_FUNCTION" in text[fail] and "fix: set SERVO1_FUNCTION = 61" in text[fail + 1]
    assert text[-1] == "14 OK, 0 WARN, 1 FAIL"
    assert firmware_text((4 << 24) | (7 << 16)) == "4.7.0 (dev)"


def test_pilot_input_and_the_daemons_mode_are_reported() -> None:
    items = _by_name(evaluate(GOOD, EXPECTED))
    assert items["pilot input"].found.startswith("no RC_CHANNELS")
    assert items["daemon"].found == "not heard on this link"
    seen = dataclasses.replace(GOOD, pilot_rc_us=(1500, 1620, 1500), daemon_mode=5)
    items = _by_name(evaluate(seen, EXPECTED))
    assert items["pilot input"].found == "sticks seen: yaw 1500, forward 1620, lateral 1500 us"
    assert items["daemon"].found == "heard: manual"
    none = dataclasses.replace(GOOD, pilot_rc_us=(0, 0, 0), daemon_mode=42)
    items = _by_name(evaluate(none, EXPECTED))
    assert "no joystick" in items["pilot input"].found
    assert items["daemon"].found == "heard: mode 42"


def test_latency_is_the_timesync_transport_and_what_the_daemon_measured() -> None:
    item = _by_name(evaluate(GOOD, EXPECTED))["latency"]
    assert item.level is Level.OK and item.found.startswith("transport 1 ms (TIMESYNC")
    heard = dataclasses.replace(
        GOOD, daemon_delays={"transport": 150.0, "actuation": 48.0, "horizon": 198.0}
    )
    found = _by_name(evaluate(heard, EXPECTED))["latency"].found
    assert "the daemon measures transport 150 ms, actuation 48 ms, predicts 198 ms ahead" in found
    silent = dataclasses.replace(GOOD, transport_ms=None, round_trip_ms=None)
    item = _by_name(evaluate(silent, EXPECTED))["latency"]
    assert item.level is Level.WARN and "actuation_latency_s" in item.fix


def test_latency_shows_the_daemons_margin_and_what_it_was_computed_for() -> None:
    daemon = {"transport": 150.0, "actuation": 48.0, "horizon": 198.0, "margin_ms": 61.0,
              "loop_dly": 348.0, "mrg_act": 48.0, "act_src": 1.0, "mrg_lag": 83.0,
              "lag_src": 3.0}  # fmt: skip
    found = _by_name(evaluate(dataclasses.replace(GOOD, daemon_delays=daemon), EXPECTED))
    assert ("its margin 61 ms at 348 ms total delay, for actuation 48 ms (measured), thruster "
            "lag 83 ms (identified)") in found["latency"].found  # fmt: skip
    # Towards the autopilot the daemon sends the margin without its basis.
    bare = {k: v for k, v in daemon.items() if k not in GROUND_TELEMETRY_NAMES}
    found = _by_name(evaluate(dataclasses.replace(GOOD, daemon_delays=bare), EXPECTED))
    assert found["latency"].found.endswith("its margin 61 ms at 348 ms total delay")
    not_computed = dict(daemon, margin_ms=-1.0)
    found = _by_name(evaluate(dataclasses.replace(GOOD, daemon_delays=not_computed), EXPECTED))
    assert "its margin" not in found["latency"].found


def test_the_checks_margin_takes_the_daemons_measurements_else_its_own_timesync() -> None:
    heard = dataclasses.replace(GOOD, daemon_delays={"transport": 150.0, "actuation": 48.0})
    assert measured_ms(heard) == (150.0, 48.0)
    assert measured_ms(dataclasses.replace(GOOD, transport_ms=12.0)) == (12.0, None)
    unmeasured = {"transport": -1.0, "actuation": -1.0}
    silent = dataclasses.replace(GOOD, transport_ms=None, daemon_delays=unmeasured)
    assert measured_ms(silent) == (None, None)
