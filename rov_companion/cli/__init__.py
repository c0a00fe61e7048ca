"""The `rov-companion` command line: argument parsing only; the work is in the modules it calls.

Each subcommand's options and handler are in `daemon` (run, web, neutral), `ground` (status,
start / hold / stop, upload, check, identify, restore) and `lab` (sim, bench, sweep); what
they share is in `common`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from rov_companion.cli.common import CliError, Handler
from rov_companion.cli.daemon import add_neutral, add_run, add_web
from rov_companion.cli.ground import (
    add_check,
    add_commission,
    add_control,
    add_identify,
    add_restore,
    add_status,
    add_upload,
)
from rov_companion.cli.lab import add_bench, add_sim, add_sweep


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, Handler]]:
    parser = argparse.ArgumentParser(
        prog="rov-companion",
        description="DOBMPC trajectory tracking for a BlueROV2 running ArduSub.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    handlers: dict[str, Handler] = {}
    for add in (
        add_run,
        add_neutral,
        add_status,
        add_upload,
        add_check,
        add_sim,
        add_bench,
        add_sweep,
        add_web,
        add_identify,
        add_commission,
        add_restore,
    ):
        handlers[add.__name__.removeprefix("add_")] = add(sub)
    control = add_control(sub)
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
