"""The identification mode's logic (rov_companion.daemon.identify_mode) in simulated time.

`IdentifyRun` is flown step by step against the SITL's truth dynamics (still water, no noise,
0.1 s steps): it ends at its duration with `complete`, or at a bound with the reason and zero
forces; `run_fit` on what it flew writes a vehicle file that loads, or refuses with why.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rov_companion.control.identify import KnownRigidBody, StepLog
from rov_companion.control.model import RigidBodyParams, rotation_J
from rov_companion.daemon.config import IdentifyConfig
from rov_companion.daemon.config_files import load_vehicle_config, parse_service_config
from rov_companion.daemon.identify_mode import FitRequest, IdentifyRun, run_fit, vehicle_mapping
from rov_companion.daemon.strict_yaml import ConfigError
from rov_companion.ground.identify import parse_validation
from sitl.dynamics import TruthParams, TruthPlant
from tests.unit.test_identify import _calm, _geometry, _truth_values

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _fly(
    truth: TruthParams, config: IdentifyConfig, push_n: float = 0.0
) -> tuple[IdentifyRun, str, list[np.ndarray]]:
    """Fly the run from (3, -2, 0.5) at 10 Hz until it ends; `push_n` adds a surge force on
    every thruster (a wrong output mapping, say) that drives the vehicle past its bounds."""
    eta0 = np.array([3.0, -2.0, 0.5])
    plant = TruthPlant(truth, eta0, seed=1)
    rigid = RigidBodyParams(mass_kg=truth.mass_kg, inertia_z_kg_m2=truth.inertia_z_kg_m2)
    run = IdentifyRun(config, _geometry(truth), rigid)
    forces_flown: list[np.ndarray] = []
    for k in range(2000):
        s = plant.state()
        forces, ended = run.step(1000 + 100 * k, s.eta, rotation_J(float(s.eta[2])) @ s.nu)
        forces_flown.append(forces)
        if ended:
            return run, ended, forces_flown
        plant.step(forces + np.array([push_n, push_n, -push_n, -push_n]), 0.1)
    raise AssertionError("the run never ended")


def _request(log: StepLog, truth: TruthParams, out: Path) -> FitRequest:
    """The fit of `log` with the truth's rigid body known, the paper's file as the base."""
    vehicle = load_vehicle_config(CONFIGS / "vehicles" / "paper.yaml")
    known = KnownRigidBody(truth.mass_kg, truth.cg_body_m)
    return FitRequest(log, _geometry(truth), known, vehicle_mapping(vehicle), str(out), 0.01, 0.1)


def test_complete_run_is_fitted_and_written(tmp_path: Path) -> None:
    truth = _calm("light_yaw.yaml")
    run, ended, _ = _fly(truth, IdentifyConfig(duration_s=60.0))
    assert run.complete and ended == "identify: programme complete (60 s)"
    log = run.log()
    assert len(log.time_s) == 600 and np.allclose(log.pose[0], [3.0, -2.0, 0.5])
    out = tmp_path / "vehicle.yaml"
    report = run_fit(_request(log, truth, out))
    assert report.accepted, report.texts
    assert report.texts[-1].startswith("identify accepted: held-out surge ")
    assert report.texts[-1].endswith(f"; wrote {out.resolve()}")
    assert parse_validation(report.texts[-1]) == pytest.approx(report.validation, abs=0.01)
    assert min(report.validation.values()) >= 0.99  # noise-free, the fitted form
    assert report.texts[0].startswith("identify fit: m_x ")
    assert all(len(t) <= 200 for t in report.texts)  # one STATUSTEXT each
    errors = {n: abs(report.values[n] - v) / v for n, v in _truth_values(truth).items() if v}
    assert max(errors.values()) <= 0.01, errors
    written = load_vehicle_config(out).controller.rigid_body
    assert written.inertia_z_kg_m2 == pytest.approx(0.26, rel=0.01)


def test_speed_beyond_its_bound_stops_the_run_with_which_bound() -> None:
    truth = _calm("light_yaw.yaml")
    config = IdentifyConfig(duration_s=60.0, max_distance_m=50.0)
    run, ended, forces = _fly(truth, config, push_n=40.0)
    assert not run.complete
    assert ended.startswith("identify stopped: speed ") and "1.5 x 0.5 m/s" in ended
    assert np.all(forces[-1] == 0.0)
    assert run.time_s < 60.0


def test_distance_beyond_its_bound_stops_the_run() -> None:
    truth = _calm("light_yaw.yaml")
    config = IdentifyConfig(duration_s=60.0, max_distance_m=0.3)
    run, ended, forces = _fly(truth, config)
    assert not run.complete and np.all(forces[-1] == 0.0)
    assert ended.startswith("identify stopped: ") and "beyond 0.3 m" in ended


def test_a_programme_that_excites_nothing_is_refused_with_the_reason(tmp_path: Path) -> None:
    truth = _calm("light_yaw.yaml")
    run, _, _ = _fly(truth, IdentifyConfig(duration_s=20.0, amplitude=(0.0, 0.0, 0.0)))
    out = tmp_path / "vehicle.yaml"
    report = run_fit(_request(run.log(), truth, out))
    assert not report.accepted and not out.exists()
    assert report.texts[-1].startswith("identify refused: the vehicle did not move (")
    assert report.texts[-1].endswith(" and no thrust logged: nothing to identify")
    assert len(report.texts[-1]) <= 200


def test_identify_section_is_strict() -> None:
    import yaml

    data = yaml.safe_load((CONFIGS / "service.yaml").read_text())
    data["vehicle"] = str(CONFIGS / "vehicles" / "paper.yaml")
    config = parse_service_config({**data, "identify": {"output": "v.yaml"}}, CONFIGS)
    assert config.identify.output == "v.yaml" and config.identify.duration_s == 120.0
    assert config.identify.min_explained == 0.6
    for bad, key in (({"duration_s": 150.0}, "duration_s"), ({"outpt": "v.yaml"}, "outpt"),
                     ({"min_explained": 1.0}, "min_explained")):  # fmt: skip
        with pytest.raises(ConfigError, match=f"identify.*{key}"):
            parse_service_config({**data, "identify": bad}, CONFIGS)
    assert replace(IdentifyConfig(), duration_s=30.0).limits().duration_s == 30.0
