"""Power-on: the SITL and the daemon started together, as on a vehicle, over UDP and TCP.

The SITL starts cold in real time (motors on SERVO1..4, ArduSub's default stream rates, a
restart of 0.8 s, ArduPilot's): the daemon locks on within its first seconds, writes the
passthrough parameters, reboots it, sees the reboot (its clock steps back by only the second
or two it had been up; over TCP the link also drops), asks for the rates again, reaches
"ready" and tracks. And an autopilot that someone else reboots 1 s after its boot, with the
daemon already locked on. In neither case may a sample from before the reboot be mixed with
one after it (the symptom: "ATTITUDE rejected: out_of_order").
"""

from __future__ import annotations

import contextlib
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

from rov_companion.lab.sim_mavlink import (
    DaemonProcess,
    daemon_process,
    parse_sitl_ready_line,
    read_csv_columns,
    read_line,
    run_cli,
    stop_process,
    write_service_config,
)

pytestmark = pytest.mark.integration

READY_TIMEOUT_S = 40.0
PASSTHROUGH_PARAMS = ("SERVO1_FUNCTION=61", "SERVO2_FUNCTION=62", "SERVO3_FUNCTION=63",
                      "SERVO4_FUNCTION=64", "RC_OVERRIDE_TIME=0.5")  # fmt: skip


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def sitl_started(
    work: Path, udp_port: int, tcp_port: int | None, params: tuple[str, ...] = ()
) -> Iterator[subprocess.Popen[str]]:
    """The SITL in real time on fixed ports, not waited for; stopped at the end."""
    cmd = [
        sys.executable, "-m", "sitl", "--listen", f"127.0.0.1:{udp_port}",
        "--ekf-delay-s", "2", "--seed", "3", "--truth-log", str(work / "truth.csv"),
        *(["--tcp", f"127.0.0.1:{tcp_port}"] if tcp_port is not None else []),
        *(a for p in params for a in ("--param", p)),
    ]  # fmt: skip
    with (work / "sitl.log").open("w") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True)
    try:
        yield proc
    finally:
        stop_process(proc)
        if proc.stdout is not None:
            proc.stdout.close()


def daemon_config(work: Path, udp_port: int, tcp_port: int | None, **sections: Any) -> Path:
    endpoint = f"tcp:127.0.0.1:{tcp_port}" if tcp_port is not None else None
    overrides: dict[str, Any] = {"setup": {"retry_s": 0.5}, **sections}
    if endpoint is not None:
        overrides["autopilot"] = {"endpoint": endpoint}
    return write_service_config(work, udp_port, overrides)


def events_named(daemon: DaemonProcess, name: str) -> list[dict[str, Any]]:
    return [e for e in daemon.events() if e.get("event") == name]


def estimator_rejections(daemon: DaemonProcess) -> list[str]:
    """Samples the estimator rejected: an old boot's sample after a new one's is one
    (out_of_order). Those the session held back as of another boot never reach it."""
    return [
        str(e["msg"])
        for e in events_named(daemon, "sample_rejected")
        if e.get("reason") not in ("held", "late")
    ]


def reboot_uptimes_s(truth_path: Path) -> list[float]:
    """Simulated time [s] since the previous boot at which each reboot began (truth log)."""
    truth = read_csv_columns(truth_path)
    down = truth["time_boot_ms"] < 0
    starts = np.nonzero(down & ~np.r_[False, down[:-1]])[0]
    return [float(truth["time_boot_ms"][i - 1]) / 1000.0 for i in starts]


@pytest.mark.parametrize("transport", ["udp", "tcp"])
def test_started_together_the_set_up_reboot_is_seen_and_the_daemon_gets_ready(
    tmp_path: Path, transport: str
) -> None:
    udp_port = free_port(socket.SOCK_DGRAM)
    tcp_port = free_port(socket.SOCK_STREAM) if transport == "tcp" else None
    config = daemon_config(
        tmp_path,
        udp_port,
        tcp_port,
        setup={"set_params": True, "allow_reboot": True, "rc_override_time_s": 0.5,
               "retry_s": 0.5},
    )  # fmt: skip
    started = time.monotonic()
    with sitl_started(tmp_path, udp_port, tcp_port) as sitl, daemon_process(config) as daemon:
        parse_sitl_ready_line(read_line(sitl, 20.0))
        daemon.wait_for(lambda e: e.get("event") == "vehicle_ready", READY_TIMEOUT_S, "ready")
        ready_s = time.monotonic() - started
        ground = f"udpout:127.0.0.1:{daemon.ground_port}"
        start = run_cli("start", "--connect", ground, timeout_s=30.0)
        assert start.returncode == 0, start.stderr
        daemon.wait_mode("tracking", 20.0)
        time.sleep(2.0)
        assert run_cli("stop", "--connect", ground).returncode == 0
        daemon.wait_mode("idle", 10.0)
        rebooted = [e["msg"] for e in events_named(daemon, "vehicle_rebooted")]
        rejected = estimator_rejections(daemon)
    uptimes = reboot_uptimes_s(tmp_path / "truth.csv")
    truth = read_csv_columns(tmp_path / "truth.csv")
    print(
        f"\npower-on over {transport}: reboot {uptimes[0]:.1f} s after boot, seen as "
        f"{rebooted}; ready {ready_s:.1f} s after start-up"
    )
    # One reboot, the set-up's: before the vehicle was ever armed. Its uptime is the set-up's
    # wall time (the daemon paces the parameter exchange on its clock, the idle lockstep clock
    # runs at 1x wall): about 1 s on a quiet machine, 5.0 s over TCP beside two CPU-bound
    # processes, 16.0 s at load average 12 on the 2 cores; printed, not bounded.
    assert len(uptimes) == 1
    down = np.nonzero(truth["time_boot_ms"] < 0)[0]
    assert np.all(np.nonzero(truth["armed"] > 0)[0] > down[-1])
    assert len(rebooted) == 1 and rebooted[0].startswith("autopilot rebooted (")
    assert rejected == []  # nothing of the old boot was mixed with the new one
    tracked = truth["servo1_us"][truth["armed"] > 0]
    assert np.count_nonzero((tracked > 1000) & (tracked != 1500)) > 10  # the thrusters moved


def test_autopilot_rebooted_1_s_after_boot_is_seen_and_set_up_again(tmp_path: Path) -> None:
    """Passthrough already set; the daemon is locked on when someone reboots the autopilot 1 s
    after its boot: a step back of its clock of about a second, no gap in the heartbeat."""
    udp_port = free_port(socket.SOCK_DGRAM)
    config = daemon_config(tmp_path, udp_port, None)
    with daemon_process(config) as daemon:
        with sitl_started(tmp_path, udp_port, None, PASSTHROUGH_PARAMS) as sitl:
            parse_sitl_ready_line(read_line(sitl, 20.0))
            booted = time.monotonic()
            daemon.wait_for(lambda e: e.get("event") == "vehicle_locked", 5.0, "lock-on")
            gcs = mavutil.mavlink_connection(
                f"udpout:127.0.0.1:{udp_port}", source_system=254, source_component=190
            )
            try:
                time.sleep(max(0.0, booted + 1.0 - time.monotonic()))
                gcs.mav.command_long_send(1, 1, 246, 0, 1, 0, 0, 0, 0, 0, 0)
                rebooted_at = time.monotonic()
                event = daemon.wait_for(
                    lambda e: e.get("event") == "vehicle_rebooted", 10.0, "the reboot seen"
                )
                seen_s = time.monotonic() - rebooted_at
                daemon.wait_for(
                    lambda e: e.get("event") == "vehicle_ready" and daemon_ready_after(e, event),
                    READY_TIMEOUT_S,
                    "ready again",
                )
                ready_s = time.monotonic() - rebooted_at
            finally:
                gcs.close()
            rejected = estimator_rejections(daemon)
            held = len(events_named(daemon, "sample_rejected")) - len(rejected)
    uptimes = reboot_uptimes_s(tmp_path / "truth.csv")
    print(
        f"\nreboot {uptimes[0]:.1f} s after boot: seen after {seen_s:.1f} s ({event['msg']}), "
        f"ready again after {ready_s:.1f} s (EKF delay 2 s); {held} samples held back"
    )
    assert len(uptimes) == 1 and 0.8 <= uptimes[0] <= 2.0
    assert event["msg"] == "autopilot restarted (time_boot_ms stepped back)"
    assert seen_s < 5.0
    assert rejected == []


def daemon_ready_after(record: dict[str, Any], earlier: dict[str, Any]) -> bool:
    return float(record.get("ts", 0.0)) >= float(earlier.get("ts", 0.0))
