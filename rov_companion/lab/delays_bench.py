"""Benchmark: what measuring the delays (`rov_companion.daemon.delays`) adds to a control step.

Per control period of 0.1 s the daemon's delay meter takes one ATTITUDE (and, once a second, a
TIMESYNC request and its answer), one override sent, ten SERVO_OUTPUT_RAW (100 Hz, twice the
default `delays.servo_output_interval_s`), and is asked for the horizon twice (the reference
and the prediction). This times exactly that work,
on pymavlink messages as decoded, against an autopilot whose overrides show 50 ms later.
Prints JSON: the per-period cost [us] (median, p99, max) over `--periods` periods.
`python -m rov_companion.lab.delays_bench`.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.daemon.delays import DelayMeter
from rov_companion.mavlink.session_types import Passthrough

OUTPUTS = tuple(Passthrough(n, 10 + n) for n in range(1, 5))


def period_times_s(periods: int) -> np.ndarray:
    """The meter's work in each control period [s] (module docstring)."""
    meter = DelayMeter(OUTPUTS, timesync_period_s=1.0, window=15)
    times = np.empty(periods)
    shown = [1500] * 4
    history: list[tuple[int, list[int]]] = []
    for k in range(periods):
        now_ms = 1000 + 100 * k
        now_s = now_ms * 1e-3
        pwm = {10 + n: 1500 + (37 * k + 11 * n) % 300 - 150 for n in range(1, 5)}
        attitude = mav.MAVLink_attitude_message(now_ms, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0)
        servos = []
        for j in range(10):
            t_us = (now_ms + 10 * j) * 1000
            while history and history[0][0] <= t_us:
                shown = history.pop(0)[1]
            servos.append(mav.MAVLink_servo_output_raw_message(t_us, 0, *shown, *([0] * 12)))
        started = time.perf_counter()
        for request in meter.on_attitude(attitude.time_boot_ms, now_s, now_ms * 1_000_000):
            meter.on_timesync(mav.MAVLink_timesync_message(now_ms * 1_000_000, request.ts1), now_s)
        for _ in range(2):  # CoreState.latency_ms: the reference's and the prediction's
            _ = (meter.transport_ms or 0.0) + (meter.actuation_ms or 0.0)
        meter.on_override(pwm, now_s)
        for msg in servos:
            meter.on_servo_output_raw(msg)
        times[k] = time.perf_counter() - started
        history.append(((now_ms + 50) * 1000, [pwm[10 + n] for n in range(1, 5)]))
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=20_000)
    args = parser.parse_args(argv)
    t_us = period_times_s(args.periods) * 1e6
    report = {
        "periods": args.periods,
        "per_period_us": {
            "p50": round(float(np.percentile(t_us, 50)), 2),
            "p99": round(float(np.percentile(t_us, 99)), 2),
            "max": round(float(np.max(t_us)), 2),
        },
    }
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
