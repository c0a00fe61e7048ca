"""The loop's delay margin over MAVLink: the real SITL with its position 150 ms late (its
navigation model; attitude on time), `rov-companion check` and the real daemon.

The uncompensated DOBMPC is outside its margin at that age (`control.margin`: unstable beyond
~65 ms; flown in-process, tests/unit/test_margin_flights.py): `check` says FAIL with the
remedy, the daemon refuses the start with the same reason and sends nothing but neutral; with
the compensation on, `check` says OK and the start is accepted."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rov_companion.lab.sim_mavlink import (
    daemon_process,
    run_cli,
    sitl_process,
    write_service_config,
)

pytestmark = pytest.mark.integration

LATE = ("--nav-pos-latency-s", "0.15", "--nav-pos-rate-hz", "10")
PASSTHROUGH_PARAMS = (
    "SERVO1_FUNCTION=61",
    "SERVO2_FUNCTION=62",
    "SERVO3_FUNCTION=63",
    "SERVO4_FUNCTION=64",
    "RC_OVERRIDE_TIME=0.5",
)
COMPENSATION = {"compensation": {"pairing": True, "prediction": True}}
# The compensation is on by default (issue 21): the uncompensated loop is asked for.
NO_COMPENSATION = {"compensation": {"pairing": False, "prediction": False}}


def margin_item(endpoint: str, config: Path) -> dict[str, str]:
    result = run_cli("check", "--connect", endpoint, "--config", str(config), "--json",
                     "--listen-s", "2")  # fmt: skip
    assert result.returncode in (0, 1, 3), result.stderr
    items = {i["name"]: i for i in json.loads(result.stdout)["items"]}
    return items["loop margin"]


def test_a_late_position_is_refused_before_it_is_flown_and_flown_with_compensation(
    tmp_path: Path,
) -> None:
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS, lockstep=False,
                      extra_args=LATE) as sim:  # fmt: skip
        endpoint = f"udpout:127.0.0.1:{sim.port}"
        bare = write_service_config(tmp_path, sim.port, NO_COMPENSATION, name="bare.yaml")
        compensated = write_service_config(tmp_path, sim.port, COMPENSATION, name="comp.yaml")
        with daemon_process(bare) as daemon:
            ground = f"udpout:127.0.0.1:{daemon.ground_port}"
            daemon.wait_for(lambda e: e.get("event") == "vehicle_ready", 40.0, "ready")
            # The daemon has asked for the streams; check listens beside it (as on a vehicle).
            item = margin_item(endpoint, bare)
            print(f"\ncheck, uncompensated: {item}")
            assert item["level"] == "FAIL" and "unstable now" in item["found"]
            assert "position age 1" in item["found"]  # 1xx ms, seen
            assert "compensation pairing+prediction" in item["fix"]
            item = margin_item(endpoint, compensated)
            print(f"check, compensated: {item}")
            assert item["level"] == "OK" and "(compensated)" in item["found"]
            start = run_cli("start", "--connect", ground)
            print(f"start, uncompensated: {start.returncode} {start.stdout} {start.stderr}")
            assert start.returncode != 0
            assert "outside the delay margin" in start.stdout + start.stderr
            status = json.loads(run_cli("status", "--connect", ground, "--json").stdout)
            assert status["mode"] == "idle"
            assert 140.0 <= status["values"]["loop_dly"] <= 160.0
            assert "margin=" in status["summary"]
        with daemon_process(compensated) as daemon:
            ground = f"udpout:127.0.0.1:{daemon.ground_port}"
            daemon.wait_for(lambda e: e.get("event") == "vehicle_ready", 40.0, "ready")
            start = run_cli("start", "--connect", ground)
            assert start.returncode == 0, start.stdout + start.stderr
            daemon.wait_mode("tracking")
            stop = run_cli("stop", "--connect", ground)
            assert stop.returncode == 0, stop.stderr
