"""The lockstep rule (`sitl.lockstep`): a reply is awaited while the client drives, an answer
to an older state takes no step, the clock runs on its own while it is idle, and a time-out is
counted, never silent."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from rov_companion.lab.sim_mavlink import lockstep_timeouts
from sitl.config import ConfigError, build_config
from sitl.lockstep import LockstepPacer, StepKind, drives_a_channel
from sitl.vehicle import Simulator

FALLBACK_S = 0.01  # a 0.1 s step at speed 10
TIMEOUT_S = 2.0
STEP_MS = 100


def run_lockstep(delays_s: list[float]) -> tuple[list[tuple[int, int, bool]], int]:
    """A client answers every state in order with a driving override naming the state,
    `delays_s[j]` of wall time after it has both state j and sent its previous answer; it is
    silent once the list is used up. The pacer decides the steps; the run ends at the first
    step the client does not answer. Returns the steps, each as (state it started from, state
    whose answer it ran on, whether an override took it), and the pacer's time-out count."""
    pacer = LockstepPacer(FALLBACK_S, TIMEOUT_S, now_s=0.0)
    steps: list[tuple[int, int, bool]] = []
    sent_at_s = [0.0]  # when each state went out
    answered, applied, busy_until_s = 0, -1, 0.0
    while True:
        answer_s = math.inf
        if answered < len(sent_at_s) and answered < len(delays_s):
            answer_s = max(sent_at_s[answered], busy_until_s) + delays_s[answered]
        deadline_s = pacer.deadline_s()
        if answer_s <= deadline_s:
            applied, busy_until_s = answered, answer_s
            answered += 1
            present = len(sent_at_s) - 1
            if pacer.on_override(answer_s, True, applied * STEP_MS, present * STEP_MS):
                steps.append((present, applied, True))
                sent_at_s.append(answer_s)
        else:
            kind = pacer.on_deadline(deadline_s)
            steps.append((len(sent_at_s) - 1, applied, False))
            sent_at_s.append(deadline_s)
            if kind is StepKind.TIMEOUT:
                return steps, pacer.timeouts


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.one_of(st.floats(0.0, 0.009), st.floats(0.0, 1.99)), min_size=1, max_size=60),
    st.floats(0.0, 0.05),
)
def test_any_reply_within_the_time_out_takes_exactly_the_step_of_its_state(
    delays_s: list[float], first_s: float
) -> None:
    # However late (up to the time-out, 200 fallback periods), step k runs on the answer to
    # state k and no step is taken without an answer, until the client goes silent; a first
    # answer later than the idle period (first_s) answers a state older than the present.
    steps, timeouts = run_lockstep([first_s, *delays_s])
    idle = [s for s in steps if not s[2] and s[1] < 0]
    assert steps[: len(idle)] == idle  # the idle clock only before the first answer
    driven = steps[len(idle) : -1]
    # The idle clock stepped while the first answer was on its way (a loaded machine): the
    # answers to states older than the newest are applied and take no step; from the answer
    # to the newest state on, step k runs on the answer to state k.
    first = len(idle)
    assert driven == [(k, k, True) for k in range(first, first + len(driven))]
    assert len(driven) == max(0, len(delays_s) + 1 - first)
    # The step after the last answer is the client's silence: one counted time-out.
    last = first + len(driven)
    assert steps[-1] == (last, len(delays_s), False) and timeouts == 1


def answering_pacer(now_s: float) -> LockstepPacer:
    pacer = LockstepPacer(FALLBACK_S, TIMEOUT_S, now_s=0.0)
    assert pacer.on_override(now_s, drives=True)
    return pacer


def test_a_reply_later_than_the_time_out_is_counted_and_the_next_state_is_awaited() -> None:
    pacer = answering_pacer(1.0)
    assert pacer.answering and pacer.deadline_s() == pytest.approx(1.0 + TIMEOUT_S)
    assert pacer.on_deadline(3.0) is StepKind.TIMEOUT
    # One state unanswered (the daemon waits for a later sample): the next is awaited alike.
    assert pacer.timeouts == 1 and pacer.answering
    assert pacer.deadline_s() == pytest.approx(3.0 + TIMEOUT_S)
    assert pacer.on_override(3.2, drives=True)
    assert pacer.on_deadline(5.2) is StepKind.TIMEOUT and pacer.answering
    # Two in a row: the client has stopped answering; the own clock at the fallback pace,
    # and those steps are no time-outs.
    assert pacer.on_deadline(7.2) is StepKind.TIMEOUT
    assert pacer.timeouts == 3 and not pacer.answering
    assert pacer.deadline_s() == pytest.approx(7.2 + FALLBACK_S)
    assert pacer.on_deadline(7.21) is StepKind.IDLE
    assert pacer.timeouts == 3
    assert pacer.on_override(7.215, drives=True)  # the late reply: in step again
    assert pacer.answering


def test_an_answer_to_a_state_older_than_the_present_takes_no_step() -> None:
    """An idle step sent state 8 while the client computed its first answer, to state 7; it
    then answers 8. The first is applied and takes no step, the second takes the step from 8
    (it runs on the answer to 8), and from then on every answer takes its step."""
    pacer = LockstepPacer(FALLBACK_S, TIMEOUT_S, now_s=0.0)
    now_s = 0.0
    for _ in range(8):
        now_s = pacer.deadline_s()
        assert pacer.on_deadline(now_s) is StepKind.IDLE
    assert not pacer.on_override(now_s + 0.004, True, 7 * STEP_MS, 8 * STEP_MS)
    # Driving now: the idle clock does not step past the state whose answer is awaited.
    assert pacer.answering and pacer.deadline_s() == pytest.approx(now_s + 0.004 + TIMEOUT_S)
    assert pacer.on_override(now_s + 0.3, True, 8 * STEP_MS, 8 * STEP_MS)  # the step from 8
    assert pacer.on_override(now_s + 0.305, True, 9 * STEP_MS, 9 * STEP_MS)  # from 9
    assert pacer.stale_answers == 1 and pacer.timeouts == 0


def test_a_client_that_names_no_state_has_each_override_step() -> None:
    pacer = LockstepPacer(FALLBACK_S, TIMEOUT_S, now_s=0.0)
    took = [pacer.on_override(0.05 * k, drives=True) for k in range(5)]  # 20 Hz, no states
    assert took == [True] * 5


def test_an_idle_client_is_not_awaited_before_its_override_after_a_release_or_reboot() -> None:
    pacer = LockstepPacer(FALLBACK_S, TIMEOUT_S, now_s=0.0)
    now_s = 0.0
    while now_s < 2.0 * TIMEOUT_S:  # set-up, boot: no override at all
        now_s = pacer.deadline_s()
        assert pacer.on_deadline(now_s) is StepKind.IDLE
    assert pacer.on_override(now_s, drives=True)
    assert pacer.on_override(now_s + 0.3, drives=False)  # the daemon's release ends its stop
    assert not pacer.answering and pacer.deadline_s() == pytest.approx(now_s + 0.3 + FALLBACK_S)
    assert pacer.on_override(now_s + 0.31, drives=True)
    assert pacer.answering
    pacer.idle()  # the autopilot reboots: the states it does not send are not awaited
    assert not pacer.answering and pacer.on_deadline(pacer.deadline_s()) is StepKind.IDLE
    assert pacer.timeouts == 0


def test_an_override_drives_when_one_channel_has_a_pulse() -> None:
    ignore, release_ext = 65535, 65534
    assert not drives_a_channel([ignore] * 8 + [release_ext] * 10)
    assert not drives_a_channel([0] * 18)
    assert drives_a_channel([ignore] * 8 + [1500] + [0] * 9)


def test_the_time_out_is_configured_in_wall_seconds() -> None:
    clock = build_config({"clock": {"lockstep_step_s": 0.1, "speed": 10.0}}).clock
    assert clock.lockstep_fallback_s == pytest.approx(0.01)
    assert clock.lockstep_reply_s == 1.0
    with pytest.raises(ConfigError, match=r"clock\.lockstep_reply_s: must be in \(0, 60\] s"):
        build_config({"clock": {"lockstep_reply_s": 0.0}})
    with pytest.raises(ValueError, match="must be > 0 s"):
        LockstepPacer(FALLBACK_S, 0.0, now_s=0.0)


def test_a_flights_time_outs_are_counted_from_the_last_reboot() -> None:
    # Two time-outs before the set-up reboot (time_boot_ms steps back), one after it.
    truth = {
        "time_boot_ms": np.array([0, 100, 200, 300, -1, 0, 100, 200, 300], dtype=float),
        "lockstep_timeouts": np.array([0, 1, 2, 2, 2, 2, 2, 3, 3], dtype=float),
    }
    assert lockstep_timeouts(truth) == 1
    assert lockstep_timeouts({k: v[:4] for k, v in truth.items()}) == 2


def held_simulator() -> Simulator:
    """The dvl preset's vehicle in a current, EKF at once, positions and attitude requested."""
    config = build_config(
        {
            "navigation": {"preset": "dvl"},
            "autopilot": {"ekf_position_delay_s": 0.0},
            "world": {"vehicle": {"current": {"speed_min_m_s": 0.1, "speed_max_m_s": 0.2}}},
        }
    )
    sim = Simulator(config)
    sim.start()
    for msg_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE):
        request = mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 100_000, 0, 0, 0, 0, 0
        )
        request.pack(mavlink.MAVLink(None, srcSystem=255, srcComponent=190))
        sim.receive(request, True)
    return sim


def of_type(messages: list[Any], name: str) -> list[Any]:
    return [m for m in messages if m.get_type() == name]


def test_a_held_world_stays_still_reports_on_a_fixed_phase_and_moves_again_on_it() -> None:
    sim = held_simulator()
    truth0 = sim.truth()
    positions_ms = []
    for _ in range(15):  # 1.5 s held: the clock runs, the world does not
        out = sim.step(0.1, world=False)
        positions_ms += [m.time_boot_ms for m in of_type(out, "LOCAL_POSITION_NED")]
        assert len(of_type(out, "ATTITUDE")) == 1
    held = sim.truth()
    assert (held.eta == truth0.eta).all() and (held.nu == truth0.nu).all()
    assert (held.current_earth_m_s == truth0.current_earth_m_s).all()
    # Positions of the held world every 200 ms (the dvl's 1/6 s in whole steps), phase-locked
    # to the autopilot's clock; the world may move again only just after one.
    assert positions_ms and all(t % 200 == 0 for t in positions_ms)
    assert positions_ms == list(range(positions_ms[0], positions_ms[-1] + 1, 200))
    present_ms = sim.autopilot.time_boot_ms(sim.time_us)
    assert sim.may_resume() == (present_ms % 200 == 0)
    if not sim.may_resume():
        sim.step(0.1, world=False)
    last_held_ms = sim.autopilot.time_boot_ms(sim.time_us)
    # Moving again: the streams restart there (the heartbeat one second later), and no report
    # describes the world before it moved.
    stamps, heartbeats = [], []
    for k in range(1, 12):
        out = sim.step(0.1)
        stamps += [m.time_boot_ms for m in of_type(out, "LOCAL_POSITION_NED")]
        heartbeats += [k] * len(of_type(out, "HEARTBEAT"))
    assert stamps and min(stamps) > last_held_ms
    assert heartbeats == [10]
    assert (sim.truth().eta != held.eta).any()  # the current carries it off


def test_the_world_held_for_any_time_moves_on_the_same_from_where_it_was() -> None:
    # Two simulators, held for a different number of steps (a set-up that took another course
    # on the wall clock), then driven alike: the same truth, to the last bit.
    flights = []
    for held_steps in (7, 30):
        sim = held_simulator()
        for _ in range(held_steps):
            sim.step(0.1, world=False)
        while not sim.may_resume():
            sim.step(0.1, world=False)
        reported = []
        for _ in range(40):
            out = sim.step(0.1)
            start = sim.autopilot.time_boot_ms(sim.time_us)
            reported += [
                (start - m.time_boot_ms, m.x, m.y) for m in of_type(out, "LOCAL_POSITION_NED")
            ]
        truth = sim.truth()
        flights.append((truth.eta.tolist(), truth.nu.tolist(), reported))
    assert flights[0][:2] == flights[1][:2]
    # What the autopilot reported of it, relative to the present: the same too.
    assert flights[0][2] == flights[1][2]


def test_a_wait_takes_the_present_states_step_at_once_and_is_no_time_out() -> None:
    """Rule 5: while the client drives, a wait for the present state steps at once (no wall
    time passes), counted apart from the time-outs; one for an older state, or from an idle
    client, takes no step."""
    pacer = LockstepPacer(FALLBACK_S, TIMEOUT_S, now_s=0.0)
    assert not pacer.on_wait(0.001, 0, 0)  # idle: the own clock steps
    assert pacer.on_override(0.002, True, 0, 0)  # driving from now on
    assert pacer.on_wait(0.003, STEP_MS, STEP_MS)
    assert pacer.deadline_s() == pytest.approx(0.003 + TIMEOUT_S, abs=1e-12)
    assert not pacer.on_wait(0.004, STEP_MS, 2 * STEP_MS)  # an older state: no step
    assert (pacer.waits, pacer.timeouts) == (1, 0)
    # A wait ends a run of time-outs as an answer does: one time-out, a wait, one time-out
    # leave the client driving.
    assert pacer.on_deadline(pacer.deadline_s()) is StepKind.TIMEOUT
    assert pacer.on_wait(3.0, 3 * STEP_MS, 3 * STEP_MS)
    assert pacer.on_deadline(pacer.deadline_s()) is StepKind.TIMEOUT
    assert pacer.answering
