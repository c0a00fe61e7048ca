"""First-order Gauss-Markov current magnitude (paper eq. 22-23)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CurrentParams:
    """Current magnitude V in [speed_min, speed_max] m/s flowing towards `direction_rad` (NED).

    The paper's V_dot = w (Gaussian, variance `noise_variance`) is held constant over
    `hold_s` (the paper's 0.1 s sample) so the magnitude is piecewise linear and its
    derivative finite. Outside the bounds the drift is turned inwards (the paper's "-w"
    read as "towards the interval"), so V returns to [speed_min, speed_max].
    The paper does not give beta; the default 45 deg (towards north-east) loads both axes.
    """

    speed_min_m_s: float = 0.0
    """Lowest current speed V_min [m/s]."""
    speed_max_m_s: float = 0.1
    """Highest current speed V_max [m/s]."""
    speed_initial_m_s: float | None = None
    """Speed at the start; null: midway between V_min and V_max [m/s]."""
    noise_variance: float = 0.01
    """Variance of the white rate w driving the speed (the paper's 0.01)."""
    direction_rad: float = np.pi / 4
    """Direction the current flows towards, NED (the paper gives none) [rad]."""
    hold_s: float = 0.1
    """Each draw of w is held this long (the paper's sample) [s]."""

    def __post_init__(self) -> None:
        if not self.speed_min_m_s <= self.speed_max_m_s:
            raise ValueError("speed_min_m_s must not exceed speed_max_m_s")
        if self.noise_variance < 0 or self.hold_s <= 0:
            raise ValueError("noise_variance must be >= 0 and hold_s > 0")


class GaussMarkovCurrent:
    """Earth-frame current velocity, advanced in holds of `hold_s` seconds."""

    def __init__(self, params: CurrentParams, rng: np.random.Generator) -> None:
        self.params = params
        self._rng = rng
        v0 = params.speed_initial_m_s
        self.speed_m_s = 0.5 * (params.speed_min_m_s + params.speed_max_m_s) if v0 is None else v0
        self.rate_m_s2 = 0.0
        self._hold_left_s = 0.0
        self._direction = np.array([np.cos(params.direction_rad), np.sin(params.direction_rad)])

    def _new_rate(self) -> None:
        p = self.params
        w = float(self._rng.normal(0.0, np.sqrt(p.noise_variance)))
        if self.speed_m_s > p.speed_max_m_s:
            w = -abs(w)
        elif self.speed_m_s < p.speed_min_m_s:
            w = abs(w)
        self.rate_m_s2 = w
        self._hold_left_s = p.hold_s

    def segment(self, dt_s: float) -> tuple[float, float]:
        """Speed at the start of the next `dt_s` and its (constant) rate over it.

        `dt_s` must not cross a hold boundary; `advance` is called after integrating.
        """
        if self._hold_left_s <= 1e-12:
            self._new_rate()
        return self.speed_m_s, self.rate_m_s2

    def max_step_s(self) -> float:
        return self._hold_left_s if self._hold_left_s > 1e-12 else self.params.hold_s

    def advance(self, dt_s: float) -> None:
        self.speed_m_s += self.rate_m_s2 * dt_s
        self._hold_left_s -= dt_s

    def velocity_earth_m_s(self, speed_m_s: float | None = None) -> np.ndarray:
        """[v_north, v_east] of the current for a speed (default: the present one)."""
        s = self.speed_m_s if speed_m_s is None else speed_m_s
        result: np.ndarray = s * self._direction
        return result

    @property
    def direction_earth(self) -> np.ndarray:
        return self._direction
