"""The lockstep rule (`sitl.lockstep`): a reply is awaited while the client drives, the clock
runs on its own while it is idle, and a time-out is counted, never silent."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rov_companion.lab.sim_mavlink import lockstep_timeouts
from sitl.config import ConfigError, build_config
from sitl.lockstep import LockstepPacer, drives_a_channel

FALLBACK_S = 0.01  # a 0.1 s step at speed 10
TIMEOUT_S = 2.0
SYNC_S = 0.25


def run_lockstep(delays_s: list[float]) -> tuple[list[tuple[int, int, bool]], int]:
    """A client answers every state in order with a driving override, `delays_s[j]` of wall
    time after it has both state j and sent its previous answer; it is silent once the list
    is used up. The pacer decides the steps; the run ends at the first step the client does
    not answer. Returns the steps, each as (state it started from, state whose answer it ran
    on, whether an override took it), and the pacer's time-out count."""
    pacer = LockstepPacer(FALLBACK_S, TIMEOUT_S, now_s=0.0, sync_s=SYNC_S)
    assert not pacer.on_override(0.0, drives=True)  # a first answer: in step after SYNC_S
    assert not pacer.on_deadline(pacer.deadline_s()) and pacer.answering
    steps: list[tuple[int, int, bool]] = []
    sent_at_s = [SYNC_S]  # when each state went out
    answered, applied, busy_until_s = 0, -1, 0.0
    while True:
        answer_s = math.inf
        if answered < len(sent_at_s) and answered < len(delays_s):
            answer_s = max(sent_at_s[answered], busy_until_s) + delays_s[answered]
        deadline_s = pacer.deadline_s()
        if answer_s <= deadline_s:
            applied, busy_until_s = answered, answer_s
            answered += 1
            assert pacer.on_override(answer_s, drives=True)
            steps.append((len(sent_at_s) - 1, applied, True))
            sent_at_s.append(answer_s)
        else:
            pacer.on_deadline(deadline_s)
            steps.append((len(sent_at_s) - 1, applied, False))
            return steps, pacer.timeouts


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.floats(0.0, 0.009), st.floats(0.0, 1.99)), max_size=60))
def test_any_reply_within_the_time_out_takes_exactly_the_step_of_its_state(
    delays_s: list[float],
) -> None:
    # However late (up to the time-out, 200 fallback periods), step k runs on the answer
    # to state k and no step is taken without an answer, until the client goes silent.
    steps, timeouts = run_lockstep(delays_s)
    assert steps[:-1] == [(k, k, True) for k in range(len(delays_s))]
    # The step after the last answer is the client's silence: one counted time-out.
    assert steps[-1] == (len(delays_s), len(delays_s) - 1, False) and timeouts == 1


def answering_pacer(now_s: float) -> LockstepPacer:
    pacer = LockstepPacer(FALLBACK_S, TIMEOUT_S, now_s=0.0, sync_s=SYNC_S)
    pacer.on_override(now_s - SYNC_S, drives=True)
    pacer.on_deadline(now_s)
    return pacer


def test_a_reply_later_than_the_time_out_is_counted_and_the_clock_runs_on_its_own() -> None:
    pacer = answering_pacer(1.0)
    assert pacer.answering and pacer.deadline_s() == pytest.approx(1.0 + TIMEOUT_S)
    assert pacer.on_deadline(3.0)  # a time-out
    assert pacer.timeouts == 1 and not pacer.answering
    # Idle now: the own clock at the fallback pace, and those steps are no time-outs.
    assert pacer.deadline_s() == pytest.approx(3.0 + FALLBACK_S)
    assert not pacer.on_deadline(3.01)
    assert pacer.timeouts == 1
    assert not pacer.on_override(3.015, drives=True)  # the late reply: in step again
    assert not pacer.on_deadline(pacer.deadline_s())
    assert pacer.answering and pacer.timeouts == 1


def test_a_client_that_starts_on_the_state_before_the_newest_is_brought_in_step() -> None:
    """An idle step sent state 8 while the client computed its first answer, to state 7; it
    then answers 8 at once. The first takes no step, the second takes the step from 8 (it
    runs on the answer to 8), and from then on every answer takes its step."""
    pacer = LockstepPacer(FALLBACK_S, TIMEOUT_S, now_s=0.0, sync_s=SYNC_S)
    now_s = 0.0
    for _ in range(8):
        now_s = pacer.deadline_s()
        assert not pacer.on_deadline(now_s)
    assert not pacer.on_override(now_s + 0.004, drives=True)  # the answer to 7
    assert pacer.deadline_s() == pytest.approx(now_s + 0.004 + SYNC_S)
    assert pacer.on_override(now_s + 0.009, drives=True)  # to 8: the step from 8
    assert pacer.queued_answers == 1 and pacer.answering
    assert pacer.on_override(now_s + 0.015, drives=True)  # to 9: the step from 9


def test_a_client_that_sends_overrides_of_its_own_accord_has_each_after_the_first_step() -> None:
    pacer = LockstepPacer(FALLBACK_S, TIMEOUT_S, now_s=0.0, sync_s=SYNC_S)
    took = [pacer.on_override(0.05 * k, drives=True) for k in range(5)]  # 20 Hz, no states
    assert took == [False, True, True, True, True]


def test_an_idle_client_is_not_awaited_before_its_override_after_a_release_or_reboot() -> None:
    pacer = LockstepPacer(FALLBACK_S, TIMEOUT_S, now_s=0.0, sync_s=SYNC_S)
    now_s = 0.0
    while now_s < 2.0 * TIMEOUT_S:  # set-up, boot: no override at all
        now_s = pacer.deadline_s()
        assert not pacer.on_deadline(now_s)
    pacer.on_override(now_s, drives=True)
    pacer.on_deadline(now_s + SYNC_S)
    assert pacer.on_override(now_s + 0.3, drives=False)  # the daemon's release ends its stop
    assert not pacer.answering and pacer.deadline_s() == pytest.approx(now_s + 0.3 + FALLBACK_S)
    pacer.on_override(now_s + 0.31, drives=True)
    pacer.on_deadline(now_s + 0.31 + SYNC_S)
    assert pacer.answering
    pacer.idle()  # the autopilot reboots: the states it does not send are not awaited
    assert not pacer.answering and not pacer.on_deadline(pacer.deadline_s())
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
