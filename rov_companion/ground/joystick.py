"""A joystick player: MANUAL_CONTROL as a ground station's joystick sends it.

A ground station (QGroundControl, Cockpit) sends MANUAL_CONTROL from the GCS system id
(ArduSub's MAV_GCS_SYSID, 255 by default) to the autopilot (target system 1) at a steady rate,
with the sticks in -1000..1000 (x forward, y lateral, r yaw) and z the throttle in 0..1000
(500 = no vertical input). `JoystickPlayer` does the same from a background thread over UDP,
so a test or a page's test can hold a stick, let go, press a button or stop the stream.
"""

from __future__ import annotations

import socket
import threading
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import ardupilotmega as mav

STICK_MAX = 1000
THROTTLE_NEUTRAL = 500


@dataclass(frozen=True)
class Sticks:
    """One MANUAL_CONTROL's axes (-1000..1000; z 0..1000, 500 neutral) and buttons (bit n = n)."""

    x: int = 0
    y: int = 0
    z: int = THROTTLE_NEUTRAL
    r: int = 0
    buttons: int = 0

    def __post_init__(self) -> None:
        for name in ("x", "y", "r"):
            if not -STICK_MAX <= getattr(self, name) <= STICK_MAX:
                raise ValueError(f"{name}: must be within -{STICK_MAX}..{STICK_MAX}")
        if not 0 <= self.z <= STICK_MAX:
            raise ValueError(f"z: must be within 0..{STICK_MAX}")
        if not 0 <= self.buttons < 2**16:
            raise ValueError("buttons: a 16-bit mask")


def manual_control(sticks: Sticks, target_system: int = 1) -> mav.MAVLink_manual_control_message:
    """The MANUAL_CONTROL message a ground station sends for `sticks`."""
    return mav.MAVLink_manual_control_message(
        target_system, sticks.x, sticks.y, sticks.z, sticks.r, sticks.buttons
    )


class JoystickPlayer:
    """Sends the present `Sticks` to `host:port` every 1/rate_hz s from system `system_id`.

    `set(...)` changes the sticks, `pause()` stops the stream (a joystick unplugged),
    `resume()` starts it again, `close()` ends the thread and the socket. `sent` counts the
    messages sent.
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        system_id: int = 255,
        component_id: int = mav.MAV_COMP_ID_MISSIONPLANNER,
        rate_hz: float = 20.0,
        target_system: int = 1,
    ) -> None:
        if not rate_hz > 0.0:
            raise ValueError("rate_hz: must be > 0")
        self._address = (host, port)
        self._period_s = 1.0 / rate_hz
        self._target = target_system
        self._codec = mav.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._lock = threading.Lock()
        self._sticks = Sticks()
        self._playing = threading.Event()
        self._playing.set()
        self._closed = threading.Event()
        self.sent = 0
        self._thread = threading.Thread(target=self._run, name="joystick", daemon=True)
        self._thread.start()

    def set(self, **axes: int) -> Sticks:
        """Change some axes (x, y, z, r, buttons); the next message carries them."""
        with self._lock:
            self._sticks = replace(self._sticks, **axes)
            return self._sticks

    def centre(self) -> None:
        """All sticks back to neutral, no button pressed (the stream goes on)."""
        with self._lock:
            self._sticks = Sticks()

    def pause(self) -> None:
        self._playing.clear()

    def resume(self) -> None:
        self._playing.set()

    def _run(self) -> None:
        while not self._closed.wait(self._period_s):
            if not self._playing.is_set():
                continue
            with self._lock:
                sticks = self._sticks
            frame = manual_control(sticks, self._target).pack(self._codec)
            try:
                self._sock.sendto(frame, self._address)
            except OSError:
                continue
            self.sent += 1

    def close(self) -> None:
        self._closed.set()
        self._thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> JoystickPlayer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
