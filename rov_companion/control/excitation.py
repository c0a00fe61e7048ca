"""The identification programme: an adaptive multisine on a real station hold (pure).

Each axis (surge, sway, yaw) gets a multisine of its own four frequencies, interleaved so
that no two axes share one: the three axes are excited at once and stay separable in one
run, with energy where the vehicle responds (0.03-0.6 Hz at these masses and dampings) and
Schroeder phases keeping the crest factor, hence the peak thrust, low. Why not PRBS or a
chirp: a PRBS jumps between two levels every bit, which the thrusters' lag and dead band
smear, and its flat spectrum spends thrust where the vehicle barely moves; a chirp excites one
frequency at a time, so the axes must take turns and each frequency gets a moment of the run.

The hold: a PD loop on the feedback-linearised double integrator of each axis (the FBL of the
paper's eq. 11 with the weighed rigid body only, M_w = diag(m, m, I_z)), in the body frame:

    tau_hold = -M_w (omega_n^2 e + 2 zeta omega_n e_dot)

with e the body-frame offset from the start pose. omega_n (`hold_bandwidth_rad_s`, 1.0 rad/s
in surge and sway, 1.5 rad/s in yaw) sits inside the multisine's band: below it the hold
takes the slow parts of the excitation back (a 30 N component at 0.03 Hz would otherwise
move the vehicle metres), above it the vehicle moves as if free, which is what the fit needs.
On the real vehicle the added mass makes the loop slower than omega_n (sqrt(m / m_x), about
0.8) and the damping makes it better damped than zeta = 0.8; both keep it stable. The fit
does not care which part of the logged force the hold made.

The amplitude adapts (`AmplitudeGovernor`): per axis a scale in [`min_scale`, `max_scale`]
of the peak `amplitude`, starting at `initial_scale`; each step the axis's use of its bounds
(speed over `max_speed_m_s`, yaw rate over `max_yaw_rate_rad_s`, distance over
`max_distance_m`, their largest, held as a peak that decays in `peak_memory_s`) lowers the
scale with time constant `down_s` above `high_use`, raises it with `up_s` below `low_use`
(a vehicle far from its bounds, or thrusters with a dead band the small forces fall in,
gets up to `max_scale` x `amplitude`). Beyond a speed or yaw-rate
bound the axis still brakes instead of exciting; beyond the distance bound the programme ends
(`done` with the reason): a stop stays the answer to a real excursion.
`ExcitationProgramme.step(time_s, eta, nu) -> forces_n` gives the four thruster forces (paper
order) for one control step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rov_companion.control.model import ThrusterGeometry, rotation_J

FloatArray = NDArray[np.float64]

# Per axis (surge, sway, yaw), its frequencies [Hz].
FREQUENCIES_HZ = (
    (0.03, 0.09, 0.21, 0.45),
    (0.04, 0.11, 0.25, 0.50),
    (0.05, 0.13, 0.29, 0.60),
)


@dataclass(frozen=True)
class ExcitationLimits:
    """Bounds of the programme (body frame; units in the names)."""

    duration_s: float = 120.0
    amplitude: tuple[float, float, float] = (30.0, 30.0, 1.5)  # peak at scale 1 [N, N, N m]
    max_speed_m_s: float = 0.5
    max_yaw_rate_rad_s: float = 1.2
    max_distance_m: float = 4.0
    hold_bandwidth_rad_s: tuple[float, float, float] = (1.0, 1.0, 1.5)  # omega_n per axis
    hold_damping_ratio: float = 0.8
    brake_gain: tuple[float, float, float] = (40.0, 40.0, 2.0)  # [N s/m, N s/m, N m s/rad]
    thrust_min_n: float = -40.0
    thrust_max_n: float = 50.0
    initial_scale: float = 0.4
    min_scale: float = 0.05
    max_scale: float = 2.0  # far from every bound the peak may reach 2 x amplitude
    high_use: float = 0.6  # of a bound: above it the scale goes down
    low_use: float = 0.3  # below it the scale goes up
    down_s: float = 1.0
    up_s: float = 8.0
    peak_memory_s: float = 8.0

    def __post_init__(self) -> None:
        if not 0.0 < self.duration_s <= 120.0:
            raise ValueError("duration_s: must be in (0, 120] s")
        for name in ("max_speed_m_s", "max_yaw_rate_rad_s", "max_distance_m",
                     "hold_damping_ratio", "down_s", "up_s", "peak_memory_s"):  # fmt: skip
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name}: must be > 0")
        if any(not a >= 0.0 for a in self.amplitude):
            raise ValueError("amplitude: each must be >= 0")
        if any(not w > 0.0 for w in self.hold_bandwidth_rad_s):
            raise ValueError("hold_bandwidth_rad_s: each must be > 0")
        if not 0.0 < self.min_scale <= self.initial_scale <= self.max_scale:
            raise ValueError("initial_scale: must be in [min_scale, max_scale], min_scale > 0")
        if not 0.0 < self.low_use < self.high_use < 1.0:
            raise ValueError("low_use, high_use: must be 0 < low_use < high_use < 1")


def _schroeder_phases(n: int) -> FloatArray:
    k = np.arange(1, n + 1)
    return -np.pi * k * (k - 1) / n


class AmplitudeGovernor:
    """The per-axis amplitude scale of the module docstring (surge, sway, yaw)."""

    def __init__(self, limits: ExcitationLimits) -> None:
        self.limits = limits
        self.scale: FloatArray = np.full(3, limits.initial_scale)
        self.peak_use = np.zeros(3)
        self._last_s: float | None = None

    def update(self, time_s: float, use: FloatArray) -> FloatArray:
        """The scales after a step at `time_s` whose bound use per axis is `use` (0: at
        rest, 1: at a bound)."""
        lim = self.limits
        dt = 0.0 if self._last_s is None else max(0.0, time_s - self._last_s)
        self._last_s = time_s
        self.peak_use = np.maximum(
            np.asarray(use, float), self.peak_use * math.exp(-dt / lim.peak_memory_s)
        )
        down = self.peak_use > lim.high_use
        up = self.peak_use < lim.low_use
        self.scale[down] *= math.exp(-dt / lim.down_s)
        self.scale[up] *= math.exp(dt / lim.up_s)
        self.scale = np.clip(self.scale, lim.min_scale, lim.max_scale)
        scale: FloatArray = self.scale
        return scale


class ExcitationProgramme:
    """One run of the programme from the start pose `eta0` (NED: x_m, y_m, yaw_rad), for a
    vehicle of weighed rigid-body `mass_kg` and `inertia_z_kg_m2` (the hold's M_w)."""

    def __init__(
        self,
        limits: ExcitationLimits,
        geometry: ThrusterGeometry,
        eta0: FloatArray,
        mass_kg: float,
        inertia_z_kg_m2: float,
    ) -> None:
        self.limits = limits
        self._B_pinv = np.linalg.pinv(geometry.B_h())
        self._eta0 = np.asarray(eta0, dtype=float).copy()
        self._phases = [_schroeder_phases(len(f)) for f in FREQUENCIES_HZ]
        # Each axis's unit-peak normalisation, measured over the whole programme.
        t = np.arange(0.0, limits.duration_s, 0.01)
        self._norm = [float(np.max(np.abs(self._raw(axis, t)))) for axis in range(3)]
        w = np.asarray(limits.hold_bandwidth_rad_s)
        m_w = np.array([mass_kg, mass_kg, inertia_z_kg_m2])
        self.hold_kp = m_w * w**2  # [N/m, N/m, N m/rad]
        self.hold_kd = m_w * 2.0 * limits.hold_damping_ratio * w  # [N s/m, N s/m, N m s/rad]
        self.governor = AmplitudeGovernor(limits)
        self.max_distance_m = 0.0
        self.done = ""

    def _raw(self, axis: int, t: FloatArray | float) -> FloatArray:
        f = np.asarray(FREQUENCIES_HZ[axis])
        tt = np.asarray(t, dtype=float)[..., None]
        result: FloatArray = np.sum(np.sin(2 * np.pi * f * tt + self._phases[axis]), axis=-1)
        return result

    def wrench(self, time_s: float, scale: FloatArray | None = None) -> FloatArray:
        """The multisine alone: body wrench [N, N, N m] at `time_s`, peak = amplitude x scale
        (scale 1 per axis unless given)."""
        a = np.asarray(self.limits.amplitude) * (np.ones(3) if scale is None else scale)
        return np.array([a[i] * float(self._raw(i, time_s)) / self._norm[i] for i in range(3)])

    def step(self, time_s: float, eta: FloatArray, nu: FloatArray) -> FloatArray:
        """Thruster forces [N] (paper order) for the step at `time_s`; zeros once `done`."""
        lim = self.limits
        offset = np.asarray(eta, dtype=float) - self._eta0
        offset[2] = math.remainder(offset[2], 2 * math.pi)
        if not self.done and time_s >= lim.duration_s:
            self.done = f"programme complete ({lim.duration_s:g} s)"
        distance = math.hypot(offset[0], offset[1])
        self.max_distance_m = max(self.max_distance_m, distance)
        if not self.done and distance > lim.max_distance_m:
            self.done = f"{distance:.2f} m from the start, beyond {lim.max_distance_m:g} m"
        if self.done:
            return np.zeros(self._B_pinv.shape[0])
        nu = np.asarray(nu, dtype=float)
        bounds = np.array([lim.max_speed_m_s, lim.max_speed_m_s, lim.max_yaw_rate_rad_s])
        use = np.abs(nu) / bounds
        use[:2] = np.maximum(use[:2], distance / lim.max_distance_m)
        scale = self.governor.update(time_s, use)
        body_offset = rotation_J(float(eta[2])).T @ offset
        tau = self.wrench(time_s, scale) - self.hold_kp * body_offset - self.hold_kd * nu
        for i in range(3):
            if abs(nu[i]) > bounds[i]:
                tau[i] = -lim.brake_gain[i] * float(nu[i])
        forces: FloatArray = np.clip(self._B_pinv @ tau, lim.thrust_min_n, lim.thrust_max_n)
        return forces
