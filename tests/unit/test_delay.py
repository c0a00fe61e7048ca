"""Delay compensation (rov_companion.control.delay): input history, prediction, pairing;
closed loop."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from rov_companion.control.delay import (
    CompensationParams,
    DelayCompensator,
    HorizonFilter,
    InputHistory,
)
from rov_companion.control.estimator import (
    AttitudeSample,
    EstimatorParams,
    PositionSample,
    StateEstimator,
)
from rov_companion.control.model import HorizontalModel, RigidBodyParams, ThrusterGeometry
from rov_companion.control.observer import ObserverParams, StaObserver
from rov_companion.lab.in_process import run_in_process
from rov_companion.lab.scenario import Scenario
from rov_companion.lab.sim_metrics import run_metrics
from sitl.navigation import NavigationConfig, StreamTiming


def _model() -> HorizontalModel:
    return HorizontalModel(RigidBodyParams(cg_body_m=(0.0, 0.0)), ThrusterGeometry())


def test_input_history_segments_cover_the_interval_with_the_force_in_force() -> None:
    h = InputHistory(10_000)
    h.append(100, (1.0, 1.0, 1.0))
    h.append(200, (2.0, 2.0, 2.0))
    segs = h.segments(50, 250)
    assert [(a, b) for a, b, _ in segs] == [(50, 100), (100, 200), (200, 250)]
    assert [w[0] for _, _, w in segs] == [0.0, 1.0, 2.0]
    assert [(a, b) for a, b, _ in h.segments(150, 180)] == [(150, 180)]


def test_prediction_matches_constant_acceleration_under_a_constant_force() -> None:
    model = _model()
    comp = DelayCompensator(model, EstimatorParams(), CompensationParams(prediction=True), None)
    forces = np.array([5.0, 5.0, -5.0, -5.0])  # pure surge at yaw 0: no rotation
    comp.applied(0, forces)
    d_hat = np.array([0.1, -0.2, 0.0])
    x = comp.predict((0.0,) * 6, 0, 300, (0.1, -0.2, 0.0))
    eta, v = np.array(x[:3]), np.array(x[3:])
    a = model.B_F(0.0) @ forces + d_hat
    assert abs(a[2]) < 1e-12
    np.testing.assert_allclose(v, a * 0.3, atol=1e-9)
    np.testing.assert_allclose(eta, 0.5 * a * 0.3**2, atol=1e-9)


def test_paired_observer_recovers_a_constant_disturbance_from_late_samples() -> None:
    """Samples 150 ms late of a vehicle under a known force and a constant d: D_hat -> d."""
    model = _model()
    params = CompensationParams(pairing=True, prediction=True)
    comp = DelayCompensator(model, EstimatorParams(), params, ObserverParams())
    d_true = np.array([0.05, -0.03, 0.0])
    forces = np.array([0.2, 0.2, -0.2, -0.2])
    a = model.B_F(0.0) @ forces + d_true
    for k in range(200):
        now_ms = 100 * k
        comp.applied(now_ms, forces)
        t_s = max(0, now_ms - 150) * 1e-3
        if now_ms >= 150:
            p, v = 0.5 * a * t_s**2, a * t_s
            comp.observe(AttitudeSample(now_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            comp.observe(PositionSample(now_ms - 150, (p[0], p[1], 0.0), (v[0], v[1], 0.0)))
    assert comp.d_hat is not None
    np.testing.assert_allclose(comp.d_hat[:2], d_true[:2], atol=5e-3)
    now_ms = 100 * 199
    state = comp.state(now_ms, np.zeros(3), np.zeros(3), np.zeros(3))
    assert state.age_ms == 150
    np.testing.assert_allclose(state.eta_dot[:2], (a * now_ms * 1e-3)[:2], rtol=2e-3)


@pytest.mark.parametrize(
    ("compensation", "limit_mm"),
    [
        (CompensationParams(pairing=False, prediction=False), None),
        (CompensationParams(pairing=True, prediction=True), 3.0),
    ],
)
def test_closed_loop_150_ms_late(compensation: CompensationParams, limit_mm: float | None) -> None:
    """Paper's circle in-process, position 150 ms late every 0.1 s: compensated <= 3 mm
    (measured 1.45 mm over [30 s, 60 s]); uncompensated >= 100 mm (measured 200 mm)."""
    nav = NavigationConfig(True, StreamTiming(rate_hz=10.0, latency_s=0.15), StreamTiming())
    scenario = Scenario(
        duration_s=60.0, steady_window_s=(30.0, 60.0), navigation=nav, compensation=compensation
    )
    rms_mm = run_metrics(run_in_process("dobmpc", scenario), scenario)["pos_err_rms_m"] * 1e3
    if limit_mm is None:
        assert rms_mm > 100.0
    else:
        assert rms_mm <= limit_mm


def test_horizon_filter_equals_the_estimators_kalman_filter_on_positions() -> None:
    """The closed-form per-axis filter against filterpy's on the same position samples."""
    params = EstimatorParams()
    horizon = HorizonFilter(params)
    reference = StateEstimator(params)
    rng = np.random.default_rng(2)
    t_ms = 0
    for _ in range(60):
        t_ms += int(rng.integers(50, 300))
        p = rng.normal(0.0, 1.0, 2)
        v = rng.normal(0.0, 0.3, 2)
        sample = PositionSample(t_ms, (p[0], p[1], 0.0), (v[0], v[1], 0.0))
        horizon.add_position(sample)
        reference.update(sample)
        horizon.add_attitude(AttitudeSample(t_ms, 0.0, 0.0, 0.3, 0.0, 0.0, 0.1))
    state = horizon.state()
    assert state is not None
    x = reference._kf.x[:, 0]
    np.testing.assert_allclose(state[0:2], x[0:2], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(state[3:5], x[3:5], rtol=1e-9, atol=1e-12)
    assert state[2] == pytest.approx(0.3) and state[5] == pytest.approx(0.1)


class _ReferenceCompensator:
    """The compensation written plainly on numpy arrays, for `test_compensated_state_...`:
    the forces sent kept as they are, eq. 6 through `HorizontalModel.known_acceleration`, the
    attitude interpolated by a scan from the oldest sample, the position filter filterpy's
    (through `StateEstimator`, fed the positions only)."""

    def __init__(self, model: HorizontalModel, latency_ms: int) -> None:
        self.model, self.latency_ms = model, latency_ms
        self.inputs: list[tuple[int, np.ndarray]] = []
        self.attitude: list[tuple[int, float, float]] = []
        self.positions = StateEstimator(EstimatorParams())
        self.horizon_ms: int | None = None
        self.observer = StaObserver(ObserverParams())

    def force_at(self, t_ms: int) -> np.ndarray:
        in_force = [f for from_ms, f in self.inputs if from_ms <= t_ms]
        return in_force[-1] if in_force else np.zeros(4)

    def pieces(self, t0_ms: int, t1_ms: int) -> list[tuple[int, int, np.ndarray]]:
        cuts = [t0_ms, *[t for t, _ in self.inputs if t0_ms < t < t1_ms], t1_ms]
        return [(a, b, self.force_at(a)) for a, b in itertools.pairwise(cuts)]

    def yaw_at(self, t_ms: int) -> tuple[float, float]:
        for (t0, y0, r0), (t1, y1, r1) in zip(self.attitude[:-1], self.attitude[1:], strict=True):
            if t0 <= t_ms < t1:
                w = (t_ms - t0) / (t1 - t0)
                return y0 + w * (y1 - y0), r0 + w * (r1 - r0)
        t0, y0, r0 = self.attitude[0] if t_ms < self.attitude[0][0] else self.attitude[-1]
        return y0 + r0 * (t_ms - t0) * 1e-3, r0

    def horizon(self) -> tuple[np.ndarray, np.ndarray]:
        assert self.horizon_ms is not None
        kf = self.positions._kf.x[:, 0]
        yaw, rate = self.yaw_at(self.horizon_ms)
        return np.array([kf[0], kf[1], yaw]), np.array([kf[3], kf[4], rate])

    def attitude_sample(self, t_ms: int, yaw_rad: float, rate_rad_s: float) -> None:
        if self.attitude:
            last = self.attitude[-1][1]
            yaw_rad = last + math.remainder(yaw_rad - last, 2.0 * math.pi)
        self.attitude.append((t_ms, yaw_rad, rate_rad_s))

    def position_sample(self, sample: PositionSample) -> None:
        previous, self.horizon_ms = self.horizon_ms, sample.time_boot_ms
        self.positions.update(sample)
        eta, eta_dot = self.horizon()
        if previous is not None:
            total = sum(
                (t1 - t0) * self.model.known_acceleration(eta[2], eta_dot, f)
                for t0, t1, f in self.pieces(previous, sample.time_boot_ms)
            )
            self.observer.set_applied(total / (sample.time_boot_ms - previous))
        self.observer.update(sample.time_boot_ms * 1e-3, eta_dot)

    def applied(self, now_ms: int, forces: np.ndarray) -> None:
        from_ms = now_ms + self.latency_ms
        self.inputs = [(t, f) for t, f in self.inputs if t < from_ms] + [(from_ms, forces)]

    def state(self, now_ms: int, present_eta: np.ndarray, present_rate: np.ndarray) -> np.ndarray:
        """[x, y, yaw, vx, vy, r] predicted to now + latency by Heun in steps <= 0.1 s."""
        assert self.horizon_ms is not None
        eta, v = self.horizon()
        d = self.observer.d_hat
        for s0, s1, f in self.pieces(self.horizon_ms, now_ms + self.latency_ms):
            n = max(1, math.ceil((s1 - s0) * 1e-3 / 0.1 - 1e-9))
            h = (s1 - s0) * 1e-3 / n
            for _ in range(n):
                a0 = self.model.known_acceleration(eta[2], v, f) + d
                a1 = self.model.known_acceleration(eta[2] + h * v[2], v + h * a0, f) + d
                eta, v = eta + 0.5 * h * (2 * v + h * a0), v + 0.5 * h * (a0 + a1)
        latency_s = self.latency_ms * 1e-3
        yaw = present_eta[2] + latency_s * present_rate[2]
        return np.array([eta[0], eta[1], yaw, v[0], v[1], present_rate[2]])


def test_compensated_state_equals_a_plain_reference_implementation() -> None:
    """40 s of late, jittered positions (10 Hz, 100-260 ms late), attitude at 50 Hz through
    +-pi, random forces every 0.1 s, the actuation latency changed twice while running, on a
    model with the centre of gravity off the origin and added mass: the compensated state,
    the paired observer's D_hat and the age bridged equal the plain reference's at every step
    (within 1e-9 m, m/s, m/s^2: the same sums in another order)."""
    model = HorizontalModel(RigidBodyParams(added_mass=(5.0, 6.0, 0.3)), ThrusterGeometry())
    comp = DelayCompensator(
        model,
        EstimatorParams(),
        CompensationParams(pairing=True, prediction=True, actuation_latency_s=0.05),
        ObserverParams(),
    )
    ref = _ReferenceCompensator(model, 50)
    rng = np.random.default_rng(7)
    latencies = {150: 120, 280: 0}  # step -> new latency [ms]
    pending: list[PositionSample] = []
    checked = 0
    for k in range(400):
        now_ms = 100 * k
        if k in latencies:
            comp.set_actuation_latency_ms(latencies[k])
            ref.latency_ms = latencies[k]
        for j in range(5):  # attitude on time, yaw turning through +-pi
            t_ms = now_ms - 80 + 20 * j
            if t_ms < 0:
                continue
            yaw, rate = math.remainder(0.9 * t_ms * 1e-3, 2 * math.pi), 0.9 + 0.05 * j
            comp.observe(AttitudeSample(t_ms, 0.0, 0.0, yaw, 0.0, 0.0, rate))
            ref.attitude_sample(t_ms, yaw, rate)
        stamp = now_ms - int(rng.integers(100, 260))
        if stamp >= 0:
            p, v = rng.normal(0.0, 2.0, 2), rng.normal(0.0, 0.3, 2)
            pending.append(PositionSample(stamp, (p[0], p[1], 0.0), (v[0], v[1], 0.0)))
        for sample in sorted(pending, key=lambda s: s.time_boot_ms):
            if ref.horizon_ms is None or sample.time_boot_ms > ref.horizon_ms:
                ref.position_sample(sample)
            comp.observe(sample)
        pending.clear()
        present_eta, present_rate = rng.normal(0.0, 1.0, 3), rng.normal(0.0, 0.2, 3)
        cs = comp.state(now_ms, present_eta, present_rate, np.zeros(3))
        if ref.horizon_ms is not None:
            expected = ref.state(now_ms, present_eta, present_rate)
            np.testing.assert_allclose(cs.eta, expected[:3], rtol=0, atol=1e-9)
            np.testing.assert_allclose(cs.eta_dot, expected[3:], rtol=0, atol=1e-9)
            assert cs.d_hat is not None
            np.testing.assert_allclose(cs.d_hat, ref.observer.d_hat, rtol=0, atol=1e-9)
            assert (cs.horizon_ms, cs.age_ms) == (
                ref.horizon_ms, now_ms + ref.latency_ms - ref.horizon_ms
            )  # fmt: skip
            checked += 1
        forces = rng.uniform(-30.0, 30.0, 4)
        comp.applied(now_ms, forces)
        ref.applied(now_ms, forces)
    assert checked >= 395


@pytest.mark.parametrize("bad", [-1, 1001, 1.5, True, "50"])
def test_set_actuation_latency_refuses_what_is_not_0_to_1000_ms(bad: object) -> None:
    comp = DelayCompensator(_model(), EstimatorParams(), CompensationParams(prediction=True), None)
    with pytest.raises(ValueError, match="actuation latency"):
        comp.set_actuation_latency_ms(bad)  # type: ignore[arg-type]
    assert comp.actuation_latency_ms == 0


def test_a_new_actuation_latency_moves_the_prediction_horizon_and_the_forces_instants() -> None:
    """Latency 0 -> 200 ms: a force sent at 1000 ms is in force from 1200 ms, and the state is
    predicted to now + 200 ms (age 200 ms more); under a constant surge force from rest the
    prediction is the constant-acceleration one, v = a t."""
    model = _model()
    comp = DelayCompensator(model, EstimatorParams(), CompensationParams(prediction=True), None)
    comp.observe(AttitudeSample(1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    comp.observe(PositionSample(1000, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    comp.set_actuation_latency_ms(200)
    assert comp.actuation_latency_ms == 200
    forces = np.array([5.0, 5.0, -5.0, -5.0])
    comp.applied(1000, forces)
    [(_, _, before), (start, _, after)] = comp._inputs.segments(1000, 1300)
    assert start == 1200 and before == (0.0, 0.0, 0.0) and after != before
    a = (model.B_F(0.0) @ forces)[0]
    cs = comp.state(1300, np.zeros(3), np.zeros(3), np.zeros(3))
    assert cs.age_ms == 500
    assert cs.eta_dot[0] == pytest.approx(a * 0.3, abs=1e-9)  # in force over 1200-1500 ms
    comp.set_actuation_latency_ms(0)
    assert comp.state(1300, np.zeros(3), np.zeros(3), np.zeros(3)).age_ms == 300
