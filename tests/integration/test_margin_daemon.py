"""The loop's delay margin over MAVLink: the real SITL with its position 150 ms late (its
navigation model; attitude on time), `rov-companion check` and the real daemon.

The uncompensated DOBMPC is outside its margin at that age (`control.margin`: unstable beyond
~65 ms; flown in-process, tests/unit/test_margin_flights.py): `check` says FAIL with the
remedy, the daemon refuses the start with the same reason and sends nothing but neutral; with
the compensation on, `check` says OK and the start is accepted."""

from __future__ import annotations

import contextlib
import json
import re
import selectors
import socket
import threading
from collections.abc import Iterator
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


@contextlib.contextmanager
def router(upstream_port: int) -> Iterator[int]:
    """What BlueOS's mavlink-router does, on loopback: every datagram of a client (the daemon,
    `check`) goes to the autopilot at `upstream_port` and to the other clients, every datagram
    of the autopilot to all clients (so `check` hears the daemon's telemetry). Yields the port
    the clients send to; stopped (its thread joined) when the context ends."""
    down = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    down.bind(("127.0.0.1", 0))
    up.bind(("127.0.0.1", 0))
    autopilot = ("127.0.0.1", upstream_port)
    clients: set[tuple[str, int]] = set()
    stop = threading.Event()

    def run() -> None:
        with selectors.DefaultSelector() as sel:
            sel.register(down, selectors.EVENT_READ)
            sel.register(up, selectors.EVENT_READ)
            while not stop.is_set():
                for key, _ in sel.select(0.1):
                    data, sender = key.fileobj.recvfrom(65535)  # type: ignore[union-attr]
                    if key.fileobj is down:
                        clients.add(sender)
                        up.sendto(data, autopilot)
                        targets = clients - {sender}
                    else:
                        targets = set(clients)
                    for c in targets:
                        down.sendto(data, c)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        yield int(down.getsockname()[1])
    finally:
        stop.set()
        thread.join(5.0)
        down.close()
        up.close()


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
            # The 150 ms the SITL applies, plus what a loaded machine adds in real time to the
            # measured transport (its scheduling: a few ms quiet, 10.6 ms seen beside
            # stress-ng --cpu 2); 40 ms above is no such delay but a wrong figure.
            assert 140.0 <= status["values"]["loop_dly"] <= 190.0
            assert "margin=" in status["summary"]
        with daemon_process(compensated) as daemon:
            ground = f"udpout:127.0.0.1:{daemon.ground_port}"
            daemon.wait_for(lambda e: e.get("event") == "vehicle_ready", 40.0, "ready")
            start = run_cli("start", "--connect", ground)
            assert start.returncode == 0, start.stdout + start.stderr
            daemon.wait_mode("tracking")
            stop = run_cli("stop", "--connect", ground)
            assert stop.returncode == 0, stop.stderr


def test_the_margin_is_computed_for_the_actuation_the_daemon_measures(tmp_path: Path) -> None:
    """Lockstep SITL whose overrides act 50 ms after they arrive, navigation on time, behind a
    router as on a vehicle (`router`: `check` hears the daemon's telemetry); the shipped
    service file (compensation fed by the measurements) with the passthrough set up
    by hand. While tracking, `status` and `check` give the margin for the measured actuation
    (within 10 ms of 50 ms, its source `measured`), and the daemon's total delay is it (the
    margin's look follows the median: the start's first overrides may show a lockstep step late,
    100 ms, and the margin is then computed again within a second or two)."""
    with (
        sitl_process(tmp_path, params=PASSTHROUGH_PARAMS, lockstep=True,
                     extra_args=("--actuation-latency-s", "0.05")) as sim,
        router(sim.port) as port,
    ):  # fmt: skip
        endpoint = f"udpout:127.0.0.1:{port}"
        # A long circle: the lockstep flies several times faster than real time, and the
        # status polls below must all fall inside the trajectory.
        config = write_service_config(tmp_path, port, {
            "loop": {"lockstep_echo": True},
            "tracking": {"trajectory": {"shape": "circle", "radius_m": 5.0, "duration": 900.0}},
        })  # fmt: skip
        with daemon_process(config) as daemon:
            ground = f"udpout:127.0.0.1:{daemon.ground_port}"
            daemon.wait_for(lambda e: e.get("event") == "vehicle_ready", 40.0, "ready")
            start = run_cli("start", "--connect", ground)
            assert start.returncode == 0, start.stdout + start.stderr
            daemon.wait_mode("tracking")
            seen = []
            for _ in range(20):
                status = json.loads(run_cli("status", "--connect", ground, "--json").stdout)
                values, summary = status["values"], status["summary"]
                act = re.search(
                    r"actuation=(\d+)ms .* margin=\d+ms@(\d+)ms\(act:measured,", summary
                )
                seen.append(act.group(2) if act else "-")
                # The telemetry values come once a second: the status line may be newer.
                told = abs(values.get("mrg_act", 0.0) - 50.0) <= 10.0
                if act is not None and abs(int(act.group(2)) - 50) <= 10 and told:
                    break
            print(f"\nmargin_actuation seen: {seen}\nstatus: {summary}")
            assert status["mode"] == "tracking", summary
            assert abs(values["actuation"] - 50.0) <= 10.0, values["actuation"]
            assert abs(values["mrg_act"] - 50.0) <= 10.0, values["mrg_act"]
            assert values["act_src"] == 1.0 and values["lag_src"] == 0.0
            # The total delay the margin was computed for: the measured actuation (positions
            # on time, no transport), in the status line and the telemetry.
            assert act is not None and abs(int(act.group(2)) - 50) <= 10, summary
            assert abs(int(act.group(1)) - 50) <= 10, summary
            assert ",lag:unknown)" in summary
            assert abs(values["loop_dly"] - values["mrg_act"]) <= 15.0, values
            assert values["margin_ms"] > 0.0
            result = run_cli("check", "--connect", endpoint, "--config", str(config), "--json",
                             "--listen-s", "2")  # fmt: skip
            items = {i["name"]: i for i in json.loads(result.stdout)["items"]}
            print(f"check: {items['latency']['found']}\ncheck: {items['loop margin']}")
            margin = items["loop margin"]
            assert margin["level"] == "OK" and "(compensated)" in margin["found"]
            got = re.search(r"actuation (\d+) ms \(measured\)", margin["found"])
            assert got is not None and abs(int(got.group(1)) - 50) <= 10, margin["found"]
            # The daemon's own margin, heard through the router (its basis goes to the ground
            # link only: GROUND_TELEMETRY_NAMES).
            assert "its margin" in items["latency"]["found"]
            stop = run_cli("stop", "--connect", ground)
            assert stop.returncode == 0, stop.stderr
