"""Flights over MAVLink with actuation and transport latency: SITL + daemon + CLI processes.

The paper's circle (120 s), flown in lockstep by the real SITL (`sitl.latency`,
`sitl.navigation`) and the real daemon with the shipped service file (only the endpoints and
the set-up of a cold SITL laid over it, as in every `sim_mavlink` flight: the compensation is
the file's, fed by the delays the daemon measures). The error is the SITL's truth over
[30 s, 120 s]; the delays measured are the daemon's own (its step log's `transport_ms` and
`actuation_ms`, the medians it flies with), against what the SITL applies.

`python -m tests.latency_flights` prints the table (each flight takes 25-40 s of wall time);
`tests/integration/test_latency_flights.py` holds its bounds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rov_companion.lab import sim_mavlink
from rov_companion.lab.sim_metrics import tracking_metrics
from rov_companion.trajectory.files import load_trajectory
from tests.results_pages import FlightTable, flights_main, markers

REPO = Path(__file__).resolve().parents[1]
PAPER_CIRCLE = REPO / "configs" / "trajectories" / "paper_circle.yaml"
BLUEROV2_WORLD = REPO / "configs" / "worlds" / "bluerov2.yaml"
BLUEROV2_VEHICLE = REPO / "configs" / "vehicles" / "bluerov2.yaml"
WINDOW_S = (30.0, 120.0)
LATE_5HZ_NOISY = ("--nav-pos-latency-s", "0.15", "--nav-pos-rate-hz", "5", "--noise-pos-m", "0.01")
ON_TIME_5HZ_NOISY = ("--nav-pos-rate-hz", "5", "--noise-pos-m", "0.01")


@dataclass(frozen=True)
class Case:
    """One flight: the SITL's flags, the latencies it applies [ms] and the daemon's vehicle."""

    label: str
    controller: str
    sitl_args: tuple[str, ...]
    actuation_ms: float
    transport_ms: float
    vehicle_file: Path | None = None
    # Laid over the service file (None: the file as shipped, but for the endpoints and set-up).
    service: dict[str, Any] | None = None
    # Lockstep time-outs allowed (a state the daemon waits on is answered with a wait, so
    # none); the integration test holds each flight to it, the table prints the count.
    lockstep_timeouts: int = 0


def _latency(actuation_s: float, transport_s: float) -> tuple[str, ...]:
    return ("--actuation-latency-s", str(actuation_s), "--transport-latency-s", str(transport_s))


CASE_A = (
    "position 150 ms late 5 Hz 1 cm, overrides 50 ms late",
    LATE_5HZ_NOISY + _latency(0.05, 0.0),
)
CASE_B = ("overrides 100 ms late, navigation on time", _latency(0.1, 0.0))
CASE_C = ("every message 150 ms late, position 5 Hz 1 cm", ON_TIME_5HZ_NOISY + _latency(0.0, 0.15))
DVL_BLUEROV2 = (
    "--config", str(BLUEROV2_WORLD), "--navigation", "dvl", "--noise-pos-m", "0.01",
    "--latency", "navigator",
)  # fmt: skip
DVL_LABEL = "BlueROV2 world, dvl preset 1 cm, navigator"
CASES = (
    Case(CASE_A[0], "dobmpc", CASE_A[1], 50.0, 0.0),
    Case(CASE_A[0], "mpc", CASE_A[1], 50.0, 0.0),
    Case(CASE_B[0], "dobmpc", CASE_B[1], 100.0, 0.0),
    Case(CASE_C[0], "dobmpc", CASE_C[1], 0.0, 150.0),
    Case(CASE_C[0], "mpc", CASE_C[1], 0.0, 150.0),
    # The navigator preset: 3 ms + U[0, 20 ms] actuation (mean 13), 1 ms + U[0, 1 ms] transport.
    # The dvl preset's gaps (1/6 s +-50 %, 2 % lost, 150-200 ms late) within the shipped
    # file's estimator.max_age_ms (1000 ms).
    *(
        Case(DVL_LABEL, controller, DVL_BLUEROV2, 13.0, 1.5, BLUEROV2_VEHICLE)
        for controller in ("dobmpc", "mpc")
    ),
)


@dataclass(frozen=True)
class Flight:
    case: Case
    pos_rms_m: float  # NaN when the daemon stopped the flight before the window
    pos_max_m: float
    transport_ms: float  # the daemon's measurement at the last step (median of its window)
    actuation_ms: float
    lockstep_timeouts: int
    stopped: str = ""


def fly(case: Case, work_dir: Path, seed: int = 1) -> Flight:
    trajectory = load_trajectory(PAPER_CIRCLE)
    log = sim_mavlink.fly(
        case.controller, PAPER_CIRCLE, trajectory, work_dir, seed, case.sitl_args,
        case.service or {},
        vehicle_file=case.vehicle_file,
    )  # fmt: skip
    timeouts = log.lockstep_timeouts
    assert timeouts is not None
    steps = sim_mavlink.read_csv_columns(work_dir / "steps.csv")
    tracking = steps["mode"] == "tracking"
    transport = float(np.asarray(steps["transport_ms"])[tracking][-1])
    actuation = float(np.asarray(steps["actuation_ms"])[tracking][-1])
    if log.stop_reason:
        nan = float("nan")
        return Flight(case, nan, nan, transport, actuation, timeouts, log.stop_reason)
    m = tracking_metrics(log.time_s, log.eta_true, log.eta_ref, WINDOW_S)
    return Flight(case, m["pos_err_rms_m"], m["pos_err_max_m"], transport, actuation, timeouts)


def row(f: Flight) -> str:
    c = f.case
    errors = f"stopped: {f.stopped} | -" if f.stopped else (
        f"{f.pos_rms_m * 1e3:.2f} | {f.pos_max_m * 1e3:.1f}"
    )  # fmt: skip
    return (
        f"| {c.label} | {c.controller.upper()} | {errors} | "
        f"{c.transport_ms:g} / {f.transport_ms:.1f} | {c.actuation_ms:g} / {f.actuation_ms:.1f} | "
        f"{f.lockstep_timeouts} |"
    )


HEADER = (
    "| SITL | controller | RMS [mm] | max [mm] | transport applied / measured [ms] | "
    "actuation applied / measured [ms] | lockstep time-outs |",
    "|---|---|---|---|---|---|---|",
)


PAGE = REPO / "docs" / "results" / "navigation.md"
SECTION = "latency-flights"
BEGIN, END = markers(SECTION)
TABLE = FlightTable(
    __doc__.splitlines()[0], "out/latency_flights", HEADER, CASES,
    lambda case, work_dir: row(fly(case, work_dir)), PAGE, SECTION,
)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    return flights_main(TABLE, argv)


if __name__ == "__main__":
    raise SystemExit(main())
