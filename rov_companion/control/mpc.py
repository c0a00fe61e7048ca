"""Linear MPC on the feedback-linearized error model (paper eq. 13-21), solved by DAQP on the
condensed QP (`rov_companion.control.dense_qp`, the default) or by OSQP on the sparse QP below
(`MpcParams.solver`); both solve the same QP.

Error model (eq. 13): E = [e; e_v], E(k+1) = A E(k) + B_mpc F_mpc(k), A = [[I, dt I], [0, I]],
B_mpc = [0; dt B_F], B_F = M_eta^-1 B_eta held over the horizon and refreshed every step.

Formulation. Since B_F(psi) = J(psi) M_hRB^-1 B_h, the error rotated into the present heading,
E' = T^T E with T = blkdiag(J, J), obeys E'(k+1) = A E' + B' F with a constant
B' = [0; dt M_hRB^-1 B_h] (A commutes with T). The QP is posed sparse, with the predicted
errors, the forces and the slacks as variables and the dynamics as equality rows: in heading
coordinates its constraint matrix and the terminal law K_f are constant, and only the weights
Q' = T^T Q T and P' (the Lyapunov solution for Q') depend on psi, affinely in
(cos 2 psi, sin 2 psi). OSQP is set up once; each step updates l, u and the Hessian values in
place (fixed sparsity) and warm-starts from the shifted previous plan. The condensed form
eliminates the equality rows from this same QP (dense_qp's docstring).

Scaling. The QP is equilibrated once, at set-up, by the modified Ruiz iteration OSQP itself
runs (`equilibrate`), and handed to OSQP scaled, with OSQP's own scaling off: OSQP scales
again on every matrix update, which would triple the cost of the per-step Hessian update,
while the Hessian's rotation with psi leaves its magnitudes, and so the scaling, nearly the
same. Solutions and duals are unscaled on the way out.

Constraints. Thrust limits are hard (eq. 15). The discs of eq. 14 and 16 are replaced by
inscribed regular polygons (`polygon_sides` sides, vertices on the circle), and the state and
terminal sets are softened with exact-penalty slacks: one non-negative slack per constraint
group (position, yaw, velocity, yaw rate) shared over stages 1..N-1 (its largest violation),
and four more for the terminal set at stage N. The paper's own start lies outside the state
set, and the 1 cm terminal set cannot be reached within N dt, so hard sets would make the QP
infeasible.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import NDArray

from rov_companion.control.dense_qp import CondensedQp, CondensedQpError, prediction_matrices
from rov_companion.control.model import HorizontalModel, rotation_J

FloatArray = NDArray[np.float64]

STATUS_SOLVED = "solved"
MAX_WEIGHT = 1e6
# How the QP is solved, not which QP: OSQP's ADMM step size at set-up (then adapted) and the
# iterations between its convergence checks. On the paper's and the BlueROV2's circles these
# took OSQP's p99 iterations per step from 125-175 (its defaults, 0.1 and 25) to 35-85, with
# the same polished solutions. SCALING_ITERATIONS: of `equilibrate` (OSQP's own default).
OSQP_RHO = 1.0
OSQP_CHECK_TERMINATION = 5
SCALING_ITERATIONS = 10
# DAQP's iteration limit: it needs 1-10 active-set changes per step on the benchmarked QPs.
DAQP_MAX_ITER = 1000
SolverName = Literal["daqp", "osqp"]
SOLVERS: tuple[SolverName, ...] = ("daqp", "osqp")


class MpcError(Exception):
    """The MPC could not be set up from its parameters."""


@dataclass(frozen=True)
class MpcParams:
    """MPC weights, horizon and constraints (paper Table 1 and simulation section)."""

    dt_s: float = 0.1
    """Discretization step of the error model (eq. 13); must equal loop.period_s [s]."""
    horizon: int = 10
    """Prediction horizon N [steps]."""
    Q_diag: tuple[float, ...] = (20.0, 25.0, 10.0, 20.0, 25.0, 10.0)
    """State weight Q's diagonal, [e_x, e_y, e_psi, e_vx, e_vy, e_r]."""
    R_diag: tuple[float, ...] = (2.0, 2.0, 2.0, 2.0)
    """Input weight R's diagonal, one per thruster."""
    c_s_times_dt: float = 1.01  # c_s = 1.01 / dt (Table 1)
    """The terminal law's c_s times dt (c_s = 1.01 / dt in Table 1)."""
    # [eps_d m, eps_psi rad, eps_v m/s, eps_r rad/s]
    eps: tuple[float, float, float, float] = (0.5, np.pi / 18, 0.5, np.pi / 18)
    """State set (eq. 14): [eps_d m, eps_psi rad, eps_v m/s, eps_r rad/s], softened."""
    eps_terminal: tuple[float, float, float, float] = (0.01, np.pi / 180, 0.01, np.pi / 180)
    """Terminal set (eq. 16): [m, rad, m/s, rad/s], softened."""
    thrust_min_n: float = -40.0
    """Lowest thrust per thruster (eq. 15), hard; within the thrust curve [N]."""
    thrust_max_n: float = 50.0
    """Highest thrust per thruster (eq. 15), hard; within the thrust curve [N]."""
    polygon_sides: int = 8
    """Sides of the regular polygons inscribed in the discs of eq. 14 and 16."""
    slack_weight: float = 100.0  # exact-penalty weight per unit of violation
    """Exact-penalty (linear) weight per unit of a softened set's violation."""
    slack_quadratic_weight: float = 100.0
    """Quadratic weight of a softened set's violation."""
    osqp_eps_abs: float = 1e-5
    """OSQP's absolute tolerance."""
    osqp_eps_rel: float = 1e-5
    """OSQP's relative tolerance."""
    osqp_max_iter: int = 4000
    """OSQP's iteration limit per step; beyond it the step falls back to the feed-forward."""
    osqp_polish: bool = True
    """Let OSQP polish its solution."""
    # Left out of the sweep's run ids at its default, so that the ids of results shipped
    # before it existed stay the same (both solvers give the same plan to ~1e-6 N).
    solver: SolverName = field(default="daqp", metadata={"in_run_id": "unless_default"})
    """The QP solver: "daqp" (condensed form, dual active set) or "osqp" (sparse form, ADMM)."""

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise MpcError(f"mpc: solver {self.solver!r} is not one of {', '.join(SOLVERS)}")
        if self.dt_s <= 0 or self.horizon < 2:
            raise MpcError("mpc: dt_s must be > 0 and horizon >= 2")
        if len(self.Q_diag) != 6 or min(self.Q_diag) <= 0:
            raise MpcError("mpc: Q_diag needs six positive entries")
        if len(self.R_diag) != 4 or min(self.R_diag) <= 0:
            raise MpcError("mpc: R_diag needs four positive entries")
        for name, weights in (("Q_diag", self.Q_diag), ("R_diag", self.R_diag)):
            # Beyond this the QP's KKT matrix no longer factors in double precision.
            if max(weights) > MAX_WEIGHT:
                raise MpcError(f"mpc: {name} entries must be at most {MAX_WEIGHT:g}")
        if not 0.0 < self.c_s_times_dt < 2.0:
            raise MpcError("mpc: c_s dt must be in (0, 2) so that |1 - c_s dt| < 1 (eq. 18)")
        if min(self.eps) <= 0 or min(self.eps_terminal) <= 0:
            raise MpcError("mpc: eps and eps_terminal must be positive")
        if not self.thrust_min_n < 0.0 < self.thrust_max_n:
            raise MpcError("mpc: need thrust_min_n < 0 < thrust_max_n")
        if self.polygon_sides < 4:
            raise MpcError("mpc: polygon_sides must be >= 4")


@dataclass(frozen=True)
class MpcResult:
    """One QP solve: the first input, the whole plan, and the solver's account of it."""

    f_mpc_n: FloatArray  # first input of the plan, 4 thrusters [N]
    plan_n: FloatArray  # (N, 4)
    status: str
    iterations: int
    solve_time_s: float
    slack_active: bool
    slacks: FloatArray = field(default_factory=lambda: np.zeros(8))
    cost: float = float("nan")

    @property
    def ok(self) -> bool:
        return self.status == STATUS_SOLVED and bool(np.all(np.isfinite(self.f_mpc_n)))


def solve_discrete_lyapunov(Acl: FloatArray, W: FloatArray) -> FloatArray:
    """X = Acl^T X Acl + W, by the Kronecker form (small matrices only)."""
    n = Acl.shape[0]
    lhs = np.eye(n * n) - np.kron(Acl.T, Acl.T)
    x = np.linalg.solve(lhs, W.reshape(-1))
    X = x.reshape(n, n)
    result: FloatArray = 0.5 * (X + X.T)
    return result


def polygon_normals(sides: int) -> FloatArray:
    """Unit outward normals of a regular polygon inscribed in the unit circle (sides x 2)."""
    angles = 2.0 * np.pi * (np.arange(sides) + 0.5) / sides
    return np.column_stack([np.cos(angles), np.sin(angles)])


def heading_weight_basis(diag: tuple[float, ...]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """T^T Q T = Q0 + cos(2 psi) Qc + sin(2 psi) Qs for Q = diag(qx, qy, qpsi, qvx, qvy, qr)."""
    Q0 = np.zeros((6, 6))
    Qc = np.zeros((6, 6))
    Qs = np.zeros((6, 6))
    for base in (0, 3):
        a, b, w = diag[base], diag[base + 1], diag[base + 2]
        Q0[base, base] = Q0[base + 1, base + 1] = 0.5 * (a + b)
        Q0[base + 2, base + 2] = w
        Qc[base, base] = 0.5 * (a - b)
        Qc[base + 1, base + 1] = -0.5 * (a - b)
        Qs[base, base + 1] = Qs[base + 1, base] = -0.5 * (a - b)
    return Q0, Qc, Qs


MIN_SCALING, MAX_SCALING = 1e-4, 1e4


def _limit_norms(norms: FloatArray | float) -> FloatArray:
    """Norms as scaling divisors: tiny ones (empty rows, columns) count as 1, huge ones clip."""
    return np.where(norms < MIN_SCALING, 1.0, np.minimum(norms, MAX_SCALING))


def equilibrate(
    P: FloatArray, q: FloatArray, A: FloatArray, iterations: int
) -> tuple[FloatArray, FloatArray, float]:
    """Scalings (D, E, c) of min x'Px/2 + q'x s.t. l <= Ax <= u, by modified Ruiz iteration.

    Each iteration divides every column of the KKT matrix [[P, A'], [A, 0]] by the square root
    of its largest entry (D for the variables, E for the constraints), then scales the cost by
    c so that P's mean column norm (or q's largest entry, if larger) is 1: the scaled problem
    is min c (x~'(DPD)x~/2 + (Dq)'x~) s.t. El <= (EAD)x~ <= Eu, with x = D x~, y = E y~ / c.
    `P` dense and symmetric (both triangles).
    """
    n, m = P.shape[0], A.shape[0]
    D, E, c = np.ones(n), np.ones(m), 1.0
    Ps, As, qs = P.copy(), A.copy(), q.astype(float).copy()
    for _ in range(iterations):
        col = np.maximum(np.max(np.abs(Ps), axis=0), np.max(np.abs(As), axis=0))
        d = 1.0 / np.sqrt(_limit_norms(col))
        e = 1.0 / np.sqrt(_limit_norms(np.max(np.abs(As), axis=1)))
        D, E = D * d, E * e
        Ps = d[:, None] * Ps * d[None, :]
        As = e[:, None] * As * d[None, :]
        qs = d * qs
        mean_col = float(_limit_norms(np.mean(np.max(np.abs(Ps), axis=0))))
        q_norm = float(_limit_norms(np.max(np.abs(qs))))
        gamma = 1.0 / float(_limit_norms(max(mean_col, q_norm)))
        Ps, qs, c = gamma * Ps, gamma * qs, c * gamma
    return D, E, c


class DisturbanceMpc:
    """The MPC of eq. 21 for one vehicle model; `solve(E0, yaw_rad, lb, ub) -> MpcResult`."""

    def __init__(self, model: HorizontalModel, params: MpcParams) -> None:
        self.params = params
        p = params
        N, dt = p.horizon, p.dt_s
        nu_ = 4
        self.A = np.block([[np.eye(3), dt * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
        self.B_body = np.vstack([np.zeros((3, 4)), dt * model.B_F_body])
        c_s = p.c_s_times_dt / dt
        self.C = np.hstack([c_s * np.eye(3), np.eye(3)])
        # Terminal law (eq. 19), constant in the heading frame.
        self.K_f_body = -np.linalg.pinv(self.C @ self.B_body) @ self.C @ self.A
        self.A_cl = self.A + self.B_body @ self.K_f_body
        if np.max(np.abs(np.linalg.eigvals(self.A_cl))) >= 1.0:
            raise MpcError("mpc: the terminal law does not stabilise the error model")
        R = np.diag(np.asarray(p.R_diag, dtype=float))
        self.R = R
        self._Q_basis = heading_weight_basis(p.Q_diag)
        P_R = solve_discrete_lyapunov(self.A_cl, self.K_f_body.T @ R @ self.K_f_body)
        P_Q = [solve_discrete_lyapunov(self.A_cl, Qb) for Qb in self._Q_basis]
        self._P_basis = (P_R + P_Q[0], P_Q[1], P_Q[2])

        # Sparse QP in x = [E'_1..E'_N, F_0..F_{N-1}, slacks]: the dynamics are equality rows,
        # so the constraint matrix is constant and sparse and only the stage weights change.
        n_e, n_u, n_s = 6 * N, nu_ * N, 8
        self._n_e, self._n_u, self._n_s = n_e, n_u, n_s
        n_x = n_e + n_u + n_s
        dyn = np.zeros((n_e, n_x))
        for n in range(N):
            dyn[6 * n : 6 * n + 6, 6 * n : 6 * n + 6] = np.eye(6)
            if n > 0:
                dyn[6 * n : 6 * n + 6, 6 * (n - 1) : 6 * n] = -self.A
            dyn[6 * n : 6 * n + 6, n_e + nu_ * n : n_e + nu_ * n + nu_] = -self.B_body
        normals = polygon_normals(p.polygon_sides)
        apothem = np.cos(np.pi / p.polygon_sides)
        rows: list[FloatArray] = []
        bounds: list[float] = []
        for n in range(1, N + 1):
            terminal = n == N
            eps = p.eps_terminal if terminal else p.eps
            off = n_e + n_u + (4 if terminal else 0)
            base = 6 * (n - 1)
            groups = (((0, 1), eps[0]), ((2,), eps[1]), ((3, 4), eps[2]), ((5,), eps[3]))
            for group, (idx, radius) in enumerate(groups):
                directions = normals if len(idx) == 2 else np.array([[1.0], [-1.0]])
                bound = radius * apothem if len(idx) == 2 else radius
                for g in directions:
                    r = np.zeros(n_x)
                    r[[base + i for i in idx]] = g
                    r[off + group] = -1.0
                    rows.append(r)
                    bounds.append(bound)
        state_rows = np.array(rows)
        thrust_rows = np.hstack([np.zeros((n_u, n_e)), np.eye(n_u), np.zeros((n_u, n_s))])
        slack_rows = np.hstack([np.zeros((n_s, n_e + n_u)), np.eye(n_s)])
        A_qp = np.vstack([dyn, thrust_rows, state_rows, slack_rows])
        self._state_bound = np.array(bounds)
        self._rows = (n_e, n_u, state_rows.shape[0], n_s)
        self.A_qp = A_qp
        self._q = np.concatenate([np.zeros(n_e + n_u), np.full(n_s, p.slack_weight)])
        # The Hessian's pattern: a full 6x6 upper block per stage (weights rotate with psi),
        # diagonal for the inputs and slacks; explicit zeros are kept so updates fit the pattern.
        pat = np.zeros((n_x, n_x), dtype=bool)
        for n in range(N):
            pat[6 * n : 6 * n + 6, 6 * n : 6 * n + 6] = True
        pat[np.arange(n_e, n_x), np.arange(n_e, n_x)] = True
        pat = np.triu(pat)
        cols, rows_idx = np.nonzero(pat.T)  # column-major order, as CSC stores it
        self._P_rows, self._P_cols = rows_idx, cols
        # H is affine in (cos 2 psi, sin 2 psi): keep its pattern values for each term.
        H_c = self._hessian(1.0, 0.0) - self._hessian(0.0, 0.0)
        H_s = self._hessian(0.0, 1.0) - self._hessian(0.0, 0.0)
        self._Px_basis = tuple(H[rows_idx, cols] for H in (self._hessian(0.0, 0.0), H_c, H_s))
        self._x_prev: FloatArray | None = None
        self._y_prev: FloatArray | None = None
        self._dense: CondensedQp | None = None
        if p.solver == "daqp":
            Phi, Gamma = prediction_matrices(self.A, self.B_body, N)
            H_basis = (self._hessian(0.0, 0.0), H_c, H_s)
            try:
                self._dense = CondensedQp(
                    Phi, Gamma, H_basis, self._q, state_rows, self._state_bound, n_s, DAQP_MAX_ITER
                )
            except CondensedQpError as exc:
                raise MpcError(f"mpc: {exc}") from exc
        else:
            self._setup_osqp()
        # Inputs and result of the latest solve, so benchmarks can pose the same QP to other
        # solvers and compare the answers.
        self.last_inputs: tuple[FloatArray, float, FloatArray, FloatArray] | None = None
        self.last_result: MpcResult | None = None

    def _setup_osqp(self) -> None:
        """OSQP on the sparse QP, equilibrated here once (module docstring: Scaling)."""
        p = self.params
        n_e, n_u = self._n_e, self._n_u
        n_x = n_e + n_u + self._n_s
        N, nu_ = p.horizon, 4
        # One equilibration, at psi = 0 (module docstring: Scaling).
        D, E, c = equilibrate(self._hessian(1.0, 0.0), self._q, self.A_qp, SCALING_ITERATIONS)
        self._D, self._E, self._c = D, E, c
        factor = c * D[self._P_rows] * D[self._P_cols]
        self._Px_scaled = tuple(factor * b for b in self._Px_basis)
        P_csc = sp.csc_matrix(
            (self._Px_scaled[0] + self._Px_scaled[1], (self._P_rows, self._P_cols)),
            shape=(n_x, n_x),
        )
        A_csc = sp.csc_matrix(E[:, None] * self.A_qp * D[None, :])
        lower, upper = self._bounds(
            np.zeros(6), np.full(4, p.thrust_min_n), np.full(4, p.thrust_max_n)
        )
        # Scaled bounds, rewritten in place each step where they change (stage 1's dynamics
        # rows and the thrust rows), and those rows' scalings.
        self._lower, self._upper = E * lower, E * upper
        self._E_first = E[:6]
        self._E_thrust = E[n_e : n_e + n_u].reshape(N, nu_)
        self._solver = osqp.OSQP()
        self._solver.setup(
            P_csc,
            c * D * self._q,
            A_csc,
            self._lower,
            self._upper,
            eps_abs=p.osqp_eps_abs,
            eps_rel=p.osqp_eps_rel,
            max_iter=p.osqp_max_iter,
            polishing=p.osqp_polish,
            warm_starting=True,
            adaptive_rho_interval=25,
            rho=OSQP_RHO,
            check_termination=OSQP_CHECK_TERMINATION,
            scaling=0,
            verbose=False,
        )

    def _hessian(self, c2: float, s2: float) -> FloatArray:
        """H of x'Hx/2: 2 blkdiag(Q', .., Q', P', R, .., R, w_q I); (c2, s2) = (cos, sin) 2 psi."""
        p = self.params
        N = p.horizon
        Qr = self._Q_basis[0] + c2 * self._Q_basis[1] + s2 * self._Q_basis[2]
        Pr = self._P_basis[0] + c2 * self._P_basis[1] + s2 * self._P_basis[2]
        blocks = [Qr] * (N - 1) + [Pr] + [self.R] * N
        blocks.append(p.slack_quadratic_weight * np.eye(self._n_s))
        H: FloatArray = 2.0 * sp.block_diag(blocks).toarray()
        return H

    def _bounds(
        self, E0_body: FloatArray, lb_n: FloatArray, ub_n: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        N = self.params.horizon
        first = self.A @ E0_body
        dyn = np.zeros(self._n_e)
        dyn[:6] = first
        n_state = self._rows[2]
        lower = np.concatenate(
            [dyn, np.tile(lb_n, N), np.full(n_state, -np.inf), np.zeros(self._n_s)]
        )
        upper = np.concatenate(
            [dyn, np.tile(ub_n, N), self._state_bound, np.full(self._n_s, np.inf)]
        )
        return lower, upper

    def qp_matrices(
        self, E0: FloatArray, yaw_rad: float, lb_n: FloatArray, ub_n: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """The QP of one step as dense (H, q, A, l, u): min x'Hx/2 + q'x s.t. l <= Ax <= u.

        x'Hx/2 + q'x + E0' Q E0 is the cost J of eq. 20 plus the slack penalties.
        """
        E0_body = self._to_heading_frame(E0, yaw_rad)
        c2, s2 = np.cos(2 * yaw_rad), np.sin(2 * yaw_rad)
        lower, upper = self._bounds(E0_body, np.asarray(lb_n, float), np.asarray(ub_n, float))
        return self._hessian(c2, s2), self._q.copy(), self.A_qp, lower, upper

    @staticmethod
    def _to_heading_frame(E0: FloatArray, yaw_rad: float) -> FloatArray:
        """E' = T^T E: the error's position and velocity rotated into the heading frame."""
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        ex, ey, epsi, evx, evy, er = E0.tolist()
        return np.array(
            [c * ex + s * ey, c * ey - s * ex, epsi, c * evx + s * evy, c * evy - s * evx, er]
        )

    def terminal_gain(self, yaw_rad: float) -> FloatArray:
        """K_f = -(C B_mpc)^+ C A in the earth frame (eq. 19): K_f' T^T."""
        J = rotation_J(yaw_rad)
        T = np.block([[J, np.zeros((3, 3))], [np.zeros((3, 3)), J]])
        result: FloatArray = self.K_f_body @ T.T
        return result

    def terminal_cost(self, yaw_rad: float) -> FloatArray:
        """P (eq. 20's terminal weight) in the earth frame: T P' T^T."""
        J = rotation_J(yaw_rad)
        T = np.block([[J, np.zeros((3, 3))], [np.zeros((3, 3)), J]])
        c2, s2 = np.cos(2 * yaw_rad), np.sin(2 * yaw_rad)
        Pb = self._P_basis[0] + c2 * self._P_basis[1] + s2 * self._P_basis[2]
        result: FloatArray = T @ Pb @ T.T
        return result

    def reset(self) -> None:
        """Forget the warm start (OSQP's previous plan, DAQP's active set)."""
        self._x_prev = None
        self._y_prev = None
        if self._dense is not None:
            self._dense.reset()

    def solve(
        self, E0: FloatArray, yaw_rad: float, lb_n: FloatArray, ub_n: FloatArray
    ) -> MpcResult:
        """Solve eq. 21 from the earth-frame error E0 = [e; e_v] at heading `yaw_rad`.

        `lb_n`, `ub_n` are the bounds of F_mpc per thruster (eq. 15), held over the horizon.
        A failed solve is a result whose status is not "solved" and whose plan is NaN.
        """
        lb = np.asarray(lb_n, dtype=float)
        ub = np.asarray(ub_n, dtype=float)
        E0 = np.asarray(E0, dtype=float)
        self.last_inputs = (E0, float(yaw_rad), lb, ub)
        self.last_result = self._solve(E0, yaw_rad, lb, ub)
        return self.last_result

    def _solve(self, E0: FloatArray, yaw_rad: float, lb: FloatArray, ub: FloatArray) -> MpcResult:
        N = self.params.horizon
        E0_body = self._to_heading_frame(E0, yaw_rad)
        c2, s2 = math.cos(2 * yaw_rad), math.sin(2 * yaw_rad)
        if self._dense is not None:
            sol = self._dense.solve(E0_body, c2, s2, lb, ub)
            plan = sol.z[: self._n_u].reshape(N, 4)
            slacks = sol.z[self._n_u :]
            status, iterations, elapsed, cost = (
                sol.status, sol.iterations, sol.solve_time_s, sol.cost
            )  # fmt: skip
        else:
            plan, slacks, status, iterations, elapsed, cost = self._solve_osqp(
                E0_body, c2, s2, lb, ub
            )
        return MpcResult(
            f_mpc_n=plan[0].copy(),
            plan_n=plan,
            status=status,
            iterations=iterations,
            solve_time_s=elapsed,
            # A failed solve's NaN slacks compare False: not active.
            slack_active=bool(np.abs(slacks).max() > 1e-6),
            slacks=slacks,
            cost=cost,
        )

    def _solve_osqp(
        self, E0_body: FloatArray, c2: float, s2: float, lb_n: FloatArray, ub_n: FloatArray
    ) -> tuple[FloatArray, FloatArray, str, int, float, float]:
        """OSQP on the sparse QP: (plan, slacks, status, iterations, seconds, cost)."""
        N = self.params.horizon
        ne, nu_ = self._n_e, self._n_u
        lower, upper = self._lower, self._upper
        lower[:6] = upper[:6] = self._E_first * (self.A @ E0_body)
        lower[ne : ne + nu_] = (self._E_thrust * lb_n).ravel()
        upper[ne : ne + nu_] = (self._E_thrust * ub_n).ravel()
        b0, bc, bs = self._Px_scaled
        self._solver.update(l=lower, u=upper, Px=b0 + c2 * bc + s2 * bs)
        if self._x_prev is not None and self._y_prev is not None:
            # Shift the previous plan one step (the last stage repeated) as the warm start.
            x0 = self._x_prev.copy()
            x0[: ne - 6] = self._x_prev[6:ne]
            x0[ne : ne + nu_ - 4] = self._x_prev[ne + 4 : ne + nu_]
            self._solver.warm_start(x=x0 / self._D, y=self._c * self._y_prev / self._E)
        started = time.perf_counter()
        res = self._solver.solve(raise_error=False)
        elapsed = time.perf_counter() - started
        status = str(res.info.status)
        x = self._D * np.asarray(res.x, dtype=float)
        if status == STATUS_SOLVED and np.all(np.isfinite(x)):
            self._x_prev = x
            self._y_prev = self._E * np.asarray(res.y, dtype=float) / self._c
            plan = x[ne : ne + nu_].reshape(N, 4)
            slacks = x[ne + nu_ :]
            cost = float(res.info.obj_val) / self._c
        else:
            self.reset()
            plan = np.full((N, 4), np.nan)
            slacks = np.full(self._n_s, np.nan)
            cost = float("nan")
        return plan, slacks, status, int(res.info.iter), elapsed, cost
