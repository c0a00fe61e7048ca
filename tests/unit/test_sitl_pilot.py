"""The SITL's pilot, as ArduSub 4.7 handles one: MANUAL_CONTROL from the GCS id -> RC channels
1-8 -> RC_CHANNELS and the vectored mixer, against the figures seen on ArduPilot's own ArduSub
SITL (docs: ardusub-mavlink.md, "Pilot input and passthrough"); and the joystick player's
messages.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from rov_companion.ground.joystick import Sticks, manual_control
from sitl.autopilot.modes import MODES
from tests.unit.test_autopilot import Bench, of_type


def forward_60(b: Bench, src: int = 255) -> None:
    b.send(manual_control(Sticks(x=600)), src=src)


def test_60_percent_forward_gives_the_outputs_seen_on_ardusub() -> None:
    b = Bench()
    b.arm()
    b.command(mavlink.MAV_CMD_DO_SET_MODE, 1, MODES["MANUAL"])
    forward_60(b)
    # Seen on ArduSub 4.7.0-dev: 1380, 1380, 1620, 1620 on outputs 1-4 (exact, no tolerance).
    assert b.outputs()[:4] == (1380, 1380, 1620, 1620)
    assert b.outputs()[4:6] == (1500, 1500)
    rc = of_type(b.run(1.1), "RC_CHANNELS")
    assert rc, "RC_CHANNELS is in the default RC_CHAN stream (1 Hz)"
    assert (rc[-1].chan4_raw, rc[-1].chan5_raw, rc[-1].chan6_raw) == (1500, 1620, 1500)


def test_with_passthrough_the_same_stick_moves_no_horizontal_output() -> None:
    b = Bench(SERVO1_FUNCTION=61, SERVO2_FUNCTION=62, SERVO3_FUNCTION=63, SERVO4_FUNCTION=64)
    b.arm()
    forward_60(b)
    # Seen: 0, 0, 0, 0 (no pulse) while RC_CHANNELS still shows the stick.
    assert b.outputs()[:4] == (0, 0, 0, 0)
    assert b.ap.rc_in_us(5, b.now_us) == 1620


def test_sticks_from_another_system_id_are_ignored() -> None:
    b = Bench()
    b.arm()
    forward_60(b, src=7)
    assert b.outputs()[:4] == (1500,) * 4
    assert b.ap.rc_in_us(5, b.now_us) == 0


@pytest.mark.parametrize(
    ("gain", "expected_us"),
    [(0.5, 1620), (1.0, 1740), (0.1, 1560), (2.0, 1740)],  # 0.1 -> JS_GAIN_MIN 0.25, 2 -> MAX 1
)
def test_the_stick_scale_is_the_pilot_gain_within_its_limits(gain: float, expected_us: int) -> None:
    b = Bench(JS_GAIN_DEFAULT=gain)
    forward_60(b)
    assert b.ap.rc_in_us(5, b.now_us) == expected_us


def test_yaw_and_lateral_mix_in_the_vectored_pattern() -> None:
    b = Bench()
    b.arm()
    b.send(manual_control(Sticks(r=500)))
    # Yaw factors (+1, -1, -1, +1): 0.5 gain x 500 -> 100 us -> 0.25 of the 400 us range.
    assert b.outputs()[:4] == (1600, 1400, 1400, 1600)
    b.send(manual_control(Sticks(y=-500)))
    # Lateral factors (+1, -1, +1, -1), stick to port.
    assert b.outputs()[:4] == (1400, 1600, 1400, 1600)


def test_the_stream_stopping_lets_the_pilot_failsafe_neutralise_and_disarm() -> None:
    b = Bench(RC_OVERRIDE_TIME=-1)
    b.arm()
    forward_60(b)
    b.run(2.9)
    assert b.ap.armed and b.outputs()[:4] == (1380, 1380, 1620, 1620)
    b.run(0.3)  # FS_PILOT_TIMEOUT 3 s without MANUAL_CONTROL
    assert not b.ap.armed
    assert b.ap.rc_in_us(5, b.now_us) == 1500


def test_sticks_out_of_range_are_refused_by_the_player() -> None:
    with pytest.raises(ValueError, match="x"):
        Sticks(x=1001)
    with pytest.raises(ValueError, match="z"):
        Sticks(z=-1)
    msg = manual_control(Sticks(x=600, buttons=0b100))
    assert (msg.target, msg.x, msg.y, msg.z, msg.r, msg.buttons) == (1, 600, 0, 500, 0, 4)


def test_a_button_mapped_to_poshold_changes_the_mode_on_the_press_only() -> None:
    b = Bench(ekf_delay_s=0.0, BTN3_FUNCTION=8)  # k_mode_poshold
    b.run(0.1)
    b.send(manual_control(Sticks(buttons=1 << 3)))
    assert b.ap.mode == MODES["POSHOLD"]
    b.command(mavlink.MAV_CMD_DO_SET_MODE, 1, MODES["ALT_HOLD"])
    b.send(manual_control(Sticks(buttons=1 << 3)))  # still held: no new press
    assert b.ap.mode == MODES["ALT_HOLD"]
    b.send(manual_control(Sticks()))
    b.send(manual_control(Sticks(buttons=1 << 3)))
    assert b.ap.mode == MODES["POSHOLD"]
    b.send(manual_control(Sticks(buttons=1 << 5)))  # BTN5 unmapped: nothing
    assert b.ap.mode == MODES["POSHOLD"]


def test_arm_and_disarm_buttons() -> None:
    b = Bench(BTN0_FUNCTION=3, BTN1_FUNCTION=4)
    b.send(manual_control(Sticks(buttons=1)))
    assert b.ap.armed
    b.send(manual_control(Sticks(buttons=2)))
    assert not b.ap.armed
