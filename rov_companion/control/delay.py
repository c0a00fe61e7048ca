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
from bisect import bisect_left, bisect_right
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


Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)
# (x, y, yaw, vx, vy, yaw rate): a state of eq. 6 as floats.
State6 = tuple[float, float, float, float, float, float]


class InputHistory:
    """What each force sent does, with the vehicle time from which it is in force (send time +
    latency). The value kept is the force's body-frame acceleration M_hRB^-1 B_h F (eq. 6),
    computed once when the force is sent, as three floats."""

    def __init__(self, history_ms: int) -> None:
        self._history_ms = history_ms
        self._times: list[int] = []
        self._values: list[Vec3] = []

    def clear(self) -> None:
        self._times.clear()
        self._values.clear()

    def append(self, from_ms: int, value: Vec3) -> None:
        """In force from `from_ms`: an entry from then on or later is superseded."""
        times, values = self._times, self._values
        cut = bisect_left(times, from_ms)
        del times[cut:], values[cut:]
        times.append(from_ms)
        values.append(value)
        # Keep the newest entry older than the reach: it is in force at its start.
        drop = bisect_left(times, from_ms - self._history_ms) - 1
        if drop > 0:
            del times[:drop], values[:drop]

    def segments(self, t0_ms: int, t1_ms: int) -> list[tuple[int, int, Vec3]]:
        """(start, end, value) pieces covering [t0, t1]; zero before the first entry."""
        if t1_ms <= t0_ms:
            return []
        times, values = self._times, self._values
        i = bisect_right(times, t0_ms)
        start, value = t0_ms, values[i - 1] if i > 0 else ZERO3
        out: list[tuple[int, int, Vec3]] = []
        for k in range(i, len(times)):
            from_ms = times[k]
            if from_ms >= t1_ms:
                break
            out.append((start, from_ms, value))
            start, value = from_ms, values[k]
        out.append((start, t1_ms, value))
        return out


class KnownAcceleration:
    """The known part of eq. 6 on floats, for the compensation's many small evaluations.

    -M_eta^-1 C_eta eta_dot + M_eta^-1 B_eta F evaluated in the body frame as
    `HorizontalModel.known_acceleration` does, J (w_F - M_hRB^-1 C_hRB(nu) nu) + Jdot nu with
    nu = J^T eta_dot and w_F = M_hRB^-1 B_h F (`force_term`, once per force sent): numpy's
    per-call cost is larger than this arithmetic on 3-vectors.
    """

    def __init__(self, model: HorizontalModel) -> None:
        self._B_F = [[float(x) for x in row] for row in model.B_F_body]
        self._M_inv = [[float(x) for x in row] for row in model.M_hRB_inv]
        self._m = float(model.rigid_body.mass_kg)
        self._xg, self._yg = (float(c) for c in model.rigid_body.cg_body_m)

    def force_term(self, forces_n: FloatArray) -> Vec3:
        """w_F = M_hRB^-1 B_h F [m/s^2, m/s^2, rad/s^2], body frame."""
        f = [float(x) for x in forces_n]
        r0, r1, r2 = self._B_F
        return (
            r0[0] * f[0] + r0[1] * f[1] + r0[2] * f[2] + r0[3] * f[3],
            r1[0] * f[0] + r1[1] * f[1] + r1[2] * f[2] + r1[3] * f[3],
            r2[0] * f[0] + r2[1] * f[1] + r2[2] * f[2] + r2[3] * f[3],
        )

    def earth(self, yaw_rad: float, vx: float, vy: float, r: float, w_f: Vec3) -> Vec3:
        """Eq. 6 without d_M at yaw `yaw_rad`, earth-frame velocity (vx, vy, r), under w_F."""
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        u, v = c * vx + s * vy, -s * vx + c * vy
        m = self._m
        a = m * (self._xg * r + v)
        b = m * (u - self._yg * r)
        k0, k1, k2 = -a * r, b * r, a * u - b * v
        i0, i1, i2 = self._M_inv
        w0 = w_f[0] - (i0[0] * k0 + i0[1] * k1 + i0[2] * k2)
        w1 = w_f[1] - (i1[0] * k0 + i1[1] * k1 + i1[2] * k2)
        w2 = w_f[2] - (i2[0] * k0 + i2[1] * k1 + i2[2] * k2)
        return (c * w0 - s * w1 + r * (-s * u - c * v), s * w0 + c * w1 + r * (c * u - s * v), w2)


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
        """An attitude sample; one older than the newest is ignored (the estimator rejects
        those), one of the same instant replaces it."""
        rate = euler_yaw_rate_rad_s(s)
        yaw = s.yaw_rad
        h = self._attitude
        if h:
            if s.time_boot_ms < h[-1][0]:
                return
            if s.time_boot_ms == h[-1][0]:
                h.pop()
        if h:
            last = h[-1][1]
            yaw = last + math.remainder(yaw - last, 2.0 * math.pi)
        h.append((s.time_boot_ms, yaw, rate))
        while len(h) > 2 and h[1][0] < s.time_boot_ms - 2 * MAX_HOLD_MS:
            h.popleft()

    def yaw_at(self, t_ms: int) -> tuple[float, float] | None:
        """(yaw, yaw rate) at `t_ms`, interpolated; extrapolated with the rate past the ends.
        Scanned from the newest sample: the instant asked for is normally near it."""
        h = self._attitude
        if not h:
            return None
        i = len(h) - 1
        if h[i][0] > t_ms:
            while i > 0 and h[i - 1][0] > t_ms:
                i -= 1
            if i > 0:
                (t0, y0, r0), (t1, y1, r1) = h[i - 1], h[i]
                w = (t_ms - t0) / (t1 - t0)
                return y0 + w * (y1 - y0), r0 + w * (r1 - r0)
        t0, y0, r0 = h[i]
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

    def state(self) -> State6 | None:
        """(x, y, yaw, vx, vy, yaw rate) at `time_ms`, or None before a position and an
        attitude (floats: the compensation works on them, without per-call array costs)."""
        if self.time_ms is None:
            return None
        yaw = self.yaw_at(self.time_ms)
        if yaw is None:
            return None
        (x, vx), (y, vy) = self._x
        return x, y, yaw[0], vx, vy, yaw[1]


class DelayCompensator:
    """Delayed-horizon filter, paired observer, input history and predictor (module docstring).

    `observe(sample)` with every accepted sample in arrival order, `state(now_ms, ...)` before
    a control step, `applied(now_ms, forces)` after it. `observer` None: no pairing observer
    (the MPC baseline, or pairing off). The actuation latency starts at the parameters' and
    can be changed while running (`set_actuation_latency_ms`, e.g. to a measured one).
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
        self._accel = KnownAcceleration(model)
        self._estimator_params = estimator
        self._observer = StaObserver(observer) if observer is not None and params.pairing else None
        self._inputs = InputHistory(round(params.history_s * 1000.0))
        self._latency_ms = params.actuation_latency_ms
        self._latency_s = self._latency_ms * 1e-3
        self.reset()

    @property
    def actuation_latency_ms(self) -> int:
        """The actuation latency in use [ms]."""
        return self._latency_ms

    def set_actuation_latency_ms(self, latency_ms: int) -> None:
        """From now on, forces sent are in force `latency_ms` later and the state is predicted
        to now plus it [ms, 0-1000]. Forces already sent keep the instant they were given; a
        force sent now that is in force no later than one sent before supersedes it."""
        if isinstance(latency_ms, bool) or not isinstance(latency_ms, int | np.integer):
            raise ValueError(f"actuation latency: must be a whole number of ms, not {latency_ms!r}")
        if not 0 <= latency_ms <= 1000:
            raise ValueError(f"actuation latency: must be in [0, 1000] ms, not {latency_ms}")
        self._latency_ms = int(latency_ms)
        self._latency_s = self._latency_ms * 1e-3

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
        """Eq. 7-9 at the sample's instant with the mean known acceleration over the interval
        (eq. 6 is affine in F: the mean of w_F over the pieces, then one evaluation)."""
        observer = self._observer
        if observer is None:
            return
        state = self._filter.state()
        if state is None:
            return
        _, _, psi, vx, vy, r = state
        if previous_ms is not None and previous_ms < now_ms:
            m0 = m1 = m2 = 0.0
            for t0, t1, w in self._inputs.segments(previous_ms, now_ms):
                span = t1 - t0
                m0, m1, m2 = m0 + span * w[0], m1 + span * w[1], m2 + span * w[2]
            n = now_ms - previous_ms
            observer.set_applied(
                np.array(self._accel.earth(psi, vx, vy, r, (m0 / n, m1 / n, m2 / n)))
            )
        observer.update(now_ms * 1e-3, np.array((vx, vy, r)))

    def applied(self, now_ms: int, forces_n: FloatArray) -> None:
        """The forces just sent at `now_ms`: in force from now plus the actuation latency."""
        if not self.params.enabled:
            return
        self._inputs.append(now_ms + self._latency_ms, self._accel.force_term(forces_n))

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
        horizon = self._filter.state() if self.params.prediction else None
        if h_ms is None or horizon is None:
            return CompensatedState(now_ms, present_eta, present_eta_dot, own, h_ms or -1, 0)
        target_ms = now_ms + self._latency_ms
        d = own if own is not None else d_hat
        x, y, _, vx, vy, _ = self.predict(
            horizon, h_ms, target_ms, (float(d[0]), float(d[1]), float(d[2]))
        )
        # Yaw and yaw rate: the daemon's filter at now (ATTITUDE is on time), not predicted.
        yaw_rate = float(present_eta_dot[2])
        eta = np.array((x, y, float(present_eta[2]) + self._latency_s * yaw_rate))
        eta_dot = np.array((vx, vy, yaw_rate))
        return CompensatedState(now_ms, eta, eta_dot, own, h_ms, target_ms - h_ms)

    def predict(self, x0: State6, t0_ms: int, t1_ms: int, d: Vec3) -> State6:
        """Eq. 6 with d_M = D_hat (`d`) integrated from t0 to t1 under the input history:
        (x, y, yaw, vx, vy, r) at t1 from the same at t0 (earth frame, NED). Each piece
        of constant force in steps no longer than MAX_PREDICTION_STEP_S, each step Heun's:
        a0 = f(x), x1 = x + h x', a1 = f(x1), x <- x + h/2 (x' + x1'), v <- v + h/2 (a0 + a1)."""
        x, y, p, vx, vy, r = x0
        accel = self._accel.earth
        d0, d1, d2 = d
        for s0, s1, w in self._inputs.segments(t0_ms, t1_ms):
            span_s = (s1 - s0) * 1e-3
            n = max(1, math.ceil(span_s / MAX_PREDICTION_STEP_S - 1e-9))
            h = span_s / n
            for _ in range(n):
                a0x, a0y, a0r = accel(p, vx, vy, r, w)
                a0x, a0y, a0r = a0x + d0, a0y + d1, a0r + d2
                ux, uy, ur = vx + h * a0x, vy + h * a0y, r + h * a0r
                a1x, a1y, a1r = accel(p + h * r, ux, uy, ur, w)
                a1x, a1y, a1r = a1x + d0, a1y + d1, a1r + d2
                hh = 0.5 * h
                x, y, p = x + hh * (vx + ux), y + hh * (vy + uy), p + hh * (r + ur)
                vx, vy, r = vx + hh * (a0x + a1x), vy + hh * (a0y + a1y), r + hh * (a0r + a1r)
        return x, y, p, vx, vy, r
