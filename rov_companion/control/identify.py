"""Identification of the horizontal-plane model from a step log: a pure output-error fit.

The model is Fossen's (2011) 3-DOF form with effective (rigid-body + added) masses m_x, m_y
and yaw inertia I_z on the diagonal, the rigid-body mass m and centre of gravity (x_g, y_g)
known from the vehicle file (weighed), diagonal linear and quadratic damping and no current,
in the body frame:

    M nu_dot = tau - c(nu) - D(nu) nu,   eta_dot = J(psi) nu,   tau = B_h F
    M = [[m_x, 0, -m y_g], [0, m_y, m x_g], [-m y_g, m x_g, I_z]]
    c = [-m_y v r - m x_g r^2,  m_x u r - m y_g r^2,  m x_g u r + m y_g v r + (m_y - m_x) u v]
    D(nu) = diag(d_u + d_uu |u|, d_v + d_vv |v|, d_r + d_rr |r|)

with F the logged thruster forces (held over each control step) and B_h the vehicle file's
geometry. The log is cut into segments of `segment_s`; each segment is simulated (RK4) from its
own initial pose and body velocity, which are fitted with the nine model parameters (multiple
shooting: an error in one segment does not carry into the next). The residuals are the
measured pose minus the simulated one, weighted by the measurement's standard deviations, and
scipy's trust-region least squares (`least_squares`, method "trf", with bounds; the sparse
Jacobian by forward differences in one batched simulation) minimises them. Output error, not
equation error: the noise is on the measured pose only, no derivative of a noisy signal
enters the fit.

Uncertainty: the covariance s^2 (J^T J)^-1 at the solution (s^2 the residual variance per
degree of freedom), marginal over the segments' states. A parameter whose relative standard
deviation exceeds `max_relative_std` is refused: the excitation did not identify it (its
column of J is too weak or too close to a combination of others). The thrust scale is refused
by structure: every term of the model scales with it, so a log of forces and motion fixes only
the parameters divided by it; the file keeps the thrust curve as it is.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.optimize
import scipy.sparse
from numpy.typing import NDArray

from rov_companion.control.model import ThrusterGeometry

FloatArray = NDArray[np.float64]

PARAMETERS = ("m_x", "m_y", "I_z", "d_u", "d_v", "d_r", "d_uu", "d_vv", "d_rr")
UNITS = ("kg", "kg", "kg m^2", "N s/m", "N s/m", "N m s/rad", "N s^2/m^2", "N s^2/m^2",
         "N m s^2/rad^2")  # fmt: skip
# The controller needs these; without them the fit is not accepted.
REQUIRED = ("m_x", "m_y", "I_z")
_LOWER = np.array([0.5, 0.5, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
_UPPER = np.array([500.0, 500.0, 50.0, 1e3, 1e3, 1e2, 1e4, 1e4, 1e3])
_INITIAL = np.array([15.0, 15.0, 0.5, 5.0, 5.0, 1.0, 50.0, 50.0, 1.0])
_SUBSTEPS = 2  # RK4 steps per control step


class IdentificationError(ValueError):
    """A log that cannot be fitted (too short, malformed, nothing excited)."""


@dataclass(frozen=True)
class StepLog:
    """Thruster forces per control step and the pose measured at (some of) those steps.

    time_s (n,) equally spaced by dt_s; forces_n (n, 4), held from each step to the next;
    pose (n, 3) = [x_m, y_m, yaw_rad] (NED), NaN where nothing was measured at that step.
    """

    time_s: FloatArray
    forces_n: FloatArray
    pose: FloatArray

    @property
    def dt_s(self) -> float:
        return float(np.median(np.diff(self.time_s)))


@dataclass(frozen=True)
class Estimate:
    """One fitted parameter: value, standard deviation, and why it is refused (or "")."""

    name: str
    value: float
    std: float
    refused: str

    @property
    def accepted(self) -> bool:
        return not self.refused


@dataclass(frozen=True)
class FitResult:
    """The fit: estimates by name, the weighted residual RMS, the pose residual RMS in metres
    and radians, the condition number of the scaled information matrix, and the verdict."""

    estimates: dict[str, Estimate]
    residual_rms: float
    pos_residual_rms_m: float
    yaw_residual_rms_rad: float
    condition_number: float
    samples: int
    thrust_scale_refused: str

    @property
    def accepted(self) -> bool:
        return all(self.estimates[n].accepted for n in REQUIRED)

    def value(self, name: str) -> float:
        return self.estimates[name].value


@dataclass(frozen=True)
class KnownRigidBody:
    """What the fit takes as known: the rigid-body mass [kg] and centre of gravity [m]."""

    mass_kg: float
    cg_body_m: tuple[float, float] = (0.0, 0.0)


def _derivative(
    x: FloatArray, tau: FloatArray, th: FloatArray, known: KnownRigidBody, M_inv: FloatArray
) -> FloatArray:
    """d/dt of states x (S, 6) = [x, y, psi, u, v, r] under body wrenches tau (S, 3), with
    each row's parameters th (S, 9) and inverse mass matrix M_inv (S, 3, 3)."""
    m_x, m_y, _, d_u, d_v, d_r, d_uu, d_vv, d_rr = th.T
    m = known.mass_kg
    xg, yg = known.cg_body_m
    psi, u, v, r = x[:, 2], x[:, 3], x[:, 4], x[:, 5]
    c, s = np.cos(psi), np.sin(psi)
    rhs = np.empty((x.shape[0], 3))
    rhs[:, 0] = tau[:, 0] + m_y * v * r + m * xg * r * r - (d_u + d_uu * np.abs(u)) * u
    rhs[:, 1] = tau[:, 1] - m_x * u * r + m * yg * r * r - (d_v + d_vv * np.abs(v)) * v
    rhs[:, 2] = (
        tau[:, 2]
        - m * (xg * u * r + yg * v * r)
        - (m_y - m_x) * u * v
        - (d_r + d_rr * np.abs(r)) * r
    )
    out = np.empty_like(x)
    out[:, 0] = c * u - s * v
    out[:, 1] = s * u + c * v
    out[:, 2] = r
    out[:, 3:] = np.matmul(M_inv, rhs[:, :, None])[:, :, 0]
    return out


def mass_matrix(th: FloatArray, known: KnownRigidBody) -> FloatArray:
    """M of the module docstring from the parameters `th` and the known rigid body."""
    m = known.mass_kg
    xg, yg = known.cg_body_m
    return np.array([[th[0], 0.0, -m * yg], [0.0, th[1], m * xg], [-m * yg, m * xg, th[2]]])


def simulate_segments(
    x0: FloatArray, tau: FloatArray, th: FloatArray, dt_s: float, known: KnownRigidBody
) -> FloatArray:
    """Poses (S, L, 3) of S segments from states x0 (S, 6) under wrenches tau (S, L, 3) held
    over each of the L steps; row 0 is the initial pose. th: the parameters (9,), or each
    segment's (S, 9)."""
    n_seg, n_steps = tau.shape[0], tau.shape[1]
    poses = np.empty((n_seg, n_steps, 3))
    th = np.broadcast_to(th, (n_seg, len(PARAMETERS)))
    unique, which = np.unique(th, axis=0, return_inverse=True)
    M_inv: FloatArray = np.linalg.inv(np.array([mass_matrix(t, known) for t in unique]))[
        which.ravel()
    ]
    x = x0.copy()
    h = dt_s / _SUBSTEPS
    for k in range(n_steps):
        poses[:, k] = x[:, :3]
        w = tau[:, k]
        for _ in range(_SUBSTEPS):
            k1 = _derivative(x, w, th, known, M_inv)
            k2 = _derivative(x + 0.5 * h * k1, w, th, known, M_inv)
            k3 = _derivative(x + 0.5 * h * k2, w, th, known, M_inv)
            k4 = _derivative(x + h * k3, w, th, known, M_inv)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return poses


def _initial_states(pose: FloatArray, dt_s: float) -> FloatArray:
    """A segment's initial state from its first measured poses: position, yaw, and the body
    velocity of a straight line through the first half second."""
    idx = np.flatnonzero(np.all(np.isfinite(pose), axis=1))
    first = idx[: max(2, min(len(idx), 1 + round(0.5 / dt_s)))]
    t = first * dt_s
    p = pose[first]
    slope = np.polyfit(t - t[0], np.column_stack([p[:, 0], p[:, 1], np.unwrap(p[:, 2])]), 1)[0]
    psi = p[0, 2]
    c, s = math.cos(psi), math.sin(psi)
    u, v = c * slope[0] + s * slope[1], -s * slope[0] + c * slope[1]
    return np.array([p[0, 0], p[0, 1], psi, u, v, slope[2]])


def _forward_steps(x0: FloatArray, lower: FloatArray, upper: FloatArray) -> FloatArray:
    """The forward-difference steps scipy's least_squares takes ('2-point': sqrt(eps) relative,
    at least sqrt(eps)), turned back, or shortened, where a step would leave the bounds."""
    h = np.finfo(np.float64).eps ** 0.5 * np.where(x0 >= 0, 1.0, -1.0) * np.maximum(1.0, np.abs(x0))
    room_up, room_down = upper - x0, x0 - lower
    fitting = np.abs(h) <= np.maximum(room_up, room_down)
    h[((x0 + h < lower) | (x0 + h > upper)) & fitting] *= -1
    forward = (room_up >= room_down) & ~fitting
    h[forward] = room_up[forward]
    backward = (room_up < room_down) & ~fitting
    h[backward] = -room_down[backward]
    return h


def motionless(
    log: StepLog, pos_std_m: float, yaw_std_rad: float, still_factor: float = 3.0
) -> str:
    """Why `log` cannot identify anything, or "".

    No thrust logged (every force 0 N: the masses are forces over accelerations), or a pose
    that is noise about one pose: on every axis its standard deviation about its mean is
    within `still_factor` x both the noise assumed and its own step-to-step scatter
    (std of the differences / sqrt 2; white noise gives 1 x each, a smooth motion far more
    spread than scatter, so a clean log of small motions is still fitted)."""
    pose = log.pose[np.all(np.isfinite(log.pose), axis=1)]
    pose = np.column_stack([pose[:, :2], np.unwrap(pose[:, 2])])
    spread = np.std(pose, axis=0)
    scatter = np.std(np.diff(pose, axis=0), axis=0) / math.sqrt(2.0)
    assumed = np.array([pos_std_m, pos_std_m, yaw_std_rad])
    # A pose constant to the last bit has a spread of rounding, not of motion.
    still = bool(np.all(spread <= still_factor * np.maximum(np.minimum(assumed, scatter), 1e-9)))
    no_thrust = not np.any(log.forces_n)
    if not (still or no_thrust):
        return ""
    moved = (
        f"the vehicle did not move (x, y, yaw std {spread[0] * 1e3:.1f} mm, "
        f"{spread[1] * 1e3:.1f} mm, {spread[2] * 1e3:.1f} mrad: noise about one pose, under "
        f"{still_factor:g}x the {pos_std_m * 1e3:g} mm, {yaw_std_rad * 1e3:g} mrad assumed)"
    )
    thrust = "no thrust logged (all forces 0 N)"
    why = f"{moved} and no thrust logged" if still and no_thrust else moved if still else thrust
    return f"{why}: nothing to identify"


def fit(
    log: StepLog,
    geometry: ThrusterGeometry,
    known: KnownRigidBody,
    *,
    pos_std_m: float = 0.01,
    yaw_std_rad: float = 0.005,
    segment_s: float = 5.0,
    max_relative_std: float = 0.1,
) -> FitResult:
    """Fit the nine parameters to `log` (see the module docstring); never raises on a poor
    fit (it refuses parameters), only on a log that cannot be fitted at all (too short, a
    force not finite, `motionless`)."""
    dt = log.dt_s
    n = len(log.time_s)
    seg_len = max(5, round(segment_s / dt))
    n_seg = n // seg_len
    if n_seg < 2:
        raise IdentificationError(f"log too short: {n} steps, need 2 segments of {seg_len}")
    used = n_seg * seg_len
    tau = (geometry.B_h() @ log.forces_n[:used].T).T.reshape(n_seg, seg_len, 3)
    meas = log.pose[:used].reshape(n_seg, seg_len, 3).copy()
    mask = np.all(np.isfinite(meas), axis=2)
    if np.any(mask.sum(axis=1) < 3):
        raise IdentificationError("a segment has fewer than 3 measured poses")
    if not np.all(np.isfinite(log.forces_n)):
        raise IdentificationError("a thruster force in the log is not finite")
    why = motionless(log, pos_std_m, yaw_std_rad)
    if why:
        raise IdentificationError(why)
    # Keep each segment's yaw continuous so that a wrap never counts as an error.
    for s in range(n_seg):
        ok = mask[s]
        meas[s, ok, 2] = np.unwrap(meas[s, ok, 2])
    x0 = np.array([_initial_states(meas[s], dt) for s in range(n_seg)])
    weights = np.array([1.0 / pos_std_m, 1.0 / pos_std_m, 1.0 / yaw_std_rad])

    def weighted_errors(sim: FloatArray) -> FloatArray:
        """The measured poses' weighted errors (..., K, 3) of simulated poses (..., S, L, 3)."""
        err: FloatArray = ((sim - meas) * weights)[..., mask, :]
        return err

    def residuals(z: FloatArray) -> FloatArray:
        return weighted_errors(
            simulate_segments(z[9:].reshape(n_seg, 6), tau, z[:9], dt, known)
        ).ravel()

    lower = np.concatenate([_LOWER, np.full(6 * n_seg, -np.inf)])
    upper = np.concatenate([_UPPER, np.full(6 * n_seg, np.inf)])
    # Each residual's segment, in the order `residuals` ravels them.
    row_segment = np.repeat(np.nonzero(mask)[0], 3)
    n_rows, n_cols = row_segment.size, 9 + 6 * n_seg

    def jacobian(z: FloatArray) -> scipy.sparse.csr_matrix:
        """Forward differences of `residuals`, in one batched simulation: the base case,
        each of the nine parameters perturbed in every segment, and each of the six state
        components perturbed in every segment at once (a segment's state moves its own
        residuals only). Steps as scipy's '2-point' takes them (`_forward_steps`)."""
        h = _forward_steps(z, lower, upper)
        th, states = z[:9], z[9:].reshape(n_seg, 6)
        h_states = h[9:].reshape(n_seg, 6)
        th_cases = np.tile(th, (16, n_seg, 1))
        state_cases = np.tile(states, (16, 1, 1))
        for i in range(9):
            th_cases[1 + i, :, i] += h[i]
        for c in range(6):
            state_cases[10 + c, :, c] += h_states[:, c]
        dx_th = (th + h[:9]) - th
        dx_states = (states + h_states) - states
        sim = simulate_segments(
            state_cases.reshape(-1, 6),
            np.tile(tau, (16, 1, 1)),
            th_cases.reshape(-1, 9),
            dt,
            known,
        ).reshape(16, n_seg, seg_len, 3)
        r = weighted_errors(sim).reshape(16, n_rows)
        diff = r[1:] - r[0]
        rows = np.arange(n_rows)
        data = [(diff[:9] / dx_th[:, None]).T.ravel()]
        row_idx, col_idx = [np.repeat(rows, 9)], [np.tile(np.arange(9), n_rows)]
        for c in range(6):
            data.append(diff[9 + c] / dx_states[row_segment, c])
            row_idx.append(rows)
            col_idx.append(9 + 6 * row_segment + c)
        return scipy.sparse.csr_matrix(
            (np.concatenate(data), (np.concatenate(row_idx), np.concatenate(col_idx))),
            shape=(n_rows, n_cols),
        )

    z0 = np.concatenate([_INITIAL, x0.ravel()])
    sol = scipy.optimize.least_squares(
        residuals, z0, jac=jacobian, bounds=(lower, upper), x_scale="jac", method="trf",
        max_nfev=200,
    )  # fmt: skip
    r = sol.fun
    dof = max(1, r.size - sol.x.size)
    s2 = float(r @ r) / dof
    jac = sol.jac.toarray() if scipy.sparse.issparse(sol.jac) else np.asarray(sol.jac)
    info = jac.T @ jac
    theta = sol.x[:9]
    try:
        cov = np.linalg.inv(info) * s2
        std = np.sqrt(np.clip(np.diag(cov)[:9], 0.0, None))
    except np.linalg.LinAlgError:
        std = np.full(9, np.inf)
    # Parameters at a bound of 0 are scaled by a typical size, not by their value.
    typical = np.maximum(np.abs(theta), 0.01 * _INITIAL)
    scale = np.concatenate([typical, np.ones(6 * n_seg)])
    scaled = info * np.outer(scale, scale)
    eig = np.linalg.eigvalsh(scaled)
    cond = float(eig[-1] / max(eig[0], 1e-300))
    estimates = {}
    for i, name in enumerate(PARAMETERS):
        rel = std[i] / abs(theta[i]) if theta[i] != 0.0 else math.inf
        refused = ""
        if not rel <= max_relative_std:
            shown = f"{rel:.0%}" if rel < 10.0 else "over 1000%"
            refused = (
                f"not identified by this excitation: relative standard deviation "
                f"{shown} > {max_relative_std:.0%}"
            )
        estimates[name] = Estimate(name, float(theta[i]), float(std[i]), refused)
    fitted = simulate_segments(sol.x[9:].reshape(n_seg, 6), tau, theta, dt, known)
    pose_err = (fitted - meas)[mask]
    return FitResult(
        estimates=estimates,
        residual_rms=float(np.sqrt(np.mean(r**2))),
        pos_residual_rms_m=float(np.sqrt(np.mean(pose_err[:, :2] ** 2))),
        yaw_residual_rms_rad=float(np.sqrt(np.mean(pose_err[:, 2] ** 2))),
        condition_number=cond,
        samples=int(mask.sum()),
        thrust_scale_refused=(
            "not identifiable from forces and motion: every term scales with it, so only "
            "the parameters divided by it are; the thrust curve is kept"
        ),
    )


# ---------------------------------------------------------------------- reading step logs

LOG_COLUMNS = ("time_boot_ms", "est_x_m", "est_y_m", "est_yaw_rad", "f1_n", "f2_n", "f3_n", "f4_n")
FIT_MODES = frozenset({"tracking", "holding", "identifying"})


def read_step_log(path: Path) -> StepLog:
    """The daemon's per-step CSV log (`log.csv_path`): the rows flown by a controller.

    The pose is the daemon's estimate at each step (not finite: not measured there); the
    forces are the commands of that step. IdentificationError naming the file for a missing
    column, a time or force not finite, or too few rows.
    """
    try:
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as exc:
        raise IdentificationError(f"{path}: {exc.strerror}") from None
    if not rows:
        raise IdentificationError(f"{path}: no rows")
    missing = [c for c in LOG_COLUMNS if c not in rows[0]]
    if missing:
        raise IdentificationError(f"{path}: not a step log (no column {', '.join(missing)})")
    rows = [r for r in rows if r.get("mode", "tracking") in FIT_MODES]
    try:
        data = np.array([[float(r[c]) for c in LOG_COLUMNS] for r in rows], dtype=float)
    except ValueError as exc:
        raise IdentificationError(f"{path}: {exc}") from None
    bad = np.flatnonzero(~np.all(np.isfinite(data[:, [0, 4, 5, 6, 7]]), axis=1))
    if bad.size:
        raise IdentificationError(
            f"{path}: a time or force not finite on {bad.size} of {len(data)} flown rows, the "
            f"first at time_boot_ms {rows[bad[0]]['time_boot_ms']}"
        )
    if len(data) < 20:
        raise IdentificationError(f"{path}: {len(data)} flown steps, too few to fit")
    return regular_log(data[:, 0] * 1e-3, data[:, 4:8], data[:, 1:4])


def regular_log(
    time_s: Sequence[float] | FloatArray, forces_n: FloatArray, pose: FloatArray
) -> StepLog:
    """Rows on a regular grid of the median step: a missing step (a lost state) is a row
    with the previous forces and no pose."""
    t = np.asarray(time_s, dtype=float)
    dt = float(np.median(np.diff(t)))
    k = np.round((t - t[0]) / dt).astype(int)
    n = int(k[-1]) + 1
    forces = np.full((n, forces_n.shape[1]), np.nan)
    poses = np.full((n, 3), np.nan)
    forces[k] = forces_n
    poses[k] = pose
    for i in range(1, n):
        if np.isnan(forces[i, 0]):
            forces[i] = forces[i - 1]
    return StepLog(t[0] + dt * np.arange(n), forces, poses)
