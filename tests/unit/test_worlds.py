"""Foreign worlds: the SITL's own thrusters and hydrodynamics of another form than the fit's,
against their data, closed forms and the shipped world files."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from rov_companion.control.thrusters import ThrustCurve
from rov_companion.lab.in_process import WorldActuators
from sitl.config import ConfigError, build_config, load_config
from sitl.current import CurrentParams
from sitl.dynamics import DATA_DIR, ThrusterModel, ThrusterModelConfig, TruthParams, TruthPlant

REPO = Path(__file__).resolve().parents[2]
WORLDS = REPO / "configs" / "worlds"
FOREIGN_WORLDS = ("t200_12v", "sim_thrusters", "bluff_body", "foreign")
# Where the SITL's default thrusters are the controller's curve to 1e-9 N [us] (the paper's
# circle asks for about 1530-1650 us).
INNER_US = (1200, 1800)
STILL_WATER = CurrentParams(
    speed_min_m_s=0.0, speed_max_m_s=0.0, speed_initial_m_s=0.0, noise_variance=0.0
)


def _points(name: str) -> np.ndarray:
    """The (pwm_us, thrust_n) rows of a shipped curve file, read with numpy here."""
    lines = [x for x in (DATA_DIR / f"{name}.csv").read_text().splitlines() if x[:1] != "#"]
    header = lines[0].split(",")
    rows = np.array([[float(c) for c in x.split(",")] for x in lines[1:]])
    return rows[:, [header.index("pwm_us"), header.index("thrust_n")]]


def _model(**kwargs: object) -> ThrusterModel:
    return ThrusterModel(ThrusterModelConfig(**kwargs))  # type: ignore[arg-type]


# ---------------------------------------------------------------------- thrusters
@pytest.mark.parametrize("name", ["t200_16v", "t200_12v_scaled", "quadratic_40n"])
def test_each_curve_passes_through_its_data_points(name: str) -> None:
    model = _model(curve=name)
    for pwm, thrust in _points(name):
        # Monotone cubic interpolation is exact at the knots (to rounding, 1e-9 N).
        assert model.thrust_n(0, pwm) == pytest.approx(thrust, abs=1e-9)


def test_the_default_thrusters_are_the_controllers_curve_away_from_its_ends() -> None:
    # Two implementations of the same data: identical between 1200 and 1800 us (the paper's
    # circle asks for a few newtons, about 1530-1650 us); in the end intervals the end slopes
    # differ, measured 0.167 N at most (at 1867 us).
    model = _model()
    controller = ThrustCurve.t200_16v()
    pwm = np.arange(1100, 1901)
    diff = np.array([model.thrust_n(0, p) for p in pwm]) - controller.thrust_n(pwm)
    inner = (pwm >= INNER_US[0]) & (pwm <= INNER_US[1])
    assert np.max(np.abs(diff[inner])) < 1e-9
    assert np.max(np.abs(diff)) < 0.2


def test_the_12v_curve_has_the_12v_sheets_extremes_and_dead_band() -> None:
    # Blue Robotics' 12 V sheet: 36.4 N forward, 28.6 N reverse, dead band 1464-1536 us.
    model = _model(curve="t200_12v_scaled")
    assert model.thrust_n(0, 1900) == pytest.approx(36.4, abs=0.01)
    assert model.thrust_n(0, 1100) == pytest.approx(-28.6, abs=0.01)
    assert all(model.thrust_n(0, p) == 0.0 for p in range(1464, 1537))
    assert model.thrust_n(0, 1545) > 0.0 > model.thrust_n(0, 1455)


def test_the_simulator_curve_is_40_n_times_s_abs_s() -> None:
    model = _model(curve="quadratic_40n")
    for pwm in np.linspace(1100, 1900, 173):
        s = (pwm - 1500.0) / 400.0
        # Interpolated between points 25 us apart: within 35 mN of the closed form (measured
        # 30 mN at most, at 1489 us, where s |s| changes its curvature).
        assert model.thrust_n(0, pwm) == pytest.approx(40.0 * s * abs(s), abs=0.035)


def test_dead_band_and_reverse_ratio_act_per_thruster() -> None:
    model = _model(dead_band_us=30.0, reverse_ratio=(1.0, 0.8, 1.0, 1.0))
    # Within 30 us of neutral no thrust, although the 16 V data gives 0.39 N at 1532 us,
    assert model.thrust_n(0, 1530) == 0.0 and model.thrust_n(0, 1470) == 0.0
    assert model.thrust_n(0, 1532) == pytest.approx(0.39, abs=1e-9)
    # and the reverse factor scales only thruster 2's reverse thrust.
    assert model.thrust_n(1, 1300) == pytest.approx(0.8 * -14.12, abs=1e-9)
    assert model.thrust_n(0, 1300) == pytest.approx(-14.12, abs=1e-9)
    assert model.thrust_n(1, 1700) == pytest.approx(17.85, abs=1e-9)


def test_in_process_the_world_thrusters_get_the_pulses_the_controller_sends() -> None:
    commanded = np.array([5.0, -5.0, 30.0, -30.0])
    assert WorldActuators(None).forces_n(commanded) is commanded
    same = WorldActuators(ThrusterModelConfig()).forces_n(commanded)
    # The controller's curve and the world's are one here: only the 1 us rounding differs
    # (the 16 V curve's steepest slope is 0.18 N/us, so half a microsecond is < 0.1 N).
    assert same == pytest.approx(commanded, abs=0.1)
    weak = WorldActuators(ThrusterModelConfig(curve="t200_12v_scaled")).forces_n(commanded)
    # At 12 V forward thrust is 36.4 / 51.48 and reverse 28.6 / 39.91 of the 16 V curve's.
    assert weak[[0, 2]] == pytest.approx(commanded[[0, 2]] * 36.4 / 51.48, rel=0.03)
    assert weak[[1, 3]] == pytest.approx(commanded[[1, 3]] * 28.6 / 39.91, rel=0.03)


# ---------------------------------------------------------------------- hydrodynamics
COUPLED = TruthParams(
    cg_body_m=(0.02, 0.01),
    Y_rdot=-0.6,
    Y_r=-0.5,
    N_v=-0.3,
    drag_coefficients=(1.2, 1.1),
    drag_areas_m2=(0.146, 0.116),
    centre_of_pressure_x_m=-0.04,
    water_density_kg_m3=1025.0,
    X_uu=-20.0,
    current=STILL_WATER,
)


def _mass_matrix(p: TruthParams) -> np.ndarray:
    m, (xg, yg) = p.mass_kg, p.cg_body_m
    M_RB = np.array([[m, 0.0, -m * yg], [0.0, m, m * xg], [-m * yg, m * xg, p.inertia_z_kg_m2]])
    M_A = -np.array([[p.X_udot, 0, 0], [0, p.Y_vdot, p.Y_rdot], [0, p.Y_rdot, p.N_rdot]])
    return M_RB + M_A


def test_the_body_accelerates_as_fossens_matrices_say() -> None:
    # Reference: M nu_dot = -C_RB(nu) nu - C_A(nu) nu - D(nu) nu in matrix form (Fossen 2011,
    # eq. 6.43, 6.51 in 3 DOF), drag 1/2 rho C_d A |nu| nu with the sway part at x_cp.
    p = COUPLED
    u, v, r = nu = np.array([0.3, -0.2, 0.15])
    m, (xg, yg) = p.mass_kg, p.cg_body_m
    C_RB = np.array(
        [
            [0.0, 0.0, -m * (xg * r + v)],
            [0.0, 0.0, -m * (yg * r - u)],
            [m * (xg * r + v), m * (yg * r - u), 0.0],
        ]
    )
    a1, a2 = -p.X_udot * u, -p.Y_vdot * v - p.Y_rdot * r
    C_A = np.array([[0.0, 0.0, -a2], [0.0, 0.0, a1], [a2, -a1, 0.0]])
    D = -np.array(
        [
            [p.X_u + p.X_uu * abs(u), 0.0, 0.0],
            [0.0, p.Y_v + p.Y_vv * abs(v), p.Y_r],
            [0.0, p.N_v, p.N_r + p.N_rr * abs(r)],
        ]
    )
    half_rho_speed = 0.5 * p.water_density_kg_m3 * math.hypot(u, v)
    drag_x = half_rho_speed * p.drag_coefficients[0] * p.drag_areas_m2[0] * u
    drag_y = half_rho_speed * p.drag_coefficients[1] * p.drag_areas_m2[1] * v
    drag = np.array([drag_x, drag_y, p.centre_of_pressure_x_m * drag_y])
    nu_dot = np.linalg.solve(_mass_matrix(p), -(C_RB + C_A + D) @ nu - drag)
    # At yaw 0: eta_ddot = nu_dot + r (-v, u, 0).
    expected = nu_dot + r * np.array([-v, u, 0.0])
    plant = TruthPlant(p, eta0=np.zeros(3), nu0=nu)
    assert plant.eta_ddot(np.zeros(4)) == pytest.approx(expected, abs=1e-12)


def test_kinetic_energy_is_kept_with_off_diagonal_added_mass_and_no_damping() -> None:
    # C_RB and C_A skew-symmetric: no work, so 1/2 nu^T M nu stays (RK4 at 10 ms: 1e-8 rel).
    p = dataclasses.replace(
        COUPLED, X_u=0.0, Y_v=0.0, N_r=0.0, X_uu=0.0, Y_r=0.0, N_v=0.0, drag_coefficients=(0, 0)
    )
    plant = TruthPlant(p, eta0=np.zeros(3), nu0=np.array([0.4, -0.3, 0.5]))
    M = _mass_matrix(p)
    energy0 = 0.5 * plant.state().nu @ M @ plant.state().nu
    for _ in range(200):
        nu = plant.step(np.zeros(4), 0.1).nu
    assert 0.5 * nu @ M @ nu == pytest.approx(energy0, rel=1e-8)


def test_bluff_body_drag_gives_the_terminal_speed_of_the_closed_form() -> None:
    # Pure drag in surge: F = 1/2 rho C_d A u^2 -> u = sqrt(2 F / (rho C_d A)).
    p = TruthParams(
        cg_body_m=(0.0, 0.0), X_u=0.0, drag_coefficients=(1.2, 1.2),
        drag_areas_m2=(0.146, 0.116), current=STILL_WATER,
    )  # fmt: skip
    force_n = 20.0
    plant = TruthPlant(p, eta0=np.zeros(3))
    thrust = force_n / (4.0 * math.cos(math.pi / 4)) * np.array([1.0, 1.0, -1.0, -1.0])
    for _ in range(600):
        plant.step(thrust, 0.1)
    expected = math.sqrt(2.0 * force_n / (1000.0 * 1.2 * 0.146))
    assert plant.state().nu[0] == pytest.approx(expected, rel=1e-4)


def test_sway_alone_turns_the_vehicle_through_the_centre_of_pressure() -> None:
    # Nothing but the side drag behind the origin: a sway to starboard (v > 0) meets drag to
    # port acting behind the origin, a moment that turns the bow to starboard (r_dot > 0).
    p = TruthParams(
        cg_body_m=(0.0, 0.0), Y_v=0.0, drag_coefficients=(0.0, 1.2), drag_areas_m2=(0.0, 0.116),
        centre_of_pressure_x_m=-0.04, current=STILL_WATER,
    )  # fmt: skip
    plant = TruthPlant(p, eta0=np.zeros(3), nu0=np.array([0.0, 0.3, 0.0]))
    assert plant.eta_ddot(np.zeros(4))[2] > 0.0


# ---------------------------------------------------------------------- configuration
def test_world_keys_are_strict_and_name_their_path(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"^world\.thruster_model\.curv: unknown key"):
        build_config({"world": {"thruster_model": {"curv": "t200_16v"}}})
    with pytest.raises(ConfigError, match=r"^world\.thruster_model\.curve: cannot read"):
        build_config({"world": {"thruster_model": {"curve": "t200_48v"}}})
    with pytest.raises(ConfigError, match=r"^world\.thruster_model\.reverse_ratio: expected 4"):
        build_config({"world": {"thruster_model": {"reverse_ratio": [0.8, 0.8]}}})
    with pytest.raises(ConfigError, match=r"^world\.thruster_model\.dead_band_us: must be in"):
        build_config({"world": {"thruster_model": {"dead_band_us": -1.0}}})
    with pytest.raises(ConfigError, match=r"^world\.vehicle\.Y_rdot: the added mass must be"):
        build_config({"world": {"vehicle": {"Y_rdot": -4.0}}})
    with pytest.raises(ConfigError, match=r"^world\.vehicle\.drag_areas_m2: expected a list of"):
        build_config({"world": {"vehicle": {"drag_areas_m2": [0.1]}}})
    bad = tmp_path / "bad.csv"
    bad.write_text("pwm_us,thrust_n\n1100,-1\n1500,0\n1400,1\n")
    with pytest.raises(ConfigError, match=r"^world\.thruster_model\.curve: .*PWM must increase"):
        build_config({"world": {"thruster_model": {"curve": str(bad)}}})


def test_a_relative_curve_file_is_read_beside_the_sitl_file(tmp_path: Path) -> None:
    (tmp_path / "mine.csv").write_text("pwm_us,thrust_n\n1100,-10\n1500,0\n1900,10\n")
    (tmp_path / "world.yaml").write_text("world:\n  thruster_model:\n    curve: mine.csv\n")
    config = load_config(tmp_path / "world.yaml")
    assert config.world.thruster_model is not None
    assert ThrusterModel(config.world.thruster_model).thrust_n(0, 1900) == 10.0


@pytest.mark.parametrize("name", FOREIGN_WORLDS)
def test_each_foreign_world_loads_and_differs_from_the_controllers_image(name: str) -> None:
    world = load_config(WORLDS / f"{name}.yaml").world
    v = world.vehicle
    thrusters_differ = world.thruster_model is not None
    hydro_differs = any(v.drag_coefficients) and v.Y_rdot != 0.0 and v.centre_of_pressure_x_m
    assert thrusters_differ or hydro_differs
    if name == "foreign":
        assert thrusters_differ and hydro_differs
        assert v.thruster_time_constant_s > 0.0 and len(set(v.thruster_efficiency)) > 1
        assert world.thruster_model is not None and world.thruster_model.dead_band_us > 0.0


# ---------------------------------------------------------------------- outside the fitted form
@pytest.mark.slow
@pytest.mark.parametrize("name", ["bluerov2", *FOREIGN_WORLDS])
def test_the_fit_explains_each_foreign_worlds_held_out_motion(name: str) -> None:
    """The identification programme flown in process (still water, the world's thrusters),
    fitted with the BlueROV2 file's rigid body as known. On `bluerov2` (hydrodynamics of the
    fitted form, the controller's thrust curve) the fit is exact; on each foreign world the
    per-commanded-newton model with lag, dead band, coupling and current explains the
    held-out motion. Measured when written: m_x 25.2 / 32.4 / 19.5 / 29.9 kg per commanded
    newton (truth 19.86 kg true), position residual 1.9 / 10.5 / 6.6 / 7.7 mm (t200_12v,
    sim_thrusters, bluff_body, foreign), every axis over 60 % of the held-out motion; the fit
    before issue 25 had 3.9 / 17.2 / 138.5 / 120.4 mm and m_x up to 195.5 kg."""
    from rov_companion.control.identify import KnownRigidBody, fit
    from rov_companion.lab.in_process import identification_log
    from rov_companion.lab.scenario import load_vehicle

    vehicle = load_vehicle(REPO / "configs" / "vehicles" / "bluerov2.yaml")
    world = load_config(WORLDS / f"{name}.yaml").world
    truth = dataclasses.replace(world.truth_params(), current=STILL_WATER)
    log = identification_log(truth, vehicle.geometry, seed=1, thrusters=world.thruster_model)
    rb = vehicle.rigid_body
    with np.errstate(all="ignore"):  # the optimiser's trial points overflow on these worlds
        result = fit(
            log, vehicle.geometry, KnownRigidBody(rb.mass_kg, rb.cg_body_m), pos_std_m=0.01
        )
    m_x_truth = truth.mass_kg - truth.X_udot
    error = result.value("m_x") / m_x_truth - 1.0
    print(f"\n{name}: m_x {result.value('m_x'):.2f} kg (truth {m_x_truth:.2f}), residual "
          f"{result.pos_residual_rms_m * 1e3:.2f} mm, held-out {result.validation_text()}, "
          f"{result.refusal or 'accepted'}")  # fmt: skip
    assert result.accepted, result.refusal
    assert min(result.validation.values()) >= 0.6
    if name == "bluerov2":
        assert abs(error) < 1e-3 and result.pos_residual_rms_m < 1e-4
    else:
        assert result.pos_residual_rms_m < 0.02
