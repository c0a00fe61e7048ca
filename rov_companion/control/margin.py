"""The closed loop's delay margin: how much more delay the linearised sampled loop takes.

What is linearised, per axis of the heading frame (x, y surge/sway, psi yaw; the frame in which
the MPC's error model of eq. 13 is constant):

- Plant after the feedback linearisation of eq. 11: the FBL turns a commanded acceleration
  a_cmd into thrust with the controller's own model, so the vehicle answers
  e_v' = alpha a_act - delta e_v (alpha = m_controller / m_true: 1 when the model is right,
  delta = damping / m_true: 0 for the controller's own model, which has none). The thrust
  reaches the water after a pure delay and the thrusters' first-order lag:
  T a_act' = a_cmd(t - tau) - a_act. The Coriolis terms of eq. 6 are dropped (linearised
  about rest: they are products of velocities).
- The MPC (eq. 13-21) with none of its sets active (the state and terminal sets, eq. 14 and
  16, are slack and the thrust limits of eq. 15 not reached): its first input is then the
  linear gain F_mpc = K E of the unconstrained QP (`unconstrained_gain`), an acceleration
  G = B_F K E. The axes couple only through the centre of gravity and the heading-rotated
  weights; the per-axis loop keeps G's diagonal (its cross terms are reported).
- The observer (eq. 7-9) in its implicit (backward-Euler) discretization, the default. The
  STA is not linear (sqrt|xi| has an infinite slope at 0), but its implicit step is: inside
  its sliding set (|a| <= dt^2 K2, `observer.implicit_sta_axis`) it gives xi = 0, z = eta_dot
  and D_hat_k = (v_k - v_(k-1)) / dt - f_(k-1), a one-step finite-difference estimator, and
  just outside it the slope of D_hat in a is -K1 / sqrt((dt K1)^2 + 4 |a|), which is -1/dt at
  a = 0 as well. That law is what is analysed; K1 and K2 only set how large a signal stays
  linear (at dt = 0.1 s and K1 = 10 the slope is within 10 % of -1/dt while |a| < 0.05 m/s).
  The explicit discretization has no linearisation at xi = 0 and is not analysed here.
- The estimator (`control.estimator`): its Kalman filter at its steady-state gain, a sample
  per control period, the late position moved forward along the estimated velocity as it
  does. With the compensation (`control.delay`, pairing and prediction both on) the horizon
  filter at the sample's instant, the paired observer over the input history and the
  prediction of eq. 6 over the bridged delay, each as written there.

Time is shifted per axis so that what the controller measures is the truth at the sample
instants s_k = t_k - tau_meas; a command computed at t_k then acts from s_k + tau_meas +
tau_act (the loop's total delay, fractional delays by the modified z-transform). The
augmented state holds the plant, the filters and the past commands; the loop is stable when
the spectral radius of its transition matrix is below 1. The margin is the largest delay
that can be added to the actuation (the compensation not knowing of it) with the loop stable
throughout, found on a grid of `GRID_STEP_S` and refined by bisection.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from rov_companion.control.dense_qp import prediction_matrices
from rov_companion.control.estimator import EstimatorParams
from rov_companion.control.model import HorizontalModel
from rov_companion.control.mpc import MpcParams, heading_weight_basis, solve_discrete_lyapunov

FloatArray = NDArray[np.float64]

AXES = ("x", "y", "yaw")
Vary = Literal["actuation", "position"]
# How far past the present delay the margin is looked for, and the grid it is looked on [s].
MAX_ADDED_DELAY_S = 1.0
GRID_STEP_S = 0.01
BISECTION_TOL_S = 1e-3


@dataclass(frozen=True)
class LoopDelays:
    """The delays of the loop [s].

    `measurement_s`: per axis (x, y, yaw), how old what the controller measures is (the
    position's age for x and y, the attitude's for yaw); `actuation_s`: from an override sent
    to the thrust it asks for, pure delay; `thruster_lag_s`: the thrusters' first-order time
    constant; `compensated_s`: None without the compensation, else the actuation latency the
    prediction bridges besides the measurement age (the daemon's horizon less the transport:
    the actuation latency it predicts over); `transport_s`: the part of every measurement age
    that the stamps do not show (a link late on everything: the daemon measures it with
    TIMESYNC), which the estimator does not move a sample over and the compensation bridges.
    """

    measurement_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    actuation_s: float = 0.0
    thruster_lag_s: float = 0.0
    compensated_s: float | None = None
    transport_s: float = 0.0

    def __post_init__(self) -> None:
        values = (*self.measurement_s, self.actuation_s, self.thruster_lag_s, self.transport_s)
        if len(self.measurement_s) != 3 or not all(math.isfinite(v) and v >= 0 for v in values):
            raise ValueError("delays: three measurement ages and the rest finite and >= 0")
        c = self.compensated_s
        if c is not None and not (math.isfinite(c) and c >= 0.0):
            raise ValueError("delays: compensated_s must be None or >= 0")
        if self.transport_s > min(self.measurement_s) + 1e-12:
            raise ValueError("delays: transport_s is part of every measurement age (<= each)")

    def seen_s(self, axis: int) -> float:
        """The age the stamps show on one axis (the estimator moves a sample over it) [s]."""
        return max(0.0, self.measurement_s[axis] - self.transport_s)

    def total_s(self, axis: int) -> float:
        """The loop's total pure delay on one axis: measurement age plus actuation [s]."""
        return self.measurement_s[axis] + self.actuation_s


@dataclass(frozen=True)
class AxisPlant:
    """One axis after the FBL: e_v' = alpha a_act - delta e_v (module docstring)."""

    alpha: float = 1.0
    delta_per_s: float = 0.0


@dataclass(frozen=True)
class AxisMargin:
    """One axis: the spectral radius at the present delay and the delay margin [s]."""

    axis: str
    spectral_radius: float
    total_delay_s: float
    margin_s: float  # largest added delay with the loop stable (0 when it is not now)

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0

    @property
    def unstable_at_s(self) -> float:
        """The total delay at which this axis's loop goes unstable [s]."""
        return self.total_delay_s + self.margin_s


@dataclass(frozen=True)
class MarginResult:
    """The loop's margin: per axis, the binding one, and how the loop was modelled."""

    axes: tuple[AxisMargin, ...]
    observer: bool
    compensated: bool
    cross_coupling: float  # largest off-axis entry of G relative to its diagonal
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def binding(self) -> AxisMargin:
        return min(self.axes, key=lambda a: (a.stable, a.margin_s))

    @property
    def stable(self) -> bool:
        return all(a.stable for a in self.axes)

    @property
    def margin_s(self) -> float:
        return self.binding.margin_s

    def text(self) -> str:
        """One line for status and check: the binding axis, present and unstable delay."""
        b = self.binding
        how = "compensated" if self.compensated else "uncompensated"
        if not b.stable:
            return (
                f"unstable now: {b.axis} loop (radius {b.spectral_radius:.2f}) at "
                f"{b.total_delay_s * 1e3:.0f} ms delay ({how})"
            )
        more = "+" if b.margin_s >= MAX_ADDED_DELAY_S else ""
        return (
            f"{b.margin_s * 1e3:.0f}{more} ms: {b.axis} loop unstable at "
            f"{b.unstable_at_s * 1e3:.0f}{more} ms total delay, now {b.total_delay_s * 1e3:.0f} "
            f"ms ({how})"
        )


def unconstrained_gain(model: HorizontalModel, mpc: MpcParams, yaw_rad: float = 0.0) -> FloatArray:
    """K (4x6) of the MPC's first input F_mpc = K E' with no set active (eq. 13-21).

    E' is the error in the heading frame (`mpc.DisturbanceMpc`). The cost is eq. 20's:
    sum over stages 1..N-1 of E' Q' E, P' at stage N (P' from the terminal law of eq. 19),
    F' R F over the N inputs; minimising it over U with X = Phi E'_0 + Gamma U gives
    U = -(Gamma' W Gamma + R_bar)^-1 Gamma' W Phi E'_0.
    """
    N, dt = mpc.horizon, mpc.dt_s
    A = np.block([[np.eye(3), dt * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
    B = np.vstack([np.zeros((3, 4)), dt * model.B_F_body])
    C = np.hstack([(mpc.c_s_times_dt / dt) * np.eye(3), np.eye(3)])
    K_f = -np.linalg.pinv(C @ B) @ C @ A
    A_cl = A + B @ K_f
    R = np.diag(np.asarray(mpc.R_diag, dtype=float))
    c2, s2 = math.cos(2 * yaw_rad), math.sin(2 * yaw_rad)
    Q0, Qc, Qs = heading_weight_basis(mpc.Q_diag)
    Q = Q0 + c2 * Qc + s2 * Qs
    P = solve_discrete_lyapunov(A_cl, Q + K_f.T @ R @ K_f)
    Phi, Gamma = prediction_matrices(A, B, N)
    W = scipy.linalg.block_diag(*([Q] * (N - 1) + [P]))
    R_bar = np.kron(np.eye(N), R)
    U = -np.linalg.solve(Gamma.T @ W @ Gamma + R_bar, Gamma.T @ W @ Phi)
    result: FloatArray = U[:4]
    return result


@functools.lru_cache(maxsize=16)
def _kalman_gain(
    dt_s: float, pos_std: float, vel_std: float, accel_std: float
) -> tuple[float, float, float, float]:
    F = np.array([[1.0, dt_s], [0.0, 1.0]])
    q = accel_std**2
    Q = q * np.array([[dt_s**3 / 3.0, dt_s**2 / 2.0], [dt_s**2 / 2.0, dt_s]])
    R = np.diag([pos_std**2, vel_std**2])
    P_prior = scipy.linalg.solve_discrete_are(F.T, np.eye(2), Q, R)
    K = P_prior @ np.linalg.inv(P_prior + R)
    return float(K[0, 0]), float(K[0, 1]), float(K[1, 0]), float(K[1, 1])


def kalman_gain(dt_s: float, pos_std: float, vel_std: float, accel_std: float) -> FloatArray:
    """Steady-state gain (2x2) of the estimator's constant-velocity filter on one axis,
    measuring position and velocity once per `dt_s` (`control.estimator`); kept per set of
    noise figures (the Riccati solve costs more than the rest of a margin)."""
    return np.array(_kalman_gain(dt_s, pos_std, vel_std, accel_std)).reshape(2, 2)


def expm_small(M: FloatArray) -> FloatArray:
    """e^M of a small matrix: scaling and squaring with a 16-term Taylor series (to ~1e-15
    relative; scipy's expm costs ~1 ms a call in this size, most of a margin's time)."""
    norm = float(np.max(np.sum(np.abs(M), axis=1)))
    squarings = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    A = M / (2.0**squarings)
    term = np.eye(M.shape[0])
    result = term.copy()
    for k in range(1, 17):
        term = term @ A / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def _input_weights(lo_s: float, hi_s: float, offset_s: float, dt_s: float, end_s: float | None,
                   length: int) -> FloatArray:  # fmt: skip
    """Weights w_i (i = 1..length) of u_(k-i) in the integral over [t_k + lo, t_k + hi] of the
    command history, u_j in force on [t_j + offset, t_(j+1) + offset); with `end_s`, of the
    integral of (t_k + end - t) times it (the position part of a prediction)."""
    w = np.zeros(length)
    for i in range(1, length + 1):
        a = max(lo_s, -i * dt_s + offset_s)
        b = min(hi_s, (1 - i) * dt_s + offset_s)
        if b <= a:
            continue
        w[i - 1] = b - a if end_s is None else ((end_s - a) ** 2 - (end_s - b) ** 2) / 2.0
    return w


def _plant_discrete(
    plant: AxisPlant, lag_s: float, dt_s: float, rho_s: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(Phi, Gamma_late, Gamma_early) of the plant over one period, the input switching from
    the older command to the newer one `rho_s` into the period (modified z-transform)."""
    if lag_s > 0.0:
        Ac = np.array([[0.0, 1.0, 0.0], [0.0, -plant.delta_per_s, plant.alpha],
                       [0.0, 0.0, -1.0 / lag_s]])  # fmt: skip
        Bc = np.array([[0.0], [0.0], [1.0 / lag_s]])
    else:
        Ac = np.array([[0.0, 1.0], [0.0, -plant.delta_per_s]])
        Bc = np.array([[0.0], [plant.alpha]])
    n = Ac.shape[0]

    def flow(h: float) -> tuple[FloatArray, FloatArray]:
        M = np.zeros((n + 1, n + 1))
        M[:n, :n], M[:n, n:] = Ac, Bc
        E = expm_small(M * h)
        return E[:n, :n], E[:n, n:]

    Phi, _ = flow(dt_s)
    Phi_rest, G_rest = flow(dt_s - rho_s)
    _, G_first = flow(rho_s)
    return Phi, Phi_rest @ G_first, G_rest


@dataclass(frozen=True)
class AxisLoop:
    """One axis's loop: what the controller is (gains, filter) and what the plant is."""

    g_p: float  # MPC gain on the position error [1/s^2]
    g_v: float  # MPC gain on the velocity error [1/s]
    kf: FloatArray  # the estimator's steady-state gain on this axis
    plant: AxisPlant
    dt_s: float
    observer: bool
    position_axis: bool  # x, y (position samples); False: yaw (attitude samples)

    def transition(self, delays: LoopDelays, axis: int, added_s: float = 0.0) -> FloatArray:
        """The closed loop's transition matrix with `added_s` more actuation delay."""
        dt = self.dt_s
        tau_meas = delays.measurement_s[axis]
        tau = tau_meas + delays.actuation_s + added_s
        m = math.floor(tau / dt + 1e-12)
        rho = tau - m * dt
        Phi, G_late, G_early = _plant_discrete(self.plant, delays.thruster_lag_s, dt, rho)
        n_p = Phi.shape[0]
        comp = delays.compensated_s is not None and self.observer
        tau_hat = tau_meas + (delays.compensated_s or 0.0)
        # Yaw: the paired observer reads the attitude at the position's instant.
        lag_obs = max(0.0, delays.measurement_s[0] - tau_meas) if not self.position_axis else 0.0
        n_obs = math.floor(lag_obs / dt + 1e-12)
        # The history reaches back over the prediction and the paired observer's window.
        L = max(m + 1, (math.ceil((tau_hat + lag_obs) / dt) + 2) if comp else 1)
        n_v = n_obs + 2 if comp and not self.position_axis else 0
        # State: plant | u_(k-1..k-L) | main filter (p, v) | horizon filter (p, v) | raw v history
        i_u, i_f = n_p, n_p + L
        i_h = i_f + 2
        i_v = i_h + 2
        n = i_v + n_v
        # Measurement of the present step as rows over the state (the plant's position, velocity).
        y_p = np.zeros(n)
        y_v = np.zeros(n)
        y_p[0], y_v[1] = 1.0, 1.0
        # Main filter: prior, the late position moved on by the age its stamp shows, update.
        prior_p, prior_v = np.zeros(n), np.zeros(n)
        prior_p[i_f], prior_p[i_f + 1], prior_v[i_f + 1] = 1.0, dt, 1.0
        K = self.kf
        r_p = y_p + delays.seen_s(axis) * prior_v - prior_p
        r_v = y_v - prior_v
        est_p = prior_p + K[0, 0] * r_p + K[0, 1] * r_v
        est_v = prior_v + K[1, 0] * r_p + K[1, 1] * r_v
        u_prev = np.zeros((L, n))
        for i in range(L):
            u_prev[i, i_u + i] = 1.0
        if comp and self.position_axis:
            hp_p, hp_v = np.zeros(n), np.zeros(n)
            hp_p[i_h], hp_p[i_h + 1], hp_v[i_h + 1] = 1.0, dt, 1.0
            h_p = hp_p + K[0, 0] * (y_p - hp_p) + K[0, 1] * (y_v - hp_v)
            h_v = hp_v + K[1, 0] * (y_p - hp_p) + K[1, 1] * (y_v - hp_v)
            mean_u = _input_weights(-dt, 0.0, tau_hat, dt, None, L) / dt
            d_hat = (h_v - hp_v) / dt - mean_u @ u_prev
            v_w = _input_weights(0.0, tau_hat, tau_hat, dt, None, L)
            p_w = _input_weights(0.0, tau_hat, tau_hat, dt, tau_hat, L)
            ctrl_v = h_v + v_w @ u_prev + tau_hat * d_hat
            ctrl_p = h_p + tau_hat * h_v + p_w @ u_prev + 0.5 * tau_hat**2 * d_hat
        elif comp:
            # Raw rate samples interpolated at the position's instant (`delay.HorizonFilter`).
            frac = lag_obs / dt - n_obs
            r_now = (1 - frac) * (y_v if n_obs == 0 else _unit(n, i_v + n_obs - 1))
            r_now = r_now + frac * _unit(n, i_v + n_obs)
            r_before = (1 - frac) * _unit(n, i_v + n_obs) + frac * _unit(n, i_v + n_obs + 1)
            lo, hi = -dt - lag_obs, -lag_obs
            mean_u = _input_weights(lo, hi, tau_meas + (delays.compensated_s or 0.0), dt, None,
                                    L) / dt  # fmt: skip
            d_hat = (r_now - r_before) / dt - mean_u @ u_prev
            # The attitude is moved on by the whole horizon (transport + actuation) past its
            # stamp, which the estimator took as the present.
            latency = tau_meas - delays.seen_s(axis) + (delays.compensated_s or 0.0)
            ctrl_p, ctrl_v = est_p + latency * est_v, est_v
        else:
            ctrl_p, ctrl_v = est_p, est_v
            d_hat = (est_v - prior_v) / dt - u_prev[0] if self.observer else np.zeros(n)
        u_now = -d_hat + self.g_p * ctrl_p + self.g_v * ctrl_v
        T = np.zeros((n, n))
        plant_rows = np.zeros((n_p, n))
        plant_rows[:, :n_p] = Phi
        # The command in force early in the period is u_(k-m-1), later u_(k-m) (u_k if m = 0).
        early = u_prev[m] if m < L else np.zeros(n)
        late = u_now if m == 0 else u_prev[m - 1]
        plant_rows += np.outer(G_late[:, 0], early) + np.outer(G_early[:, 0], late)
        T[:n_p] = plant_rows
        T[i_u] = u_now
        for i in range(1, L):
            T[i_u + i] = u_prev[i - 1]
        T[i_f], T[i_f + 1] = est_p, est_v
        if comp and self.position_axis:
            T[i_h], T[i_h + 1] = h_p, h_v
        if n_v:
            T[i_v] = y_v
            for i in range(1, n_v):
                T[i_v + i] = _unit(n, i_v + i - 1)
        return T

    def spectral_radius(self, delays: LoopDelays, axis: int, added_s: float = 0.0) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.transition(delays, axis, added_s)))))

    def margin(
        self,
        delays: LoopDelays,
        axis: int,
        vary: Vary = "actuation",
        max_added_s: float = MAX_ADDED_DELAY_S,
    ) -> AxisMargin:
        """The spectral radius now and the largest added delay with the loop stable.

        `vary`: where the delay is added: "actuation" (the plant's, the compensation not
        knowing of it) or "position" (the position samples' age, x and y, which the
        estimator and the compensation see in the stamps); looked for up to `max_added_s`
        (returned when the loop is stable throughout)."""

        def radius(added_s: float) -> float:
            if vary == "actuation":
                return self.spectral_radius(delays, axis, added_s)
            x, y, yaw = delays.measurement_s
            later = replace(delays, measurement_s=(x + added_s, y + added_s, yaw))
            return self.spectral_radius(later, axis)

        rho0 = radius(0.0)
        total = delays.total_s(axis)
        if rho0 >= 1.0:
            return AxisMargin(AXES[axis], rho0, total, 0.0)
        stable_s = 0.0
        steps = round(max_added_s / GRID_STEP_S)
        for j in range(1, steps + 1):
            trial = j * GRID_STEP_S
            if radius(trial) >= 1.0:
                lo, hi = stable_s, trial
                while hi - lo > BISECTION_TOL_S:
                    mid = 0.5 * (lo + hi)
                    if radius(mid) >= 1.0:
                        hi = mid
                    else:
                        lo = mid
                return AxisMargin(AXES[axis], rho0, total, lo)
            stable_s = trial
        return AxisMargin(AXES[axis], rho0, total, max_added_s)


def _unit(n: int, i: int) -> FloatArray:
    v = np.zeros(n)
    v[i] = 1.0
    return v


def axis_plants(model: HorizontalModel, true_mass: FloatArray | None = None,
                true_damping: FloatArray | None = None) -> tuple[AxisPlant, ...]:  # fmt: skip
    """Per axis alpha, delta (module docstring) for a vehicle whose mass (diagonal, with its
    added mass) and linear damping [N s/m, N s/m, N m s] are given; None: the controller's."""
    own = np.diag(model.M_hRB)
    mass = own if true_mass is None else np.asarray(true_mass, dtype=float)
    damping = np.zeros(3) if true_damping is None else np.asarray(true_damping, dtype=float)
    return tuple(AxisPlant(float(own[i] / mass[i]), float(damping[i] / mass[i])) for i in range(3))


def loop_margin(
    model: HorizontalModel,
    mpc: MpcParams,
    estimator: EstimatorParams,
    delays: LoopDelays,
    *,
    observer: bool = True,
    plants: tuple[AxisPlant, ...] | None = None,
    yaw_rad: float = 0.0,
    vary: Vary = "actuation",
    max_added_s: float = MAX_ADDED_DELAY_S,
) -> MarginResult:
    """The delay margin of the linearised loop (module docstring) on each axis.

    `observer`: DOBMPC (True) or the MPC baseline; `plants`: the vehicle per axis
    (`axis_plants`), None: the controller's own model; `yaw_rad`: the heading the MPC's
    weights are rotated to (they are not isotropic when Q's x and y entries differ);
    `vary`: where the margin's extra delay is added (`AxisLoop.margin`).
    """
    K = unconstrained_gain(model, mpc, yaw_rad)
    G = model.B_F_body @ K
    diag = np.array([[G[i, i], G[i, 3 + i]] for i in range(3)])
    off = G.copy()
    for i in range(3):
        off[i, i] = off[i, 3 + i] = 0.0
    cross = float(np.max(np.abs(off)) / np.max(np.abs(diag)))
    dt = mpc.dt_s
    e = estimator
    gains = (
        kalman_gain(dt, e.pos_std_m, e.vel_std_m_s, e.accel_std_m_s2),
        kalman_gain(dt, e.pos_std_m, e.vel_std_m_s, e.accel_std_m_s2),
        kalman_gain(dt, e.yaw_std_rad, e.yaw_rate_std_rad_s, e.yaw_accel_std_rad_s2),
    )
    plants = axis_plants(model) if plants is None else plants
    axes = []
    for i in range(3):
        loop = AxisLoop(
            g_p=float(diag[i, 0]),
            g_v=float(diag[i, 1]),
            kf=gains[i],
            plant=plants[i],
            dt_s=dt,
            observer=observer,
            position_axis=i < 2,
        )
        axes.append(loop.margin(delays, i, vary, max_added_s))
    notes = []
    if delays.compensated_s is not None and not observer:
        notes.append("the compensation is modelled with the observer only; MPC: uncompensated")
    return MarginResult(tuple(axes), observer, delays.compensated_s is not None and observer,
                        cross, tuple(notes))  # fmt: skip
