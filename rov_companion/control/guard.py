"""A guard against a control loop that does not track: pure, one control step at a time.

A controller whose nominal model is far from the vehicle (a real BlueROV2 is several times
lighter in yaw than the paper's 2 kg m^2) can go unstable while every step is "solved": the
feedback-linearization gain is then too high, the thrusters saturate and the commands flip
from one limit to the other every step, with the disturbance estimate D_hat following. Three
symptoms are watched over a sliding window of control steps:

- saturation that costs tracking: at least `saturation_fraction` of the steps of
  `saturation_window_s` had a thruster at a limit of eq. 15 (within 1 % of the thrust range)
  while the position error stayed above `saturation_error_m` and did not shrink over the
  window (a loop that holds a strong current at a thrust limit with a small error, or that
  pulls in a large start error at full thrust, is not flagged);
- a limit cycle: on one channel (a thruster force, or an axis of D_hat), at least
  `alternation_fraction` of the steps of `alternation_window_s` reversed the step-to-step change
  of the one before, each change at least `alternation_thrust_n` (forces) or
  `alternation_d_hat` (D_hat, m/s^2 or rad/s^2) in size: a period-2 oscillation. Sensor noise
  reverses changes too, but by less than these sizes;
- a growing error: the position (or yaw) error is beyond `error_limit_m` (`error_limit_rad`) and
  larger than it was `alternation_window_s` earlier.

`LoopGuard.update(forces_n, d_hat, error)` returns a `Verdict` naming the symptom and its
figures, or None. What the daemon does about it is `GuardConfig.on_detect`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# A thruster within this fraction of the thrust range of a limit counts as saturated.
SATURATION_BAND = 0.01
ADVICE = "the vehicle model is off: identify it (rov-companion identify)"


@dataclass(frozen=True)
class GuardConfig:
    """The `guard` section of the service file (see the module docstring for the symptoms).

    enabled: watch at all; on_detect: `stop` (neutral, then release, as a fault) or `warn`
    (a STATUSTEXT, then watch a fresh window).
    """

    enabled: bool = True
    """Watch the loop at all."""
    on_detect: Literal["stop", "warn"] = "stop"
    """`stop` (neutral, then release, as a fault) or `warn` (a STATUSTEXT, then watch a fresh
    window)."""
    saturation_window_s: float = 5.0
    """Window of the saturation symptom [s]."""
    saturation_fraction: float = 0.9
    """A thruster at a thrust limit on this share of the window's steps..."""
    saturation_error_m: float = 0.1
    """... while the position error stays above this and is not shrinking [m]."""
    alternation_window_s: float = 3.0
    """Window of the limit-cycle symptom [s]."""
    alternation_fraction: float = 0.8
    """A force or D_hat axis reversing its step-to-step change on this share of the window's
    steps..."""
    alternation_thrust_n: float = 10.0
    """... each change of a force at least this [N]."""
    alternation_d_hat: float = 2.0
    """... each change of D_hat at least this [m/s^2 or rad/s^2]."""
    error_limit_m: float = 1.0
    """A position error beyond this and growing is a symptom [m]."""
    error_limit_rad: float = 0.5
    """A yaw error beyond this and growing is a symptom [rad]."""

    def __post_init__(self) -> None:
        for name in ("saturation_window_s", "alternation_window_s"):
            if not 0.2 <= getattr(self, name) <= 60.0:
                raise ValueError(f"{name}: must be in [0.2, 60] s")
        for name in ("saturation_fraction", "alternation_fraction"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: must be in (0, 1]")
        for name in (
            "alternation_thrust_n",
            "alternation_d_hat",
            "saturation_error_m",
            "error_limit_m",
            "error_limit_rad",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: must be > 0")


@dataclass(frozen=True)
class Verdict:
    """What the guard saw: `symptom` (saturation | limit_cycle | growing_error) and a text."""

    symptom: str
    text: str

    @property
    def status_text(self) -> str:
        """The operator's message: starts with "control unstable:", ends with what to do."""
        return f"control unstable: {self.text}; {ADVICE}"


class LoopGuard:
    """Sliding-window detector over control steps taken every `period_s` [s]."""

    def __init__(
        self, config: GuardConfig, *, thrust_min_n: float, thrust_max_n: float, period_s: float
    ) -> None:
        if not thrust_max_n > thrust_min_n:
            raise ValueError("thrust_max_n must be > thrust_min_n")
        self.config = config
        self._period_s = period_s
        band = SATURATION_BAND * (thrust_max_n - thrust_min_n)
        self._low_n, self._high_n = thrust_min_n + band, thrust_max_n - band
        self._n_sat = max(2, round(config.saturation_window_s / period_s))
        self._n_alt = max(3, round(config.alternation_window_s / period_s))
        self.reset()

    def reset(self) -> None:
        """Forget the window (a new start, or after a warning)."""
        self._saturated: deque[bool] = deque(maxlen=self._n_sat)
        self._sat_err_m: deque[float] = deque(maxlen=self._n_sat)
        self._previous: FloatArray | None = None
        self._change: FloatArray | None = None
        # Per channel, whether the step reversed the previous change by a large swing.
        self._reversed: deque[NDArray[np.bool_]] = deque(maxlen=self._n_alt)
        self._pos_err_m: deque[float] = deque(maxlen=self._n_alt + 1)
        self._yaw_err_rad: deque[float] = deque(maxlen=self._n_alt + 1)

    def update(self, forces_n: FloatArray, d_hat: FloatArray, error: FloatArray) -> Verdict | None:
        """One control step: thruster forces [N] (paper order), D_hat (earth frame, eq. 8) and
        the error E = [e; e_v] of eq. 13 (yaw wrapped). A verdict, or None."""
        forces = np.asarray(forces_n, dtype=float)
        signals = np.concatenate([forces, np.asarray(d_hat, dtype=float)])
        if not np.all(np.isfinite(signals)):
            return None
        at_limit = bool(np.any((forces >= self._high_n) | (forces <= self._low_n)))
        pos_err_m = math.hypot(float(error[0]), float(error[1]))
        self._saturated.append(at_limit and pos_err_m > self.config.saturation_error_m)
        self._sat_err_m.append(pos_err_m)
        self._note_reversals(signals, forces.size)
        self._pos_err_m.append(pos_err_m)
        self._yaw_err_rad.append(abs(float(error[2])))
        return self._saturation() or self._limit_cycle(forces.size) or self._growing_error()

    def _note_reversals(self, signals: FloatArray, n_forces: int) -> None:
        if self._previous is None:
            self._previous = signals
            return
        change = signals - self._previous
        self._previous = signals
        if self._change is not None:
            c = self.config
            size = np.full(signals.size, c.alternation_d_hat)
            size[:n_forces] = c.alternation_thrust_n
            swing = np.minimum(np.abs(change), np.abs(self._change))
            self._reversed.append((change * self._change < 0.0) & (swing >= size))
        self._change = change

    def _saturation(self) -> Verdict | None:
        c = self.config
        if len(self._saturated) < self._n_sat:
            return None
        share = sum(self._saturated) / self._n_sat
        if share < c.saturation_fraction or self._sat_err_m[-1] < self._sat_err_m[0]:
            return None
        return Verdict(
            "saturation",
            f"thrust saturated on {share:.0%} of the steps of the last {c.saturation_window_s:g} s "
            f"and the position error not shrinking ({self._sat_err_m[-1]:.2f} m)",
        )

    def _limit_cycle(self, n_forces: int) -> Verdict | None:
        c = self.config
        if len(self._reversed) < self._n_alt:
            return None
        share = np.mean(np.array(self._reversed), axis=0)
        channel = int(np.argmax(share))
        if share[channel] < c.alternation_fraction:
            return None
        names = [f"thruster {i + 1} force" for i in range(n_forces)]
        names += ["D_hat x", "D_hat y", "D_hat yaw"]
        return Verdict(
            "limit_cycle",
            f"{names[channel]} alternating step to step on {share[channel]:.0%} of the steps "
            f"of the last {c.alternation_window_s:g} s (a limit cycle)",
        )

    def _growing_error(self) -> Verdict | None:
        c = self.config
        if len(self._pos_err_m) <= self._n_alt:
            return None
        for name, errs, limit, unit in (
            ("position", self._pos_err_m, c.error_limit_m, "m"),
            ("yaw", self._yaw_err_rad, c.error_limit_rad, "rad"),
        ):
            if errs[-1] > limit and errs[-1] > errs[0]:
                return Verdict(
                    "growing_error",
                    f"{name} error {errs[-1]:.2f} {unit}, beyond {limit:g} {unit} and up from "
                    f"{errs[0]:.2f} {unit} over {c.alternation_window_s:g} s",
                )
        return None
