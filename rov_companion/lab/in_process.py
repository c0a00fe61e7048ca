"""The in-process closed loop: controller and the SITL's truth model, no sockets.

What the controller sees is exact, estimated from noisy samples, or reported as the SITL's
navigation model reports it (rates, latency); `run_in_process` flies a `Scenario` and logs
it, `identification_log` flies the identification programme.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np

from rov_companion.control.controllers import Controller, VehicleState, make_controller
from rov_companion.control.delay import DelayCompensator
from rov_companion.control.estimator import AttitudeSample, PositionSample, StateEstimator
from rov_companion.control.excitation import ExcitationLimits, ExcitationProgramme
from rov_companion.control.guard import LoopGuard
from rov_companion.control.identify import StepLog
from rov_companion.control.model import HorizontalModel, ThrusterGeometry
from rov_companion.control.observer import StaObserver
from rov_companion.control.thrusters import ThrustCurve
from rov_companion.lab.scenario import FloatArray, GuardStop, RunLog, Scenario
from sitl.dynamics import ThrusterModel, ThrusterModelConfig, TruthParams, TruthPlant, TruthState
from sitl.navigation import NavigationConfig, NavigationModel, NavReport
from sitl.sensors import NavMeasurement, SensorNoise, Sensors


class _Navigation:
    """What the controller sees of the truth: exact or estimated from noisy samples, and late.

    `observe(time_s, truth)` takes the truth of the present step and returns the state the
    controller gets at it (see `Scenario` for the model).
    """

    def __init__(self, scenario: Scenario) -> None:
        noise = scenario.sensor_noise
        self._sensors = (
            None
            if noise is None
            else Sensors(noise, np.random.default_rng([scenario.seed, 1]), depth_m=0.0)
        )
        self._estimator = StateEstimator(scenario.estimator)
        self._queue: deque[tuple[float, TruthState | NavMeasurement]] = deque(
            maxlen=scenario.latency_steps + 1
        )
        self._last_fused_ms: int | None = None

    def observe(self, time_s: float, truth: TruthState) -> VehicleState:
        if self._sensors is None:
            self._queue.append((time_s, truth))
        else:
            self._queue.append((time_s, self._sensors.measure(truth)))
        measured_s, sample = self._queue[0]
        if isinstance(sample, TruthState):
            return VehicleState(measured_s, sample.eta, sample.eta_dot)
        time_ms = round(measured_s * 1000.0)
        if time_ms != self._last_fused_ms:
            self._estimator.update(PositionSample(time_ms, sample.pos_ned_m, sample.vel_ned_m_s))
            self._estimator.update(
                AttitudeSample(
                    time_ms,
                    sample.roll_rad,
                    sample.pitch_rad,
                    sample.yaw_rad,
                    0.0,
                    0.0,
                    sample.yaw_rate_rad_s,
                )
            )
            self._last_fused_ms = time_ms
        estimate = self._estimator.estimate(time_ms)
        return VehicleState(measured_s, estimate.eta, estimate.eta_dot)

    def applied(self, time_s: float, forces_n: FloatArray) -> None:
        """Nothing to remember: this navigation does not compensate."""


def report_sample(r: NavReport) -> PositionSample | AttitudeSample:
    """A SITL navigation report as the daemon decodes it (time_boot_ms of the instant)."""
    stamp_ms = r.instant_us // 1000
    n = r.nav
    if r.kind == "position":
        return PositionSample(stamp_ms, n.pos_ned_m, n.vel_ned_m_s)
    return AttitudeSample(stamp_ms, n.roll_rad, n.pitch_rad, n.yaw_rad, 0.0, 0.0, n.yaw_rate_rad_s)


class ReportedNavigation:
    """The samples as the SITL reports them, through the daemon's estimator and compensation."""

    def __init__(self, scenario: Scenario, nav: NavigationConfig, controller: Controller) -> None:
        self._sensors = Sensors(
            scenario.sensor_noise or SensorNoise(),
            np.random.default_rng([scenario.seed, 1]),
            depth_m=0.0,
        )
        self._reports = NavigationModel(nav, np.random.default_rng([scenario.seed, 2]))
        self._estimator = StateEstimator(scenario.estimator)
        c = scenario.controller
        self._observer: StaObserver | None = getattr(controller, "observer", None)
        self._compensator = DelayCompensator(
            HorizontalModel(c.rigid_body, c.geometry),
            scenario.estimator,
            scenario.compensation,
            c.observer if self._observer is not None else None,
        )
        self._first: NavMeasurement | None = None

    def observe(self, time_s: float, truth: TruthState) -> VehicleState:
        now_us = round(time_s * 1e6)
        measured = self._sensors.measure(truth)
        self._first = self._first or measured
        self._reports.record(now_us, measured)
        for r in self._reports.reports(now_us):
            sample = report_sample(r)
            if self._estimator.update(sample).accepted:
                self._compensator.observe(sample)
        if not self._estimator.initialised:
            first = self._first
            eta = np.array([first.pos_ned_m[0], first.pos_ned_m[1], first.yaw_rad])
            return VehicleState(time_s, eta, np.zeros(3))
        now_ms = round(time_s * 1e3)
        est = self._estimator.estimate(now_ms)
        own = self._observer.d_hat if self._observer is not None else np.zeros(3)
        cs = self._compensator.state(now_ms, est.eta, est.eta_dot, own)
        return VehicleState(time_s, cs.eta, cs.eta_dot, cs.d_hat)

    def applied(self, time_s: float, forces_n: FloatArray) -> None:
        self._compensator.applied(round(time_s * 1e3), forces_n)


class WorldActuators:
    """Commanded forces -> the forces the world's thrusters make [N], per thruster.

    None: the forces act as commanded. Otherwise each goes to the pulse the controller's own
    T200 curve gives for it (as the daemon sends it, rounded to 1 us) and the world's thrusters
    turn the pulse into force."""

    def __init__(self, model: ThrusterModelConfig | None) -> None:
        self._model = None if model is None else ThrusterModel(model)
        self._curve = ThrustCurve.t200_16v()

    def forces_n(self, commanded_n: FloatArray) -> FloatArray:
        if self._model is None:
            return commanded_n
        pwm = self._curve.pwm_us(commanded_n)
        model = self._model
        return np.array([model.thrust_n(i, float(p)) for i, p in enumerate(pwm)])


def run_in_process(controller_name: str, scenario: Scenario) -> RunLog:
    """Controller + truth plant in one process, stepped at `scenario.dt_s`.

    The loop guard watches every solved step as the daemon's control step feeds it (forces,
    D_hat and the controller's error E, `rov_companion.daemon.step`); its first verdict is
    logged and the run goes on, so that the errors still say how the loop breaks."""
    controller = make_controller(controller_name, scenario.controller)
    mpc = scenario.controller.mpc
    guard = LoopGuard(
        scenario.guard,
        thrust_min_n=mpc.thrust_min_n,
        thrust_max_n=mpc.thrust_max_n,
        period_s=scenario.dt_s,
    )
    stop: GuardStop | None = None
    model = HorizontalModel(scenario.controller.rigid_body, scenario.controller.geometry)
    plant = TruthPlant(scenario.truth, np.array(scenario.eta0), seed=scenario.seed)
    actuators = WorldActuators(scenario.thrusters)
    navigation: _Navigation | ReportedNavigation = (
        _Navigation(scenario)
        if scenario.navigation is None
        else ReportedNavigation(scenario, scenario.navigation, controller)
    )
    n = round(scenario.duration_s / scenario.dt_s)
    rec: dict[str, list[object]] = {
        k: [] for k in ("t", "eta", "eta_dot", "ref", "dh", "dt", "f", "c")
    }
    status: list[str] = []
    iterations: list[int] = []
    step_time: list[float] = []
    slack: list[bool] = []
    started = time.perf_counter()
    truth = plant.state()
    for k in range(n + 1):
        t = k * scenario.dt_s
        reference = scenario.trajectory.sample(t)
        step = controller.step(navigation.observe(t, truth), reference)
        navigation.applied(t, step.forces_n)
        if stop is None and step.ok and scenario.guard.enabled:
            seen = guard.update(step.forces_n, step.d_hat, step.error)
            stop = None if seen is None else GuardStop(t, seen)
        psi = float(truth.eta[2])
        applied_n = actuators.forces_n(step.forces_n)
        d_true = plant.eta_ddot(applied_n) - model.known_acceleration(
            psi, truth.eta_dot, step.forces_n
        )
        for key, value in (
            ("t", t),
            ("eta", truth.eta),
            ("eta_dot", truth.eta_dot),
            ("ref", reference.eta),
            ("dh", step.d_hat),
            ("dt", d_true),
            ("f", step.forces_n),
            ("c", truth.current_earth_m_s),
        ):
            rec[key].append(value)
        status.append(step.status)
        iterations.append(step.iterations)
        step_time.append(step.step_time_s)
        slack.append(step.slack_active)
        if k < n:
            truth = plant.step(applied_n, scenario.dt_s)
    wall = time.perf_counter() - started
    return RunLog(
        controller=controller_name,
        time_s=np.array(rec["t"], dtype=float),
        eta_true=np.array(rec["eta"], dtype=float),
        eta_dot_true=np.array(rec["eta_dot"], dtype=float),
        eta_ref=np.array(rec["ref"], dtype=float),
        d_hat=np.array(rec["dh"], dtype=float),
        d_true=np.array(rec["dt"], dtype=float),
        forces_n=np.array(rec["f"], dtype=float),
        current_earth_m_s=np.array(rec["c"], dtype=float),
        status=status,
        iterations=np.array(iterations, dtype=np.int64),
        step_time_s=np.array(step_time, dtype=float),
        slack_active=np.array(slack, dtype=bool),
        wall_time_s=wall,
        guard_watched=scenario.guard.enabled,
        guard_stop=stop,
    )


def identification_log(
    truth: TruthParams,
    geometry: ThrusterGeometry,
    *,
    limits: ExcitationLimits | None = None,
    seed: int = 1,
    pos_std_m: float = 0.0,
    sample_every: int = 1,
    dt_s: float = 0.1,
    thrusters: ThrusterModelConfig | None = None,
) -> StepLog:
    """The identification programme flown in process against `truth` from the origin.

    The pose is sampled every `sample_every` control steps (2: 5 Hz at dt 0.1 s) with white
    position noise of `pos_std_m`; the forces are the programme's, every step (what the daemon
    logs), and the world's `thrusters` make of them what they make (`WorldActuators`)."""
    eta0 = np.zeros(3)
    plant = TruthPlant(truth, eta0, seed=seed)
    actuators = WorldActuators(thrusters)
    programme = ExcitationProgramme(
        limits or ExcitationLimits(), geometry, eta0, truth.mass_kg, truth.inertia_z_kg_m2
    )
    rng = np.random.default_rng([seed, 2])
    times, forces, poses = [], [], []
    state = plant.state()
    for k in range(round(programme.limits.duration_s / dt_s)):
        f = programme.step(k * dt_s, state.eta, state.nu)
        if programme.done:
            break
        pose = np.full(3, np.nan)
        if k % sample_every == 0:
            pose = state.eta.copy()
            pose[:2] += pos_std_m * rng.standard_normal(2)
        times.append(k * dt_s)
        forces.append(f)
        poses.append(pose)
        state = plant.step(actuators.forces_n(f), dt_s)
    return StepLog(np.array(times), np.array(forces), np.array(poses))
