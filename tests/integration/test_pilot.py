"""The pilot keeps the sticks: the real SITL and daemon processes over UDP on 127.0.0.1, a
joystick played as a ground station plays it (MANUAL_CONTROL from GCS id 255, 20 Hz).

The SITL runs in real time (in lockstep a manual flight would run as fast as the two
processes answer each other, far from the joystick's wall-clock pace). What the vehicle did
is read from the SITL's truth log (servo pulses, pose, on the autopilot's clock, one row per
0.1 s step); when the pilot's input changed on that clock is read from RC_CHANNELS as a
second ground station receives it (the SITL sends to every peer): an input change lies
between the last RC_CHANNELS without it and the first with it.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.ground.joystick import JoystickPlayer
from rov_companion.lab.sim_mavlink import (
    DaemonProcess,
    daemon_process,
    read_csv_columns,
    run_cli,
    sitl_process,
)
from tests.integration.test_service_e2e import PASSTHROUGH_PARAMS, service_config, servo
from tests.webstack import web_stack

pytestmark = pytest.mark.integration

PERIOD_MS = 100
# Seen on ArduSub 4.7.0-dev with its motor functions, 60 % forward stick, armed in MANUAL.
ARDUSUB_60_FORWARD = (1380, 1380, 1620, 1620)
STICK_HELD_S = 3.0  # how long the forward stick is held and the displacement measured
HOLD_FROM_S, HOLD_TO_S = 10.0, 20.0  # the window of "hold here" judged, after its first step
ENGAGE_BUTTON = 3


class Gcs:
    """A second ground station on the SITL: heartbeats, commands, and what it heard."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=255, source_component=190
        )
        self.rc: list[tuple[int, int, int, int]] = []  # time_boot_ms, ch4, ch5, ch6

    def drain(self) -> None:
        while (m := self.conn.recv_match(blocking=False)) is not None:
            if m.get_type() == "RC_CHANNELS" and m.get_srcSystem() == 1:
                self.rc.append((int(m.time_boot_ms), m.chan4_raw, m.chan5_raw, m.chan6_raw))

    def command(self, command: int, *params: float) -> None:
        p = [*params, *([0.0] * (7 - len(params)))]
        self.conn.mav.command_long_send(1, 1, command, 0, *p)

    def beat(self) -> None:
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        self.drain()

    def close(self) -> None:
        self.conn.close()


def wait(seconds: float, gcs: Gcs) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        gcs.beat()
        time.sleep(0.05)


def first_change(rc: list[tuple[int, int, int, int]], since_ms: int, pred: Any) -> tuple[int, int]:
    """(last RC_CHANNELS time without it, first time with it) after `since_ms`."""
    prev = since_ms
    for t, *ch in rc:
        if t < since_ms:
            continue
        if pred(ch):
            return prev, t
        prev = t
    raise AssertionError("the input change never showed in RC_CHANNELS")


def truth_first(truth: dict[str, Any], since_ms: int, pred: Any) -> int:
    """time_boot_ms of the first truth row at or after `since_ms` whose outputs 1-4 satisfy pred."""
    t = truth["time_boot_ms"]
    s = servo(truth)
    for i in np.nonzero(t >= since_ms)[0]:
        if pred(tuple(int(v) for v in s[i])):
            return int(t[i])
    raise AssertionError("the outputs never did it")


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[Any, DaemonProcess, Gcs, JoystickPlayer]]:
    params = (*PASSTHROUGH_PARAMS, f"BTN{ENGAGE_BUTTON}_FUNCTION=8")  # k_mode_poshold
    with sitl_process(tmp_path, params=params, ekf_delay_s=0.5, lockstep=False) as sim:
        cfg = service_config(tmp_path, sim.port, setup={"mode_on_start": "ALT_HOLD"})
        with daemon_process(cfg) as daemon:
            gcs = Gcs(sim.port)
            player = JoystickPlayer("127.0.0.1", sim.port, rate_hz=20.0)
            try:
                daemon.wait_for(lambda e: e.get("event") == "vehicle_ready")
                yield sim, daemon, gcs, player
            finally:
                player.close()
                gcs.close()


def arm(gcs: Gcs, daemon: DaemonProcess) -> None:
    gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    daemon.wait_for(lambda e: e.get("event") == "vehicle_armed", 10.0, "armed")


def test_idle_daemon_flies_a_60_percent_forward_stick_and_release_is_neutral(
    rig: tuple[Any, DaemonProcess, Gcs, JoystickPlayer],
) -> None:
    sim, daemon, gcs, player = rig
    arm(gcs, daemon)
    wait(1.0, gcs)
    player.set(x=600)
    daemon.wait_mode("manual", 10.0)
    wait(1.0, gcs)
    checked = run_cli("check", "--connect", f"udpout:127.0.0.1:{sim.port}", "--json")
    pilot = {i["name"]: i for i in json.loads(checked.stdout)["items"]}["pilot input"]
    assert pilot["found"] == "sticks seen: yaw 1500, forward 1620, lateral 1500 us"
    wait(STICK_HELD_S, gcs)
    held_ms = gcs.rc[-1][0]  # the stick still held
    player.centre()
    wait(1.5, gcs)
    truth = sim.truth()
    before_ms = int(truth["time_boot_ms"][truth["time_boot_ms"] <= held_ms - 500][-1])
    out = servo(truth)[truth["time_boot_ms"] == before_ms][0]
    # Within 5 % of ArduSub's own mixer per thruster (the SITL's mixer gives the same).
    for got, ardusub in zip(out, ARDUSUB_60_FORWARD, strict=True):
        assert abs(got - ardusub) <= 0.05 * abs(ardusub - 1500), out
    # The vehicle went forward: displacement along its heading, over the stick's 3 s.
    held_from_ms = held_ms - round(STICK_HELD_S * 1e3)
    sel = (truth["time_boot_ms"] >= held_from_ms) & (truth["time_boot_ms"] <= held_ms)
    x, y, yaw = truth["x_m"][sel], truth["y_m"][sel], truth["yaw_rad"][sel]
    dx, dy = x[-1] - x[0], y[-1] - y[0]
    along = dx * math.cos(yaw[0]) + dy * math.sin(yaw[0])
    across = -dx * math.sin(yaw[0]) + dy * math.cos(yaw[0])
    print(f"60 % forward, {STICK_HELD_S:g} s: outputs 1-4 {out.astype(int).tolist()}, "
          f"{along:.2f} m forward, {across:+.2f} m across")  # fmt: skip
    assert along > 0.3 and abs(across) < 0.3 * along, (along, across)
    # Release: neutral within 2 control periods of the last RC_CHANNELS that held the stick.
    last_held, released = first_change(gcs.rc, held_ms, lambda ch: ch[1] == 1500)
    neutral = truth_first(truth, last_held, lambda s: s == (1500,) * 4)
    print(f"release: neutral {neutral - last_held} ms after the last RC_CHANNELS with the stick")
    assert neutral - last_held <= 2 * PERIOD_MS, (last_held, released, neutral)


def test_takeover_while_tracking_within_one_period_and_no_resume(
    rig: tuple[Any, DaemonProcess, Gcs, JoystickPlayer], tmp_path: Path
) -> None:
    sim, daemon, gcs, player = rig
    ground = f"udpout:127.0.0.1:{daemon.ground_port}"
    assert run_cli("start", "--connect", ground).returncode == 0
    daemon.wait_mode("tracking", 20.0)
    wait(3.0, gcs)
    player.set(y=-500)  # lateral to port: ArduSub motors 1-4 at 1400, 1600, 1400, 1600
    daemon.wait_mode("manual", 5.0)
    record = daemon.wait_for(lambda e: e.get("event") == "takeover", 5.0, "takeover text")
    assert "pilot took over from tracking" in record["msg"]
    wait(1.0, gcs)
    truth = sim.truth()
    since = gcs.rc[0][0]
    last_without, first_with = first_change(gcs.rc, since, lambda ch: ch[2] == 1400)
    stick = (1400, 1600, 1400, 1600)
    follows = truth_first(truth, last_without, lambda s: s == stick)
    # The first RC_CHANNELS with the stick is answered by the stick's override at once: the
    # SITL's next 0.1 s step (real time) runs on it, one period after that RC_CHANNELS.
    print(f"takeover: the stick's outputs {follows - first_with} ms after the first "
          f"RC_CHANNELS with it, {follows - last_without} ms after the last without")  # fmt: skip
    assert follows - first_with <= PERIOD_MS, (first_with, follows)
    steps = read_csv_columns(tmp_path / "steps.csv")
    last_step = int(steps["time_boot_ms"][-1])
    player.centre()
    wait(5.0, gcs)
    steps = read_csv_columns(tmp_path / "steps.csv")
    assert int(steps["time_boot_ms"][-1]) == last_step  # tracking never resumed by itself
    status = json.loads(run_cli("status", "--connect", ground, "--json").stdout)
    assert status["mode"] == "manual" and status["values"]["pilot"] == 1.0
    assert "pilot=seen" in status["summary"]


def test_rc_channels_lost_while_manual_is_neutral_within_the_stale_periods(
    rig: tuple[Any, DaemonProcess, Gcs, JoystickPlayer],
) -> None:
    sim, daemon, gcs, player = rig
    arm(gcs, daemon)
    player.set(r=400)
    daemon.wait_mode("manual", 10.0)
    wait(1.5, gcs)
    gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(mav.MAVLINK_MSG_ID_RC_CHANNELS), -1)
    record = daemon.wait_for(
        lambda e: "pilot input stale" in str(e.get("msg", "")), 5.0, "stale pilot input"
    )
    assert record["event"] == "mode"
    wait(0.5, gcs)
    truth = sim.truth()
    stale_periods = 5  # configs/service.yaml, safety.stale_periods
    # The last RC_CHANNELS before the stream stopped; the stream is lost a period after it.
    rc_times = [t for t, *_ in gcs.rc]
    gaps = np.diff(rc_times)
    last = rc_times[int(np.argmax(gaps))] if gaps.max() > 3 * PERIOD_MS else rc_times[-1]
    neutral = truth_first(truth, last, lambda s: s == (1500,) * 4)
    print(f"RC_CHANNELS lost: neutral {neutral - last - PERIOD_MS} ms after the loss")
    assert neutral - (last + PERIOD_MS) <= stale_periods * PERIOD_MS, (last, neutral)


def test_hold_here_after_manual_keeps_the_pose_within_5_mm(
    rig: tuple[Any, DaemonProcess, Gcs, JoystickPlayer], tmp_path: Path
) -> None:
    sim, daemon, gcs, player = rig
    ground = f"udpout:127.0.0.1:{daemon.ground_port}"
    arm(gcs, daemon)
    player.set(x=500, r=200)
    daemon.wait_mode("manual", 10.0)
    wait(3.0, gcs)
    player.centre()
    wait(0.3, gcs)
    held = run_cli("hold", "--here", "--connect", ground)
    assert held.returncode == 0, held.stderr
    daemon.wait_mode("holding", 5.0)
    wait(21.0, gcs)
    steps = read_csv_columns(tmp_path / "steps.csv")
    truth = sim.truth()
    ref = np.array([steps[k][-1] for k in ("ref_x_m", "ref_y_m", "ref_yaw_rad")])
    t0 = int(steps["time_boot_ms"][0])
    # The pose of the moment: where the vehicle was in the half second before the first hold
    # step (the command's estimate of a coasting vehicle), to 3 cm.
    near = (truth["time_boot_ms"] >= t0 - 500) & (truth["time_boot_ms"] <= t0)
    gap = np.hypot(truth["x_m"][near] - ref[0], truth["y_m"][near] - ref[1]).min()
    assert gap < 0.03, gap
    sel = (truth["time_boot_ms"] >= t0 + round(HOLD_FROM_S * 1e3)) & (
        truth["time_boot_ms"] <= t0 + round(HOLD_TO_S * 1e3)
    )
    err = np.hypot(truth["x_m"][sel] - ref[0], truth["y_m"][sel] - ref[1])
    rms = float(np.sqrt(np.mean(err**2)))
    window = f"[{HOLD_FROM_S:g}, {HOLD_TO_S:g}] s"
    print(f"hold here after manual: position error RMS {rms * 1000:.2f} mm over {window}")
    assert sel.sum() > 50 and rms <= 0.005


def test_restore_after_a_daemon_crash_gives_the_joystick_ardusubs_mixer_again(
    tmp_path: Path,
) -> None:
    with sitl_process(tmp_path, ekf_delay_s=0.5, lockstep=False) as sim:
        setup = {"set_params": True, "allow_reboot": True, "rc_override_time_s": 1.0}
        cfg = service_config(tmp_path, sim.port, setup=setup)
        gcs = Gcs(sim.port)
        player = JoystickPlayer("127.0.0.1", sim.port, rate_hz=20.0)
        try:
            with daemon_process(cfg) as daemon:
                daemon.wait_for(lambda e: e.get("event") == "vehicle_ready", 60.0, "set-up")
                record = json.loads((tmp_path / "ardusub-outputs.json").read_text())
                assert record == {
                    "autopilot": [1, 1],
                    "functions": {f"SERVO{n}_FUNCTION": 32 + n for n in range(1, 5)},
                }
                daemon.proc.kill()  # a crash: no neutral, no release
                daemon.proc.wait(5.0)
            autopilot = f"udpout:127.0.0.1:{sim.port}"
            gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            player.set(x=600)
            wait(2.0, gcs)
            truth = sim.truth()
            assert servo(truth)[-1].tolist() == [0, 0, 0, 0]  # passthrough: no thrust at all
            refused = run_cli("restore", "--connect", autopilot, "--config", str(cfg))
            assert refused.returncode == 3 and "armed" in refused.stderr, refused.stderr
            gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0)
            wait(1.0, gcs)
            done = run_cli("restore", "--connect", autopilot, "--config", str(cfg))
            assert done.returncode == 0, done.stderr
            assert "SERVO1_FUNCTION = 33" in done.stdout and "rebooting" in done.stdout
            wait(1.0, gcs)
            gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            wait(1.5, gcs)
            out = servo(sim.truth())[-1].tolist()
            print(f"after restore, 60 % forward: outputs 1-4 {out}")
            assert out == list(ARDUSUB_60_FORWARD)
        finally:
            player.close()
            gcs.close()


def test_a_joystick_button_mapped_to_poshold_engages_hold_here(
    rig: tuple[Any, DaemonProcess, Gcs, JoystickPlayer],
) -> None:
    _, daemon, gcs, player = rig
    arm(gcs, daemon)
    player.set(y=400)
    daemon.wait_mode("manual", 10.0)
    wait(1.0, gcs)
    player.set(y=0, buttons=1 << ENGAGE_BUTTON)
    record = daemon.wait_mode("holding", 5.0)
    assert "hold here" in record["msg"]
    player.set(buttons=0)
    # The daemon asks for its set-up mode (ALT_HOLD, 2) again: ArduSub holds depth.
    daemon.wait_for(lambda e: e.get("msg") == "autopilot mode 2", 5.0, "ALT_HOLD again")
    wait(2.0, gcs)
    status = json.loads(run_cli("status", "--connect", f"udpout:127.0.0.1:{daemon.ground_port}",
                                "--json").stdout)  # fmt: skip
    assert status["mode"] == "holding"


def test_the_web_page_shows_manual_and_pilot_input_and_offers_hold_here_and_restore(
    tmp_path: Path,
) -> None:
    with web_stack(tmp_path / "stack") as stack:
        stack.daemon.wait_for(lambda e: e.get("event") == "vehicle_ready", 30.0, "ready")
        gcs = Gcs(stack.sitl.port)
        try:
            with JoystickPlayer("127.0.0.1", stack.sitl.port) as player:
                arm(gcs, stack.daemon)
                player.set(x=400)
                stack.daemon.wait_mode("manual", 10.0)
                wait(2.5, gcs)
                status, state = stack.http("GET", "api/state")
                assert status == 200 and state["mode"] == "manual"
                assert state["values"]["pilot"] == 1.0
                player.centre()
                wait(0.5, gcs)
                status, answer = stack.http("POST", "api/command/hold-here", token=stack.token)
                assert status == 200 and answer == {"ok": True, "text": "hold-here: accepted"}
                stack.daemon.wait_mode("holding", 5.0)
                # No record (passthrough was set before the daemon came): refused, saying why.
                status, answer = stack.http("POST", "api/restore", token=stack.token)
                assert status == 200 and not answer["ok"]
                assert "ardusub-outputs.json" in answer["text"], answer
        finally:
            gcs.close()
