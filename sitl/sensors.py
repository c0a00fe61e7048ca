"""What the simulated vehicle's navigation reports: the truth plus seeded measurement noise.

The noise is added to what the autopilot emulation reports over MAVLink, never to the truth
log. Depth, roll and pitch are held constant by the simulated depth hold and reported as such.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from sitl.dynamics import TruthState


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the white measurement noise (0 = exact)."""

    pos_m: float = 0.0
    """White noise on the reported position (standard deviation; 0: exact) [m]."""
    vel_m_s: float = 0.0
    """White noise on the reported velocity [m/s]."""
    yaw_rad: float = 0.0
    """White noise on the reported yaw [rad]."""
    yaw_rate_rad_s: float = 0.0
    """White noise on the reported yaw rate [rad/s]."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"{f.name}: must be a finite standard deviation >= 0")


@dataclass(frozen=True)
class NavMeasurement:
    """The vehicle's navigation solution as its autopilot would report it.

    Position and velocity are in NED from the EKF origin (x north, y east, z down);
    yaw is wrapped to (-pi, pi].
    """

    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    yaw_rate_rad_s: float


def wrap_pi(angle_rad: float) -> float:
    """The angle wrapped to (-pi, pi]."""
    wrapped = math.remainder(angle_rad, math.tau)
    return math.pi if wrapped == -math.pi else wrapped


class Sensors:
    """Turns a true state into a noisy `NavMeasurement` (one draw per channel per call)."""

    def __init__(
        self,
        noise: SensorNoise,
        rng: np.random.Generator,
        depth_m: float,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
    ) -> None:
        self._noise = noise
        self._rng = rng
        self._depth_m = depth_m
        self._roll_rad = roll_rad
        self._pitch_rad = pitch_rad

    def measure(self, truth: TruthState) -> NavMeasurement:
        n = self._noise
        pos = self._rng.normal(0.0, n.pos_m, 2) if n.pos_m > 0.0 else np.zeros(2)
        vel = self._rng.normal(0.0, n.vel_m_s, 2) if n.vel_m_s > 0.0 else np.zeros(2)
        yaw_noise = float(self._rng.normal(0.0, n.yaw_rad)) if n.yaw_rad > 0.0 else 0.0
        rate_noise = (
            float(self._rng.normal(0.0, n.yaw_rate_rad_s)) if n.yaw_rate_rad_s > 0.0 else 0.0
        )
        vel_true = truth.eta_dot
        return NavMeasurement(
            pos_ned_m=(
                float(truth.eta[0] + pos[0]),
                float(truth.eta[1] + pos[1]),
                self._depth_m,
            ),
            vel_ned_m_s=(float(vel_true[0] + vel[0]), float(vel_true[1] + vel[1]), 0.0),
            roll_rad=self._roll_rad,
            pitch_rad=self._pitch_rad,
            yaw_rad=wrap_pi(float(truth.eta[2]) + yaw_noise),
            yaw_rate_rad_s=float(truth.nu[2]) + rate_noise,
        )
