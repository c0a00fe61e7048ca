"""Lockstep after a late reply: the SITL process against a client that answers every state.

The client answers each LOCAL_POSITION_NED (one per 0.1 s step) with an override whose
channel-9 value names the state it answers; SERVO1 is RCIN9, so the truth log shows which
answer drove each step. Once, the client is late by several fallback periods. The steps the
fallback took meanwhile run on the old command (as they would in real time); afterwards
every step must again be driven by the answer to the state it starts from.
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


def test_a_client_late_once_is_back_in_lockstep_with_one_step_per_override(
    sitl_factory: Factory,
) -> None:
    # speed 1: the fallback fires after 0.1 s of wall time, far above a prompt reply.
    sim = sitl_factory(
        {"autopilot": {"ekf_position_delay_s": 0.0, "params": {"SERVO1_FUNCTION": 59}},
         "clock": {"speed": 1.0}},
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
            time.sleep(late_s)  # four fallback periods and a half
        if n == late_at + 10:
            prompt_start_s = time.monotonic()
        answer(conn, state)
        answered.append(state)
        newer = next_state(conn, state)
        # The states come one step apart, in order; none is skipped.
        assert newer == state + STEP_MS
        state = newer
    prompt_wall_s = time.monotonic() - prompt_start_s
    sim.stop()

    log = read_truth_log(sim.truth_log)
    servo_by_end_ms = dict(zip(log["time_boot_ms"].astype(int), log["servo1_us"], strict=True))
    late_state = answered[late_at]
    stale = pulse_for(late_state - STEP_MS)
    # The steps the fallback took while the client was late ran on its previous answer.
    fallback_steps = 0
    while servo_by_end_ms[late_state + (fallback_steps + 1) * STEP_MS] == stale:
        fallback_steps += 1
    print(f"fallback steps while late by {late_s} s: {fallback_steps}")
    assert 3 <= fallback_steps <= 5
    fallback = {late_state + k * STEP_MS for k in range(fallback_steps)}
    # Every other step, before and after, ran on the answer to the state it started from.
    mismatches = [
        (start, servo_by_end_ms[start + STEP_MS], pulse_for(start))
        for start in answered
        if start not in fallback and servo_by_end_ms[start + STEP_MS] != pulse_for(start)
    ]
    assert mismatches == []
    # One step per override after the catch-up: 50 prompt steps, no fallback pace (0.1 s each).
    print(f"prompt phase: {prompt_steps - 10} steps in {prompt_wall_s:.3f} s wall")
    assert prompt_wall_s < 0.05 * (prompt_steps - 10)
