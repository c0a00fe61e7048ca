"""Delay-aware state for the controller: late samples, the forces sent, a prediction to now.

A position sample describes an instant in the past (its time_boot_ms); its age is the vehicle's
present time minus that stamp. Two parts, each on or off (`CompensationParams`), so that the
effect of each can be measured:

- pairing: the disturbance observer (eq. 7-9) runs on the samples' own instants, each update
  integrating eq. 7 with the forces that were in force over the interval it covers (taken from
  the input history), not the force being sent now;
- prediction: the state at the newest sample's instant (`HorizonFilter`, on that delayed
  horizon) is carried forward to the present plus the actuation latency with the
  nominal model of eq. 6 under the forces already sent and D_hat:
  eta_dd = -M_eta^-1 C_eta eta_d + M_eta^-1 B_eta F(t) + D_hat. The yaw and yaw rate are taken
  from the newest attitude when it is newer than the horizon (attitude comes from the IMU).

Times are the vehicle's clock in ms (time_boot_ms); nothing here reads a clock.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rov_companion.control.estimator import (
    AttitudeSample,
    EstimatorParams,
    PositionSample,
    Sample,
    euler_yaw_rate_rad_s,
)
from rov_companion.control.model import HorizontalModel
from rov_companion.control.observer import ObserverParams, StaObserver

FloatArray = NDArray[np.float64]

# Attitude samples wait for a position sample at least as new; after this long they are fused
# anyway (a position stream that stopped must not hold the filter back).
MAX_HOLD_MS = 1000
# Longest prediction step [s]: eq. 6 is integrated in steps no longer than this.
MAX_PREDICTION_STEP_S = 0.1


@dataclass(frozen=True)
class CompensationParams:
    """Which parts of the delay compensation are on, and the actuation latency.

    `actuation_latency_s`: from the override being sent to the thrust it asks for [s]; the state
    is predicted to now plus it; None: measured (the daemon sets it,
    `DelayCompensator.set_actuation_latency_ms`). `history_s`: how far back the input history
    reaches.
    """

    pairing: bool = True
    """Run the observer on each position sample's own instant, with the forces in force then (for a
    late position source)."""
    prediction: bool = True
    """Predict the state from the newest sample to now plus the actuation latency (eq. 6)."""
    actuation_latency_s: float | None = None
    """From an override being sent to its pulses being output [s], overriding the daemon's
    measurement (SERVO_OUTPUT_RAW); null: the measurement."""
    history_s: float = 3.0
    """How far back the history of the forces sent reaches [s]."""

    def __post_init__(self) -> None:
        latency = self.actuation_latency_s
        if latency is not None and not (math.isfinite(latency) and 0.0 <= latency <= 1.0):
            raise ValueError("actuation_latency_s: must be in [0, 1] s or null")
        if not (math.isfinite(self.history_s) and 0.5 <= self.history_s <= 60.0):
            raise ValueError("history_s: must be in [0.5, 60] s")

    @property
    def enabled(self) -> bool:
        return self.pairing or self.prediction

    @property
    def actuation_latency_ms(self) -> int:
        return round((self.actuation_latency_s or 0.0) * 1000.0)


class InputHistory:
    """Forces sent, with the vehicle time from which each is in force (send time + latency)."""

    def __init__(self, history_ms: int) -> None:
        self._history_ms = history_ms
        self._items: deque[tuple[int, FloatArray]] = deque()

    def clear(self) -> None:
        self._items.clear()

    def append(self, from_ms: int, forces_n: FloatArray) -> None:
        while self._items and self._items[-1][0] >= from_ms:
            self._items.pop()
        self._items.append((from_ms, np.array(forces_n, dtype=float)))
        while len(self._items) > 1 and self._items[1][0] < from_ms - self._history_ms:
            self._items.popleft()

    def segments(self, t0_ms: int, t1_ms: int) -> list[tuple[int, int, FloatArray]]:
        """(start, end, forces) pieces covering [t0, t1]; zero force before the first entry."""
        out: list[tuple[int, int, FloatArray]] = []
        if t1_ms <= t0_ms:
            return out
        start, forces = t0_ms, np.zeros(4)
        for from_ms, f in self._items:
            if from_ms <= t0_ms:
                forces = f
                continue
            if from_ms >= t1_ms:
                break
            out.append((start, from_ms, forces))
            start, forces = from_ms, f
        out.append((start, t1_ms, forces))
        return out


@dataclass(frozen=True)
class CompensatedState:
    """The state for the controller at `time_ms` and how it was made.

    `d_hat` is the paired observer's estimate (None without pairing); `horizon_ms` the instant
    of the newest fused sample (-1: none), `age_ms` the delay bridged by the prediction.
    """

    time_ms: int
    eta: FloatArray
    eta_dot: FloatArray
    d_hat: FloatArray | None
    horizon_ms: int
    age_ms: int


class HorizonFilter:
    """The state at the newest position sample's instant (the delayed horizon).

    Position and velocity: a constant-velocity Kalman filter per horizontal axis with the
    estimator's noise model (`EstimatorParams`), updated with each position sample at its own
    instant. Yaw and yaw rate at that instant: the attitude samples, unwrapped and
    interpolated (they are on time, so the instant is normally inside their history).
    """

    def __init__(self, params: EstimatorParams) -> None:
        self._q = params.accel_std_m_s2**2
        self._rp, self._rv = params.pos_std_m**2, params.vel_std_m_s**2
        self._x = [[0.0, 0.0], [0.0, 0.0]]  # per axis: [p, v]
        self._P = [[self._rp, 0.0, self._rv] for _ in range(2)]
        self.time_ms: int | None = None
        self._attitude: deque[tuple[int, float, float]] = deque()

    def add_attitude(self, s: AttitudeSample) -> None:
        rate = euler_yaw_rate_rad_s(s)
        yaw = s.yaw_rad
        if self._attitude:
            last = self._attitude[-1][1]
            yaw = last + math.remainder(yaw - last, 2.0 * math.pi)
        self._attitude.append((s.time_boot_ms, yaw, rate))
        while len(self._attitude) > 2 and self._attitude[1][0] < s.time_boot_ms - 2 * MAX_HOLD_MS:
            self._attitude.popleft()

    def yaw_at(self, t_ms: int) -> tuple[float, float] | None:
        """(yaw, yaw rate) at `t_ms`, interpolated; extrapolated with the rate past the ends."""
        h = self._attitude
        if not h:
            return None
        before = h[0]
        for item in h:
            if item[0] > t_ms:
                if item is h[0]:
                    break
                w = (t_ms - before[0]) / (item[0] - before[0])
                return before[1] + w * (item[1] - before[1]), before[2] + w * (item[2] - before[2])
            before = item
        t0, y0, r0 = before
        return y0 + r0 * (t_ms - t0) * 1e-3, r0

    def add_position(self, s: PositionSample) -> None:
        z = ((s.pos_ned_m[0], s.vel_ned_m_s[0]), (s.pos_ned_m[1], s.vel_ned_m_s[1]))
        if self.time_ms is None:
            self._x = [list(z[0]), list(z[1])]
            self._P = [[self._rp, 0.0, self._rv] for _ in range(2)]
            self.time_ms = s.time_boot_ms
            return
        dt = max(0.0, (s.time_boot_ms - self.time_ms) * 1e-3)
        q = self._q
        for i in range(2):
            # Predict (F = [[1, dt], [0, 1]], white-acceleration Q), then update with H = I;
            # P is kept as its three distinct entries [p11, p12, p22].
            p, v = self._x[i]
            p += dt * v
            a, b, c = self._P[i]
            a = a + 2.0 * dt * b + dt * dt * c + q * dt**3 / 3.0
            b = b + dt * c + q * dt * dt / 2.0
            c = c + q * dt
            # K = P (P + R)^-1 for the 2x2 case.
            sa, sb, sc = a + self._rp, b, c + self._rv
            det = sa * sc - sb * sb
            k11, k12 = (a * sc - b * sb) / det, (b * sa - a * sb) / det
            k21, k22 = (b * sc - c * sb) / det, (c * sa - b * sb) / det
            ep, ev = z[i][0] - p, z[i][1] - v
            self._x[i] = [p + k11 * ep + k12 * ev, v + k21 * ep + k22 * ev]
            # P <- (I - K) P
            self._P[i] = [
                (1.0 - k11) * a - k12 * b,
                (1.0 - k11) * b - k12 * c,
                -k21 * b + (1.0 - k22) * c,
            ]
        self.time_ms = s.time_boot_ms

    def state(self) -> tuple[FloatArray, FloatArray] | None:
        """(eta, eta_dot) at `time_ms`, or None before a position and an attitude."""
        if self.time_ms is None:
            return None
        yaw = self.yaw_at(self.time_ms)
        if yaw is None:
            return None
        eta = np.array([self._x[0][0], self._x[1][0], yaw[0]])
        return eta, np.array([self._x[0][1], self._x[1][1], yaw[1]])


class DelayCompensator:
    """Delayed-horizon filter, paired observer, input history and predictor (module docstring).

    `observe(sample)` with every accepted sample in arrival order, `state(now_ms, ...)` before
    a control step, `applied(now_ms, forces)` after it. `observer` None: no pairing observer
    (the MPC baseline, or pairing off).
    """

    def __init__(
        self,
        model: HorizontalModel,
        estimator: EstimatorParams,
        params: CompensationParams,
        observer: ObserverParams | None,
    ) -> None:
        self.model = model
        self.params = params
        self._estimator_params = estimator
        self._observer = StaObserver(observer) if observer is not None and params.pairing else None
        self._inputs = InputHistory(round(params.history_s * 1000.0))
        self._latency_ms = params.actuation_latency_ms
        self.reset()

    def set_actuation_latency_ms(self, latency_ms: int) -> None:
        """From now on, forces sent are in force `latency_ms` after they are sent and the
        state is predicted that far ahead (a measured latency)."""
        self._latency_ms = max(0, int(latency_ms))

    def reset(self) -> None:
        """Forget everything (autopilot reboot, a new start)."""
        self._filter = HorizonFilter(self._estimator_params)
        self._last_att: AttitudeSample | None = None
        self._inputs.clear()
        if self._observer is not None:
            self._observer.reset()

    def restart(self) -> None:
        """A fresh observer (a new start of tracking); the filter and the inputs stay."""
        if self._observer is not None:
            self._observer.reset()

    @property
    def d_hat(self) -> FloatArray | None:
        return None if self._observer is None else self._observer.d_hat.copy()

    def observe(self, sample: Sample) -> None:
        """One accepted sample, in arrival order (a clock that stepped back: start again).
        With both parts off nothing is kept: the daemon's step costs what it did without."""
        if not self.params.enabled:
            return
        newest = max(
            self._last_att.time_boot_ms if self._last_att is not None else -1,
            self._filter.time_ms if self._filter.time_ms is not None else -1,
        )
        if newest - sample.time_boot_ms > self._estimator_params.clock_reset_ms:
            self.reset()
        if isinstance(sample, AttitudeSample):
            self._last_att = sample
            self._filter.add_attitude(sample)
            return
        previous = self._filter.time_ms
        if previous is not None and sample.time_boot_ms <= previous:
            return
        self._filter.add_position(sample)
        if self._observer is not None:
            self._update_observer(previous, sample.time_boot_ms)

    def _update_observer(self, previous_ms: int | None, now_ms: int) -> None:
        """Eq. 7-9 at the sample's instant with the mean known acceleration over the interval."""
        observer = self._observer
        if observer is None:
            return
        state = self._filter.state()
        if state is None:
            return
        eta, eta_dot = state
        if previous_ms is not None and previous_ms < now_ms:
            psi = float(eta[2])
            total = np.zeros(3)
            for t0, t1, f in self._inputs.segments(previous_ms, now_ms):
                total += (t1 - t0) * self.model.known_acceleration(psi, eta_dot, f)
            observer.set_applied(total / (now_ms - previous_ms))
        observer.update(now_ms * 1e-3, eta_dot)

    def applied(self, now_ms: int, forces_n: FloatArray) -> None:
        """The forces just sent at `now_ms`: in force from now plus the actuation latency."""
        if not self.params.enabled:
            return
        self._inputs.append(now_ms + self._latency_ms, forces_n)

    def state(
        self, now_ms: int, present_eta: FloatArray, present_eta_dot: FloatArray, d_hat: FloatArray
    ) -> CompensatedState:
        """The controller's state at `now_ms`.

        Without prediction (or before the filter has a state) it is the present estimate
        given (`present_eta`, `present_eta_dot`: the daemon's filter at `now_ms`). With it, the
        delayed horizon predicted to now plus the actuation latency under the forces sent and
        D_hat (the paired observer's when pairing is on, else `d_hat`, the controller's own).
        """
        own = self.d_hat
        h_ms = self._filter.time_ms
        horizon = self._filter.state()
        if not self.params.prediction or h_ms is None or horizon is None:
            return CompensatedState(now_ms, present_eta, present_eta_dot, own, h_ms or -1, 0)
        target_ms = now_ms + self._latency_ms
        eta, eta_dot = self.predict(
            horizon[0], horizon[1], h_ms, target_ms, own if own is not None else d_hat
        )
        # Yaw and yaw rate: the daemon's filter at now (ATTITUDE is on time), not predicted.
        latency_s = self._latency_ms * 1e-3
        eta[2] = present_eta[2] + latency_s * present_eta_dot[2]
        eta_dot[2] = present_eta_dot[2]
        return CompensatedState(now_ms, eta, eta_dot, own, h_ms, target_ms - h_ms)

    def predict(
        self,
        eta: FloatArray,
        eta_dot: FloatArray,
        t0_ms: int,
        t1_ms: int,
        d_hat: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """Eq. 6 with d_M = D_hat integrated from t0 to t1 under the input history (Heun)."""
        eta = np.array(eta, dtype=float)
        v = np.array(eta_dot, dtype=float)
        for s0, s1, f in self._inputs.segments(t0_ms, t1_ms):
            span_s = (s1 - s0) * 1e-3
            n = max(1, math.ceil(span_s / MAX_PREDICTION_STEP_S - 1e-9))
            h = span_s / n
            for _ in range(n):
                a0 = self.model.known_acceleration(float(eta[2]), v, f) + d_hat
                v1 = v + h * a0
                e1 = eta + h * v
                a1 = self.model.known_acceleration(float(e1[2]), v1, f) + d_hat
                eta = eta + 0.5 * h * (v + v1)
                v = v + 0.5 * h * (a0 + a1)
        return eta, v
