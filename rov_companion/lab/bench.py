"""`rov-companion bench`: time the controller step on the paper scenario and compare solvers.

Runs DOBMPC on the paper's circle against the truth model and records, per step, the whole
controller step (observer + FBL + QP), the QP solve alone and OSQP's iterations. A sample of
the same QPs is then solved by scipy's SLSQP (the SQP family the paper used) and by Clarabel
(an interior-point solver) at tight tolerance, and the costs are compared. The step with delay
compensation (`compensated_step_times`) is timed as well. Prints JSON.

Clarabel is not a dependency of the base install (`pip install -e '.[bench]'` adds it):
without it the Clarabel comparison is skipped, SLSQP is compared with OSQP instead, and one
line on stderr says what to install.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rov_companion.control.controllers import ControllerParams, DobMpcController, VehicleState
from rov_companion.control.delay import CompensationParams, DelayCompensator
from rov_companion.control.estimator import StateEstimator
from rov_companion.control.model import HorizontalModel
from rov_companion.lab.in_process import report_sample
from rov_companion.lab.scenario import Scenario, SimError, load_vehicle, load_world
from sitl.dynamics import TruthPlant
from sitl.navigation import NavigationConfig, NavigationModel, StreamTiming
from sitl.sensors import SensorNoise, Sensors

FloatArray = NDArray[np.float64]


def _inequalities(
    A: FloatArray, lower: FloatArray, upper: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Split l <= Ax <= u into equalities (Ae x = be) and inequalities (G x <= h)."""
    eq = np.isfinite(lower) & np.isfinite(upper) & (np.abs(upper - lower) < 1e-12)
    up = np.isfinite(upper) & ~eq
    lo = np.isfinite(lower) & ~eq
    G = np.vstack([A[up], -A[lo]])
    h = np.concatenate([upper[up], -lower[lo]])
    return A[eq], upper[eq], G, h


def solve_clarabel(
    H: FloatArray, q: FloatArray, A: FloatArray, lower: FloatArray, upper: FloatArray
) -> tuple[FloatArray, str, float]:
    """The same QP by Clarabel at tight tolerance: (x, status, seconds)."""
    import clarabel
    import scipy.sparse as sp

    Ae, be, G, h = _inequalities(A, lower, upper)
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    cones = [clarabel.ZeroConeT(len(be)), clarabel.NonnegativeConeT(len(h))]
    started = time.perf_counter()
    solver = clarabel.DefaultSolver(
        sp.csc_matrix(np.triu(H)),
        q,
        sp.csc_matrix(np.vstack([Ae, G])),
        np.concatenate([be, h]),
        cones,
        settings,
    )
    sol = solver.solve()
    return np.array(sol.x), str(sol.status), time.perf_counter() - started


def solve_slsqp(
    H: FloatArray, q: FloatArray, A: FloatArray, lower: FloatArray, upper: FloatArray
) -> tuple[FloatArray, str, float]:
    """The same QP by scipy's SLSQP: (x, status, seconds)."""
    from scipy.optimize import minimize

    Ae, be, G, h = _inequalities(A, lower, upper)
    started = time.perf_counter()
    res = minimize(
        lambda x: 0.5 * x @ H @ x + q @ x,
        np.zeros(len(q)),
        jac=lambda x: H @ x + q,
        method="SLSQP",
        constraints=[
            {"type": "eq", "fun": lambda x: Ae @ x - be, "jac": lambda x: Ae},
            {"type": "ineq", "fun": lambda x: h - G @ x, "jac": lambda x: -G},
        ],
        options={"maxiter": 500, "ftol": 1e-10},
    )
    return (
        np.asarray(res.x),
        "solved" if res.success else f"failed: {res.message}",
        (time.perf_counter() - started),
    )


def qp_cost(H: FloatArray, q: FloatArray, x: FloatArray, constant: float) -> float:
    return float(0.5 * x @ H @ x + q @ x + constant)


CLARABEL_MISSING = (
    "bench: clarabel is not installed, so the OSQP vs Clarabel comparison is skipped "
    "(pip install clarabel, or pip install -e '.[bench]')"
)


def clarabel_available() -> bool:
    return importlib.util.find_spec("clarabel") is not None


def compensated_step_times(steps: int) -> tuple[FloatArray, NDArray[np.int64]]:
    """Seconds per control step of DOBMPC with delay compensation (pairing + prediction),
    position reports 150 ms late every 0.1 s, attitude on time: what the compensation adds to
    each period (its filter and paired observer fed with the new samples, the prediction, the
    input history) and the controller step. The daemon's own estimator, which runs without
    compensation too, is not timed. Returns the times and the OSQP iterations of each step."""
    nav = NavigationConfig(True, StreamTiming(rate_hz=10.0, latency_s=0.15), StreamTiming())
    scenario = Scenario(duration_s=steps * 0.1)
    controller = DobMpcController(scenario.controller, use_observer=True)
    c = scenario.controller
    compensator = DelayCompensator(
        HorizontalModel(c.rigid_body, c.geometry),
        scenario.estimator,
        CompensationParams(pairing=True, prediction=True),
        c.observer,
    )
    estimator = StateEstimator(scenario.estimator)
    reports = NavigationModel(nav, np.random.default_rng(0))
    plant = TruthPlant(scenario.truth, np.array(scenario.eta0), seed=scenario.seed)
    truth = plant.state()
    sensors = Sensors(SensorNoise(), np.random.default_rng(1), depth_m=0.0)
    times, iterations = [], []
    for k in range(steps):
        t_ms = 100 * k
        reports.record(t_ms * 1000, sensors.measure(truth))
        samples = [report_sample(r) for r in reports.reports(t_ms * 1000)]
        for sample in samples:
            estimator.update(sample)
        est = estimator.estimate(t_ms)
        started = time.perf_counter()
        for sample in samples:
            compensator.observe(sample)
        cs = compensator.state(t_ms, est.eta, est.eta_dot, np.zeros(3))
        state = VehicleState(t_ms * 1e-3, cs.eta, cs.eta_dot, cs.d_hat)
        step = controller.step(state, scenario.trajectory.sample(t_ms * 1e-3))
        compensator.applied(t_ms, step.forces_n)
        times.append(time.perf_counter() - started)
        iterations.append(step.iterations)
        truth = plant.step(step.forces_n, scenario.dt_s)
    return np.array(times), np.array(iterations, dtype=np.int64)


def run_bench(
    steps: int,
    reference_solvers: bool,
    sample_every: int = 20,
    *,
    clarabel: bool = True,
    world: str | None = None,
    vehicle: str | None = None,
) -> dict[str, object]:
    """The benchmark's figures on the paper's circle; `clarabel`: compare with Clarabel (else
    SLSQP against OSQP); `world` (a SITL file: the truth) and `vehicle` (the controller's
    model) default to the paper's."""
    w = load_world(world)
    scenario = Scenario(
        truth=w.truth_params(),
        controller=load_vehicle(Path(vehicle)) if vehicle is not None else ControllerParams(),
        eta0=(*w.initial_pos_ned_m, w.initial_yaw_rad),
        duration_s=steps * 0.1,
    )
    controller = DobMpcController(scenario.controller, use_observer=True)
    plant = TruthPlant(scenario.truth, np.array(scenario.eta0), seed=scenario.seed)
    truth = plant.state()
    Q = np.diag(scenario.controller.mpc.Q_diag)
    step_times: list[float] = []
    solve_times: list[float] = []
    iterations: list[int] = []
    statuses: list[str] = []
    problems: list[
        tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, float, FloatArray]
    ] = []
    for k in range(steps):
        t = k * scenario.dt_s
        step = controller.step(
            VehicleState(t, truth.eta, truth.eta_dot), scenario.trajectory.sample(t)
        )
        step_times.append(step.step_time_s)
        solve_times.append(step.solve_time_s)
        iterations.append(step.iterations)
        statuses.append(step.status)
        if reference_solvers and k % sample_every == 0 and controller.mpc.last_inputs is not None:
            E0, yaw, lb, ub = controller.mpc.last_inputs
            H, q, A, lower, upper = controller.mpc.qp_matrices(E0, yaw, lb, ub)
            osqp_x = controller.mpc._x_prev
            if osqp_x is not None and step.ok:
                problems.append((H, q, A, lower, upper, float(E0 @ Q @ E0), osqp_x.copy()))
        truth = plant.step(step.forces_n, scenario.dt_s)
    st = np.array(step_times)
    report: dict[str, object] = {
        "scenario": "paper circle, DOBMPC, dt 0.1 s, N 10",
        "world": world or "the paper's",
        "vehicle": vehicle or "the paper's",
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "python": platform.python_version(),
        "steps": steps,
        "step_time_p50_ms": float(np.percentile(st, 50) * 1e3),
        "step_time_p99_ms": float(np.percentile(st, 99) * 1e3),
        "step_time_max_ms": float(np.max(st) * 1e3),
        "qp_solve_time_p50_ms": float(np.percentile(solve_times, 50) * 1e3),
        "qp_solve_time_p99_ms": float(np.percentile(solve_times, 99) * 1e3),
        "osqp_iterations_p50": float(np.percentile(iterations, 50)),
        "osqp_iterations_p99": float(np.percentile(iterations, 99)),
        "osqp_solved_fraction": float(np.mean([s == "solved" for s in statuses])),
        "fallback_steps": int(sum(s.startswith("fallback") for s in statuses)),
    }
    ct, c_iterations = compensated_step_times(steps)
    report.update(
        compensated_scenario="position 150 ms late every 0.1 s, pairing + prediction",
        compensated_step_time_p50_ms=float(np.percentile(ct, 50) * 1e3),
        compensated_step_time_p99_ms=float(np.percentile(ct, 99) * 1e3),
        compensated_step_time_max_ms=float(np.max(ct) * 1e3),
        compensated_osqp_iterations_p50=float(np.percentile(c_iterations, 50)),
    )
    if reference_solvers and problems:
        report.update(_compare_solvers(problems, st, clarabel))
    return report


def _compare_solvers(
    problems: list[
        tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, float, FloatArray]
    ],
    step_times_s: FloatArray,
    clarabel: bool,
) -> dict[str, object]:
    """SLSQP (and Clarabel) on the sampled QPs, costs relative to Clarabel's (else OSQP's)."""
    rel_clarabel, rel_slsqp, t_clarabel, t_slsqp, slsqp_failed = [], [], [], [], 0
    for H, q, A, lower, upper, const, x_osqp in problems:
        f_osqp = qp_cost(H, q, x_osqp, const)
        f_ref = f_osqp
        if clarabel:
            xc, _, tc = solve_clarabel(H, q, A, lower, upper)
            f_ref = qp_cost(H, q, xc, const)
            rel_clarabel.append(abs(f_osqp - f_ref) / max(abs(f_ref), 1e-12))
            t_clarabel.append(tc)
        xs, status, ts = solve_slsqp(H, q, A, lower, upper)
        rel_slsqp.append(abs(qp_cost(H, q, xs, const) - f_ref) / max(abs(f_ref), 1e-12))
        slsqp_failed += status != "solved"
        t_slsqp.append(ts)
    reference = "clarabel" if clarabel else "osqp"
    out: dict[str, object] = {
        "qp_sample_size": len(problems),
        f"slsqp_vs_{reference}_rel_cost_max": float(np.max(rel_slsqp)),
        "slsqp_failures": int(slsqp_failed),
        "slsqp_solve_p50_ms": float(np.percentile(t_slsqp, 50) * 1e3),
        "slsqp_over_controller_step_p50": float(
            np.percentile(t_slsqp, 50) / np.percentile(step_times_s, 50)
        ),
    }
    if clarabel:
        out["osqp_vs_clarabel_rel_cost_max"] = float(np.max(rel_clarabel))
        out["clarabel_solve_p50_ms"] = float(np.percentile(t_clarabel, 50) * 1e3)
    else:
        out["clarabel"] = "not installed: comparison skipped"
    return out


def main_bench(args: argparse.Namespace) -> int:
    reference_solvers = not args.no_reference_solvers
    clarabel = clarabel_available()
    if reference_solvers and not clarabel:
        print(CLARABEL_MISSING, file=sys.stderr)
    try:
        report = run_bench(
            int(args.steps), reference_solvers, clarabel=clarabel,
            world=args.world, vehicle=args.vehicle,
        )  # fmt: skip
    except SimError as exc:
        print(f"rov-companion: error: bench: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report, indent=2))
    return 0
