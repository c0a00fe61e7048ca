"""The shipped defaults fly the BlueROV2's vehicle file, and the daemon says at start which file
it flies and whether that file came out of an identification."""

from __future__ import annotations

from pathlib import Path

import yaml

from rov_companion.control.identify import (
    EXTRA_PARAMETERS,
    PARAMETERS,
    Estimate,
    FitResult,
    KnownRigidBody,
)
from rov_companion.daemon.config_files import load_service_config, parse_service_config
from rov_companion.daemon.core import initial_trajectory
from rov_companion.daemon.identified_file import identified_vehicle_text
from tests.unit.test_service_core import Loop, status_texts

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs"
NOT_IDENTIFIED = (
    "vehicle bluerov2.yaml: not identified on this vehicle (its model as published/weighed)"
)


def _ready_loop(service: Path) -> Loop:
    data = yaml.safe_load(service.read_text())
    data["guard"]["enabled"] = False  # the scripted ArduSub does not answer the thrust
    config = parse_service_config(data, service.parent)
    loop = Loop(config, initial_trajectory(config))
    loop.ready()
    return loop


def test_the_shipped_service_file_names_the_bluerov2_file() -> None:
    config = load_service_config(CONFIGS / "service.yaml")
    assert config.vehicle_file == str(CONFIGS / "vehicles" / "bluerov2.yaml")
    assert config.vehicle_identified == ""
    assert config.vehicle_description() == NOT_IDENTIFIED


def test_the_vehicle_file_and_its_origin_are_said_when_the_autopilot_is_found() -> None:
    loop = _ready_loop(CONFIGS / "service.yaml")
    said = [line for _, line in loop.logs if line.event == "vehicle_file"]
    assert [line.text for line in said] == [NOT_IDENTIFIED]
    assert dict(said[0].fields)["path"] == str(CONFIGS / "vehicles" / "bluerov2.yaml")
    assert NOT_IDENTIFIED in status_texts([m for _, m in loop.to_autopilot])


def test_a_file_written_by_the_identification_is_said_to_be_identified(tmp_path: Path) -> None:
    # A fit result as `identify` has it (values of the order the BlueROV2 gives); the file is
    # written by the same code `rov-companion identify` uses.
    values = dict(
        zip(PARAMETERS, (20.0, 21.0, 0.6, 13.7, 5.0, 1.0, 141.0, 217.0, 1.5), strict=True)
    ) | dict(
        zip(EXTRA_PARAMETERS, (1.0, 0.05, 0.1, -0.1, 0.01, 0.1, 0.2, -0.1, 0.5, 0.3), strict=True)
    )
    result = FitResult(
        estimates={n: Estimate(n, v, 0.01 * v, "") for n, v in values.items()},
        residual_rms=1.0,
        pos_residual_rms_m=0.002,
        yaw_residual_rms_rad=0.001,
        condition_number=1e3,
        samples=1000,
        validation={"surge": 0.97, "sway": 0.95, "yaw": 0.91},
        min_explained=0.6,
        held_out_segments=6,
    )
    base = CONFIGS / "vehicles" / "bluerov2.yaml"
    vehicle = tmp_path / "identified.yaml"
    vehicle.write_text(identified_vehicle_text(base, result, KnownRigidBody(13.5), "steps.csv"))
    data = yaml.safe_load((CONFIGS / "service.yaml").read_text())
    data["vehicle"] = str(vehicle)
    config = parse_service_config(data, CONFIGS)
    assert config.vehicle_identified.startswith("from steps.csv on ")
    assert config.vehicle_description().startswith(
        "vehicle identified.yaml: identified from steps.csv on "
    )
