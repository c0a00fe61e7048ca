"""Benchmark: latency the daemon adds between a state message and the override it causes.

Runs the SITL (lockstep) and the daemon as separate processes on 127.0.0.1, flies the paper's
circle with autostart, and reads the daemon's per-step log. Its `latency_s` column is taken
inside the daemon, on the monotonic clock: from the moment the datagram that completed the
state (LOCAL_POSITION_NED + ATTITUDE of a tick) reached the daemon's DatagramProtocol, to the
moment the framed RC_CHANNELS_OVERRIDE was handed to the socket: decoding, estimator,
controller (observer, MPC solve), thrust curve, framing. The kernel's send is not part of it:
on a machine with two cores the sendto of a loopback datagram often returns only after the
woken receiver (the SITL) has had its turn, which says nothing about the daemon.

Prints one JSON object: percentiles over all steps and over the steady part (after
`--skip-s` seconds of trajectory, when the start transient's long solves are over), plus the
controller step time alone for comparison. `python -m rov_companion.latency_bench --help`.
"""

from __future__ import annotations

import argparse
import json
import selectors
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rov_companion.config import load_vehicle_config
from rov_companion.estimator import EstimatorParams

TARGET_P99_S = 0.005
_PASSTHROUGH = ("SERVO1_FUNCTION=61", "SERVO2_FUNCTION=62", "SERVO3_FUNCTION=63")
_PARAMS = (*_PASSTHROUGH, "SERVO4_FUNCTION=64", "RC_OVERRIDE_TIME=1")


def _vehicle_file() -> Path:
    return Path(__file__).resolve().parents[1] / "configs" / "vehicle.yaml"


def _start_sitl(truth: Path) -> tuple[subprocess.Popen[str], int]:
    cmd = [
        sys.executable, "-m", "sitl", "--listen", "127.0.0.1:0", "--lockstep",
        "--ekf-delay-s", "1", "--truth-log", str(truth),
        *(a for p in _PARAMS for a in ("--param", p)),
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    if proc.stdout is None:
        raise RuntimeError("no pipe to the SITL")
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        if not sel.select(30.0):
            proc.kill()
            raise RuntimeError("the SITL did not start")
    line = proc.stdout.readline()
    # "rov-sitl: udp 127.0.0.1:PORT"
    return proc, int(line.split("udp ", 1)[1].split()[0].rsplit(":", 1)[1])


def _service_file(folder: Path, port: int, controller: str, duration_s: float) -> Path:
    vehicle = _vehicle_file()
    load_vehicle_config(vehicle)
    data: dict[str, Any] = {
        "vehicle": str(vehicle),
        "autopilot": {"endpoint": f"udpout:127.0.0.1:{port}"},
        "ground": {"endpoint": None},
        "loop": {"controller": controller},
        "estimator": {"pos_std_m": EstimatorParams().pos_std_m},
        "tracking": {
            "trajectory": {"shape": "circle", "radius_m": 5.0, "duration": duration_s},
            "autostart": True,
            "on_end": "neutral",
        },
        "log": {"csv_path": str(folder / "steps.csv"), "level": "warning"},
    }
    path = folder / "service.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _stop(proc: subprocess.Popen[Any]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)


def _columns(path: Path) -> dict[str, np.ndarray[Any, Any]]:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    rows = [r.split(",") for r in lines[1:] if r.count(",") == len(header) - 1]
    keep = ("traj_time_s", "latency_s", "step_time_s", "solve_time_s", "iterations")
    return {k: np.array([float(r[header.index(k)]) for r in rows]) for k in keep}


def _percentiles(values_s: np.ndarray[Any, Any]) -> dict[str, float]:
    v = values_s[np.isfinite(values_s)] * 1e3
    if v.size == 0:
        return {"n": 0}
    return {
        "n": int(v.size),
        "p50_ms": round(float(np.percentile(v, 50)), 3),
        "p90_ms": round(float(np.percentile(v, 90)), 3),
        "p99_ms": round(float(np.percentile(v, 99)), 3),
        "max_ms": round(float(v.max()), 3),
    }


def run(controller: str, duration_s: float, skip_s: float, folder: Path) -> dict[str, Any]:
    """Fly once and return the figures (see module docstring)."""
    sitl, port = _start_sitl(folder / "truth.csv")
    try:
        cfg = _service_file(folder, port, controller, duration_s)
        started = time.monotonic()
        daemon = subprocess.Popen(
            [sys.executable, "-m", "rov_companion", "run", "--config", str(cfg)],
            stderr=subprocess.DEVNULL,
        )
        try:
            steps_path = folder / "steps.csv"
            expected = round(duration_s / 0.1)
            deadline = started + 60.0 + duration_s
            while time.monotonic() < deadline:
                if steps_path.exists() and len(steps_path.read_text().splitlines()) > expected:
                    break
                time.sleep(0.2)
        finally:
            _stop(daemon)
    finally:
        _stop(sitl)
    cols = _columns(folder / "steps.csv")
    steady = cols["traj_time_s"] >= skip_s
    p99_steady = _percentiles(cols["latency_s"][steady]).get("p99_ms", float("inf"))
    return {
        "controller": controller,
        "trajectory_s": duration_s,
        "steady_after_s": skip_s,
        "latency_all": _percentiles(cols["latency_s"]),
        "latency_steady": _percentiles(cols["latency_s"][steady]),
        "controller_step_steady": _percentiles(cols["step_time_s"][steady]),
        "target_p99_ms": TARGET_P99_S * 1e3,
        "meets_target": bool(p99_steady <= TARGET_P99_S * 1e3),
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m rov_companion.latency_bench",
        description="Latency the daemon adds from state received to override sent (JSON).",
    )
    p.add_argument("--controller", default="dobmpc", choices=("dobmpc", "mpc", "pid"))
    p.add_argument("--duration", type=float, default=120.0, help="trajectory seconds (120)")
    p.add_argument("--skip-s", type=float, default=5.0, help="start transient left out (5)")
    p.add_argument("--out", help="folder for the logs (default: a temporary one)")
    p.add_argument("--check", action="store_true", help="exit 1 if the steady p99 misses 5 ms")
    args = p.parse_args(argv)
    if args.out:
        folder = Path(args.out)
        folder.mkdir(parents=True, exist_ok=True)
        result = run(args.controller, args.duration, args.skip_s, folder)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            result = run(args.controller, args.duration, args.skip_s, Path(tmp))
    print(json.dumps(result))
    return 1 if args.check and not result["meets_target"] else 0


if __name__ == "__main__":
    sys.exit(main())
