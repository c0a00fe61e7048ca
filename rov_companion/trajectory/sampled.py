"""Timed-point trajectories, interpolated so that velocity and acceleration exist everywhere.

`SampledTrajectory` is what CSV files, timed waypoints, waypoint routes and uploaded
trajectories become. Between two knots it is the quintic that matches position, velocity and
acceleration at both ends (a C2 piecewise quintic: acceleration is continuous, jerk may step at
knots). Knot velocities and accelerations are those of the parabola through the knot and its
two neighbours (at the ends, through the first or last three knots), so the interpolant is local,
exact for quadratic motion, and vectorises: 10 000 knots build in milliseconds.

Knots where the position repeats a neighbour's are rest points: the position's velocity and
acceleration are zero there (and yaw's too when the whole pose repeats), so a dwell holds exactly
and a repeated row in a CSV file is a stop, not an overshoot. Only position equality counts for
x and y: a moving vehicle never has two knots at one position, while a yaw can repeat at a
symmetric extremum.

Yaw is unwrapped on construction (consecutive yaw samples are taken to differ by less than pi),
so a file may give yaw in any branch. Times are relative to the first knot, which is t = 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rov_companion.trajectory.base import FloatArray, ReferencePoint, Trajectory, at_rest
from rov_companion.trajectory.validate import MAX_DURATION_S, TrajectoryError, check_timed_points


def _knot_derivatives(t: FloatArray, p: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Velocity and acceleration at each knot from the local interpolating parabola."""
    n = t.shape[0]
    if n == 2:
        slope = (p[1] - p[0]) / (t[1] - t[0])
        vel2, acc2 = np.stack([slope, slope]), np.zeros_like(p)
        _zero_at_rest(p, vel2, acc2)
        return vel2, acc2
    h0 = (t[1:-1] - t[:-2])[:, None]
    h1 = (t[2:] - t[1:-1])[:, None]
    p0, p1, p2 = p[:-2], p[1:-1], p[2:]
    d0 = (p1 - p0) / h0
    d1 = (p2 - p1) / h1
    # Parabola through (t_{k-1}, t_k, t_{k+1}): second derivative and slope at each of them.
    acc = 2.0 * (d1 - d0) / (h0 + h1)
    vel_mid = (h1 * d0 + h0 * d1) / (h0 + h1)
    vel_first = d0[0] - 0.5 * acc[0] * h0[0]
    vel_last = d1[-1] + 0.5 * acc[-1] * h1[-1]
    vel = np.concatenate([vel_first[None], vel_mid, vel_last[None]])
    acc_all = np.concatenate([acc[:1], acc, acc[-1:]])
    _zero_at_rest(p, vel, acc_all)
    return vel, acc_all


def _zero_at_rest(p: FloatArray, vel: FloatArray, acc: FloatArray) -> None:
    """Zero the knot derivatives where the position (or the whole pose) repeats a neighbour."""
    for columns, same in (
        (slice(0, 2), np.all(p[1:, :2] == p[:-1, :2], axis=1)),
        (slice(2, 3), np.all(p[1:] == p[:-1], axis=1)),
    ):
        rest = np.zeros(p.shape[0], dtype=bool)
        rest[1:] |= same
        rest[:-1] |= same
        vel[rest, columns] = 0.0
        acc[rest, columns] = 0.0


@dataclass(frozen=True, eq=False)
class SampledTrajectory:
    """A C2 piecewise-quintic reference through timed poses [x_m, y_m, yaw_rad] (NED).

    Build with `SampledTrajectory.from_points(name, time_s, eta)`; the fields hold the knots
    (time shifted to start at 0, yaw unwrapped) and the per-interval polynomial coefficients in
    the normalised interval time s = (t - t_k) / h_k.
    """

    name: str
    time_s: FloatArray
    eta: FloatArray
    coefficients: FloatArray  # (N-1, 6, 3): p(s) = sum_j c_j s^j on each interval

    @classmethod
    def from_points(
        cls, name: str, time_s: Sequence[float] | FloatArray, eta: FloatArray
    ) -> SampledTrajectory:
        """Interpolate timed poses; TrajectoryError (with the point index) on bad input."""
        t = np.asarray(time_s, dtype=float)
        poses = np.array(eta, dtype=float)
        check_timed_points(t, poses)
        t = t - t[0]
        poses[:, 2] = np.unwrap(poses[:, 2])
        vel, acc = _knot_derivatives(t, poses)
        h = np.diff(t)[:, None]
        dp = poses[1:] - poses[:-1]
        v0, v1 = vel[:-1] * h, vel[1:] * h
        a0, a1 = acc[:-1] * h * h, acc[1:] * h * h
        coefficients = np.stack(
            [
                poses[:-1],
                v0,
                0.5 * a0,
                10.0 * dp - 6.0 * v0 - 4.0 * v1 - 1.5 * a0 + 0.5 * a1,
                -15.0 * dp + 8.0 * v0 + 7.0 * v1 + 1.5 * a0 - a1,
                6.0 * dp - 3.0 * v0 - 3.0 * v1 - 0.5 * a0 + 0.5 * a1,
            ],
            axis=1,
        )
        for arr in (t, poses, coefficients):
            arr.flags.writeable = False
        return cls(name=name, time_s=t, eta=poses, coefficients=coefficients)

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1])

    @property
    def check_times_s(self) -> FloatArray:
        """Knots and five points inside each interval: where a check must look.

        Acceleration peaks inside an interval (a rest-to-rest quintic at s = 0.21 and 0.79);
        the points at s = 1/6 .. 5/6 see at least 95 % of such a peak.
        """
        h = np.diff(self.time_s)
        inner = self.time_s[:-1, None] + h[:, None] * (np.arange(1, 6) / 6.0)[None, :]
        times: FloatArray = np.union1d(self.time_s, inner.ravel())
        return times

    def sample_many(self, times_s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """eta, eta_dot, eta_ddot (each N x 3) on the interpolant, times clamped to [0, end]."""
        t = np.clip(np.asarray(times_s, dtype=float), 0.0, self.duration_s)
        k = np.clip(np.searchsorted(self.time_s, t, side="right") - 1, 0, len(self.time_s) - 2)
        h = (self.time_s[k + 1] - self.time_s[k])[:, None]
        s = ((t - self.time_s[k]) / h[:, 0])[:, None]
        c = self.coefficients[k]
        pos = c[:, 0] + s * (c[:, 1] + s * (c[:, 2] + s * (c[:, 3] + s * (c[:, 4] + s * c[:, 5]))))
        dpos = c[:, 1] + s * (2 * c[:, 2] + s * (3 * c[:, 3] + s * (4 * c[:, 4] + s * 5 * c[:, 5])))
        ddpos = 2 * c[:, 2] + s * (6 * c[:, 3] + s * (12 * c[:, 4] + s * 20 * c[:, 5]))
        return pos, dpos / h, ddpos / (h * h)

    def sample(self, time_s: float) -> ReferencePoint:
        """Reference at `time_s` [s]; before 0 the start, after the end the last pose at rest."""
        if time_s >= self.duration_s:
            return at_rest(self.eta[-1].copy())
        pos, vel, acc = self.sample_many(np.array([time_s]))
        return ReferencePoint(eta=pos[0], eta_dot=vel[0], eta_ddot=acc[0])


def timed_points(trajectory: Trajectory, sample_period_s: float) -> tuple[FloatArray, FloatArray]:
    """Times [s] and poses (N x 3) that describe `trajectory` as timed points.

    A SampledTrajectory gives its own knots; any other is sampled uniformly at no more than
    `sample_period_s`, the end included.
    """
    if isinstance(trajectory, SampledTrajectory):
        return trajectory.time_s.copy(), trajectory.eta.copy()
    duration = trajectory.duration_s
    if not (math.isfinite(duration) and duration > 0.0):
        raise TrajectoryError(f"duration {duration} s is not a positive finite number")
    if not (math.isfinite(sample_period_s) and sample_period_s > 0.0):
        raise TrajectoryError(f"sample period {sample_period_s} s is not positive")
    times = np.linspace(0.0, duration, math.ceil(duration / sample_period_s) + 1)
    eta = np.array([trajectory.sample(float(t)).eta for t in times], dtype=float)
    return times, eta


@dataclass(frozen=True)
class Waypoint:
    """A point of a route, NED metres.

    `yaw_rad` is reached on arrival (None: the route's yaw policy); `dwell_s` is spent at rest
    here before leaving; `speed_m_s` overrides the route speed on the leg that ends here.
    """

    x_m: float
    y_m: float
    yaw_rad: float | None = None
    dwell_s: float = 0.0
    speed_m_s: float | None = None


@dataclass(frozen=True)
class RouteOptions:
    """How a waypoint route is flown.

    Legs are straight and rest-to-rest: each leg speeds up over `ramp_s` (smooth velocity blend
    3 s^2 - 2 s^3, so acceleration stays continuous), cruises at `speed_m_s` [m/s] and slows down
    the same way, with yaw rate at most `yaw_rate_rad_s` [rad/s]. With `yaw_rad` None a waypoint
    without a yaw faces along the next leg (turning in place before it); with a number, that
    fixed yaw. The route is sampled every `sample_period_s` [s]; the vehicle rests for at
    least one sample period at the start and after every move (the repeated point is what
    marks a stop for the interpolant), plus a waypoint's `dwell_s`.
    """

    speed_m_s: float = 0.3
    yaw_rate_rad_s: float = 0.3
    ramp_s: float = 2.0
    yaw_rad: float | None = None
    sample_period_s: float = 0.2

    def __post_init__(self) -> None:
        for key in ("speed_m_s", "yaw_rate_rad_s", "ramp_s", "sample_period_s"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0.0):
                raise TrajectoryError(f"{key}: {value} is not a positive number")
        if self.yaw_rad is not None and not math.isfinite(self.yaw_rad):
            raise TrajectoryError(f"yaw_rad: {self.yaw_rad} is not a finite number")


def _move_profile(tau: FloatArray, cruise_s: float, ramp_s: float) -> FloatArray:
    """Fraction of a rest-to-rest move done at times `tau` in [0, cruise_s + ramp_s]."""
    total = cruise_s + ramp_s
    rate = 1.0 / cruise_s

    def ramp_up(x: FloatArray) -> FloatArray:
        s = np.clip(x / ramp_s, 0.0, 1.0)
        done: FloatArray = rate * ramp_s * (s**3 - 0.5 * s**4)
        return done

    mid = rate * (0.5 * ramp_s + (tau - ramp_s))
    out = np.where(tau < ramp_s, ramp_up(tau), mid)
    fraction: FloatArray = np.where(tau > total - ramp_s, 1.0 - ramp_up(total - tau), out)
    return fraction


def route_trajectory(
    name: str, waypoints: Sequence[Waypoint], options: RouteOptions
) -> SampledTrajectory:
    """A rest-to-rest route through `waypoints` (at least two), sampled into timed points."""
    if len(waypoints) < 2:
        raise TrajectoryError(f"a route needs at least 2 waypoints, got {len(waypoints)}")
    first = waypoints[0]
    x, y = first.x_m, first.y_m
    yaw = _initial_yaw(waypoints, options)
    times: list[float] = [0.0]
    poses: list[FloatArray] = [np.array([x, y, yaw])]

    def fits(more_s: float) -> None:
        if times[-1] + more_s > MAX_DURATION_S:
            raise TrajectoryError(
                f"the route lasts longer than {MAX_DURATION_S:g} s at these speeds"
            )

    def hold(duration_s: float) -> None:
        # Sampled like a move, so that the knot derivatives at the stop see rest on both sides.
        fits(duration_s)
        if duration_s > 0.0:
            n = math.ceil(duration_s / options.sample_period_s)
            t0 = times[-1]
            times.extend((t0 + np.linspace(0.0, duration_s, n + 1)[1:]).tolist())
            poses.extend([poses[-1].copy() for _ in range(n)])

    def move(target: FloatArray, speed_m_s: float) -> None:
        start = poses[-1]
        delta = target - start
        cruise_s = max(
            math.hypot(delta[0], delta[1]) / speed_m_s, abs(delta[2]) / options.yaw_rate_rad_s
        )
        if cruise_s <= 0.0:
            return
        ramp_s = min(options.ramp_s, cruise_s)
        total_s = cruise_s + ramp_s
        fits(total_s)
        n = math.ceil(total_s / options.sample_period_s)
        tau = np.linspace(0.0, total_s, n + 1)[1:]
        done = _move_profile(tau, cruise_s, ramp_s)
        t0 = times[-1]
        times.extend((t0 + tau).tolist())
        poses.extend(start[None, :] + done[:, None] * delta[None, :])
        hold(options.sample_period_s)

    hold(options.sample_period_s)
    for k in range(1, len(waypoints)):
        hold(waypoints[k - 1].dwell_s)
        wp = waypoints[k]
        current = poses[-1]
        speed = wp.speed_m_s if wp.speed_m_s is not None else options.speed_m_s
        explicit = wp.yaw_rad if wp.yaw_rad is not None else options.yaw_rad
        if explicit is None:
            heading = _leg_heading(current, wp)
            if heading is not None:
                move(np.array([current[0], current[1], _nearest(heading, current[2])]), speed)
            move(np.array([wp.x_m, wp.y_m, poses[-1][2]]), speed)
        else:
            move(np.array([wp.x_m, wp.y_m, _nearest(explicit, current[2])]), speed)
    hold(waypoints[-1].dwell_s)
    if np.ptp(np.array(poses), axis=0).max() == 0.0:
        raise TrajectoryError("the route does not move: all waypoints are the same pose")
    return SampledTrajectory.from_points(name, np.array(times), np.array(poses))


def _nearest(angle_rad: float, reference_rad: float) -> float:
    """`angle_rad` shifted by whole turns to within pi of `reference_rad` (the shortest turn)."""
    return reference_rad + math.remainder(angle_rad - reference_rad, 2.0 * math.pi)


def _leg_heading(pose: FloatArray, wp: Waypoint) -> float | None:
    dx, dy = wp.x_m - pose[0], wp.y_m - pose[1]
    if math.hypot(dx, dy) < 1e-9:
        return None
    return math.atan2(dy, dx)


def _initial_yaw(waypoints: Sequence[Waypoint], options: RouteOptions) -> float:
    first = waypoints[0]
    if first.yaw_rad is not None:
        return first.yaw_rad
    if options.yaw_rad is not None:
        return options.yaw_rad
    for wp in waypoints[1:]:
        heading = _leg_heading(np.array([first.x_m, first.y_m, 0.0]), wp)
        if heading is not None:
            return heading
    return 0.0
