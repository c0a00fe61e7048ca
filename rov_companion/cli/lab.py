"""The lab's subcommands: `sim`, `bench`, `sweep`.

The lab tools (`rov_companion.lab.*`) are imported inside these commands only, so that no
other subcommand, the daemon's `run` above all, loads them.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from rov_companion.cli.common import (
    PAPER_TRAJECTORY,
    CliError,
    Handler,
    add_progress,
    add_world_vehicle,
)

if TYPE_CHECKING:
    from rov_companion.cli.common import Subparsers


def add_sim(sub: Subparsers) -> Handler:
    p = sub.add_parser(
        "sim",
        help="run the paper's scenario and write metrics, logs and plots",
        description="Run a scenario for each controller and compare them. By default the SITL "
        "(lockstep), the daemon and the upload run as real processes over UDP loopback; "
        "--in-process runs the controller against the same truth model with no sockets. "
        "Metrics are computed on the simulated truth.",
    )
    p.add_argument("--in-process", action="store_true", help="controller and plant in one process")
    p.add_argument("--out", default="out/sim", help="output folder (default: out/sim)")
    p.add_argument("--controllers", default="dobmpc,mpc", help="comma-separated: dobmpc, mpc, pid")
    p.add_argument(
        "--trajectory", default=str(PAPER_TRAJECTORY), help="trajectory file (the paper's circle)"
    )
    p.add_argument(
        "--duration", type=float, default=None, help="seconds (in-process; default: trajectory's)"
    )
    p.add_argument("--seed", type=int, default=1, help="random seed of the current and noise")
    add_world_vehicle(p)
    p.add_argument(
        "--identify",
        action="store_true",
        help="first fly the identification programme against the world (through the daemon "
        "over MAVLink; with --in-process, in process), fit it, write "
        "OUT/identified_vehicle.yaml (base: --vehicle) and track with that file",
    )
    p.add_argument(
        "--commission",
        action="store_true",
        help="first run `rov-companion commission --connect` against the world (SITL + daemon: "
        "preflight, identification, validation flight, store; base: --vehicle), then track "
        "with the file it stored and print the table row",
    )
    p.add_argument(
        "--current-max",
        type=float,
        default=None,
        help="current speed max [m/s] (default: the world's, 0.1 in the paper's)",
    )
    p.add_argument("--noise-pos-m", type=float, default=0.0, help="position noise std [m] (0)")
    p.add_argument("--noise-yaw-deg", type=float, default=0.0, help="yaw noise std [deg] (0)")
    p.add_argument(
        "--mass-scale", type=float, default=1.0, help="true mass / model mass (mismatch; 1)"
    )
    p.add_argument(
        "--nav-pos-rate-hz",
        type=float,
        default=0.0,
        help="position reports per second as the SITL's navigation model makes them (0: off)",
    )
    p.add_argument(
        "--nav-pos-latency-s", type=float, default=0.0, help="how late each position report is [s]"
    )
    p.add_argument(
        "--no-compensation", action="store_true", help="fly without the delay compensation"
    )
    return _cmd_sim


def _cmd_sim(args: argparse.Namespace) -> int:
    import time

    started_s = time.monotonic()  # the time `sim` prints includes its imports
    from rov_companion.lab import sim
    from rov_companion.lab.scenario import SimError

    try:
        return sim.main_sim(args, started_s)
    except SimError as exc:
        raise CliError(f"sim: {exc}") from exc


def add_bench(sub: Subparsers) -> Handler:
    p = sub.add_parser("bench", help="time the controller step and its QP per solver (JSON)")
    p.add_argument("--steps", type=int, default=1200, help="control steps to time")
    p.add_argument("--no-reference-solvers", action="store_true", help="skip SLSQP / Clarabel")
    p.add_argument(
        "--from-log",
        metavar="STEPS.csv",
        help="replay a recorded flight's step log (the daemon's CSV) through the controller; "
        "--vehicle: the vehicle file it was flown with",
    )
    add_world_vehicle(p)
    return _cmd_bench


def _cmd_bench(args: argparse.Namespace) -> int:
    from rov_companion.lab import bench

    return bench.main_bench(args)


def add_sweep(sub: Subparsers) -> Handler:
    p = sub.add_parser(
        "sweep",
        help="run a Monte Carlo sweep (currents, model errors, noise, latency) and summarise it",
        description="Run every run of a sweep file that is not yet in its results file "
        "(in-process closed loop by default), then write the summary (JSON) and plots and "
        "print the summary or, with --markdown, the README table.",
    )
    p.add_argument("file", help="sweep file (YAML), e.g. configs/sweeps/quick.yaml")
    p.add_argument("--out", help="output folder (default: out/sweep/NAME)")
    p.add_argument(
        "--backend",
        choices=("process", "ray", "serial"),
        default="process",
        help="process pool on this machine (default), Ray, or one run after another here",
    )
    p.add_argument("--workers", type=int, help="processes / local Ray CPUs (default: all cores)")
    p.add_argument("--address", help="Ray cluster to use, e.g. auto (with --backend ray)")
    p.add_argument("--markdown", action="store_true", help="print the README table (markdown)")
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="count the runs to do (missing or stale), run nothing; with --markdown, "
        "print the table of the results as they are",
    )
    add_progress(p)
    p.add_argument(
        "--through-sitl",
        action="store_true",
        help="each run over MAVLink: SITL, daemon and CLI as processes (slower)",
    )
    return _cmd_sweep


def _cmd_sweep(args: argparse.Namespace) -> int:
    from rov_companion.lab.sweep.command import main_sweep
    from rov_companion.lab.sweep.model import SweepError

    try:
        return main_sweep(args)
    except SweepError as exc:
        raise CliError(f"sweep: {exc}") from None
