"""Manual flight through the daemon (`rov_companion.daemon.manual`): the stick mixer against
the SITL's ArduSub mixer (AP_Motors6DOF's vectored factors, written apart from the daemon's
model), the dead band, and the takeover rules in the core, closed on a scripted ArduSub that
streams RC_CHANNELS once a period.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
import yaml
from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.control.thrusters import PWM_NEUTRAL_US
from rov_companion.daemon.manual import PilotAxes, StickMixer, axes_of, stick_deflection
from rov_companion.ground.joystick import Sticks, manual_control
from rov_companion.ground.protocol import CMD_HOLD, CMD_START, CMD_STOP, HOLD_HERE, Mode
from sitl.autopilot.modes import MODES
from tests.unit.test_autopilot import Bench
from tests.unit.test_service_core import NEUTRAL, Loop, service_config
from tests.unit.test_service_core import initial_trajectory as initial

REPO = Path(__file__).resolve().parents[2]
STICKS = (-1000, -600, -250, 0, 300, 1000)


def mixer_and_outputs(vehicle: str) -> tuple[StickMixer, dict[int, int]]:
    """The daemon's mixer for a shipped vehicle file, and {rc_channel: servo_output}."""
    data = yaml.safe_load((REPO / "configs" / "vehicles" / f"{vehicle}.yaml").read_text())
    config = service_config(vehicle=data)
    outputs = config.vehicle.thrusters.outputs
    return (
        StickMixer(config.vehicle.controller.geometry, config.outputs),
        {o.rc_channel: o.servo_output for o in outputs},
    )


@pytest.mark.parametrize("vehicle", ["paper", "bluerov2"])
@pytest.mark.parametrize(("x", "y", "r"), list(itertools.product(STICKS, repeat=3))[::7])
def test_the_daemon_mixer_drives_each_output_as_the_sitls_ardusub_mixer(
    x: int, y: int, r: int, vehicle: str
) -> None:
    mixer, servo_of = mixer_and_outputs(vehicle)
    b = Bench()
    b.arm()
    b.command(mav.MAV_CMD_DO_SET_MODE, 1, MODES["MANUAL"])
    b.send(manual_control(Sticks(x=x, y=y, r=r)))
    expected = b.outputs()
    rc = {ch: b.ap.rc_in_us(ch, b.now_us) for ch in (4, 5, 6)}
    axes = PilotAxes(*((rc[ch] - 1500) / 400 for ch in (5, 6, 4)))
    got = mixer.pwm(axes)
    for channel, pwm in got.items():
        ardusub = expected[servo_of[channel] - 1]
        # Within 5 % of the 400 us half range per thruster (the bound); +-1 us seen.
        assert abs(pwm - ardusub) <= 0.05 * 400, (channel, pwm, ardusub)
        assert abs(pwm - ardusub) <= 1


def test_60_percent_forward_gives_the_pattern_seen_on_ardusub() -> None:
    mixer, servo_of = mixer_and_outputs("paper")
    got = mixer.pwm(PilotAxes(forward=0.3))
    by_output = {servo_of[ch]: pwm for ch, pwm in got.items()}
    assert [by_output[n] for n in (1, 2, 3, 4)] == [1380, 1380, 1620, 1620]


def test_dead_band_is_in_stick_deflection_at_the_joystick_gain() -> None:
    assert stick_deflection(PilotAxes(forward=0.3), 0.5) == pytest.approx(0.6, abs=1e-12)
    assert stick_deflection(PilotAxes(yaw=-0.025), 0.5) == pytest.approx(0.05, abs=1e-12)
    assert stick_deflection(PilotAxes(lateral=0.3), 1.0) == pytest.approx(0.3, abs=1e-12)
    rc = mav.MAVLink_rc_channels_message(0, 16, 1500, 1500, 1500, 0, 1620, 65535, *[0] * 12, 0)
    assert axes_of(rc) == PilotAxes(forward=0.3, lateral=0.0, yaw=0.0)  # 0 / 65535: no input


class PilotLoop(Loop):
    """`Loop` whose ArduSub also streams RC_CHANNELS every period, with `sticks` (ch 4-6)."""

    def __init__(self, **sections: object) -> None:
        config = service_config(**sections)
        super().__init__(config, initial(config))
        self.rc_stream = True
        self.sticks_us = (PWM_NEUTRAL_US,) * 3  # yaw, forward, lateral

    def stick(self, forward: float = 0.0, lateral: float = 0.0, yaw: float = 0.0) -> None:
        """Stick deflections in -1..1 at gain 0.5 (1500 + 200 x deflection)."""
        self.sticks_us = tuple(round(1500 + 200 * v) for v in (yaw, forward, lateral))

    def arm(self) -> None:
        """The pilot arms (from the ground station); the daemon hears it in the heartbeat."""
        self.ardusub.armed = True
        self.until(lambda: self.core.session.armed, 2.0, "armed")

    def fly_manual_then_centre(self) -> None:
        """Ready and armed, 60 % forward stick for 0.3 s (manual), then the sticks centred."""
        self.ready()
        self.arm()
        self.stick(forward=0.6)
        self.run(0.3)
        self.stick()

    def _vehicle_period(self) -> None:
        super()._vehicle_period()
        if self.rc_stream:
            a = self.ardusub
            yaw, fwd, lat = self.sticks_us
            rc = mav.MAVLink_rc_channels_message(
                a.boot_ms, 16, 1500, 1500, 1500, yaw, fwd, lat, *[0] * 12, 0
            )
            self._from_autopilot(a.frame(rc))


def last_override(loop: Loop) -> tuple[int, ...]:
    return loop.overrides()[-1][1]


def test_idle_with_a_stick_flies_manual_and_release_is_neutral_at_once() -> None:
    loop = PilotLoop()
    loop.ready()
    loop.run(0.5)
    assert loop.overrides() == [] and loop.core.mode is Mode.IDLE
    loop.arm()
    loop.stick(forward=0.6)
    loop.run(0.3)
    assert loop.core.mode is Mode.MANUAL
    # Paper numbering -> outputs 1, 2, 4, 3: forward 0.3 -> 1380, 1380, 1620, 1620.
    assert last_override(loop) == (1380, 1380, 1620, 1620)
    loop.stick()
    n = len(loop.overrides())
    loop.run(0.1)  # one period: the next RC_CHANNELS
    assert loop.overrides()[n][1] == NEUTRAL
    loop.run(2.0)
    assert loop.core.mode is Mode.MANUAL and last_override(loop) == NEUTRAL


def test_a_stick_inside_the_dead_band_does_nothing_and_disarmed_is_neutral() -> None:
    loop = PilotLoop()
    loop.ready()
    loop.stick(forward=0.08)
    loop.run(0.5)
    assert loop.core.mode is Mode.IDLE and loop.overrides() == []
    loop.stick(forward=0.5)  # disarmed: as ArduSub's mixer, nothing moves
    loop.run(0.3)
    assert loop.core.mode is Mode.MANUAL and last_override(loop) == NEUTRAL


def test_takeover_while_tracking_is_immediate_and_never_resumes_by_itself() -> None:
    loop = PilotLoop()
    loop.tracking(2.0)
    loop.stick(lateral=-0.5)
    n = len(loop.overrides())
    loop.run(0.1)  # one control period
    assert loop.core.mode is Mode.MANUAL
    texts = [str(m.text) for _, m in loop.to_autopilot if m.get_type() == "STATUSTEXT"]
    assert any(t.startswith("pilot took over from tracking") for t in texts)
    # The period's control step (sent before the RC_CHANNELS), then the stick's override:
    # lateral to port on ArduSub motors 1-4 is 1400, 1600, 1400, 1600; the daemon's channels
    # are outputs 1, 2, 4, 3.
    after = [p for _, p in loop.overrides(0)[n:]]
    assert len(after) == 2 and after[-1] == (1400, 1600, 1600, 1400)
    loop.stick()
    loop.run(5.0)
    assert loop.core.mode is Mode.MANUAL and last_override(loop) == NEUTRAL
    assert loop.steps[-1].time_boot_ms < loop.ardusub.boot_ms - 4000  # no control step since


@pytest.mark.parametrize("mode", ["holding", "identifying"])
def test_takeover_from_holding_and_identifying(mode: str, tmp_path: object) -> None:
    loop = PilotLoop(identify={"output": "/tmp/never-written.yaml", "duration_s": 60.0})
    loop.tracking(1.0)
    if mode == "holding":
        assert loop.command(CMD_HOLD)[0] == mav.MAV_RESULT_ACCEPTED
    else:
        loop.command(CMD_STOP)
        loop.until(lambda: loop.core.mode is Mode.IDLE, 3.0, "idle")
        assert loop.command(mav.MAV_CMD_USER_1)[0] == mav.MAV_RESULT_ACCEPTED
        loop.until(lambda: loop.core.mode is Mode.IDENTIFYING, 3.0, "identifying")
    loop.run(0.5)
    loop.stick(yaw=0.4)
    loop.run(0.1)
    assert loop.core.mode is Mode.MANUAL
    assert loop.core.fit_job is None  # an identification cut short is not fitted


def test_hold_here_holds_the_present_pose_and_start_engages_again() -> None:
    loop = PilotLoop()
    loop.fly_manual_then_centre()
    loop.run(0.2)
    result, _ = loop.command(CMD_HOLD, HOLD_HERE)
    assert result == mav.MAV_RESULT_ACCEPTED and loop.core.mode is Mode.HOLDING
    loop.run(1.0)
    # The scripted ArduSub sits at (0.2, -0.5), yaw 0.17 rad: that pose is held.
    ref = loop.steps[-1].reference.eta
    assert ref == pytest.approx([0.2, -0.5, 0.17], abs=1e-6)
    assert loop.command(CMD_START)[0] == mav.MAV_RESULT_ACCEPTED
    loop.run(0.3)
    assert loop.core.mode is Mode.TRACKING


def test_hold_here_is_refused_disarmed_and_without_a_state() -> None:
    loop = PilotLoop()
    loop.ready()
    assert loop.command(CMD_HOLD, HOLD_HERE) == (
        mav.MAV_RESULT_DENIED,
        ["command 193 refused: autopilot not armed"],
    )


def test_stale_rc_channels_while_manual_stops_within_the_stale_limit() -> None:
    loop = PilotLoop()
    loop.ready()
    loop.arm()
    loop.stick(forward=0.6)
    loop.run(0.3)
    assert loop.core.mode is Mode.MANUAL
    loop.rc_stream = False
    lost_s = loop.now_s
    loop.until(lambda: loop.core.mode is Mode.STOPPING, 2.0, "stop")
    limit_s = loop.core.config.safety.stale_periods * loop.core.config.loop.period_s
    # Within the stale limit of the last RC_CHANNELS (plus a period and a tick of phase).
    assert loop.now_s - lost_s <= limit_s + 0.1 + 0.02 + 1e-9
    assert last_override(loop) == NEUTRAL
    assert "pilot input stale" in loop.stop_text()
    loop.until(lambda: loop.core.mode is Mode.IDLE, 2.0, "idle")


def test_manual_off_leaves_the_sticks_alone() -> None:
    loop = PilotLoop(manual={"enabled": False})
    loop.tracking(1.0)
    loop.stick(forward=1.0)
    loop.run(0.5)
    assert loop.core.mode is Mode.TRACKING


def test_status_and_telemetry_say_whether_pilot_input_is_seen() -> None:
    loop = PilotLoop()
    loop.ready()
    assert loop.core.telemetry_values(loop.now_s)["pilot"] == 1.0
    assert "pilot=seen" in loop.core.status_text()
    loop.rc_stream = False
    loop.run(1.0)
    assert loop.core.telemetry_values(loop.now_s)["pilot"] == 0.0
    assert "pilot=none" in loop.core.status_text()


def test_the_engage_button_holds_here_and_asks_for_the_set_up_mode_again() -> None:
    loop = PilotLoop()
    loop.fly_manual_then_centre()
    assert loop.core.mode is Mode.MANUAL
    n = len(loop.to_autopilot)
    loop.ardusub.custom_mode = 16  # a button mapped to k_mode_poshold was pressed
    loop.until(lambda: loop.core.mode is Mode.HOLDING, 1.5, "hold here from the button")
    asked = [
        m
        for _, m in loop.to_autopilot[n:]
        if m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_DO_SET_MODE
    ]
    assert asked and asked[0].param2 == 2.0  # ALT_HOLD, setup.mode_on_start
    # Tracking or holding already: the button changes nothing of the daemon's.
    loop.ardusub.custom_mode = 2
    loop.run(1.1)
    loop.ardusub.custom_mode = 16
    loop.run(1.1)
    assert loop.core.mode is Mode.HOLDING


def test_the_engage_button_disarmed_is_refused_with_the_reason() -> None:
    loop = PilotLoop()
    loop.ready()
    loop.ardusub.custom_mode = 16
    loop.run(1.1)
    texts = [str(m.text) for _, m in loop.to_autopilot if m.get_type() == "STATUSTEXT"]
    assert "hold here (button) refused: autopilot not armed" in texts
    assert loop.core.mode is Mode.IDLE


def test_entering_manual_with_overrides_held_forever_warns() -> None:
    loop = PilotLoop()
    loop.ardusub.params["RC_OVERRIDE_TIME"] = -1.0
    loop.ready()
    loop.stick(forward=0.6)
    loop.run(0.3)
    assert loop.core.mode is Mode.MANUAL
    texts = [str(m.text) for _, m in loop.to_autopilot if m.get_type() == "STATUSTEXT"]
    assert any(t.startswith("RC_OVERRIDE_TIME is -1: if the joystick is lost") for t in texts)
