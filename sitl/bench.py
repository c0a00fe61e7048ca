"""Lockstep speed benchmark: the paper's 120 s scenario against a stand-in companion at 10 Hz.

Starts the SITL as a real process (`python -m sitl --lockstep` on a free loopback port) and
plays a minimal companion over UDP with pymavlink's codec: it asks for LOCAL_POSITION_NED at
the companion rate and answers each one with an RC_CHANNELS_OVERRIDE on the passthrough
channels of the four horizontal thrusters, as the real daemon would. Prints one JSON object:
simulated seconds, wall seconds, the CPU seconds of the two processes (the wall time on a
machine they have to themselves: they take turns), the real-time factor and the
state-to-override round trip.

    python -m sitl.bench [--duration-s 120] [--rate-hz 10]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.link import decode_datagram
from sitl.truthlog import read_truth_log

BUDGET_WALL_S: Final = 4.0
_PASSTHROUGH_CHANNELS: Final = (9, 10, 11, 12)
_GCS_SYSID: Final = 255
_COMPANION_COMPID: Final = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
_IGNORE: Final = 65535  # RC_CHANNELS_OVERRIDE: leave this channel alone


def _process_cpu_s(pid: int | None) -> float:
    """User + system CPU seconds of process `pid` so far (Linux /proc; 0 without a pid)."""
    if pid is None:
        return 0.0
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def start_sitl(args: Sequence[str], timeout_s: float = 10.0) -> tuple[subprocess.Popen[str], int]:
    """Start `python -m sitl ARGS --listen 127.0.0.1:0`; returns the process and its UDP port."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl", "--listen", "127.0.0.1:0", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    stdout = proc.stdout
    ready, _, _ = select.select([stdout], [], [], timeout_s) if stdout else ([], [], [])
    line = stdout.readline() if ready and stdout else ""
    if not line.startswith("rov-sitl: udp "):
        proc.kill()
        proc.wait()
        raise RuntimeError(f"SITL did not start within {timeout_s} s: {line!r}")
    return proc, int(line.split()[2].rpartition(":")[2])


def _percentile(sorted_values: list[float], q: float) -> float:
    return sorted_values[round(q * (len(sorted_values) - 1))]


class StandInCompanion:
    """The smallest companion: GCS heartbeat, rate request, one override per state message."""

    def __init__(self, port: int, rate_hz: float) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.connect(("127.0.0.1", port))
        self._mav = mavlink.MAVLink(None, srcSystem=_GCS_SYSID, srcComponent=_COMPANION_COMPID)
        self._rate_hz = rate_hz

    def close(self) -> None:
        self._sock.close()

    def _send(self, msg: mavlink.MAVLink_message) -> None:
        self._sock.send(msg.pack(self._mav))
        self._mav.seq = (self._mav.seq + 1) % 256

    def _heartbeat(self) -> None:
        self._send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
            )
        )

    def _override(self, time_boot_ms: int) -> None:
        # A slow sweep on each thruster: enough to move the vehicle, deterministic.
        t_s = time_boot_ms / 1000.0
        pulses = [
            round(1500 + 120 * math.sin(2 * math.pi * t_s / 20.0 + k * math.pi / 2))
            for k in range(len(_PASSTHROUGH_CHANNELS))
        ]
        channels = [_IGNORE] * 8 + [0] * 10
        for ch, pwm in zip(_PASSTHROUGH_CHANNELS, pulses, strict=True):
            channels[ch - 1] = pwm
        self._send(mavlink.MAVLink_rc_channels_override_message(1, 1, *channels))

    def _states(self, timeout_s: float) -> list[int]:
        """time_boot_ms of the LOCAL_POSITION_NED messages in the next datagram(s)."""
        self._sock.settimeout(timeout_s)
        data = self._sock.recv(65535)
        return [
            m.time_boot_ms for m, _ in decode_datagram(data) if m.get_type() == "LOCAL_POSITION_NED"
        ]

    def run(self, duration_s: float, sitl_pid: int | None = None) -> dict[str, Any]:
        """The lockstep flight of `duration_s`; with `sitl_pid`, also the CPU seconds the two
        processes spent on it (`cpu_s`: this one's and the SITL's, from /proc)."""
        self._heartbeat()
        interval_us = 1e6 / self._rate_hz
        self._send(
            mavlink.MAVLink_command_long_message(
                1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, interval_us, 0, 0, 0, 0, 0,
            )
        )  # fmt: skip
        states: list[int] = []
        while not states:
            states = self._states(timeout_s=10.0)
        first = states[0]
        start_wall = time.perf_counter()
        start_cpu_s = time.process_time() + _process_cpu_s(sitl_pid)
        round_trips_s: list[float] = []
        answers = 0
        last = first
        while last - first < duration_s * 1000.0:
            self._override(last)
            answers += 1
            if answers % round(self._rate_hz) == 0:
                self._heartbeat()
            sent_wall = time.perf_counter()
            states = []
            while not states:
                states = self._states(timeout_s=5.0)
            round_trips_s.append(time.perf_counter() - sent_wall)
            last = states[-1]
        wall_s = time.perf_counter() - start_wall
        cpu_s = time.process_time() + _process_cpu_s(sitl_pid) - start_cpu_s
        round_trips_s.sort()
        return {
            "simulated_s": (last - first) / 1000.0,
            "wall_s": round(wall_s, 3),
            "cpu_s": round(cpu_s, 3),
            "real_time_factor": round((last - first) / 1000.0 / wall_s, 2),
            "overrides_sent": answers,
            "round_trip_ms_p50": round(1e3 * _percentile(round_trips_s, 0.5), 3),
            "round_trip_ms_p99": round(1e3 * _percentile(round_trips_s, 0.99), 3),
        }


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sitl.bench", description=__doc__.splitlines()[0])
    p.add_argument("--duration-s", type=float, default=120.0, help="simulated seconds")
    p.add_argument("--rate-hz", type=float, default=10.0, help="companion rate = 1 / step")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        truth = Path(tmp) / "truth.csv"
        proc, port = start_sitl(
            [
                "--lockstep",
                "--lockstep-step-s", str(1.0 / args.rate_hz),
                "--ekf-delay-s", "0",
                "--truth-log", str(truth),
                *(f"--param=SERVO{n}_FUNCTION={50 + ch}"
                  for n, ch in enumerate(_PASSTHROUGH_CHANNELS, start=1)),
            ]
        )  # fmt: skip
        companion = StandInCompanion(port, args.rate_hz)
        try:
            result = companion.run(args.duration_s, proc.pid)
        finally:
            companion.close()
            proc.terminate()
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        log = read_truth_log(truth)
    result["truth_rows"] = len(log["time_s"])
    result["distance_travelled_m"] = round(
        float(sum(math.hypot(dx, dy) for dx, dy in zip(
            log["x_m"][1:] - log["x_m"][:-1], log["y_m"][1:] - log["y_m"][:-1], strict=True
        ))), 3,
    )  # fmt: skip
    result["budget_wall_s"] = BUDGET_WALL_S * args.duration_s / 120.0
    result["within_budget"] = result["wall_s"] <= result["budget_wall_s"]
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
