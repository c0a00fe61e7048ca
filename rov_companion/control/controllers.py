"""Controllers with one step interface: `controller.step(state, reference) -> ControlStep`.

- "dobmpc": STA observer (eq. 7-9) + FBL thrust mapping (eq. 11) + MPC (eq. 13-21).
- "mpc": the paper's baseline, the same FBL + MPC with D_hat = 0.
- "pid": computed-torque PID on the nominal model, a third reference point.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from rov_companion.control.model import HorizontalModel, RigidBodyParams, ThrusterGeometry
from rov_companion.control.mpc import DisturbanceMpc, MpcParams
from rov_companion.control.observer import ObserverParams, StaObserver
from rov_companion.trajectory.base import ReferencePoint, wrap_angle_rad

FloatArray = NDArray[np.float64]

CONTROLLER_NAMES = ("dobmpc", "mpc", "pid")


@dataclass(frozen=True)
class VehicleState:
    """What the controller needs: pose and its rate in the earth frame (NED) at `time_s`."""

    time_s: float
    eta: FloatArray  # [x_m, y_m, yaw_rad]
    eta_dot: FloatArray  # [vx_m_s, vy_m_s, yaw_rate_rad_s]
    # A disturbance estimate made elsewhere (`rov_companion.control.delay`: the observer on the
    # samples' own instants); None: DOBMPC runs its own observer on this state.
    d_hat: FloatArray | None = None


@dataclass(frozen=True)
class ControlStep:
    """One controller step: thruster forces (paper order) and an account of how they came."""

    forces_n: FloatArray
    d_hat: FloatArray  # disturbance estimate, earth frame [m/s^2, m/s^2, rad/s^2]
    error: FloatArray  # E = [e; e_v] with the yaw error wrapped to (-pi, pi]
    status: str  # solver status ("solved", ...), "pid", or "fallback:<reason>"
    iterations: int
    solve_time_s: float  # QP solve alone
    step_time_s: float  # whole step (observer + FBL + QP)
    slack_active: bool
    ok: bool  # False when the command is the fallback


@dataclass(frozen=True)
class PidParams:
    """Computed-torque PID gains per axis (x, y, psi): natural frequency and damping ratio."""

    natural_frequency_rad_s: tuple[float, float, float] = (1.0, 1.0, 1.5)
    """Closed-loop natural frequency per axis x, y, psi [rad/s]."""
    damping_ratio: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Closed-loop damping ratio per axis x, y, psi."""
    integral_time_s: tuple[float, float, float] = (5.0, 5.0, 5.0)
    """Integral time per axis x, y, psi [s]."""
    # Anti-windup: the integral term's acceleration authority [m/s^2, m/s^2, rad/s^2].
    integral_accel_limit: tuple[float, float, float] = (0.5, 0.5, 0.5)
    """Anti-windup: the integral term's acceleration authority per axis [m/s^2, m/s^2, rad/s^2]."""


@dataclass(frozen=True)
class ControllerParams:
    """Everything a controller is built from."""

    rigid_body: RigidBodyParams = field(default_factory=RigidBodyParams)
    """The known rigid-body part of the model (eq. 3-6): mass, yaw inertia, centre of gravity, added
    mass."""
    geometry: ThrusterGeometry = field(default_factory=ThrusterGeometry)
    """The horizontal thrusters' positions and angles in the paper's numbering (Fig. 1)."""
    observer: ObserverParams = field(default_factory=ObserverParams)
    """The super-twisting disturbance observer (eq. 7-9, Table 1)."""
    mpc: MpcParams = field(default_factory=MpcParams)
    """The MPC's weights, horizon, constraints and solver settings (eq. 13-21, Table 1)."""
    pid: PidParams = field(default_factory=PidParams)
    """The computed-torque PID's gains (the `pid` controller only)."""


class Controller(Protocol):
    name: str

    def step(self, state: VehicleState, reference: ReferencePoint) -> ControlStep: ...

    def reset(self) -> None: ...


def tracking_error(state: VehicleState, reference: ReferencePoint) -> FloatArray:
    """E = [eta - eta_ref; eta_dot - eta_dot_ref] with the yaw error wrapped (eq. 13)."""
    e = np.asarray(state.eta, dtype=float) - reference.eta
    e[2] = float(wrap_angle_rad(e[2]))
    return np.concatenate([e, np.asarray(state.eta_dot, dtype=float) - reference.eta_dot])


class DobMpcController:
    """DOBMPC (observer on) or the MPC baseline (observer off) of the paper."""

    def __init__(self, params: ControllerParams, use_observer: bool = True) -> None:
        self.name = "dobmpc" if use_observer else "mpc"
        self.params = params
        self.model = HorizontalModel(params.rigid_body, params.geometry)
        self.mpc = DisturbanceMpc(self.model, params.mpc)
        self.observer = StaObserver(params.observer) if use_observer else None
        self._f_min = params.mpc.thrust_min_n
        self._f_max = params.mpc.thrust_max_n

    def reset(self) -> None:
        self.mpc.reset()
        if self.observer is not None:
            self.observer.reset()

    def feed_forward(
        self, state: VehicleState, reference: ReferencePoint, d_hat: FloatArray
    ) -> FloatArray:
        """B_eta^+ C_eta eta_dot + B_eta^+ M_eta (eta_ddot_ref - D_hat): eq. 11 without F_mpc."""
        return self.model.fbl_forces(float(state.eta[2]), state.eta_dot, reference.eta_ddot - d_hat)

    def step(self, state: VehicleState, reference: ReferencePoint) -> ControlStep:
        started = time.perf_counter()
        psi = float(state.eta[2])
        eta_dot = np.asarray(state.eta_dot, dtype=float)
        error = tracking_error(state, reference)
        if not (np.isfinite(state.eta).all() and np.isfinite(eta_dot).all()):
            return self._fallback(started, np.zeros(4), np.zeros(3), error, "nonfinite_state")
        d_hat = np.zeros(3)
        if self.observer is not None:
            if state.d_hat is not None:
                d_hat = np.asarray(state.d_hat, dtype=float)
            else:
                d_hat = self.observer.update(state.time_s, eta_dot)
        ff = self.feed_forward(state, reference, d_hat)
        result = self.mpc.solve(error, psi, self._f_min - ff, self._f_max - ff)
        if not result.ok:
            return self._fallback(
                started,
                ff,
                d_hat,
                error,
                result.status,
                result.iterations,
                result.solve_time_s,
                state,
            )
        # np.clip's dispatch costs more than the two ufuncs it stands for.
        forces = np.minimum(np.maximum(ff + result.f_mpc_n, self._f_min), self._f_max)
        self._record(state, forces)
        return ControlStep(
            forces_n=forces,
            d_hat=d_hat,
            error=error,
            status=result.status,
            iterations=result.iterations,
            solve_time_s=result.solve_time_s,
            step_time_s=time.perf_counter() - started,
            slack_active=result.slack_active,
            ok=True,
        )

    def _record(self, state: VehicleState, forces: FloatArray) -> None:
        if self.observer is not None:
            psi = float(state.eta[2])
            self.observer.set_applied(self.model.known_acceleration(psi, state.eta_dot, forces))

    def _fallback(
        self,
        started: float,
        ff: FloatArray,
        d_hat: FloatArray,
        error: FloatArray,
        reason: str,
        iterations: int = 0,
        solve_time_s: float = 0.0,
        state: VehicleState | None = None,
    ) -> ControlStep:
        """The defined command when the QP fails: the feed-forward of eq. 11 alone, clipped.

        With F_mpc = 0 the vehicle is still driven along the reference's acceleration and the
        disturbance estimate, with no feedback; it is bounded by the thrust limits. For a
        non-finite state the command is zero thrust. The service counts fallbacks and goes to
        neutral when they repeat.
        """
        forces = np.clip(np.where(np.isfinite(ff), ff, 0.0), self._f_min, self._f_max)
        if state is not None:
            self._record(state, forces)
        return ControlStep(
            forces_n=forces,
            d_hat=d_hat,
            error=error,
            status=f"fallback:{reason}",
            iterations=iterations,
            solve_time_s=solve_time_s,
            step_time_s=time.perf_counter() - started,
            slack_active=False,
            ok=False,
        )


class PidController:
    """Computed-torque PID on the nominal model.

    F = B_eta^+ (M_eta (eta_ddot_ref - Kp e - Kd e_v - Ki int e) + C_eta eta_dot), clipped.
    """

    def __init__(self, params: ControllerParams) -> None:
        self.name = "pid"
        self.params = params
        self.model = HorizontalModel(params.rigid_body, params.geometry)
        g = params.pid
        w = np.asarray(g.natural_frequency_rad_s)
        z = np.asarray(g.damping_ratio)
        self._Kp = w * w
        self._Kd = 2.0 * z * w
        self._Ki = self._Kp / np.asarray(g.integral_time_s)
        self._limit = np.asarray(g.integral_accel_limit) / self._Ki
        self._f_min = params.mpc.thrust_min_n
        self._f_max = params.mpc.thrust_max_n
        self.reset()

    def reset(self) -> None:
        self._integral = np.zeros(3)
        self._time_s: float | None = None

    def step(self, state: VehicleState, reference: ReferencePoint) -> ControlStep:
        started = time.perf_counter()
        error = tracking_error(state, reference)
        if not (np.all(np.isfinite(state.eta)) and np.all(np.isfinite(state.eta_dot))):
            return ControlStep(
                np.zeros(4),
                np.zeros(3),
                error,
                "fallback:nonfinite_state",
                0,
                0.0,
                time.perf_counter() - started,
                False,
                False,
            )
        if self._time_s is not None:
            dt = round(state.time_s - self._time_s, 6)  # as in StaObserver.update
            if 0.0 < dt <= 1.0:
                self._integral = np.clip(self._integral + dt * error[:3], -self._limit, self._limit)
        self._time_s = state.time_s
        psi = float(state.eta[2])
        eta_dot = np.asarray(state.eta_dot, dtype=float)
        acc = (
            reference.eta_ddot
            - self._Kp * error[:3]
            - self._Kd * error[3:]
            - self._Ki * self._integral
        )
        forces = np.clip(self.model.fbl_forces(psi, eta_dot, acc), self._f_min, self._f_max)
        return ControlStep(
            forces_n=forces,
            d_hat=np.zeros(3),
            error=error,
            status="pid",
            iterations=0,
            solve_time_s=0.0,
            step_time_s=time.perf_counter() - started,
            slack_active=False,
            ok=True,
        )


def make_controller(name: str, params: ControllerParams | None = None) -> Controller:
    """Build a controller by name: "dobmpc", "mpc" (baseline, no observer) or "pid"."""
    params = ControllerParams() if params is None else params
    if name == "dobmpc":
        return DobMpcController(params, use_observer=True)
    if name == "mpc":
        return DobMpcController(params, use_observer=False)
    if name == "pid":
        return PidController(params)
    raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLER_NAMES)}")
