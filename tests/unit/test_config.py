"""Strict configuration: the shipped files load with the paper's values; mistakes name their key."""

from __future__ import annotations

import copy
import dataclasses
import math
import typing
from pathlib import Path
from typing import Any

import pytest
import yaml

from rov_companion.daemon.config import ServiceConfig
from rov_companion.daemon.config_files import (
    load_service_config,
    load_vehicle_config,
    parse_service_config,
)
from rov_companion.daemon.strict_yaml import ConfigError
from rov_companion.trajectory.shapes import Circle

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _vehicle() -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load((CONFIGS / "vehicles" / "paper.yaml").read_text())
    return data


def _service() -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load((CONFIGS / "service.yaml").read_text())
    data["vehicle"] = _vehicle()
    return data


def _parse(data: dict[str, Any]) -> ServiceConfig:
    return parse_service_config(data, CONFIGS)


def test_the_shipped_service_file_flies_the_bluerov2_file() -> None:
    c = load_service_config(CONFIGS / "service.yaml")
    assert c.vehicle == load_vehicle_config(CONFIGS / "vehicles" / "bluerov2.yaml")
    assert c.vehicle.controller.rigid_body.mass_kg == 13.5  # von Benzon et al. 2022, Table A1


def test_shipped_files_hold_the_paper_values() -> None:
    # The service file with the paper's vehicle file in place of the BlueROV2's.
    data = yaml.safe_load((CONFIGS / "service.yaml").read_text())
    data["vehicle"] = "vehicles/paper.yaml"
    c = parse_service_config(data, CONFIGS)
    cp = c.vehicle.controller
    assert cp.rigid_body.mass_kg == 10.0 and cp.rigid_body.inertia_z_kg_m2 == 2.0
    assert cp.rigid_body.cg_body_m == (0.01, 0.01)
    assert cp.observer.K1 == (10.0, 10.0, 8.0) and cp.observer.K2 == (0.03, 0.02, 0.011)
    assert cp.mpc.Q_diag == (20.0, 25.0, 10.0, 20.0, 25.0, 10.0)
    assert cp.mpc.R_diag == (2.0, 2.0, 2.0, 2.0)
    assert (cp.mpc.dt_s, cp.mpc.horizon, cp.mpc.c_s_times_dt) == (0.1, 10, 1.01)
    assert cp.mpc.eps[1] == pytest.approx(math.pi / 18, abs=1e-15)
    assert cp.mpc.eps_terminal[3] == pytest.approx(math.pi / 180, abs=1e-15)
    assert (cp.mpc.thrust_min_n, cp.mpc.thrust_max_n) == (-40.0, 50.0)
    assert cp.geometry.angles_rad[2] == pytest.approx(3 * math.pi / 4, abs=1e-15)
    assert [(o.servo_output, o.rc_channel, o.direction) for o in c.vehicle.thrusters.outputs] == [
        (1, 11, -1),
        (2, 12, -1),
        (4, 14, -1),
        (3, 13, -1),
    ]
    assert (c.identity.system_id, c.identity.component_id) == (255, 191)
    assert (c.autopilot.system_id, c.autopilot.component_id) == (1, 1)
    assert c.tracking.trajectory == Circle(radius_m=5.0, duration=120.0)
    assert c.loop.period_s == 0.1
    assert load_vehicle_config(CONFIGS / "vehicles" / "paper.yaml") == c.vehicle


def test_config_is_frozen() -> None:
    c = _parse(_service())
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.loop = c.loop  # type: ignore[misc]


def _expect(data: dict[str, Any], key_path: str, text: str = "") -> None:
    with pytest.raises(ConfigError) as info:
        _parse(data)
    assert info.value.key_path == key_path, str(info.value)
    assert text in str(info.value)


def _edit(path: str, value: Any, delete: bool = False) -> dict[str, Any]:
    data = copy.deepcopy(_service())
    node: Any = data
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node[k]
    last: Any = int(keys[-1]) if isinstance(node, list) else keys[-1]
    if delete:
        del node[last]
    else:
        node[last] = value
    return data


@pytest.mark.parametrize(
    ("path", "value", "key_path", "text"),
    [
        ("saftey", {}, "saftey", "unknown key"),
        ("safety.stale_period", 3, "safety.stale_period", "unknown key"),
        ("vehicle.controller.mpc.horizn", 10, "vehicle.controller.mpc.horizn", "unknown key"),
        (
            "vehicle.thrusters.outputs.0.chanel",
            3,
            "vehicle.thrusters.outputs[0].chanel",
            "unknown key",
        ),
        ("safety.stale_periods", 2.5, "safety.stale_periods", "integer"),
        ("safety.stale_periods", True, "safety.stale_periods", "integer"),
        ("safety.neutral_hold_s", "soon", "safety.neutral_hold_s", "number"),
        ("safety.neutral_hold_s", float("nan"), "safety.neutral_hold_s", "NaN"),
        ("setup.set_params", "yes please", "setup.set_params", "true or false"),
        ("loop.controller", "lqr", "loop.controller", "'dobmpc'"),
        ("setup.mode_on_start", "HOVER", "setup.mode_on_start", "ALT_HOLD"),
        (
            "vehicle.controller.mpc.Q_diag",
            [20, 25, 10, 20, 25],
            "vehicle.controller.mpc.Q_diag",
            "6",
        ),
        (
            "vehicle.controller.mpc.R_diag",
            [2, 2, 0, 2],
            "vehicle.controller.mpc.R_diag[2]",
            "positive definite",
        ),
        (
            "vehicle.controller.mpc.Q_diag",
            [20, 25, -1, 20, 25, 10],
            "vehicle.controller.mpc.Q_diag[2]",
            "> 0",
        ),
        ("vehicle.controller.observer.K1", [10, 10], "vehicle.controller.observer.K1", "3 values"),
        (
            "vehicle.controller.rigid_body.cg_body_m",
            [0.0, 0.0, 0.0],
            "vehicle.controller.rigid_body.cg_body_m",
            "2 values",
        ),
        (
            "vehicle.controller.rigid_body.mass_kg",
            -1.0,
            "vehicle.controller.rigid_body.mass_kg",
            "> 0",
        ),
        (
            "vehicle.controller.geometry.positions_body_m",
            [[0.1, 0.1]] * 3,
            "vehicle.controller.geometry.positions_body_m",
            "3 positions",
        ),
        (
            "vehicle.controller.mpc.thrust_max_n",
            60.0,
            "vehicle.controller.mpc.thrust_max_n",
            "thrust curve",
        ),
        (
            "vehicle.controller.mpc.thrust_min_n",
            -45.0,
            "vehicle.controller.mpc.thrust_min_n",
            "thrust curve",
        ),
        ("vehicle.controller.mpc.thrust_min_n", 5.0, "vehicle.controller.mpc", "thrust_min_n < 0"),
        (
            "vehicle.thrusters.outputs.0.rc_channel",
            5,
            "vehicle.thrusters.outputs[0].rc_channel",
            "pilot axes",
        ),
        (
            "vehicle.thrusters.outputs.1.rc_channel",
            11,
            "vehicle.thrusters.outputs[1].rc_channel",
            "twice",
        ),
        (
            "vehicle.thrusters.outputs.2.servo_output",
            17,
            "vehicle.thrusters.outputs[2].servo_output",
            "1..16",
        ),
        (
            "vehicle.thrusters.outputs.3.direction",
            0,
            "vehicle.thrusters.outputs[3].direction",
            "1 or -1",
        ),
        (
            "vehicle.thrusters.outputs",
            [{"servo_output": 1, "rc_channel": 11}],
            "vehicle.thrusters.outputs",
            "1 outputs for 4",
        ),
        ("vehicle.thrusters.curve", "no_such.csv", "vehicle.thrusters.curve", "cannot load"),
        ("loop.period_s", 0.05, "loop.period_s", "dt_s"),
        ("loop.realtime_priority", 0, "loop.realtime_priority", "1..99"),
        ("loop.realtime_priority", 100, "loop.realtime_priority", "1..99"),
        ("loop.realtime_priority", True, "loop.realtime_priority", ""),
        ("loop.realtime_priority", "high", "loop.realtime_priority", ""),
        ("autopilot.endpoint", "serial:/dev/ttyACM0", "autopilot.endpoint", "udpin"),
        ("ground.endpoint", "udpin:127.0.0.1:x", "ground.endpoint", "port"),
        ("identity.system_id", 0, "identity.system_id", "1..255"),
        ("safety.heartbeat_timeout_s", 1.0, "safety.heartbeat_timeout_s", "1 Hz"),
        ("safety.on_link_return", "continue", "safety.on_link_return", "resume"),
        ("safety.link_return_window_s", -1.0, "safety.link_return_window_s", "> 0"),
        ("setup.rc_override_time_s", 0.0, "setup.rc_override_time_s", "0 disables"),
        ("tracking.trajectory", {"shape": "spiral"}, "tracking.trajectory.shape", "circle"),
        (
            "tracking.trajectory",
            {"shape": "circle", "radius": 3},
            "tracking.trajectory.radius",
            "unknown key",
        ),
        ("estimator.pos_std_m", 0.0, "estimator", "pos_std_m"),
        ("estimator.yaw_std_rad", 1e308, "estimator", "yaw_std_rad"),
        (
            "vehicle.controller.geometry.angles_rad",
            [0.0] * 4,
            "vehicle.controller.geometry",
            "rank",
        ),
        (
            "vehicle.controller.geometry.angles_rad",
            [float("inf"), 0, 1, 2],
            "vehicle.controller.geometry.angles_rad[0]",
            "finite",
        ),
        (
            "vehicle.controller.rigid_body.mass_kg",
            1e4,
            "vehicle.controller.rigid_body",
            "positive definite",
        ),
        (
            "vehicle.controller.mpc.polygon_sides",
            10**6,
            "vehicle.controller.mpc.polygon_sides",
            "4..64",
        ),
        (
            "vehicle.controller.mpc.c_s_times_dt",
            1e-300,
            "vehicle.controller.mpc",
            "cannot be built",
        ),
        (
            "tracking.trajectory",
            {"shape": ["circle"]},
            "tracking.trajectory.shape",
            "is not one of",
        ),
    ],
)
def test_mistakes_name_their_key(path: str, value: Any, key_path: str, text: str) -> None:
    _expect(_edit(path, value), key_path, text)


def test_missing_required_keys() -> None:
    _expect(_edit("autopilot.endpoint", None, delete=True), "autopilot.endpoint", "missing")
    _expect(_edit("vehicle.thrusters", None, delete=True), "vehicle.thrusters", "missing")
    _expect(_edit("vehicle", None, delete=True), "vehicle", "missing")


def test_cross_key_rules() -> None:
    data = _edit("setup.allow_reboot", True)
    _expect(data, "setup.allow_reboot", "set_params")
    data = _edit("tracking.trajectory", None)
    data["tracking"]["autostart"] = True
    _expect(data, "tracking.autostart", "trajectory")


def test_yaml_1_1_exponent_strings_are_numbers() -> None:
    data = _edit("vehicle.controller.mpc.osqp_eps_abs", "1e-5")
    assert _parse(data).vehicle.controller.mpc.osqp_eps_abs == 1e-5


def test_vehicle_file_path_is_relative_to_the_service_file(tmp_path: Path) -> None:
    (tmp_path / "v.yaml").write_text((CONFIGS / "vehicles" / "paper.yaml").read_text())
    data = _service()
    data["vehicle"] = "v.yaml"
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(data))
    c = load_service_config(tmp_path / "s.yaml")
    assert c.base_dir == str(tmp_path)
    assert c.resolve("steps.csv") == tmp_path / "steps.csv"
    assert c.thrust_curve().thrust_max_n == pytest.approx(51.48, abs=0.01)


def test_unreadable_and_invalid_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_service_config(tmp_path / "absent.yaml")
    (tmp_path / "bad.yaml").write_text("loop: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_service_config(tmp_path / "bad.yaml")
    (tmp_path / "latin1.yaml").write_bytes(b"loop: {controller: dobmpc}\n# \xff\n")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_service_config(tmp_path / "latin1.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_service_config(tmp_path / "list.yaml")


@pytest.mark.parametrize(
    ("web", "ground", "key_path", "text"),
    [
        ({"listen": "9200", "token_file": "t"}, None, "web.listen", "HOST:PORT"),
        ({"listen": "0.0.0.0:70000", "token_file": "t"}, None, "web.listen", "HOST:PORT"),
        ({"listen": "0.0.0.0:9200"}, None, "web.token_file", "required"),
        ({"listen": "0.0.0.0:9200", "token_file": "t"}, "none", "web.listen", "ground.endpoint"),
        ({"listen": "0.0.0.0:9200", "token_file": "t"}, "udpout:1.2.3.4:5", "web.listen", "udpin"),
        ({"listen": "0.0.0.0:9200", "token_file": "t"}, "udpin:0.0.0.0:0", "web.listen", "fixed"),
        ({"listen": "0.0.0.0:9200", "token": "x"}, None, "web.token", "unknown key"),
    ],
)
def test_web_section_mistakes_name_their_key(
    web: dict[str, Any], ground: str | None, key_path: str, text: str
) -> None:
    data = _edit("web", web)
    if ground is not None:
        data["ground"]["endpoint"] = None if ground == "none" else ground
    _expect(data, key_path, text)


def test_web_page_is_off_by_default_and_on_with_listen_and_token() -> None:
    assert _parse(_service()).web.listen is None
    c = _parse(_edit("web", {"listen": "127.0.0.1:9200", "token_file": "web.token"}))
    assert (c.web.listen, c.resolve(c.web.token_file or "")) == (
        "127.0.0.1:9200",
        CONFIGS / "web.token",
    )


def test_ardusub_mode_numbers_agree_with_pymavlink_and_the_sitl() -> None:
    """The daemon's and the SITL's ArduSub mode tables are written apart (the SITL imports
    nothing of the daemon): both against pymavlink's own ArduSub table."""
    from pymavlink import mavutil

    from rov_companion.daemon.config import ARDUSUB_MODES, ModeName
    from sitl.autopilot.modes import MODES

    pymavlink_modes = {name: number for number, name in mavutil.mode_mapping_sub.items()}
    assert ARDUSUB_MODES == pymavlink_modes
    assert set(typing.get_args(ModeName)) == set(ARDUSUB_MODES)
    assert {name: MODES[name] for name in pymavlink_modes} == pymavlink_modes
