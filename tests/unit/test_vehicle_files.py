"""The daemon's `vehicle` command (rov_companion.daemon.vehicle_files) in its core, in
simulated time on the scripted ArduSub of tests/unit/test_service_core.py: the identified
file loaded (checked as the loader checks one, and against this service), refused while
tracking, flown from the next start, stored where the service loader takes it from, and the
validation flight's report when tracking ends."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.daemon.config_files import IDENTIFIED_BY, IDENTIFIED_HEADER, parse_service_config
from rov_companion.ground.commission import parse_validation
from rov_companion.ground.protocol import (
    CMD_STOP,
    CMD_VEHICLE,
    VEHICLE_CHECK,
    VEHICLE_LOAD,
    VEHICLE_REVERT,
    VEHICLE_STORE,
    Mode,
)
from sitl.config import merge
from tests.unit.test_service_core import CONFIGS, Loop, paper_loop, status_texts

PAPER = yaml.safe_load((CONFIGS / "vehicles" / "paper.yaml").read_text())
MASS_KG = 14.25  # not the paper's 10 kg: the loaded file is told from the one started with


def _identified(path: Path, **changes: object) -> Path:
    data = merge(PAPER, {"controller": {"rigid_body": {"mass_kg": MASS_KG}}, **changes})
    header = f"{IDENTIFIED_HEADER}from a test on 2026-12-24 10:00 UTC{IDENTIFIED_BY}\n"
    path.write_text(header + yaml.safe_dump(data))
    return path


def _loop(tmp_path: Path, store: bool = True) -> Loop:
    sections: dict[str, object] = {"identify": {"output": str(tmp_path / "identified.yaml")}}
    if store:
        sections["commission"] = {"vehicle_file": str(tmp_path / "state" / "commissioned.yaml")}
    loop = paper_loop(**sections)
    loop.ready()
    return loop


def test_check_says_what_is_missing(tmp_path: Path) -> None:
    assert _loop(tmp_path).command(CMD_VEHICLE, VEHICLE_CHECK)[0] == mav.MAV_RESULT_ACCEPTED
    result, texts = _loop(tmp_path, store=False).command(CMD_VEHICLE, VEHICLE_CHECK)
    assert result == mav.MAV_RESULT_DENIED
    assert texts == [f"command {CMD_VEHICLE} refused: commission.vehicle_file not set: "
                     "nowhere to store the commissioned file"]  # fmt: skip
    result, texts = paper_loop().command(CMD_VEHICLE, VEHICLE_CHECK)
    assert result == mav.MAV_RESULT_DENIED and "identify.output not set" in texts[0]


def test_load_flies_the_identified_file_from_the_next_start(tmp_path: Path) -> None:
    loop = _loop(tmp_path)
    _identified(tmp_path / "identified.yaml")
    assert loop.core.config.vehicle.controller.rigid_body.mass_kg == 10.0
    mark = len(loop.to_ground)
    result, _ = loop.command(CMD_VEHICLE, VEHICLE_LOAD)
    assert result == mav.MAV_RESULT_ACCEPTED
    said = status_texts([m for _, m in loop.to_ground[mark:]])
    assert any(t.startswith("vehicle loaded: vehicle identified.yaml: identified from a test")
               for t in said), said  # fmt: skip
    assert loop.core.config.vehicle.controller.rigid_body.mass_kg == MASS_KG
    # The controller flown is built from it (its FBL model's mass).
    assert loop.core.controller.model.rigid_body.mass_kg == MASS_KG  # type: ignore[attr-defined]
    loop.tracking(2.0)
    # Refused while tracking, naming why; nothing changes.
    result, texts = loop.command(CMD_VEHICLE, VEHICLE_REVERT)
    assert result == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert texts == [f"command {CMD_VEHICLE} refused: not while tracking"]
    assert loop.core.config.vehicle.controller.rigid_body.mass_kg == MASS_KG
    # The end of the validation flight: its report, with figures the ground tool reads.
    mark = len(loop.to_ground)
    assert loop.command(CMD_STOP)[0] == mav.MAV_RESULT_ACCEPTED
    loop.until(lambda: loop.core.mode is Mode.IDLE, 3.0, "idle")
    reports = [t for t in status_texts([m for _, m in loop.to_ground[mark:]])
               if t.startswith("validate: ")]  # fmt: skip
    assert len(reports) == 1, reports
    figures = parse_validation(reports[0])
    assert figures is not None and figures.duration_s == pytest.approx(2.0, abs=0.15)
    # Back to the vehicle the daemon started with.
    assert loop.command(CMD_VEHICLE, VEHICLE_REVERT)[0] == mav.MAV_RESULT_ACCEPTED
    assert loop.core.config.vehicle.controller.rigid_body.mass_kg == 10.0


def test_store_writes_the_file_the_service_loader_then_flies(tmp_path: Path) -> None:
    loop = _loop(tmp_path)
    result, texts = loop.command(CMD_VEHICLE, VEHICLE_STORE)
    assert result == mav.MAV_RESULT_DENIED
    assert texts == [f"command {CMD_VEHICLE} refused: no vehicle file loaded (vehicle load first)"]
    source = _identified(tmp_path / "identified.yaml")
    assert loop.command(CMD_VEHICLE, VEHICLE_LOAD)[0] == mav.MAV_RESULT_ACCEPTED
    source.write_text("overwritten after the load: the stored file is the one checked\n")
    assert loop.command(CMD_VEHICLE, VEHICLE_STORE)[0] == mav.MAV_RESULT_ACCEPTED
    stored = tmp_path / "state" / "commissioned.yaml"
    assert stored.read_text().startswith(IDENTIFIED_HEADER)
    assert not list(stored.parent.glob(".*.tmp"))
    # The service file's loader prefers commission.vehicle_file to `vehicle` once it exists.
    data = yaml.safe_load((CONFIGS / "service.yaml").read_text())
    data["commission"] = {"vehicle_file": str(stored)}
    config = parse_service_config(data, CONFIGS)
    assert config.vehicle.controller.rigid_body.mass_kg == MASS_KG
    assert config.vehicle_file == str(stored)
    assert config.vehicle_identified == "from a test on 2026-12-24 10:00 UTC"
    stored.unlink()
    assert parse_service_config(data, CONFIGS).vehicle_file.endswith("vehicles/bluerov2.yaml")


@pytest.mark.parametrize(
    ("change", "why"),
    [
        ({"controller": {"rigid_body": {"mass_kg": -1.0}}}, "rigid_body.mass_kg: must be > 0"),
        ({"controller": {"mpc": {"dt_s": 0.05}}}, "differs from loop.period_s"),
        ({"controller": {"rigid_body": {"mass": 3.0}}}, "mass"),
    ],
)
def test_a_file_the_loader_would_refuse_is_refused_and_nothing_changes(
    tmp_path: Path, change: dict[str, object], why: str
) -> None:
    loop = _loop(tmp_path)
    _identified(tmp_path / "identified.yaml", **change)
    result, texts = loop.command(CMD_VEHICLE, VEHICLE_LOAD)
    assert result == mav.MAV_RESULT_DENIED
    assert len(texts) == 1 and why in texts[0], texts
    assert loop.core.config.vehicle.controller.rigid_body.mass_kg == 10.0


def test_other_outputs_are_refused(tmp_path: Path) -> None:
    loop = _loop(tmp_path)
    outputs = [dict(o) for o in PAPER["thrusters"]["outputs"]]
    outputs[0], outputs[1] = outputs[1], outputs[0]
    _identified(tmp_path / "identified.yaml", thrusters={**PAPER["thrusters"], "outputs": outputs})
    result, texts = loop.command(CMD_VEHICLE, VEHICLE_LOAD)
    assert result == mav.MAV_RESULT_DENIED
    assert "not the outputs this daemon set the autopilot up for" in texts[0]


def test_a_missing_file_and_an_unwritable_store_say_so(tmp_path: Path) -> None:
    loop = _loop(tmp_path)
    result, texts = loop.command(CMD_VEHICLE, VEHICLE_LOAD)
    assert result == mav.MAV_RESULT_DENIED and "cannot read" in texts[0]
    _identified(tmp_path / "identified.yaml")
    (tmp_path / "state").write_text("a file where the folder should be\n")
    assert loop.command(CMD_VEHICLE, VEHICLE_LOAD)[0] == mav.MAV_RESULT_ACCEPTED
    result, texts = loop.command(CMD_VEHICLE, VEHICLE_STORE)
    assert result == mav.MAV_RESULT_FAILED and "cannot write" in texts[0]
    assert loop.core.mode is Mode.IDLE


def test_a_load_sent_again_is_answered_without_loading_again(tmp_path: Path) -> None:
    loop = _loop(tmp_path)
    _identified(tmp_path / "identified.yaml")
    assert loop.command(CMD_VEHICLE, VEHICLE_LOAD)[0] == mav.MAV_RESULT_ACCEPTED
    controller = loop.core.controller
    mark = len(loop.to_ground)
    assert loop.command(CMD_VEHICLE, VEHICLE_LOAD)[0] == mav.MAV_RESULT_ACCEPTED
    said = status_texts([m for _, m in loop.to_ground[mark:]])
    assert not any(t.startswith("vehicle loaded") for t in said)
    assert loop.core.controller is controller  # not built again
    # A changed file is a new load.
    _identified(tmp_path / "identified.yaml", controller={"rigid_body": {"mass_kg": 15.0}})
    assert loop.command(CMD_VEHICLE, VEHICLE_LOAD)[0] == mav.MAV_RESULT_ACCEPTED
    assert loop.core.config.vehicle.controller.rigid_body.mass_kg == 15.0


def test_a_loaded_file_brings_its_thruster_lag_to_the_margin(tmp_path: Path) -> None:
    """The margin is computed again for the vehicle loaded: the identified file's lag
    (`thrusters.lag_s`) with its source, and the margin it leaves is smaller."""
    loop = _loop(tmp_path)
    before = loop.core.telemetry_values(loop.now_s)
    assert (before["mrg_lag"], before["lag_src"]) == (0.0, 0.0)
    _identified(tmp_path / "identified.yaml", thrusters={**PAPER["thrusters"], "lag_s": 0.1})
    assert loop.command(CMD_VEHICLE, VEHICLE_LOAD)[0] == mav.MAV_RESULT_ACCEPTED
    after = loop.core.telemetry_values(loop.now_s)
    assert after["mrg_lag"] == pytest.approx(100.0) and after["lag_src"] == 3.0
    assert 0.0 < after["margin_ms"] < before["margin_ms"] - 10.0
    assert "lag=100ms:identified)" in loop.core.status_text()
