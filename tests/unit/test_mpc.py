"""MPC (eq. 13-21): terminal law, Lyapunov terminal cost, and the QP against a second solver."""

from dataclasses import replace

import numpy as np
import pytest

from rov_companion.control.model import HorizontalModel, RigidBodyParams, ThrusterGeometry
from rov_companion.control.mpc import (
    DisturbanceMpc,
    MpcError,
    MpcParams,
    equilibrate,
    polygon_normals,
)
from rov_companion.lab.bench import qp_cost, solve_clarabel

MODEL = HorizontalModel(RigidBodyParams(), ThrusterGeometry())
PARAMS = MpcParams()
MPC = DisturbanceMpc(MODEL, PARAMS)
DT = PARAMS.dt_s


def earth_frame_matrices(yaw: float) -> tuple[np.ndarray, np.ndarray]:
    A = np.block([[np.eye(3), DT * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
    B = np.vstack([np.zeros((3, 4)), DT * MODEL.B_F(yaw)])
    return A, B


@pytest.mark.parametrize("yaw", np.linspace(-3.0, 3.0, 7))
def test_terminal_law_is_the_papers_and_schur(yaw: float) -> None:
    A, B = earth_frame_matrices(yaw)
    c_s = PARAMS.c_s_times_dt / DT
    C = np.hstack([c_s * np.eye(3), np.eye(3)])
    K_f = -np.linalg.pinv(C @ B) @ C @ A  # eq. 19
    np.testing.assert_allclose(MPC.terminal_gain(yaw), K_f, atol=1e-9)
    radius = np.max(np.abs(np.linalg.eigvals(A + B @ K_f)))
    assert radius < 1.0
    # Sliding dynamics of eq. 18: eigenvalues 0 and 1 - c_s dt = -0.01 per axis.
    assert radius == pytest.approx(abs(1.0 - PARAMS.c_s_times_dt), abs=1e-9)


@pytest.mark.parametrize("yaw", np.linspace(-3.0, 3.0, 7))
def test_terminal_cost_solves_the_lyapunov_equation(yaw: float) -> None:
    A, B = earth_frame_matrices(yaw)
    K_f = MPC.terminal_gain(yaw)
    P = MPC.terminal_cost(yaw)
    Acl = A + B @ K_f
    Q, R = np.diag(PARAMS.Q_diag), np.diag(PARAMS.R_diag)
    residual = Acl.T @ P @ Acl + Q + K_f.T @ R @ K_f - P
    assert np.max(np.abs(residual)) <= 1e-9 * np.max(np.abs(P))
    assert np.min(np.linalg.eigvalsh(P)) > 0.0


def test_polygon_is_inscribed_in_the_disc() -> None:
    n = polygon_normals(8)
    apothem = np.cos(np.pi / 8)
    angles = np.linspace(0, 2 * np.pi, 721)
    on_circle = np.column_stack([np.cos(angles), np.sin(angles)])
    # Every point of the polygon boundary lies inside the unit circle; the vertices touch it.
    vertices = np.column_stack(
        [np.cos(2 * np.pi * np.arange(8) / 8), np.sin(2 * np.pi * np.arange(8) / 8)]
    )
    assert np.all(vertices @ n.T <= apothem + 1e-12)
    assert np.all(np.max(on_circle @ n.T, axis=1) >= apothem - 1e-12)


def random_instances(count: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        scale = 10 ** rng.uniform(-3, 0)
        E0 = scale * rng.normal(size=6) * np.array([1, 1, 0.3, 0.5, 0.5, 0.2])
        yaw = rng.uniform(-np.pi, np.pi)
        ff = rng.uniform(-15, 15, 4)
        yield E0, yaw, PARAMS.thrust_min_n - ff, PARAMS.thrust_max_n - ff


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_each_solver_matches_clarabel_on_random_instances(solver: str) -> None:
    """Relative difference of the full cost J (eq. 20 + slack penalty) <= 1e-3 (OSQP's
    tolerance; DAQP is exact to ~1e-12), and the first input: DAQP within 1e-6 N of Clarabel at
    1e-10, OSQP (eps 1e-5, polished) within 1e-4 N."""
    mpc = DisturbanceMpc(MODEL, replace(PARAMS, solver=solver))
    n_e = 6 * PARAMS.horizon
    worst_input = 0.0
    Q = np.diag(PARAMS.Q_diag)
    worst = 0.0
    for E0, yaw, lb, ub in random_instances(40, seed=7):
        mpc.reset()
        result = mpc.solve(E0, yaw, lb, ub)
        assert result.status == "solved"
        H, q, A, lower, upper = mpc.qp_matrices(E0, yaw, lb, ub)
        x_ref, status, _ = solve_clarabel(H, q, A, lower, upper)
        assert status == "Solved"
        const = float(E0 @ Q @ E0)
        f_ref = qp_cost(H, q, x_ref, const)
        f_osqp = result.cost + const
        worst = max(worst, abs(f_osqp - f_ref) / abs(f_ref))
        worst_input = max(worst_input, float(np.max(np.abs(result.f_mpc_n - x_ref[n_e : n_e + 4]))))
        assert np.all(result.plan_n >= lb - 1e-6) and np.all(result.plan_n <= ub + 1e-6)
    assert worst <= 1e-3
    assert worst_input <= (1e-6 if solver == "daqp" else 1e-4)
    print(f"\n{solver}: cost {worst:.2e} relative, first input {worst_input:.2e} N from Clarabel")


def test_slack_reports_an_infeasible_start() -> None:
    """The paper's start is outside the position disc and the 1 cm terminal set: slack active."""
    mpc = DisturbanceMpc(MODEL, PARAMS)
    E0 = np.array([0.2, -0.5, np.pi / 18, 0.0, 0.0, 0.0])
    result = mpc.solve(E0, 0.0, np.full(4, -40.0), np.full(4, 50.0))
    assert result.status == "solved" and result.slack_active
    calm = mpc.solve(np.zeros(6), 0.0, np.full(4, -40.0), np.full(4, 50.0))
    assert calm.status == "solved" and not calm.slack_active
    np.testing.assert_allclose(calm.f_mpc_n, 0.0, atol=1e-6)


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(MpcError, match="c_s"):
        MpcParams(c_s_times_dt=2.5)
    with pytest.raises(MpcError, match="Q_diag"):
        MpcParams(Q_diag=(1.0, 1.0))
    with pytest.raises(MpcError, match="thrust"):
        MpcParams(thrust_min_n=5.0)
    with pytest.raises(MpcError, match="solver"):
        MpcParams(solver="qpoases")  # type: ignore[arg-type]


def test_equilibration_balances_the_kkt_columns() -> None:
    """Modified Ruiz: on a badly scaled problem (entries over six decades), the scaled KKT
    matrix's columns and constraint rows end with inf-norm 1 (within 2 % after 10 iterations),
    and the cost scaling c is what makes them so with P scaled by c."""
    rng = np.random.default_rng(3)
    L = rng.normal(size=(6, 6)) * np.logspace(-2, 2, 6)
    P = L @ L.T
    A = rng.normal(size=(9, 6)) * np.logspace(-3, 1, 9)[:, None]
    q = rng.normal(size=6)
    D, E, c = equilibrate(P, q, A, 10)
    P_s = c * D[:, None] * P * D[None, :]
    A_s = E[:, None] * A * D[None, :]
    np.testing.assert_allclose(np.max(np.abs(np.vstack([P_s, A_s])), axis=0), 1.0, atol=0.02)
    np.testing.assert_allclose(np.max(np.abs(A_s), axis=1), 1.0, atol=0.02)
    assert np.ptp(np.log10(np.abs(A[A != 0]))) > 5.0  # the problem was badly scaled
    D0, E0, c0 = equilibrate(P, q, A, 0)
    assert c0 == 1.0 and np.all(D0 == 1.0) and np.all(E0 == 1.0)


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_the_solve_returns_the_plan_and_cost_of_the_sparse_qp(solver: str) -> None:
    """The plan and cost come back in the sparse QP's own units (OSQP: unscaled; DAQP: the
    condensed QP's cost plus its eliminated constant): against Clarabel on the sparse QP, the
    plan to 1e-9 N and the cost to 1e-9 relative."""
    mpc = DisturbanceMpc(MODEL, replace(PARAMS, solver=solver))
    E0 = np.array([0.05, -0.03, 0.02, 0.01, 0.0, -0.01])
    lb, ub = np.full(4, -40.0), np.full(4, 50.0)
    result = mpc.solve(E0, 0.7, lb, ub)
    H, q, A, lower, upper = mpc.qp_matrices(E0, 0.7, lb, ub)
    x_ref, status, _ = solve_clarabel(H, q, A, lower, upper)
    assert status == "Solved"
    n_e = 6 * PARAMS.horizon
    np.testing.assert_allclose(
        result.plan_n, x_ref[n_e : n_e + 4 * PARAMS.horizon].reshape(-1, 4), atol=1e-9
    )
    assert result.cost == pytest.approx(qp_cost(H, q, x_ref, 0.0), rel=1e-9)
