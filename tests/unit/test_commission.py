"""The pure parts of `rov-companion commission`: the validation's figures (a record flown by
the model itself predicts it to rounding; a wrong mass does not), the report's text read
back, the bounds, the validation circle, the command line, the `sim --commission` figures."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rov_companion.cli import main
from rov_companion.cli.ground import COMMISSION_EXIT
from rov_companion.control.model import HorizontalModel, RigidBodyParams, ThrusterGeometry
from rov_companion.daemon.validation import ValidationRecord, ValidationResult, report_text
from rov_companion.ground.commission import (
    STEPS,
    Bounds,
    Validation,
    parse_validation,
    validation_circle,
)
from rov_companion.lab.scenario import SimError
from rov_companion.lab.sim_commission import commission_figures

DT_S = 0.1


def _flown(model: HorizontalModel, d_body: np.ndarray, n: int = 300) -> ValidationRecord:
    """A record whose motion is the model's own (eq. 6, fine Euler steps) under varying
    forces and a disturbance constant in the body frame; the tracking error is known."""
    rng = np.random.default_rng(3)
    eta, eta_dot = np.zeros(3), np.array([0.1, 0.0, 0.05])
    record = ValidationRecord("synthetic")
    forces = np.zeros(4)
    for k in range(n):
        if k % 7 == 0:
            forces = rng.uniform(-5.0, 5.0, 4)
        error = np.array([0.003, -0.004, 0.001, 0, 0, 0])
        c, s = math.cos(eta[2]), math.sin(eta[2])
        d_earth = np.array([c * d_body[0] - s * d_body[1], s * d_body[0] + c * d_body[1],
                            d_body[2]])  # fmt: skip
        record.add(k * 100, k * DT_S, eta, eta_dot, forces, d_earth, error)
        for _ in range(200):
            c, s = math.cos(eta[2]), math.sin(eta[2])
            d = np.array([c * d_body[0] - s * d_body[1], s * d_body[0] + c * d_body[1],
                          d_body[2]])  # fmt: skip
            acc = model.known_acceleration(float(eta[2]), eta_dot, forces) + d
            eta = eta + DT_S / 200 * eta_dot
            eta_dot = eta_dot + DT_S / 200 * acc
    return record


def test_the_model_predicts_its_own_motion_and_a_wrong_mass_does_not() -> None:
    model = HorizontalModel(RigidBodyParams(), ThrusterGeometry())
    record = _flown(model, np.array([0.02, -0.01, 0.005]))
    own = record.result(model, settle_s=10.0, horizon_s=1.0)
    assert own is not None
    assert own.windows == 300 - 100 - 10  # from 10 s on, each with a whole second after it
    # Integration error only (RK2 at 10 ms against Euler at 0.5 ms): far below a millimetre.
    assert own.predict_rms_m < 2e-4 and own.predict_yaw_rms_rad < 1e-3
    assert own.constant_velocity_rms_m > 20 * own.predict_rms_m
    assert own.tracking_rms_m == pytest.approx(0.005, rel=1e-9)  # hypot(3, 4) mm
    assert own.tracking_yaw_rms_rad == pytest.approx(0.001, rel=1e-9)
    heavy = HorizontalModel(RigidBodyParams(mass_kg=20.0), ThrusterGeometry())
    wrong = record.result(heavy, settle_s=10.0, horizon_s=1.0)
    assert wrong is not None and wrong.predict_rms_m > 10 * own.predict_rms_m


def test_the_report_reads_back_to_its_figures() -> None:
    r = ValidationResult("commission_circle", 40.0, 10.0, 0.00123, math.radians(0.045), 1.0,
                         290, 0.00598, math.radians(0.332), 0.01263)  # fmt: skip
    text = report_text(r)
    v = parse_validation(text)
    assert v is not None, text
    expected = Validation("commission_circle", 40.0, 0.00123, math.radians(0.045), 10.0, 1.0,
                          0.00598, math.radians(0.332), 290, 0.01263)  # fmt: skip
    # Printed to 0.01 mm and 0.001 deg: these figures come back to rounding.
    for got, want in zip(dataclasses.astuple(v), dataclasses.astuple(expected), strict=True):
        assert got == (want if isinstance(want, str | int) else pytest.approx(want, abs=1e-12))
    assert parse_validation("validate: too few steps flown") is None
    assert parse_validation("mode tracking: start") is None


def test_bounds_name_each_failure() -> None:
    v = Validation("c", 40.0, 0.001, math.radians(0.01), 10.0, 1.0, 0.005, 0.0, 290, 0.012)
    assert v.failures(Bounds()) == []
    tight = Bounds(tracking_rms_m=0.0005, yaw_rms_rad=math.radians(0.005), prediction_rms_m=0.001)
    failed = v.failures(tight)
    assert [f.split()[0] for f in failed] == ["tracking", "yaw", "prediction"]
    assert "1.00 mm > 0.5 mm" in failed[0]
    no_windows = Validation("c", 1.0, 0.001, 0.0, 10.0, 1.0, math.nan, 0.0, 0, math.nan)
    assert no_windows.failures(Bounds())[-1].endswith("over 0 windows")
    with pytest.raises(ValueError, match="tracking_rms_m"):
        Bounds(tracking_rms_m=0.0)


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5, 3.1])
def test_the_validation_circle_starts_at_the_pose_heading_along_it(yaw: float) -> None:
    circle = validation_circle(1.5, -0.7, yaw, radius_m=1.0, duration_s=40.0)
    start = circle.sample(0.0)
    np.testing.assert_allclose(start.eta, [1.5, -0.7, yaw], atol=1e-12)
    heading = math.atan2(start.eta_dot[1], start.eta_dot[0])
    assert math.remainder(heading - yaw, math.tau) == pytest.approx(0.0, abs=1e-12)
    times = np.linspace(0.0, 40.0, 81)
    pts = np.array([circle.sample(float(t)).eta[:2] for t in times])
    centre = pts.mean(axis=0)
    np.testing.assert_allclose(np.hypot(*(pts - centre).T), 1.0, atol=0.03)
    np.testing.assert_allclose(circle.sample(40.0).eta[:2], [1.5, -0.7], atol=1e-9)  # one lap


def test_commission_arguments_are_checked(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["commission", "--connect", "udpout:127.0.0.1:9", "--radius", "-1"])
    assert code != 0
    assert "radius_m and duration_s must be > 0" in capsys.readouterr().err
    code = main(["commission", "--connect", "udpout:127.0.0.1:9", "--max-tracking-mm", "0"])
    assert code != 0 and "tracking_rms_m must be > 0" in capsys.readouterr().err
    # Each step its own exit code, none of them 0, 1 or argparse's 2.
    assert list(COMMISSION_EXIT) == list(STEPS)
    assert sorted(COMMISSION_EXIT.values()) == [3, 4, 5, 6]


def test_commission_figures_from_the_logs() -> None:
    # Truth at 10 Hz over a reboot (time_boot_ms restarts): the vehicle goes 3 m north, back.
    tb = np.r_[np.arange(0, 5000, 100), np.arange(0, 20000, 100)].astype(float)
    x = np.r_[np.zeros(50), 3.0 * np.sin(np.linspace(0.0, np.pi, 200))]
    truth = {"time_boot_ms": tb, "x_m": x + 1.0, "y_m": np.full(250, -2.0)}
    steps = {
        "time_boot_ms": np.array([1000.0, 2000.0, 15000.0, 16000.0]),
        "mode": np.array(["identifying", "identifying", "tracking", "holding"]),
    }
    duration_s, distance_m, waiting_s = commission_figures(truth, steps)
    assert duration_s == pytest.approx(14.0)
    assert waiting_s == pytest.approx(13.0)
    expected = float(np.max(3.0 * np.sin(np.linspace(0.0, np.pi, 200))[10:151]) - x[60])
    assert distance_m == pytest.approx(expected, rel=1e-9)
    with pytest.raises(SimError, match="no programme"):
        commission_figures(truth, {"time_boot_ms": steps["time_boot_ms"][2:],
                                   "mode": steps["mode"][2:]})  # fmt: skip
