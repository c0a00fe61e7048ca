"""Lockstep with a late reply: the SITL process against a client that answers every state.

The client answers each LOCAL_POSITION_NED (one per 0.1 s step) with an override whose
channel-9 value names the state it answers, after a NAMED_VALUE_INT "LOCKSTEP" that names it
to the SITL (as the daemon's `loop.lockstep_echo`); SERVO1 is RCIN9, so the truth log shows
which answer drove each step. Once, the client is late by several fallback periods: the SITL
waits for it (no step meanwhile), and every step is driven by the answer to the state it
starts from. Then the client goes silent for longer than two time-outs: two counted
time-outs, on stderr and in the truth log, and the clock runs on its own again.

A client that answers some states with a wait ("LOCKWAIT", after the SITL's marker that
ends each state) moves the clock on at once, on the outputs as they were, with no time-out.

A third SITL holds the world still in its idle steps (`clock.lockstep_freeze_idle`): the
truth does not move until a client drives, and moves once it does.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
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


def answer(conn: Any, time_boot_ms: int, pulse_us: int | None = None) -> None:
    channels = [IGNORE] * 8 + [pulse_for(time_boot_ms) if pulse_us is None else pulse_us]
    conn.mav.named_value_int_send(time_boot_ms, b"LOCKSTEP", 0)
    conn.mav.rc_channels_override_send(1, 1, *channels, *([0] * 9))


def request_states(conn: Any) -> None:
    """Say hello as the GCS and ask for LOCAL_POSITION_NED every step."""
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    conn.mav.command_long_send(
        1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000, 0, 0, 0, 0, 0,
    )  # fmt: skip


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
    request_states(conn)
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
    # Silent now for 2.5 time-outs: two time-outs in a row, then the own clock (0.1 s a step).
    silent_s = 2.5
    time.sleep(silent_s)
    sim.stop()

    log = read_truth_log(sim.truth_log)
    servo_by_end_ms = dict(zip(log["time_boot_ms"].astype(int), log["servo1_us"], strict=True))
    # The first answer may come after the idle clock took the step from its state (a loaded
    # machine); from the answer to the newest state on, each step runs on its state's answer.
    mismatches = [
        (start, servo_by_end_ms[start + STEP_MS], pulse_for(start))
        for start in answered[1:]
        if servo_by_end_ms[start + STEP_MS] != pulse_for(start)
    ]
    assert mismatches == []
    # One step per override: 50 prompt steps, no idle pace (0.1 s each).
    print(f"prompt phase: {prompt_steps - 10} steps in {prompt_wall_s:.3f} s wall")
    assert prompt_wall_s < 0.05 * (prompt_steps - 10)
    # The silence: the two steps after the last answer came only with the time-outs, counted.
    timeouts = dict(zip(log["time_boot_ms"].astype(int), log["lockstep_timeouts"], strict=True))
    assert timeouts[state] == 0
    assert timeouts[state + STEP_MS] == 1 and timeouts[state + 2 * STEP_MS] == 2
    assert log["lockstep_timeouts"][-1] == 2
    idle_steps = int(log["time_boot_ms"][-1] - state) // STEP_MS
    print(f"silent {silent_s} s after the last answer: {idle_steps} steps, 2 time-outs")
    # 2 s waited (two steps), then about 5 steps at 0.1 s until the stop: 3..12 allows late
    # wake-ups and a slow stop on a loaded machine; at the idle pace from the last answer on
    # it would be 25.
    assert 3 <= idle_steps <= 12
    assert "lockstep time-out" in sim.stderr()


def test_the_world_is_held_still_in_idle_steps_and_moves_once_a_client_drives(
    sitl_factory: Factory,
) -> None:
    sim = sitl_factory(
        {"autopilot": {"ekf_position_delay_s": 0.0, "params": {"SERVO1_FUNCTION": 59}},
         "clock": {"speed": 5.0, "lockstep_freeze_idle": True},
         "world": {"vehicle": {"current": {"speed_min_m_s": 0.1, "speed_max_m_s": 0.2}}}},
        lockstep=True,
    )  # fmt: skip
    conn = sim.connect()
    request_states(conn)
    state = next_state(conn, -1)
    state = next_state(conn, state + 1000)  # a second of idle steps, in a current of 0.1 m/s
    for _ in range(20):  # two seconds driven, thrusters neutral
        answer(conn, state, 1500)
        state = next_state(conn, state)
    sim.stop()

    log = read_truth_log(sim.truth_log)
    tb = log["time_boot_ms"].astype(int)
    idle = tb <= state - 20 * STEP_MS
    driven = tb > state - 20 * STEP_MS
    # Held still: the same pose, the same current, while the autopilot's clock ran on.
    assert np.sum(idle) >= 10
    for name in ("x_m", "y_m", "yaw_rad", "current_north_m_s"):
        assert np.all(log[name][idle] == log[name][0]), name
    # Driven: the current (0.1-0.2 m/s) carries the vehicle off; 1 cm in 2 s is a clear move
    # from the held pose (equal to the last bit above).
    moved_m = float(np.hypot(log["x_m"][driven][-1] - log["x_m"][0],
                             log["y_m"][driven][-1] - log["y_m"][0]))  # fmt: skip
    print(f"held still over {int(np.sum(idle))} idle steps; moved {moved_m:.3f} m in 2 s driven")
    assert moved_m > 0.01


def next_marked_state(conn: Any, after_ms: int, timeout_s: float = 5.0) -> int:
    """The next state's time_boot_ms, once the SITL's marker that ends it has come."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        msg = conn.recv_match(type="NAMED_VALUE_INT", blocking=True, timeout=left)
        if msg is not None and str(msg.name).rstrip("\x00") == "LOCKSTEP":
            if msg.time_boot_ms > after_ms:
                return int(msg.time_boot_ms)
    raise AssertionError(f"no marked state after {after_ms} ms within {timeout_s} s")


def test_a_wait_steps_at_once_on_the_outputs_as_they_were(sitl_factory: Factory) -> None:
    # speed 0.2: an idle step would take 0.5 s of wall time, a time-out 1 s.
    sim = sitl_factory(
        {"autopilot": {"ekf_position_delay_s": 0.0, "params": {"SERVO1_FUNCTION": 59}},
         "clock": {"speed": 0.2, "lockstep_reply_s": 1.0}},
        lockstep=True,
    )  # fmt: skip
    conn = sim.connect()
    request_states(conn)
    conn.mav.command_long_send(
        1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
        mavlink.MAVLINK_MSG_ID_ATTITUDE, 100_000, 0, 0, 0, 0, 0,
    )  # fmt: skip
    state = next_marked_state(conn, -1)
    answer(conn, state)
    waited: list[int] = []
    start_s = time.monotonic()
    for n in range(40):
        state = next_marked_state(conn, state)
        if n % 3 == 1:
            conn.mav.named_value_int_send(state, b"LOCKWAIT", 0)
            waited.append(state)
        else:
            answer(conn, state)
    state = next_marked_state(conn, state)
    wall_s = time.monotonic() - start_s
    sim.stop()

    log = read_truth_log(sim.truth_log)
    servo_by_end_ms = dict(zip(log["time_boot_ms"].astype(int), log["servo1_us"], strict=True))
    # The step from a waited state ran on the answer to the state before it.
    assert [servo_by_end_ms[w + STEP_MS] for w in waited] == [
        pulse_for(w - STEP_MS) for w in waited
    ]
    # 40 steps, 13 of them waits, none on the idle clock (0.5 s each) or a time-out (1 s).
    print(f"40 steps ({len(waited)} waits) in {wall_s:.3f} s wall")
    assert wall_s < 0.5 * 40 / 4
    assert log["lockstep_timeouts"][-1] == 0
    assert f"0 time-outs, {len(waited)} waits" in sim.stderr()
