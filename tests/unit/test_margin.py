"""The loop's delay margin (`rov_companion.control.margin`) against answers derived apart."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg

from rov_companion.control.estimator import EstimatorParams
from rov_companion.control.margin import (
    AxisLoop,
    AxisPlant,
    LoopDelays,
    expm_small,
    kalman_gain,
    loop_margin,
    unconstrained_gain,
)
from rov_companion.control.model import HorizontalModel, RigidBodyParams, ThrusterGeometry
from rov_companion.control.mpc import DisturbanceMpc, MpcParams
from rov_companion.control.observer import ObserverParams, StaObserver


def _pd_loop(kp: float, kd: float, dt: float, observer: bool = False) -> AxisLoop:
    # Identity filter gain: the estimate is the measurement (no extrapolation at zero age).
    return AxisLoop(-kp, -kd, np.eye(2), AxisPlant(), dt, observer, position_axis=True)


@pytest.mark.parametrize("m", [0, 1, 3])
def test_sampled_double_integrator_matches_its_characteristic_polynomial(m: int) -> None:
    """x'' = u under a zero-order hold, u_k = -(kp x + kd v) from m periods back:
    z^m (z - 1)^2 + kp dt^2 / 2 (z + 1) + kd dt (z - 1) = 0 (from the z-transfer functions
    dt^2 (z + 1) / (2 (z - 1)^2) and dt / (z - 1)). Spectral radius to 1e-9."""
    kp, kd, dt = 2.0, 1.5, 0.1
    loop = _pd_loop(kp, kd, dt)
    poly = np.zeros(m + 3)
    poly[:3] += [1.0, -2.0, 1.0]  # z^m (z - 1)^2, highest power first
    poly[-2:] += [kp * dt * dt / 2 + kd * dt, kp * dt * dt / 2 - kd * dt]
    expected = float(np.max(np.abs(np.roots(poly))))
    got = loop.spectral_radius(LoopDelays(actuation_s=m * dt), 0)
    assert got == pytest.approx(expected, abs=1e-9)


def test_fine_sampled_pd_margin_is_the_continuous_closed_form() -> None:
    """Continuous PD on a double integrator with a pure delay: L = (kd s + kp) e^(-s tau) / s^2
    crosses over at w^4 = kd^2 w^2 + kp^2 and loses stability at tau = atan(kd w / kp) / w.
    At dt = 2 ms the hold adds about dt / 2; tolerance 3 ms."""
    kp, kd, dt = 25.0, 7.5, 0.002
    w = math.sqrt((kd**2 + math.sqrt(kd**4 + 4 * kp**2)) / 2)
    tau = math.atan(kd * w / kp) / w
    margin = _pd_loop(kp, kd, dt).margin(LoopDelays(), 0, max_added_s=0.3)
    assert margin.stable
    assert margin.margin_s + dt / 2 == pytest.approx(tau, abs=3e-3)


def test_spectral_radius_crosses_one_at_the_margin() -> None:
    loop = _pd_loop(16.0, 6.0, 0.05)
    m = loop.margin(LoopDelays(actuation_s=0.1), 0)
    assert loop.spectral_radius(LoopDelays(actuation_s=0.1), 0, m.margin_s - 0.005) < 1.0
    assert loop.spectral_radius(LoopDelays(actuation_s=0.1), 0, m.margin_s + 0.005) > 1.0
    assert m.unstable_at_s == pytest.approx(0.1 + m.margin_s)


def test_margin_shrinks_with_gain_and_with_delay() -> None:
    """Monotonicity: a stiffer PD and a longer present delay leave less margin."""
    margins = [_pd_loop(kp, 1.5 * math.sqrt(kp), 0.01).margin(LoopDelays(), 0).margin_s
               for kp in (4.0, 9.0, 16.0, 25.0)]  # fmt: skip
    assert all(a > b for a, b in itertools.pairwise(margins))
    loop = _pd_loop(16.0, 6.0, 0.01)
    present = [loop.margin(LoopDelays(actuation_s=d), 0).margin_s for d in (0.0, 0.05, 0.1)]
    # Only the total delay counts: each 50 ms more now is 50 ms less margin (bisection: 1 ms).
    assert present[0] - present[1] == pytest.approx(0.05, abs=2e-3)
    assert present[1] - present[2] == pytest.approx(0.05, abs=2e-3)


def test_unconstrained_gain_is_the_mpc_solution_when_no_set_is_active() -> None:
    """The QP solved by DAQP (all sets and thrust limits slack at a 1 mm error) gives K E."""
    model = HorizontalModel(RigidBodyParams(), ThrusterGeometry())
    params = MpcParams()
    mpc = DisturbanceMpc(model, params)
    E = np.array([1e-3, -0.6e-3, 0.5e-3, 0.4e-3, 0.2e-3, -0.3e-3])
    result = mpc.solve(E, 0.0, np.full(4, -40.0), np.full(4, 50.0))
    assert result.ok and not result.slack_active
    K = unconstrained_gain(model, params, 0.0)
    np.testing.assert_allclose(result.f_mpc_n, K @ E, atol=1e-6)


def test_implicit_sta_is_the_finite_difference_estimator_for_small_signals() -> None:
    """The linearisation the margin uses (module docstring): D_hat_k = (v_k - v_(k-1)) / dt -
    f_(k-1) while the signal stays small, with the paper's K1, K2."""
    dt = 0.1
    obs = StaObserver(ObserverParams())
    rng = np.random.default_rng(3)
    v_prev = np.zeros(3)
    obs.update(0.0, v_prev)
    for k in range(1, 30):
        f = rng.normal(0.0, 2e-3, 3)
        obs.set_applied(f)
        v = v_prev + dt * (f + rng.normal(0.0, 1e-3, 3))
        d_hat = obs.update(k * dt, v)
        expected = (v - v_prev) / dt - f
        np.testing.assert_allclose(d_hat, expected, atol=2e-4)
        v_prev = v


def test_paper_loop_margins_and_the_compensation() -> None:
    """The paper's DOBMPC loses its margin at a few tens of ms of uncompensated delay; the
    compensation told of the delay keeps it stable; the MPC baseline has more margin."""
    model = HorizontalModel(RigidBodyParams(), ThrusterGeometry())
    est = EstimatorParams()
    late = LoopDelays(measurement_s=(0.15, 0.15, 0.0), actuation_s=0.05)
    dob = loop_margin(model, MpcParams(), est, LoopDelays())
    assert dob.stable and 0.03 < dob.margin_s < 0.1
    assert not loop_margin(model, MpcParams(), est, late).stable
    compensated = loop_margin(model, MpcParams(), est, LoopDelays((0.15, 0.15, 0.0), 0.05,
                                                                 compensated_s=0.05))  # fmt: skip
    assert compensated.stable and compensated.compensated
    mpc = loop_margin(model, MpcParams(), est, LoopDelays(), observer=False)
    assert mpc.margin_s > 3 * dob.margin_s
    assert dob.cross_coupling < 0.01
    assert "ms" in compensated.text()


@pytest.mark.parametrize("age_s", [0.05, 0.15, 0.2, 0.35])
def test_compensation_told_the_exact_delay_keeps_the_own_model_loop_stable(age_s: float) -> None:
    """Plant = the controller's model and the compensation knows every delay: the paired
    observer's D_hat is identically 0 and the prediction exact, so the loop stays stable at
    any position age, where the uncompensated one is unstable beyond ~66 ms."""
    model = HorizontalModel(RigidBodyParams(), ThrusterGeometry())
    delays = LoopDelays((age_s, age_s, 0.0), 0.05, compensated_s=0.05)
    result = loop_margin(model, MpcParams(), EstimatorParams(), delays, max_added_s=0.02)
    assert result.stable, result.text()
    bare = loop_margin(model, MpcParams(), EstimatorParams(), replace(delays, compensated_s=None),
                       max_added_s=0.02)  # fmt: skip
    assert not bare.stable


def test_expm_small_is_scipys() -> None:
    rng = np.random.default_rng(5)
    for scale in (0.01, 1.0, 20.0):
        M = rng.normal(0.0, scale, (4, 4))
        np.testing.assert_allclose(expm_small(M), scipy.linalg.expm(M), rtol=1e-11, atol=1e-13)


def test_kalman_gain_is_the_estimators_filter_after_it_settles() -> None:
    """The steady-state gain against filterpy's recursion (the estimator's filter) run long."""
    from filterpy.kalman import KalmanFilter

    dt, est = 0.1, EstimatorParams()
    kf = KalmanFilter(dim_x=2, dim_z=2)
    kf.F = np.array([[1.0, dt], [0.0, 1.0]])
    q = est.accel_std_m_s2**2
    kf.Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    kf.H, kf.R = np.eye(2), np.diag([est.pos_std_m**2, est.vel_std_m_s**2])
    for _ in range(500):
        kf.predict()
        kf.update(np.zeros((2, 1)))
    got = kalman_gain(dt, est.pos_std_m, est.vel_std_m_s, est.accel_std_m_s2)
    np.testing.assert_allclose(got, kf.K, atol=1e-9)


def test_slower_mpc_weights_do_not_restore_the_dobmpc_margin() -> None:
    """Why the daemon refuses rather than retunes: the unstable part is the finite-difference
    observer's loop through the delay (z^(m+1) - z^m + 1 for the observer alone), which the
    MPC's weights do not reach: R 64 times heavier leaves the spectral radius at 100 ms."""
    model = HorizontalModel(RigidBodyParams(), ThrusterGeometry())
    late = LoopDelays(measurement_s=(0.1, 0.1, 0.0))
    radii = []
    for scale in (1.0, 8.0, 64.0):
        mpc = replace(MpcParams(), R_diag=tuple(2.0 * scale for _ in range(4)))
        result = loop_margin(model, mpc, EstimatorParams(), late, max_added_s=0.02)
        radii.append(max(a.spectral_radius for a in result.axes))
    assert min(radii) > 1.15
    assert max(radii) - min(radii) < 0.02
