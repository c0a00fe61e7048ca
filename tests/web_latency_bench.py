"""Benchmark: the daemon's state-to-override latency with its web page open in N browsers.

`python -m tests.web_latency_bench [--browsers 5] [--duration 120] [--lockstep]` runs the SITL
and the daemon with its page (the BlueOS extension's telemetry rate and real-time control
loop), opens the page in N headless Chromium browsers (each with the token, each following
the events), starts the paper's circle from the first browser's Start button and flies it
to the end. The figures are the daemon's `latency_s` (see `rov_companion.lab.latency_bench`:
state datagram in -> override handed to the socket, taken inside the daemon) over the steady
part, and how often each page redrew its path plot, as one JSON object. Real time by default
(as on a vehicle, where the telemetry the pages draw comes at its wall-clock rate).

The browsers stand for operators' computers on the surface; here they share the machine's
cores with the daemon, so they run at the lowest CPU priority (`--browser-nice 19`, the
default; 0 to let them compete with the daemon as equals). The load average of the
machine is printed with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from rov_companion.lab.latency_bench import TARGET_P99_S, percentiles
from rov_companion.lab.sim_mavlink import read_csv_columns
from tests.webstack import REPO_ROOT, chromium, wait_until, web_stack

BLUEOS_DEFAULTS = REPO_ROOT / "blueos/defaults/service.yaml"


def _text(driver: Any, element_id: str) -> str:
    return str(driver.find_element("id", element_id).get_attribute("textContent"))


def run(
    browsers: int, duration_s: float, skip_s: float, lockstep: bool, folder: Path, nice: int
) -> dict[str, Any]:
    defaults = yaml.safe_load(BLUEOS_DEFAULTS.read_text())
    overrides = {
        "telemetry": {"period_s": defaults["telemetry"]["period_s"]},
        "loop": {"realtime_priority": defaults["loop"]["realtime_priority"]},
        "tracking": {
            "trajectory": {"shape": "circle", "radius_m": 5.0, "duration": duration_s},
            "on_end": "neutral",
        },
    }
    drivers: list[Any] = []
    with web_stack(folder, lockstep=lockstep, overrides=overrides) as stack:
        try:
            for k in range(browsers):
                driver = chromium(folder / f"chromium{k}", nice)
                driver.get(f"{stack.url}?token={stack.token}")
                drivers.append(driver)
            for driver in drivers:
                wait_until(lambda d=driver: "vehicle=ready" in _text(d, "status"), 60, "ready")
                wait_until(lambda d=driver: _text(d, "mode") == "idle", 10, "idle shown")
            if drivers:
                drivers[0].find_element("id", "start").click()
            else:
                ok, answer = stack.http("POST", "api/command/start", token=stack.token)
                assert ok == 200 and answer["ok"], answer
            stack.daemon.wait_mode("tracking", 20.0)
            start_s = time.monotonic()
            stack.daemon.wait_mode("idle", duration_s * 1.5 + 30.0)
            flown_s = time.monotonic() - start_s
            load = os.getloadavg()
            stops = [e["msg"] for e in stack.daemon.events() if e.get("event") == "mode"]
            ended = next((m for m in reversed(stops) if m.startswith("mode stopping")), "")
            draws = [int(d.find_element("id", "path").get_attribute("data-draws")) for d in drivers]
            modes = [_text(d, "mode") for d in drivers]
        finally:
            for driver in drivers:
                driver.quit()
    cols = read_csv_columns(folder / "steps.csv")
    traj_t = cols["traj_time_s"].astype(float)
    latency = cols["latency_s"].astype(float)
    steady = percentiles(latency[traj_t >= skip_s])
    step_time = cols["step_time_s"].astype(float)
    return {
        "browsers": browsers,
        "browser_nice": nice,
        "lockstep": lockstep,
        "load_average_1_5_15": [round(x, 2) for x in load],
        "telemetry_period_s": defaults["telemetry"]["period_s"],
        "realtime_priority": defaults["loop"]["realtime_priority"],
        "trajectory_s": duration_s,
        "wall_s": round(flown_s, 1),
        "ended": ended.removeprefix("mode stopping: "),
        "steady_after_s": skip_s,
        "latency_all": percentiles(latency),
        "latency_steady": steady,
        # The controller step alone (observer, MPC solve) is part of the latency.
        "controller_step_steady": percentiles(step_time[traj_t >= skip_s]),
        "path_plot_draws_per_browser": draws,
        "mode_shown_at_end": modes,
        "target_p99_ms": TARGET_P99_S * 1e3,
        "meets_target": bool(steady.get("p99_ms", float("inf")) <= TARGET_P99_S * 1e3),
    }


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.web_latency_bench", description=__doc__)
    p.add_argument("--browsers", type=int, default=5, help="pages open (5)")
    p.add_argument("--duration", type=float, default=120.0, help="trajectory seconds (120)")
    p.add_argument("--skip-s", type=float, default=5.0, help="start transient left out (5)")
    p.add_argument("--lockstep", action="store_true", help="SITL in lockstep (default: real time)")
    p.add_argument("--browser-nice", type=int, default=19, help="browsers' nice value (19)")
    p.add_argument(
        "--baseline", action="store_true", help="first the same flight with no browser open"
    )
    p.add_argument("--repeat", type=int, default=1, help="flights of each kind, alternating (1)")
    p.add_argument("--out", help="folder for the logs (default: a temporary one)")
    args = p.parse_args(argv)
    kinds = ([0] if args.baseline else []) + [args.browsers]
    for k, browsers in enumerate(kinds * args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(args.out) / f"{k}-browsers{browsers}" if args.out else Path(tmp)
            result = run(
                browsers, args.duration, args.skip_s, args.lockstep, folder, args.browser_nice
            )
        print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
