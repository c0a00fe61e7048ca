"""Delay compensation (rov_companion.control.delay): input history, prediction, pairing;
closed loop."""

from __future__ import annotations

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
from rov_companion.control.observer import ObserverParams
from rov_companion.lab.in_process import run_in_process
from rov_companion.lab.scenario import Scenario
from rov_companion.lab.sim_metrics import run_metrics
from sitl.navigation import NavigationConfig, StreamTiming


def _model() -> HorizontalModel:
    return HorizontalModel(RigidBodyParams(cg_body_m=(0.0, 0.0)), ThrusterGeometry())


def test_input_history_segments_cover_the_interval_with_the_force_in_force() -> None:
    h = InputHistory(10_000)
    f1, f2 = np.full(4, 1.0), np.full(4, 2.0)
    h.append(100, f1)
    h.append(200, f2)
    segs = h.segments(50, 250)
    assert [(a, b) for a, b, _ in segs] == [(50, 100), (100, 200), (200, 250)]
    assert [float(f[0]) for _, _, f in segs] == [0.0, 1.0, 2.0]
    assert [(a, b) for a, b, _ in h.segments(150, 180)] == [(150, 180)]


def test_prediction_matches_constant_acceleration_under_a_constant_force() -> None:
    model = _model()
    comp = DelayCompensator(model, EstimatorParams(), CompensationParams(prediction=True), None)
    forces = np.array([5.0, 5.0, -5.0, -5.0])  # pure surge at yaw 0: no rotation
    comp.applied(0, forces)
    d_hat = np.array([0.1, -0.2, 0.0])
    eta, v = comp.predict(np.zeros(3), np.zeros(3), 0, 300, d_hat)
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
    np.testing.assert_allclose(state[0][:2], x[0:2], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(state[1][:2], x[3:5], rtol=1e-9, atol=1e-12)
    assert state[0][2] == pytest.approx(0.3) and state[1][2] == pytest.approx(0.1)
