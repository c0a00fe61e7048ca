"""Manual flight through the daemon, and the pilot's takeover.

With the horizontal thrusters in passthrough (SERVO1-4_FUNCTION = RCIN11-14) ArduSub's mixer
no longer drives them: the pilot's forward, lateral and yaw sticks would move nothing. ArduSub
reports the sticks in RC_CHANNELS (channel 4 yaw, 5 forward, 6 lateral, each
1500 + 0.4 x gain x stick with the stick in -1000..1000), so the daemon flies the four
horizontal thrusters for the pilot:

- `StickMixer` is ArduSub's vectored mixing done with the daemon's own allocation: each pilot
  axis is the RC input normalised as ArduSub normalises it ((pwm - 1500) / 400), each
  thruster's factor on an axis the sign and share of its column of B_h (paper, after eq. 5)
  on that axis, the horizontal group scaled into [-1, 1] keeping its direction, and the pulse
  1500 + 400 x direction x command, as AP_Motors6DOF drives a motor.
- `PilotInput` follows the RC_CHANNELS stream: the axes, when they last came, and the stick
  deflection (0..1) the gain read from the autopilot (JS_GAIN_DEFAULT) gives back.
- `Manual` is the core's part: idle with a stick beyond `manual.dead_band` -> mode manual;
  tracking, holding or identifying with one -> mode manual at once (a STATUSTEXT says so),
  never back by itself. In manual, each RC_CHANNELS gives one override (neutral within the
  dead band or disarmed); no RC_CHANNELS for `safety.stale_periods` periods stops (neutral,
  release). "Hold here" holds the present pose.
Vertical, roll and pitch stay ArduSub's (channels 1-3 are never overridden here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.control.model import ThrusterGeometry
from rov_companion.control.thrusters import PWM_NEUTRAL_US, ThrusterOutput
from rov_companion.daemon.config import ARDUSUB_MODES
from rov_companion.daemon.modes import Modes
from rov_companion.daemon.outputs import CoreOutput, neutral_pwm
from rov_companion.daemon.safety import Safety
from rov_companion.daemon.state import ApplySession, CoreState
from rov_companion.ground.protocol import Mode
from rov_companion.mavlink.link import MavMessage
from rov_companion.mavlink.session_types import JS_GAIN_PARAM, Severity
from rov_companion.trajectory.base import at_rest

# ArduSub's pilot channels (RCMAP defaults) and the half range of a normalised input [us].
YAW_CHANNEL, FORWARD_CHANNEL, LATERAL_CHANNEL = 4, 5, 6
PWM_HALF_RANGE_US = 400.0
# Sub::transform_manual_control_to_rc_override: 1500 + RPY_SCALE x gain x stick (-1000..1000).
RPY_SCALE_US = 0.4 * 1000.0
DEFAULT_JS_GAIN = 0.5


@dataclass(frozen=True)
class PilotAxes:
    """The pilot's horizontal axes as ArduSub's mixer takes them, each in [-1, 1]: forward
    (surge, body x), lateral (sway, body y, to starboard), yaw (clockwise seen from above)."""

    forward: float = 0.0
    lateral: float = 0.0
    yaw: float = 0.0

    def as_array(self) -> np.ndarray:
        """[surge, sway, yaw], the order of B_h's rows."""
        return np.array([self.forward, self.lateral, self.yaw], dtype=float)


def _normalised(pwm_us: int) -> float:
    """RC input -> [-1, 1] as ArduSub's norm_input; 0 (no input) and UINT16_MAX are neutral."""
    if pwm_us <= 0 or pwm_us >= 65535:
        return 0.0
    return max(-1.0, min(1.0, (pwm_us - PWM_NEUTRAL_US) / PWM_HALF_RANGE_US))


def axes_of(msg: MavMessage) -> PilotAxes:
    """The pilot's axes in an RC_CHANNELS message (channels 5, 6, 4)."""
    return PilotAxes(
        forward=_normalised(int(msg.chan5_raw)),
        lateral=_normalised(int(msg.chan6_raw)),
        yaw=_normalised(int(msg.chan4_raw)),
    )


def stick_deflection(axes: PilotAxes, gain: float) -> float:
    """The largest stick deflection (0..1 of full stick) that gives `axes` at joystick `gain`."""
    largest_us = PWM_HALF_RANGE_US * float(np.max(np.abs(axes.as_array())))
    return largest_us / (RPY_SCALE_US * gain)


class StickMixer:
    """The pilot's axes -> {rc_channel: pwm_us} for the horizontal thrusters (module docstring).

    factors[axis, i]: thruster i's share of `axis` (B_h's row scaled so its largest entry is
    +-1); for the BlueROV2's vectored frame these are AP_Motors6DOF's +-1 factors.
    """

    def __init__(self, geometry: ThrusterGeometry, outputs: tuple[ThrusterOutput, ...]) -> None:
        B = geometry.B_h()
        if B.shape[1] != len(outputs):
            raise ValueError(f"{B.shape[1]} thrusters in the geometry, {len(outputs)} outputs")
        peaks = np.max(np.abs(B), axis=1, keepdims=True)
        if np.any(peaks <= 0.0):
            raise ValueError("a horizontal axis no thruster acts on: no manual mixing")
        self.factors = B / peaks
        self._outputs = outputs

    def commands(self, axes: PilotAxes) -> np.ndarray:
        """Per-thruster command in [-1, 1] (the model's force direction), group-scaled."""
        t: np.ndarray = self.factors.T @ axes.as_array()
        peak = float(np.max(np.abs(t)))
        return t / peak if peak > 1.0 else t

    def pwm(self, axes: PilotAxes) -> dict[int, int]:
        """{rc_channel: pwm_us}: 1500 + 400 x direction x command, per output."""
        return {
            o.rc_channel: round(PWM_NEUTRAL_US + PWM_HALF_RANGE_US * o.direction * c)
            for o, c in zip(self._outputs, self.commands(axes), strict=True)
        }


class PilotInput:
    """What the RC_CHANNELS stream says of the pilot: the axes, when, the stick deflection."""

    def __init__(self) -> None:
        self.axes = PilotAxes()
        self.last_s: float | None = None
        self.gain = DEFAULT_JS_GAIN

    def update(self, msg: MavMessage, now_s: float) -> PilotAxes:
        self.axes = axes_of(msg)
        self.last_s = now_s
        return self.axes

    def deflection(self) -> float:
        return stick_deflection(self.axes, self.gain)

    def fresh(self, now_s: float, limit_s: float) -> bool:
        return self.last_s is not None and now_s - self.last_s <= limit_s


class Manual:
    """The core's manual-flight part: pilot input, takeover, manual overrides, hold here."""

    def __init__(
        self, s: CoreState, modes: Modes, safety: Safety, apply_session: ApplySession
    ) -> None:
        self.s = s
        self._apply_session = apply_session
        self.modes = modes
        self.safety = safety
        c = s.config
        self.mixer = StickMixer(c.vehicle.controller.geometry, s.outputs)
        self.pilot = PilotInput()
        self._dead_band = c.manual.dead_band
        # No RC_CHANNELS this long [s]: the sticks are lost (safety.stale_periods periods).
        self._stale_s = c.safety.stale_periods * c.loop.period_s

    @property
    def pilot_seen(self) -> bool:
        """RC_CHANNELS has come within the stale limit (telemetry `pilot`)."""
        return self.pilot.fresh(self.s.now_s, self._stale_s)

    def on_rc_channels(self, msg: MavMessage, now_s: float, out: CoreOutput) -> None:
        """One RC_CHANNELS from the autopilot: takeover, entering manual, one override."""
        s = self.s
        if not s.config.manual.enabled:
            return
        gain = s.session.found.get(JS_GAIN_PARAM)
        if gain is not None and math.isfinite(gain) and gain > 0.0:
            self.pilot.gain = gain
        self.pilot.update(msg, now_s)
        moved = self.pilot.deflection() > self._dead_band
        if moved and (s.active or s.mode is Mode.IDLE) and s.start_deadline_s is None:
            self._take_over(out)
        if s.mode is Mode.MANUAL:
            self._fly(out)

    def _take_over(self, out: CoreOutput) -> None:
        s = self.s
        was = s.mode
        a = self.pilot.axes
        sticks = f"forward {a.forward:+.2f}, lateral {a.lateral:+.2f}, yaw {a.yaw:+.2f}"
        self._warn_held_sticks(out)
        if was is Mode.IDLE:
            if not s.session.ready:
                return
            s.set_mode(out, Mode.MANUAL, f"pilot input ({sticks})")
            return
        self.modes.end_identify(out)
        s.link_return = None
        s.active_traj = None if was is Mode.IDENTIFYING else s.active_traj
        s.say(
            out,
            Severity.WARNING,
            "takeover",
            f"pilot took over from {was.name.lower()} ({sticks}): manual until engaged again",
        )
        s.set_mode(out, Mode.MANUAL, f"pilot took over from {was.name.lower()}")

    def _warn_held_sticks(self, out: CoreOutput) -> None:
        """RC_OVERRIDE_TIME -1: ArduSub keeps a lost joystick's last sticks, and the daemon's
        own overrides keep its pilot-input failsafe from acting; say so on each entry."""
        s = self.s
        if s.session.found.get("RC_OVERRIDE_TIME", 0.0) < 0.0:
            s.say(out, Severity.WARNING, "manual_hazard",
                  "RC_OVERRIDE_TIME is -1: if the joystick is lost, its last sticks stay in "
                  "RC_CHANNELS and are flown; stop with rov-companion stop")  # fmt: skip

    def _fly(self, out: CoreOutput) -> None:
        s = self.s
        if not s.session.armed or self.pilot.deflection() <= self._dead_band:
            s.send_override(out, neutral_pwm(s.channels))
            return
        s.send_override(out, self.mixer.pwm(self.pilot.axes))

    def tick(self, now_s: float, out: CoreOutput) -> None:
        """In manual: no RC_CHANNELS for the stale limit -> stop (neutral, then release)."""
        s = self.s
        if s.mode is not Mode.MANUAL or self.pilot.fresh(now_s, self._stale_s):
            return
        last = self.pilot.last_s
        age = "never" if last is None else f"{now_s - last:.2f} s ago"
        self.safety.begin_stop(out, f"pilot input stale: last RC_CHANNELS {age}", now_s, fault=True)

    def on_autopilot_mode(self, custom_mode: int, now_s: float, out: CoreOutput) -> None:
        """The autopilot entered `custom_mode`: the engage button (`manual.engage_mode`)
        pressed while manual or idle -> hold here, and the set-up's mode again."""
        s = self.s
        m = s.config.manual
        if m.engage_mode is None or custom_mode != ARDUSUB_MODES[m.engage_mode]:
            return
        if s.mode not in (Mode.MANUAL, Mode.IDLE):
            return
        result, text = self.hold_here(out, now_s)
        if result != mav.MAV_RESULT_ACCEPTED:
            s.say(out, Severity.WARNING, "engage_refused", f"hold here (button) refused: {text}")
        back = s.config.setup.mode_on_start
        if back is not None:
            self._apply_session(s.session.request_mode(ARDUSUB_MODES[back], now_s), out)

    def hold_here(self, out: CoreOutput, now_s: float) -> tuple[int, str]:
        """Hold the present pose (from idle, manual, tracking or holding)."""
        s = self.s
        if s.mode in (Mode.STOPPING, Mode.IDENTIFYING):
            return mav.MAV_RESULT_TEMPORARILY_REJECTED, s.mode.name.lower()
        if not s.session.ready:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED, s.session.refusal or "vehicle not ready"
        if not s.session.armed:
            return mav.MAV_RESULT_DENIED, "autopilot not armed"
        t_ms = s.session.last_time_boot_ms
        est = s.estimator.estimate(t_ms) if t_ms is not None else None
        if est is None or not est.valid or not np.all(np.isfinite(est.eta)):
            return mav.MAV_RESULT_TEMPORARILY_REJECTED, "no fresh state estimate"
        x, y, yaw = (float(v) for v in est.eta)
        self.modes.hold_at(
            out,
            at_rest(est.eta),
            f"hold here: x {x:.2f} m, y {y:.2f} m, yaw {math.degrees(yaw):.0f} deg",
        )
        return mav.MAV_RESULT_ACCEPTED, "holding here"
