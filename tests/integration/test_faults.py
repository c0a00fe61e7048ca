"""Faults: what the daemon survives, with its figures.

Two kinds of test. In process, without sockets: the daemon's core and the SITL's simulator
exchange packed MAVLink frames on simulated time, so a fault can be put on exactly the
messages wanted and the runs are deterministic: bad values in every state field, duplicate
and out-of-order state, 10 % loss and 50 +- 20 ms delay each way, a bad parameter value, and
fuzzed datagrams into the core. With real processes on 127.0.0.1: the SITL in real time
(0.01 s steps, so that latency reaches the plant), the fault-injecting relay between it and
the daemon (loss, delay, duplicated and reordered datagrams, a 1 s outage), and 10 000
fuzzed datagrams at each of the daemon's ports.

Every case prints one line, ``FAULT <case> <json figures>``, for the README's table of
fault cases (`tests.fault_table`).

The reference is the paper's circle (R = 5 m), flown from its start pose; tracking errors are
those of the SITL's truth against the reference over trajectory time [10 s, 60 s].
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import json
import math
import random
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.control.thrusters import PWM_NEUTRAL_US
from rov_companion.daemon.config_files import load_service_config
from rov_companion.daemon.core import ServiceCore, initial_trajectory
from rov_companion.daemon.outputs import RC_RELEASE_EXT, StepRecord
from rov_companion.ground.protocol import CMD_START, Mode
from rov_companion.lab.fuzz.datagrams import (
    DATAGRAM_KINDS,
    FROM_AUTOPILOT,
    FROM_GROUND,
    FuzzPeers,
    MavlinkFuzzer,
)
from rov_companion.lab.fuzz.delivery import fuzz_service_core, send_udp
from rov_companion.lab.sim_mavlink import (
    DaemonProcess,
    SitlProcess,
    daemon_process,
    read_csv_columns,
    run_cli,
    sitl_process,
)
from rov_companion.mavlink.link import MavlinkCodec, MavMessage
from rov_companion.mavlink.session_types import GCS_SYSID_PARAMS
from rov_companion.trajectory.shapes import Circle
from sitl.config import load_config
from sitl.link import decode_datagram
from sitl.vehicle import Simulator
from tests.fault_table import report
from tests.integration.test_relay import relay_process
from tests.integration.test_service_e2e import (
    PASSTHROUGH_PARAMS,
    service_config,
    tracking_metrics,
)

pytestmark = pytest.mark.integration

PERIOD_S = 0.1
STALE_PERIODS = 5  # the daemon's default safety.stale_periods
NEUTRAL_DEADLINE_S = (STALE_PERIODS + 3) * PERIOD_S
# The shipped file's estimator.max_age_ms (1000 ms, a DVL's gaps): how old a sample may be, and
# the stale limit of a stream that stops being usable (the larger of it and STALE_PERIODS).
MAX_AGE_MS = yaml.safe_load(
    (Path(__file__).resolve().parents[2] / "configs" / "service.yaml").read_text()
)["estimator"]["max_age_ms"]
FIELD_DEADLINE_S = max(STALE_PERIODS * PERIOD_S, MAX_AGE_MS * 1e-3) + 3 * PERIOD_S
CIRCLE_60 = Circle(radius_m=5.0, duration=60.0)
WINDOW_S = (10.0, 60.0)
LOSS_EACH_WAY = 0.1  # the in-process loss flights' packet loss, each way
# 2 cm and 0.5 deg standard deviations on what the SITL reports (as test_service_e2e's noise).
SENSOR_NOISE = ("--noise-pos-m", "0.02", "--noise-yaw-rad", "0.0087")
NEUTRAL_OR_RELEASED = frozenset({PWM_NEUTRAL_US, RC_RELEASE_EXT})
# For the flights and the fuzzing, which test other things than the stale-state limit: the
# shared test machine stalls every process for half a second at times, which the default
# 5 periods would rightly take for a lost link. ArduSub sends heartbeats at 1 Hz: at 10 %
# loss each way two in a row are lost about once a minute, which the default 3 s would take
# for a lost autopilot.
TOLERANT_SAFETY = {"stale_periods": 30, "heartbeat_timeout_s": 5.0}


# ---------------------------------------------------------------- in process

SITL_IN_PROCESS: dict[str, Any] = {
    "autopilot": {
        "ekf_position_delay_s": 0.5,
        "params": {
            "SERVO1_FUNCTION": 61,
            "SERVO2_FUNCTION": 62,
            "SERVO3_FUNCTION": 63,
            "SERVO4_FUNCTION": 64,
            "RC_OVERRIDE_TIME": 1,
        },
    },
    "world": {"initial_pos_ned_m": [0.0, 0.0], "initial_yaw_rad": 0.0},
    "network": {"out": []},
}
SIM_STEP_S = 0.01
TICK_EVERY = 2  # the daemon's shell ticks every 20 ms

# Decoded message from the autopilot and the simulated time -> the messages delivered instead.
Tamper = Callable[[MavMessage, float], list[MavMessage]]


class ClosedLoop:
    """The daemon's core and the SITL's simulator on simulated time, through MAVLink frames."""

    def __init__(
        self,
        tmp_path: Path,
        *,
        noise: bool = False,
        sitl: dict[str, Any] | None = None,
        **sections: Any,
    ) -> None:
        """`sitl` is laid over the SITL's settings (e.g. another world), `sections` over the
        daemon's service file."""
        tmp_path.mkdir(parents=True, exist_ok=True)
        sensors = {"sensors": {"pos_m": 0.02, "yaw_rad": 0.0087}} if noise else {}
        self.sim = Simulator(load_config(None, [SITL_IN_PROCESS, sensors, sitl or {}]))
        base: dict[str, Any] = {
            "tracking": {
                "autostart": True,
                "trajectory": {"shape": "circle", "radius_m": 5.0, "duration": 600.0},
            },
            "log": {"csv_path": None},
        }
        config = load_service_config(service_config(tmp_path, 9, **{**base, **sections}))
        self.core = ServiceCore(config, initial_trajectory(config))
        self.channels = self.core.channels
        self._packer = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self._ground = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        self._codec = MavlinkCodec(config.identity.system_id, config.identity.component_id)
        self.tamper: Tamper | None = None
        # Messages from the daemon to the autopilot: whether one gets through, and its delay.
        self.pass_up: Callable[[MavMessage], bool] = lambda msg: True
        self.up_delay_s: Callable[[MavMessage], float] = lambda msg: 0.0
        self._later: list[tuple[float, int, MavMessage]] = []
        self._later_up: list[tuple[float, int, bytes]] = []
        self._seq = 0
        self.now_s = 0.0
        self.steps: list[tuple[float, StepRecord]] = []
        self.overrides: list[tuple[float, tuple[int, ...]]] = []
        self.modes: list[tuple[float, Mode, str]] = []
        self._k = 0
        self._to_core(self.sim.start())

    def later(self, msg: MavMessage, delay_s: float) -> None:
        """Deliver `msg` (already decoded, past the tamper) to the core `delay_s` from now."""
        self._seq += 1
        heapq.heappush(self._later, (self.now_s + delay_s, self._seq, msg))

    def inject(self, msg: MavMessage) -> None:
        """A message posing as the autopilot (1/1), past the tamper."""
        for d in self._codec.decode(bytes(msg.pack(self._packer)), datagram=True):
            self._deliver(d)

    def _deliver(self, msg: MavMessage) -> None:
        self._dispatch(self.core.on_autopilot(msg, int(self.now_s * 1e9), self.now_s))

    def _to_core(self, msgs: list[MavMessage]) -> None:
        for m in msgs:
            frame = bytes(m.pack(self._packer))
            self._packer.seq = (self._packer.seq + 1) % 256
            for decoded in self._codec.decode(frame, datagram=True):
                delivered = self.tamper(decoded, self.now_s) if self.tamper else [decoded]
                for d in delivered:
                    self._deliver(d)

    def _dispatch(self, out: Any) -> None:
        if out.step is not None:
            self.steps.append((self.now_s, out.step))
        if not self.modes or self.modes[-1][1] is not self.core.mode:
            self.modes.append((self.now_s, self.core.mode, self.core.stop_reason))
        for s in out.sends:
            if s.to not in ("autopilot", "both"):
                continue
            if s.msg.get_type() == "RC_CHANNELS_OVERRIDE":
                pwm = tuple(int(getattr(s.msg, f"chan{ch}_raw")) for ch in self.channels)
                self.overrides.append((self.now_s, pwm))
            frame = self._codec.encode(s.msg)
            if not self.pass_up(s.msg):
                continue
            delay_s = self.up_delay_s(s.msg)
            if delay_s > 0.0:
                self._seq += 1
                heapq.heappush(self._later_up, (self.now_s + delay_s, self._seq, frame))
            else:
                self._to_sim(frame)

    def _to_sim(self, frame: bytes) -> None:
        for m, mavlink2 in decode_datagram(frame):
            self._to_core(self.sim.receive(m, mavlink2))

    def command(self, command: int, param1: float = 0.0) -> None:
        """A COMMAND_LONG from a ground tool (255/190) to the daemon."""
        msg = mav.MAVLink_command_long_message(255, 191, command, 0, param1, 0, 0, 0, 0, 0, 0)
        for d in self._codec.decode(bytes(msg.pack(self._ground)), datagram=True):
            self._dispatch(self.core.on_ground(d, self.now_s))

    def run(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        """Advance up to `seconds`; True as soon as `until()` holds (False if it never did)."""
        for _ in range(round(seconds / SIM_STEP_S)):
            self._k += 1
            self.now_s = self._k * SIM_STEP_S
            self._to_core(self.sim.step(SIM_STEP_S))
            while self._later and self._later[0][0] <= self.now_s + 1e-9:
                self._deliver(heapq.heappop(self._later)[2])
            while self._later_up and self._later_up[0][0] <= self.now_s + 1e-9:
                self._to_sim(heapq.heappop(self._later_up)[2])
            if self._k % TICK_EVERY == 0:
                self._dispatch(self.core.tick(self.now_s))
            if until is not None and until():
                return True
        return until is None

    def mode_is(self, mode: Mode) -> Callable[[], bool]:
        return lambda: self.core.mode is mode

    def thruster_outputs_us(self) -> tuple[int, ...]:
        """What the simulated autopilot puts on servo outputs 1..4 now."""
        return self.sim.autopilot.servo_outputs_us(self.sim.time_us)[:4]


STATE_FIELDS = {
    "LOCAL_POSITION_NED": ("x", "y", "z", "vx", "vy", "vz"),
    "ATTITUDE": ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
}
# Finite but impossible: beyond the estimator's range limits (1000 m, 5 m/s, 1.2 rad roll
# and pitch, pi yaw, 6 rad/s).
ABSURD = {
    "x": 1e6, "y": -1e6, "z": 1e6, "vx": 100.0, "vy": -100.0, "vz": 100.0,
    "roll": 3.0, "pitch": -3.0, "yaw": 10.0, "rollspeed": 100.0, "pitchspeed": -100.0,
    "yawspeed": 100.0,
}  # fmt: skip


@dataclass
class FieldFault:
    msg_type: str
    field: str
    label: str
    value: float
    tampered: int = 0

    def __call__(self, msg: MavMessage, now_s: float) -> list[MavMessage]:
        if msg.get_type() == self.msg_type:
            setattr(msg, self.field, self.value)
            self.tampered += 1
        return [msg]


def _persisting_fault(loop: ClosedLoop, fault: FieldFault) -> dict[str, Any]:
    """From steady tracking, every sample of one stream carries the bad value for 1.5 s."""
    if loop.core.mode is not Mode.TRACKING:
        loop.command(CMD_START)
        assert loop.run(5.0, until=loop.mode_is(Mode.TRACKING)), loop.modes[-3:]
    loop.run(2.0)
    before = loop.core.estimator.rejections
    n_steps = len(loop.steps)
    t_bad = loop.now_s
    loop.tamper = fault
    stopped = loop.run(3.0, until=loop.mode_is(Mode.STOPPING))
    t_stop = loop.now_s
    loop.run(1.5 - (t_stop - t_bad))
    after = loop.core.estimator.rejections
    loop.tamper = None
    reason = "non_finite" if not math.isfinite(fault.value) else "out_of_range"
    idle = loop.run(5.0, until=loop.mode_is(Mode.IDLE))
    # Good samples again for a second before the next start.
    loop.run(1.0)
    steps_after = [(t, s) for t, s in loop.steps[n_steps:] if t >= t_bad]
    return {
        "stopped": stopped,
        "idle": idle,
        "stop_reason": loop.core.stop_reason,
        "to_neutral_s": round(t_stop - t_bad, 3),
        "reason": reason,
        "rejected": getattr(after, reason) - getattr(before, reason),
        "other_rejections": after.total
        - before.total
        - (getattr(after, reason) - getattr(before, reason)),
        "tampered": fault.tampered,
        "steps_after_fault": len(steps_after),
        "last_step_s": round(max((t for t, _ in steps_after), default=t_bad) - t_bad, 3),
        "max_pos_age_ms": max((s.estimate.pos_age_ms for _, s in steps_after), default=0),
        "max_att_age_ms": max((s.estimate.att_age_ms for _, s in steps_after), default=0),
        "overrides_after_stop": sorted(
            {v for t, pwm in loop.overrides if t >= t_stop for v in pwm}
        ),
        "outputs_at_idle": loop.thruster_outputs_us(),
    }


def test_bad_values_in_every_state_field_are_rejected_counted_and_neutral(
    tmp_path: Path,
) -> None:
    """NaN, +-infinity and an absurd value in each of the 12 state fields, persisting: every
    sample rejected and counted under its reason, no control step on it, neutral within
    the stale limit plus 3 periods, then released; tracking restarts on command."""
    loop = ClosedLoop(tmp_path)
    assert loop.run(10.0, until=loop.mode_is(Mode.TRACKING))
    rows = []
    for msg_type, fields in STATE_FIELDS.items():
        for name in fields:
            for label, value in (
                ("nan", math.nan), ("+inf", math.inf), ("-inf", -math.inf),
                ("absurd", ABSURD[name]),
            ):  # fmt: skip
                r = _persisting_fault(loop, FieldFault(msg_type, name, label, value))
                rows.append((f"{msg_type}.{name}={label}", r))
    for case, r in rows:
        report(f"state_field/{case}", **r)
    worst = max(r["to_neutral_s"] for _, r in rows)
    print(
        f"\n{len(rows)} cases; slowest to neutral {worst:.2f} s (limit {FIELD_DEADLINE_S:.1f} s)"
    )
    for case, r in rows:
        assert r["stopped"] and r["idle"], case
        assert r["to_neutral_s"] <= FIELD_DEADLINE_S, case
        assert r["rejected"] == r["tampered"] > 0, case
        assert r["other_rejections"] == 0, case
        # Steps go on from the last good sample of the faulty stream only while it is
        # younger than the estimator's max age: never from a rejected one.
        assert r["max_pos_age_ms"] <= MAX_AGE_MS, case
        assert r["max_att_age_ms"] <= MAX_AGE_MS, case
        assert set(r["overrides_after_stop"]) <= NEUTRAL_OR_RELEASED, case
        assert all(v in (0, PWM_NEUTRAL_US) for v in r["outputs_at_idle"]), case


def _dup_and_replay(rng: random.Random, counts: dict[str, int]) -> Tamper:
    history: dict[str, list[MavMessage]] = {}

    def tamper(msg: MavMessage, now_s: float) -> list[MavMessage]:
        kind = msg.get_type()
        if kind not in STATE_FIELDS:
            return [msg]
        past = history.setdefault(kind, [])
        out = [msg]
        if rng.random() < 0.3:
            out.append(msg)
            counts["duplicate"] += 1
        if len(past) >= 4 and rng.random() < 0.2:
            # 2 to 4 periods old: what a reordering network delivers late.
            out.append(past[-rng.randint(2, 4)])
            counts["out_of_order"] += 1
        past.append(msg)
        del past[:-5]
        return out

    return tamper


def test_duplicate_and_out_of_order_state_never_make_a_step(tmp_path: Path) -> None:
    """30 % of state samples duplicated, 20 % followed by a replay 2-4 periods old: each is
    rejected and counted, and the control steps are exactly those of the clean run."""
    clean = ClosedLoop(tmp_path / "clean")
    faulty = ClosedLoop(tmp_path / "faulty")
    counts = {"duplicate": 0, "out_of_order": 0}
    faulty.tamper = _dup_and_replay(random.Random(3), counts)
    for loop in (clean, faulty):
        assert loop.run(10.0, until=loop.mode_is(Mode.TRACKING))
        loop.run(20.0)
    rej = faulty.core.estimator.rejections
    # A replay is older than the clock of its type: the session holds it back (it could be a
    # restart) and never hands it on, or the estimator rejects it.
    out_of_order = rej.out_of_order + faulty.core.session.clock.held
    times = [s.time_boot_ms for _, s in faulty.steps]
    report(
        "duplicate_out_of_order/in_process",
        injected=counts,
        rejected={"duplicate": rej.duplicate, "out_of_order": out_of_order},
        steps=len(times),
        clean_steps=len(clean.steps),
    )
    assert rej.duplicate == counts["duplicate"] > 100
    assert out_of_order == counts["out_of_order"] > 50
    assert all(b - a >= 100 for a, b in itertools.pairwise(times))
    assert times == [s.time_boot_ms for _, s in clean.steps]
    assert [pwm for _, pwm in faulty.overrides] == [pwm for _, pwm in clean.overrides]
    assert faulty.core.mode is Mode.TRACKING


@dataclass(frozen=True)
class LinkModel:
    """In-process link faults: loss each way, delay with uniform jitter each way (order kept),
    and the attitude stream's lag behind the position stream (10 ms on this project's SITL,
    whose streams run at their own phases; ArduSub's do too), or the position stream's
    behind the attitude stream (the phases the other way round, as a lost or retried rate
    request can leave them)."""

    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    attitude_lag_s: float = 0.0
    position_lag_s: float = 0.0
    seed: int = 1


def _fly_in_process(tmp_path: Path, link: LinkModel, *, noise: bool) -> dict[str, Any]:
    """The 60 s circle over `link`; truth error against the reference every 0.1 s over the
    window, on the vehicle's clock."""
    loop = ClosedLoop(
        tmp_path,
        noise=noise,
        tracking={
            "autostart": True,
            "on_end": "neutral",
            "trajectory": {"shape": "circle", "radius_m": 5.0, "duration": 60.0},
        },
        safety={"heartbeat_timeout_s": 5.0},
    )
    down, up = random.Random(link.seed), random.Random(link.seed + 1)
    last_due = {"down": 0.0, "up": 0.0}
    lags_s = {"ATTITUDE": link.attitude_lag_s, "LOCAL_POSITION_NED": link.position_lag_s}

    def delay(direction: str, rng: random.Random) -> float:
        d = link.delay_s + (rng.uniform(-link.jitter_s, link.jitter_s) if link.jitter_s else 0.0)
        due = max(loop.now_s + max(0.0, d), last_due[direction])
        last_due[direction] = due
        return due - loop.now_s

    def tamper(msg: MavMessage, now_s: float) -> list[MavMessage]:
        if down.random() < link.loss:
            return []
        extra = lags_s.get(msg.get_type(), 0.0)
        if extra:
            msg.time_boot_ms += round(extra * 1000)
        d = delay("down", down) + extra
        if d <= 0.0:
            return [msg]
        loop.later(msg, d)
        return []

    loop.tamper = tamper
    loop.pass_up = lambda msg: up.random() >= link.loss
    loop.up_delay_s = lambda msg: delay("up", up)
    assert loop.run(15.0, until=loop.mode_is(Mode.TRACKING))
    errors = []
    while loop.core.mode is Mode.TRACKING:
        loop.run(0.1)
        if not loop.steps:
            continue
        last = loop.steps[-1][1]
        boot_ms = loop.sim.autopilot.time_boot_ms(loop.sim.time_us)
        traj_s = last.traj_time_s + (boot_ms - last.time_boot_ms) * 1e-3
        if WINDOW_S[0] <= traj_s <= WINDOW_S[1]:
            ref = CIRCLE_60.sample(traj_s).eta
            eta = loop.sim.truth().eta
            errors.append(math.hypot(eta[0] - ref[0], eta[1] - ref[1]))
    times = np.array([s.time_boot_ms for _, s in loop.steps])
    gaps = np.diff(times)
    return {
        "pos_err_rms_mm": round(float(np.sqrt(np.mean(np.square(errors)))) * 1e3, 3),
        "pos_err_max_mm": round(max(errors) * 1e3, 2),
        "steps": len(times),
        "missed_ticks": int(np.sum(np.maximum(np.round(gaps / 100.0) - 1, 0))),
        "min_step_gap_ms": int(gaps.min()),
        "ended": loop.core.stop_reason,
    }


def test_loss_10_percent_each_way_in_process(tmp_path: Path) -> None:
    """10 % loss each way, seeded: position-error RMS within 2x of the lossless run with the
    sensor noise of a vehicle (2 cm, 0.5 deg); noise-free, where the lossless RMS is half a
    millimetre, the ratio is reported and held to 3x."""
    rows = {}
    for noise in (True, False):
        name = "noisy" if noise else "clean"
        for loss in (0.0, LOSS_EACH_WAY):
            link = LinkModel(loss=loss, attitude_lag_s=0.01)
            rows[(name, loss)] = _fly_in_process(tmp_path / f"{name}{loss}", link, noise=noise)
    for name, limit in (("noisy", 2.0), ("clean", 3.0)):
        a, b = rows[(name, 0.0)], rows[(name, LOSS_EACH_WAY)]
        ratio = b["pos_err_rms_mm"] / a["pos_err_rms_mm"]
        report(f"loss10_in_process/{name}", lossless=a, lossy=b, rms_ratio=round(ratio, 2))
        assert a["ended"] == b["ended"] == "circle ended"
        assert b["missed_ticks"] > 30
        assert ratio <= limit


def test_loss_10_percent_with_the_position_after_the_attitude_in_process(
    tmp_path: Path,
) -> None:
    """The position stream 10 ms behind the attitude stream, with sensor noise: lossless the
    RMS is that of the usual phase (6.2 mm; each step on the attitude with the previous
    period's position, 90 ms old, made 59.5 mm), and 10 % loss each way stays within 2x of
    it (it made 16.5 mm)."""
    rows = {
        loss: _fly_in_process(
            tmp_path / f"loss{loss}", LinkModel(loss=loss, position_lag_s=0.01), noise=True
        )
        for loss in (0.0, 0.1)
    }
    a, b = rows[0.0], rows[0.1]
    ratio = b["pos_err_rms_mm"] / a["pos_err_rms_mm"]
    print(f"\nposition 10 ms after the attitude: lossless {a}, lossy {b}, ratio {ratio:.2f}")
    assert a["ended"] == b["ended"] == "circle ended"
    assert b["missed_ticks"] > 30
    assert a["pos_err_rms_mm"] <= 8.0
    assert ratio <= 2.0


def test_one_control_step_per_tick_under_loss(tmp_path: Path) -> None:
    r = _fly_in_process(tmp_path, LinkModel(loss=0.1, attitude_lag_s=0.01), noise=False)
    print(f"\nsteps {r['steps']}, shortest gap {r['min_step_gap_ms']} ms")
    assert r["min_step_gap_ms"] >= 75


def test_delay_50_ms_each_way_in_process(tmp_path: Path) -> None:
    """50 ms +- 20 ms (uniform) each way, order kept: stable, with the error reported."""
    rows = {
        name: _fly_in_process(tmp_path / name, link, noise=True)
        for name, link in (
            ("lossless", LinkModel(attitude_lag_s=0.01)),
            ("delay50", LinkModel(delay_s=0.05, jitter_s=0.02, attitude_lag_s=0.01)),
        )
    }
    report("delay50/in_process", **rows)
    r = rows["delay50"]
    assert r["ended"] == "circle ended"
    assert r["pos_err_rms_mm"] < 200.0
    assert r["pos_err_max_mm"] < 500.0


def test_bad_parameter_value_does_not_block_later_starts(tmp_path: Path) -> None:
    loop = ClosedLoop(tmp_path)
    assert loop.run(10.0, until=loop.mode_is(Mode.TRACKING))
    loop.run(6.0)
    poisoned = []

    def tamper(msg: MavMessage, now_s: float) -> list[MavMessage]:
        if msg.get_type() == "PARAM_VALUE" and msg.param_id in GCS_SYSID_PARAMS and not poisoned:
            msg.param_value = 1.4e-45
            poisoned.append(now_s)
        return [msg]

    loop.tamper = tamper
    boot_ms = loop.sim.autopilot.time_boot_ms(loop.sim.time_us)
    # time_boot_ms 5 s back: a reboot, after which the session reads its parameters again.
    loop.inject(mav.MAVLink_attitude_message(boot_ms - 5000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    loop.run(5.0)
    print(f"\nafter one bad value: {loop.core.session.phase.value}, {loop.core.session.refusal}")
    loop.tamper = None
    loop.command(CMD_START)
    assert loop.run(10.0, until=loop.mode_is(Mode.TRACKING))


STATE_MSG_IDS = (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_ATTITUDE)


def _header(data: bytes) -> tuple[int, int, int] | None:
    """(system, component, message id) from a MAVLink 2 or 1 frame's header bytes."""
    if len(data) >= 10 and data[0] == 0xFD:
        return data[5], data[6], int.from_bytes(data[7:10], "little")
    if len(data) >= 6 and data[0] == 0xFE:
        return data[3], data[4], data[5]
    return None


def _nonfinite_state_samples(fuzzer: MavlinkFuzzer, count: int) -> int:
    """The sender's tally: datagrams it made non-finite that are a state message from the
    autopilot (every float field of LOCAL_POSITION_NED and ATTITUDE is a state field)."""
    n = 0
    for d in itertools.islice(fuzzer, count):
        h = _header(d.data)
        n += d.kind == "nonfinite" and h is not None and h[:2] == (1, 1) and h[2] in STATE_MSG_IDS
    return n


@pytest.mark.parametrize("stream", ["autopilot", "ground"])
def test_core_survives_fuzzed_datagrams(tmp_path: Path, stream: str) -> None:
    """20 000 fuzzed datagrams of every kind, with the real ids, straight into the core: no
    exception; a parse error for each truncated datagram at least (the sender's tally);
    every non-finite state sample from the autopilot rejected, and none from the ground."""
    config = service_config(tmp_path, 9)
    r = fuzz_service_core(config, MavlinkFuzzer(5, stream), 20_000, 60.0)
    # The same seed: the sender's own record of what it sent.
    nonfinite_state = _nonfinite_state_samples(MavlinkFuzzer(5, stream), r.datagrams)
    report(
        f"core_fuzz/{stream}",
        datagrams=r.datagrams,
        messages=r.messages,
        parse_errors=r.parse_errors,
        truncated_sent=r.by_kind["truncated"],
        rejected_samples=r.rejected_samples,
        nonfinite_state_sent=nonfinite_state,
        exceptions=r.exceptions,
        slowest_ms=r.slowest_s * 1e3,
    )
    assert r.datagrams == 20_000
    assert r.exceptions == 0, r.examples
    # A truncated datagram ends in a partial frame: one parse error each, at least.
    assert r.parse_errors >= r.by_kind["truncated"] > 1_000
    if stream == "autopilot":
        assert r.rejected_samples >= nonfinite_state > 100
    else:
        assert nonfinite_state == 0 and r.rejected_samples == 0


# ---------------------------------------------------------------- real processes


# Real time in 0.01 s steps (so that latency reaches the plant), starting on the circle.
REALTIME_ARGS = (
    "--set", "clock.realtime_step_s=0.01",
    "--set", "world.initial_pos_ned_m=[0.0, 0.0]", "--set", "world.initial_yaw_rad=0.0",
)  # fmt: skip


@contextlib.contextmanager
def realtime_sitl(tmp_path: Path, *extra: str) -> Iterator[SitlProcess]:
    """The SITL in real time, passthrough set, a short EKF delay."""
    with sitl_process(
        tmp_path,
        params=PASSTHROUGH_PARAMS,
        ekf_delay_s=0.5,
        lockstep=False,
        extra_args=(*REALTIME_ARGS, *extra),
        stderr_path=tmp_path / "sitl.stderr",
    ) as sim:
        yield sim


@dataclass(frozen=True)
class Flight:
    """One flight of the 60 s circle through the relay with `relay_args`."""

    name: str
    relay_args: tuple[str, ...] = ()
    noise: bool = False


FLIGHTS = (
    Flight("noisy", noise=True),
    Flight("noisy_loss10", ("--both", "drop=0.1"), noise=True),
    Flight("noisy_delay50", ("--both", "delay_s=0.05,jitter_s=0.02"), noise=True),
    Flight(
        "noisy_dup_reorder",
        ("--down", "duplicate=0.2,reorder=0.1,reorder_hold_s=0.15"),
        noise=True,
    ),
)


@dataclass
class FlightResult:
    flight: Flight
    metrics: dict[str, float]
    relay: dict[str, Any]
    events: list[dict[str, Any]]
    steps: dict[str, Any] = field(repr=False)

    @property
    def messages(self) -> list[str]:
        return [e.get("msg", "") for e in self.events]

    def rejections(self, reason: str) -> int:
        return sum(
            1 for e in self.events if e.get("event") == "sample_rejected" and e["reason"] == reason
        )


def _fly(tmp_path: Path, flight: Flight) -> FlightResult:
    noise = SENSOR_NOISE if flight.noise else ()
    with realtime_sitl(tmp_path, *noise) as sim:
        with relay_process(sim.port, *flight.relay_args, "--seed", "7") as relay:
            cfg = service_config(
                tmp_path,
                relay.listen[1],
                tracking={
                    "autostart": True,
                    "on_end": "neutral",
                    "trajectory": {"shape": "circle", "radius_m": 5.0, "duration": 60.0},
                },
                safety=TOLERANT_SAFETY,
            )
            with daemon_process(cfg) as daemon:
                daemon.wait_mode("tracking", timeout_s=60.0)
                daemon.wait_mode("idle", timeout_s=90.0)
                events = daemon.events()
        truth = sim.truth()
    steps = read_csv_columns(tmp_path / "steps.csv")
    metrics = tracking_metrics(truth, steps, CIRCLE_60, WINDOW_S)
    intervals = np.diff(steps["time_boot_ms"])
    metrics.update(
        steps=float(len(intervals) + 1),
        missed_ticks=float(np.sum(np.round(intervals / 100.0) - 1)),
        latency_p99_ms=float(np.percentile(steps["latency_s"], 99) * 1e3),
        fallbacks=float(np.sum(steps["ok"] == 0)),
    )
    return FlightResult(flight, metrics, relay.counts, events, steps)


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, FlightResult]:
    """All flights at once (each uses a few per cent of a core; they wait on real time)."""
    dirs = {f.name: tmp_path_factory.mktemp(f.name) for f in FLIGHTS}
    with ThreadPoolExecutor(len(FLIGHTS)) as pool:
        futures = {f.name: pool.submit(_fly, dirs[f.name], f) for f in FLIGHTS}
        return {name: fut.result() for name, fut in futures.items()}


def _ended_normally(r: FlightResult) -> bool:
    return any("circle ended" in m for m in r.messages) and not any(
        m.startswith("mode stopping") and "circle ended" not in m for m in r.messages
    )


def _figures(r: FlightResult) -> dict[str, Any]:
    m = r.metrics
    return {
        "pos_err_rms_mm": round(m["pos_err_rms_m"] * 1e3, 2),
        "pos_err_max_mm": round(m["pos_err_max_m"] * 1e3, 2),
        "yaw_err_rms_deg": round(m["yaw_err_rms_deg"], 3),
        "steps": m["steps"],
        "missed_ticks": m["missed_ticks"],
        "latency_p99_ms": round(m["latency_p99_ms"], 1),
        "fallbacks": m["fallbacks"],
        "relay_dropped": [r.relay["up"]["dropped"], r.relay["down"]["dropped"]],
    }


@pytest.mark.slow
def test_udp_loss_10_percent_each_way(flights: dict[str, FlightResult]) -> None:
    """10 % loss each way over real UDP: the circle ends normally, the loss was there."""
    a, b = flights["noisy"], flights["noisy_loss10"]
    ratio = b.metrics["pos_err_rms_m"] / a.metrics["pos_err_rms_m"]
    report("loss10_udp/noisy", lossless=_figures(a), lossy=_figures(b), rms_ratio=round(ratio, 2))
    assert _ended_normally(a) and _ended_normally(b)
    assert b.relay["up"]["dropped_random"] > 0.05 * b.relay["up"]["received"]
    assert b.relay["down"]["dropped_random"] > 0.05 * b.relay["down"]["received"]


@pytest.mark.slow
def test_udp_loss_10_percent_rms_within_2x(flights: dict[str, FlightResult]) -> None:
    """The rule of the fault table's row: with 10 % loss each way over real UDP, the
    position RMS within 2x of the lossless flight's (both with sensor noise), with the four
    fault flights flown at once. The autopilot sets each state stream's phase when its rate
    is requested, and a lost or retried request can leave the position 10 ms behind the
    attitude: the step then waits for the period's position
    (test_loss_10_percent_with_the_position_after_the_attitude_in_process). Before it did,
    each step in that phase was taken on the attitude with the previous period's position,
    90 ms old, and the ratio was 1.6-3.4x from run to run."""
    a, b = flights["noisy"], flights["noisy_loss10"]
    assert _ended_normally(a) and _ended_normally(b)
    assert b.metrics["pos_err_rms_m"] <= 2.0 * a.metrics["pos_err_rms_m"]


@pytest.mark.slow
def test_udp_delay_50_ms_each_way_stays_stable(flights: dict[str, FlightResult]) -> None:
    """Stable over real UDP: the circle ends normally with no solver fallback; the error is
    the figure (bounded in test_delay_50_ms_each_way_in_process)."""
    r = flights["noisy_delay50"]
    report(
        "delay50/udp",
        **_figures(r),
        lossless_rms_mm=round(flights["noisy"].metrics["pos_err_rms_m"] * 1e3, 2),
    )
    assert _ended_normally(r)
    assert r.metrics["fallbacks"] == 0
    assert r.metrics["pos_err_max_m"] < 2.0


@pytest.mark.slow
def test_udp_duplicated_and_reordered_state(flights: dict[str, FlightResult]) -> None:
    """20 % of the SITL's datagrams duplicated, 10 % held back 150 ms (past the next
    sample): rejected as duplicate / out of order, never a step on them."""
    r = flights["noisy_dup_reorder"]
    # A late sample is older than its type's clock: held back by the session (it could be a
    # restart), or rejected by the estimator.
    dup, late = r.rejections("duplicate"), r.rejections("out_of_order") + r.rejections("held")
    report(
        "dup_reorder_udp",
        **_figures(r),
        rejected_duplicate=dup,
        rejected_out_of_order=late,
        relay_duplicated=r.relay["down"]["duplicated"],
        relay_held=r.relay["down"]["reordered"],
    )
    assert _ended_normally(r)
    assert dup > 100 and late > 50
    # Never a step for a repeated or older time, never from a position older than the
    # estimator's max age (the exact check is test_duplicate_and_out_of_order_state_...).
    times = r.steps["time_boot_ms"]
    assert np.all(np.diff(times) > 0)
    assert np.all(r.steps["pos_age_ms"] <= MAX_AGE_MS)


def _thrust_held_after_last_command_s(truth: dict[str, Any]) -> float:
    """How long the SITL's thrusters kept the last pulse widths once the commands stopped
    coming (until RC_OVERRIDE_TIME ran out or neutral arrived): the first stretch of
    neutral-or-off outputs after thrust, minus the constant stretch before it."""
    out = np.stack([truth[f"servo{k}_us"] for k in range(1, 5)], axis=1)
    quiet = np.all((out == 0) | (out == PWM_NEUTRAL_US), axis=1)
    first_thrust = int(np.argmax(~quiet))
    first_quiet = first_thrust + int(np.argmax(quiet[first_thrust:]))
    j = first_quiet - 1
    while j > 0 and np.array_equal(out[j - 1], out[first_quiet - 1]):
        j -= 1
    t = truth["time_s"]
    return float(t[first_quiet] - t[j])


@pytest.mark.slow
@pytest.mark.parametrize("on_link_return", ["idle", "resume"])
def test_one_second_outage(tmp_path: Path, on_link_return: str) -> None:
    """Total link loss for 1 s while tracking: neutral within the stale limit plus 3 periods,
    no crash. Then, as `safety.on_link_return` says: idle with the thrusters released until
    a start command (`idle`), or tracking again on its own, from the trajectory time where
    it stopped (`resume`)."""
    with (
        realtime_sitl(tmp_path) as sim,
        relay_process(sim.port, "--signal-outage-s", "1.0") as relay,
    ):
        cfg = service_config(
            tmp_path,
            relay.listen[1],
            tracking={"autostart": True},
            safety={"heartbeat_timeout_s": 3.0, "on_link_return": on_link_return},
            # A 10 Hz position source's stale limit (STALE_PERIODS periods); the shipped
            # estimator.max_age_ms of 1 s, which fits a DVL, would make it the outage's length.
            estimator={"max_age_ms": round(STALE_PERIODS * PERIOD_S * 1e3)},
        )
        with daemon_process(cfg) as daemon:
            daemon.wait_mode("tracking", timeout_s=60.0)
            time.sleep(5.0)
            relay.proc.send_signal(signal.SIGUSR1)
            t_outage = time.time()
            stop = daemon.wait_mode("stopping", timeout_s=10.0)
            daemon.wait_mode("idle", timeout_s=10.0)
            ground = f"udpout:127.0.0.1:{daemon.ground_port}"
            if on_link_return == "idle":
                time.sleep(1.5)
                status = json.loads(run_cli("status", "--connect", ground, "--json").stdout)
                restart = run_cli("start", "--connect", ground)
            back = daemon.wait_for(
                lambda e: (
                    e.get("event") == "mode"
                    and e["msg"].startswith("mode tracking")
                    and e["ts"] > t_outage
                )
            )
            if on_link_return == "resume":
                time.sleep(3.0)
                status = json.loads(run_cli("status", "--connect", ground, "--json").stdout)
            alive = daemon.proc.poll() is None
        truth = sim.truth()
    steps = read_csv_columns(tmp_path / "steps.csv")
    to_neutral_s = stop["ts"] - t_outage
    held_s = _thrust_held_after_last_command_s(truth)
    figures: dict[str, Any] = {
        "daemon_to_neutral_s": round(to_neutral_s, 3),
        "limit_s": NEUTRAL_DEADLINE_S,
        "stop_reason": stop["msg"],
        "vehicle_thrust_held_s": round(held_s, 2),
        "mode_after": status["mode"],
    }
    assert alive
    assert "stale state" in stop["msg"]
    assert 0.5 * STALE_PERIODS * PERIOD_S <= to_neutral_s <= NEUTRAL_DEADLINE_S
    # ArduSub's own limit: RC_OVERRIDE_TIME = 1 s in PASSTHROUGH_PARAMS (+ one 0.1 s command).
    assert held_s <= 1.2
    if on_link_return == "idle":
        report("outage_1s/idle", **figures, restart_rc=restart.returncode)
        assert restart.returncode == 0, restart.stderr
        assert status["mode"] == "idle"
        assert "link back" not in back["msg"]
        return
    # The steps before the stop and after the return: the trajectory time goes on from
    # where it stopped, and the error (the vehicle coasted and drifted meanwhile) settles.
    gap = int(np.argmax(np.diff(steps["time_boot_ms"]) > STALE_PERIODS * PERIOD_S * 1e3))
    lost_at_s, resumed_at_s = steps["traj_time_s"][gap], steps["traj_time_s"][gap + 1]
    err_mm = np.hypot(steps["err_x_m"][gap + 1 :], steps["err_y_m"][gap + 1 :]) * 1e3
    settled = np.flatnonzero(err_mm >= 10.0)
    settle_s = PERIOD_S * (int(settled[-1]) + 1 if settled.size else 0)
    report(
        "outage_1s/resume",
        **figures,
        link_back_to_tracking_s=round(back["ts"] - (t_outage + 1.0), 2),
        traj_time_lost_s=round(float(lost_at_s), 2),
        traj_time_resumed_s=round(float(resumed_at_s), 2),
        err_at_return_mm=round(float(err_mm[0]), 1),
        settle_to_10mm_s=round(settle_s, 1),
        err_last_1s_max_mm=round(float(np.max(err_mm[-10:])), 2),
    )
    assert "link back" in back["msg"] and "resuming circle" in back["msg"]
    assert status["mode"] == "tracking"
    assert resumed_at_s == pytest.approx(lost_at_s, abs=1e-6)
    # Fresh state for the stale limit, and the next 1 Hz heartbeat, once the link is back.
    assert back["ts"] - (t_outage + 1.0) <= 1.0 + STALE_PERIODS * PERIOD_S + 0.5
    # Seen: 0.5 m off at the return, under 10 mm 2.3 s later.
    assert len(err_mm) >= 25 and settle_s <= 2.5 and float(np.max(err_mm[-10:])) < 10.0


# ---------------------------------------------------------------- fuzzing the daemon's ports


def _rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def _udp_drops(port: int) -> int:
    """Datagrams the kernel dropped at the socket bound to `port` (its receive buffer full)."""
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        cols = line.split()
        if int(cols[1].split(":")[1], 16) == port:
            return int(cols[-1])
    raise AssertionError(f"no UDP socket on port {port}")


# Kinds the fuzzer packs as valid frames (the sender's own record): no parse error.
WELL_FORMED = ("random_fields", "nonfinite", "absurd", "wrong_ids", "mavlink1")


class HeartbeatWatch:
    """A ground tool listening to the daemon's HEARTBEAT (in a thread) to time its gaps."""

    def __init__(self, ground_port: int) -> None:
        self._conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{ground_port}", source_system=255, source_component=192
        )
        self.times: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_hb:
                self._conn.mav.heartbeat_send(6, 8, 0, 0, 0)
                next_hb = time.monotonic() + 1.0
            msg = self._conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            if msg is not None and msg.get_srcComponent() == 191:
                self.times.append(time.monotonic())

    def __enter__(self) -> HeartbeatWatch:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._conn.close()

    def max_gap_s(self, since: float) -> float:
        t = [x for x in self.times if x >= since]
        return max((b - a for a, b in itertools.pairwise(t)), default=math.inf)


@dataclass
class Barrage:
    """What the sender sent: its tally by kind, the bytes of the damaged ones, and how many
    the kernel dropped at the receiving socket (its buffer full)."""

    port_name: str
    sent: int
    seconds: float
    by_kind: dict[str, int]
    damaged_bytes: int
    dropped: int

    @property
    def truncated(self) -> int:
        return self.by_kind.get("truncated", 0)


def _barrage(
    port: int,
    stream: str,
    peers: FuzzPeers,
    seed: int,
    types: tuple[str, ...] | None = None,
    kinds: tuple[str, ...] = DATAGRAM_KINDS,
    count: int = 10_000,
) -> Barrage:
    """`count` fuzzed datagrams at 4000 per second, with the sender's tally."""
    drops0 = _udp_drops(port)
    fuzzer = MavlinkFuzzer(seed, stream, peers, kinds, types=types)  # type: ignore[arg-type]
    datagrams = list(itertools.islice(fuzzer, count))
    sent = send_udp(("127.0.0.1", port), datagrams, 120.0, rate_hz=4000.0)
    assert sent.sent == len(datagrams)
    time.sleep(0.5)
    damaged = sum(len(d.data) for d in datagrams if d.kind not in WELL_FORMED)
    dropped = _udp_drops(port) - drops0
    return Barrage(stream, sent.sent, sent.elapsed_s, dict(fuzzer.counts), damaged, dropped)


def _neutral_phases(truth: dict[str, Any], since_row: int) -> tuple[int, int]:
    """From `since_row` of the truth log: how many times the four thrusters went neutral
    (1500 us) together, and how many of those neutral phases ended in release (no pulse)."""
    out = np.stack([truth[f"servo{k}_us"] for k in range(1, 5)], axis=1)[since_row:]
    neutral = np.all(out == PWM_NEUTRAL_US, axis=1)
    released = np.all(out == 0, axis=1)
    starts = np.flatnonzero(neutral[1:] & ~neutral[:-1]) + 1
    ends = np.flatnonzero(neutral[:-1] & ~neutral[1:]) + 1
    return len(starts), int(np.sum(released[ends]))


def _saw(daemon: DaemonProcess, pred: Callable[[dict[str, Any]], bool], timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if any(pred(e) for e in daemon.events()):
            return True
        time.sleep(0.2)
    return False


def _status(daemon: DaemonProcess) -> dict[str, Any]:
    r = run_cli("status", "--connect", f"udpout:127.0.0.1:{daemon.ground_port}", "--json")
    assert r.returncode == 0, r.stderr
    result: dict[str, Any] = json.loads(r.stdout)
    return result


# Messages that cannot pose as the autopilot nor address the daemon: only parsing is tested.
# No COMMAND_LONG: the daemon obeys a broadcast stop from anyone, and absurd target ids are 0.
FOREIGN = FuzzPeers(autopilot=(7, 7), daemon=(200, 200), ground=(8, 8), never_from=((1, 1),))
FOREIGN_TYPES = {
    stream: tuple(t for t in dict.fromkeys(types) if t != "COMMAND_LONG")
    for stream, types in (("autopilot", FROM_AUTOPILOT + FROM_GROUND), ("ground", FROM_GROUND))
}
# The real ids: well-formed ones pose as the autopilot and command the daemon.
REAL = FuzzPeers()


@pytest.mark.slow
def test_fuzzed_datagrams_at_each_daemon_port(tmp_path: Path) -> None:
    """10 000 fuzzed datagrams of every kind at each port, from foreign ids, while tracking:
    the daemon stays up, keeps its loop period and latency, its memory stays bounded, and
    its parse errors agree with the sender's tally (one at least per truncated datagram;
    exactly one per datagram for 10 000 truncated ones; none for 10 000 well-formed ones).
    Then 10 000 more at each port with the real ids (they pose as the autopilot and command
    the daemon): it stays up, keeps its heartbeat, counts and logs every rejected state
    sample, goes neutral (on the SITL's truth log) whenever it stops, and tracks again on
    command."""
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_DGRAM)) as probe:
        probe.bind(("127.0.0.1", 0))
        ap_port = probe.getsockname()[1]
    cfg = service_config(
        tmp_path,
        9,
        autopilot={"endpoint": f"udpin:127.0.0.1:{ap_port}"},
        tracking={
            "autostart": True,
            "trajectory": {"shape": "circle", "radius_m": 5.0, "duration": 600.0},
        },
        safety=TOLERANT_SAFETY,
    )
    with (
        daemon_process(cfg) as daemon,
        realtime_sitl(tmp_path, "--out", f"127.0.0.1:{ap_port}") as sim,
    ):
        gr_port = daemon.ground_port
        ground = f"udpout:127.0.0.1:{gr_port}"
        daemon.wait_mode("tracking", timeout_s=60.0)
        time.sleep(3.0)
        pid = daemon.proc.pid
        rss0, s0 = _rss_kb(pid), _status(daemon)
        foreign = [
            _barrage(ap_port, "autopilot", FOREIGN, 1, FOREIGN_TYPES["autopilot"]),
            _barrage(gr_port, "ground", FOREIGN, 2, FOREIGN_TYPES["ground"]),
        ]
        rss1, s1 = _rss_kb(pid), _status(daemon)
        truncated = _barrage(gr_port, "ground", FOREIGN, 5, FOREIGN_TYPES["ground"],
                             ("truncated",), 10_000)  # fmt: skip
        s_trunc = _status(daemon)
        well = _barrage(gr_port, "ground", FOREIGN, 6, FOREIGN_TYPES["ground"], WELL_FORMED, 10_000)
        s_well = _status(daemon)
        modes_foreign = [e["msg"] for e in daemon.events() if e.get("event") == "mode"]
        steps = read_csv_columns(tmp_path / "steps.csv")

        n_events = len(daemon.events())
        truth_row = len(sim.truth()["time_boot_ms"])
        with HeartbeatWatch(gr_port) as watch:
            t_real = time.monotonic()
            real = [
                _barrage(ap_port, "autopilot", REAL, 3),
                _barrage(gr_port, "ground", REAL, 4),
            ]
            time.sleep(1.0)
            hb_gap = watch.max_gap_s(t_real)
        rss2, s2 = _rss_kb(pid), _status(daemon)
        alive = daemon.proc.poll() is None
        # Fuzzed reboot signatures may have sent the session through its set-up again.
        end = time.monotonic() + 30.0
        while _status(daemon)["values"]["ready"] != 1.0 and time.monotonic() < end:
            time.sleep(0.5)
        restart = run_cli("start", "--connect", ground)
        t_restart = time.time()
        tracking_again = _saw(
            daemon,
            lambda e: (
                e.get("event") == "mode"
                and e["msg"].startswith("mode tracking")
                and e["ts"] >= t_restart - 0.5
            ),
            timeout_s=20.0,
        )
        later = daemon.events()[n_events:]
        log_text = daemon.log_path.read_text()
        time.sleep(0.5)
        truth = sim.truth()

    intervals = np.diff(steps["time_boot_ms"])
    counted = [
        s1["values"]["rx_errors"] - s0["values"]["rx_errors"],
        s2["values"]["rx_errors"] - s_well["values"]["rx_errors"],
    ]
    counted_truncated = s_trunc["values"]["rx_errors"] - s1["values"]["rx_errors"]
    counted_well = s_well["values"]["rx_errors"] - s_trunc["values"]["rx_errors"]
    # A parse error eats a byte at least, and every truncated datagram that arrived makes one.
    lower = [sum(b.truncated - b.dropped for b in bs) for bs in (foreign, real)]
    upper = [sum(b.damaged_bytes for b in bs) for bs in (foreign, real)]
    neutral_phases, released_after = _neutral_phases(truth, truth_row)
    rejected_logged = sum(1 for e in later if e.get("event") == "sample_rejected")
    rejected_counted = s2["values"]["rejects"] - s1["values"]["rejects"]
    stops = [e["msg"] for e in later if e.get("event") == "mode" and "stopping" in e["msg"]]
    starts = [e for e in later if e.get("event") == "mode" and e["msg"].startswith("mode tracking")]
    report(
        "fuzz_ports/foreign_ids",
        sent={b.port_name: b.sent for b in foreign},
        seconds={b.port_name: round(b.seconds, 1) for b in foreign},
        parse_errors_counted=counted[0],
        truncated_sent=sum(b.truncated for b in foreign),
        kernel_dropped=sum(b.dropped for b in foreign),
        truncated_only={
            "sent": truncated.sent,
            "dropped": truncated.dropped,
            "parse_errors": counted_truncated,
        },
        well_formed_only={"sent": well.sent, "parse_errors": counted_well},
        step_interval_ms=[float(intervals.min()), float(intervals.max())],
        missed_ticks=float(np.sum(np.round(intervals / 100.0) - 1)),
        latency_p99_ms=round(float(np.percentile(steps["latency_s"], 99)) * 1e3, 1),
        rss_growth_kb=rss1 - rss0,
        modes=modes_foreign[-3:],
    )
    report(
        "fuzz_ports/real_ids",
        sent={b.port_name: b.sent for b in real},
        parse_errors_counted=counted[1],
        truncated_sent=sum(b.truncated for b in real),
        kernel_dropped=sum(b.dropped for b in real),
        rejected_samples_counted=rejected_counted,
        rejected_samples_logged=rejected_logged,
        heartbeat_max_gap_s=round(hb_gap, 2),
        rss_growth_kb=rss2 - rss0,
        stops=len(stops),
        neutral_phases=neutral_phases,
        released_after_neutral=released_after,
        tracking_starts=len(starts),
        first_stops=stops[:3],
        handler_tracebacks=log_text.count("Traceback"),
        tracking_again=tracking_again,
        restart=(restart.stdout + restart.stderr).strip()[-200:],
    )
    assert alive
    assert s1["mode"] == "tracking", modes_foreign[-3:]
    assert np.percentile(steps["latency_s"], 99) < 0.05
    assert np.sum(np.round(intervals / 100.0) - 1) <= 0.02 * len(intervals)
    for i in range(2):
        assert lower[i] <= counted[i] <= upper[i]
    # How many of the datagrams the kernel drops (the socket's queue full while the daemon
    # parses 4000 a second) is the machine's: on a quiet one few with foreign ids (the lower
    # bound above is then tight), beside two CPU-bound processes two thirds of them (1097 of
    # 1648 truncated ones seen). It is a figure of the run, reported above as kernel_dropped,
    # not a bound: the counts still lie between what arrived and what was sent.
    assert truncated.sent - truncated.dropped <= counted_truncated <= truncated.sent
    assert counted_well == 0
    assert rss1 - rss0 < 30_000
    assert rss2 - rss0 < 30_000
    assert rejected_counted == rejected_logged > 0
    assert hb_gap <= 1.5
    # Every stop went through neutral on the vehicle; every neutral phase ended released, or
    # in tracking when a (fuzzed) start came during it.
    assert neutral_phases >= len(stops)
    assert released_after + len(starts) >= neutral_phases
    # A start while the session refuses (spoofed parameter values) reads the parameters again
    # (test_bad_parameter_value_does_not_block_later_starts): it tracks again on command.
    assert restart.returncode == 0, restart.stderr
    assert tracking_again
