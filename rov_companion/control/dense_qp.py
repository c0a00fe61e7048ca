"""The MPC's QP in condensed form, solved by DAQP (a dual active-set solver; paper eq. 13-21).

The sparse QP of `rov_companion.control.mpc` has x = [X, U, s]: the predicted heading-frame
errors X = [E'_1..E'_N], the forces U = [F_0..F_{N-1}] and the eight slacks s, with the
dynamics (eq. 13) as equality rows. Eliminating them, X = Phi E'_0 + Gamma U with
Phi = [A; A^2; ..; A^N] and Gamma[n, j] = A^(n-j) B' (j <= n), gives x = T z + t E'_0 in the
variables z = [U, s], T = [[Gamma, 0], [I, 0], [0, I]], t = [Phi; 0; 0], and the dense QP

    min z' H_d z / 2 + f_d' z   s.t.   lb <= U <= ub,  s >= 0,  G z <= h - M E'_0,

with H_d = T' H T, f_d = T' H t E'_0 + T' q, G = S T, M = S t for the sparse Hessian H, the
linear term q and the state-set rows S x <= h (eq. 14, 16 as polygons, softened). The thrust
and slack bounds are simple bounds on z; only the ~20 N state rows are general rows.

Per step only E'_0 and psi change. H depends on psi only through (cos 2 psi, sin 2 psi),
affinely (mpc.heading_weight_basis), so H_d = H_0 + c2 H_c + s2 H_s and
T' H t = K_0 + c2 K_c + s2 K_s are formed once at set-up, with the constant of the cost
t' H t / 2. A step is then a few small matrix-vector products and one DAQP solve, and the
solve's cost is set by the number of active-set changes, not by the vehicle's conditioning.
One DAQP workspace is set up once and updated in place each step; it starts each solve from
the previous step's active set (1-2 changes a step on the benchmarked flights). If a warm
start fails, the step is solved once more from the empty set.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import daqp
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# DAQP's exit flags (its documentation, "exitflag"): 1 optimal, 2 optimal with soft
# constraints violated; the rest are failures, named for the step's status.
DAQP_SOLVED_FLAGS = (1, 2)
DAQP_FLAG_NAMES = {
    -1: "daqp_infeasible",
    -2: "daqp_cycling",
    -3: "daqp_unbounded",
    -4: "daqp_iteration_limit",
    -5: "daqp_nonconvex",
    -6: "daqp_overdetermined_start",
}
DAQP_INFEASIBLE = -1
# A returned solution is checked against its bounds and rows to this [N, m, rad, ...]:
# well above DAQP's primal tolerance (1e-6 on the scaled rows), far below what a step uses.
FEASIBILITY_TOL = 1e-5
# DAQP's infinity: bounds at or beyond it are ignored.
DAQP_INF = 1e30


class CondensedQpError(Exception):
    """The condensed QP could not be formed (its Hessian is not positive definite)."""


@dataclass(frozen=True)
class DenseSolution:
    """One DAQP solve: z = [U, s], DAQP's status, its iterations and solve time, the cost."""

    z: FloatArray
    status: str
    iterations: int
    solve_time_s: float
    cost: float  # x' H x / 2 + q' x of the sparse QP (E'_0's own stage cost not included)


def prediction_matrices(A: FloatArray, B: FloatArray, N: int) -> tuple[FloatArray, FloatArray]:
    """Phi = [A; A^2; ..; A^N] and the block lower-triangular Gamma of X = Phi E_0 + Gamma U."""
    n, m = B.shape
    Phi = np.zeros((n * N, n))
    Gamma = np.zeros((n * N, m * N))
    power = np.eye(n)
    blocks = []  # A^k B for k = 0..N-1
    for k in range(N):
        blocks.append(power @ B)
        power = A @ power
        Phi[n * k : n * k + n] = power
    for row in range(N):
        for col in range(row + 1):
            Gamma[n * row : n * row + n, m * col : m * col + m] = blocks[row - col]
    return Phi, Gamma


class CondensedQp:
    """The dense QP of one MPC and its DAQP solve; `solve(E0_body, c2, s2, lb, ub)`.

    `H_basis` are the sparse QP's Hessians (H_0, H_c, H_s) in x = [X, U, s] with the
    state rows `S` x <= `h`; `n_u`, `n_s` count the forces and slacks.
    """

    def __init__(
        self,
        Phi: FloatArray,
        Gamma: FloatArray,
        H_basis: tuple[FloatArray, FloatArray, FloatArray],
        q: FloatArray,
        S: FloatArray,
        h: FloatArray,
        n_s: int,
        iter_limit: int,
    ) -> None:
        n_e, n_u = Gamma.shape
        n_z = n_u + n_s
        T = np.zeros((n_e + n_z, n_z))
        T[:n_e, :n_u] = Gamma
        T[n_e:, :] = np.eye(n_z)
        t = np.zeros((n_e + n_z, Phi.shape[1]))
        t[:n_e] = Phi
        # Each part stacked so that the combination at (1, c2, s2) is one product per step.
        self._H_stack = np.column_stack([(T.T @ H @ T).ravel() for H in H_basis])
        self._K_stack = np.vstack([T.T @ H @ t for H in H_basis])
        self._C_stack = np.column_stack([(0.5 * t.T @ H @ t).ravel() for H in H_basis])
        self.n_z = n_z
        for c2, s2 in ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)):
            try:
                np.linalg.cholesky(self.hessian(c2, s2))
            except np.linalg.LinAlgError as exc:
                raise CondensedQpError("the condensed Hessian is not positive definite") from exc
        self.f_const = T.T @ q
        self.G = np.ascontiguousarray(S @ T)
        self.M = S @ t
        self.h = np.asarray(h, dtype=float)
        self.n_u, self.n_s = n_u, n_s
        n_rows = S.shape[0]
        self._rows_m = np.zeros(n_rows)
        # z's bounds and rows as one set of rows C z <= b, for the check of a solution.
        self._C_check = np.vstack([self.G, np.eye(n_z), -np.eye(n_z)])
        # Bounds as DAQP takes them: the simple bounds of z first, then the rows. Only the
        # forces' bounds and the rows' upper bounds change per step.
        self._upper = np.concatenate([np.zeros(n_u), np.full(n_s, DAQP_INF), np.zeros(n_rows)])
        self._lower = np.concatenate([np.zeros(n_u + n_s), np.full(n_rows, -DAQP_INF)])
        N = n_e // Phi.shape[1]
        self._upper_u, self._lower_u = (
            self._upper[:n_u].reshape(N, n_u // N),
            self._lower[:n_u].reshape(N, n_u // N),
        )
        self._cold = np.zeros(n_z + n_rows, dtype=np.int32)
        self._warm = False
        # One DAQP workspace, set up here and updated in place each step; DAQP keeps the
        # previous step's active set as the next one's start unless given a sense array.
        self._model = daqp.Model()
        settings = self._model.settings
        settings["iter_limit"] = iter_limit
        self._model.settings = settings
        upper, lower = self.bounds(
            np.zeros(Phi.shape[1]), np.full(n_u // N, -1.0), np.full(n_u // N, 1.0)
        )
        flag, _ = self._model.setup(
            self.hessian(1.0, 0.0), self.f_const.copy(), self.G, upper, lower, self._cold
        )
        if flag < 0:
            raise CondensedQpError(f"DAQP could not be set up (exit flag {flag})")

    def hessian(self, c2: float, s2: float) -> FloatArray:
        """H_d at (cos 2 psi, sin 2 psi) = (c2, s2)."""
        H: FloatArray = (self._H_stack @ np.array([1.0, c2, s2])).reshape(self.n_z, self.n_z)
        return H

    def gradient(self, E0_body: FloatArray, c2: float, s2: float) -> FloatArray:
        """f_d = T' H t E'_0 + T' q at (c2, s2)."""
        parts = (self._K_stack @ E0_body).reshape(3, self.n_z)
        f: FloatArray = np.array([1.0, c2, s2]) @ parts + self.f_const
        return f

    def constant(self, E0_body: FloatArray, c2: float, s2: float) -> float:
        """t' H t / 2 at E'_0: the cost of the eliminated prediction's free response."""
        C = (self._C_stack @ np.array([1.0, c2, s2])).reshape(len(E0_body), len(E0_body))
        return float(E0_body @ C @ E0_body)

    def bounds(
        self, E0_body: FloatArray, lb_n: FloatArray, ub_n: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """DAQP's (upper, lower): the forces' box per stage, s >= 0, the rows' h - M E'_0."""
        self._upper_u[:] = ub_n
        self._lower_u[:] = lb_n
        np.matmul(self.M, E0_body, out=self._rows_m)
        np.subtract(self.h, self._rows_m, out=self._upper[self.n_z :])
        return self._upper, self._lower

    def feasible(self, z: FloatArray, upper: FloatArray, lower: FloatArray) -> bool:
        """Whether z is finite and meets its bounds and rows within FEASIBILITY_TOL."""
        n_z = self.n_z
        b = np.concatenate([upper[n_z:], upper[:n_z], -lower[:n_z]])
        # NaN in z makes the maximum NaN, and the comparison False.
        return bool((self._C_check @ z - b).max() <= FEASIBILITY_TOL)

    def reset(self) -> None:
        """Forget the active set: the next solve starts cold."""
        self._model.update(sense=self._cold)
        self._warm = False

    def solve(
        self, E0_body: FloatArray, c2: float, s2: float, lb_n: FloatArray, ub_n: FloatArray
    ) -> DenseSolution:
        """Solve the dense QP from E'_0 at (c2, s2) with the forces in [lb_n, ub_n] per stage.
        Crossed force bounds are refused before any of the QP is formed."""
        if (lb_n > ub_n).any():
            # DAQP takes crossed simple bounds for one of them and reports success.
            self.reset()
            nan = np.full(self.n_z, np.nan)
            return DenseSolution(nan, DAQP_FLAG_NAMES[DAQP_INFEASIBLE], 0, 0.0, float("nan"))
        H = self.hessian(c2, s2)
        f = self.gradient(E0_body, c2, s2)
        upper, lower = self.bounds(E0_body, lb_n, ub_n)
        started = time.perf_counter()
        self._model.update(H=H, f=f, bupper=upper, blower=lower)
        x, fval, flag, info = self._model.solve()
        iterations = int(info["iterations"])
        if flag not in DAQP_SOLVED_FLAGS and self._warm:
            self.reset()
            x, fval, flag, info = self._model.solve()
            iterations += int(info["iterations"])
        elapsed = time.perf_counter() - started
        z = np.asarray(x, dtype=float)
        if flag in DAQP_SOLVED_FLAGS and not self.feasible(z, upper, lower):
            flag = DAQP_INFEASIBLE
        if flag in DAQP_SOLVED_FLAGS:
            self._warm = True
            status = "solved"
            cost = float(fval) + self.constant(E0_body, c2, s2)
        else:
            self.reset()
            status = DAQP_FLAG_NAMES.get(int(flag), f"daqp_exitflag_{int(flag)}")
            z = np.full(self.n_z, np.nan)
            cost = float("nan")
        return DenseSolution(z, status, iterations, elapsed, cost)
