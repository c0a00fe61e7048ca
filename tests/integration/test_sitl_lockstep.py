"""Lockstep with a late reply: the SITL process against a client that answers every state.

The client answers each LOCAL_POSITION_NED (one per 0.1 s step) with an override whose
channel-9 value names the state it answers; SERVO1 is RCIN9, so the truth log shows which
answer drove each step. Once, the client is late by several fallback periods: the SITL waits
for it (no step meanwhile), and every step is driven by the answer to the state it starts
from. Then the client goes silent for longer than the time-out: one counted time-out, on
stderr and in the truth log, and the clock runs on its own again.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.truthlog import read_truth_log

pytestmark = pytest.mark.integration

IGNORE = 65535
STEP_MS = 100
Factory = Callable[..., Any]


def pulse_for(time_boot_ms: int) -> int:
    """The channel-9 value answering the state at `time_boot_ms` (distinct for 400 steps)."""
    return 1100 + 2 * ((time_boot_ms // STEP_MS) % 400)


def answer(conn: Any, time_boot_ms: int) -> None:
    channels = [IGNORE] * 8 + [pulse_for(time_boot_ms)] + [0] * 9
    conn.mav.rc_channels_override_send(1, 1, *channels)


def next_state(conn: Any, after_ms: int, timeout_s: float = 5.0) -> int:
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        msg = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=left)
        if msg is not None and msg.time_boot_ms > after_ms:
            return int(msg.time_boot_ms)
    raise AssertionError(f"no state after {after_ms} ms within {timeout_s} s")


def test_a_late_client_is_awaited_and_a_silent_one_is_a_counted_time_out(
    sitl_factory: Factory,
) -> None:
    # speed 1: while idle the clock steps every 0.1 s of wall time, far above a prompt reply.
    sim = sitl_factory(
        {"autopilot": {"ekf_position_delay_s": 0.0, "params": {"SERVO1_FUNCTION": 59}},
         "clock": {"speed": 1.0, "lockstep_reply_s": 1.0}},
        lockstep=True,
    )  # fmt: skip
    conn = sim.connect()
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    conn.mav.command_long_send(
        1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000, 0, 0, 0, 0, 0,
    )  # fmt: skip
    state = next_state(conn, -1)
    late_at, late_s, prompt_steps = 20, 0.45, 60
    answered: list[int] = []
    prompt_start_s = 0.0
    for n in range(late_at + prompt_steps):
        if n == late_at:
            time.sleep(late_s)  # four idle periods and a half
        if n == late_at + 10:
            prompt_start_s = time.monotonic()
        answer(conn, state)
        answered.append(state)
        newer = next_state(conn, state)
        # The states come one step apart, in order; none is skipped, none is taken unasked.
        assert newer == state + STEP_MS
        state = newer
    prompt_wall_s = time.monotonic() - prompt_start_s
    # Silent now for 1.5 time-outs: one time-out, then the own clock (0.1 s a step).
    silent_s = 1.5
    time.sleep(silent_s)
    sim.stop()

    log = read_truth_log(sim.truth_log)
    servo_by_end_ms = dict(zip(log["time_boot_ms"].astype(int), log["servo1_us"], strict=True))
    # The first answer may come after the idle clock took the step from its state (a loaded
    # machine); from the second on (the rule's sync), each step runs on its state's answer.
    mismatches = [
        (start, servo_by_end_ms[start + STEP_MS], pulse_for(start))
        for start in answered[1:]
        if servo_by_end_ms[start + STEP_MS] != pulse_for(start)
    ]
    assert mismatches == []
    # One step per override: 50 prompt steps, no idle pace (0.1 s each).
    print(f"prompt phase: {prompt_steps - 10} steps in {prompt_wall_s:.3f} s wall")
    assert prompt_wall_s < 0.05 * (prompt_steps - 10)
    # The silence: the step after the last answer came only with the time-out, counted.
    timeouts = dict(zip(log["time_boot_ms"].astype(int), log["lockstep_timeouts"], strict=True))
    assert timeouts[state - STEP_MS] == 0 and timeouts[state + STEP_MS] == 1
    assert log["lockstep_timeouts"][-1] == 1
    idle_steps = int(log["time_boot_ms"][-1] - state) // STEP_MS
    print(f"silent {silent_s} s after the last answer: {idle_steps} steps, 1 time-out")
    # 1 s waited, then about 5 steps at 0.1 s until the stop: 2..10 allows late wake-ups and
    # a slow stop on a loaded machine; at the idle pace from the last answer on it would be 15.
    assert 2 <= idle_steps <= 10
    assert "lockstep time-out" in sim.stderr()
