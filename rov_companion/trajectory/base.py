"""The reference the controller tracks: eta_ref, eta_dot_ref, eta_ddot_ref at a time."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ReferencePoint:
    """Reference pose [x_m, y_m, yaw_rad] (NED) with its first and second time derivatives."""

    eta: FloatArray
    eta_dot: FloatArray
    eta_ddot: FloatArray


class Trajectory(Protocol):
    """A reference defined on [0, duration_s]; beyond the end it holds the final pose at rest."""

    @property
    def name(self) -> str: ...

    @property
    def duration_s(self) -> float: ...

    def sample(self, time_s: float) -> ReferencePoint: ...


def wrap_angle_rad(angle_rad: float | FloatArray) -> FloatArray:
    """Wrap to (-pi, pi]."""
    a = np.asarray(angle_rad, dtype=float)
    wrapped: FloatArray = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    return wrapped


def at_rest(eta: FloatArray) -> ReferencePoint:
    return ReferencePoint(
        eta=np.asarray(eta, dtype=float), eta_dot=np.zeros(3), eta_ddot=np.zeros(3)
    )
