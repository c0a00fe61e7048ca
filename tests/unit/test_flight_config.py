"""A lab flight's service file (`rov_companion.lab.sim_mavlink.write_flight_config`, the file
of `fly`, `identify` and `sim_commission.commission`), read back by the daemon's own loader
and held against the shipped file it is made from."""

from __future__ import annotations

from pathlib import Path

from rov_companion.daemon.config_files import load_service_config
from rov_companion.lab.sim_mavlink import REPO_CONFIGS, write_flight_config, write_service_config


def test_a_flight_file_sets_the_vehicle_up_and_waits_with_no_trajectory(tmp_path: Path) -> None:
    shipped = load_service_config(REPO_CONFIGS / "service.yaml")
    # What the flight file changes is not the shipped file's already.
    assert not shipped.setup.set_params and not shipped.setup.allow_reboot
    assert shipped.tracking.trajectory is not None and shipped.tracking.on_end == "hold"
    overrides = {"tracking": {"on_end": "neutral"}, "loop": {"lockstep_echo": True}}
    config = load_service_config(write_flight_config(tmp_path, 5760, overrides, None))
    s = config.setup
    assert (s.set_params, s.allow_reboot, s.rc_override_time_s, s.retry_s) == (
        True, True, 0.5, 0.5,
    )  # fmt: skip
    # The overrides merge key by key: the cold set-up's tracking keys stay beside on_end.
    t = config.tracking
    assert (t.trajectory, t.autostart, t.on_end) == (None, False, "neutral")
    assert config.loop.lockstep_echo
    assert config.autopilot.endpoint == "udpout:127.0.0.1:5760"
    # Everything else is the shipped file's, as write_service_config writes it.
    plain = load_service_config(write_service_config(tmp_path, 5760, name="plain.yaml"))
    assert config.safety == plain.safety == shipped.safety
    assert config.estimator == plain.estimator and config.vehicle_file == plain.vehicle_file


def test_an_override_of_the_cold_set_up_wins(tmp_path: Path) -> None:
    bluerov2 = REPO_CONFIGS / "vehicles" / "bluerov2.yaml"
    path = write_flight_config(tmp_path, 5760, {"setup": {"allow_reboot": False}}, bluerov2)
    config = load_service_config(path)
    assert not config.setup.allow_reboot and config.setup.set_params
    assert Path(config.vehicle_file) == bluerov2.resolve()
