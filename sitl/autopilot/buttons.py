"""Joystick buttons as ArduSub handles them (`Sub::handle_jsbutton_press`, AP_JSButton).

MANUAL_CONTROL's `buttons` is a bit mask; a button acts when it goes down (not while held).
BTNn_FUNCTION (n = 0..15) says what it does; emulated here are the arming and flight-mode
functions, the ones whose effect the HEARTBEAT shows every component (a companion included).
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Final

from pymavlink.dialects.v20.ardupilotmega import MAVLink_message as Message

from sitl.autopilot.modes import MODES, Modes
from sitl.autopilot.params import Parameters

NUM_BUTTONS: Final = 16
K_ARM_TOGGLE, K_ARM, K_DISARM = 2, 3, 4
# AP_JSButton's k_mode_* functions and the mode each selects.
MODE_FUNCTIONS: Final = MappingProxyType(
    {
        5: MODES["MANUAL"],
        6: MODES["STABILIZE"],
        7: MODES["ALT_HOLD"],
        8: MODES["POSHOLD"],
        9: MODES["AUTO"],
        10: MODES["CIRCLE"],
        11: MODES["GUIDED"],
        12: MODES["ACRO"],
        13: MODES["SURFTRAK"],
    }
)


class Buttons:
    """The buttons held at the last MANUAL_CONTROL, and what a press does."""

    def __init__(self, params: Parameters, modes: Modes) -> None:
        self._params = params
        self._modes = modes
        self._held = 0

    def update(self, buttons: int, now_us: int) -> list[Message]:
        pressed = buttons & ~self._held
        self._held = buttons
        out: list[Message] = []
        for n in range(NUM_BUTTONS):
            if pressed & (1 << n):
                out += self._press(int(self._params[f"BTN{n}_FUNCTION"]), now_us)
        return out

    def _press(self, function: int, now_us: int) -> list[Message]:
        modes = self._modes
        if function == K_ARM or (function == K_ARM_TOGGLE and not modes.armed):
            return modes.arm(now_us, force=False)[1]
        if function == K_DISARM or (function == K_ARM_TOGGLE and modes.armed):
            return modes.disarm()
        mode = MODE_FUNCTIONS.get(function)
        if mode is not None:
            return modes.set_mode(mode, now_us)[1]
        return []
