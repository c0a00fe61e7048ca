"""Controller step interface: thrust limits, fallbacks and the three controllers."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rov_companion.control.controllers import (
    ControllerParams,
    DobMpcController,
    VehicleState,
    make_controller,
)
from rov_companion.control.mpc import MpcParams
from rov_companion.trajectory.base import ReferencePoint
from rov_companion.trajectory.shapes import Circle

F_MIN, F_MAX = -40.0, 50.0
CONTROLLERS = {name: make_controller(name) for name in ("dobmpc", "mpc", "pid")}

finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(sorted(CONTROLLERS)),
    eta=st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-10, 10)),
    eta_dot=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-2, 2)),
    ref_acc=st.tuples(finite, finite, finite),
    t=st.floats(0.0, 100.0),
)
def test_thrust_limits_are_never_exceeded(name, eta, eta_dot, ref_acc, t) -> None:
    controller = CONTROLLERS[name]
    reference = ReferencePoint(np.zeros(3), np.zeros(3), np.array(ref_acc))
    step = controller.step(VehicleState(t, np.array(eta), np.array(eta_dot)), reference)
    assert np.all(np.isfinite(step.forces_n))
    assert np.all(step.forces_n >= F_MIN - 1e-9) and np.all(step.forces_n <= F_MAX + 1e-9)


@pytest.mark.parametrize("name", ["dobmpc", "mpc", "pid"])
def test_non_finite_state_gives_zero_thrust(name: str) -> None:
    controller = make_controller(name)
    reference = Circle().sample(0.0)
    step = controller.step(VehicleState(0.0, np.array([np.nan, 0.0, 0.0]), np.zeros(3)), reference)
    assert not step.ok and step.status == "fallback:nonfinite_state"
    np.testing.assert_array_equal(step.forces_n, np.zeros(4))


def test_solver_failure_gives_the_bounded_feed_forward_command() -> None:
    """With OSQP limited to one iteration the QP cannot finish: the step falls back to the
    feed-forward of eq. 11 (F_mpc = 0), clipped to the thrust limits."""
    params = ControllerParams(mpc=MpcParams(solver="osqp", osqp_max_iter=1, osqp_polish=False))
    controller = DobMpcController(params, use_observer=False)
    state = VehicleState(0.0, np.array([0.2, -0.5, 0.17]), np.array([0.1, 0.0, 0.0]))
    reference = Circle().sample(0.0)
    step = controller.step(state, reference)
    assert not step.ok and step.status.startswith("fallback:")
    expected = np.clip(controller.feed_forward(state, reference, np.zeros(3)), F_MIN, F_MAX)
    np.testing.assert_allclose(step.forces_n, expected, atol=1e-12)


def test_unknown_controller_name_is_refused() -> None:
    with pytest.raises(ValueError, match="dobmpc"):
        make_controller("lqr")


def test_baseline_has_no_disturbance_estimate() -> None:
    controller = make_controller("mpc")
    reference = Circle().sample(0.0)
    for k in range(3):
        step = controller.step(VehicleState(0.1 * k, np.zeros(3), np.array([0.1, 0, 0])), reference)
        np.testing.assert_array_equal(step.d_hat, np.zeros(3))
