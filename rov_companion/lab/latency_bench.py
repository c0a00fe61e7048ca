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
controller step time alone for comparison. `python -m rov_companion.lab.latency_bench --help`.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rov_companion.lab.sim_mavlink import (
    daemon_process,
    read_csv_columns,
    sitl_process,
    write_service_config,
)

TARGET_P99_S = 0.005
_PARAMS = (
    "SERVO1_FUNCTION=61",
    "SERVO2_FUNCTION=62",
    "SERVO3_FUNCTION=63",
    "SERVO4_FUNCTION=64",
    "RC_OVERRIDE_TIME=1",
)


def percentiles(values_s: np.ndarray[Any, Any]) -> dict[str, float]:
    """n, p50, p90, p99 and max [ms] of the finite values [s]."""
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


def run(
    controller: str,
    duration_s: float,
    skip_s: float,
    folder: Path,
    realtime_priority: int | None = None,
) -> dict[str, Any]:
    """Fly once and return the figures (see module docstring); `realtime_priority`: the
    daemon's `loop.realtime_priority`."""
    with sitl_process(folder, params=_PARAMS, stderr_path=folder / "sitl.log") as sitl:
        overrides = {
            "ground": {"endpoint": None},
            "loop": {"controller": controller, "realtime_priority": realtime_priority},
            "tracking": {
                "trajectory": {"shape": "circle", "radius_m": 5.0, "duration": duration_s},
                "autostart": True,
                "on_end": "neutral",
            },
        }
        config = write_service_config(folder, sitl.port, overrides)
        with daemon_process(config) as daemon:
            # Set-up, then the whole trajectory: it ends in neutral, release and idle.
            daemon.wait_mode("tracking", timeout_s=60.0)
            daemon.wait_mode("idle", timeout_s=duration_s + 30.0)
    cols = {
        k: v.astype(float)
        for k, v in read_csv_columns(folder / "steps.csv").items()
        if k in ("traj_time_s", "latency_s", "step_time_s")
    }
    steady = cols["traj_time_s"] >= skip_s
    p99_steady = percentiles(cols["latency_s"][steady]).get("p99_ms", float("inf"))
    return {
        "controller": controller,
        "realtime_priority": realtime_priority,
        "trajectory_s": duration_s,
        "steady_after_s": skip_s,
        "latency_all": percentiles(cols["latency_s"]),
        "latency_steady": percentiles(cols["latency_s"][steady]),
        "controller_step_steady": percentiles(cols["step_time_s"][steady]),
        "target_p99_ms": TARGET_P99_S * 1e3,
        "meets_target": bool(p99_steady <= TARGET_P99_S * 1e3),
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m rov_companion.lab.latency_bench",
        description="Latency the daemon adds from state received to override sent (JSON).",
    )
    p.add_argument("--controller", default="dobmpc", choices=("dobmpc", "mpc", "pid"))
    p.add_argument("--duration", type=float, default=120.0, help="trajectory seconds (120)")
    p.add_argument("--skip-s", type=float, default=5.0, help="start transient left out (5)")
    p.add_argument("--out", help="folder for the logs (default: a temporary one)")
    p.add_argument("--check", action="store_true", help="exit 1 if the steady p99 misses 5 ms")
    p.add_argument(
        "--realtime-priority",
        type=int,
        metavar="N",
        help="the daemon's loop.realtime_priority (SCHED_FIFO 1..99; default: none)",
    )
    args = p.parse_args(argv)
    fly = (args.controller, args.duration, args.skip_s)
    if args.out:
        folder = Path(args.out)
        folder.mkdir(parents=True, exist_ok=True)
        result = run(*fly, folder, args.realtime_priority)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            result = run(*fly, Path(tmp), args.realtime_priority)
    print(json.dumps(result))
    return 1 if args.check and not result["meets_target"] else 0


if __name__ == "__main__":
    sys.exit(main())
