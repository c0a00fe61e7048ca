"""Nominal model identities (eq. 3-6) and a cross-check against the independent truth model."""

import numpy as np
import pytest

from rov_companion.control.model import HorizontalModel, RigidBodyParams, ThrusterGeometry
from sitl.current import CurrentParams
from sitl.dynamics import TruthParams, TruthPlant

MODEL = HorizontalModel(RigidBodyParams(), ThrusterGeometry())
YAWS = np.linspace(-np.pi, np.pi, 13)


def test_B_h_matches_the_paper_closed_form() -> None:
    L, W = 0.145, 0.1
    expected = (np.sqrt(0.5)) * np.array(
        [[1, 1, -1, -1], [-1, 1, 1, -1], [-(L + W), L + W, -(L + W), L + W]]
    )
    np.testing.assert_allclose(MODEL.B_h, expected, atol=1e-12)
    assert np.linalg.matrix_rank(MODEL.B_h) == 3


@pytest.mark.parametrize("yaw", YAWS)
def test_B_eta_times_its_pseudo_inverse_is_identity(yaw: float) -> None:
    np.testing.assert_allclose(MODEL.B_eta(yaw) @ MODEL.B_eta_pinv(yaw), np.eye(3), atol=1e-12)
    np.testing.assert_allclose(MODEL.B_eta_pinv(yaw), np.linalg.pinv(MODEL.B_eta(yaw)), atol=1e-12)


@pytest.mark.parametrize("yaw", YAWS)
def test_M_eta_is_symmetric_positive_definite_with_I_z_corner(yaw: float) -> None:
    M = MODEL.M_eta(yaw)
    np.testing.assert_allclose(M, M.T, atol=1e-12)
    assert np.min(np.linalg.eigvalsh(M)) > 0.0
    assert M[2, 2] == pytest.approx(2.0, abs=1e-12)


def test_B_eta_rows_are_cos_and_sin_of_gamma_plus_psi() -> None:
    g = np.array(ThrusterGeometry().angles_rad)
    for yaw in YAWS:
        B = MODEL.B_eta(yaw)
        np.testing.assert_allclose(B[0], np.cos(g + yaw), atol=1e-12)
        np.testing.assert_allclose(B[1], np.sin(g + yaw), atol=1e-12)


def test_pinv_identity_of_the_notes() -> None:
    """(M^-1 B)^+ = B^+ M for full-row-rank B and invertible M."""
    for yaw in YAWS:
        M, B = MODEL.M_eta(yaw), MODEL.B_eta(yaw)
        np.testing.assert_allclose(
            np.linalg.pinv(np.linalg.solve(M, B)), np.linalg.pinv(B) @ M, atol=1e-10
        )


def test_eq6_agrees_with_the_truth_model_without_hydrodynamics() -> None:
    """With no added mass, damping or current the truth model is the rigid body of eq. 4:
    its earth-frame acceleration must equal eq. 6's known part, for any state and thrust."""
    rigid = TruthParams(
        X_udot=0.0,
        Y_vdot=0.0,
        N_rdot=0.0,
        X_u=0.0,
        Y_v=0.0,
        N_r=0.0,
        current=CurrentParams(speed_min_m_s=0.0, speed_max_m_s=0.0, speed_initial_m_s=0.0),
    )
    rng = np.random.default_rng(3)
    for _ in range(20):
        eta0 = rng.uniform(-2, 2, 3)
        nu0 = rng.uniform(-0.5, 0.5, 3)
        thrust = rng.uniform(-40, 50, 4)
        plant = TruthPlant(rigid, eta0, nu0)
        truth = plant.state()
        expected = MODEL.known_acceleration(float(eta0[2]), truth.eta_dot, thrust)
        np.testing.assert_allclose(plant.eta_ddot(thrust), expected, rtol=1e-10, atol=1e-10)


def test_known_acceleration_equals_the_earth_frame_matrices_of_eq_6() -> None:
    """The body-frame evaluation against -M_eta^-1 C_eta eta_dot + M_eta^-1 B_eta F."""
    rng = np.random.default_rng(5)
    for _ in range(50):
        yaw = float(rng.uniform(-4.0, 4.0))
        eta_dot = rng.normal(0.0, 1.0, 3)
        forces = rng.uniform(-40.0, 50.0, 4)
        M_inv = np.linalg.inv(MODEL.M_eta(yaw))
        expected = -M_inv @ MODEL.C_eta(yaw, eta_dot) @ eta_dot + M_inv @ MODEL.B_eta(yaw) @ forces
        np.testing.assert_allclose(
            MODEL.known_acceleration(yaw, eta_dot, forces), expected, rtol=1e-12, atol=1e-12
        )


@pytest.mark.parametrize(
    "rigid_body",
    [
        RigidBodyParams(),
        RigidBodyParams(
            mass_kg=13.5, inertia_z_kg_m2=0.37, cg_body_m=(0.02, -0.01), added_mass=(6.4, 7.1, 0.2)
        ),
    ],
)
def test_fbl_forces_equal_the_earth_frame_matrices_of_eq_11(rigid_body: RigidBodyParams) -> None:
    """The body-frame evaluation against B_eta^+ (C_eta eta_dot + M_eta a), with the centre of
    gravity off the origin and added mass too."""
    model = HorizontalModel(rigid_body, ThrusterGeometry())
    rng = np.random.default_rng(6)
    for _ in range(50):
        yaw = float(rng.uniform(-4.0, 4.0))
        eta_dot = rng.normal(0.0, 1.0, 3)
        accel = rng.normal(0.0, 0.5, 3)
        wrench = model.C_eta(yaw, eta_dot) @ eta_dot + model.M_eta(yaw) @ accel
        expected = model.B_eta_pinv(yaw) @ wrench
        np.testing.assert_allclose(
            model.fbl_forces(yaw, eta_dot, accel), expected, rtol=1e-12, atol=1e-12
        )
