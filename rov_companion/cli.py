"""The `rov-companion` command line: argument parsing only; the work is in the modules it calls."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

Handler = Callable[[argparse.Namespace], int]


class CliError(Exception):
    """An error reported to the user as one line, with a non-zero exit code."""


def _add_run(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> Handler:
    p = sub.add_parser("run", help="run the companion daemon")
    p.add_argument("--config", required=True, help="service configuration YAML")
    return _cmd_run


def _cmd_run(args: argparse.Namespace) -> int:
    raise CliError("run: not available yet")


def _add_neutral(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> Handler:
    p = sub.add_parser("neutral", help="send neutral to the passthrough thrusters, then exit")
    p.add_argument("--config", required=True, help="service configuration YAML")
    return _cmd_neutral


def _cmd_neutral(args: argparse.Namespace) -> int:
    raise CliError("neutral: not available yet")


def _add_status(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> Handler:
    p = sub.add_parser("status", help="show the daemon's mode, tracking errors and health")
    p.add_argument("--connect", required=True, help="daemon endpoint, e.g. udpout:127.0.0.1:14560")
    return _cmd_status


def _cmd_status(args: argparse.Namespace) -> int:
    raise CliError("status: not available yet")


def _add_control(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> Handler:
    for name, text in (
        ("start", "start tracking the uploaded trajectory"),
        ("hold", "hold station at the present reference point"),
        ("stop", "stop tracking: neutral thrust, overrides released"),
    ):
        p = sub.add_parser(name, help=text)
        p.add_argument("--connect", required=True, help="daemon endpoint")
        p.set_defaults(action=name)
    return _cmd_control


def _cmd_control(args: argparse.Namespace) -> int:
    raise CliError(f"{args.action}: not available yet")


def _add_upload(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> Handler:
    p = sub.add_parser("upload", help="upload a trajectory file to the daemon over MAVLink")
    p.add_argument("file", help="trajectory file (.yaml, .csv, .waypoints)")
    p.add_argument("--connect", required=True, help="daemon endpoint")
    return _cmd_upload


def _cmd_upload(args: argparse.Namespace) -> int:
    raise CliError("upload: not available yet")


def _add_sim(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> Handler:
    p = sub.add_parser("sim", help="run the paper's scenario and write metrics, logs and plots")
    p.add_argument("--in-process", action="store_true", help="controller and plant in one process")
    p.add_argument("--out", default="out/sim", help="output folder (default: out/sim)")
    p.add_argument("--controllers", default="dobmpc,mpc", help="comma-separated: dobmpc, mpc, pid")
    p.add_argument("--duration", type=float, default=120.0, help="seconds of simulated time")
    p.add_argument("--seed", type=int, default=1, help="random seed of the current")
    return _cmd_sim


def _cmd_sim(args: argparse.Namespace) -> int:
    from rov_companion import sim

    try:
        return sim.main_sim(args)
    except sim.SimError as exc:
        raise CliError(f"sim: {exc}") from exc


def _add_bench(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> Handler:
    p = sub.add_parser("bench", help="time the controller step on the paper scenario (JSON)")
    p.add_argument("--steps", type=int, default=1200, help="control steps to time")
    p.add_argument("--no-reference-solvers", action="store_true", help="skip SLSQP / Clarabel")
    return _cmd_bench


def _cmd_bench(args: argparse.Namespace) -> int:
    from rov_companion import bench

    return bench.main_bench(args)


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, Handler]]:
    parser = argparse.ArgumentParser(
        prog="rov-companion",
        description="DOBMPC trajectory tracking for a BlueROV2 running ArduSub.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    handlers: dict[str, Handler] = {}
    for add in (_add_run, _add_neutral, _add_status, _add_upload, _add_sim, _add_bench):
        handlers[add.__name__.removeprefix("_add_")] = add(sub)
    control = _add_control(sub)
    for name in ("start", "hold", "stop"):
        handlers[name] = control
    return parser, handlers


def main(argv: Sequence[str] | None = None) -> int:
    parser, handlers = build_parser()
    args = parser.parse_args(argv)
    try:
        return handlers[args.command](args)
    except CliError as exc:
        print(f"rov-companion: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
