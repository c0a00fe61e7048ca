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

import math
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
    """Super-twisting gain K1 per axis x, y, psi (eq. 8, Table 1)."""
    K2: tuple[float, float, float] = (0.03, 0.02, 0.011)
    """Super-twisting gain K2 per axis x, y, psi (eq. 9, Table 1)."""
    discretization: Discretization = "implicit"
    """`implicit` (backward Euler, closed form per axis; the default) or `explicit` (the literal
    scheme, which chatters at dt = 0.1 s)."""
    max_gap_s: float = 1.0  # a longer gap between updates restarts the observer
    """A longer gap between updates restarts the observer [s]."""

    def __post_init__(self) -> None:
        if len(self.K1) != 3 or len(self.K2) != 3:
            raise ValueError("observer: K1 and K2 need three entries (x, y, psi)")
        if min(self.K1) <= 0 or min(self.K2) <= 0:
            raise ValueError("observer: K1 and K2 must be positive")
        if self.discretization not in ("implicit", "explicit"):
            raise ValueError("observer: discretization must be 'implicit' or 'explicit'")


def implicit_sta_axis(a: float, dt_s: float, k1: float, k2: float) -> tuple[float, float]:
    """Solve xi + dt k1 sqrt|xi| sgn(xi) + dt^2 k2 sgn(xi) = a on one axis: (xi, sgn), where
    sgn is the selected element of sign(xi) (in [-1, 1] where xi = 0). Scalar: it runs three
    times a control step, where numpy's per-call cost outweighs the arithmetic."""
    threshold = dt_s * dt_s * k2
    mag = abs(a)
    if mag <= threshold:
        return 0.0, a / threshold
    # sqrt|xi| = s solves s^2 + dt k1 s - (|a| - dt^2 k2) = 0, s >= 0.
    g = dt_s * k1
    root = 0.5 * (-g + math.sqrt(g * g + 4.0 * (mag - threshold)))
    sign = math.copysign(1.0, a)
    return sign * root * root, sign


def implicit_sta_step(
    a: FloatArray, dt_s: float, K1: FloatArray, K2: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """`implicit_sta_axis` on every axis of a: (xi, sgn) as arrays."""
    pairs = [
        implicit_sta_axis(float(ai), dt_s, float(k1), float(k2))
        for ai, k1, k2 in zip(a, K1, K2, strict=True)
    ]
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])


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
        # Rounded to the microsecond: the interval between two samples stamped in milliseconds
        # then does not depend on how long after boot they were taken (a difference of two
        # large floats carries their rounding), so a flight started later flies the same.
        dt = round(time_s - self._time_s, 6)
        if self._z is None or not 0.0 < dt <= self.params.max_gap_s:
            self._z = eta_dot.copy()
            self._w = np.zeros(3)
            self._xi = np.zeros(3)
            self._time_s = time_s
            self.d_hat = np.zeros(3)
            return self.d_hat.copy()
        f = self._known_accel
        if self.params.discretization == "implicit":
            xi, d_hat = self._implicit_update(self._z, dt, f, eta_dot)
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

    def _implicit_update(
        self, z_prev: FloatArray, dt: float, f: FloatArray, eta_dot: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """The backward-Euler step (module docstring) per axis on floats: (xi, D_hat); z, w
        updated. a = z + dt (f + w) - eta_dot, w -= dt K2 sgn, D_hat = -K1 sqrt|xi| sign xi + w,
        z += dt (f + D_hat)."""
        z, w, fa, v = z_prev.tolist(), self._w.tolist(), f.tolist(), eta_dot.tolist()
        K1, K2 = self.params.K1, self.params.K2
        xi, d_hat = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        for i in range(3):
            x, sgn = implicit_sta_axis(z[i] + dt * (fa[i] + w[i]) - v[i], dt, K1[i], K2[i])
            w[i] = w[i] - dt * K2[i] * sgn
            sign_x = (x > 0.0) - (x < 0.0)
            d_hat[i] = -K1[i] * math.sqrt(abs(x)) * sign_x + w[i]
            z[i] = z[i] + dt * (fa[i] + d_hat[i])
            xi[i] = x
        self._z, self._w = np.array(z), np.array(w)
        return np.array(xi), np.array(d_hat)
