"""What a vehicle has and the controller's model takes as known, identified; the held-out
validation; the programme's adaptive amplitude (rov_companion.control.identify, .excitation).

The truth is the SITL's plant (sitl.dynamics.TruthPlant, its own integrator and thruster lag),
flown by the identification programme in process; a current's constant push is added to what
the plant is given and not logged, as a current's is not. Tolerances are stated per test with
the figures measured when written.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rov_companion.control.excitation import (
    AmplitudeGovernor,
    ExcitationLimits,
    ExcitationProgramme,
)
from rov_companion.control.identify import KnownRigidBody, StepLog, explained_motion, fit
from rov_companion.control.model import rotation_J
from rov_companion.lab.in_process import identification_log
from sitl.dynamics import TruthParams, TruthPlant
from tests.unit.test_identify import _calm, _geometry, _truth_values

DT_S = 0.1


def _fly(
    truth: TruthParams,
    bias_ned_n: tuple[float, float] = (0.0, 0.0),
    limits: ExcitationLimits | None = None,
) -> tuple[StepLog, ExcitationProgramme, np.ndarray]:
    """The programme flown against `truth` from the origin, a constant world-frame force
    `bias_ned_n` acting besides the thrust (not logged); the log, the programme and the
    body velocities flown (n, 3)."""
    geometry = _geometry(truth)
    plant = TruthPlant(truth, np.zeros(3), seed=1)
    programme = ExcitationProgramme(
        limits or ExcitationLimits(), geometry, np.zeros(3), truth.mass_kg, truth.inertia_z_kg_m2
    )
    push_pinv = np.linalg.pinv(geometry.B_h()) / np.asarray(truth.thruster_efficiency)[:, None]
    times, forces, poses, nus = [], [], [], []
    state = plant.state()
    for k in range(round(programme.limits.duration_s / DT_S)):
        f = programme.step(k * DT_S, state.eta, state.nu)
        if programme.done:
            break
        times.append(k * DT_S)
        forces.append(f)
        poses.append(state.eta.copy())
        nus.append(state.nu.copy())
        bias_body = rotation_J(float(state.eta[2])).T @ np.array([*bias_ned_n, 0.0])
        state = plant.step(f + push_pinv @ bias_body, DT_S)
    log = StepLog(np.array(times), np.array(forces), np.array(poses))
    return log, programme, np.array(nus)


@pytest.mark.slow
def test_thrust_scale_lag_and_current_bias_are_recovered() -> None:
    """Thrusters at 0.8 of the curve with a 0.15 s lag, the CG 5 cm ahead and 3 cm to
    starboard (what makes the scale visible: m x_g is weighed, the rest is per commanded
    newton), a 2 N push north and 1 N west, noise-free. Measured when written: thrust scale
    0.7956 (0.6 %), lag 0.1476 s (1.6 %), biases 2.506 N and -1.251 N per commanded newton
    (2.5, -1.25 true), masses per commanded newton within 0.6 %, I_z 4.2 %, the damping
    within 6.5 % (d_rr) (the plant's lag is its own: the fit's exact lag is not its integrator)."""
    truth = replace(
        _calm("light_yaw.yaml"),
        thruster_efficiency=(0.8,) * 4,
        thruster_time_constant_s=0.15,
        cg_body_m=(0.05, 0.03),
    )
    log, _, _ = _fly(truth, bias_ned_n=(2.0, -1.0))
    result = fit(log, _geometry(truth), KnownRigidBody(truth.mass_kg, truth.cg_body_m),
                 pos_std_m=0.001)  # fmt: skip
    got = {n: e.value for n, e in result.estimates.items()}
    print(f"\n{got}\n{result.validation}")
    assert result.accepted, result.refusal
    assert got["thrust_scale"] == pytest.approx(0.8, rel=0.01)
    assert got["lag_s"] == pytest.approx(0.15, rel=0.03)
    # The push is in true newtons; the fit's is per commanded newton (divided by k).
    assert got["bias_north_n"] == pytest.approx(2.0 / 0.8, abs=0.05)
    assert got["bias_east_n"] == pytest.approx(-1.0 / 0.8, abs=0.05)
    for name, value in _truth_values(truth).items():
        if value:
            tolerance = 0.05 if name in ("m_x", "m_y", "I_z") else 0.1
            assert got[name] == pytest.approx(value / 0.8, rel=tolerance), name
    for name in ("thrust_scale", "lag_s", "bias_north_n", "bias_east_n", "m_x", "I_z"):
        assert result.estimates[name].accepted, name
    assert min(result.validation.values()) >= 0.99


@pytest.mark.slow
def test_the_thrust_scale_is_refused_where_nothing_weighed_shows_it() -> None:
    """With the CG at the origin every term divides by k alike: the fit says so (refused,
    its standard deviation huge) and still identifies the masses per commanded newton."""
    truth = replace(_calm("light_yaw.yaml"), thruster_efficiency=(0.8,) * 4, cg_body_m=(0.0, 0.0))
    log, _, _ = _fly(truth)
    result = fit(log, _geometry(truth), KnownRigidBody(truth.mass_kg, (0.0, 0.0)), pos_std_m=0.001)
    scale = result.estimates["thrust_scale"]
    assert not scale.accepted and "not identified" in scale.refused
    assert result.accepted
    assert result.value("m_x") == pytest.approx(16.0 / 0.8, rel=0.01)


@pytest.mark.slow
def test_a_log_the_model_cannot_explain_is_refused_naming_the_axis() -> None:
    """The logged yaw moment is not the one flown (its time order reversed, surge and sway
    as flown): no parameter set explains the yaw motion from it, and the refusal says which
    axis and by how much."""
    truth = _calm("light_yaw.yaml")
    geometry = _geometry(truth)
    log, _, _ = _fly(truth)
    wrench = (geometry.B_h() @ log.forces_n.T).T
    wrench[:, 2] = wrench[::-1, 2]
    forces = (np.linalg.pinv(geometry.B_h()) @ wrench.T).T
    garbled = StepLog(log.time_s, forces, log.pose)
    result = fit(garbled, geometry, KnownRigidBody(truth.mass_kg, truth.cg_body_m), pos_std_m=0.001)
    print(f"\n{result.refusal}; {result.validation}")
    assert not result.accepted
    assert result.refusal.startswith("yaw explains ")
    assert result.refusal.endswith(" % of held-out motion (needs 60 %)")
    assert (
        result.validation["yaw"] < 0.6 <= min(result.validation["surge"], result.validation["sway"])
    )


def test_explained_motion_is_one_for_the_measured_poses_and_zero_for_their_straight_line() -> None:
    t = np.arange(50) * DT_S
    meas = np.stack([np.sin(t), 0.5 * t + np.cos(2 * t), 0.1 * t**2], axis=-1)[None]
    mask = np.ones((1, 50), dtype=bool)
    assert explained_motion(meas, meas, mask) == pytest.approx({"surge": 1, "sway": 1, "yaw": 1})
    line = np.stack([np.polyval(np.polyfit(t, meas[0, :, i], 1), t) for i in range(3)], axis=-1)
    assert explained_motion(line[None], meas, mask) == pytest.approx(
        {"surge": 0, "sway": 0, "yaw": 0}, abs=1e-9
    )


def test_the_governor_lowers_the_amplitude_near_a_bound_and_raises_it_far_below() -> None:
    limits = ExcitationLimits()
    governor = AmplitudeGovernor(limits)
    for k in range(10):  # 0.9 s at 0.9 of the surge bound, 0.1 of the others
        scale = governor.update(0.1 * k, np.array([0.9, 0.1, 0.1]))
    start = limits.initial_scale
    assert scale[0] == pytest.approx(start * np.exp(-0.9 / limits.down_s), rel=1e-9)
    assert scale[1] == pytest.approx(start * np.exp(0.9 / limits.up_s), rel=1e-9)
    for k in range(10, 50):  # held at the bound: down to the floor, no lower
        scale = governor.update(0.1 * k, np.array([1.0, 0.1, 0.1]))
    assert scale[0] == limits.min_scale
    # Far below again: the peak held decays first (1.0 -> 0.3 takes 8 s x ln(1 / 0.3) =
    # 9.6 s), then the scale climbs to the most, never beyond.
    for k in range(50, 140):
        scale = governor.update(0.1 * k, np.array([0.1, 0.1, 0.1]))
    assert scale[0] == limits.min_scale
    for k in range(140, 900):
        scale = governor.update(0.1 * k, np.array([0.1, 0.1, 0.1]))
    assert scale.tolist() == [limits.max_scale] * 3


@pytest.mark.slow
def test_a_light_underdamped_vehicle_is_excited_to_the_end_within_its_bounds() -> None:
    """The vehicle the old programme overspeeded within 4 s (light, little damping: 8 kg,
    0.1 kg m^2, a fifth of the damping): flown the full 120 s, its speed, yaw rate and
    distance stay at or inside the bounds, the amplitude is governed down on it (and up on the
    heavier light_yaw vehicle), and the log identifies it."""
    base = _calm("light_yaw.yaml")
    light = replace(base, mass_kg=8.0, inertia_z_kg_m2=0.1, X_uu=-28.0, Y_vv=-43.0, N_rr=-0.3,
                    X_u=-1.0, Y_v=-1.0, N_r=-0.5)  # fmt: skip
    limits = ExcitationLimits()
    log, programme, nu = _fly(light)
    speed = np.hypot(nu[:, 0], nu[:, 1])
    yaw_rate = np.abs(nu[:, 2]).max()
    print(f"\nlight: max speed {speed.max():.2f} m/s, yaw rate {yaw_rate:.2f} rad/s, distance "
          f"{programme.max_distance_m:.2f} m, scale {programme.governor.scale}")  # fmt: skip
    assert not programme.done and len(log.time_s) == 1200  # flown to its last step
    # The brake holds the speed at its bound (0.51 m/s measured), far from the stop at 1.5 x.
    assert speed.max() <= 1.05 * limits.max_speed_m_s
    assert np.abs(nu[:, 2]).max() <= limits.max_yaw_rate_rad_s
    assert programme.max_distance_m <= 0.5 * limits.max_distance_m
    _, heavy, _ = _fly(base)
    assert np.all(programme.governor.scale < heavy.governor.scale)
    result = fit(
        log, _geometry(light), KnownRigidBody(light.mass_kg, light.cg_body_m), pos_std_m=0.001
    )
    assert result.accepted, result.refusal
    for name in ("m_x", "m_y", "I_z"):
        assert result.value(name) == pytest.approx(_truth_values(light)[name], rel=0.01)


def test_identification_log_is_the_programme_flown() -> None:
    """The in-process helper the other tests use flies this same programme: its first forces
    are the programme's at rest (the multisine at the initial scale, no hold)."""
    truth = _calm("light_yaw.yaml")
    log = identification_log(truth, _geometry(truth), limits=ExcitationLimits(duration_s=1.0))
    programme = ExcitationProgramme(ExcitationLimits(duration_s=1.0), _geometry(truth), np.zeros(3),
                                    truth.mass_kg, truth.inertia_z_kg_m2)  # fmt: skip
    np.testing.assert_allclose(log.forces_n[0], programme.step(0.0, np.zeros(3), np.zeros(3)))
