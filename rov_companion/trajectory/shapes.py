"""Parametric references: the paper's circle (eq. 24), a figure-eight, a line, a hold."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from rov_companion.trajectory.base import FloatArray, ReferencePoint, at_rest


@dataclass(frozen=True)
class Circle:
    """eta_ref = [R cos phi + cx, R (1 + sin phi) + cy, pi/2 + phi], phi = phi0 + w t (eq. 24).

    Defaults are the paper's: R = 5 m, w = pi/60 rad/s, phi0 = -pi/2, so the circle starts at
    the origin with yaw 0 (heading north). Yaw is the tangent direction; it is
    not wrapped here (the controller wraps the yaw error).
    """

    radius_m: float = 5.0
    rate_rad_s: float = np.pi / 60
    phase0_rad: float = -np.pi / 2
    center_offset_m: tuple[float, float] = (0.0, 0.0)
    duration: float = 120.0
    name: str = "circle"

    @property
    def duration_s(self) -> float:
        return self.duration

    def sample(self, time_s: float) -> ReferencePoint:
        t = min(max(time_s, 0.0), self.duration)
        R, w = self.radius_m, self.rate_rad_s
        phi = self.phase0_rad + w * t
        cx, cy = self.center_offset_m
        eta = np.array([R * np.cos(phi) + cx, R * (1.0 + np.sin(phi)) + cy, np.pi / 2 + phi])
        if time_s >= self.duration:
            return at_rest(eta)
        eta_dot = np.array([-R * w * np.sin(phi), R * w * np.cos(phi), w])
        eta_ddot = np.array([-R * w * w * np.cos(phi), -R * w * w * np.sin(phi), 0.0])
        return ReferencePoint(eta=eta, eta_dot=eta_dot, eta_ddot=eta_ddot)


@dataclass(frozen=True)
class FigureEight:
    """Figure-eight (lemniscate of Gerono): x = a sin(w t), y = (a / 2) sin(2 w t).

    Starts at the origin; yaw follows the velocity direction (continuous, unwrapped), so the
    vehicle always faces where it goes.
    """

    size_m: float = 4.0
    rate_rad_s: float = np.pi / 60
    duration: float = 120.0
    name: str = "figure8"

    @property
    def duration_s(self) -> float:
        return self.duration

    def _xy(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        a, w = self.size_m, self.rate_rad_s
        p = np.array([a * np.sin(w * t), 0.5 * a * np.sin(2 * w * t)])
        v = np.array([a * w * np.cos(w * t), a * w * np.cos(2 * w * t)])
        acc = np.array([-a * w * w * np.sin(w * t), -2 * a * w * w * np.sin(2 * w * t)])
        return p, v, acc

    @cached_property
    def _unwrapped_yaw_table(self) -> tuple[FloatArray, FloatArray]:
        grid = np.linspace(0.0, self.duration, max(int(self.duration * 20), 2))
        vx = np.cos(self.rate_rad_s * grid)
        vy = np.cos(2 * self.rate_rad_s * grid)
        return grid, np.unwrap(np.arctan2(vy, vx))

    def _yaw(self, t: float) -> float:
        """Heading along the velocity, continuous in time (unwrapped against a fine table)."""
        _, v, _ = self._xy(t)
        raw = float(np.arctan2(v[1], v[0]))
        grid, table = self._unwrapped_yaw_table
        base = float(np.interp(t, grid, table))
        return base + float(np.angle(np.exp(1j * (raw - base))))

    def sample(self, time_s: float) -> ReferencePoint:
        t = min(max(time_s, 0.0), self.duration)
        p, v, acc = self._xy(t)
        speed2 = float(v @ v)
        yaw = self._yaw(t)
        if time_s >= self.duration:
            return at_rest(np.array([p[0], p[1], yaw]))
        yaw_rate = float(v[0] * acc[1] - v[1] * acc[0]) / speed2
        # d/dt of (vx ay - vy ax) / |v|^2 with jerk j.
        a, w = self.size_m, self.rate_rad_s
        jerk = np.array([-a * w**3 * np.cos(w * t), -4 * a * w**3 * np.cos(2 * w * t)])
        num = float(v[0] * jerk[1] - v[1] * jerk[0])
        yaw_acc = num / speed2 - yaw_rate * 2.0 * float(v @ acc) / speed2
        return ReferencePoint(
            eta=np.array([p[0], p[1], yaw]),
            eta_dot=np.array([v[0], v[1], yaw_rate]),
            eta_ddot=np.array([acc[0], acc[1], yaw_acc]),
        )


@dataclass(frozen=True)
class Line:
    """Straight line from `start` at constant speed along `heading_rad`, facing along it.

    An optional ramp (`ramp_s`) accelerates smoothly (cubic velocity blend) from rest so the
    required thrust stays finite at t = 0; `ramp_s = 0` is a pure constant-speed line.
    """

    start_m: tuple[float, float] = (0.0, 0.0)
    heading_rad: float = 0.0
    speed_m_s: float = 0.2
    ramp_s: float = 0.0
    duration: float = 60.0
    name: str = "line"

    @property
    def duration_s(self) -> float:
        return self.duration

    def _distance(self, t: float) -> tuple[float, float, float]:
        v, T = self.speed_m_s, self.ramp_s
        if T <= 0.0 or t >= T:
            shift = 0.5 * v * T if T > 0.0 else 0.0
            return v * t - shift, v, 0.0
        s = t / T
        # Velocity blend v (3 s^2 - 2 s^3): smooth start from rest.
        dist = v * T * (s**3 - 0.5 * s**4)
        return dist, v * (3 * s**2 - 2 * s**3), v * (6 * s - 6 * s**2) / T

    def sample(self, time_s: float) -> ReferencePoint:
        t = min(max(time_s, 0.0), self.duration)
        d, v, a = self._distance(t)
        c, s = np.cos(self.heading_rad), np.sin(self.heading_rad)
        x0, y0 = self.start_m
        eta = np.array([x0 + d * c, y0 + d * s, self.heading_rad])
        if time_s >= self.duration:
            return at_rest(eta)
        return ReferencePoint(
            eta=eta, eta_dot=np.array([v * c, v * s, 0.0]), eta_ddot=np.array([a * c, a * s, 0.0])
        )


@dataclass(frozen=True)
class Hold:
    """Station keeping at one pose."""

    eta_hold: tuple[float, float, float] = (0.0, 0.0, 0.0)
    duration: float = float("inf")
    name: str = "hold"

    @property
    def duration_s(self) -> float:
        return self.duration

    def sample(self, time_s: float) -> ReferencePoint:
        return at_rest(np.array(self.eta_hold, dtype=float))
