"""Truth model of the simulated vehicle: rigid body, added mass, damping and current.

This is the plant the controller is judged against (the paper's simulation model, eq. 1-2 in
the horizontal plane with the hydrodynamics of the simulation section), written from the
Newton-Euler equations independently of the controller's nominal model:

    M_RB nu_dot + c_RB(nu) + M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r = B_h F
    eta_dot = J(psi) nu,   nu_r = nu - J(psi)^T v_c

with v_c the earth-frame current. It is integrated with fixed-step RK4.

The thrusters (`ThrusterModel`) turn each servo pulse into a force along the thruster's axis
through the world's own thrust-vs-PWM data (`sitl/data/<name>.csv`, monotone cubic
interpolation), an ESC dead band around neutral and a per-thruster factor on reverse thrust;
efficiency and the first-order lag act in the plant, so they hold for forces given directly
too. The controller has a T200 curve of its own; nothing here imports it, so a world may have
thrusters the controller does not know.

Beyond the paper's form (diagonal added mass, linear and quadratic damping per axis), a world
may have hydrodynamics of another form: M_A with the sway-yaw term Y_rdot = N_vdot (and C_A to
match, Fossen 2011 eq. 6.51 in 3 DOF), linear sway-yaw coupling Y_r, N_v, and bluff-body drag
1/2 rho C_d A |nu_r| on the body's projected areas, whose sway part acts at a centre of pressure
off the body origin (a yaw moment from sway).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import PchipInterpolator

from sitl.current import CurrentParams, GaussMarkovCurrent

FloatArray = NDArray[np.float64]


# A field added after sweep results were shipped: it enters a run's id only when it is not
# at its default, so the shipped results keep their ids (rov_companion.lab.sweep.results).
_NEW = {"in_run_id": "unless_default"}


@dataclass(frozen=True)
class TruthParams:
    """Physical parameters of the simulated vehicle (defaults: the paper's simulation)."""

    mass_kg: float = 10.0
    """Rigid-body mass of the simulated vehicle [kg]."""
    inertia_z_kg_m2: float = 2.0
    """Rigid-body yaw inertia [kg m^2]."""
    cg_body_m: tuple[float, float] = (0.01, 0.01)
    """Centre of gravity [x_g, y_g] in the body frame [m]."""
    # Hydrodynamic derivatives (SI, negative by convention): added mass and linear damping.
    X_udot: float = -2.9
    """Added mass in surge, X_u-dot (negative by convention) [kg]."""
    Y_vdot: float = -3.0
    """Added mass in sway, Y_v-dot [kg]."""
    N_rdot: float = -3.3
    """Added inertia in yaw, N_r-dot [kg m^2]."""
    X_u: float = -7.2
    """Linear surge damping X_u (negative) [N s/m]."""
    Y_v: float = -7.7
    """Linear sway damping Y_v [N s/m]."""
    N_r: float = -3.0
    """Linear yaw damping N_r [N m s/rad]."""
    # Quadratic damping X_|u|u etc. (0 in the paper; BlueROV2 about -141, -217, -1.5).
    X_uu: float = 0.0
    """Quadratic surge damping X_|u|u (0 in the paper; BlueROV2 about -141) [N s^2/m^2]."""
    Y_vv: float = 0.0
    """Quadratic sway damping Y_|v|v (BlueROV2 about -217) [N s^2/m^2]."""
    N_rr: float = 0.0
    """Quadratic yaw damping N_|r|r (BlueROV2 about -1.5) [N m s^2/rad^2]."""
    thruster_positions_body_m: tuple[tuple[float, float], ...] = (
        (0.145, 0.1),
        (0.145, -0.1),
        (-0.145, -0.1),
        (-0.145, 0.1),
    )
    """Each horizontal thruster's position in the body frame, paper numbering [m]."""
    thruster_angles_rad: tuple[float, ...] = (-np.pi / 4, np.pi / 4, 3 * np.pi / 4, -3 * np.pi / 4)
    """Each thruster's force direction in the body frame [rad]."""
    thruster_efficiency: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    """Each thruster's thrust as a share of the curve's (1: as the curve)."""
    thruster_time_constant_s: float = 0.0
    """First-order lag of each thruster's thrust (0: none) [s]."""
    current: CurrentParams = field(default_factory=CurrentParams)
    """The water current: a Gauss-Markov magnitude towards a fixed direction."""
    substep_s: float = 0.01
    """Largest integration (RK4) step within a simulator step [s]."""
    Y_rdot: float = field(default=0.0, metadata=_NEW)
    """Sway-yaw added mass Y_rdot = N_vdot, the off-diagonal term of M_A [kg m]."""
    Y_r: float = field(default=0.0, metadata=_NEW)
    """Linear sway force from yaw rate, the coupling term of D [N s/rad]."""
    N_v: float = field(default=0.0, metadata=_NEW)
    """Linear yaw moment from sway speed, the coupling term of D [N s]."""
    drag_coefficients: tuple[float, float] = field(default=(0.0, 0.0), metadata=_NEW)
    """Bluff-body drag coefficients C_d in surge and sway, of 1/2 rho C_d A |nu_r| nu_r [-]."""
    drag_areas_m2: tuple[float, float] = field(default=(0.0, 0.0), metadata=_NEW)
    """Projected areas A facing surge (front) and sway (side) [m^2]."""
    centre_of_pressure_x_m: float = field(default=0.0, metadata=_NEW)
    """Where the sway drag acts, ahead of the body origin: the yaw moment x_cp Y_drag [m]."""
    water_density_kg_m3: float = field(default=1000.0, metadata=_NEW)
    """Water density rho of the drag [kg/m^3]."""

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
            Y_r=self.Y_r * damping,
            N_v=self.N_v * damping,
            drag_coefficients=(
                self.drag_coefficients[0] * damping,
                self.drag_coefficients[1] * damping,
            ),
            X_udot=self.X_udot * added_mass,
            Y_vdot=self.Y_vdot * added_mass,
            N_rdot=self.N_rdot * added_mass,
            Y_rdot=self.Y_rdot * added_mass,
        )

    def added_mass_matrix(self) -> FloatArray:
        """M_A in the horizontal plane, symmetric with the sway-yaw term [kg, kg m, kg m^2]."""
        return -np.array(
            [
                [self.X_udot, 0.0, 0.0],
                [0.0, self.Y_vdot, self.Y_rdot],
                [0.0, self.Y_rdot, self.N_rdot],
            ]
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
        self._M_A = p.added_mass_matrix()
        self._M_inv = np.linalg.inv(M_RB + self._M_A)
        cols = [
            [np.cos(g), np.sin(g), x * np.sin(g) - y * np.cos(g)]
            for (x, y), g in zip(p.thruster_positions_body_m, p.thruster_angles_rad, strict=True)
        ]
        self._B = np.array(cols).T * np.asarray(p.thruster_efficiency)
        # The derivative runs 40 times per 0.1 s step: plain floats beat small numpy arrays.
        self._B_rows = [list(map(float, row)) for row in self._B]
        self._M_inv_rows = [list(map(float, row)) for row in self._M_inv]
        self._M_A_current = (-p.X_udot, -p.Y_vdot, -p.Y_rdot)
        half_rho = 0.5 * p.water_density_kg_m3
        (cd_x, cd_y), (area_x, area_y) = p.drag_coefficients, p.drag_areas_m2
        self._drag = (half_rho * cd_x * area_x, half_rho * cd_y * area_y)
        self.current = GaussMarkovCurrent(p.current, np.random.default_rng(seed))
        self._direction = tuple(map(float, self.current.direction_earth))
        self._time_s = 0.0
        self._eta = np.asarray(eta0, dtype=float).copy()
        self._nu = np.zeros(3) if nu0 is None else np.asarray(nu0, dtype=float).copy()
        self._thrust = np.zeros(self._B.shape[1])

    def _derivative(
        self,
        x: list[float],
        thrust_cmd_n: list[float],
        speed_m_s: float,
        rate_m_s2: float,
    ) -> list[float]:
        p = self.params
        m = p.mass_kg
        xg, yg = p.cg_body_m
        psi, u, v, r = x[2], x[3], x[4], x[5]
        thrust = x[6:]
        c, s = math.cos(psi), math.sin(psi)
        dn, de = self._direction
        vcn, vce = speed_m_s * dn, speed_m_s * de
        vcn_dot, vce_dot = rate_m_s2 * dn, rate_m_s2 * de
        # Body-frame current and its derivative: nu_c = J^T v_c, d/dt = J^T v_c_dot + Jdot^T v_c.
        uc = c * vcn + s * vce
        vc = -s * vcn + c * vce
        uc_dot = c * vcn_dot + s * vce_dot + r * (-s * vcn + c * vce)
        vc_dot = -s * vcn_dot + c * vce_dot + r * (-c * vcn - s * vce)
        ur, vr, rr = u - uc, v - vc, r
        # Rigid-body Coriolis/centripetal terms from Newton-Euler with the CG at (xg, yg).
        c_rb = (m * (-v * r - xg * r * r), m * (u * r - yg * r * r), m * (xg * u * r + yg * v * r))
        # C_A(nu_r) nu_r with M_A's sway-yaw term (Fossen 2011 eq. 6.51, 3 DOF).
        sway_yaw = p.Y_vdot * vr + p.Y_rdot * rr
        c_a = (sway_yaw * rr, -p.X_udot * ur * rr, -sway_yaw * ur + p.X_udot * ur * vr)
        # Bluff-body drag grows with the speed through the water, not with each axis' own.
        speed = math.sqrt(ur * ur + vr * vr)
        drag_x, drag_y = self._drag[0] * speed * ur, self._drag[1] * speed * vr
        damping = (
            -(p.X_u + p.X_uu * abs(ur)) * ur + drag_x,
            -(p.Y_v + p.Y_vv * abs(vr)) * vr - p.Y_r * rr + drag_y,
            -(p.N_r + p.N_rr * abs(rr)) * rr - p.N_v * vr + p.centre_of_pressure_x_m * drag_y,
        )
        added = (
            self._M_A_current[0] * uc_dot,
            self._M_A_current[1] * vc_dot,
            self._M_A_current[2] * vc_dot,
        )
        force = [
            sum(b * f for b, f in zip(self._B_rows[i], thrust, strict=True))
            - c_rb[i]
            - c_a[i]
            - damping[i]
            + added[i]
            for i in range(3)
        ]
        nu_dot = [sum(a * f for a, f in zip(row, force, strict=True)) for row in self._M_inv_rows]
        eta_dot = [c * u - s * v, s * u + c * v, r]
        tc = p.thruster_time_constant_s
        if tc > 0.0:
            thrust_dot = [(cmd - f) / tc for cmd, f in zip(thrust_cmd_n, thrust, strict=True)]
        else:
            thrust_dot = [0.0] * len(thrust)
        return eta_dot + nu_dot + thrust_dot

    def _rk4(self, x: list[float], thrust_cmd_n: list[float], h: float) -> list[float]:
        v0, rate = self.current.segment(h)
        half = 0.5 * h
        k1 = self._derivative(x, thrust_cmd_n, v0, rate)
        k2 = self._derivative(
            [a + half * k for a, k in zip(x, k1, strict=True)], thrust_cmd_n, v0 + half * rate, rate
        )
        k3 = self._derivative(
            [a + half * k for a, k in zip(x, k2, strict=True)], thrust_cmd_n, v0 + half * rate, rate
        )
        k4 = self._derivative(
            [a + h * k for a, k in zip(x, k3, strict=True)], thrust_cmd_n, v0 + h * rate, rate
        )
        self.current.advance(h)
        sixth = h / 6.0
        return [
            a + sixth * (b + 2.0 * c + 2.0 * d + e)
            for a, b, c, d, e in zip(x, k1, k2, k3, k4, strict=True)
        ]

    def step(self, thrust_cmd_n: FloatArray, dt_s: float) -> TruthState:
        """Advance by `dt_s` with the thrusters commanded to `thrust_cmd_n` [N], held constant."""
        cmd_arr = np.asarray(thrust_cmd_n, dtype=float)
        if cmd_arr.shape != self._thrust.shape or not np.all(np.isfinite(cmd_arr)):
            raise ValueError(f"thrust command must be {self._thrust.shape[0]} finite values")
        if self.params.thruster_time_constant_s <= 0.0:
            self._thrust = cmd_arr.copy()
        cmd = cmd_arr.tolist()
        x = [*self._eta.tolist(), *self._nu.tolist(), *self._thrust.tolist()]
        remaining = dt_s
        while remaining > 1e-12:
            h = min(self.params.substep_s, remaining, self.current.max_step_s())
            x = self._rk4(x, cmd, h)
            remaining -= h
            self._time_s += h
        arr = np.array(x)
        self._eta, self._nu, self._thrust = arr[0:3], arr[3:6], arr[6:]
        return self.state()

    def eta_ddot(self, thrust_cmd_n: FloatArray) -> FloatArray:
        """True earth-frame acceleration now, under `thrust_cmd_n`: J nu_dot + Jdot nu."""
        cmd = np.asarray(thrust_cmd_n, dtype=float)
        lagged = self.params.thruster_time_constant_s > 0.0
        thrust = self._thrust if lagged else cmd
        x = [*self._eta.tolist(), *self._nu.tolist(), *thrust.tolist()]
        speed, rate = self.current.speed_m_s, self.current.rate_m_s2
        nu_dot = np.array(self._derivative(x, cmd.tolist(), speed, rate)[3:6])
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


# ---------------------------------------------------------------------- thrusters
DATA_DIR = Path(__file__).resolve().parent / "data"
PWM_NEUTRAL_US = 1500.0
DEFAULT_CURVE = "t200_16v"


def curve_path(curve: str) -> Path:
    """The CSV file of `curve`: a shipped name (a file of `sitl/data/`) or a path to a `.csv`."""
    if curve.endswith(".csv"):
        return Path(curve)
    return DATA_DIR / f"{curve}.csv"


def read_curve(path: Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The (pwm_us, thrust_n) points of a curve file ('#' lines are comments); ValueError."""
    try:
        lines = [r for r in path.read_text().splitlines() if r.strip() and not r.startswith("#")]
    except OSError as exc:
        raise ValueError(f"cannot read {path}: {exc.strerror}") from None
    try:
        rows = [(float(r["pwm_us"]), float(r["thrust_n"])) for r in csv.DictReader(lines)]
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"{path}: expected columns pwm_us and thrust_n with numbers") from None
    if len(rows) < 3:
        raise ValueError(f"{path}: a curve needs at least three points")
    pwm, thrust = np.array(rows).T
    if np.any(np.diff(pwm) <= 0.0) or np.any(np.diff(thrust) < 0.0):
        raise ValueError(f"{path}: PWM must increase and thrust must not decrease")
    if not pwm[0] < PWM_NEUTRAL_US < pwm[-1]:
        raise ValueError(f"{path}: the curve must span the neutral {PWM_NEUTRAL_US:g} us")
    return pwm, thrust


@dataclass(frozen=True)
class ThrusterModelConfig:
    """The world's thrusters between pulse and force (SITL file `world.thruster_model`)."""

    curve: str = DEFAULT_CURVE
    """Thrust-vs-PWM data: a name in sitl/data/ (t200_16v, t200_12v_scaled, quadratic_40n) or a
    path to a CSV file with columns pwm_us, thrust_n (relative to the SITL file's folder)."""
    dead_band_us: float = 0.0
    """Half-width of the ESC's dead band: a pulse within it of 1500 us gives no thrust [us]."""
    reverse_ratio: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    """Per thruster (the paper's order), the factor on the curve's reverse thrust [-]."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.dead_band_us <= 200.0:
            raise ValueError("dead_band_us: must be in [0, 200] us")
        if any(not 0.0 < r <= 1.5 for r in self.reverse_ratio):
            raise ValueError("reverse_ratio: each must be in (0, 1.5]")
        try:
            read_curve(curve_path(self.curve))
        except ValueError as exc:
            raise ValueError(f"curve: {exc}") from None


class ThrusterModel:
    """`thrust_n(index, pwm_us)`: the force [N] of thruster `index` (0-based, the paper's order)
    along its own axis for a pulse [us]; beyond the data the end values hold."""

    def __init__(self, config: ThrusterModelConfig) -> None:
        pwm, thrust = read_curve(curve_path(config.curve))
        # Tabulated at 1 us once: a step asks for a few pulses, each an integer.
        self._grid_us = np.arange(np.ceil(pwm[0]), np.floor(pwm[-1]) + 1.0)
        self._table_n = PchipInterpolator(pwm, thrust)(self._grid_us)
        self._dead_band_us = config.dead_band_us
        self._reverse = config.reverse_ratio

    def thrust_n(self, index: int, pwm_us: float) -> float:
        if abs(pwm_us - PWM_NEUTRAL_US) <= self._dead_band_us:
            return 0.0
        force = float(np.interp(pwm_us, self._grid_us, self._table_n))
        return force * self._reverse[index] if force < 0.0 else force
