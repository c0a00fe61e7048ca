"""Truth dynamics against closed forms, the thruster wiring, and what the sensors report."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.config import SitlConfig, WorldConfig
from sitl.current import CurrentParams
from sitl.dynamics import TruthParams, TruthPlant
from sitl.sensors import NavMeasurement, SensorNoise, Sensors, wrap_pi
from sitl.vehicle import Simulator

STILL_WATER = CurrentParams(
    speed_min_m_s=0.0, speed_max_m_s=0.0, speed_initial_m_s=0.0, noise_variance=0.0
)
# The paper's vehicle with the CG at the origin, so the axes decouple for the closed forms.
CENTRED = TruthParams(cg_body_m=(0.0, 0.0), current=STILL_WATER)


def run(plant: TruthPlant, thrust_n: np.ndarray, duration_s: float, dt_s: float = 0.1) -> None:
    for _ in range(round(duration_s / dt_s)):
        plant.step(thrust_n, dt_s)


# ---------------------------------------------------------------------- free decay
@pytest.mark.parametrize(
    ("axis", "mass", "damping"),
    [
        (0, CENTRED.mass_kg - CENTRED.X_udot, CENTRED.X_u),
        (1, CENTRED.mass_kg - CENTRED.Y_vdot, CENTRED.Y_v),
        (2, CENTRED.inertia_z_kg_m2 - CENTRED.N_rdot, CENTRED.N_r),
    ],
)
def test_velocity_decays_at_the_damping_rate(axis: int, mass: float, damping: float) -> None:
    nu0 = np.zeros(3)
    nu0[axis] = 0.4
    plant = TruthPlant(CENTRED, eta0=np.zeros(3), nu0=nu0)
    for k in range(1, 31):
        state = plant.step(np.zeros(4), 0.1)
        expected = 0.4 * math.exp(damping / mass * 0.1 * k)
        # RK4 at 10 ms on a 1.8 s time constant: relative error ~1e-10.
        assert state.nu[axis] == pytest.approx(expected, rel=1e-7)
        assert np.delete(state.nu, axis) == pytest.approx(np.zeros(2), abs=1e-12)


def test_kinetic_energy_never_grows_without_thrust_or_current() -> None:
    params = dataclasses.replace(TruthParams(), current=STILL_WATER)
    plant = TruthPlant(params, eta0=np.zeros(3), nu0=np.array([0.5, -0.3, 0.4]))
    m = params.mass_kg
    xg, yg = params.cg_body_m
    M = np.array([[m, 0, -m * yg], [0, m, m * xg], [-m * yg, m * xg, params.inertia_z_kg_m2]])
    M = M + np.diag([-params.X_udot, -params.Y_vdot, -params.N_rdot])
    energies = []
    for _ in range(100):
        nu = plant.step(np.zeros(4), 0.1).nu
        energies.append(0.5 * nu @ M @ nu)
    assert np.all(np.diff(energies) <= 1e-12)
    # Slowest mode: surge, time constant 12.9 / 7.2 = 1.8 s; energy falls as exp(-2 t / 1.8).
    assert energies[-1] < 1e-4 * energies[0]


# ---------------------------------------------------------------------- steady speed
def surge_thrust(force_n: float) -> np.ndarray:
    """Per-thruster forces giving a pure surge force with the paper's geometry."""
    return force_n / (4.0 * math.cos(math.pi / 4)) * np.array([1.0, 1.0, -1.0, -1.0])


@pytest.mark.parametrize(
    "params", [CENTRED, dataclasses.replace(TruthParams(), current=STILL_WATER)]
)
def test_constant_surge_thrust_gives_the_steady_speed_x_u_u_equals_f(params: TruthParams) -> None:
    force_n = 10.0
    plant = TruthPlant(params, eta0=np.zeros(3))
    run(plant, surge_thrust(force_n), duration_s=40.0)
    state = plant.state()
    # X_u u + F = 0 once accelerations have died out (time constant 1.8 s, 40 s run).
    assert state.nu[0] == pytest.approx(force_n / -params.X_u, rel=1e-6)
    assert state.nu[1:] == pytest.approx(np.zeros(2), abs=1e-6)


def test_quadratic_damping_steady_speed_solves_the_quadratic() -> None:
    params = dataclasses.replace(CENTRED, X_uu=-141.0)
    force_n = 20.0
    plant = TruthPlant(params, eta0=np.zeros(3))
    run(plant, surge_thrust(force_n), duration_s=30.0)
    # -(X_u + X_uu |u|) u = F  ->  -X_uu u^2 - X_u u - F = 0
    a, b, c = -params.X_uu, -params.X_u, -force_n
    expected = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
    assert plant.state().nu[0] == pytest.approx(expected, rel=1e-6)


def test_thruster_lag_is_first_order() -> None:
    params = dataclasses.replace(CENTRED, thruster_time_constant_s=0.2)
    plant = TruthPlant(params, eta0=np.zeros(3))
    command = np.array([10.0, -5.0, 0.0, 2.0])
    state = plant.step(command, 0.2)
    assert state.thrust_applied_n == pytest.approx(command * (1 - math.exp(-1.0)), rel=1e-7)


# ---------------------------------------------------------------------- current
@pytest.mark.parametrize("direction_rad", [0.0, math.pi / 2])
def test_pure_current_drifts_the_vehicle_at_the_current_velocity(direction_rad: float) -> None:
    speed = 0.1
    current = CurrentParams(
        speed_min_m_s=speed,
        speed_max_m_s=speed,
        speed_initial_m_s=speed,
        noise_variance=0.0,
        direction_rad=direction_rad,
    )
    params = dataclasses.replace(CENTRED, current=current)
    plant = TruthPlant(params, eta0=np.zeros(3))
    duration_s = 30.0
    run(plant, np.zeros(4), duration_s)
    state = plant.state()
    axis = 0 if direction_rad == 0.0 else 1
    mass = params.mass_kg - (params.X_udot if axis == 0 else params.Y_vdot)
    tau_s = mass / -(params.X_u if axis == 0 else params.Y_v)
    # From rest the relative velocity decays with tau: x(t) = V (t - tau (1 - exp(-t / tau))).
    drift_m = speed * (duration_s - tau_s * (1.0 - math.exp(-duration_s / tau_s)))
    assert state.eta[axis] == pytest.approx(drift_m, rel=1e-6)
    assert state.eta_dot[:2] == pytest.approx(current.speed_max_m_s * np.array(
        [math.cos(direction_rad), math.sin(direction_rad)]), abs=1e-6)  # fmt: skip
    assert state.eta[2] == pytest.approx(0.0, abs=1e-9)


def test_oblique_current_is_reached_despite_the_munk_moment() -> None:
    current = CurrentParams(
        speed_min_m_s=0.1, speed_max_m_s=0.1, speed_initial_m_s=0.1, noise_variance=0.0,
        direction_rad=math.pi / 4,
    )  # fmt: skip
    plant = TruthPlant(dataclasses.replace(TruthParams(), current=current), eta0=np.zeros(3))
    run(plant, np.zeros(4), 60.0)
    state = plant.state()
    expected = 0.1 * np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)])
    assert state.eta_dot[:2] == pytest.approx(expected, abs=1e-4)
    assert state.current_earth_m_s == pytest.approx(expected, abs=1e-12)


# ---------------------------------------------------------------------- integration accuracy
def final_state(substep_s: float, quadratic: bool) -> np.ndarray:
    """State after 10 s of varying thrust in the paper's current (seeded)."""
    params = TruthParams(substep_s=substep_s)
    if quadratic:
        params = dataclasses.replace(params, X_uu=-141.0, Y_vv=-217.0, N_rr=-1.5)
    plant = TruthPlant(params, eta0=np.array([0.2, -0.5, math.pi / 18]), seed=3)
    for k in range(100):
        t = 0.1 * k
        thrust = np.array([20 * math.sin(t), 15 * math.cos(0.7 * t), -10.0, 5 * math.sin(2 * t)])
        plant.step(thrust, 0.1)
    s = plant.state()
    return np.concatenate([s.eta, s.nu])


@pytest.mark.parametrize(("quadratic", "tolerance"), [(False, 1e-9), (True, 1e-6)])
def test_rk4_step_halving_changes_the_result_by_less_than_the_tolerance(
    quadratic: bool, tolerance: float
) -> None:
    # Measured: 1.3e-10 (linear damping), 4.8e-8 (quadratic: |u| u is not smooth at u = 0,
    # which costs RK4 its fourth order locally).
    difference = final_state(0.01, quadratic) - final_state(0.005, quadratic)
    assert np.max(np.abs(difference)) < tolerance


def test_rk4_error_falls_with_the_fourth_power_of_the_step() -> None:
    reference = final_state(0.003125, quadratic=False)
    errors = [np.max(np.abs(final_state(h, False) - reference)) for h in (0.1, 0.05, 0.025)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    # 2^4 = 16 for a fourth-order method (measured 15.9 and 16.0).
    assert all(14.0 < r < 18.0 for r in ratios), ratios


# ---------------------------------------------------------------------- thrusters and wiring
def simulator(**autopilot_params: float) -> Simulator:
    config = SitlConfig(
        world=WorldConfig(
            vehicle=TruthParams(current=STILL_WATER), initial_pos_ned_m=(0.0, 0.0),
            initial_yaw_rad=0.0,
        ),
    )  # fmt: skip
    config = dataclasses.replace(
        config,
        autopilot=dataclasses.replace(config.autopilot, params=autopilot_params),
    )
    sim = Simulator(config)
    sim.start()
    return sim


def test_output_pulses_become_paper_thruster_forces_through_the_wiring() -> None:
    sim = simulator()
    thrust = sim.thrust_from_outputs((1700, 1500, 1300, 0, *([0] * 12)))
    # Output 1 -> thruster 1, output 3 -> thruster 4, all reversed; no pulse gives no force.
    # 17.85 N at 1700 us and -14.12 N at 1300 us: points of Blue Robotics' T200 16 V data.
    assert thrust == pytest.approx([-17.85, 0.0, 0.0, 14.12], abs=1e-9)
    assert sim.thrust_from_outputs((0,) * 16) == pytest.approx(np.zeros(4))


def override(sim: Simulator, channels: dict[int, int]) -> None:
    codec = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    values = [65535] * 8 + [0] * 10
    for ch, pwm in channels.items():
        values[ch - 1] = pwm
    frame = mavlink.MAVLink_rc_channels_override_message(1, 1, *values).pack(codec)
    msg = mavlink.MAVLink(None).parse_buffer(frame)[0]
    sim.receive(msg, mavlink2=True)


def arm(sim: Simulator) -> None:
    codec = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(codec)
    sim.receive(mavlink.MAVLink(None).parse_buffer(frame)[0], mavlink2=True)
    assert sim.autopilot.armed


@pytest.mark.parametrize(
    ("channel", "axis"),
    [(5, 0), (6, 1), (4, 2)],  # forward -> surge u, lateral -> sway v, yaw -> r
)
def test_ardusub_pilot_axes_move_the_paper_vehicle_the_right_way(channel: int, axis: int) -> None:
    """Derivation check of the default wiring: ArduSub's own mixer, through outputs 1..4 and
    the mapping to the paper's thrusters, must push the truth model along the pilot axis."""
    sim = simulator()
    arm(sim)
    for _ in range(10):
        override(sim, {channel: 1700})
        sim.step(0.1)
    nu = sim.truth().nu
    assert nu[axis] > 0.05
    others = np.delete(nu, axis)
    assert np.all(np.abs(others) < 0.1 * nu[axis]), nu


def test_passthrough_thrusters_without_pulse_give_no_force_while_armed() -> None:
    sim = simulator(SERVO1_FUNCTION=59, SERVO2_FUNCTION=60, SERVO3_FUNCTION=61, SERVO4_FUNCTION=62)
    arm(sim)
    sim.step(0.1)
    assert sim.autopilot.servo_outputs_us(sim.time_us)[:4] == (0, 0, 0, 0)
    assert sim.truth().thrust_applied_n == pytest.approx(np.zeros(4))


# ---------------------------------------------------------------------- sensors
def test_sensor_noise_has_the_configured_spread_and_leaves_the_truth_alone() -> None:
    noise = SensorNoise(pos_m=0.05, vel_m_s=0.02, yaw_rad=0.01, yaw_rate_rad_s=0.005)
    sensors = Sensors(noise, np.random.default_rng(1), depth_m=3.0)
    plant = TruthPlant(CENTRED, eta0=np.array([1.0, 2.0, 0.5]))
    truth = plant.state()
    samples: list[NavMeasurement] = [sensors.measure(truth) for _ in range(4000)]
    x = np.array([s.pos_ned_m[0] for s in samples])
    yaw = np.array([s.yaw_rad for s in samples])
    vel = np.array([s.vel_ned_m_s[1] for s in samples])
    # 4000 samples: the sample std is within about 3.5 % of the true one (3 sigma).
    assert np.std(x) == pytest.approx(0.05, rel=0.035)
    assert np.mean(x) == pytest.approx(1.0, abs=0.003)
    assert np.std(yaw) == pytest.approx(0.01, rel=0.035)
    assert np.std(vel) == pytest.approx(0.02, rel=0.035)
    assert all(s.pos_ned_m[2] == 3.0 for s in samples)
    assert plant.state().eta == pytest.approx(truth.eta, abs=0.0)


def test_sensors_are_exact_without_noise_and_yaw_is_wrapped() -> None:
    sensors = Sensors(SensorNoise(), np.random.default_rng(0), depth_m=2.0)
    plant = TruthPlant(CENTRED, eta0=np.array([0.0, 0.0, 3 * math.pi]), nu0=np.array([0.3, 0, 0]))
    nav = sensors.measure(plant.state())
    assert nav.yaw_rad == pytest.approx(math.pi)
    assert nav.vel_ned_m_s[:2] == pytest.approx((-0.3, 0.0), abs=1e-12)
    assert wrap_pi(-math.pi) == math.pi
    with pytest.raises(ValueError, match="pos_m"):
        SensorNoise(pos_m=-1.0)
