"""The held lockstep world with the SITL's latency (`sitl.vehicle`, `sitl.lockstep`).

The held world reports on the attitude stream's schedule (boot-locked instants, whatever the
steps are cut at), so with transport latency its states still arrive one attitude interval
apart, across the resume too; in idle steps a state comes with each position only; the idle
clock of an echoing client waits for it to have handled the present state; an override is
heard by the failsafes when it arrives, not when its pulses act.
"""

from __future__ import annotations

import itertools
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.config import build_config
from sitl.lockstep import LockstepPacer, StepKind
from sitl.server import MAX_EMPTY_STEPS
from sitl.vehicle import Simulator

STEP_US = 100_000
GCS = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)


def packed(msg: Any) -> Any:
    msg.pack(GCS)
    return msg


def latency_simulator(transport_s: float, actuation_s: float = 0.0) -> Simulator:
    """The dvl preset's navigation, EKF at once, the SITL's latency, attitude and positions
    requested at 10 Hz."""
    config = build_config(
        {
            "navigation": {"preset": "dvl"},
            "autopilot": {"ekf_position_delay_s": 0.0},
            "latency": {
                "enabled": True,
                "transport": {"latency_s": transport_s},
                "actuation": {"latency_s": actuation_s},
            },
        }
    )
    sim = Simulator(config)
    sim.start()
    for msg_id in (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE):
        sim.receive(
            packed(
                mavlink.MAVLink_command_long_message(
                    1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 100_000, 0, 0, 0, 0, 0
                )
            ),
            True,
        )
    return sim


def lockstep_step(sim: Simulator, idle: bool) -> list[Any]:
    """As `sitl.server` does: to the next state's arrival when it is within a step, the world
    held in idle steps and in driven ones before it may move; a driven step goes on until a
    state arrives (`MAX_EMPTY_STEPS`)."""
    out: list[Any] = []
    for _ in range(1 if idle else 1 + MAX_EMPTY_STEPS):
        arrival_us = sim.next_state_us(STEP_US)
        step_us = STEP_US if arrival_us is None else arrival_us - sim.time_us
        world = not idle and sim.may_resume()
        out += sim.step(step_us * 1e-6, world=world, idle=idle)
        if stamps(out, "ATTITUDE"):
            break
    return out


def stamps(messages: list[Any], name: str) -> list[int]:
    return [int(m.time_boot_ms) for m in messages if m.get_type() == name]


def test_with_transport_latency_held_states_arrive_an_interval_apart_through_the_resume() -> None:
    sim = latency_simulator(transport_s=0.15)
    idle_states, idle_positions = [], []
    for k in range(100):  # idle, held: a state with each position, every 200 ms
        out = lockstep_step(sim, idle=True)
        idle_states += stamps(out, "ATTITUDE")
        idle_positions += stamps(out, "LOCAL_POSITION_NED")
        if k >= 30 and stamps(out, "ATTITUDE"):
            break  # the client starts on the state that has just arrived
    # (The state at boot went before the positions were asked for.)
    assert idle_positions and idle_positions == idle_states[1:]
    assert all(b - a == 200 for a, b in itertools.pairwise(idle_states))
    # Driving: each step is taken on the arrival of a state, and every step brings one, an
    # attitude interval after the one before, while held and after the world moved again.
    arrivals_ms, states_ms, moved_at = [], [], None
    held_eta = sim.truth().eta.copy()
    for k in range(40):
        out = lockstep_step(sim, idle=False)
        got = stamps(out, "ATTITUDE")
        assert len(got) == 1, (k, got)
        arrivals_ms.append(sim.autopilot.time_boot_ms(sim.time_us))
        states_ms += got
        if moved_at is None and (sim.truth().eta != held_eta).any():
            moved_at = k
    assert moved_at is not None and moved_at <= 1  # the first answer is to a position's state
    assert all(b - a == 100 for a, b in itertools.pairwise(states_ms))
    assert all(a - s == 150 for a, s in zip(arrivals_ms, states_ms, strict=True))


def test_the_held_idle_clock_waits_for_an_echoing_client_to_have_handled_the_state() -> None:
    pacer = LockstepPacer(0.01, 1.0, now_s=0.0)
    assert pacer.deadline_s() == 0.01  # no echo seen yet: the plain idle clock
    pacer.on_handled(handled_ms=0, present_ms=0)
    assert pacer.deadline_s() == 0.01
    assert pacer.on_deadline(0.01) is StepKind.IDLE
    pacer.on_state_sent()  # state 100: not handled yet, awaited up to the time-out
    assert pacer.deadline_s() == 1.01
    pacer.on_handled(handled_ms=0, present_ms=100)  # an older one: still awaited
    assert pacer.deadline_s() == 1.01
    pacer.on_handled(handled_ms=100, present_ms=100)
    assert pacer.deadline_s() == 0.02
    assert pacer.on_deadline(0.5) is StepKind.IDLE and pacer.idle_waits == 0
    # A state not handled in time: an idle wait, counted, and the plain clock until it echoes.
    pacer.on_state_sent()
    assert pacer.on_deadline(1.5) is StepKind.IDLE and pacer.idle_waits == 1
    pacer.on_state_sent()
    assert pacer.deadline_s() == 1.51
    # While the client drives its echoes of handled states do not take or hold steps.
    assert pacer.on_override(1.6, drives=True)
    pacer.on_handled(handled_ms=300, present_ms=300)
    assert pacer.deadline_s() == 2.6


def test_an_arm_just_after_the_first_override_stays_armed_with_actuation_latency() -> None:
    # The GCS heard last long ago (the daemon's heartbeats are on the wall clock); the first
    # override and the arm command reach the autopilot at the same instant (a lockstep
    # answer to an older state takes no step). The failsafes hear the override on arrival,
    # so the arm is not disarmed by the GCS failsafe before its pulses act 50 ms later.
    sim = latency_simulator(transport_s=0.0, actuation_s=0.05)
    sim.receive(packed(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)), True)
    for _ in range(80):  # 8 s: longer than FS_GCS_TIMEOUT (5 s)
        sim.step(0.1, world=False, idle=True)
    neutral = [1500] * 8 + [65535] * 10
    sim.receive(packed(mavlink.MAVLink_rc_channels_override_message(1, 1, *neutral)), True)
    sim.receive(
        packed(
            mavlink.MAVLink_command_long_message(
                1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
            )
        ),
        True,
    )
    assert sim.autopilot.armed
    for _ in range(3):
        sim.receive(packed(mavlink.MAVLink_rc_channels_override_message(1, 1, *neutral)), True)
        sim.step(0.1)
        assert sim.autopilot.armed
    assert sim.autopilot.servo_outputs_us(sim.time_us)[:4] == (1500,) * 4
