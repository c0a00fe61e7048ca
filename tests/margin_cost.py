"""What a margin costs the daemon (`rov_companion.daemon.margin_watch.margin_for`): the time of
one computation for the shipped service file at a few position ages, with and without the
compensation, after a first call (imports, the filter's Riccati solve, kept per noise figures);
then the margin of the shipped service file for the delays of the issue's latency cases
(tests/latency_flights.py: the figures the SITL applies, which the daemon measures within
10 ms), with and without a 50 ms thruster lag.

    python -m tests.margin_cost
"""

from __future__ import annotations

import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

from rov_companion.daemon.config_files import load_service_config
from rov_companion.daemon.margin_watch import margin_for

SHIPPED = Path(__file__).resolve().parents[1] / "configs" / "service.yaml"
REPEATS = 5
# (what, position age on its stamps, transport, actuation) [s]: tests/latency_flights.py's cases.
CASES = (
    ("position 150 ms late, overrides 50 ms late", 0.15, 0.0, 0.05),
    ("overrides 100 ms late", 0.0, 0.0, 0.1),
    ("every message 150 ms late", 0.0, 0.15, 0.0),
)


def main() -> int:
    config = load_service_config(SHIPPED)
    started = time.perf_counter()
    margin_for(config, 0.0)
    print(f"first call: {(time.perf_counter() - started) * 1e3:.0f} ms")
    for compensated in (False, True):
        c = config.compensation
        cfg = replace(config, compensation=replace(c, pairing=compensated, prediction=compensated))
        for age_s in (0.0, 0.05, 0.15, 0.2):
            times = []
            for _ in range(REPEATS):
                t0 = time.perf_counter()
                result = margin_for(cfg, age_s)
                times.append(time.perf_counter() - t0)
            assert result is not None
            print(f"compensation {'on ' if compensated else 'off'} age {age_s * 1e3:3.0f} ms: "
                  f"median {statistics.median(times) * 1e3:5.1f} ms, max {max(times) * 1e3:5.1f} "
                  f"ms; {result.text()}")  # fmt: skip
    for lag_s in (0.0, 0.05):
        lagged = replace(config, margin=replace(config.margin, thruster_lag_s=lag_s))
        for what, age_s, transport_s, actuation_s in CASES:
            result = margin_for(lagged, age_s, transport_s * 1e3, actuation_s * 1e3)
            assert result is not None
            print(f"{what}, thruster lag {lag_s * 1e3:.0f} ms: {result.text()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
