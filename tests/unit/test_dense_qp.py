"""The condensed MPC QP (control/dense_qp.py) and DAQP against the sparse QP, OSQP and Clarabel."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from rov_companion.control.controllers import ControllerParams, DobMpcController, VehicleState
from rov_companion.control.dense_qp import prediction_matrices
from rov_companion.control.model import HorizontalModel
from rov_companion.control.mpc import DisturbanceMpc, MpcParams
from rov_companion.daemon.config_files import parse_service_config
from rov_companion.daemon.strict_yaml import ConfigError
from rov_companion.lab.scenario import Scenario
from sitl.dynamics import TruthPlant

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
CP = ControllerParams()
MODEL = HorizontalModel(CP.rigid_body, CP.geometry)


def test_prediction_matrices_step_the_error_model() -> None:
    """Phi E0 + Gamma U equals stepping E(k+1) = A E(k) + B F(k) N times (to 1e-12)."""
    mpc = DisturbanceMpc(MODEL, MpcParams())
    N = mpc.params.horizon
    Phi, Gamma = prediction_matrices(mpc.A, mpc.B_body, N)
    rng = np.random.default_rng(4)
    E0, U = rng.normal(size=6), rng.normal(size=(N, 4))
    E, stepped = E0, []
    for k in range(N):
        E = mpc.A @ E + mpc.B_body @ U[k]
        stepped.append(E)
    np.testing.assert_allclose(Phi @ E0 + Gamma @ U.ravel(), np.concatenate(stepped), atol=1e-12)


def test_the_condensed_qp_is_the_sparse_qp() -> None:
    """At any forces and slacks z, the condensed cost plus its constant equals the sparse QP's
    cost at x = (X(z), z), and its rows' slack h - G z - M E0 equals the sparse rows' (1e-9)."""
    mpc = DisturbanceMpc(MODEL, MpcParams())
    dense = mpc._dense
    assert dense is not None
    N = mpc.params.horizon
    Phi, Gamma = prediction_matrices(mpc.A, mpc.B_body, N)
    rng = np.random.default_rng(5)
    for _ in range(5):
        yaw = rng.uniform(-np.pi, np.pi)
        E0 = rng.normal(size=6) * 0.3
        z = rng.normal(size=dense.n_u + dense.n_s)
        lb, ub = np.full(4, -40.0), np.full(4, 50.0)
        H, q, A, lower, upper = mpc.qp_matrices(E0, yaw, lb, ub)
        E0_body = mpc._to_heading_frame(E0, yaw)
        x = np.concatenate([Phi @ E0_body + Gamma @ z[: dense.n_u], z])
        c2, s2 = np.cos(2 * yaw), np.sin(2 * yaw)
        dense_cost = (
            0.5 * z @ dense.hessian(c2, s2) @ z
            + dense.gradient(E0_body, c2, s2) @ z
            + dense.constant(E0_body, c2, s2)
        )
        assert dense_cost == pytest.approx(0.5 * x @ H @ x + q @ x, rel=1e-9)
        np.testing.assert_allclose(A[: 6 * N] @ x, lower[: 6 * N], atol=1e-9)  # dynamics hold
        rows = slice(6 * N + 4 * N, A.shape[0] - dense.n_s)
        np.testing.assert_allclose(
            upper[rows] - A[rows] @ x, dense.h - dense.G @ z - dense.M @ E0_body, atol=1e-9
        )


def test_osqp_and_daqp_fly_the_same_forces() -> None:
    """The paper's circle, 30 s, both solvers given the same states each step: the commanded
    forces agree within 1e-6 N at every step (measured 3e-10 N)."""
    scenario = Scenario(duration_s=30.0)
    controllers = {
        s: DobMpcController(replace(CP, mpc=replace(CP.mpc, solver=s))) for s in ("daqp", "osqp")
    }
    plant = TruthPlant(scenario.truth, np.array(scenario.eta0), seed=scenario.seed)
    truth = plant.state()
    worst = 0.0
    for k in range(300):
        t = k * scenario.dt_s
        state, ref = VehicleState(t, truth.eta, truth.eta_dot), scenario.trajectory.sample(t)
        a, b = (controllers[s].step(state, ref) for s in ("daqp", "osqp"))
        assert a.ok and b.ok
        worst = max(worst, float(np.max(np.abs(a.forces_n - b.forces_n))))
        truth = plant.step(a.forces_n, scenario.dt_s)
    assert worst <= 1e-6


def test_a_failed_daqp_solve_is_a_status_and_the_next_solve_starts_cold() -> None:
    """Force bounds that cannot hold (lb > ub): DAQP's infeasibility is the step's status with a
    NaN plan (the controller's fallback), and the next, well-posed QP is solved."""
    mpc = DisturbanceMpc(MODEL, MpcParams())
    E0 = np.array([0.1, -0.1, 0.05, 0.0, 0.0, 0.0])
    ok = mpc.solve(E0, 0.3, np.full(4, -40.0), np.full(4, 50.0))
    assert ok.ok
    bad = mpc.solve(E0, 0.3, np.full(4, 5.0), np.full(4, -5.0))
    assert bad.status == "daqp_infeasible" and not bad.ok
    assert np.all(np.isnan(bad.plan_n))
    again = mpc.solve(E0, 0.3, np.full(4, -40.0), np.full(4, 50.0))
    assert again.ok
    np.testing.assert_allclose(again.f_mpc_n, ok.f_mpc_n, atol=1e-9)


def test_the_controller_falls_back_when_daqp_fails() -> None:
    """A step whose QP DAQP cannot solve gives the defined fallback command, not an exception."""
    controller = DobMpcController(CP)
    dense = controller.mpc._dense
    assert dense is not None
    size = dense.n_u + dense.n_s + dense.G.shape[0]
    dense.bounds = lambda *_: (np.full(size, -1.0), np.full(size, 1.0))  # type: ignore[method-assign]
    scenario = Scenario()
    step = controller.step(
        VehicleState(0.0, np.array(scenario.eta0), np.zeros(3)), scenario.trajectory.sample(0.0)
    )
    assert not step.ok and step.status == "fallback:daqp_infeasible"
    assert np.all(np.isfinite(step.forces_n))


def _service_with_solver(solver: Any) -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load((CONFIGS / "service.yaml").read_text())
    data["vehicle"] = yaml.safe_load((CONFIGS / "vehicles" / "paper.yaml").read_text())
    data["vehicle"]["controller"]["mpc"]["solver"] = solver
    return data


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_the_solver_key_selects_the_solver(solver: str) -> None:
    config = parse_service_config(_service_with_solver(solver), CONFIGS)
    assert config.vehicle.controller.mpc.solver == solver


@pytest.mark.parametrize("solver", ["qpoases", 3, None])
def test_a_bad_solver_key_names_its_path(solver: Any) -> None:
    with pytest.raises(ConfigError, match=r"vehicle\.controller\.mpc\.solver"):
        parse_service_config(_service_with_solver(solver), CONFIGS)


def test_crossed_force_bounds_are_refused_before_the_qp_is_formed() -> None:
    """lb > ub: the status is DAQP's infeasibility with a NaN plan, and none of H, f or the
    bounds is formed (each would raise here)."""
    dense = DisturbanceMpc(MODEL, MpcParams())._dense
    assert dense is not None

    def formed(*_: object) -> None:
        raise AssertionError("the QP was formed for crossed bounds")

    dense.hessian = dense.gradient = dense.bounds = formed  # type: ignore[method-assign,assignment]
    lb, ub = np.full(4, 5.0), np.full(4, -5.0)  # per thruster, held over the horizon
    bad = dense.solve(np.zeros(6), 1.0, 0.0, lb, ub)
    assert bad.status == "daqp_infeasible" and bad.iterations == 0
    assert np.all(np.isnan(bad.z))
