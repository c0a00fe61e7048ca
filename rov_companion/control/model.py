"""Nominal rigid-body model of the vehicle in the horizontal plane (paper eq. 3-6).

Frames: eta = [x_m, y_m, psi_rad] in the earth frame (NED, x north, y east, yaw about down);
nu = [u_m_s, v_m_s, r_rad_s] in the body frame. Only the rigid-body part is known to the
controller; added mass, damping and currents are the lumped disturbance d (eq. 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RigidBodyParams:
    """Inertial parameters known to the controller (paper, simulation section).

    `added_mass` [kg, kg, kg m^2] (surge, sway, yaw; 0 in the paper, whose FBL uses the
    rigid body only) is added to the diagonal of M_hRB when known, e.g. identified
    (`rov_companion.control.identify`): the FBL then cancels the inertia the vehicle has in the
    water and the observer carries only damping, the added-mass Coriolis terms and currents.
    """

    mass_kg: float = 10.0
    """Rigid-body mass m [kg]."""
    inertia_z_kg_m2: float = 2.0
    """Rigid-body yaw inertia I_z [kg m^2]."""
    cg_body_m: tuple[float, float] = (0.01, 0.01)
    """Centre of gravity r_g = [x_g, y_g] in the body frame [m]."""
    added_mass: tuple[float, float, float] = field(
        default=(0.0, 0.0, 0.0), metadata={"in_run_id": "unless_default"}
    )
    """Added mass known to the controller, surge, sway, yaw [kg, kg, kg m^2], added to M_hRB's
    diagonal (0 in the paper; set by identification)."""

    def __post_init__(self) -> None:
        if any(not a >= 0.0 for a in self.added_mass):
            raise ValueError("added_mass: each must be >= 0")


@dataclass(frozen=True)
class ThrusterGeometry:
    """Horizontal thrusters: position in the body frame and force direction (paper Fig. 1).

    Thruster i at (x_i, y_i) pushing along angle gamma_i gives the body wrench column
    [cos gamma_i, sin gamma_i, x_i sin gamma_i - y_i cos gamma_i]. The defaults are the
    paper's L_h = 0.145 m, W_h = 0.1 m and gamma = [-pi/4, pi/4, 3pi/4, -3pi/4].
    """

    positions_body_m: tuple[tuple[float, float], ...] = (
        (0.145, 0.1),
        (0.145, -0.1),
        (-0.145, -0.1),
        (-0.145, 0.1),
    )
    """Each horizontal thruster's position [x_i, y_i] in the body frame, paper numbering [m]."""
    angles_rad: tuple[float, ...] = (-np.pi / 4, np.pi / 4, 3 * np.pi / 4, -3 * np.pi / 4)
    """Each thruster's force direction gamma_i in the body frame [rad]."""

    def B_h(self) -> FloatArray:
        """Thrust configuration matrix B_h (3x4): tau_hF = B_h F_h (paper, after eq. 5)."""
        cols = []
        for (x, y), g in zip(self.positions_body_m, self.angles_rad, strict=True):
            cols.append([np.cos(g), np.sin(g), x * np.sin(g) - y * np.cos(g)])
        return np.array(cols, dtype=float).T


def rotation_J(yaw_rad: float) -> FloatArray:
    """J_h(psi): body to earth rotation in the horizontal plane (eq. 3)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_J_dot(yaw_rad: float, yaw_rate_rad_s: float) -> FloatArray:
    """Time derivative of J_h(psi) for psi_dot = r."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    result: FloatArray = yaw_rate_rad_s * np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])
    return result


def rigid_body_mass(p: RigidBodyParams) -> FloatArray:
    """M_hRB (Fossen 2011, 3-DOF with the centre of gravity at r_g = [x_g, y_g]), plus the
    known added mass on its diagonal (zero in the paper)."""
    m, iz = p.mass_kg, p.inertia_z_kg_m2
    xg, yg = p.cg_body_m
    M = np.array([[m, 0.0, -m * yg], [0.0, m, m * xg], [-m * yg, m * xg, iz]])
    result: FloatArray = M + np.diag(p.added_mass)
    return result


def rigid_body_coriolis(p: RigidBodyParams, nu: FloatArray) -> FloatArray:
    """Skew-symmetric C_hRB(nu) matching M_hRB (Fossen 2011, 3-DOF)."""
    m = p.mass_kg
    xg, yg = p.cg_body_m
    u, v, r = nu
    a = m * (xg * r + v)
    b = m * (u - yg * r)
    return np.array([[0.0, 0.0, -a], [0.0, 0.0, b], [a, -b, 0.0]])


class HorizontalModel:
    """Earth-frame form of the nominal model (eq. 6).

    eta_dd = -M_eta^-1 C_eta eta_d + M_eta^-1 B_eta F + d_M with
    M_eta = J M_hRB J^T, C_eta = J C_hRB(nu) J^T - M_eta Jdot J^T, B_eta = J B_h.
    """

    def __init__(self, rigid_body: RigidBodyParams, geometry: ThrusterGeometry) -> None:
        self.rigid_body = rigid_body
        self.geometry = geometry
        self.M_hRB = rigid_body_mass(rigid_body)
        self.M_hRB_inv = np.linalg.inv(self.M_hRB)
        self.B_h = geometry.B_h()
        if np.linalg.matrix_rank(self.B_h) < 3:
            raise ValueError("thruster geometry cannot produce every horizontal wrench (rank < 3)")
        self.B_h_pinv = np.linalg.pinv(self.B_h)
        # B_F = M_eta^-1 B_eta = J (M_hRB^-1 B_h): the part that does not depend on yaw.
        self.B_F_body = self.M_hRB_inv @ self.B_h

    def M_eta(self, yaw_rad: float) -> FloatArray:
        """M_eta = J M_hRB J^T (eq. 6)."""
        J = rotation_J(yaw_rad)
        return J @ self.M_hRB @ J.T

    def C_eta(self, yaw_rad: float, eta_dot: FloatArray) -> FloatArray:
        """C_eta = J C_hRB(nu) J^T - M_eta Jdot J^T with nu = J^T eta_dot (eq. 6)."""
        J = rotation_J(yaw_rad)
        nu = J.T @ eta_dot
        Jd = rotation_J_dot(yaw_rad, float(eta_dot[2]))
        return J @ rigid_body_coriolis(self.rigid_body, nu) @ J.T - self.M_eta(yaw_rad) @ Jd @ J.T

    def B_eta(self, yaw_rad: float) -> FloatArray:
        """B_eta = J B_h (eq. 6): rows 1-2 are cos(gamma_i + psi), sin(gamma_i + psi)."""
        return rotation_J(yaw_rad) @ self.B_h

    def B_eta_pinv(self, yaw_rad: float) -> FloatArray:
        """Moore-Penrose inverse of B_eta; for orthogonal J, (J B_h)^+ = B_h^+ J^T."""
        return self.B_h_pinv @ rotation_J(yaw_rad).T

    def B_F(self, yaw_rad: float) -> FloatArray:
        """B_F = M_eta^-1 B_eta (eq. 13)."""
        return rotation_J(yaw_rad) @ self.B_F_body

    def fbl_forces(
        self, yaw_rad: float, eta_dot: FloatArray, accel_earth: FloatArray
    ) -> FloatArray:
        """B_eta^+ (C_eta eta_dot + M_eta a): the thrust that gives the earth-frame acceleration
        a under the nominal model (eq. 11 with a = eta_ddot_ref - D_hat, F_mpc aside).

        Evaluated in the body frame (it runs every control step): with nu = J^T eta_dot and
        J^T Jdot nu = r (-v, u, 0), it is B_h^+ (C_hRB(nu) nu + M_hRB (J^T a - r (-v, u, 0))).
        """
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        vx, vy, r = float(eta_dot[0]), float(eta_dot[1]), float(eta_dot[2])
        u, v = c * vx + s * vy, -s * vx + c * vy
        ax, ay = float(accel_earth[0]), float(accel_earth[1])
        m = self.rigid_body.mass_kg
        xg, yg = self.rigid_body.cg_body_m
        a = m * (xg * r + v)
        b = m * (u - yg * r)
        accel_body = np.array([c * ax + s * ay + r * v, -s * ax + c * ay - r * u, accel_earth[2]])
        wrench = np.array([-a * r, b * r, a * u - b * v]) + self.M_hRB @ accel_body
        result: FloatArray = self.B_h_pinv @ wrench
        return result

    def known_acceleration(
        self, yaw_rad: float, eta_dot: FloatArray, forces_n: FloatArray
    ) -> FloatArray:
        """-M_eta^-1 C_eta eta_dot + M_eta^-1 B_eta F: eq. 6 without d_M (used by eq. 7).

        Evaluated in the body frame, which is the same quantity with fewer operations (it runs
        several times per control step): with nu = J^T eta_dot,
        J M_hRB^-1 (B_h F - C_hRB(nu) nu) + Jdot nu.
        """
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        vx, vy, r = float(eta_dot[0]), float(eta_dot[1]), float(eta_dot[2])
        u, v = c * vx + s * vy, -s * vx + c * vy
        m = self.rigid_body.mass_kg
        xg, yg = self.rigid_body.cg_body_m
        a = m * (xg * r + v)
        b = m * (u - yg * r)
        w = self.B_F_body @ forces_n - self.M_hRB_inv @ np.array([-a * r, b * r, a * u - b * v])
        return np.array(
            [
                c * w[0] - s * w[1] + r * (-s * u - c * v),
                s * w[0] + c * w[1] + r * (c * u - s * v),
                w[2],
            ]
        )
