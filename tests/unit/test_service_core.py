"""The daemon's pure core (`ServiceCore`) against a scripted ArduSub, in simulated time.

No sockets and no wall clock: every message goes through pymavlink's MAVLink 2 framing (as
the links do), the scripted autopilot streams LOCAL_POSITION_NED and ATTITUDE at the
requested 10 Hz and a HEARTBEAT at 1 Hz, and the core is ticked every 20 ms of simulated time
like the daemon's shell. The shipped configs/service.yaml (paper's vehicle, DOBMPC, the
paper's circle) is the configuration unless a test lays something over it.

Stated times are simulated: stale state after `stale_periods` periods, or
`estimator.max_age_ms` if longer (position stream), or as long on the monotonic clock (no
state at all); heartbeat loss after `heartbeat_timeout_s`; neutral the moment a stop begins,
for `neutral_hold_s`, then three releases.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.control.controllers import Controller, ControlStep, VehicleState
from rov_companion.control.thrusters import PWM_NEUTRAL_US
from rov_companion.daemon.config import ServiceConfig
from rov_companion.daemon.config_files import parse_service_config
from rov_companion.daemon.core import ServiceCore, initial_trajectory
from rov_companion.daemon.outputs import RC_RELEASE_EXT, CoreOutput, LogLine, StepRecord
from rov_companion.ground.protocol import CMD_HOLD, CMD_START, CMD_STOP, Mode
from rov_companion.mavlink.link import MavlinkCodec, MavMessage
from rov_companion.mavlink.mission import (
    CANCELLED,
    INVALID,
    MissionSender,
    SendOutcome,
    TimedPoint,
    points_from_arrays,
)
from rov_companion.mavlink.session_types import SessionOutput
from rov_companion.trajectory.base import ReferencePoint, Trajectory
from sitl.config import merge
from tests.unit.test_session import FakeArduSub

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
TICK_S = 0.02  # the shell's housekeeping tick
TICKS_PER_PERIOD = 5  # in real time the autopilot streams state every 0.1 s, the period
PERIOD_MS = 100
GROUND = (255, 190)  # a ground tool (rov-companion status / start / upload)
DAEMON = (255, 191)  # identity of the shipped service file
EPS_S = 1e-9


def service_config(vehicle: dict[str, Any] | None = None, **sections: Any) -> ServiceConfig:
    """configs/service.yaml with `sections` laid over it, and `vehicle` over
    configs/vehicles/paper.yaml (nested mappings merge, anything else replaces).

    The loop guard is off: the scripted ArduSub streams a state that does not answer the
    thrust, so no loop closes and the guard would rightly stop a long run (it has its own
    tests, tests/unit/test_guard.py and tests/integration/test_guard.py)."""
    data = yaml.safe_load((CONFIGS / "service.yaml").read_text())
    data["guard"]["enabled"] = False
    data["vehicle"] = "vehicles/paper.yaml"  # the shipped service file names the BlueROV2's
    if vehicle is not None:
        data["vehicle"] = merge(
            yaml.safe_load((CONFIGS / "vehicles" / "paper.yaml").read_text()), vehicle
        )
    return parse_service_config(merge(data, sections), CONFIGS)


class Loop:
    """The core closed on a scripted ArduSub and a ground tool, in simulated time.

    Every message either way is framed and decoded again. Switches: `heartbeats`,
    `positions`, `attitudes` (streams on or off), `poison` (a field of the next message of
    a type set to NaN), `ticks_per_period` (fewer: the vehicle's clock runs faster than
    real time, as in a lockstep simulation), `attitude_lag_ms` (the attitude stamped that
    much after the position, at its own phase as on ArduSub), `position_lag_ms` (the
    position stamped that much after the attitude and sent after it: the streams' phases the
    other way round) and `lose` (the state messages of these periods that do not arrive, as
    (type, period number)).
    """

    def __init__(
        self,
        config: ServiceConfig,
        trajectory: Trajectory | None = None,
        ardusub: FakeArduSub | None = None,
    ) -> None:
        self.core = ServiceCore(config, trajectory)
        self.ardusub = ardusub or FakeArduSub()
        self.ticks = 0
        self.ticks_per_period = TICKS_PER_PERIOD
        self.periods = 0
        self.heartbeats = True
        self.positions = True
        self.attitudes = True
        self.poison: tuple[str, str] | None = None
        self.attitude_lag_ms = 0
        self.position_lag_ms = 0
        self.lose: set[tuple[str, int]] = set()
        self.to_autopilot: list[tuple[float, MavMessage]] = []
        self.to_ground: list[tuple[float, MavMessage]] = []
        self.logs: list[tuple[float, LogLine]] = []
        self.steps: list[StepRecord] = []
        self.last_heartbeat_s = -math.inf
        self.last_position_s = -math.inf
        self.last_position_ms = -1
        self._tx = MavlinkCodec(*DAEMON)
        self._rx = MavlinkCodec(1, 1)
        self._ground = MavlinkCodec(*GROUND)

    @property
    def now_s(self) -> float:
        return self.ticks * TICK_S

    # -- the wire ------------------------------------------------------------------------

    def _deliver(self, msg: MavMessage) -> MavMessage:
        (out,) = self._rx.decode(self._tx.encode(msg), datagram=True)
        return out

    def take(self, out: CoreOutput) -> list[MavMessage]:
        """Record what the core produced, let the autopilot answer; the ground's messages."""
        now = self.now_s
        self.logs.extend((now, line) for line in out.logs)
        if out.step is not None:
            self.steps.append(out.step)
        to_autopilot, to_ground = [], []
        for send in out.sends:
            msg = self._deliver(send.msg)
            if send.to in ("autopilot", "both"):
                to_autopilot.append(msg)
            if send.to in ("ground", "both"):
                to_ground.append(msg)
        self.to_autopilot.extend((now, m) for m in to_autopilot)
        self.to_ground.extend((now, m) for m in to_ground)
        for reply in self.ardusub.answer(SessionOutput(tuple(to_autopilot))):
            to_ground += self._from_autopilot(reply)
        return to_ground

    def _from_autopilot(self, msg: MavMessage) -> list[MavMessage]:
        rx_ns = round(self.now_s * 1e9)
        return self.take(self.core.on_autopilot(msg, rx_ns, self.now_s))

    def from_ground(self, msg: MavMessage) -> list[MavMessage]:
        """A message from the ground tool; the core's messages for the ground in reply."""
        (framed,) = self._rx.decode(self._ground.encode(msg), datagram=True)
        return self.take(self.core.on_ground(framed, self.now_s))

    # -- time ------------------------------------------------------------------------------

    def _state_message(self, msg: MavMessage) -> MavMessage:
        if self.poison is not None and self.poison[0] == msg.get_type():
            setattr(msg, self.poison[1], math.nan)
            self.poison = None
            return self.ardusub.frame(msg)
        return msg

    def _vehicle_period(self) -> None:
        a = self.ardusub
        a.boot_ms += PERIOD_MS
        self.periods += 1
        if self.heartbeats and self.periods % 10 == 0:
            self.last_heartbeat_s = self.now_s
            self._from_autopilot(a.heartbeat())
        if not a.streaming:
            return
        # Position first, then attitude, as ArduSub's SITL sends them (unless the position
        # lags).
        if not self.position_lag_ms:
            self._position(a)
        if self.attitudes and ("ATTITUDE", self.periods) not in self.lose:
            attitude = a.attitude()
            if self.attitude_lag_ms:
                attitude.time_boot_ms += self.attitude_lag_ms
                attitude = a.frame(attitude)
            self._from_autopilot(self._state_message(attitude))
        if self.position_lag_ms:
            self._position(a)

    def _position(self, a: FakeArduSub) -> None:
        if self.positions and ("LOCAL_POSITION_NED", self.periods) not in self.lose:
            position = a.position()
            if self.position_lag_ms:
                position.time_boot_ms += self.position_lag_ms
                position = a.frame(position)
            self.last_position_s, self.last_position_ms = self.now_s, position.time_boot_ms
            self._from_autopilot(self._state_message(position))

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / TICK_S)):
            self.step()

    def step(self) -> None:
        self.ticks += 1
        if self.ticks % self.ticks_per_period == 0:
            self._vehicle_period()
        self.take(self.core.tick(self.now_s))

    def until(self, pred: Callable[[], bool], timeout_s: float, what: str) -> float:
        """Run until `pred` holds; the simulated time it took."""
        start = self.now_s
        while not pred():
            if self.now_s - start > timeout_s:
                raise AssertionError(f"{what}: not within {timeout_s} s of simulated time")
            self.step()
        return self.now_s - start

    # -- what came out ---------------------------------------------------------------------

    def command(self, command: int, param1: float = 0.0) -> tuple[int, list[str]]:
        """A COMMAND_LONG to the daemon: the ACK's result and the texts that came before it."""
        msg = mav.MAVLink_command_long_message(*DAEMON, command, 0, param1, 0, 0, 0, 0, 0, 0)
        replies = self.from_ground(msg)
        kinds = [m.get_type() for m in replies]
        ack = replies[kinds.index("COMMAND_ACK")]
        assert ack.command == command
        assert (ack.target_system, ack.target_component) == GROUND
        return int(ack.result), status_texts(replies[: kinds.index("COMMAND_ACK")])

    def overrides(
        self, start: int = 0, end: int | None = None
    ) -> list[tuple[float, tuple[int, ...]]]:
        """(time, PWM on the thruster channels) of each RC_CHANNELS_OVERRIDE sent, among
        messages `start` to `end` of `to_autopilot`."""
        return [
            (t, tuple(int(getattr(m, f"chan{ch}_raw")) for ch in self.core.channels))
            for t, m in self.to_autopilot[start:end]
            if m.get_type() == "RC_CHANNELS_OVERRIDE"
        ]

    def last_text(self, prefix: str) -> tuple[int, float]:
        """Index in `to_autopilot` and time of the last STATUSTEXT that starts with `prefix`."""
        return next(
            (i, t)
            for i, (t, m) in reversed(list(enumerate(self.to_autopilot)))
            if m.get_type() == "STATUSTEXT" and str(m.text).startswith(prefix)
        )

    def modes(self) -> list[tuple[float, str]]:
        """(time, text) of each mode change, e.g. "mode tracking: start; following ..."."""
        return [(t, line.text) for t, line in self.logs if line.event == "mode"]

    def mode_since(self, mode: Mode) -> float:
        """When the core last entered `mode`."""
        prefix = f"mode {mode.name.lower()}"
        return max(t for t, text in self.modes() if text.startswith(prefix))

    def stop_text(self) -> str:
        return next(text for _, text in reversed(self.modes()) if text.startswith("mode stopping"))

    # -- set-ups ---------------------------------------------------------------------------

    def ready(self) -> None:
        self.until(lambda: self.core.session.ready, 5.0, "vehicle ready")

    def tracking(self, seconds: float = 1.0) -> None:
        """Ready, started, armed and tracking for `seconds`."""
        self.ready()
        assert self.command(CMD_START) == (mav.MAV_RESULT_ACCEPTED, [ARMING])
        self.until(lambda: self.core.mode is Mode.TRACKING, 3.0, "tracking")
        self.run(seconds)


def status_texts(messages: list[MavMessage]) -> list[str]:
    """The STATUSTEXTs among `messages`, their MAVLink 2 chunks joined."""
    texts: list[str] = []
    chunk_id = None
    for m in messages:
        if m.get_type() != "STATUSTEXT":
            continue
        if m.id != 0 and m.id == chunk_id:
            texts[-1] += str(m.text)
        else:
            texts.append(str(m.text))
        chunk_id = m.id
    return texts


def paper_loop(**sections: Any) -> Loop:
    config = service_config(**sections)
    return Loop(config, initial_trajectory(config))


ARMING = "arming the autopilot to start"
NEUTRAL = (PWM_NEUTRAL_US,) * 4
RELEASED = (RC_RELEASE_EXT,) * 4


def assert_neutral_then_released(loop: Loop) -> None:
    """After the last stop began: neutral at once and every period for neutral_hold_s (to
    within a tick), then three releases a period apart, then idle."""
    start, stop_s = loop.last_text("mode stopping")
    sent = loop.overrides(start)
    period_s = loop.core.config.loop.period_s
    hold_s = loop.core.config.safety.neutral_hold_s
    n_neutral = len(sent) - 3
    assert [p for _, p in sent] == [NEUTRAL] * n_neutral + [RELEASED] * 3, sent
    assert sent[0][0] == stop_s
    times = np.array([t for t, _ in sent])
    assert np.all(np.diff(times) >= period_s - EPS_S)
    assert np.all(np.diff(times) <= period_s + TICK_S + EPS_S)
    assert hold_s - EPS_S <= times[n_neutral] - stop_s <= hold_s + period_s + EPS_S
    assert loop.core.mode is Mode.IDLE
    assert loop.mode_since(Mode.IDLE) - times[-1] == pytest.approx(period_s, abs=TICK_S + EPS_S)


# ---------------------------------------------------------------- modes


def test_idle_sends_no_overrides_while_it_sets_the_vehicle_up() -> None:
    loop = paper_loop()
    loop.run(3.0)
    assert loop.core.session.ready and loop.core.mode is Mode.IDLE
    assert loop.overrides() == []
    beats = [m for _, m in loop.to_autopilot if m.get_type() == "HEARTBEAT"]
    assert len(beats) == 3  # at 0, 1 and 2 s
    assert all(
        m.custom_mode == Mode.IDLE and m.system_status == mav.MAV_STATE_STANDBY for m in beats
    )
    assert all(m.get_srcSystem() == 255 and m.get_srcComponent() == 191 for m in beats)


def test_start_arms_with_neutral_then_tracks_one_override_per_state() -> None:
    loop = paper_loop()
    loop.ready()
    mark = len(loop.to_autopilot)
    assert loop.command(CMD_START) == (mav.MAV_RESULT_ACCEPTED, [ARMING])
    loop.run(0.2)
    # The arm command right after the first neutral override: ArduSub's pilot-input
    # failsafe counts from boot, and would disarm at once without pilot input.
    sent = [
        m
        for _, m in loop.to_autopilot[mark:]
        if m.get_type() in ("COMMAND_LONG", "RC_CHANNELS_OVERRIDE")
    ]
    assert [m.get_type() for m in sent[:2]] == ["RC_CHANNELS_OVERRIDE", "COMMAND_LONG"]
    commands = [m for m in sent if m.get_type() == "COMMAND_LONG"]
    assert [(m.command, m.param1) for m in commands] == [(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)]
    # ArduSub reports the arming in its next heartbeat (1 Hz): until then one neutral
    # override per state, so that its pilot-input failsafe does not disarm it.
    loop.until(lambda: loop.core.mode is Mode.TRACKING, 1.1, "tracking")
    tracking_from, _ = loop.last_text("mode tracking: armed; following circle (120 s)")
    arming = loop.overrides(mark, tracking_from)
    assert len(arming) >= 1 and all(p == NEUTRAL for _, p in arming)
    assert np.diff([t for t, _ in arming]) == pytest.approx([0.1] * (len(arming) - 1))
    loop.run(2.0)
    # The first step in the period of the heartbeat that reported the arming, then 20.
    tracked = loop.overrides(tracking_from)
    assert len(tracked) == len(loop.steps) == 21
    assert np.diff([t for t, _ in tracked]) == pytest.approx([0.1] * 20)
    assert any(p != NEUTRAL for _, p in tracked)
    assert np.all(np.diff([s.time_boot_ms for s in loop.steps]) == PERIOD_MS)
    assert all(s.mode == "tracking" and s.step.ok for s in loop.steps)
    assert [s.pwm_us for s in loop.steps] == [p for _, p in tracked]
    # Trajectory time from 0 at the first step, on the vehicle's clock.
    assert [s.traj_time_s for s in loop.steps] == pytest.approx([0.1 * k for k in range(21)])
    beat = [m for _, m in loop.to_autopilot if m.get_type() == "HEARTBEAT"][-1]
    assert beat.custom_mode == Mode.TRACKING and beat.system_status == mav.MAV_STATE_ACTIVE


def test_one_step_per_period_when_samples_are_lost_and_the_attitude_lags() -> None:
    """A lost sample costs at most the step of its period, never a second step a few
    milliseconds after the late one: steps stay at least 3/4 of a period apart.

    Two positions lost in a row put the tick on the attitude's phase (a step on a late
    attitude starts the grid again from it); then a single position, a single attitude and
    both are lost, each with the tick on either stream's phase.
    """
    loop = paper_loop()
    loop.attitude_lag_ms = 10
    loop.tracking(1.0)
    k = loop.periods + 1
    pos, att = "LOCAL_POSITION_NED", "ATTITUDE"
    pattern = [(pos, 0), (pos, 1), (pos, 6), (att, 11), (pos, 16), (att, 16), (pos, 21)]
    loop.lose = {(kind, k + n) for kind, n in pattern}
    mark = len(loop.steps)
    loop.run(3.0)
    times = np.array([s.time_boot_ms for s in loop.steps[mark:]])
    gaps = np.diff(times)
    assert loop.core.mode is Mode.TRACKING
    assert gaps.min() >= 0.75 * PERIOD_MS, gaps
    # 30 periods; at most one step missed for each period with a lost sample.
    assert len(times) >= 30 - 6, gaps
    assert gaps.max() <= 3 * PERIOD_MS, gaps


@pytest.mark.parametrize("lag_ms", [0, 10, 20])
def test_a_position_that_trails_the_attitude_is_waited_for(lag_ms: int) -> None:
    """The position stream 0-20 ms after the attitude's (its stamp too): each step is
    taken at the position's time, not on the attitude with the previous period's position
    (almost a period old); with samples of either stream lost, steps stay at least 3/4 of a
    period apart and only two positions lost in a row make a step on an older one."""
    loop = paper_loop()
    loop.position_lag_ms = lag_ms
    loop.tracking(1.0)
    mark = len(loop.steps)
    loop.run(1.0)
    steady = loop.steps[mark:]
    assert len(steady) == 10
    assert all(s.estimate.pos_age_ms == 0 for s in steady)
    assert np.all(np.diff([s.time_boot_ms for s in steady]) == PERIOD_MS)
    k = loop.periods + 1
    pos, att = "LOCAL_POSITION_NED", "ATTITUDE"
    pattern = [(pos, 0), (pos, 5), (att, 10), (pos, 15), (att, 15), (pos, 20), (pos, 21)]
    loop.lose = {(kind, k + n) for kind, n in pattern}
    mark = len(loop.steps)
    loop.run(3.0)
    lossy = loop.steps[mark:]
    gaps = np.diff([s.time_boot_ms for s in lossy])
    assert loop.core.mode is Mode.TRACKING
    assert gaps.min() >= 0.75 * PERIOD_MS, gaps
    assert len(lossy) >= 30 - 6, gaps
    # A lost position is waited for: the step after it is on the next one. After two lost
    # in a row the step goes ahead on the attitude a period and a half past the tick.
    ages = [s.estimate.pos_age_ms for s in lossy]
    assert sum(a > 0 for a in ages) == 1, ages


def test_one_step_every_period_with_position_at_half_the_rate() -> None:
    """Position at 5 Hz (every other one lost), attitude at 10 Hz: once the cadence is seen
    (within 1 s: the median of the last intervals) the control period stays 0.1 s, the state
    between positions being predicted; before that a step waits for its position."""
    loop = paper_loop()
    loop.tracking(1.0)
    k = loop.periods + 1
    loop.lose = {("LOCAL_POSITION_NED", k + n) for n in range(0, 60, 2)}
    mark = len(loop.steps)
    loop.run(4.0)
    times = np.array([s.time_boot_ms for s in loop.steps[mark:]])
    settled = times[times >= times[0] + 1000]
    gaps = np.diff(settled)
    assert loop.core.mode is Mode.TRACKING
    assert len(gaps) >= 28 and np.all(gaps == PERIOD_MS), gaps
    assert np.any(np.diff(times[times < times[0] + 1000]) > PERIOD_MS)  # it waited at first


def test_a_lost_position_at_the_stream_rate_is_waited_for() -> None:
    """Positions at the control rate with one lost: that period's step waits for a sample
    (no step on the attitude alone with an extrapolated velocity)."""
    loop = paper_loop()
    loop.tracking(1.0)
    k = loop.periods + 1
    loop.lose = {("LOCAL_POSITION_NED", k + 5)}
    mark = len(loop.steps)
    loop.run(2.0)
    gaps = np.diff([s.time_boot_ms for s in loop.steps[mark:]])
    assert sorted(set(gaps.tolist())) == [PERIOD_MS, 2 * PERIOD_MS]
    assert int(np.sum(gaps == 2 * PERIOD_MS)) == 1


def test_stop_command_sends_neutral_then_releases() -> None:
    loop = paper_loop()
    loop.tracking()
    assert loop.command(CMD_STOP) == (mav.MAV_RESULT_ACCEPTED, ["mode stopping: stop command"])
    loop.run(2.0)
    assert_neutral_then_released(loop)
    assert loop.modes()[-1][1] == "mode idle: thrusters neutral, overrides released"
    assert not loop.core.finished  # a stop command is not a shutdown
    mark = len(loop.to_autopilot)
    assert loop.command(CMD_STOP) == (mav.MAV_RESULT_ACCEPTED, [])  # idle: nothing to stop
    loop.run(1.0)
    assert loop.core.mode is Mode.IDLE and loop.overrides(mark) == []


@pytest.mark.parametrize("tracking", [True, False])
def test_shutdown_sends_neutral_then_releases_then_finishes(tracking: bool) -> None:
    """Also when idle: neutral is the end of every exit."""
    loop = paper_loop()
    if tracking:
        loop.tracking()
    else:
        loop.ready()
    loop.take(loop.core.request_shutdown("SIGTERM received", loop.now_s))
    assert loop.stop_text() == "mode stopping: SIGTERM received"
    loop.until(lambda: loop.core.finished, 1.5, "finished")
    assert_neutral_then_released(loop)


def test_hold_and_continue() -> None:
    loop = paper_loop()
    loop.ready()
    assert loop.command(CMD_HOLD) == (
        mav.MAV_RESULT_TEMPORARILY_REJECTED,
        ["command 193 refused: not tracking"],
    )
    loop.tracking(seconds=2.0)
    last_tracking = loop.steps[-1]
    held_at_s = last_tracking.traj_time_s
    assert loop.command(CMD_HOLD, 1.0) == (
        mav.MAV_RESULT_TEMPORARILY_REJECTED,
        ["command 193 refused: not holding"],
    )
    assert loop.command(CMD_HOLD) == (
        mav.MAV_RESULT_ACCEPTED,
        [f"mode holding: hold command at t = {held_at_s:.1f} s"],
    )
    n = len(loop.steps)
    loop.run(1.0)
    held = loop.steps[n:]
    assert len(held) == 10 and all(s.mode == "holding" for s in held)
    # Station keeping at the last reference point, at rest; trajectory time stands still.
    for s in held:
        np.testing.assert_array_equal(s.reference.eta, last_tracking.reference.eta)
        np.testing.assert_array_equal(s.reference.eta_dot, np.zeros(3))
        assert s.traj_time_s == held_at_s
    assert loop.command(CMD_HOLD) == (mav.MAV_RESULT_ACCEPTED, [])  # already holding
    assert loop.command(CMD_HOLD, 1.0) == (
        mav.MAV_RESULT_ACCEPTED,
        [f"mode tracking: continue circle at t = {held_at_s:.1f} s"],
    )
    n = len(loop.steps)
    loop.run(1.0)
    resumed = loop.steps[n:]
    assert len(resumed) == 10 and all(s.mode == "tracking" for s in resumed)
    # From where it was held, not from where it would be without the hold.
    assert [s.traj_time_s for s in resumed] == pytest.approx(
        [held_at_s + 0.1 * k for k in range(10)], abs=1e-9
    )
    circle = loop.core.trajectory
    assert circle is not None
    for s in resumed:
        np.testing.assert_allclose(s.reference.eta, circle.sample(s.traj_time_s).eta, atol=1e-12)


@pytest.mark.parametrize("on_end", ["neutral", "hold"])
def test_trajectory_end(on_end: str) -> None:
    loop = paper_loop(
        tracking={
            "on_end": on_end,
            "trajectory": {"shape": "circle", "radius_m": 5.0, "duration": 2.0},
        }
    )
    loop.tracking(seconds=0.0)
    loop.until(lambda: loop.core.mode is not Mode.TRACKING, 2.5, "the end")
    ended = loop.steps[-1]
    if on_end == "neutral":
        assert loop.stop_text() == "mode stopping: circle ended"
        assert ended.traj_time_s == pytest.approx(1.9)  # the last step before t = 2 s
        loop.run(1.5)
        assert_neutral_then_released(loop)
        return
    assert loop.modes()[-1][1] == "mode holding: circle ended; holding its last point"
    n = len(loop.steps)
    loop.run(1.0)
    held = loop.steps[n - 1 :]
    assert len(held) == 11 and all(s.mode == "holding" for s in held)
    circle = loop.core.trajectory
    assert circle is not None
    for s in held:
        np.testing.assert_allclose(s.reference.eta, circle.sample(2.0).eta, atol=1e-12)
    assert loop.command(CMD_HOLD, 1.0) == (
        mav.MAV_RESULT_DENIED,
        ["command 193 refused: circle has ended"],
    )


# ---------------------------------------------------------------- refusals


def test_start_refused_without_a_trajectory_says_why_before_the_ack() -> None:
    loop = Loop(service_config(tracking={"trajectory": None}))
    loop.ready()
    mark = len(loop.to_autopilot)
    assert loop.command(CMD_START) == (
        mav.MAV_RESULT_DENIED,
        ["command 300 refused: no trajectory loaded"],
    )
    loop.run(1.0)
    assert loop.core.mode is Mode.IDLE and loop.overrides() == []
    assert "COMMAND_LONG" not in [m.get_type() for _, m in loop.to_autopilot[mark:]]  # no arming


@pytest.mark.parametrize(
    ("case", "reason"),
    [
        ("no heartbeat yet", "vehicle waiting_heartbeat"),
        ("no position estimate yet", "vehicle waiting_position"),
    ],
)
def test_start_refused_before_set_up_says_why(case: str, reason: str) -> None:
    config = service_config()
    loop = Loop(config, initial_trajectory(config))
    loop.heartbeats = case != "no heartbeat yet"
    loop.positions = case != "no position estimate yet"
    loop.run(3.0)
    result, texts = loop.command(CMD_START)
    assert result == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert len(texts) == 1 and texts[0].startswith(f"command 300 refused: {reason}"), texts
    loop.run(1.0)
    assert loop.core.mode is Mode.IDLE and loop.overrides() == []


REFUSED_SERVO1 = "SERVO1_FUNCTION is 33 (Motor1); passthrough of RC channel"
REREADING = "reading the vehicle's parameters again (refused: "


def refused_loop() -> Loop:
    """Set up against an autopilot whose SERVO1 is still Motor1 (set_params is off): refused."""
    ardusub = FakeArduSub()
    ardusub.params["SERVO1_FUNCTION"] = 33.0
    config = service_config()
    loop = Loop(config, initial_trajectory(config), ardusub)
    loop.run(3.0)
    assert (loop.core.session.refusal or "").startswith(REFUSED_SERVO1)
    return loop


def param_reads(loop: Loop, start: int = 0) -> list[str]:
    return [
        str(m.param_id)
        for _, m in loop.to_autopilot[start:]
        if m.get_type() == "PARAM_REQUEST_READ"
    ]


def final_start_ack(loop: Loop, start: int) -> tuple[int, list[str]]:
    """After a start answered MAV_RESULT_IN_PROGRESS: the final COMMAND_ACK's result and
    the texts to the ground tool before it (to_ground from `start`)."""
    sent = [m for _, m in loop.to_ground[start:]]
    acks = [
        k
        for k, m in enumerate(sent)
        if m.get_type() == "COMMAND_ACK"
        and m.command == CMD_START
        and m.result != mav.MAV_RESULT_IN_PROGRESS
    ]
    assert len(acks) == 1, [m.to_dict() for m in sent if m.get_type() == "COMMAND_ACK"]
    ack = sent[acks[0]]
    assert (ack.target_system, ack.target_component) == GROUND
    return int(ack.result), status_texts(sent[: acks[0]])


def test_start_while_refused_reads_again_and_fails_with_the_reason_if_still_wrong() -> None:
    loop = refused_loop()
    mark, ground = len(loop.to_autopilot), len(loop.to_ground)
    result, before_ack = loop.command(CMD_START)
    assert result == mav.MAV_RESULT_IN_PROGRESS
    assert len(before_ack) == 1 and before_ack[0].startswith(REREADING + REFUSED_SERVO1), before_ack
    assert "SERVO1_FUNCTION" in param_reads(loop, mark)
    loop.run(1.0)
    result, texts = final_start_ack(loop, ground)
    assert result == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert texts[-1].startswith(f"command 300 refused: {REFUSED_SERVO1}"), texts
    assert (loop.core.session.refusal or "").startswith(REFUSED_SERVO1)
    assert loop.core.mode is Mode.IDLE and loop.overrides() == []
    # The next start reads again (the refusal never becomes final).
    mark = len(loop.to_autopilot)
    assert loop.command(CMD_START)[0] == mav.MAV_RESULT_IN_PROGRESS
    assert "SERVO1_FUNCTION" in param_reads(loop, mark)


def test_start_while_refused_tracks_once_the_parameters_are_right() -> None:
    loop = refused_loop()
    loop.ardusub.params["SERVO1_FUNCTION"] = 61.0  # the operator put it right
    loop.run(2.0)
    assert loop.core.session.phase.value == "refused"  # nothing reads on its own
    ground = len(loop.to_ground)
    assert loop.command(CMD_START)[0] == mav.MAV_RESULT_IN_PROGRESS
    loop.until(lambda: loop.core.mode is Mode.TRACKING, 3.0, "tracking")
    result, texts = final_start_ack(loop, ground)
    assert (result, texts[-2:]) == (
        mav.MAV_RESULT_ACCEPTED,
        ["position estimate available: ready", ARMING],
    )
    assert loop.core.session.refusal is None


def test_stop_cancels_a_start_waiting_for_the_parameters() -> None:
    loop = refused_loop()
    loop.ardusub.params["SERVO1_FUNCTION"] = 61.0
    loop.ardusub.drop_requests = 100  # the re-read goes unanswered for a while
    ground = len(loop.to_ground)
    assert loop.command(CMD_START)[0] == mav.MAV_RESULT_IN_PROGRESS
    stop = mav.MAVLink_command_long_message(*DAEMON, CMD_STOP, 0, 0, 0, 0, 0, 0, 0, 0)
    acks = [m for m in loop.from_ground(stop) if m.get_type() == "COMMAND_ACK"]
    assert [(m.command, m.result) for m in acks] == [
        (CMD_START, mav.MAV_RESULT_FAILED),
        (CMD_STOP, mav.MAV_RESULT_ACCEPTED),
    ]
    result, texts = final_start_ack(loop, ground)
    assert (result, texts[-1]) == (
        mav.MAV_RESULT_FAILED,
        "command 300 refused: cancelled by a stop command",
    )
    loop.ardusub.drop_requests = 0
    loop.run(8.0)
    assert loop.core.session.ready  # the re-read itself went on
    assert loop.core.mode is Mode.IDLE and loop.overrides() == []


# ---------------------------------------------------------------- safety paths


def position_stale_s(config: ServiceConfig) -> float:
    """How long a position may be missing: safety.stale_periods periods, or
    estimator.max_age_ms if longer (the shipped file's, for a DVL)."""
    return max(config.safety.stale_periods * config.loop.period_s,
               config.estimator.max_age_ms * 1e-3)  # fmt: skip


def test_stale_position_stops_after_stale_periods_of_vehicle_time() -> None:
    """The position stream stops, the attitude stream goes on: its clock tells the age. The
    vehicle runs at 2.5 x real time (a lockstep simulation), so that the vehicle's clock,
    not the monotonic one, notices first."""
    loop = paper_loop()
    loop.tracking()
    loop.ticks_per_period = 2
    loop.positions = False
    loop.until(lambda: loop.core.mode is Mode.STOPPING, 2.0, "stopping")
    age_ms = loop.ardusub.boot_ms - loop.last_position_ms
    stale_ms = round(position_stale_s(loop.core.config) * 1e3)
    assert stale_ms < age_ms <= stale_ms + PERIOD_MS
    assert loop.stop_text() == f"mode stopping: stale state: position {age_ms} ms old"
    # Until then the steps went on with the estimator's prediction, never on a stale one.
    late = [s for s in loop.steps if s.time_boot_ms > loop.last_position_ms]
    assert late and all(0 < s.estimate.pos_age_ms <= stale_ms for s in late)
    loop.run(1.5)
    assert_neutral_then_released(loop)


def test_stale_position_in_real_time_stops_on_the_monotonic_clock() -> None:
    loop = paper_loop()
    loop.tracking()
    loop.positions = False
    loop.until(lambda: loop.core.mode is Mode.STOPPING, 2.0, "stopping")
    limit_s = position_stale_s(loop.core.config)
    waited_s = loop.now_s - loop.last_position_s
    assert limit_s < waited_s <= limit_s + TICK_S + EPS_S
    assert loop.stop_text() == f"mode stopping: stale state: no position for {waited_s:.2f} s"
    loop.run(1.5)
    assert_neutral_then_released(loop)


def test_no_state_at_all_stops_on_the_monotonic_clock() -> None:
    """Nothing arrives, so no vehicle time passes: the core's own clock decides."""
    loop = paper_loop()
    loop.tracking()
    loop.positions = loop.attitudes = False
    mark = len(loop.to_autopilot)
    loop.until(lambda: loop.core.mode is Mode.STOPPING, 2.0, "stopping")
    limit_s = position_stale_s(loop.core.config)
    waited_s = loop.now_s - loop.last_position_s
    assert limit_s < waited_s <= limit_s + TICK_S + EPS_S
    assert loop.stop_text() == f"mode stopping: stale state: no position for {waited_s:.2f} s"
    assert loop.overrides(mark)[0][1] == NEUTRAL  # no step without state
    loop.run(1.5)
    assert_neutral_then_released(loop)


@pytest.mark.parametrize(
    ("message", "field"),
    [
        ("LOCAL_POSITION_NED", "x"),
        ("LOCAL_POSITION_NED", "vy"),
        ("ATTITUDE", "yaw"),
        ("ATTITUDE", "yawspeed"),
    ],
)
def test_non_finite_state_is_rejected_counted_and_stops_tracking(message: str, field: str) -> None:
    loop = paper_loop()
    loop.ready()
    # Idle: rejected and counted, nothing else.
    for _ in range(2):
        loop.poison = (message, field)
        loop.run(0.1)
    assert loop.core.estimator.rejections.non_finite == 2
    assert loop.core.telemetry_values(loop.now_s)["rejects"] == 2.0
    rejected = [line for _, line in loop.logs if line.event == "sample_rejected"]
    assert [line.text for line in rejected] == [f"{message} rejected: non_finite"] * 2
    assert loop.core.mode is Mode.IDLE and loop.core.session.ready and loop.overrides() == []
    # Tracking: the same sample stops it at once.
    loop.tracking()
    n = len(loop.steps)
    loop.poison = (message, field)
    loop.until(lambda: loop.core.mode is Mode.STOPPING, 0.1 + EPS_S, "stopping")
    assert loop.stop_text() == f"mode stopping: non-finite state ({message})"
    assert loop.core.estimator.rejections.non_finite == 3
    assert all(np.all(np.isfinite(s.estimate.eta)) for s in loop.steps[n:])
    loop.run(1.5)
    assert_neutral_then_released(loop)


def test_repeated_solver_failure_stops_after_max_solver_failures() -> None:
    """OSQP limited to one iteration: every step is the fallback; after three, neutral."""
    loop = paper_loop(
        vehicle={"controller": {"mpc": {"solver": "osqp", "osqp_max_iter": 1}}},
        safety={"max_solver_failures": 3},
    )
    loop.tracking(seconds=0.0)
    loop.until(lambda: loop.core.mode is Mode.STOPPING, 1.0, "stopping")
    assert len(loop.steps) == 3 and not any(s.step.ok for s in loop.steps)
    assert all(s.step.status.startswith("fallback") for s in loop.steps)
    status = loop.steps[-1].step.status
    assert loop.stop_text() == f"mode stopping: solver failed 3 times in a row ({status})"
    assert loop.core.telemetry_values(loop.now_s)["fallbacks"] == 3.0
    loop.run(1.5)
    assert_neutral_then_released(loop)


class FailingSteps:
    """The configured controller, with the steps numbered in `failing` (from 1) turned into
    fallbacks."""

    def __init__(self, inner: Controller, failing: set[int]) -> None:
        self.inner = inner
        self.name = inner.name
        self.failing = failing
        self.count = 0

    def step(self, state: VehicleState, reference: ReferencePoint) -> ControlStep:
        self.count += 1
        step = self.inner.step(state, reference)
        if self.count in self.failing:
            return replace(step, status="fallback:scripted", ok=False)
        return step

    def reset(self) -> None:
        self.inner.reset()


def test_solver_failures_count_only_in_a_row() -> None:
    loop = paper_loop()  # max_solver_failures: 3
    loop.core.controller = FailingSteps(loop.core.controller, {1, 2, 4, 5, 7, 8, 9})
    loop.tracking(seconds=0.0)
    loop.until(lambda: len(loop.steps) == 8, 1.0, "eight steps")
    assert loop.core.mode is Mode.TRACKING
    assert loop.core.telemetry_values(loop.now_s)["fails"] == 2.0
    loop.until(lambda: loop.core.mode is Mode.STOPPING, 0.2, "stopping")
    assert len(loop.steps) == 9
    assert loop.stop_text() == "mode stopping: solver failed 3 times in a row (fallback:scripted)"
    assert loop.core.telemetry_values(loop.now_s)["fallbacks"] == 7.0


def test_heartbeat_loss_stops_and_refuses_a_start() -> None:
    loop = paper_loop()
    loop.tracking()
    loop.heartbeats = False  # the state streams go on
    loop.until(lambda: loop.core.mode is Mode.STOPPING, 5.0, "stopping")
    timeout_s = loop.core.config.safety.heartbeat_timeout_s
    assert timeout_s < loop.now_s - loop.last_heartbeat_s <= timeout_s + TICK_S + EPS_S
    assert loop.stop_text() == "mode stopping: autopilot heartbeat lost"
    loop.run(1.5)
    assert_neutral_then_released(loop)
    assert loop.command(CMD_START) == (
        mav.MAV_RESULT_TEMPORARILY_REJECTED,
        ["command 300 refused: autopilot heartbeat lost"],
    )


def test_disarm_stops() -> None:
    """Passthrough is not gated by arming: a disarmed vehicle's thrusters would keep going."""
    loop = paper_loop()
    loop.tracking()
    loop.ardusub.armed = False
    disarmed_s = loop.now_s
    loop.until(lambda: loop.core.mode is Mode.STOPPING, 1.1, "stopping")
    assert loop.now_s - disarmed_s <= 1.0 + EPS_S  # the next 1 Hz heartbeat says so
    assert loop.stop_text() == "mode stopping: autopilot disarmed"
    loop.run(1.5)
    assert_neutral_then_released(loop)


# ---------------------------------------------------------------- the link comes back


def outage(loop: Loop, seconds: float, *, heartbeats: bool = True) -> tuple[float, float]:
    """No state (and, unless `heartbeats`, no heartbeat either) for `seconds`; then both
    again. The trajectory time of the last step before the loss, and when it came back."""
    loop.positions = loop.attitudes = False
    loop.heartbeats = heartbeats
    lost_at = loop.steps[-1].traj_time_s
    loop.run(seconds)
    loop.positions = loop.attitudes = loop.heartbeats = True
    return lost_at, loop.now_s


def returned(loop: Loop, back_s: float) -> list[StepRecord]:
    """The steps since the link came back."""
    return [s for s in loop.steps if s.rx_ns > back_s * 1e9]


def test_after_a_lost_link_the_default_stays_idle() -> None:
    loop = paper_loop()
    loop.tracking(seconds=2.0)
    _, back_s = outage(loop, 1.5)
    loop.run(3.0)
    assert loop.core.mode is Mode.IDLE
    assert returned(loop, back_s) == []
    assert all(p == RELEASED for t, p in loop.overrides() if t > back_s)


@pytest.mark.parametrize("heartbeats", [True, False], ids=["state lost", "all lost"])
def test_resume_on_link_return_goes_on_from_where_it_stopped(heartbeats: bool) -> None:
    """1 s without state, or 4 s without anything (longer than heartbeat_timeout_s: the
    autopilot's set-up is read again first): tracking goes on along the circle from the
    trajectory time where it stopped, after fresh state for the stale limit and a heartbeat
    since (at 1 Hz) that says the autopilot is still armed."""
    loop = paper_loop(safety={"on_link_return": "resume"})
    loop.tracking(seconds=2.0)
    lost_at, back_s = outage(loop, 1.5 if heartbeats else 4.0, heartbeats=heartbeats)
    assert loop.stop_text().endswith("; resume if the link comes back within 10 s")
    loop.until(lambda: loop.core.mode is Mode.TRACKING, 5.0, "tracking again")
    limit_s = position_stale_s(loop.core.config)
    waited_s = loop.now_s - back_s
    heartbeat_s = loop.last_heartbeat_s - back_s
    assert heartbeat_s >= 0.0
    assert max(limit_s, heartbeat_s) <= waited_s <= max(limit_s, heartbeat_s) + 0.1 + TICK_S
    if heartbeats:
        assert waited_s <= 1.0 + 0.1 + TICK_S
    else:
        assert not any(t > back_s - 4.0 and "heartbeat lost" in x for t, x in loop.modes())
        assert "vehicle_heartbeat_back" in [line.event for _, line in loop.logs]
    assert loop.modes()[-1][1] == (
        f"mode tracking: link back after {loop.now_s - loop.mode_since(Mode.STOPPING):.1f} s; "
        f"resuming circle at t = {lost_at:.1f} s"
    )
    loop.run(1.0)
    again = returned(loop, back_s)
    assert len(again) == 10 and all(s.mode == "tracking" for s in again)
    assert [s.traj_time_s for s in again] == pytest.approx(
        [lost_at + 0.1 * k for k in range(10)], abs=1e-9
    )
    circle = loop.core.trajectory
    assert circle is not None
    for s in again:
        np.testing.assert_allclose(s.reference.eta, circle.sample(s.traj_time_s).eta, atol=1e-12)


def test_hold_on_link_return_holds_where_it_stopped_and_continues_on_command() -> None:
    loop = paper_loop(safety={"on_link_return": "hold"})
    loop.tracking(seconds=2.0)
    stopped_ref = loop.steps[-1].reference
    lost_at, back_s = outage(loop, 1.0)
    loop.until(lambda: loop.core.mode is Mode.HOLDING, 5.0, "holding")
    assert loop.modes()[-1][1].endswith("; holding where it stopped")
    loop.run(1.0)
    held = returned(loop, back_s)
    assert len(held) == 10 and all(s.mode == "holding" for s in held)
    for s in held:
        np.testing.assert_array_equal(s.reference.eta, stopped_ref.eta)
        np.testing.assert_array_equal(s.reference.eta_dot, np.zeros(3))
    assert loop.command(CMD_HOLD, 1.0) == (
        mav.MAV_RESULT_ACCEPTED,
        [f"mode tracking: continue circle at t = {lost_at:.1f} s"],
    )
    n = len(loop.steps)
    loop.run(0.5)
    assert loop.steps[n].traj_time_s == pytest.approx(lost_at, abs=1e-9)


def test_a_lost_hold_is_held_again_whatever_the_setting() -> None:
    loop = paper_loop(safety={"on_link_return": "resume"})
    loop.tracking(seconds=2.0)
    assert loop.command(CMD_HOLD)[0] == mav.MAV_RESULT_ACCEPTED
    loop.run(0.5)
    held_ref = loop.steps[-1].reference
    _, back_s = outage(loop, 1.5)
    loop.until(lambda: loop.core.mode is Mode.HOLDING, 5.0, "holding")
    loop.run(0.5)
    for s in returned(loop, back_s):
        np.testing.assert_array_equal(s.reference.eta, held_ref.eta)


@pytest.mark.parametrize("case", ["window", "stop command", "disarmed", "upload"])
def test_link_return_is_given_up(case: str) -> None:
    """Back after link_return_window_s, a stop command or an upload in the outage, or the
    autopilot disarmed by then: idle, saying why, and no thrust."""
    loop = paper_loop(safety={"on_link_return": "resume", "link_return_window_s": 2.0})
    loop.tracking(seconds=2.0)
    loop.positions = loop.attitudes = False
    loop.run(1.5)
    if case == "stop command":
        assert loop.command(CMD_STOP) == (mav.MAV_RESULT_ACCEPTED, ["staying idle: stop command"])
    elif case == "disarmed":
        loop.ardusub.armed = False
    elif case == "upload":
        outcome = upload(loop, _points(0.2), "north").outcome
        assert outcome is not None and outcome.accepted
    loop.run(2.0 if case == "window" else 0.0)
    loop.positions = loop.attitudes = True
    back_s = loop.now_s
    loop.run(3.0)
    why = {
        "window": "the link did not come back within 2 s",
        "stop command": "stop command",
        "disarmed": "the autopilot disarmed while the link was lost",
        "upload": "trajectory north uploaded",
    }[case]
    assert f"staying idle: {why}" in status_texts([m for _, m in loop.to_ground])
    assert loop.core.mode is Mode.IDLE
    assert returned(loop, back_s) == []


def test_start_is_refused_while_the_state_is_stale() -> None:
    loop = paper_loop()
    loop.ready()
    loop.positions = False
    loop.run(1.5)
    result, texts = loop.command(CMD_START)
    assert result == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert texts == ["command 300 refused: no fresh position (last 1.5 s ago)"]
    loop.positions = True
    loop.run(0.2)
    assert loop.command(CMD_START) == (mav.MAV_RESULT_ACCEPTED, [ARMING])


# ---------------------------------------------------------------- uploads


def _points(speed_m_s: float, duration_s: float = 20.0) -> tuple[TimedPoint, ...]:
    """A straight line north from the vehicle's position at `speed_m_s`, 0.5 s apart."""
    t = np.arange(0.0, duration_s + 1e-9, 0.5)
    eta = np.column_stack([0.2 + speed_m_s * t, np.full_like(t, -0.5), np.full_like(t, 0.17)])
    return points_from_arrays(t, eta)


def upload(
    loop: Loop, points: Sequence[TimedPoint], name: str, items: int | None = None
) -> MissionSender:
    """Upload `points` from the ground tool, at once (no time passes); with `items`, the tool
    goes silent after sending that many items."""
    sender = MissionSender(
        points,
        name,
        own_system=GROUND[0],
        own_component=GROUND[1],
        target_system=DAEMON[0],
        target_component=DAEMON[1],
        clock=lambda: loop.now_s,
    )
    outbox = sender.start()
    sent_items = 0
    while outbox:
        msg = outbox.pop(0)
        if msg.get_type() == "MISSION_ITEM_INT":
            if items is not None and sent_items >= items:
                break
            sent_items += 1
        for reply in loop.from_ground(msg):
            outbox += sender.handle(reply)
    return sender


def test_a_good_upload_is_swapped_in_whole_and_used_at_the_next_start() -> None:
    loop = paper_loop()
    loop.tracking()
    circle = loop.core.trajectory
    sender = upload(loop, _points(0.05), "line_up")
    assert sender.outcome == SendOutcome(True, mav.MAV_MISSION_ACCEPTED, "accepted")
    new = loop.core.trajectory
    assert new is not None and new is not circle
    assert (new.name, new.duration_s) == ("line_up", 20.0)
    texts = status_texts([m for _, m in loop.to_ground])
    assert "trajectory line_up loaded (20 s); used at the next start" in texts
    # The running trajectory goes on undisturbed.
    n = len(loop.steps)
    loop.run(1.0)
    assert circle is not None and all(s.mode == "tracking" for s in loop.steps[n:])
    for s in loop.steps[n:]:
        np.testing.assert_allclose(s.reference.eta, circle.sample(s.traj_time_s).eta, atol=1e-12)
    assert loop.command(CMD_STOP)[0] == mav.MAV_RESULT_ACCEPTED
    loop.until(lambda: loop.core.mode is Mode.IDLE, 1.5, "idle")
    # Still armed: the start follows the new trajectory at once.
    assert loop.command(CMD_START) == (
        mav.MAV_RESULT_ACCEPTED,
        ["mode tracking: start; following line_up (20 s)"],
    )
    n = len(loop.steps)
    loop.run(1.0)
    for s in loop.steps[n:]:
        np.testing.assert_allclose(s.reference.eta, new.sample(s.traj_time_s).eta, atol=1e-12)


def test_an_infeasible_upload_is_refused_with_the_reason_and_changes_nothing() -> None:
    loop = paper_loop()
    loop.tracking()
    circle = loop.core.trajectory
    sender = upload(loop, _points(3.0), "too_fast")
    outcome = sender.outcome
    assert outcome is not None and not outcome.accepted and outcome.result == INVALID
    assert outcome.detail.startswith("too_fast rejected: t=") and "speed" in outcome.detail
    assert loop.core.trajectory is circle
    assert loop.core.mode is Mode.TRACKING
    n = len(loop.steps)
    loop.run(1.0)
    assert circle is not None and len(loop.steps) - n == 10
    for s in loop.steps[n:]:
        np.testing.assert_allclose(s.reference.eta, circle.sample(s.traj_time_s).eta, atol=1e-12)


def test_an_interrupted_upload_times_out_and_changes_nothing() -> None:
    loop = paper_loop()
    loop.tracking()
    circle = loop.core.trajectory
    assert circle is not None
    sender = upload(loop, _points(0.05), "cut_short", items=10)
    assert sender.outcome is None and loop.core.mission.progress == (10, 41)
    assert loop.core.trajectory is circle
    # The receiver asks again a few times, then gives up; tracking goes on meanwhile.
    n = len(loop.steps)
    loop.run(3.0)
    result = loop.core.mission.last_result
    assert result is not None and not result.accepted and result.result == CANCELLED
    assert result.detail == "timed out waiting for item 10 of 41"
    assert loop.core.trajectory is circle and loop.core.mode is Mode.TRACKING
    assert len(loop.steps) - n == 30
    for s in loop.steps[n:]:
        np.testing.assert_allclose(s.reference.eta, circle.sample(s.traj_time_s).eta, atol=1e-12)


def test_telemetry_carries_the_last_steps_reference_and_estimate() -> None:
    loop = paper_loop()
    loop.ready()
    assert loop.core.telemetry_values(loop.now_s)["ref_x"] == 0.0  # no step yet
    loop.tracking()
    loop.run(1.0)
    last = loop.steps[-1]
    values = loop.core.telemetry_values(loop.now_s)
    assert [values[k] for k in ("ref_x", "ref_y", "ref_yaw")] == list(last.reference.eta)
    assert [values[k] for k in ("est_x", "est_y", "est_yaw")] == list(last.estimate.eta)
    assert values["err_x"] == pytest.approx(float(last.step.error[0]), abs=0.0)
    # The paper's circle starts at the origin heading north and turns: the reference moves.
    assert values["ref_x"] > 0.0 and values["ref_yaw"] != 0.0


def test_an_irregular_position_stream_is_followed_and_a_lossy_regular_one_waited_for() -> None:
    """PositionCadence: a DVL-like stream (an interval of 83-250 ms, seeded) is never waited
    for, in any window of its intervals (by the median alone it would be in 26 % of them);
    a 10 Hz stream with 10 % of its samples lost is waited for in at least 95 % of them."""
    from rov_companion.daemon.cadence import PositionCadence

    rng = np.random.default_rng(3)
    dvl, t_ms, slow = PositionCadence(100), 0, []
    for k in range(600):
        t_ms += int(rng.uniform(83, 250))
        dvl.position(t_ms, None)
        if k >= 8:
            slow.append(dvl.slow)
    assert all(slow)
    rng = np.random.default_rng(4)
    ekf, slow = PositionCadence(100), []
    for k in range(2000):
        if rng.random() >= 0.1:
            ekf.position(100 * k, None)
        if k >= 10:
            slow.append(ekf.slow)
    assert np.mean(slow) <= 0.05
