"""Identification (rov_companion.control.identify) against the SITL's truth, in process.

The identification programme (rov_companion.control.excitation, 120 s of adaptive multisine
on a station hold) is flown against a world in still water; the pose is logged every step
noise-free, or every other step (5 Hz) with 1 cm of white position noise. Each fitted
parameter is compared with the truth's: effective mass m - X_udot, m - Y_vdot, I_z - N_rdot,
damping -X_u ... -N_rr. The known rigid body (mass, CG) is the truth's unless stated. Figures
measured when written: noise-free every parameter within 0.1 % (light_yaw world) and 0.004 %
(BlueROV2 world); with noise the masses within 0.9 % and the yaw inertia within 2.3 %, the
quadratic damping within 10.5 %. The fit's model has the current through each segment as a
state of its own (a real current drifts): that current and the linear damping trade off, so
with noise the linear surge and sway damping are refused (not identified), where the fit
without currents had them within 16 %.
"""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rov_companion.cli import main
from rov_companion.control.excitation import ExcitationLimits
from rov_companion.control.identify import (
    FitResult,
    IdentificationError,
    KnownRigidBody,
    StepLog,
    fit,
    motionless,
)
from rov_companion.control.model import ThrusterGeometry
from rov_companion.daemon.config_files import load_vehicle_config
from rov_companion.daemon.logs import CSV_COLUMNS, read_step_log
from rov_companion.lab.in_process import identification_log, run_in_process
from rov_companion.lab.scenario import Scenario
from rov_companion.lab.sim_metrics import run_metrics
from sitl.config import load_config
from sitl.dynamics import TruthParams

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _calm(world: str) -> TruthParams:
    truth = load_config(CONFIGS / "worlds" / world).world.truth_params()
    still = replace(
        truth.current,
        speed_min_m_s=0.0,
        speed_max_m_s=0.0,
        speed_initial_m_s=0.0,
        noise_variance=0.0,
    )
    return replace(truth, current=still)


def _geometry(truth: TruthParams) -> ThrusterGeometry:
    return ThrusterGeometry(truth.thruster_positions_body_m, truth.thruster_angles_rad)


def _truth_values(t: TruthParams) -> dict[str, float]:
    return {
        "m_x": t.mass_kg - t.X_udot, "m_y": t.mass_kg - t.Y_vdot,
        "I_z": t.inertia_z_kg_m2 - t.N_rdot, "d_u": -t.X_u, "d_v": -t.Y_v, "d_r": -t.N_r,
        "d_uu": -t.X_uu, "d_vv": -t.Y_vv, "d_rr": -t.N_rr,
    }  # fmt: skip


def _errors(result: FitResult, truth: TruthParams) -> dict[str, float]:
    """Relative error of every accepted parameter whose true value is not zero."""
    return {
        n: abs(result.value(n) - v) / v
        for n, v in _truth_values(truth).items()
        if v != 0.0 and result.estimates[n].accepted
    }


def _fit(truth: TruthParams, **log_args: float) -> FitResult:
    log = identification_log(truth, _geometry(truth), **log_args)  # type: ignore[arg-type]
    return fit(log, _geometry(truth), KnownRigidBody(truth.mass_kg, truth.cg_body_m))


@pytest.mark.slow
def test_noise_free_every_parameter_within_a_tenth_of_a_percent() -> None:
    truth = _calm("light_yaw.yaml")
    result = _fit(truth)
    errors = _errors(result, truth)
    print(f"\nnoise-free: {max(errors.values()):.2e} max relative error")
    assert result.accepted
    assert set(errors) == set(_truth_values(truth))  # all nine identified
    assert max(errors.values()) <= 2e-3  # 1.0e-3 measured (I_z); 10 % is the requirement
    assert result.pos_residual_rms_m <= 1e-4


@pytest.mark.slow
def test_bluerov2_world_noise_free_within_a_hundredth_of_a_percent() -> None:
    truth = _calm("bluerov2.yaml")
    result = _fit(truth)
    errors = _errors(result, truth)
    zero = {n: result.value(n) for n in ("d_v", "d_r")}
    print(f"\nBlueROV2, noise-free: {max(errors.values()):.2e} max relative error; {zero}")
    assert result.accepted
    # d_vv (217 N s^2/m^2) comes out within 1e-4 but is refused: it trades off with the
    # segments' currents (2 |v| d_vv c), which noise-free still water leaves at rounding.
    assert {"m_x", "m_y", "I_z", "d_u", "d_uu", "d_rr"} <= set(errors)
    assert max(errors.values()) <= 1e-4  # 3.4e-5 measured; 10 % is the requirement
    # Table A1 has no linear sway or yaw damping. Without noise the fit puts them at
    # 2.0e-3 N s/m and 1.1e-6 N m s/rad: at the programme's speed bounds, under 1e-4 of the
    # quadratic term's force (0.2 and 0.006 of that bound).
    limits = ExcitationLimits()
    assert zero["d_v"] <= 1e-4 * -truth.Y_vv * limits.max_speed_m_s
    assert zero["d_r"] <= 1e-4 * -truth.N_rr * limits.max_yaw_rate_rad_s
    assert result.pos_residual_rms_m <= 1e-4


@pytest.mark.slow
def test_one_centimetre_noise_at_5_hz_masses_within_3_and_damping_within_20_percent() -> None:
    truth = _calm("light_yaw.yaml")
    result = _fit(truth, pos_std_m=0.01, sample_every=2)
    errors = _errors(result, truth)
    print(f"\n1 cm at 5 Hz: {errors}")
    # The linear surge and sway damping trade off with the segments' currents: refused.
    assert {"m_x", "m_y", "I_z", "d_r", "d_uu", "d_vv", "d_rr"} <= set(errors)
    assert max(errors[n] for n in ("m_x", "m_y")) <= 0.01  # 0.84 % measured
    assert errors["I_z"] <= 0.03  # 2.3 % measured
    assert max(errors.values()) <= 0.2  # 10.4 % measured (d_uu); 25 % is the requirement
    # The residual is the noise: 1 cm per coordinate.
    assert 0.008 <= result.pos_residual_rms_m <= 0.012


@pytest.mark.slow
def test_bluerov2_world_with_noise_and_its_zero_damping_terms_refused() -> None:
    truth = _calm("bluerov2.yaml")
    result = _fit(truth, pos_std_m=0.01, sample_every=2)
    errors = _errors(result, truth)
    print(f"\nBlueROV2, 1 cm at 5 Hz: {errors}")
    assert result.accepted
    assert {"m_x", "m_y", "I_z", "d_uu", "d_vv", "d_rr"} <= set(errors)
    assert max(errors.values()) <= 0.15  # 10.4 % measured (d_uu)
    # Table A1 has no linear sway or yaw damping: the fit finds nothing it can tell from 0.
    for name in ("d_v", "d_r"):
        e = result.estimates[name]
        assert abs(e.value) <= 3 * e.std
        assert not e.accepted and "not identified" in e.refused


@pytest.mark.slow
def test_surge_only_excitation_is_refused_with_the_reason() -> None:
    truth = _calm("light_yaw.yaml")
    limits = ExcitationLimits(duration_s=60.0, amplitude=(30.0, 0.0, 0.0))
    result = _fit(truth, limits=limits, pos_std_m=0.01, sample_every=2)  # type: ignore[arg-type]
    assert not result.accepted  # I_z is required
    for name in ("I_z", "d_vv", "d_rr"):
        assert "not identified by this excitation" in result.estimates[name].refused
    assert result.estimates["m_x"].accepted and result.estimates["d_uu"].accepted


def test_a_log_too_short_is_an_error() -> None:
    log = StepLog(np.arange(20) * 0.1, np.zeros((20, 4)), np.zeros((20, 3)))
    with pytest.raises(IdentificationError, match="too short"):
        fit(log, ThrusterGeometry(), KnownRigidBody(10.0))


def _write_daemon_log(path: Path, log: StepLog) -> None:
    """`log` as the daemon's per-step CSV (the columns the fit reads; the rest empty): a row
    per control step, with the pose the daemon estimated there."""
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        w.writeheader()
        for k in range(len(log.time_s)):
            row = dict.fromkeys(CSV_COLUMNS, "")
            row.update(time_boot_ms=round(1000 * (10.0 + log.time_s[k])), mode="tracking")
            row.update(
                {f"est_{a}": log.pose[k, i] for i, a in enumerate(("x_m", "y_m", "yaw_rad"))}
            )
            row.update({f"f{i + 1}_n": log.forces_n[k, i] for i in range(4)})
            w.writerow(row)


def _still_log(pose: tuple[float, float, float], forces_n: float, noise: float = 0.0) -> StepLog:
    """120 s at 10 Hz of a vehicle that stays at `pose`, `noise` x (1 cm, 5 mrad) of white
    noise on the measured pose, the same force on every thruster."""
    rng = np.random.default_rng(3)
    pose_m = np.array(pose) + noise * rng.normal(0.0, [0.01, 0.01, 0.005], (1200, 3))
    return StepLog(np.arange(1200) * 0.1, np.full((1200, 4), forces_n), pose_m)


STILL = "the vehicle did not move (x, y, yaw std "
DRIFTING = StepLog(  # 5 cm/s in surge, thrusters off
    np.arange(1200) * 0.1, np.zeros((1200, 4)), np.outer(np.arange(1200) * 0.005, [1, 0, 0])
)


@pytest.mark.parametrize(
    ("log", "why"),
    [
        pytest.param(_still_log((0, 0, 0), 0.0), STILL + "0.0 mm, 0.0 mm, 0.0 mrad", id="zeros"),
        pytest.param(_still_log((0, 0, 0), 0.0, noise=1.0), STILL + "10.", id="noise"),
        pytest.param(_still_log((1.5, -2, 3.1), 0.0), STILL + "0.0 mm, 0.0 mm", id="constant"),
        pytest.param(_still_log((1.5, -2, 3.1), 5.0, noise=0.1), STILL + "1.0 mm", id="pinned"),
        pytest.param(DRIFTING, "no thrust logged (all forces 0 N)", id="drifting"),
    ],
)
def test_a_log_of_a_vehicle_that_does_not_move_is_refused_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], log: StepLog, why: str
) -> None:
    """`identify --from-log` on a step log where nothing moves (or nothing pushes): one line
    saying so, exit 2, no file, no NaN (the fit of such a log has no finite uncertainty)."""
    steps = tmp_path / "steps.csv"
    _write_daemon_log(steps, log)
    out = tmp_path / "v.yaml"
    assert main(["identify", "--from-log", str(steps), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert why in captured.err and captured.err.rstrip().endswith(": nothing to identify")
    assert captured.err.count("\n") == 1 and "nan" not in captured.err.lower()
    assert "Traceback" not in captured.err and not out.exists()


def test_small_clean_motion_is_no_motionless_log() -> None:
    """A 2 mm sine without noise is far more spread than its step-to-step scatter: it goes
    to the fit, which judges it (`motionless` refuses only noise about one pose)."""
    t = np.arange(1200) * 0.1
    pose = np.column_stack([0.002 * np.sin(2 * np.pi * 0.1 * t), 0 * t, 0 * t])
    assert motionless(StepLog(t, np.ones((1200, 4)), pose), 0.01, 0.005) == ""
    assert motionless(_still_log((0.0, 0.0, 0.0), 1.0, noise=1.0), 0.01, 0.005) != ""


def test_a_force_that_is_not_finite_in_a_step_log_is_an_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _still_log((0.0, 0.0, 0.0), 1.0, noise=1.0)
    log.forces_n[0, 1] = np.nan
    log.forces_n[500, 2] = np.inf
    steps = tmp_path / "steps.csv"
    _write_daemon_log(steps, log)
    assert main(["identify", "--from-log", str(steps), "--out", str(tmp_path / "v.yaml")]) == 2
    err = capsys.readouterr().err
    assert (
        "a time or force not finite on 2 of 1200 flown rows, the first at time_boot_ms 10000" in err
    )
    assert "Traceback" not in err


@pytest.mark.slow
def test_identify_from_log_writes_a_file_that_makes_dobmpc_track_a_world_light_in_yaw(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The paper's file in light_yaw loses the loop (the guard's case); identified from a
    10 Hz log with 1 cm noise, with the paper's file as the base (its rigid mass 10 kg, not
    the truth's 16 kg), DOBMPC tracks the circle within 5 mm and 0.1 deg and the MPC is 5x worse."""
    truth = _calm("light_yaw.yaml")
    steps = tmp_path / "steps.csv"
    _write_daemon_log(
        steps, identification_log(truth, _geometry(truth), pos_std_m=0.01, sample_every=2)
    )
    assert read_step_log(steps).pose.shape[1] == 3
    out = tmp_path / "identified.yaml"
    assert main(["identify", "--from-log", str(steps), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "I_z" in printed and f"wrote {out}" in printed
    text = out.read_text()
    assert "identified effective (rigid + added) yaw inertia" in text
    vehicle = load_vehicle_config(out).controller
    assert abs(vehicle.rigid_body.inertia_z_kg_m2 - 0.26) <= 0.1 * 0.26
    world = load_config(CONFIGS / "worlds" / "light_yaw.yaml").world.truth_params()
    scenario = Scenario(truth=world, controller=vehicle)
    m = {n: run_metrics(run_in_process(n, scenario), scenario) for n in ("dobmpc", "mpc")}
    dob, mpc = m["dobmpc"], m["mpc"]
    yaw_deg = np.degrees(dob["yaw_err_rms_rad"])
    print(f"\nidentified file: DOBMPC {dob['pos_err_rms_m'] * 1e3:.2f} mm, {yaw_deg:.3f} deg; "
          f"MPC {mpc['pos_err_rms_m'] * 1e3:.1f} mm")  # fmt: skip
    assert dob["pos_err_rms_m"] <= 5e-3
    assert np.degrees(dob["yaw_err_rms_rad"]) <= 0.1
    assert mpc["pos_err_rms_m"] >= 5 * dob["pos_err_rms_m"]


def test_identify_from_a_file_that_is_not_a_step_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "x.csv"
    bad.write_text("a,b\n1,2\n")
    assert main(["identify", "--from-log", str(bad), "--out", str(tmp_path / "v.yaml")]) == 2
    err = capsys.readouterr().err
    assert "not a step log" in err and "Traceback" not in err
