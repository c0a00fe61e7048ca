"""Flights over MAVLink with late, slow and noisy navigation: SITL + daemon + CLI processes.

The paper's circle (120 s), flown in lockstep by the real SITL and daemon, for the navigation
cases of the table of docs/results/navigation.md; the error is the SITL's truth over [30 s,
120 s]. Run `python -m tests.navigation_flights` for the table (a few minutes: each flight
takes 20-40 s; `--write` also writes it between the page's ``navigation-flights`` markers);
`tests/integration/test_navigation_flights.py` holds its figures.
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
PAGE = REPO / "docs" / "results" / "navigation.md"
SECTION = "navigation-flights"
BEGIN, END = markers(SECTION)
PAPER_CIRCLE = REPO / "configs" / "trajectories" / "paper_circle.yaml"
WINDOW_S = (30.0, 120.0)
NO_COMPENSATION: dict[str, Any] = {"pairing": False, "prediction": False}
COMPENSATION: dict[str, Any] = {"pairing": True, "prediction": True}


@dataclass(frozen=True)
class Case:
    """One flight: controller, SITL navigation flags, daemon compensation (None: the
    configuration's) and other daemon settings."""

    label: str
    controller: str
    sitl_args: tuple[str, ...]
    compensation: dict[str, Any] | None = None
    service: dict[str, Any] | None = None
    # Lockstep time-outs allowed: none (a state the daemon waits on is answered with a wait).
    lockstep_timeouts: int = 0


LATE_10HZ = ("--nav-pos-latency-s", "0.15", "--nav-pos-rate-hz", "10")
LATE_5HZ_NOISY = ("--nav-pos-latency-s", "0.15", "--nav-pos-rate-hz", "5", "--noise-pos-m", "0.01")
DVL_NOISY = ("--navigation", "dvl", "--noise-pos-m", "0.01")
# Position every 1/6 s +-50 %, 2 % lost, 150-200 ms late: gaps beyond the built-in 0.5 s limits
# (the shipped file's estimator.max_age_ms is 1000 ms, as here). The stale limit also runs on
# the wall clock, and a lockstep flight on a loaded machine runs slower than real time: 3 s.
SLOW_POSITION: dict[str, Any] = {"safety": {"stale_periods": 30}, "estimator": {"max_age_ms": 1000}}
# The daemon refuses to start a loop outside its delay margin (`rov_companion.daemon.margin_watch`):
# the uncompensated DOBMPC with a 150 ms late position is; these rows fly it to show why.
FLY_ANYWAY: dict[str, Any] = {"margin": {"on_outside": "warn"}}
CASES = (
    Case("on time, 10 Hz", "dobmpc", (), COMPENSATION),
    Case("150 ms late, 10 Hz", "dobmpc", LATE_10HZ, COMPENSATION),
    Case("150 ms late, 10 Hz, no compensation", "dobmpc", LATE_10HZ, NO_COMPENSATION, FLY_ANYWAY),
    Case("150 ms late, 5 Hz, 1 cm", "dobmpc", LATE_5HZ_NOISY, COMPENSATION),
    Case(
        "150 ms late, 5 Hz, 1 cm, no compensation",
        "dobmpc",
        LATE_5HZ_NOISY,
        NO_COMPENSATION,
        FLY_ANYWAY,
    ),
    Case("150 ms late, 5 Hz, 1 cm", "mpc", LATE_5HZ_NOISY, NO_COMPENSATION),
    Case("150 ms late, 5 Hz, 1 cm, prediction", "mpc", LATE_5HZ_NOISY, COMPENSATION),
    # The daemon waits for some of the dvl flight's positions: it answers those states with a
    # wait (`sitl.lockstep` rule 5), so no time-out.
    Case("dvl preset, 1 cm", "dobmpc", DVL_NOISY, COMPENSATION, SLOW_POSITION),
    Case("dvl preset, 1 cm", "mpc", DVL_NOISY, NO_COMPENSATION, SLOW_POSITION),
)


@dataclass(frozen=True)
class Flight:
    case: Case
    pos_rms_m: float  # NaN when the daemon stopped the flight before the window
    pos_max_m: float
    step_periods_ms: np.ndarray  # differences of the steps' time_boot_ms
    stopped: str = ""  # why the daemon stopped it early (its loop guard), "" if it flew on
    stopped_at_s: float = float("nan")


def fly(case: Case, work_dir: Path, seed: int = 1) -> Flight:
    trajectory = load_trajectory(PAPER_CIRCLE)
    overrides = dict(case.service or {})
    if case.compensation is not None:
        overrides["compensation"] = case.compensation
    log = sim_mavlink.fly(
        case.controller, PAPER_CIRCLE, trajectory, work_dir, seed, case.sitl_args, overrides
    )
    # A lockstep flight waits for each of the daemon's replies; a time-out more than the case
    # allows (a late reply) fails the flight.
    timeouts = log.lockstep_timeouts
    assert timeouts is not None and timeouts <= case.lockstep_timeouts, f"{timeouts} time-outs"
    steps = sim_mavlink.read_csv_columns(work_dir / "steps.csv")
    periods = np.diff(np.asarray(steps["time_boot_ms"], dtype=float))
    if log.stop_reason:
        nan = float("nan")
        return Flight(case, nan, nan, periods, log.stop_reason, float(log.time_s[-1]))
    m = tracking_metrics(log.time_s, log.eta_true, log.eta_ref, WINDOW_S)
    return Flight(case, m["pos_err_rms_m"], m["pos_err_max_m"], periods)


def row(f: Flight) -> str:
    comp = "on" if f.case.compensation == COMPENSATION else "off"
    p = f.step_periods_ms
    if f.stopped:
        symptom = f.stopped.removeprefix("control unstable: ").split(" and ")[0].split(" on ")[0]
        errors = f"stopped at t = {f.stopped_at_s:.1f} s: control unstable ({symptom}) | -"
    else:
        errors = f"{f.pos_rms_m * 1e3:.2f} | {f.pos_max_m * 1e3:.1f}"
    return (
        f"| {f.case.label} | {f.case.controller.upper()} | {comp} | {errors} | "
        f"{np.median(p):.0f} ({np.min(p):.0f}-{np.max(p):.0f}) |"
    )


HEADER = (
    "| navigation | controller | compensation | RMS [mm] | max [mm] | step period [ms] |",
    "|---|---|---|---|---|---|",
)
TABLE = FlightTable(
    __doc__.splitlines()[0], "out/navigation_flights", HEADER, CASES,
    lambda case, work_dir: row(fly(case, work_dir)), PAGE, SECTION,
)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    return flights_main(TABLE, argv)


if __name__ == "__main__":
    raise SystemExit(main())
