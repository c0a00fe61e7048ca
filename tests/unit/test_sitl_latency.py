"""The SITL's actuation and transport latency (sitl.latency) and the autopilot's TIMESYNC."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl.config import ConfigError, build_config
from sitl.latency import PIXHAWK_USB_PRESET, DelayLine, DelayTiming
from sitl.vehicle import Simulator

GCS = 255


def test_delay_line_keeps_order_and_applies_fixed_plus_uniform_delay() -> None:
    line: DelayLine[int] = DelayLine(DelayTiming(0.05, 0.02), np.random.default_rng(1))
    dues = [line.push(k * 1000, k) for k in range(2000)]
    delays_ms = np.array([(d - k * 1000) / 1000 for k, d in enumerate(dues)])
    # Order kept: a due never earlier than the one before (1 ms apart, jitter 20 ms).
    assert all(b >= a for a, b in itertools.pairwise(dues))
    assert delays_ms.min() >= 50.0
    assert delays_ms.max() <= 70.0 + 1e-9
    # Without the order the mean would be 60 ms; keeping it pushes some later (by < 20 ms).
    assert 60.0 <= delays_ms.mean() <= 70.0
    assert line.next_due_us() == dues[0]
    assert line.pop_due(dues[0] - 1) == []
    assert line.pop_due(dues[9]) == list(range(10))


def test_timing_out_of_range_names_the_key() -> None:
    with pytest.raises(ConfigError, match=r"latency.actuation.latency_s"):
        build_config({"latency": {"actuation": {"latency_s": -0.01}}})
    with pytest.raises(ConfigError, match=r"latency.transport.jitter: unknown key"):
        build_config({"latency": {"transport": {"jitter": 0.01}}})
    with pytest.raises(ConfigError, match=r"latency.preset: unknown preset"):
        build_config({"latency": {"preset": "serial"}})
    config = build_config({"latency": {"preset": "pixhawk_usb", "transport": {"latency_s": 0.2}}})
    assert config.latency.enabled
    assert config.latency.transport.latency_s == 0.2
    assert config.latency.actuation == PIXHAWK_USB_PRESET.actuation


def _sim(latency: dict[str, Any]) -> Simulator:
    sim = Simulator(build_config({"latency": {"enabled": True, **latency}}))
    sim.start()
    # SERVO_OUTPUT_RAW at 100 Hz, ATTITUDE at 10 Hz, as a client asks for them.
    for msg_id, interval_us in ((36, 10_000), (30, 100_000)):
        sim.receive(
            mav.MAVLink_command_long_message(
                1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us, 0, 0, 0, 0, 0
            ),
            True,
        )
    return sim


def _override(pwm: int) -> mav.MAVLink_rc_channels_override_message:
    channels = [65535] * 8 + [pwm] + [0] * 9
    msg = mav.MAVLink_rc_channels_override_message(1, 1, *channels)
    msg._header = mav.MAVLink_header(msg.id, srcSystem=GCS, srcComponent=191)
    return msg


def test_override_acts_its_latency_after_arrival_and_servo_output_raw_shows_when() -> None:
    sim = _sim({"actuation": {"latency_s": 0.05}})
    for _ in range(10):
        sim.step(0.1)
    sent_us = sim.time_us
    sim.receive(_override(1700), True)  # SERVO9 = RCIN9 passthrough (ArduSub's default)
    assert sim.autopilot.servo_outputs_us(sim.time_us)[8] == 0  # not yet
    seen = []
    for _ in range(3):
        seen += [m for m in sim.step(0.1) if m.get_type() == "SERVO_OUTPUT_RAW"]
    assert len(seen) == 30  # 100 Hz inside 0.1 s steps: the steps are cut at each one
    first = next(m for m in seen if m.servo9_raw == 1700)
    # time_usec is the autopilot's clock (boot at 0 here): the pulse is out 50 ms after arrival.
    assert first.time_usec == sent_us + 50_000
    assert all(m.servo9_raw == 0 for m in seen if m.time_usec < sent_us + 50_000)


def test_what_the_autopilot_sends_arrives_its_transport_latency_later() -> None:
    sim = _sim({"transport": {"latency_s": 0.15}})
    arrivals = []
    for _ in range(40):
        arrivals += [(sim.time_us, m) for m in sim.step(0.1) if m.get_type() == "ATTITUDE"]
    assert len(arrivals) > 30
    for now_us, m in arrivals:
        # Stamped with the instant it left (the autopilot's clock, boot at 0), here 150 ms
        # later: with 0.1 s steps that means arrival at the next step but one (200 ms).
        assert now_us // 1000 - m.time_boot_ms == 200
    # The lockstep's next state (`sitl.server`) is the next ATTITUDE's arrival instant.
    nxt = sim.next_state_us(100_000)
    assert nxt is not None and (nxt - sim.time_us) == 50_000
    sim.step((nxt - sim.time_us) * 1e-6)
    # In steps of 0.1 s from there on, each ATTITUDE arrives exactly 150 ms after it left.
    for _ in range(10):
        for m in sim.step(0.1):
            if m.get_type() == "ATTITUDE":
                assert sim.time_us // 1000 - m.time_boot_ms == 150


def test_timesync_is_answered_with_the_autopilot_clock_in_ns_and_late_by_transport() -> None:
    sim = _sim({"transport": {"latency_s": 0.15}})
    for _ in range(7):
        sim.step(0.1)
    request = mav.MAVLink_timesync_message(0, 123_456_789)
    asked_us = sim.time_us
    assert sim.receive(request, True) == []  # the answer is on its way
    answers = []
    for _ in range(3):
        answers += [m for m in sim.step(0.1) if m.get_type() == "TIMESYNC"]
    assert len(answers) == 1
    assert answers[0].tc1 == asked_us * 1000
    assert answers[0].ts1 == 123_456_789
    # An answer (tc1 != 0) is not answered again.
    sim2 = Simulator(build_config({}))
    sim2.start()
    assert sim2.receive(mav.MAVLink_timesync_message(5, 6), True) == []
    replies = sim2.receive(mav.MAVLink_timesync_message(0, 6), True)
    assert [(m.get_type(), m.tc1, m.ts1) for m in replies] == [("TIMESYNC", 0, 6)]


def test_without_latency_a_fast_stream_keeps_its_rate_and_overrides_act_at_once() -> None:
    """In lockstep steps are cut at each streamed message due: 100 Hz in 0.1 s steps,
    time_usec of each instant; an override acts on arrival. In real time (no latency) the
    streams go at the steps' ends, as before: one a step."""
    realtime = Simulator(build_config({}))
    realtime.start()
    realtime.receive(
        mav.MAVLink_command_long_message(
            1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 36, 10_000, 0, 0, 0, 0, 0
        ),
        True,
    )
    counts = [sum(m.get_type() == "SERVO_OUTPUT_RAW" for m in realtime.step(0.1)) for _ in range(3)]
    assert counts == [1, 1, 1]
    sim = Simulator(build_config({"clock": {"lockstep": True}}))
    sim.start()
    sim.receive(
        mav.MAVLink_command_long_message(
            1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 36, 10_000, 0, 0, 0, 0, 0
        ),
        True,
    )
    seen = [[m for m in sim.step(0.1) if m.get_type() == "SERVO_OUTPUT_RAW"] for _ in range(5)]
    # The first step ends at the request's first due instant (asked at 0 s, sent at 0.1 s).
    assert [len(s) for s in seen] == [1] + [10] * 4
    assert [m.time_usec for m in seen[-1]] == [400_000 + 10_000 * k for k in range(1, 11)]
    sim.receive(_override(1600), True)
    assert sim.autopilot.servo_outputs_us(sim.time_us)[8] == 1600
