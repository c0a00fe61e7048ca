"""Every safety path ends in neutral (1500 us) and then release, shown on the SITL's side.

Real SITL and daemon processes on 127.0.0.1 (lockstep). Faults in the state the daemon sees
come from a MAVLink-aware relay in this test process (real sockets, real pymavlink frames)
between the daemon and the SITL: it drops or NaN-poisons chosen messages from the autopilot
and notes when the daemon's overrides turn neutral. What the thrusters did is read from the
SITL's truth log (servo pulses per 0.1 s step, 0 = no pulse) and, for the SIGKILL case, from
SERVO_OUTPUT_RAW as an independent client sees it.

Stated times (simulated time unless marked wall):
    SIGTERM, SIGINT     neutral at the next step (<= 0.2 s); the process exits within 5 s wall
    stop command        neutral at the next step (<= 0.2 s), for neutral_hold_s, then released
    stale state         <= the position's stale limit + 2 periods = 1.2 s after the last
                        position (the limit: stale_periods periods, or the shipped
                        estimator.max_age_ms of 1 s if longer)
    no state at all     <= the same limit + 0.3 s wall after the last state
    non-finite state    <= 0.2 s after the first NaN sample
    solver failure      <= (max_solver_failures + 1) periods = 0.4 s after tracking starts
    heartbeat loss      <= heartbeat_timeout_s + 0.5 s wall after the last heartbeat
    disarm              <= 1.2 s after the disarm (ArduSub reports it in its 1 Hz heartbeat)
    trajectory end      <= 0.2 s after the end
    SIGKILL + neutral   the last command stays (RC_OVERRIDE_TIME = -1) until `neutral` runs;
                        then neutral at the next step, then released
    watchdog            a hung daemon (SIGSTOP) sends no WATCHDOG=1 for WatchdogSec; what
                        systemd then does (SIGABRT, ExecStopPost=rov-companion neutral) is
                        done by the test: the last command stays until `neutral`, then
                        neutral, then released
"""

from __future__ import annotations

import contextlib
import math
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from numpy.typing import NDArray
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.lab.sim_mavlink import (
    DaemonProcess,
    count_rows,
    daemon_process,
    read_csv_columns,
    run_cli,
    sitl_process,
)
from tests import needs
from tests.fault_table import report
from tests.integration.test_service_e2e import (
    PASSTHROUGH_PARAMS,
    REPO,
    service_config,
    servo,
    wait_until,
)

pytestmark = pytest.mark.integration

PERIOD_MS = 100
# The shipped file's stale limit for the position [ms]: max(safety.stale_periods periods,
# estimator.max_age_ms), the daemon's rule (`CoreState.stale_limit_s`).
_SHIPPED = yaml.safe_load((Path(__file__).resolve().parents[2] / "configs" / "service.yaml")
                          .read_text())  # fmt: skip
STALE_MS = max(_SHIPPED["safety"]["stale_periods"] * PERIOD_MS,
               _SHIPPED["estimator"]["max_age_ms"])  # fmt: skip
CHANNELS = (11, 12, 13, 14)
RESTART_WATCH_S = 2.0  # how long a restarted daemon is watched for thrust [s, wall]


class FaultRelay:
    """UDP relay daemon <-> SITL that can drop or poison messages from the autopilot.

    `fault` is None, "drop_position", "drop_state" (position and attitude), "nan_position" or
    "drop_heartbeat"; set it with
    `inject`. It records the vehicle time (or wall time, for heartbeats) of the first
    message it spoiled, and the wall time of the first neutral override after that.
    """

    def __init__(self, upstream_port: int) -> None:
        self.upstream = ("127.0.0.1", upstream_port)
        self.down = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.down.bind(("127.0.0.1", 0))
        self.up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.up.bind(("127.0.0.1", 0))
        self.port = self.down.getsockname()[1]
        self.peer: tuple[str, int] | None = None
        self.fault: str | None = None
        self.fault_time_boot_ms: int | None = None
        self.fault_wall_s: float | None = None
        self.last_heartbeat_wall_s: float | None = None
        self.first_neutral_wall_s: float | None = None
        self.spoiled = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def inject(self, fault: str) -> None:
        self.fault = fault

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.down.close()
        self.up.close()

    def _parser(self) -> Any:
        p = mav.MAVLink(None)
        p.robust_parsing = True
        return p

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.down, self.up], [], [], 0.05)
            for sock in ready:
                data, addr = sock.recvfrom(65535)
                if sock is self.down:
                    self.peer = addr
                    self._watch_overrides(data)
                    self.up.sendto(data, self.upstream)
                elif self.peer is not None:
                    out = self._filter(data)
                    if out is not None:
                        self.down.sendto(out, self.peer)

    def _watch_overrides(self, data: bytes) -> None:
        if self.fault is None or self.first_neutral_wall_s is not None:
            return
        for m in self._parser().parse_buffer(data) or []:
            if m.get_type() != "RC_CHANNELS_OVERRIDE":
                continue
            if all(getattr(m, f"chan{ch}_raw") == 1500 for ch in CHANNELS):
                self.first_neutral_wall_s = time.monotonic()

    def _filter(self, data: bytes) -> bytes | None:
        msgs = [m for m in self._parser().parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        if len(msgs) != 1:
            return data
        m = msgs[0]
        kind = m.get_type()
        if kind == "HEARTBEAT" and m.get_srcComponent() == 1:
            if self.fault == "drop_heartbeat":
                self.spoiled += 1
                return None
            self.last_heartbeat_wall_s = time.monotonic()
            return data
        state = ("LOCAL_POSITION_NED", "ATTITUDE") if self.fault == "drop_state" else ()
        if kind not in state and (
            kind != "LOCAL_POSITION_NED" or self.fault not in ("drop_position", "nan_position")
        ):
            return data
        if self.fault_time_boot_ms is None:
            self.fault_time_boot_ms = int(m.time_boot_ms)
            self.fault_wall_s = time.monotonic()
        self.spoiled += 1
        if self.fault in ("drop_position", "drop_state"):
            return None
        m.x = math.nan
        packer = mav.MAVLink(None, srcSystem=m.get_srcSystem(), srcComponent=m.get_srcComponent())
        packer.seq = m.get_seq()
        return bytes(m.pack(packer))


@contextmanager
def fault_relay(upstream_port: int) -> Iterator[FaultRelay]:
    relay = FaultRelay(upstream_port)
    try:
        yield relay
    finally:
        relay.close()


def _steps(tmp_path: Path) -> dict[str, NDArray[np.float64]]:
    path = tmp_path / "steps.csv"
    return read_csv_columns(path) if path.exists() else {}


def _wait_tracking(daemon: DaemonProcess, tmp_path: Path, steps: int = 50) -> None:
    daemon.wait_mode("tracking", timeout_s=60.0)
    wait_until(
        lambda: count_rows(tmp_path / "steps.csv") >= steps,
        30.0,
        f"{steps} control steps",
    )


def _neutral_rows(truth: dict[str, NDArray[np.float64]]) -> NDArray[np.bool_]:
    rows: NDArray[np.bool_] = np.all(servo(truth) == 1500, axis=1)
    return rows


def _first_neutral_ms(truth: dict[str, NDArray[np.float64]], after_ms: float) -> float:
    sel = _neutral_rows(truth) & (truth["time_boot_ms"] >= after_ms)
    assert sel.any(), "never neutral"
    return float(truth["time_boot_ms"][np.flatnonzero(sel)[0]])


def _tracking_start_ms(tmp_path: Path) -> float:
    s = _steps(tmp_path)
    return float(s["time_boot_ms"][0] - round(s["traj_time_s"][0] * 1000))


def _assert_ends_released(truth: dict[str, NDArray[np.float64]], after_ms: float) -> None:
    """After the neutral phase, every thruster output sends no pulse (released)."""
    tail = servo(truth)[truth["time_boot_ms"] >= after_ms]
    assert np.all(tail[-1] == 0), tail[-5:]
    # Nothing but neutral or nothing between the first neutral and the end.
    assert np.all((tail == 1500) | (tail == 0)), tail


def _assert_neutral_then_released(
    truth: dict[str, NDArray[np.float64]], neutral_ms: float, hold_s: float
) -> None:
    """From `neutral_ms`: neutral on every output for `hold_s` (less one step), then no
    pulse on any, to the end of the log (the release is not before the neutral phase)."""
    tail = servo(truth)[truth["time_boot_ms"] >= neutral_ms]
    neutral = np.all(tail == 1500, axis=1)
    released = np.all(tail == 0, axis=1)
    n = int(np.argmin(neutral)) if not neutral.all() else len(neutral)
    assert n * PERIOD_MS >= hold_s * 1000 - PERIOD_MS, tail[: n + 2]
    assert n < len(tail) and released[n:].all(), tail[n : n + 5]


def _long_circle() -> dict[str, Any]:
    return {"trajectory": {"shape": "circle", "radius_m": 5.0, "duration": 3600.0}}


def _start(tmp_path: Path, autopilot_port: int, **sections: Any) -> tuple[Path, dict[str, Any]]:
    tracking = {**_long_circle(), "autostart": True, **sections.pop("tracking", {})}
    return service_config(tmp_path, autopilot_port, tracking=tracking, **sections), tracking


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_sigterm(tmp_path: Path, sig: signal.Signals) -> None:
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS) as sim:
        cfg, _ = _start(tmp_path, sim.port)
        with daemon_process(cfg) as daemon:
            _wait_tracking(daemon, tmp_path)
            sent = time.monotonic()
            daemon.proc.send_signal(sig)
            assert daemon.proc.wait(10.0) == 0
            exit_wall_s = time.monotonic() - sent
            daemon.wait_for(lambda e: e.get("msg") == f"mode stopping: {sig.name} received")
        time.sleep(0.3)
        truth = sim.truth()
    steps = _steps(tmp_path)
    last_cmd_ms = float(steps["time_boot_ms"][-1])
    neutral_ms = _first_neutral_ms(truth, last_cmd_ms)
    assert neutral_ms - last_cmd_ms <= 2 * PERIOD_MS
    assert exit_wall_s <= 5.0
    _assert_ends_released(truth, neutral_ms)


def test_stop_command(tmp_path: Path) -> None:
    """`rov-companion stop`: neutral at the next step for safety.neutral_hold_s, and only
    then released, on the SITL's truth log."""
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS) as sim:
        cfg, _ = _start(tmp_path, sim.port)
        with daemon_process(cfg) as daemon:
            _wait_tracking(daemon, tmp_path)
            stop = run_cli("stop", "--connect", f"udpout:127.0.0.1:{daemon.ground_port}")
            assert stop.returncode == 0, stop.stderr
            daemon.wait_mode("idle")
            time.sleep(0.5)
            truth = sim.truth()
    last_cmd_ms = float(_steps(tmp_path)["time_boot_ms"][-1])
    neutral_ms = _first_neutral_ms(truth, last_cmd_ms)
    assert neutral_ms - last_cmd_ms <= 2 * PERIOD_MS
    before = servo(truth)[(truth["time_boot_ms"] > last_cmd_ms - 10 * PERIOD_MS)
                          & (truth["time_boot_ms"] < neutral_ms)]  # fmt: skip
    assert len(before) and not np.any(before == 0), "released before the neutral phase"
    _assert_neutral_then_released(truth, neutral_ms, hold_s=0.5)  # the shipped neutral_hold_s


def test_stale_state(tmp_path: Path) -> None:
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS) as sim, fault_relay(sim.port) as relay:
        cfg, _ = _start(tmp_path, relay.port)
        with daemon_process(cfg) as daemon:
            _wait_tracking(daemon, tmp_path)
            relay.inject("drop_position")
            stop = daemon.wait_mode("stopping")
            assert "stale state" in stop["msg"]
            daemon.wait_mode("idle")
        truth = sim.truth()
    assert relay.fault_time_boot_ms is not None
    last_pos_ms = relay.fault_time_boot_ms - PERIOD_MS
    neutral_ms = _first_neutral_ms(truth, last_pos_ms)
    assert neutral_ms - last_pos_ms <= STALE_MS + 2 * PERIOD_MS
    _assert_ends_released(truth, neutral_ms)


def test_no_state_at_all(tmp_path: Path) -> None:
    """Position and attitude both stop: no vehicle time passes, the wall clock decides."""
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS) as sim, fault_relay(sim.port) as relay:
        cfg, _ = _start(tmp_path, relay.port)
        with daemon_process(cfg) as daemon:
            _wait_tracking(daemon, tmp_path)
            relay.inject("drop_state")
            stop = daemon.wait_mode("stopping")
            assert "stale state: no position" in stop["msg"]
            daemon.wait_mode("idle")
        truth = sim.truth()
    assert relay.fault_wall_s is not None and relay.first_neutral_wall_s is not None
    # The stale limit of wall time, plus the 20 ms housekeeping tick and slack.
    assert relay.first_neutral_wall_s - relay.fault_wall_s <= STALE_MS * 1e-3 + 0.3
    assert relay.fault_time_boot_ms is not None
    _assert_ends_released(truth, _first_neutral_ms(truth, relay.fault_time_boot_ms))


def test_non_finite_state(tmp_path: Path) -> None:
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS) as sim, fault_relay(sim.port) as relay:
        cfg, _ = _start(tmp_path, relay.port)
        with daemon_process(cfg) as daemon:
            _wait_tracking(daemon, tmp_path)
            relay.inject("nan_position")
            stop = daemon.wait_mode("stopping")
            assert "non-finite state" in stop["msg"]
            daemon.wait_mode("idle")
        truth = sim.truth()
    assert relay.fault_time_boot_ms is not None
    neutral_ms = _first_neutral_ms(truth, relay.fault_time_boot_ms)
    assert neutral_ms - relay.fault_time_boot_ms <= 2 * PERIOD_MS
    _assert_ends_released(truth, neutral_ms)


def test_repeated_solver_failure(tmp_path: Path) -> None:
    """OSQP limited to one iteration: every step falls back; after three, neutral."""
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS) as sim:
        cfg, _ = _start(
            tmp_path,
            sim.port,
            vehicle={"controller": {"mpc": {"solver": "osqp", "osqp_max_iter": 1}}},
            safety={"max_solver_failures": 3},
        )
        with daemon_process(cfg) as daemon:
            stop = daemon.wait_mode("stopping", timeout_s=60.0)
            assert "solver failed 3 times" in stop["msg"]
            daemon.wait_mode("idle")
        truth = sim.truth()
    steps = _steps(tmp_path)
    assert len(steps["ok"]) == 3 and np.all(steps["ok"] == 0)
    start_ms = _tracking_start_ms(tmp_path)
    neutral_ms = _first_neutral_ms(truth, start_ms + PERIOD_MS)
    assert neutral_ms - start_ms <= (3 + 1) * PERIOD_MS
    _assert_ends_released(truth, neutral_ms)


def test_heartbeat_loss(tmp_path: Path) -> None:
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS) as sim, fault_relay(sim.port) as relay:
        cfg, _ = _start(tmp_path, relay.port, safety={"heartbeat_timeout_s": 2.0})
        with daemon_process(cfg) as daemon:
            _wait_tracking(daemon, tmp_path)
            relay.inject("drop_heartbeat")
            stop = daemon.wait_mode("stopping", timeout_s=10.0)
            assert "heartbeat lost" in stop["msg"]
            daemon.wait_mode("idle")
        truth = sim.truth()
    assert relay.spoiled >= 1
    assert relay.last_heartbeat_wall_s is not None and relay.first_neutral_wall_s is not None
    assert relay.first_neutral_wall_s - relay.last_heartbeat_wall_s <= 2.0 + 0.5
    neutral_ms = _first_neutral_ms(truth, _tracking_start_ms(tmp_path) + PERIOD_MS)
    _assert_ends_released(truth, neutral_ms)


def test_disarm(tmp_path: Path) -> None:
    """Passthrough is not gated by arming: after a disarm the thrusters would keep going."""
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS) as sim:
        cfg, _ = _start(tmp_path, sim.port)
        with daemon_process(cfg) as daemon:
            _wait_tracking(daemon, tmp_path)
            gcs = mavutil.mavlink_connection(
                f"udpout:127.0.0.1:{sim.port}", source_system=250, source_component=1
            )
            try:
                gcs.mav.command_long_send(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)
                stop = daemon.wait_mode("stopping", timeout_s=10.0)
            finally:
                gcs.close()
            assert "disarmed" in stop["msg"]
            daemon.wait_mode("idle")
        truth = sim.truth()
    start_ms = _tracking_start_ms(tmp_path)
    armed = truth["armed"] == 1
    after = truth["time_boot_ms"] > start_ms
    disarm_ms = float(truth["time_boot_ms"][np.flatnonzero(after & ~armed)[0]])
    neutral_ms = _first_neutral_ms(truth, start_ms + PERIOD_MS)
    assert 0 <= neutral_ms - disarm_ms <= 1200
    _assert_ends_released(truth, neutral_ms)


@pytest.mark.parametrize("on_end", ["neutral", "hold"])
def test_trajectory_end(tmp_path: Path, on_end: str) -> None:
    tracking = {
        "trajectory": {"shape": "circle", "radius_m": 5.0, "duration": 20.0},
        "on_end": on_end,
    }
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS) as sim:
        cfg, _ = _start(tmp_path, sim.port, tracking=tracking)
        with daemon_process(cfg) as daemon:
            if on_end == "neutral":
                daemon.wait_mode("idle", timeout_s=60.0)
            else:
                daemon.wait_mode("holding", timeout_s=60.0)
                wait_until(
                    lambda: (
                        count_rows(tmp_path / "steps.csv") >= 300
                        and _steps(tmp_path)["traj_time_s"][-1] >= 20.0
                    ),
                    30.0,
                    "10 s of holding",
                )
        truth = sim.truth()
    end_ms = _tracking_start_ms(tmp_path) + 20_000
    if on_end == "neutral":
        neutral_ms = _first_neutral_ms(truth, end_ms - PERIOD_MS)
        assert neutral_ms - end_ms <= 2 * PERIOD_MS
        assert not _neutral_rows(truth)[truth["time_boot_ms"] < end_ms - PERIOD_MS][-50:].any()
        _assert_ends_released(truth, neutral_ms)
        return
    # Holding: still commanding after the end, station-keeping at the circle's end point.
    steps = _steps(tmp_path)
    held = steps["mode"] == "holding"
    assert held.sum() >= 90
    end_point = np.array(
        [
            5.0 * math.cos(-math.pi / 2 + math.pi / 3),
            5.0 * (1 + math.sin(-math.pi / 2 + math.pi / 3)),
        ]
    )
    late = (truth["time_boot_ms"] > end_ms + 5000) & (
        truth["time_boot_ms"] < steps["time_boot_ms"][-1]
    )
    dist = np.hypot(truth["x_m"][late] - end_point[0], truth["y_m"][late] - end_point[1])
    assert dist.max() < 0.05
    assert not _neutral_rows(truth)[late].any()


def _servo_raw_seen(conn: Any, timeout_s: float) -> list[tuple[float, tuple[int, ...]]]:
    seen: list[tuple[float, tuple[int, ...]]] = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = conn.recv_match(type="SERVO_OUTPUT_RAW", blocking=True, timeout=0.2)
        if m is not None:
            seen.append(
                (time.monotonic(), (m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw))
            )
    return seen


def test_sigkill_then_neutral_command(tmp_path: Path) -> None:
    """The passthrough hazard: with RC_OVERRIDE_TIME = -1 a killed daemon's last command
    stays on the thrusters forever; `rov-companion neutral` (the unit's ExecStopPost) ends it.
    A daemon started again (as systemd's Restart= would) with `tracking.autostart` off, the
    default, sets the vehicle up and sends no override."""
    params = (*PASSTHROUGH_PARAMS[:-1], "RC_OVERRIDE_TIME=-1")
    with sitl_process(tmp_path, params=params) as sim:
        cfg, _ = _start(tmp_path, sim.port)
        observer = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{sim.port}", source_system=250, source_component=1
        )
        try:
            observer.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            observer.mav.command_long_send(
                1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
                100_000, 0, 0, 0, 0, 0,
            )  # fmt: skip
            with daemon_process(cfg) as daemon:
                _wait_tracking(daemon, tmp_path)
                daemon.wait_for(lambda e: "RC_OVERRIDE_TIME is -1" in e.get("msg", ""))
                daemon.proc.kill()
                daemon.proc.wait(5.0)
            killed_ms = float(_steps(tmp_path)["time_boot_ms"][-1])
            # 3 s: the lockstep SITL awaits the killed daemon's reply for two time-outs (2 s),
            # then steps on its own; the last three outputs seen are of those steps.
            held = _servo_raw_seen(observer, 3.0)
            assert held, "no SERVO_OUTPUT_RAW"
            # The last command is still on every thruster: not neutral, not released.
            assert all(v not in (0, 1500) for _, outs in held[-3:] for v in outs), held[-3:]
            result = run_cli("neutral", "--config", str(cfg))
            assert result.returncode == 0, result.stderr
            after = _servo_raw_seen(observer, 1.0)
            restart_row = len(sim.truth()["time_boot_ms"])
            again, _ = _start(tmp_path, sim.port, tracking={"autostart": False})
            with daemon_process(again) as daemon:
                daemon.wait_for(lambda e: e.get("event") == "vehicle_ready", 30.0, "ready")
                watched = _servo_raw_seen(observer, RESTART_WATCH_S)
                restart_events = daemon.events()
                # (Its own SIGTERM at the end sends neutral, then releases: not counted.)
                watch_end_row = len(sim.truth()["time_boot_ms"])
        finally:
            observer.close()
        time.sleep(0.2)
        truth = sim.truth()
    after_restart = servo(truth)[restart_row:watch_end_row]
    neutral_ms = _first_neutral_ms(truth, killed_ms)
    report(
        "sigkill",
        held_after_kill_s=round((neutral_ms - killed_ms) / 1000.0, 2),
        neutral_rc=result.returncode,
        restart_overrides=int(np.count_nonzero(np.any(after_restart != 0, axis=1))),
        restart_watched_s=RESTART_WATCH_S,
        restart_modes=[e["msg"] for e in restart_events if e.get("event") == "mode"],
    )
    assert after and after[-1][1] == (0, 0, 0, 0)
    assert watched and all(outs == (0, 0, 0, 0) for _, outs in watched)
    assert len(after_restart) >= 10 and np.all(after_restart == 0)
    assert not [e for e in restart_events if e.get("event") == "mode"]
    # On the SITL's clock: the held command runs on after the kill, until neutral.
    rows = (truth["time_boot_ms"] > killed_ms + 2 * PERIOD_MS) & (
        truth["time_boot_ms"] < neutral_ms
    )
    assert rows.sum() >= 10
    assert np.all(servo(truth)[rows] == servo(truth)[rows][0])
    _assert_ends_released(truth, neutral_ms)


class NotifySocket:
    """$NOTIFY_SOCKET as systemd's: a datagram socket read all the time (in a thread), each
    line kept with its arrival time."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.lines: list[tuple[float, str]] = []
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(str(path))
        self._sock.settimeout(0.1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            with contextlib.suppress(TimeoutError):
                data = self._sock.recv(4096)
                self.lines += [(time.monotonic(), line) for line in data.decode().splitlines()]

    def between(self, a: float, b: float) -> list[str]:
        return [line for t, line in self.lines if a <= t < b]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._sock.close()


def test_watchdog_then_neutral_command(tmp_path: Path) -> None:
    """A hung daemon (SIGSTOP) stops sending WATCHDOG=1, so systemd (WatchdogSec=3) would
    abort it and run ExecStopPost; the test does both. With RC_OVERRIDE_TIME = -1 the last
    command stays on the thrusters until `rov-companion neutral` runs, then neutral, then
    released, on the SITL's truth log."""
    params = (*PASSTHROUGH_PARAMS[:-1], "RC_OVERRIDE_TIME=-1")
    notify = NotifySocket(tmp_path / "notify.sock")
    try:
        with sitl_process(tmp_path, params=params) as sim:
            cfg, _ = _start(tmp_path, sim.port)
            env = {"NOTIFY_SOCKET": str(notify.path), "WATCHDOG_USEC": "3000000"}
            with daemon_process(cfg, env=env) as daemon:
                _wait_tracking(daemon, tmp_path)
                time.sleep(2.0)
                t_hang = time.monotonic()
                daemon.proc.send_signal(signal.SIGSTOP)
                time.sleep(3.0)
                daemon.proc.send_signal(signal.SIGABRT)
                daemon.proc.send_signal(signal.SIGCONT)
                assert daemon.proc.wait(10.0) == -signal.SIGABRT
                t_abort = time.monotonic()
                held = sim.truth()
                result = run_cli("neutral", "--config", str(cfg))
                assert result.returncode == 0, result.stderr
                time.sleep(1.0)
            truth = sim.truth()
    finally:
        notify.close()
    assert "WATCHDOG=1" in notify.between(t_hang - 2.0, t_hang)
    assert "WATCHDOG=1" not in notify.between(t_hang + 0.1, t_abort)
    last_cmd_ms = float(_steps(tmp_path)["time_boot_ms"][-1])
    # The last command held on every output from the hang until `neutral`: the lockstep SITL
    # waits for the hung daemon's reply up to its time-out (clock.lockstep_reply_s, 1 s), for
    # the next state's as long (the second time-out in a row), then steps on its own, so
    # about 12 steps of the 3 s hang (6: a loaded machine's late ones).
    outs = servo(held)[held["time_boot_ms"] > last_cmd_ms + 2 * PERIOD_MS]
    assert held["lockstep_timeouts"][-1] >= 2
    assert len(outs) >= 6 and np.all(outs == outs[0]) and not np.any(np.isin(outs, (0, 1500)))
    neutral_ms = _first_neutral_ms(truth, last_cmd_ms)
    assert neutral_ms > float(held["time_boot_ms"][-1]) - PERIOD_MS
    _assert_neutral_then_released(truth, neutral_ms, hold_s=0.5)


def test_unit_neutral_command_is_quick(tmp_path: Path) -> None:
    """`rov-companion neutral` on its own finishes in well under systemd's stop timeout."""
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS) as sim:
        cfg = service_config(tmp_path, sim.port)
        started = time.monotonic()
        result = run_cli("neutral", "--config", str(cfg))
        elapsed = time.monotonic() - started
        time.sleep(0.2)
        truth = sim.truth()
    assert result.returncode == 0, result.stderr
    assert elapsed < 10.0
    assert _neutral_rows(truth).any()
    assert np.all(servo(truth)[-1] == 0)


# ---------------------------------------------------------------- systemd


def _analyze(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["systemd-analyze", *args], capture_output=True, text=True, timeout=60, check=False
    )


def test_systemd_unit_verifies_and_is_sandboxed(tmp_path: Path) -> None:
    """`systemd-analyze verify` passes and `security --offline=yes` rates the unit's exposure
    at 1.2 or less (the README's figure; systemd 252 gives 1.2).

    verify checks that the executables exist, so the unit is checked with its
    /opt/rov-companion paths pointed at this environment's `rov-companion`.
    """
    needs.tool("systemd-analyze", "systemd-analyze is missing (apt-get install systemd)")
    exe = Path(sys.executable).parent / "rov-companion"
    if not exe.exists():
        needs.missing("rov-companion is not installed in this environment")
    unit = (REPO / "systemd" / "rov-companion.service").read_text()
    for key in ("Type=notify", "WatchdogSec=", "Restart=on-failure", "ExecStopPost="):
        assert key in unit
    assert "rov-companion neutral" in unit.split("ExecStopPost=", 1)[1].splitlines()[0]
    rendered = tmp_path / "rov-companion.service"
    rendered.write_text(unit.replace("/opt/rov-companion/bin/rov-companion", str(exe)))
    verify = _analyze("verify", str(rendered))
    assert verify.returncode == 0, verify.stderr
    assert "rov-companion.service" not in verify.stderr, verify.stderr
    security = _analyze("security", "--offline=yes", str(rendered))
    match = re.search(r"Overall exposure level for \S+: ([0-9.]+)", security.stdout)
    assert match, security.stdout[-500:]
    exposure = float(match.group(1))
    print(f"\nsystemd-analyze security --offline=yes: exposure {exposure}")
    assert exposure <= 1.2
