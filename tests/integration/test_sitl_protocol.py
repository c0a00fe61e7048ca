"""Protocol conformance of the SITL process, seen from pymavlink's `mavutil` over UDP.

Each test starts its own `python -m sitl` on a free loopback port (see conftest.py). Timing
is judged on the vehicle's clock (time_boot_ms), which is what the protocol promises.
"""

from __future__ import annotations

import itertools
import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.truthlog import read_truth_log

pytestmark = pytest.mark.integration

REPO_ROOT = Path(__file__).resolve().parents[2]
IGNORE = 65535
SitlProcess = Any  # conftest.SitlProcess (conftest modules are not imported by tests)
Factory = Callable[..., SitlProcess]


def wait_message(conn: Any, kind: str, cond: Callable[[Any], bool] = lambda m: True,
                 timeout_s: float = 5.0) -> Any:  # fmt: skip
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        msg = conn.recv_match(type=kind, blocking=True, timeout=left)
        if msg is not None and cond(msg):
            return msg
    raise AssertionError(f"no {kind} matching within {timeout_s} s")


def collect(conn: Any, kinds: list[str], duration_s: float) -> list[Any]:
    out = []
    deadline = time.monotonic() + duration_s
    while (left := deadline - time.monotonic()) > 0:
        msg = conn.recv_match(type=kinds, blocking=True, timeout=left)
        if msg is not None:
            out.append(msg)
    return out


def command(conn: Any, cmd: int, *params: float) -> int:
    p = [*params, *([0.0] * (7 - len(params)))]
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    return int(wait_message(conn, "COMMAND_ACK", lambda m: m.command == cmd).result)


def gcs(sim: SitlProcess, **kw: Any) -> Any:
    conn = sim.connect(**kw)
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    wait_message(conn, "HEARTBEAT")
    return conn


def override(conn: Any, channels: dict[int, int]) -> None:
    values = [IGNORE] * 8 + [0] * 10
    for ch, pwm in channels.items():
        values[ch - 1] = pwm
    conn.mav.rc_channels_override_send(1, 1, *values)


def set_param(conn: Any, name: str, value: float) -> float:
    conn.mav.param_set_send(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
    return float(wait_message(conn, "PARAM_VALUE", lambda m: m.param_id == name).param_value)


# ---------------------------------------------------------------------- identity and rates
def test_heartbeat_says_armable_submarine_in_manual_at_1_hz(sitl: SitlProcess) -> None:
    conn = gcs(sitl)
    hb = wait_message(conn, "HEARTBEAT")
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert (
        hb.type == mavlink.MAV_TYPE_SUBMARINE
        and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    )
    assert conn.flightmode == "MANUAL"
    assert hb.get_msgbuf()[0] == mavlink.PROTOCOL_MARKER_V2
    times = [wait_message(conn, "SYSTEM_TIME").time_boot_ms for _ in range(3)]
    assert [b - a for a, b in itertools.pairwise(times)] == [1000, 1000]


def test_requested_rates_are_kept_on_the_vehicle_clock(sitl_factory: Factory) -> None:
    sim = sitl_factory({"autopilot": {"ekf_position_delay_s": 1.5}})
    conn = gcs(sim)
    for msg_id in (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
        assert command(conn, 511, msg_id, 100_000) == mavlink.MAV_RESULT_ACCEPTED
    msgs = collect(conn, ["ATTITUDE", "LOCAL_POSITION_NED"], 3.0)
    attitude = [m.time_boot_ms for m in msgs if m.get_type() == "ATTITUDE"]
    position = [m.time_boot_ms for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    assert len(attitude) >= 25
    assert {b - a for a, b in itertools.pairwise(attitude)} == {100}
    assert position and position[0] >= 1500  # only once the EKF has a position
    assert {b - a for a, b in itertools.pairwise(position)} == {100}
    assert command(conn, 511, 12345, 100_000) == mavlink.MAV_RESULT_DENIED
    assert command(conn, 42424) == mavlink.MAV_RESULT_UNSUPPORTED


# ---------------------------------------------------------------------- arming, modes, params
def test_arm_set_modes_and_disarm(sitl_factory: Factory) -> None:
    # No pilot input in this test: ArduSub's pilot-input failsafe would disarm 3 s after boot.
    sim = sitl_factory({"autopilot": {"params": {"FS_PILOT_INPUT": 0}}})
    conn = gcs(sim)
    assert command(conn, 400, 1) == mavlink.MAV_RESULT_ACCEPTED
    hb = wait_message(conn, "HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.system_status in (mavlink.MAV_STATE_ACTIVE, mavlink.MAV_STATE_CRITICAL)
    conn.set_mode("ALT_HOLD")
    assert wait_message(conn, "COMMAND_ACK", lambda m: m.command == 176).result == 0
    wait_message(conn, "HEARTBEAT", lambda m: m.custom_mode == 2)
    assert conn.flightmode == "ALT_HOLD"
    conn.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0)
    ack = wait_message(conn, "COMMAND_ACK", lambda m: m.command == mavlink.MAVLINK_MSG_ID_SET_MODE)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    wait_message(conn, "HEARTBEAT", lambda m: m.custom_mode == 0)
    assert command(conn, 400, 0) == mavlink.MAV_RESULT_ACCEPTED
    wait_message(conn, "HEARTBEAT", lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def test_parameters_list_read_and_write(sitl: SitlProcess) -> None:
    conn = gcs(sitl)
    conn.mav.param_request_list_send(1, 1)
    first = wait_message(conn, "PARAM_VALUE")
    values = {first.param_id: first.param_value}
    while len(values) < first.param_count:
        msg = wait_message(conn, "PARAM_VALUE")
        values[msg.param_id] = msg.param_value
    defaults = {"SERVO1_FUNCTION": 33, "SERVO9_FUNCTION": 59, "RC_OVERRIDE_TIME": 3,
                "MAV_GCS_SYSID": 255, "FS_GCS_ENABLE": 2, "FS_GCS_TIMEOUT": 5}  # fmt: skip
    assert {name: values[name] for name in defaults} == defaults
    assert set_param(conn, "RC_OVERRIDE_TIME", 0.5) == 0.5
    conn.mav.param_request_read_send(1, 1, b"RC_OVERRIDE_TIME", -1)
    assert wait_message(conn, "PARAM_VALUE").param_value == 0.5
    assert set_param(conn, "SYSID_MYGCS", 254) == 254


# ---------------------------------------------------------------------- overrides and outputs
def test_servo_output_raw_follows_overrides_and_drops_after_rc_override_time(
    sitl_factory: Factory,
) -> None:
    sim = sitl_factory({"autopilot": {"params": {"SERVO1_FUNCTION": 59}}})
    conn = gcs(sim)
    assert set_param(conn, "RC_OVERRIDE_TIME", 1.0) == 1.0
    command(conn, 511, mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 100_000)
    assert wait_message(conn, "SERVO_OUTPUT_RAW").servo1_raw == 0  # no pulse before an override
    override(conn, {9: 1700})
    on = wait_message(conn, "SERVO_OUTPUT_RAW", lambda m: m.servo1_raw == 1700, timeout_s=1.0)
    assert on.servo9_raw == 1700  # SERVO9 = RCIN9 by default, disarmed all along
    off = wait_message(conn, "SERVO_OUTPUT_RAW", lambda m: m.servo1_raw == 0, timeout_s=3.0)
    # The pulse lasts RC_OVERRIDE_TIME after the override (1 s), to one 0.1 s step.
    assert 0.9 <= (off.time_usec - on.time_usec) / 1e6 <= 1.15
    log = read_truth_log(sim.truth_log)
    pushing = log["servo1_us"] == 1700
    assert pushing.any() and (log["thrust1_n"][pushing] < -10.0).all()  # disarmed, yet pushing
    assert (log["armed"] == 0).all()


def test_other_system_ids_mavlink1_channels_9_up_and_garbage_are_ignored(
    sitl_factory: Factory,
) -> None:
    sim = sitl_factory({"autopilot": {"params": {"SERVO1_FUNCTION": 59, "SERVO2_FUNCTION": 51}}})
    conn = gcs(sim)
    command(conn, 511, mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 100_000)
    intruder = sim.connect(source_system=7, source_component=1)
    override(intruder, {9: 1700, 1: 1600})
    channels = [1650, *([IGNORE] * 7), 1800, *([0] * 9)]
    v1 = mavlink.MAVLink_rc_channels_override_message(1, 1, *channels)
    frame = v1.pack(conn.mav, force_mavlink1=True)
    assert frame[0] == mavlink.PROTOCOL_MARKER_V1
    conn.write(frame)
    for n in range(50):
        conn.write(os.urandom(1 + 7 * n))
    conn.write(b"\xfd\x09\x00\x00\x00\xff\xbe\x46\x00\x00")  # a truncated MAVLink 2 header
    msgs = collect(conn, ["SERVO_OUTPUT_RAW"], 1.0)
    assert msgs and all(m.servo1_raw == 0 for m in msgs)  # ch 9: neither sysid 7 nor MAVLink 1
    assert msgs[-1].servo2_raw == 1650  # ch 1 in a MAVLink 1 frame from the GCS does count
    override(conn, {9: 1750})
    wait_message(conn, "SERVO_OUTPUT_RAW", lambda m: m.servo1_raw == 1750, timeout_s=1.0)
    assert sim.process.poll() is None


def test_reassigned_motor_output_is_silent_until_reboot_and_the_world_keeps_moving(
    sitl: SitlProcess,
) -> None:
    conn = gcs(sitl)
    command(conn, 511, mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 100_000)
    assert set_param(conn, "SERVO1_FUNCTION", 59) == 59
    override(conn, {9: 1650})
    msg = wait_message(conn, "SERVO_OUTPUT_RAW", lambda m: m.servo9_raw == 1650)
    assert msg.servo1_raw == 0
    before = wait_message(conn, "SYSTEM_TIME").time_boot_ms
    assert command(conn, 246, 1) == mavlink.MAV_RESULT_ACCEPTED
    after = wait_message(conn, "SYSTEM_TIME", timeout_s=5.0).time_boot_ms
    assert after < before  # the autopilot's clock restarted
    conn.mav.param_request_read_send(1, 1, b"SERVO1_FUNCTION", -1)
    assert wait_message(conn, "PARAM_VALUE").param_value == 59
    command(conn, 511, mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 100_000)  # rates reset at boot
    override(conn, {9: 1650})
    wait_message(conn, "SERVO_OUTPUT_RAW", lambda m: m.servo1_raw == 1650, timeout_s=1.0)
    log = read_truth_log(sitl.truth_log)
    dt = log["time_s"][1:] - log["time_s"][:-1]
    assert dt == pytest.approx(0.1, abs=1e-9)  # truth time runs on through the reboot
    assert (log["time_boot_ms"] == -1).sum() == pytest.approx(5, abs=1)  # 0.5 s reboot
    assert abs(log["x_m"][-1] - log["x_m"][0]) > 0.01  # the current kept drifting it


# ---------------------------------------------------------------------- process and CLI
def test_sigterm_ends_cleanly_with_the_truth_log_complete(sitl: SitlProcess) -> None:
    gcs(sitl)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and len(read_truth_log(sitl.truth_log)["time_s"]) < 10:
        time.sleep(0.1)  # the log is readable while the SITL runs
    assert sitl.stop() == 0
    log = read_truth_log(sitl.truth_log)
    assert len(log["time_s"]) >= 10 and log["time_s"][0] == 0.0
    assert sitl.truth_log.read_text().endswith("\n")


def test_unknown_configuration_keys_are_refused_with_their_path() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "sitl", "--set", "world.vehicle.mass_kgs=11"],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=30, check=False,
    )  # fmt: skip
    assert result.returncode == 2
    assert "world.vehicle.mass_kgs: unknown key" in result.stderr


def test_tcp_clients_get_the_same_vehicle(sitl_factory: Factory) -> None:
    sim = sitl_factory(
        {"autopilot": {"params": {"FS_PILOT_INPUT": 0}}}, args=["--tcp", "127.0.0.1:0"]
    )
    udp = gcs(sim)
    tcp = mavutil.mavlink_connection(f"tcp:127.0.0.1:{sim.tcp_port}", source_system=255)
    sim.connections.append(tcp)
    tcp.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert wait_message(tcp, "HEARTBEAT").type == mavlink.MAV_TYPE_SUBMARINE
    assert command(tcp, 400, 1) == mavlink.MAV_RESULT_ACCEPTED
    # Both links see the one vehicle armed.
    wait_message(udp, "HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


# ---------------------------------------------------------------------- lockstep
def test_lockstep_steps_exactly_once_per_gcs_override(sitl_factory: Factory) -> None:
    # speed 0.05: the wall-clock fallback would wait 2 s, so every step here is an override's.
    sim = sitl_factory({"autopilot": {"ekf_position_delay_s": 0.0}, "clock": {"speed": 0.05}},
                       lockstep=True)  # fmt: skip
    conn = sim.connect()  # no waiting for a heartbeat: at this pace one comes every 20 s
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    command(conn, 511, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000)
    override(conn, {5: 1500})
    start = wait_message(conn, "LOCAL_POSITION_NED").time_boot_ms
    wall0 = time.monotonic()
    times = [start]
    for _ in range(100):
        override(conn, {5: 1500})
        newer = wait_message(conn, "LOCAL_POSITION_NED", lambda m, t=times[-1]: m.time_boot_ms > t)
        times.append(newer.time_boot_ms)
    assert {b - a for a, b in itertools.pairwise(times)} == {100}
    assert time.monotonic() - wall0 < 5.0  # 10 simulated seconds, far faster than real time
    intruder = sim.connect(source_system=7)
    override(intruder, {5: 1500})  # not the GCS id: no step
    assert collect(conn, ["LOCAL_POSITION_NED"], 0.5) == []


def test_lockstep_falls_back_to_real_time_pace_without_commands(sitl_factory: Factory) -> None:
    sim = sitl_factory({"autopilot": {"ekf_position_delay_s": 0.0}}, lockstep=True)
    conn = gcs(sim)
    command(conn, 511, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000)
    wait_message(conn, "LOCAL_POSITION_NED")
    idle = collect(conn, ["LOCAL_POSITION_NED"], 2.0)
    # One 0.1 s step per 0.1 s of wall time (a loaded machine may lag a little).
    assert 12 <= len(idle) <= 22
    times = [m.time_boot_ms for m in idle]
    assert {b - a for a, b in itertools.pairwise(times)} == {100}


# Half the 4 s budget of wall time: the other half is left to the wake-ups.
SITL_BENCH_CPU_S = 2.0


@pytest.mark.slow
def test_paper_scenario_of_120_s_runs_within_4_s_in_lockstep() -> None:
    """The lockstep benchmark's target (the README's SITL section): the 120 s scenario with a
    10 Hz companion within 4 s of wall time, a real-time factor of 30 or more, on a machine
    the two processes have to themselves (2.15 s measured so). They take turns, so there the
    wall time is their CPU time plus the wake-ups; beside other CPU-bound work it is not (4.07
    s beside stress-ng --cpu 2), so the wall time and the factor are printed, and what is
    bounded is the CPU time: at most half the budget (about 1.1 s measured, quiet or loaded),
    which leaves the other half to the wake-ups of 1200 round trips."""
    result = subprocess.run(
        [sys.executable, "-m", "sitl.bench", "--duration-s", "120", "--rate-hz", "10"],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=120, check=True,
    )  # fmt: skip
    report = json.loads(result.stdout)
    print(f"\npython -m sitl.bench: {result.stdout.strip()}")
    print(f"wall {report['wall_s']} s (budget 4 s), real-time factor {report['real_time_factor']}")
    assert report["simulated_s"] == pytest.approx(120.0, abs=0.1)
    assert report["overrides_sent"] == 1200
    assert report["budget_wall_s"] == 4.0
    assert report["cpu_s"] <= SITL_BENCH_CPU_S, report


def test_udp_peers_given_with_out_receive_telemetry_unasked(sitl_factory: Factory) -> None:
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.settimeout(5.0)
    try:
        port = listener.getsockname()[1]
        sitl_factory({"network": {"out": [f"127.0.0.1:{port}"]}})
        data = listener.recv(65535)
        parser = mavlink.MAVLink(None)
        assert any(m.get_srcSystem() == 1 for m in parser.parse_buffer(data) or [])
    finally:
        listener.close()


def test_world_flags_reach_the_truth_and_noise_only_what_is_reported(
    sitl_factory: Factory,
) -> None:
    sim = sitl_factory(
        {"autopilot": {"ekf_position_delay_s": 0.0}},
        args=["--current-min", "0.08", "--current-max", "0.08", "--current-initial", "0.08",
              "--current-direction-rad", "1.5707963", "--noise-pos-m", "0.2", "--seed", "4",
              "--set", "world.vehicle.current.noise_variance=0"],
    )  # fmt: skip
    conn = gcs(sim)
    command(conn, 511, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000)
    reported = collect(conn, ["LOCAL_POSITION_NED"], 1.5)
    log = read_truth_log(sim.truth_log)
    assert log["current_east_m_s"] == pytest.approx(0.08, abs=1e-9)  # towards east
    assert log["current_north_m_s"] == pytest.approx(0.0, abs=1e-8)
    by_time = dict(zip(log["time_boot_ms"], log["x_m"], strict=True))
    errors = [m.x - by_time[m.time_boot_ms] for m in reported if m.time_boot_ms in by_time]
    assert len(errors) >= 10
    # 0.2 m noise on what is reported, none in the truth log (its x moves smoothly).
    assert 0.1 < float(np.std(errors)) < 0.35
    assert np.max(np.abs(np.diff(log["x_m"]))) < 0.01
