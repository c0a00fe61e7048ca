"""Identification of the horizontal-plane model from a step log: a pure output-error fit.

The model is Fossen's (2011) 3-DOF form (the paper's eq. 1-6) with effective (rigid-body +
added) masses m_x, m_y and yaw inertia I_z on the diagonal, the rigid-body mass m and centre
of gravity (x_g, y_g) known from the vehicle file (weighed), diagonal linear and quadratic
damping on the velocity through the water, in the body frame, and what a vehicle has that the
controller's model takes as known (`EXTRA_PARAMETERS`):

    M nu_dot = k tau_T - c(nu) - D(nu_r) nu_r - D_c(nu_r) + k b(psi),   eta_dot = J(psi) nu
    M = [[m_x, 0, -m y_g], [0, m_y, m x_g + m_vr], [-m y_g, m x_g + m_vr, I_z]]
    c = [-m_y v r - m x_g r^2,  m_x u r - m y_g r^2,  m x_g u r + m y_g v r + (m_y - m_x) u v]
    D(nu_r) = diag(d_u + d_uu |u_r|, d_v + d_vv |v_r|, d_r + d_rr |r|)
    D_c = [0, d_vr r, (d_rv + d_rvv |v_r|) v_r]           (sway-yaw coupling)
    nu_r = nu - J(psi)^T [c_north, c_east, 0]   (the current, steady over each segment)
    b = J(psi)^T [bias_north, bias_east, 0] + [0, 0, bias_yaw]  (a steady push, world frame)
    tau_T = B_h lag(dead_zone(F))   (first-order lag `lag_s`, dead band `dead_band_n`)

with F the logged thruster forces (held over each control step) and B_h the vehicle file's
geometry. The thrust scale k (true thrust over commanded) divides every term but the weighed
m x_g, m y_g ones, so the fit works per commanded newton (masses, damping and biases divided
by k: what the controller, which commands newtons through its own thrust curve, needs) and k
is seen only through m x_g, m y_g: with the CG at the origin it is refused (not identifiable)
and nothing else suffers. The log is cut into segments of `segment_s`; every
`holdout_every`-th is held out, the others are each simulated (RK4, the lag exact within a
step) from their own initial pose and body velocity, which are fitted with the parameters
(multiple shooting: an error in one segment does not carry into the next), and the current
through each (a real current drifts over a run: a disturbance state, not a parameter). The
residuals are the measured pose minus the simulated one, weighted by the measurement's
standard deviations, and scipy's trust-region least squares (`least_squares`, method "trf",
with bounds; the sparse Jacobian by forward differences in one batched simulation) minimises
them. Output error, not
equation error: the noise is on the measured pose only, no derivative of a noisy signal
enters the fit.

Uncertainty: the covariance s^2 (J^T J)^-1 at the solution (s^2 the residual variance per
degree of freedom), marginal over the segments' states. A parameter whose relative standard
deviation exceeds `max_relative_std` is refused: the excitation did not identify it (its
column of J is too weak or too close to a combination of others). The model is refused when
m_x, m_y or I_z is, or when on the held-out segments (their initial states and currents
fitted, the parameters held) an axis explains less than `min_explained` of the motion
(`explained_motion`): "yaw explains 12 % of held-out motion (needs 60 %)".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.optimize
import scipy.sparse
from numpy.typing import NDArray

from rov_companion.control.model import ThrusterGeometry

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]

PARAMETERS = ("m_x", "m_y", "I_z", "d_u", "d_v", "d_r", "d_uu", "d_vv", "d_rr")
UNITS = ("kg", "kg", "kg m^2", "N s/m", "N s/m", "N m s/rad", "N s^2/m^2", "N s^2/m^2",
         "N m s^2/rad^2")  # fmt: skip
# What the vehicle has and the controller's model takes as known: the thrust scale k (true
# thrust over commanded), the thrusters' first-order lag, the current's bias (north, east
# force in commanded newtons, and a yaw moment). Fitted, reported, never required.
EXTRA_PARAMETERS = ("thrust_scale", "lag_s", "bias_north_n", "bias_east_n", "bias_yaw_n_m",
                    "m_vr", "d_vr", "d_rv", "d_rvv", "dead_band_n")  # fmt: skip
EXTRA_UNITS = ("-", "s", "N", "N", "N m", "kg m", "N s/rad", "N s", "N s^2/m", "N")
ALL_PARAMETERS = PARAMETERS + EXTRA_PARAMETERS
AXES = ("surge", "sway", "yaw")
# The controller needs these; without them the fit is not accepted.
REQUIRED = ("m_x", "m_y", "I_z")
_P = len(ALL_PARAMETERS)
_LOWER = np.array([0.5, 0.5, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                   0.2, 0.0, -100.0, -100.0, -10.0, -5.0, -50.0, -50.0, -100.0, 0.0])  # fmt: skip
_UPPER = np.array([500.0, 500.0, 50.0, 1e3, 1e3, 1e2, 1e4, 1e4, 1e3,
                   5.0, 1.0, 100.0, 100.0, 10.0, 5.0, 50.0, 50.0, 100.0, 10.0])  # fmt: skip
_INITIAL = np.array([15.0, 15.0, 0.5, 5.0, 5.0, 1.0, 50.0, 50.0, 1.0,
                     1.0, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1])  # fmt: skip
# The size of each parameter that relative standard deviations of a value near 0 (the
# biases and couplings, which may well be 0) are taken against.
_TYPICAL = np.array([15.0, 15.0, 0.5, 5.0, 5.0, 1.0, 50.0, 50.0, 1.0,
                     1.0, 0.05, 1.0, 1.0, 0.1, 0.1, 0.5, 0.5, 1.0, 0.5])  # fmt: skip
_SUBSTEPS = 2  # RK4 steps per control step
# A segment's state: pose, body velocity, and the current through it (north, east [m/s]),
# which a real current changes from segment to segment (the SITL's, eq. 22-23).
_NX = 8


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
    """The fit: estimates by name (`ALL_PARAMETERS`), the weighted residual RMS, the pose
    residual RMS in metres and radians on the fitted segments, the condition number of the
    scaled information matrix, and the held-out validation: per axis (`AXES`) the share of
    the held-out motion the model explains (`explained_motion`), against `min_explained`."""

    estimates: dict[str, Estimate]
    residual_rms: float
    pos_residual_rms_m: float
    yaw_residual_rms_rad: float
    condition_number: float
    samples: int
    validation: dict[str, float]
    min_explained: float
    held_out_segments: int
    current_ned_m_s: tuple[float, float] = (0.0, 0.0)
    """The current through the water (north, east), mean over the fitted segments."""

    @property
    def refusal(self) -> str:
        """Why the model is refused ("" when accepted): parameters not identified, or the
        first axis whose held-out motion it does not explain."""
        e = self.estimates
        why = [f"{n} ({e[n].refused.split(': ', 1)[-1]})" for n in REQUIRED if not e[n].accepted]
        if why:
            return f"not identified: {', '.join(why)}"
        for axis in AXES:
            share = self.validation[axis]
            if not share >= self.min_explained:
                return (
                    f"{axis} explains {max(share, -9.99) * 100:.0f} % of held-out motion "
                    f"(needs {self.min_explained * 100:.0f} %)"
                )
        return ""

    @property
    def accepted(self) -> bool:
        return not self.refusal

    def validation_text(self) -> str:
        """ "surge 97 %, sway 95 %, yaw 91 %": the held-out shares, as the daemon says them."""
        return ", ".join(f"{a} {max(self.validation[a], -9.99) * 100:.0f} %" for a in AXES)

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
    """d/dt of states x (S, 8) = [x, y, psi, u, v, r, current_north, current_east] under
    the lagged commanded body wrenches tau (S, 3), with each row's parameters th (S, 19) and
    inverse mass matrix M_inv (S, 3, 3); the model of the module docstring divided by the
    thrust scale k (commanded newtons)."""
    m_x, m_y, _, d_u, d_v, d_r, d_uu, d_vv, d_rr, k, _, b_n, b_e, b_r = th.T[:14]
    _, d_vr, d_rv, d_rvv, _ = th.T[14:]
    c_n, c_e = x[:, 6], x[:, 7]
    m = known.mass_kg / k
    xg, yg = known.cg_body_m
    psi, u, v, r = x[:, 2], x[:, 3], x[:, 4], x[:, 5]
    c, s = np.cos(psi), np.sin(psi)
    # Damping acts on the velocity through the water: the current (north, east) turned
    # into the body frame taken off.
    u_r, v_r = u - (c * c_n + s * c_e), v - (-s * c_n + c * c_e)
    rhs = np.empty((x.shape[0], 3))
    rhs[:, 0] = tau[:, 0] + c * b_n + s * b_e + m_y * v * r + m * xg * r * r
    rhs[:, 0] -= (d_u + d_uu * np.abs(u_r)) * u_r
    rhs[:, 1] = tau[:, 1] - s * b_n + c * b_e - m_x * u * r + m * yg * r * r
    rhs[:, 1] -= (d_v + d_vv * np.abs(v_r)) * v_r + d_vr * r
    rhs[:, 2] = (
        tau[:, 2]
        + b_r
        - m * (xg * u * r + yg * v * r)
        - (m_y - m_x) * u * v
        - (d_r + d_rr * np.abs(r)) * r
        - (d_rv + d_rvv * np.abs(v_r)) * v_r
    )
    out = np.empty_like(x)
    out[:, 0] = c * u - s * v
    out[:, 1] = s * u + c * v
    out[:, 2] = r
    out[:, 3:6] = np.matmul(M_inv, rhs[:, :, None])[:, :, 0]
    out[:, 6:] = 0.0  # the segment's current is steady
    return out


def mass_matrix(th: FloatArray, known: KnownRigidBody) -> FloatArray:
    """M / k of the module docstring from the parameters `th` and the known rigid body."""
    m = known.mass_kg / th[9]
    xg, yg = known.cg_body_m
    m_vr = m * xg + th[14]
    return np.array([[th[0], 0.0, -m * yg], [0.0, th[1], m_vr], [-m * yg, m_vr, th[2]]])


def dead_zone(forces_n: FloatArray, dead_band_n: FloatArray) -> FloatArray:
    """What a thruster with a dead band makes of commanded forces: nothing within
    +-dead_band_n, the command less the band beyond it (continuous; per row, the band
    broadcast over the trailing axes)."""
    out: FloatArray = np.sign(forces_n) * np.maximum(np.abs(forces_n) - dead_band_n, 0.0)
    return out


def simulate_segments(
    x0: FloatArray,
    forces: FloatArray,
    th: FloatArray,
    dt_s: float,
    known: KnownRigidBody,
    B_h: FloatArray,
    f0: FloatArray | None = None,
) -> FloatArray:
    """Poses (S, L, 3) of S segments from states x0 (S, 8) under commanded thruster forces
    (S, L, n) held over each of the L steps, the wrench B_h (3, n) of their dead-zoned thrust
    (`dead_zone`, band th[18]); row 0 is the initial pose. th: the parameters (19,), or each
    segment's (S, 19). The thrust follows the command with the first-order lag th[10] [s],
    exactly within a step (w = c + (w0 - c) exp(-t / T)), from the thrust of the forces f0
    (S, n) at the segment's start (the first command, unless given); over each RK4 substep
    the thrust is its exact mean there."""
    th = np.broadcast_to(th, (forces.shape[0], _P))
    band = th[:, 18][:, None, None]
    tau = dead_zone(forces, band) @ B_h.T
    first = forces[:, 0] if f0 is None else f0
    w0 = dead_zone(first, band[:, :, 0]) @ B_h.T
    n_seg, n_steps = tau.shape[0], tau.shape[1]
    poses = np.empty((n_seg, n_steps, 3))
    unique, which = np.unique(th, axis=0, return_inverse=True)
    M_inv: FloatArray = np.linalg.inv(np.array([mass_matrix(t, known) for t in unique]))[
        which.ravel()
    ]
    h = dt_s / _SUBSTEPS
    lag = np.maximum(th[:, 10:11], 1e-9)
    # The lag's mean over each substep j (gap fraction), and what is left at the step's end:
    # smooth in the lag down to 0, so the fit can tell a short lag from none.
    mean = [lag / h * (np.exp(-j * h / lag) - np.exp(-(j + 1) * h / lag)) for j in range(_SUBSTEPS)]
    left = np.exp(-dt_s / lag)
    x = x0.copy()
    w = w0
    for k in range(n_steps):
        poses[:, k] = x[:, :3]
        cmd = tau[:, k]
        gap = w - cmd
        for j in range(_SUBSTEPS):
            w_j = cmd + gap * mean[j]
            k1 = _derivative(x, w_j, th, known, M_inv)
            k2 = _derivative(x + 0.5 * h * k1, w_j, th, known, M_inv)
            k3 = _derivative(x + 0.5 * h * k2, w_j, th, known, M_inv)
            k4 = _derivative(x + h * k3, w_j, th, known, M_inv)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        w = cmd + gap * left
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
    return np.array([p[0, 0], p[0, 1], psi, u, v, slope[2], 0.0, 0.0])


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


def _segments(
    log: StepLog, seg_len: int, n_seg: int
) -> tuple[FloatArray, FloatArray, BoolArray, FloatArray]:
    """The log cut into `n_seg` segments of `seg_len` steps: commanded forces (S, L, n),
    measured poses (S, L, 3, yaw continuous within a segment), their mask (S, L), and each
    segment's starting forces (the command of the step before it)."""
    used = n_seg * seg_len
    forces = log.forces_n[:used]
    tau = forces.reshape(n_seg, seg_len, forces.shape[1])
    meas = log.pose[:used].reshape(n_seg, seg_len, 3).copy()
    mask = np.all(np.isfinite(meas), axis=2)
    if np.any(mask.sum(axis=1) < 3):
        raise IdentificationError("a segment has fewer than 3 measured poses")
    # Keep each segment's yaw continuous so that a wrap never counts as an error.
    for s in range(n_seg):
        ok = mask[s]
        meas[s, ok, 2] = np.unwrap(meas[s, ok, 2])
    f0 = np.vstack([forces[:1], forces[seg_len - 1 : used - 1 : seg_len]])
    return tau, meas, mask, f0


def _state_jacobian_sim(
    z_states: FloatArray,
    h_states: FloatArray,
    tau: FloatArray,
    th_cases: FloatArray,
    dt: float,
    known: KnownRigidBody,
    B: FloatArray,
    w0: FloatArray,
    n_extra: int,
) -> FloatArray:
    """One batched simulation: `n_extra` leading cases with the parameters `th_cases`
    (n_extra, S, 19) from the states, then the six cases each with one state component
    moved by `h_states` (S, 8) in every segment at once, with th_cases[0]. (n_extra + 8, S,
    L, 3) poses."""
    n_seg = z_states.shape[0]
    state_cases = np.tile(z_states, (n_extra + _NX, 1, 1))
    for c in range(_NX):
        state_cases[n_extra + c, :, c] += h_states[:, c]
    ths = np.concatenate([th_cases, np.tile(th_cases[0], (_NX, 1, 1))])
    n = n_extra + _NX
    return simulate_segments(
        state_cases.reshape(-1, _NX), np.tile(tau, (n, 1, 1)), ths.reshape(-1, _P), dt, known, B,
        np.tile(w0, (n, 1)),
    ).reshape(n, n_seg, tau.shape[1], 3)  # fmt: skip


def _state_columns(
    diff: FloatArray, dx_states: FloatArray, row_segment: IntArray, first_col: int
) -> tuple[list[FloatArray], list[IntArray], list[IntArray]]:
    """The sparse Jacobian entries (data, rows, columns) of the segments' six states."""
    rows = np.arange(diff.shape[1])
    data: list[FloatArray] = []
    row_idx: list[IntArray] = []
    col_idx: list[IntArray] = []
    for c in range(_NX):
        data.append(diff[c] / dx_states[row_segment, c])
        row_idx.append(rows)
        col_idx.append(first_col + _NX * row_segment + c)
    return data, row_idx, col_idx


def _fit_states(
    th: FloatArray,
    tau: FloatArray,
    meas: FloatArray,
    mask: BoolArray,
    w0: FloatArray,
    dt: float,
    known: KnownRigidBody,
    B: FloatArray,
    weights: FloatArray,
) -> FloatArray:
    """The segments' initial states that fit their measured poses best, parameters `th`
    held: the held-out segments' states, which belong to no model."""
    n_seg = tau.shape[0]
    x0 = np.array([_initial_states(meas[s], dt) for s in range(n_seg)])
    row_segment = np.repeat(np.nonzero(mask)[0], 3)

    def residuals(z: FloatArray) -> FloatArray:
        sim = simulate_segments(z.reshape(n_seg, _NX), tau, th, dt, known, B, w0)
        return (((sim - meas) * weights)[mask, :]).ravel()

    def jacobian(z: FloatArray) -> scipy.sparse.csr_matrix:
        h = _forward_steps(z, np.full(z.size, -np.inf), np.full(z.size, np.inf)).reshape(-1, _NX)
        states = z.reshape(n_seg, _NX)
        sim = _state_jacobian_sim(states, h, tau, np.tile(th, (1, n_seg, 1)), dt, known, B, w0, 1)
        r = ((sim - meas) * weights)[:, mask, :].reshape(1 + _NX, -1)
        data, rows, cols = _state_columns(r[1:] - r[0], (states + h) - states, row_segment, 0)
        return scipy.sparse.csr_matrix(
            (np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))),
            shape=(r.shape[1], _NX * n_seg),
        )

    sol = scipy.optimize.least_squares(residuals, x0.ravel(), jac=jacobian, x_scale="jac",
                                       method="trf", max_nfev=50)  # fmt: skip
    states: FloatArray = sol.x.reshape(n_seg, _NX)
    return states


def explained_motion(sim: FloatArray, meas: FloatArray, mask: BoolArray) -> dict[str, float]:
    """Per axis (surge, sway, yaw), the share of the measured motion a model explains:
    1 - SSE(model) / SSE(line), where the line is each coordinate's best straight line over
    its segment (a vehicle coasting at constant velocity: what no force explains) and the
    position errors are turned into the body frame at the measured yaw. 1: every measured
    pose; 0: no better than coasting; below 0: worse."""
    t = np.arange(meas.shape[1], dtype=float)
    line = np.empty_like(meas)
    for s in range(meas.shape[0]):
        ok = mask[s]
        coef = np.polyfit(t[ok], meas[s, ok], 1)
        line[s] = np.outer(t, coef[0]) + coef[1]
    psi = meas[..., 2]
    c, s_ = np.cos(psi), np.sin(psi)

    def body_sse(err: FloatArray) -> FloatArray:
        surge = c * err[..., 0] + s_ * err[..., 1]
        sway = -s_ * err[..., 0] + c * err[..., 1]
        body = np.stack([surge, sway, err[..., 2]], axis=-1)[mask]
        out: FloatArray = np.sum(body**2, axis=0)
        return out

    model, coast = body_sse(sim - meas), body_sse(line - meas)
    return {a: float(1.0 - model[i] / max(coast[i], 1e-300)) for i, a in enumerate(AXES)}


def fit(
    log: StepLog,
    geometry: ThrusterGeometry,
    known: KnownRigidBody,
    *,
    pos_std_m: float = 0.01,
    yaw_std_rad: float = 0.005,
    segment_s: float = 5.0,
    max_relative_std: float = 0.1,
    holdout_every: int = 4,
    min_explained: float = 0.6,
) -> FitResult:
    """Fit the parameters to `log` (see the module docstring) on all segments but every
    `holdout_every`-th, and validate on those (`explained_motion`, each axis at least
    `min_explained`); never raises on a poor fit (it refuses parameters or the model), only on
    a log that cannot be fitted at all (too short, a force not finite, `motionless`)."""
    dt = log.dt_s
    n = len(log.time_s)
    seg_len = max(5, round(segment_s / dt))
    n_all = n // seg_len
    if n_all < 3:
        raise IdentificationError(f"log too short: {n} steps, need 3 segments of {seg_len}")
    if not np.all(np.isfinite(log.forces_n)):
        raise IdentificationError("a thruster force in the log is not finite")
    tau_all, meas_all, mask_all, w0_all = _segments(log, seg_len, n_all)
    B = geometry.B_h()
    why = motionless(log, pos_std_m, yaw_std_rad)
    if why:
        raise IdentificationError(why)
    held = np.zeros(n_all, dtype=bool)
    held[holdout_every // 2 :: holdout_every] = True
    if held.all() or not held.any():
        held[:] = False
        held[-1] = True
    tau, meas, mask, w0 = tau_all[~held], meas_all[~held], mask_all[~held], w0_all[~held]
    n_seg = tau.shape[0]
    x0 = np.array([_initial_states(meas[s], dt) for s in range(n_seg)])
    weights = np.array([1.0 / pos_std_m, 1.0 / pos_std_m, 1.0 / yaw_std_rad])

    def weighted_errors(sim: FloatArray) -> FloatArray:
        """The measured poses' weighted errors (..., K, 3) of simulated poses (..., S, L, 3)."""
        err: FloatArray = ((sim - meas) * weights)[..., mask, :]
        return err

    def residuals(z: FloatArray) -> FloatArray:
        sim = simulate_segments(z[_P:].reshape(n_seg, _NX), tau, z[:_P], dt, known, B, w0)
        return weighted_errors(sim).ravel()

    lower = np.concatenate([_LOWER, np.full(_NX * n_seg, -np.inf)])
    upper = np.concatenate([_UPPER, np.full(_NX * n_seg, np.inf)])
    # Each residual's segment, in the order `residuals` ravels them.
    row_segment = np.repeat(np.nonzero(mask)[0], 3)
    n_rows, n_cols = row_segment.size, _P + _NX * n_seg

    def jacobian(z: FloatArray) -> scipy.sparse.csr_matrix:
        """Forward differences of `residuals`, in one batched simulation: the base case,
        each parameter perturbed in every segment, and each of the six state components
        perturbed in every segment at once (a segment's state moves its own residuals
        only). Steps as scipy's '2-point' takes them (`_forward_steps`)."""
        h = _forward_steps(z, lower, upper)
        th, states = z[:_P], z[_P:].reshape(n_seg, _NX)
        h_states = h[_P:].reshape(n_seg, _NX)
        th_cases = np.tile(th, (1 + _P, n_seg, 1))
        for i in range(_P):
            th_cases[1 + i, :, i] += h[i]
        sim = _state_jacobian_sim(states, h_states, tau, th_cases, dt, known, B, w0, 1 + _P)
        r = weighted_errors(sim).reshape(1 + _P + _NX, n_rows)
        diff = r[1:] - r[0]
        dx_th = (th + h[:_P]) - th
        rows = np.arange(n_rows)
        data = [(diff[:_P] / dx_th[:, None]).T.ravel()]
        row_idx, col_idx = [np.repeat(rows, _P)], [np.tile(np.arange(_P), n_rows)]
        d, ri, ci = _state_columns(diff[_P:], (states + h_states) - states, row_segment, _P)
        return scipy.sparse.csr_matrix(
            (
                np.concatenate(data + d),
                (np.concatenate(row_idx + ri), np.concatenate(col_idx + ci)),
            ),
            shape=(n_rows, n_cols),
        )

    z0 = np.concatenate([_INITIAL, x0.ravel()])
    sol = scipy.optimize.least_squares(residuals, z0, jac=jacobian, bounds=(lower, upper),
                                       x_scale="jac", method="trf", max_nfev=100)  # fmt: skip
    r = sol.fun
    dof = max(1, r.size - sol.x.size)
    s2 = float(r @ r) / dof
    jac = sol.jac.toarray() if scipy.sparse.issparse(sol.jac) else np.asarray(sol.jac)
    theta = sol.x[:_P]
    # Parameters near 0 are scaled by a typical size, not by their value. A direction the
    # log says nothing of (the thrust scale with r_g = 0: every term divides by it alike)
    # is an eigenvalue of the scaled information at rounding level; a parameter with a
    # share of it has no standard deviation (infinite: refused), the others keep theirs.
    typical = np.maximum(np.abs(theta), 0.01 * _TYPICAL)
    scale = np.concatenate([typical, np.ones(_NX * n_seg)])
    scaled = (jac.T @ jac) * np.outer(scale, scale)
    eig, vec = np.linalg.eigh(scaled)
    blind = eig <= 1e-10 * eig[-1]
    cond = float(eig[-1] / max(eig[~blind][0] if (~blind).any() else 0.0, 1e-300))
    var = np.sum(vec[:, ~blind] ** 2 / eig[~blind], axis=1) * scale**2 * s2
    unseen = np.sum(vec[:, blind] ** 2, axis=1) > 1e-6
    std = np.where(unseen, np.inf, np.sqrt(np.clip(var, 0.0, None)))[:_P]
    estimates = {}
    for i, name in enumerate(ALL_PARAMETERS):
        rel = std[i] / max(abs(theta[i]), 0.01 * _TYPICAL[i]) if i >= 11 else (
            std[i] / abs(theta[i]) if theta[i] != 0.0 else math.inf)  # fmt: skip
        shown = f"{rel:.0%}" if rel < 10.0 else "over 1000%"
        refused = "" if rel <= max_relative_std else (
            f"not identified by this excitation: relative standard deviation {shown} > "
            f"{max_relative_std:.0%}")  # fmt: skip
        estimates[name] = Estimate(name, float(theta[i]), float(std[i]), refused)
    segment_states = sol.x[_P:].reshape(n_seg, _NX)
    fitted = simulate_segments(segment_states, tau, theta, dt, known, B, w0)
    pose_err = (fitted - meas)[mask]
    h_tau, h_meas, h_mask, h_w0 = tau_all[held], meas_all[held], mask_all[held], w0_all[held]
    h_states = _fit_states(theta, h_tau, h_meas, h_mask, h_w0, dt, known, B, weights)
    h_sim = simulate_segments(h_states, h_tau, theta, dt, known, B, h_w0)
    return FitResult(
        estimates=estimates,
        residual_rms=float(np.sqrt(np.mean(r**2))),
        pos_residual_rms_m=float(np.sqrt(np.mean(pose_err[:, :2] ** 2))),
        yaw_residual_rms_rad=float(np.sqrt(np.mean(pose_err[:, 2] ** 2))),
        condition_number=cond,
        samples=int(mask.sum()),
        validation=explained_motion(h_sim, h_meas, h_mask),
        min_explained=min_explained,
        held_out_segments=int(held.sum()),
        current_ned_m_s=(float(segment_states[:, 6].mean()), float(segment_states[:, 7].mean())),
    )
