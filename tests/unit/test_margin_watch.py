"""The daemon keeps its loop inside the delay margin (`rov_companion.daemon.margin_watch`):
a start whose loop the margin says is unstable is refused before anything is flown."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.daemon.core import initial_trajectory
from rov_companion.ground.protocol import CMD_START, Mode
from tests.unit.test_service_core import (
    ARMING,
    Loop,
    assert_neutral_then_released,
    service_config,
    status_texts,
)

LATE_MS = 150
BOTH = {"pairing": True, "prediction": True}
# The compensation is on by default (issue 21): the uncompensated loop is asked for.
NONE = {"pairing": False, "prediction": False}


def late_loop(late_ms: int = LATE_MS, **sections: object) -> Loop:
    config = service_config(**sections)
    loop = Loop(config, initial_trajectory(config))
    loop.position_lag_ms = -late_ms  # positions describe an instant late_ms back
    loop.ready()
    loop.run(1.0)
    return loop


def test_a_late_position_without_compensation_is_refused_with_the_remedy() -> None:
    loop = late_loop(compensation=NONE)
    result, texts = loop.command(CMD_START)
    assert result == mav.MAV_RESULT_DENIED
    assert len(texts) == 1 and "outside the delay margin: unstable now" in texts[0], texts
    assert "compensation pairing+prediction" in texts[0]
    loop.run(1.0)
    assert loop.core.mode is Mode.IDLE and loop.overrides() == []
    assert abs(loop.core.telemetry_values(loop.now_s)["loop_dly"] - LATE_MS) <= 1.0


def test_the_compensation_brings_the_same_loop_inside_its_margin() -> None:
    loop = late_loop(compensation=BOTH)
    assert loop.command(CMD_START) == (mav.MAV_RESULT_ACCEPTED, [ARMING])
    loop.until(lambda: loop.core.mode is Mode.TRACKING, 1.5, "tracking")
    assert loop.core.telemetry_values(loop.now_s)["margin_ms"] > 0.0


def test_warn_flies_and_says_why() -> None:
    loop = late_loop(margin={"on_outside": "warn"}, compensation=NONE)
    mark = len(loop.to_ground)
    assert loop.command(CMD_START)[0] == mav.MAV_RESULT_ACCEPTED
    said = status_texts([m for _, m in loop.to_ground[mark:]])
    assert any(t.startswith("outside the delay margin") for t in said), said


def test_an_actuation_delay_beyond_the_margin_is_refused_on_time_navigation() -> None:
    loop = late_loop(0, margin={"actuation_delay_s": 0.1})
    result, texts = loop.command(CMD_START)
    assert result == mav.MAV_RESULT_DENIED and "100 ms delay" in texts[0], texts


def test_status_and_telemetry_show_the_margin() -> None:
    loop = late_loop(compensation=BOTH)
    loop.command(CMD_START)
    values = loop.core.telemetry_values(loop.now_s)
    assert abs(values["loop_dly"] - LATE_MS) <= 1.0
    assert 0.0 < values["margin_ms"] < 500.0
    ms = f"margin={values['margin_ms']:.0f}ms@{values['loop_dly']:.0f}ms"
    assert ms in loop.core.status_text()


def test_a_delay_that_grows_while_tracking_stops_the_loop_with_the_reason() -> None:
    """On time at the start (inside the margin), then the positions fall 150 ms behind: within
    the median's window and a watch period the daemon stops with the reason, neutral."""
    config = service_config(compensation=NONE)
    loop = Loop(config, initial_trajectory(config))
    loop.ready()
    assert loop.command(CMD_START)[0] == mav.MAV_RESULT_ACCEPTED
    loop.until(lambda: loop.core.mode is Mode.TRACKING, 1.5, "tracking")
    loop.run(2.0)
    assert loop.core.mode is Mode.TRACKING
    loop.position_lag_ms = -LATE_MS
    loop.until(lambda: loop.core.mode is not Mode.TRACKING, 4.0, "the margin's stop")
    assert loop.core.stop_reason.startswith("delay margin lost: unstable now"), (
        loop.core.stop_reason
    )
    loop.run(1.5)
    assert_neutral_then_released(loop)


def test_a_delay_that_grows_while_tracking_is_told_with_warn() -> None:
    config = service_config(margin={"on_outside": "warn"}, compensation=NONE)
    loop = Loop(config, initial_trajectory(config))
    loop.ready()
    loop.command(CMD_START)
    loop.until(lambda: loop.core.mode is Mode.TRACKING, 1.5, "tracking")
    mark = len(loop.to_ground)
    loop.position_lag_ms = -LATE_MS
    loop.run(4.0)
    assert loop.core.mode is Mode.TRACKING
    said = status_texts([m for _, m in loop.to_ground[mark:]])
    assert any(t.startswith("delay margin lost") for t in said), said


def test_the_margins_basis_goes_to_the_ground_link_only() -> None:
    """Towards the autopilot the telemetry is what it was (four NAMED_VALUE_FLOAT more a second
    took a lockstep flight out of step at its arming); the ground tools get the basis."""
    from rov_companion.ground.protocol import GROUND_TELEMETRY_NAMES

    loop = late_loop(compensation=BOTH)
    loop.run(2.0)

    def names(messages: list[object]) -> set[str]:
        return {str(m.name) for m in messages if m.get_type() == "NAMED_VALUE_FLOAT"}  # type: ignore[attr-defined]

    to_ground = names([m for _, m in loop.to_ground])
    to_autopilot = names([m for _, m in loop.to_autopilot])
    assert GROUND_TELEMETRY_NAMES <= to_ground
    assert not GROUND_TELEMETRY_NAMES & to_autopilot
    assert {"margin_ms", "loop_dly", "actuation", "transport"} <= to_autopilot
