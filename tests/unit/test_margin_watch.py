"""The daemon keeps its loop inside the delay margin (`rov_companion.daemon.margin_watch`):
a start whose loop the margin says is unstable is refused before anything is flown."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.daemon.core import initial_trajectory
from rov_companion.ground.protocol import CMD_START, Mode
from tests.unit.test_service_core import ARMING, Loop, service_config, status_texts

LATE_MS = 150
BOTH = {"pairing": True, "prediction": True}


def late_loop(**sections: object) -> Loop:
    config = service_config(**sections)
    loop = Loop(config, initial_trajectory(config))
    loop.position_lag_ms = -LATE_MS  # positions describe an instant 150 ms back
    loop.ready()
    loop.run(1.0)
    return loop


def test_a_late_position_without_compensation_is_refused_with_the_remedy() -> None:
    loop = late_loop()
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
    loop = late_loop(margin={"on_outside": "warn"})
    mark = len(loop.to_ground)
    assert loop.command(CMD_START)[0] == mav.MAV_RESULT_ACCEPTED
    said = status_texts([m for _, m in loop.to_ground[mark:]])
    assert any(t.startswith("outside the delay margin") for t in said), said


def test_an_actuation_delay_beyond_the_margin_is_refused_on_time_navigation() -> None:
    loop = late_loop(margin={"actuation_delay_s": 0.1})
    loop.position_lag_ms = 0
    loop.run(0.5)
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
