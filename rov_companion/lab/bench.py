"""`rov-companion bench`: the controller step and its QP, solver by solver, on three scenarios.

Scenarios: the paper's circle (the paper's world and vehicle), the BlueROV2's (its world and
vehicle file), and recorded flights (`--from-log STEPS.csv`, the daemon's step log; two are
shipped: FLIGHT in the BlueROV2 world, FOREIGN_FLIGHT in the foreign world, both flown with the
BlueROV2 vehicle file). Each solver (SOLVERS: DAQP on the condensed QP, OSQP on the sparse one) runs
in a fresh controller: the closed-loop scenarios are flown by each against the truth model (so
each warm-starts from its own plans), the flight's states and logged disturbance estimates are
replayed into each. Each step is timed: the whole controller step (observer + FBL + QP), the
QP solve, the iterations. A sample of each solver's QPs is solved again by Clarabel
(interior point, tolerance 1e-10) on the sparse QP, and the first inputs compared. On the
paper's circle scipy's SLSQP (the SQP family the paper used) is compared too, and the step with
delay compensation (`compensated_step_times`) is timed and printed beside the plain step
timed in the same loop. Prints JSON.

Clarabel is not a dependency of the base install (`pip install -e '.[bench]'` adds it):
without it the Clarabel comparisons are skipped and one line on stderr says what to install.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rov_companion.control.controllers import (
    ControllerParams,
    ControlStep,
    DobMpcController,
    VehicleState,
)
from rov_companion.control.delay import CompensationParams, DelayCompensator
from rov_companion.control.estimator import StateEstimator
from rov_companion.control.model import HorizontalModel
from rov_companion.control.mpc import SOLVERS, SolverName
from rov_companion.lab.in_process import report_sample
from rov_companion.lab.scenario import Scenario, SimError, load_vehicle, load_world
from rov_companion.lab.sim_mavlink import read_csv_columns
from rov_companion.trajectory.base import ReferencePoint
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
    "bench: clarabel is not installed, so the comparisons with Clarabel are skipped "
    "(pip install clarabel, or pip install -e '.[bench]')"
)


def clarabel_available() -> bool:
    return importlib.util.find_spec("clarabel") is not None


@dataclass(frozen=True)
class CompensatedTimes:
    """`compensated_step_times`: per step [s] the compensated step, the controller's own step
    within it (`ControlStep.step_time_s`), the plain step of the same loop, and the QP
    iterations of the compensated step."""

    compensated_s: FloatArray
    controller_s: FloatArray
    plain_s: FloatArray
    iterations: NDArray[np.int64]


def compensated_step_times(steps: int) -> CompensatedTimes:
    """Seconds per control step of DOBMPC (default solver) with delay compensation (pairing +
    prediction), position reports 150 ms late every 0.1 s, attitude on time: what the
    compensation adds to each period (its filter and paired observer fed with the new samples,
    the prediction, the input history) and the controller step. The daemon's own estimator,
    which runs without compensation too, is not timed.

    In the same loop a second DOBMPC takes the plain step on the daemon's estimate (its own
    observer, no compensation; its command is not flown), timed the same way, the two in
    alternating order: on a shared machine the load drifts between separate runs, and a
    difference of 0.1 ms needs both under the same load."""
    nav = NavigationConfig(True, StreamTiming(rate_hz=10.0, latency_s=0.15), StreamTiming())
    scenario = Scenario(duration_s=steps * 0.1)
    controller = DobMpcController(scenario.controller, use_observer=True)
    plain = DobMpcController(scenario.controller, use_observer=True)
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
    times, controller_s, plain_s, iterations = [], [], [], []
    for k in range(steps):
        t_ms = 100 * k
        reports.record(t_ms * 1000, sensors.measure(truth))
        samples = [report_sample(r) for r in reports.reports(t_ms * 1000)]
        for sample in samples:
            estimator.update(sample)
        est = estimator.estimate(t_ms)
        reference = scenario.trajectory.sample(t_ms * 1e-3)  # not timed: as in the plain step
        if k % 2:
            plain_s.append(_plain_step_s(plain, t_ms, est.eta, est.eta_dot, reference))
        started = time.perf_counter()
        for sample in samples:
            compensator.observe(sample)
        cs = compensator.state(t_ms, est.eta, est.eta_dot, np.zeros(3))
        state = VehicleState(t_ms * 1e-3, cs.eta, cs.eta_dot, cs.d_hat)
        step = controller.step(state, reference)
        compensator.applied(t_ms, step.forces_n)
        times.append(time.perf_counter() - started)
        if not k % 2:
            plain_s.append(_plain_step_s(plain, t_ms, est.eta, est.eta_dot, reference))
        controller_s.append(step.step_time_s)
        iterations.append(step.iterations)
        truth = plant.step(step.forces_n, scenario.dt_s)
    return CompensatedTimes(
        np.array(times), np.array(controller_s), np.array(plain_s),
        np.array(iterations, dtype=np.int64),
    )  # fmt: skip


def _plain_step_s(
    controller: DobMpcController,
    t_ms: int,
    eta: FloatArray,
    eta_dot: FloatArray,
    reference: ReferencePoint,
) -> float:
    """Seconds of one plain controller step on the estimate, timed as the compensated one."""
    started = time.perf_counter()
    controller.step(VehicleState(t_ms * 1e-3, eta, eta_dot), reference)
    return time.perf_counter() - started


REPO = Path(__file__).resolve().parents[2]
# The shipped recorded flights and the vehicle file each was flown with: the daemon's step log of
# `rov-companion sim --world configs/worlds/bluerov2.yaml --vehicle configs/vehicles/bluerov2.yaml
# --controllers dobmpc --out OUT` (OUT/dobmpc/steps.csv), over MAVLink against the SITL, and the
# first 60 s (600 steps) of the same with --world configs/worlds/foreign.yaml (a world whose
# thrusters and hydrodynamics differ from the vehicle file in every way the others do at once).
FLIGHT = (REPO / "configs/bench/bluerov2_flight_steps.csv", REPO / "configs/vehicles/bluerov2.yaml")
FOREIGN_FLIGHT = (
    REPO / "configs/bench/foreign_flight_steps.csv",
    REPO / "configs/vehicles/bluerov2.yaml",
)
BLUEROV2 = (
    str(REPO / "configs/worlds/bluerov2.yaml"),
    str(REPO / "configs/vehicles/bluerov2.yaml"),
)
# Step-log rows whose step is a controller's (not identification, not a stop).
CONTROL_MODES = ("tracking", "holding")


@dataclass(frozen=True)
class Replay:
    """A scenario: a closed loop against a truth model (`scenario`, flown anew by each solver,
    so that each warm-starts from its own plans) or a recorded flight's controller inputs
    (`states` with the logged D_hat, `references`), and the controller parameters."""

    name: str
    world: str
    vehicle: str
    params: ControllerParams
    steps: int
    scenario: Scenario | None = None
    states: tuple[VehicleState, ...] = ()
    references: tuple[ReferencePoint, ...] = ()


def closed_loop(name: str, steps: int, world: str | None, vehicle: str | None) -> Replay:
    """DOBMPC on the paper's circle against `world`'s truth model, `vehicle` its model."""
    w = load_world(world)
    params = load_vehicle(Path(vehicle)) if vehicle is not None else ControllerParams()
    scenario = Scenario(
        truth=w.truth_params(),
        controller=params,
        eta0=(*w.initial_pos_ned_m, w.initial_yaw_rad),
        duration_s=steps * 0.1,
    )
    return Replay(name, world or "the paper's", vehicle or "the paper's", params, steps, scenario)


def drive(replay: Replay, controller: DobMpcController) -> Iterator[tuple[int, ControlStep]]:
    """The controller's steps over the scenario: the recorded inputs in order, or the closed
    loop with the truth model stepped by each command (outside the step's own timing)."""
    sc = replay.scenario
    if sc is None:
        for k, (state, ref) in enumerate(zip(replay.states, replay.references, strict=True)):
            yield k, controller.step(state, ref)
        return
    plant = TruthPlant(sc.truth, np.array(sc.eta0), seed=sc.seed)
    truth = plant.state()
    for k in range(replay.steps):
        t = k * sc.dt_s
        step = controller.step(VehicleState(t, truth.eta, truth.eta_dot), sc.trajectory.sample(t))
        yield k, step
        truth = plant.step(step.forces_n, sc.dt_s)


def logged_flight(path: Path, vehicle: Path | None, name: str = "recorded flight") -> Replay:
    """A recorded flight's controller inputs from the daemon's step log (daemon/logs.py): the
    state the controller was given is the reference plus the logged error E (so a delay-
    compensated state is replayed as it was), with the logged D_hat; rows of a control mode."""
    try:
        cols = read_csv_columns(path)
    except OSError as exc:
        raise SimError(f"--from-log {path}: {exc}") from None
    needed = ("mode", "time_boot_ms", "err_vx_m_s", "ref_ax_m_s2", "dhat_x_m_s2")
    missing = [c for c in needed if c not in cols]
    if missing:
        raise SimError(f"--from-log {path}: not a step log with replay columns (no {missing})")
    rows = np.flatnonzero(np.isin(cols["mode"], CONTROL_MODES))
    if len(rows) == 0:
        raise SimError(f"--from-log {path}: no row in a control mode ({', '.join(CONTROL_MODES)})")

    def block(*names: str) -> FloatArray:
        return np.column_stack([cols[n][rows].astype(float) for n in names])

    ref_eta = block("ref_x_m", "ref_y_m", "ref_yaw_rad")
    ref_rate = block("ref_vx_m_s", "ref_vy_m_s", "ref_yaw_rate_rad_s")
    ref_acc = block("ref_ax_m_s2", "ref_ay_m_s2", "ref_yaw_acc_rad_s2")
    err = block(
        "err_x_m", "err_y_m", "err_yaw_rad", "err_vx_m_s", "err_vy_m_s", "err_yaw_rate_rad_s"
    )
    d_hat = block("dhat_x_m_s2", "dhat_y_m_s2", "dhat_yaw_rad_s2")
    t_s = cols["time_boot_ms"][rows].astype(float) * 1e-3
    if not all(np.all(np.isfinite(a)) for a in (ref_eta, ref_rate, ref_acc, err, d_hat, t_s)):
        raise SimError(f"--from-log {path}: non-finite values in the replayed columns")
    states = tuple(
        VehicleState(t_s[k], ref_eta[k] + err[k, :3], ref_rate[k] + err[k, 3:], d_hat[k])
        for k in range(len(rows))
    )
    references = tuple(
        ReferencePoint(ref_eta[k], ref_rate[k], ref_acc[k]) for k in range(len(rows))
    )
    params = load_vehicle(vehicle) if vehicle is not None else ControllerParams()
    return Replay(
        name, str(path), str(vehicle or "the paper's"), params, len(states),
        states=states, references=references,
    )  # fmt: skip


def _percentiles(prefix: str, values: object, scale: float = 1.0) -> dict[str, float]:
    a = np.asarray(values, dtype=float) * scale
    return {
        f"{prefix}_p50": float(np.percentile(a, 50)),
        f"{prefix}_p99": float(np.percentile(a, 99)),
        f"{prefix}_max": float(np.max(a)),
    }


def replay_solver(
    replay: Replay, solver: SolverName, sample_every: int, clarabel: bool
) -> dict[str, object]:
    """The scenario through a fresh controller on `solver`: step and solve times, iterations,
    fallbacks, and (with Clarabel) its sampled QPs' first inputs against Clarabel's."""
    params = replace(replay.params, mpc=replace(replay.params.mpc, solver=solver))
    controller = DobMpcController(params, use_observer=True)
    step_s, solve_s, iterations, fallbacks, samples = [], [], [], 0, []
    for k, step in drive(replay, controller):
        step_s.append(step.step_time_s)
        solve_s.append(step.solve_time_s)
        iterations.append(step.iterations)
        fallbacks += not step.ok
        result, inputs = controller.mpc.last_result, controller.mpc.last_inputs
        if clarabel and k % sample_every == 0 and result is not None and result.ok and inputs:
            samples.append((inputs, result.f_mpc_n.copy()))
    out: dict[str, object] = {
        **_percentiles("step_time_ms", step_s, 1e3),
        **_percentiles("qp_solve_time_ms", solve_s, 1e3),
        **_percentiles("iterations", iterations),
        "fallback_steps": fallbacks,
    }
    if clarabel and samples:
        out.update(_against_clarabel(controller, samples))
    return out


def _against_clarabel(
    controller: DobMpcController,
    samples: list[tuple[tuple[FloatArray, float, FloatArray, FloatArray], FloatArray]],
) -> dict[str, object]:
    n_e = 6 * controller.params.mpc.horizon
    gaps, times, failed = [], [], 0
    for (E0, yaw, lb, ub), f_mpc in samples:
        x, status, seconds = solve_clarabel(*controller.mpc.qp_matrices(E0, yaw, lb, ub))
        failed += status != "Solved"
        gaps.append(float(np.max(np.abs(f_mpc - x[n_e : n_e + 4]))))
        times.append(seconds)
    return {
        "qp_sample_size": len(samples),
        "first_input_vs_clarabel_max_n": float(np.max(gaps)),
        "clarabel_solve_time_ms_p50": float(np.percentile(times, 50) * 1e3),
        "clarabel_failures": failed,
    }


def bench_replay(replay: Replay, solvers: dict[str, dict[str, object]]) -> dict[str, object]:
    """One scenario, every solver's figures (`replay_solver`) side by side."""
    return {
        "scenario": replay.name,
        "world": replay.world,
        "vehicle": replay.vehicle,
        "steps": replay.steps,
        "solvers": solvers,
    }


def run_bench(
    steps: int,
    reference_solvers: bool,
    sample_every: int = 20,
    *,
    clarabel: bool = True,
    world: str | None = None,
    vehicle: str | None = None,
    from_log: str | None = None,
) -> dict[str, object]:
    """The benchmark's figures. With neither `world`/`vehicle` nor `from_log`: the four
    scenarios (paper, BlueROV2, the two shipped flights) and, on the paper's, SLSQP and the
    compensated step; with `world`/`vehicle`: that closed loop; with `from_log`: that flight
    (with `vehicle` as its controller's file)."""
    clarabel = clarabel and reference_solvers
    if from_log is not None:
        replays = [logged_flight(Path(from_log), Path(vehicle) if vehicle else None)]
    elif world is not None or vehicle is not None:
        replays = [closed_loop("paper circle", steps, world, vehicle)]
    else:
        replays = [
            closed_loop("paper's model, paper circle", steps, None, None),
            closed_loop("BlueROV2 model, paper circle", steps, *BLUEROV2),
            logged_flight(*FLIGHT),
            logged_flight(*FOREIGN_FLIGHT, name="foreign-world flight"),
        ]
    report: dict[str, object] = {
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "cores": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "python": platform.python_version(),
        "dt_s": 0.1,
        "horizon": 10,
    }
    per_solver: list[dict[str, dict[str, object]]] = [
        {s: replay_solver(r, s, sample_every, clarabel) for s in SOLVERS} for r in replays
    ]
    report["scenarios"] = [
        bench_replay(r, solvers) for r, solvers in zip(replays, per_solver, strict=True)
    ]
    if reference_solvers and not clarabel:
        report["clarabel"] = "not installed: comparisons skipped"
    if from_log is None and world is None and vehicle is None:
        report["compensated"] = _compensated(steps)
        if reference_solvers:
            report["slsqp"] = _slsqp(replays[0], sample_every, clarabel)
    return report


def _compensated(steps: int) -> dict[str, object]:
    """The compensated step's figures beside the plain step's of the same loop
    (`compensated_step_times`): their p50s and p99s and the differences, and the
    compensation's own work per step (the compensated step less its controller step)."""
    t = compensated_step_times(steps)
    out: dict[str, object] = {
        "scenario": "paper circle, position 150 ms late every 0.1 s, pairing + prediction",
        "solver": SOLVERS[0],
        **_percentiles("step_time_ms", t.compensated_s, 1e3),
        **_percentiles("plain_step_time_ms", t.plain_s, 1e3),
        **_percentiles("compensation_ms", t.compensated_s - t.controller_s, 1e3),
        **_percentiles("iterations", t.iterations),
    }
    for q in (50, 99):
        over = np.percentile(t.compensated_s, q) - np.percentile(t.plain_s, q)
        out[f"over_plain_ms_p{q}"] = float(over * 1e3)
    return out


def _slsqp(replay: Replay, sample_every: int, clarabel: bool) -> dict[str, object]:
    """SLSQP on a sample of the paper's QPs: its cost against Clarabel's (else DAQP's)."""
    controller = DobMpcController(replay.params, use_observer=True)
    Q = np.diag(replay.params.mpc.Q_diag)
    rel, times, failed, step_s = [], [], 0, []
    for k, step in drive(replay, controller):
        step_s.append(step.step_time_s)
        result, inputs = controller.mpc.last_result, controller.mpc.last_inputs
        if k % sample_every or result is None or not result.ok or inputs is None:
            continue
        H, q, A, lower, upper = controller.mpc.qp_matrices(*inputs)
        const = float(inputs[0] @ Q @ inputs[0])
        f_ref = result.cost + const
        if clarabel:
            f_ref = qp_cost(H, q, solve_clarabel(H, q, A, lower, upper)[0], const)
        xs, status, seconds = solve_slsqp(H, q, A, lower, upper)
        rel.append(abs(qp_cost(H, q, xs, const) - f_ref) / max(abs(f_ref), 1e-12))
        failed += status != "solved"
        times.append(seconds)
    return {
        "qp_sample_size": len(times),
        f"rel_cost_vs_{'clarabel' if clarabel else 'daqp'}_max": float(np.max(rel)),
        "failures": failed,
        "solve_time_ms_p50": float(np.percentile(times, 50) * 1e3),
        "over_controller_step_p50": float(np.percentile(times, 50) / np.percentile(step_s, 50)),
    }


def main_bench(args: argparse.Namespace) -> int:
    reference_solvers = not args.no_reference_solvers
    clarabel = clarabel_available()
    if reference_solvers and not clarabel:
        print(CLARABEL_MISSING, file=sys.stderr)
    try:
        report = run_bench(
            int(args.steps), reference_solvers, clarabel=clarabel,
            world=args.world, vehicle=args.vehicle, from_log=args.from_log,
        )  # fmt: skip
    except SimError as exc:
        print(f"rov-companion: error: bench: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report, indent=2))
    return 0
