"""State estimator: LOCAL_POSITION_NED and ATTITUDE samples -> eta, eta_dot (earth frame, NED).

A linear Kalman filter (filterpy) with a white-acceleration (constant-velocity) model per axis,
state x = [x_m, y_m, yaw_rad, vx_m_s, vy_m_s, yaw_rate_rad_s]. Position samples measure
[x, y, vx, vy] (NED, m and m/s, as ArduSub reports them from the EKF origin); attitude samples
measure [yaw, yaw_rate], the yaw rate being the Euler-angle rate computed from the body rates.

Time is the vehicle's clock (time_boot_ms); the filter never reads the wall clock. Yaw is kept
unwrapped: a yaw measurement is moved onto the branch nearest the estimate before the update,
so eta[2] is continuous through +-pi, as the controller's references are.

Bad samples are rejected and counted, never raised: non-finite values, values out of the
configured ranges, a repeated time_boot_ms (duplicate) and a time_boot_ms older than the last
sample of the same stream (out of order). A time that steps back by more than `clock_reset_ms`
is an autopilot reboot: the filter starts again.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

MAX_STD = 1e3

_H_POSITION = np.array(
    [
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
    ]
)
_H_ATTITUDE = np.array(
    [
        [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
    ]
)


@dataclass(frozen=True)
class EstimatorParams:
    """Noise model and acceptance limits of the estimator.

    Standard deviations are those of the measurements (position in m, velocity in m/s, yaw in
    rad, yaw rate in rad/s) and of the white acceleration driving the model (m/s^2, rad/s^2).
    A sample outside the limits is rejected. A state is valid while both streams have a sample
    younger than `max_age_ms` (vehicle time).
    """

    pos_std_m: float = 0.02
    """Position measurement noise (standard deviation) [m]."""
    vel_std_m_s: float = 0.05
    """Velocity measurement noise [m/s]."""
    yaw_std_rad: float = 0.0087
    """Yaw measurement noise [rad]."""
    yaw_rate_std_rad_s: float = 0.02
    """Yaw-rate measurement noise [rad/s]."""
    accel_std_m_s2: float = 0.5
    """White acceleration driving the position model [m/s^2]."""
    yaw_accel_std_rad_s2: float = 0.5
    """White angular acceleration driving the yaw model [rad/s^2]."""
    max_abs_pos_m: float = 1000.0
    """A position farther than this from the origin is rejected [m]."""
    max_speed_m_s: float = 5.0
    """A faster velocity is rejected [m/s]."""
    max_yaw_rate_rad_s: float = 6.0
    """A faster yaw rate is rejected [rad/s]."""
    max_abs_roll_pitch_rad: float = 1.2
    """An attitude with a larger roll or pitch is rejected [rad]."""
    max_age_ms: int = 500
    """The state is valid while both streams have a sample younger than this, on the vehicle's clock
    [ms]; raise it for a slow or late position source."""
    clock_reset_ms: int = 2000
    """A time_boot_ms stepping back by more than this is an autopilot reboot: the filter starts
    again [ms]."""

    def __post_init__(self) -> None:
        stds = (
            "pos_std_m",
            "vel_std_m_s",
            "yaw_std_rad",
            "yaw_rate_std_rad_s",
            "accel_std_m_s2",
            "yaw_accel_std_rad_s2",
        )
        for name in stds:
            value = getattr(self, name)
            # The upper bound keeps the variances (std squared) far from overflow.
            if not (math.isfinite(value) and 0.0 < value <= MAX_STD):
                raise ValueError(f"estimator.{name}: {value} not in (0, {MAX_STD:g}]")
        for name in (
            "max_abs_pos_m",
            "max_speed_m_s",
            "max_yaw_rate_rad_s",
            "max_abs_roll_pitch_rad",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"estimator.{name}: must be finite and > 0")
        if self.max_age_ms <= 0 or self.clock_reset_ms <= 0:
            raise ValueError("estimator: max_age_ms and clock_reset_ms must be > 0")


@dataclass(frozen=True)
class PositionSample:
    """LOCAL_POSITION_NED: position [m] and velocity [m/s] in NED from the EKF origin."""

    time_boot_ms: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]


@dataclass(frozen=True)
class AttitudeSample:
    """ATTITUDE: Euler angles [rad] and body angular rates [rad/s]."""

    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rollspeed_rad_s: float
    pitchspeed_rad_s: float
    yawspeed_rad_s: float


Sample = PositionSample | AttitudeSample


class RejectReason(enum.Enum):
    """Why a sample was not used."""

    NON_FINITE = "non_finite"
    OUT_OF_RANGE = "out_of_range"
    DUPLICATE = "duplicate"
    OUT_OF_ORDER = "out_of_order"


@dataclass(frozen=True)
class UpdateResult:
    """Outcome of one `update`: accepted, or the reason for the rejection."""

    accepted: bool
    reason: RejectReason | None = None


@dataclass(frozen=True)
class EstimatedState:
    """The estimate at `time_boot_ms` (vehicle clock).

    eta = [x_m, y_m, yaw_rad] (NED, yaw unwrapped), eta_dot its earth-frame derivative.
    Ages are vehicle time since the last accepted sample of each stream (-1: none yet).
    `valid` is true when both streams have a sample no older than `max_age_ms`.
    """

    time_boot_ms: int
    eta: FloatArray
    eta_dot: FloatArray
    pos_age_ms: int
    att_age_ms: int
    valid: bool
    pos_std_m: float


@dataclass(frozen=True)
class RejectionCounts:
    """Rejected samples since start, per reason, and the number of clock resets seen."""

    non_finite: int = 0
    out_of_range: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    clock_resets: int = 0

    @property
    def total(self) -> int:
        return self.non_finite + self.out_of_range + self.duplicate + self.out_of_order


def euler_yaw_rate_rad_s(att: AttitudeSample) -> float:
    """psi_dot = (q sin(phi) + r cos(phi)) / cos(theta): Euler yaw rate from body rates."""
    return (
        att.pitchspeed_rad_s * math.sin(att.roll_rad) + att.yawspeed_rad_s * math.cos(att.roll_rad)
    ) / math.cos(att.pitch_rad)


def _wrap_rad(a: float) -> float:
    """Wrap to (-pi, pi]."""
    r = math.remainder(a, 2.0 * math.pi)
    return math.pi if r == -math.pi else r


class StateEstimator:
    """Kalman filter from ArduSub telemetry to the controller's state (see module docstring)."""

    def __init__(self, params: EstimatorParams) -> None:
        self.params = params
        self._counts: dict[str, int] = {r.value: 0 for r in RejectReason} | {"clock_resets": 0}
        self.reset()

    def reset(self) -> None:
        """Forget the estimate (after an autopilot reboot or a long gap); counts are kept."""
        p = self.params
        self._kf = KalmanFilter(dim_x=6, dim_z=4)
        self._R_pos = np.diag([p.pos_std_m**2] * 2 + [p.vel_std_m_s**2] * 2)
        self._R_att = np.diag([p.yaw_std_rad**2, p.yaw_rate_std_rad_s**2])
        self._time_ms: int | None = None
        self._last_pos_ms: int | None = None
        self._last_att_ms: int | None = None
        self._pos_init = False
        self._att_init = False

    @property
    def rejections(self) -> RejectionCounts:
        return RejectionCounts(**self._counts)

    @property
    def initialised(self) -> bool:
        return self._pos_init and self._att_init

    def _transition(self, dt_s: float) -> tuple[FloatArray, FloatArray]:
        """F and Q of the white-acceleration model over dt_s."""
        F = np.eye(6)
        F[0:3, 3:6] = np.eye(3) * dt_s
        q = np.array([self.params.accel_std_m_s2**2] * 2 + [self.params.yaw_accel_std_rad_s2**2])
        Q = np.zeros((6, 6))
        for i in range(3):
            Q[i, i] = q[i] * dt_s**3 / 3.0
            Q[i, i + 3] = Q[i + 3, i] = q[i] * dt_s**2 / 2.0
            Q[i + 3, i + 3] = q[i] * dt_s
        return F, Q

    def _check(self, sample: Sample) -> RejectReason | None:
        p = self.params
        if isinstance(sample, PositionSample):
            values = (*sample.pos_ned_m, *sample.vel_ned_m_s)
            if not all(math.isfinite(v) for v in values):
                return RejectReason.NON_FINITE
            if max(abs(v) for v in sample.pos_ned_m) > p.max_abs_pos_m:
                return RejectReason.OUT_OF_RANGE
            if math.hypot(*sample.vel_ned_m_s) > p.max_speed_m_s:
                return RejectReason.OUT_OF_RANGE
            return None
        values = (
            sample.roll_rad,
            sample.pitch_rad,
            sample.yaw_rad,
            sample.rollspeed_rad_s,
            sample.pitchspeed_rad_s,
            sample.yawspeed_rad_s,
        )
        if not all(math.isfinite(v) for v in values):
            return RejectReason.NON_FINITE
        # A small margin past pi: autopilots report yaw in [-pi, pi] with rounding.
        if abs(sample.yaw_rad) > math.pi + 1e-3:
            return RejectReason.OUT_OF_RANGE
        if max(abs(sample.roll_rad), abs(sample.pitch_rad)) > p.max_abs_roll_pitch_rad:
            return RejectReason.OUT_OF_RANGE
        rates = (sample.rollspeed_rad_s, sample.pitchspeed_rad_s, sample.yawspeed_rad_s)
        if max(abs(v) for v in rates) > p.max_yaw_rate_rad_s:
            return RejectReason.OUT_OF_RANGE
        return None

    def _check_time(self, sample: Sample) -> RejectReason | None:
        last = self._last_pos_ms if isinstance(sample, PositionSample) else self._last_att_ms
        if last is None:
            return None
        if sample.time_boot_ms == last:
            return RejectReason.DUPLICATE
        if sample.time_boot_ms < last:
            return RejectReason.OUT_OF_ORDER
        return None

    def _reject(self, reason: RejectReason) -> UpdateResult:
        self._counts[reason.value] += 1
        return UpdateResult(accepted=False, reason=reason)

    def update(self, sample: Sample) -> UpdateResult:
        """Fuse one sample; a rejected sample leaves the estimate untouched."""
        if sample.time_boot_ms < 0:
            return self._reject(RejectReason.OUT_OF_RANGE)
        reason = self._check(sample)
        if reason is not None:
            return self._reject(reason)
        if (
            self._time_ms is not None
            and self._time_ms - sample.time_boot_ms > self.params.clock_reset_ms
        ):
            self._counts["clock_resets"] += 1
            self.reset()
        reason = self._check_time(sample)
        if reason is not None:
            return self._reject(reason)
        if isinstance(sample, PositionSample):
            self._update_position(sample)
        else:
            self._update_attitude(sample)
        return UpdateResult(accepted=True)

    def _advance(self, time_boot_ms: int) -> float:
        """Predict the filter to `time_boot_ms` if newer; return how late the sample is [s]."""
        if self._time_ms is None:
            self._time_ms = time_boot_ms
            return 0.0
        if time_boot_ms > self._time_ms:
            F, Q = self._transition((time_boot_ms - self._time_ms) * 1e-3)
            self._kf.predict(F=F, Q=Q)
            self._time_ms = time_boot_ms
            return 0.0
        return (self._time_ms - time_boot_ms) * 1e-3

    def _update_position(self, s: PositionSample) -> None:
        z = np.array(
            [s.pos_ned_m[0], s.pos_ned_m[1], s.vel_ned_m_s[0], s.vel_ned_m_s[1]], dtype=float
        )
        self._last_pos_ms = s.time_boot_ms
        if not self._pos_init:
            self._advance(s.time_boot_ms)
            self._kf.x[[0, 1, 3, 4], 0] = z
            for i, var in zip((0, 1, 3, 4), np.diag(self._R_pos), strict=True):
                self._kf.P[i, :] = 0.0
                self._kf.P[:, i] = 0.0
                self._kf.P[i, i] = var
            self._pos_init = True
            return
        late_s = self._advance(s.time_boot_ms)
        # A sample older than the filter (the other stream ran ahead) is moved forward along
        # the estimated velocity rather than fused as if it were current.
        z[0:2] += late_s * self._kf.x[3:5, 0]
        self._kf.update(z.reshape(-1, 1), R=self._R_pos, H=_H_POSITION)

    def _update_attitude(self, s: AttitudeSample) -> None:
        rate = euler_yaw_rate_rad_s(s)
        self._last_att_ms = s.time_boot_ms
        if not self._att_init:
            self._advance(s.time_boot_ms)
            self._kf.x[2, 0] = s.yaw_rad
            self._kf.x[5, 0] = rate
            for i, var in zip((2, 5), np.diag(self._R_att), strict=True):
                self._kf.P[i, :] = 0.0
                self._kf.P[:, i] = 0.0
                self._kf.P[i, i] = var
            self._att_init = True
            return
        late_s = self._advance(s.time_boot_ms)
        predicted_yaw = float(self._kf.x[2, 0]) - late_s * float(self._kf.x[5, 0])
        # Move the measured yaw onto the branch of the (unwrapped) estimate.
        yaw = (
            predicted_yaw + _wrap_rad(s.yaw_rad - predicted_yaw) + late_s * float(self._kf.x[5, 0])
        )
        self._kf.update(np.array([[yaw], [rate]]), R=self._R_att, H=_H_ATTITUDE)

    def estimate(self, time_boot_ms: int) -> EstimatedState:
        """The state predicted to `time_boot_ms` (no filter update; the filter is unchanged)."""
        x = self._kf.x[:, 0].copy()
        P = self._kf.P
        if self._time_ms is not None and time_boot_ms > self._time_ms:
            F, Q = self._transition((time_boot_ms - self._time_ms) * 1e-3)
            x = F @ x
            P = F @ P @ F.T + Q
        pos_age = -1 if self._last_pos_ms is None else max(0, time_boot_ms - self._last_pos_ms)
        att_age = -1 if self._last_att_ms is None else max(0, time_boot_ms - self._last_att_ms)
        max_age = self.params.max_age_ms
        valid = (
            self.initialised
            and 0 <= pos_age <= max_age
            and 0 <= att_age <= max_age
            and bool(np.all(np.isfinite(x)))
        )
        return EstimatedState(
            time_boot_ms=time_boot_ms,
            eta=x[0:3].copy(),
            eta_dot=x[3:6].copy(),
            pos_age_ms=pos_age,
            att_age_ms=att_age,
            valid=valid,
            pos_std_m=float(math.sqrt(max(P[0, 0], P[1, 1]))),
        )
