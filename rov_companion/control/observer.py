"""Super-twisting (STA) disturbance observer (paper eq. 7-9).

The observer tracks the earth-frame velocity eta_dot with an internal state z driven by the
known part of eq. 6 plus the estimate D_hat of the lumped disturbance d_M:

    xi = z - eta_dot                                               (auxiliary variable)
    z_dot = -M_eta^-1 C_eta eta_dot + M_eta^-1 B_eta F + D_hat       (eq. 7)
    D_hat = -K1 sqrt|xi| sign(xi) + w,   w_dot = -K2 sign(xi)         (eq. 8)

The paper gives the continuous law only. At the control period the explicit-Euler step chatters
(its band is |xi| ~ (K1 dt / 2)^2); the default is the implicit (backward-Euler) step, which has
a closed form per axis (Brogliato, Polyakov, Efimov 2019): with a = z + dt (f + w) - eta_dot,
solve xi + dt K1 sqrt|xi| sign(xi) + dt^2 K2 sign(xi) = a, where sign(0) is the set [-1, 1].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

Discretization = Literal["implicit", "explicit"]


@dataclass(frozen=True)
class ObserverParams:
    """Gains K1, K2 (diagonals, per axis x, y, psi) and the discretization (paper Table 1)."""

    K1: tuple[float, float, float] = (10.0, 10.0, 8.0)
    K2: tuple[float, float, float] = (0.03, 0.02, 0.011)
    discretization: Discretization = "implicit"
    max_gap_s: float = 1.0  # a longer gap between updates restarts the observer

    def __post_init__(self) -> None:
        if len(self.K1) != 3 or len(self.K2) != 3:
            raise ValueError("observer: K1 and K2 need three entries (x, y, psi)")
        if min(self.K1) <= 0 or min(self.K2) <= 0:
            raise ValueError("observer: K1 and K2 must be positive")
        if self.discretization not in ("implicit", "explicit"):
            raise ValueError("observer: discretization must be 'implicit' or 'explicit'")


def implicit_sta_step(
    a: FloatArray, dt_s: float, K1: FloatArray, K2: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Solve xi + dt K1 sqrt|xi| sgn(xi) + dt^2 K2 sgn(xi) = a per axis.

    Returns (xi, sgn) where sgn is the selected element of sign(xi) (in [-1, 1] where xi = 0).
    """
    threshold = dt_s * dt_s * K2
    mag = np.abs(a)
    inside = mag <= threshold
    # sqrt|xi| = s solves s^2 + dt K1 s - (|a| - dt^2 K2) = 0, s >= 0.
    rest = np.maximum(mag - threshold, 0.0)
    root = 0.5 * (-dt_s * K1 + np.sqrt((dt_s * K1) ** 2 + 4.0 * rest))
    xi = np.where(inside, 0.0, np.sign(a) * root * root)
    sgn = np.where(inside, a / threshold, np.sign(a))
    return xi, sgn


class StaObserver:
    """Discrete STA observer; `update(time_s, eta_dot, known_accel) -> D_hat` [m/s^2, rad/s^2].

    `known_accel` is the known part of eq. 6, -M_eta^-1 C_eta eta_dot + M_eta^-1 B_eta F,
    evaluated with the force that will be applied until the next update: `update` uses the
    value passed at the previous call, so the caller passes it after choosing F (see
    `set_applied`).
    """

    def __init__(self, params: ObserverParams) -> None:
        self.params = params
        self._K1 = np.asarray(params.K1, dtype=float)
        self._K2 = np.asarray(params.K2, dtype=float)
        self.reset()

    def reset(self) -> None:
        self._z: FloatArray | None = None
        self._w = np.zeros(3)
        self._xi = np.zeros(3)
        self._known_accel = np.zeros(3)
        self._time_s = 0.0
        self.d_hat = np.zeros(3)

    @property
    def xi(self) -> FloatArray:
        return self._xi.copy()

    def set_applied(self, known_accel: FloatArray) -> None:
        """Record the known acceleration under the force chosen for the coming interval."""
        self._known_accel = np.asarray(known_accel, dtype=float).copy()

    def update(self, time_s: float, eta_dot: FloatArray) -> FloatArray:
        """Advance to `time_s` with the measured earth-frame velocity; returns D_hat."""
        eta_dot = np.asarray(eta_dot, dtype=float)
        dt = time_s - self._time_s
        if self._z is None or not 0.0 < dt <= self.params.max_gap_s:
            self._z = eta_dot.copy()
            self._w = np.zeros(3)
            self._xi = np.zeros(3)
            self._time_s = time_s
            self.d_hat = np.zeros(3)
            return self.d_hat.copy()
        f = self._known_accel
        if self.params.discretization == "implicit":
            a = self._z + dt * (f + self._w) - eta_dot
            xi, sgn = implicit_sta_step(a, dt, self._K1, self._K2)
            self._w = self._w - dt * self._K2 * sgn
            d_hat = -self._K1 * np.sqrt(np.abs(xi)) * np.sign(xi) + self._w
            self._z = self._z + dt * (f + d_hat)
        else:
            # Explicit Euler: the estimate of the previous sample drives z over the interval.
            prev = -self._K1 * np.sqrt(np.abs(self._xi)) * np.sign(self._xi) + self._w
            self._z = self._z + dt * (f + prev)
            self._w = self._w - dt * self._K2 * np.sign(self._xi)
            xi = self._z - eta_dot
            d_hat = -self._K1 * np.sqrt(np.abs(xi)) * np.sign(xi) + self._w
        self._xi = xi
        self._time_s = time_s
        self.d_hat = d_hat
        result: FloatArray = d_hat.copy()
        return result
