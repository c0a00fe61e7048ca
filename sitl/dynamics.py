"""Truth model of the simulated vehicle: rigid body, added mass, damping and current.

This is the plant the controller is judged against (the paper's simulation model, eq. 1-2 in
the horizontal plane with the hydrodynamics of the simulation section), written from the
Newton-Euler equations independently of the controller's nominal model:

    M_RB nu_dot + c_RB(nu) + M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r = B_h F
    eta_dot = J(psi) nu,   nu_r = nu - J(psi)^T v_c

with v_c the earth-frame current. It is integrated with fixed-step RK4.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from sitl.current import CurrentParams, GaussMarkovCurrent

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TruthParams:
    """Physical parameters of the simulated vehicle (defaults: the paper's simulation)."""

    mass_kg: float = 10.0
    inertia_z_kg_m2: float = 2.0
    cg_body_m: tuple[float, float] = (0.01, 0.01)
    # Hydrodynamic derivatives (SI, negative by convention): added mass and linear damping.
    X_udot: float = -2.9
    Y_vdot: float = -3.0
    N_rdot: float = -3.3
    X_u: float = -7.2
    Y_v: float = -7.7
    N_r: float = -3.0
    # Quadratic damping X_|u|u etc. (0 in the paper; BlueROV2 about -141, -217, -1.5).
    X_uu: float = 0.0
    Y_vv: float = 0.0
    N_rr: float = 0.0
    thruster_positions_body_m: tuple[tuple[float, float], ...] = (
        (0.145, 0.1),
        (0.145, -0.1),
        (-0.145, -0.1),
        (-0.145, 0.1),
    )
    thruster_angles_rad: tuple[float, ...] = (-np.pi / 4, np.pi / 4, 3 * np.pi / 4, -3 * np.pi / 4)
    thruster_efficiency: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    thruster_time_constant_s: float = 0.0
    current: CurrentParams = field(default_factory=CurrentParams)
    substep_s: float = 0.01

    def scaled(
        self, mass: float = 1.0, inertia: float = 1.0, damping: float = 1.0, added_mass: float = 1.0
    ) -> TruthParams:
        """The same vehicle with mass, inertia, damping and added mass scaled (model mismatch)."""
        return replace(
            self,
            mass_kg=self.mass_kg * mass,
            inertia_z_kg_m2=self.inertia_z_kg_m2 * inertia,
            X_u=self.X_u * damping,
            Y_v=self.Y_v * damping,
            N_r=self.N_r * damping,
            X_uu=self.X_uu * damping,
            Y_vv=self.Y_vv * damping,
            N_rr=self.N_rr * damping,
            X_udot=self.X_udot * added_mass,
            Y_vdot=self.Y_vdot * added_mass,
            N_rdot=self.N_rdot * added_mass,
        )


@dataclass(frozen=True)
class TruthState:
    """True state at `time_s`: pose in NED, body velocity, current and applied thrust."""

    time_s: float
    eta: FloatArray  # [x_m, y_m, yaw_rad], earth frame
    nu: FloatArray  # [u_m_s, v_m_s, r_rad_s], body frame, over ground
    current_earth_m_s: FloatArray  # [north, east]
    thrust_applied_n: FloatArray  # per model thruster

    @property
    def eta_dot(self) -> FloatArray:
        c, s = np.cos(self.eta[2]), np.sin(self.eta[2])
        u, v, r = self.nu
        return np.array([c * u - s * v, s * u + c * v, r])


class TruthPlant:
    """Fixed-step RK4 integration of the truth model; `step(thrust_n, dt_s) -> TruthState`."""

    def __init__(
        self,
        params: TruthParams,
        eta0: FloatArray,
        nu0: FloatArray | None = None,
        seed: int = 0,
    ) -> None:
        self.params = params
        p = params
        xg, yg = p.cg_body_m
        m = p.mass_kg
        M_RB = np.array([[m, 0.0, -m * yg], [0.0, m, m * xg], [-m * yg, m * xg, p.inertia_z_kg_m2]])
        self._M_A = np.diag([-p.X_udot, -p.Y_vdot, -p.N_rdot])
        self._M_inv = np.linalg.inv(M_RB + self._M_A)
        cols = [
            [np.cos(g), np.sin(g), x * np.sin(g) - y * np.cos(g)]
            for (x, y), g in zip(p.thruster_positions_body_m, p.thruster_angles_rad, strict=True)
        ]
        self._B = np.array(cols).T * np.asarray(p.thruster_efficiency)
        self.current = GaussMarkovCurrent(p.current, np.random.default_rng(seed))
        self._time_s = 0.0
        self._eta = np.asarray(eta0, dtype=float).copy()
        self._nu = np.zeros(3) if nu0 is None else np.asarray(nu0, dtype=float).copy()
        self._thrust = np.zeros(self._B.shape[1])

    def _derivative(
        self,
        x: FloatArray,
        thrust_cmd_n: FloatArray,
        speed_m_s: float,
        rate_m_s2: float,
    ) -> FloatArray:
        p = self.params
        m = p.mass_kg
        xg, yg = p.cg_body_m
        psi = x[2]
        u, v, r = x[3:6]
        thrust = x[6:]
        c, s = np.cos(psi), np.sin(psi)
        d = self.current.direction_earth
        vc_e = speed_m_s * d
        vc_e_dot = rate_m_s2 * d
        # Body-frame current and its derivative: nu_c = J^T v_c, d/dt = J^T v_c_dot + Jdot^T v_c.
        nu_c = np.array([c * vc_e[0] + s * vc_e[1], -s * vc_e[0] + c * vc_e[1], 0.0])
        nu_c_dot = np.array(
            [
                c * vc_e_dot[0] + s * vc_e_dot[1] + r * (-s * vc_e[0] + c * vc_e[1]),
                -s * vc_e_dot[0] + c * vc_e_dot[1] + r * (-c * vc_e[0] - s * vc_e[1]),
                0.0,
            ]
        )
        ur, vr, rr = u - nu_c[0], v - nu_c[1], r
        # Rigid-body Coriolis/centripetal terms from Newton-Euler with the CG at (xg, yg).
        c_rb = np.array(
            [m * (-v * r - xg * r * r), m * (u * r - yg * r * r), m * (xg * u * r + yg * v * r)]
        )
        c_a = np.array(
            [
                p.Y_vdot * vr * rr,
                -p.X_udot * ur * rr,
                -p.Y_vdot * vr * ur + p.X_udot * ur * vr,
            ]
        )
        damping = np.array(
            [
                -(p.X_u + p.X_uu * abs(ur)) * ur,
                -(p.Y_v + p.Y_vv * abs(vr)) * vr,
                -(p.N_r + p.N_rr * abs(rr)) * rr,
            ]
        )
        tau = self._B @ thrust
        nu_dot = self._M_inv @ (tau - c_rb - c_a - damping + self._M_A @ nu_c_dot)
        eta_dot = np.array([c * u - s * v, s * u + c * v, r])
        if p.thruster_time_constant_s > 0.0:
            thrust_dot = (thrust_cmd_n - thrust) / p.thruster_time_constant_s
        else:
            thrust_dot = np.zeros_like(thrust)
        return np.concatenate([eta_dot, nu_dot, thrust_dot])

    def _rk4(self, x: FloatArray, thrust_cmd_n: FloatArray, h: float) -> FloatArray:
        v0, rate = self.current.segment(h)
        k1 = self._derivative(x, thrust_cmd_n, v0, rate)
        k2 = self._derivative(x + 0.5 * h * k1, thrust_cmd_n, v0 + 0.5 * h * rate, rate)
        k3 = self._derivative(x + 0.5 * h * k2, thrust_cmd_n, v0 + 0.5 * h * rate, rate)
        k4 = self._derivative(x + h * k3, thrust_cmd_n, v0 + h * rate, rate)
        self.current.advance(h)
        result: FloatArray = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return result

    def step(self, thrust_cmd_n: FloatArray, dt_s: float) -> TruthState:
        """Advance by `dt_s` with the thrusters commanded to `thrust_cmd_n` [N], held constant."""
        cmd = np.asarray(thrust_cmd_n, dtype=float)
        if cmd.shape != self._thrust.shape or not np.all(np.isfinite(cmd)):
            raise ValueError(f"thrust command must be {self._thrust.shape[0]} finite values")
        if self.params.thruster_time_constant_s <= 0.0:
            self._thrust = cmd.copy()
        x = np.concatenate([self._eta, self._nu, self._thrust])
        remaining = dt_s
        while remaining > 1e-12:
            h = min(self.params.substep_s, remaining, self.current.max_step_s())
            x = self._rk4(x, cmd, h)
            remaining -= h
            self._time_s += h
        self._eta, self._nu, self._thrust = x[0:3], x[3:6], x[6:]
        return self.state()

    def eta_ddot(self, thrust_cmd_n: FloatArray) -> FloatArray:
        """True earth-frame acceleration now, under `thrust_cmd_n`: J nu_dot + Jdot nu."""
        cmd = np.asarray(thrust_cmd_n, dtype=float)
        lagged = self.params.thruster_time_constant_s > 0.0
        x = np.concatenate([self._eta, self._nu, self._thrust if lagged else cmd])
        speed, rate = self.current.speed_m_s, self.current.rate_m_s2
        nu_dot = self._derivative(x, cmd, speed, rate)[3:6]
        c, s = np.cos(self._eta[2]), np.sin(self._eta[2])
        u, v, r = self._nu
        J = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        Jdot_nu = r * np.array([-s * u - c * v, c * u - s * v, 0.0])
        result: FloatArray = J @ nu_dot + Jdot_nu
        return result

    def state(self) -> TruthState:
        return TruthState(
            time_s=self._time_s,
            eta=self._eta.copy(),
            nu=self._nu.copy(),
            current_earth_m_s=self.current.velocity_earth_m_s(),
            thrust_applied_n=self._thrust.copy(),
        )
