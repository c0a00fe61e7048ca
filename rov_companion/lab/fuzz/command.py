"""The fuzzing command line: ``python -m rov_companion.lab.fuzz mavlink|files ...``; the report
is one JSON object on stdout."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import json
import resource
import sys
import tempfile
from pathlib import Path
from typing import Any

from rov_companion.daemon.strict_yaml import ConfigError
from rov_companion.lab.fuzz.datagrams import DATAGRAM_KINDS, FuzzPeers, Ids, MavlinkFuzzer
from rov_companion.lab.fuzz.delivery import fuzz_service_core, send_udp
from rov_companion.lab.fuzz.files import config_target, fuzz_files, trajectory_target


def _address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r} is not HOST:PORT")
    return host, int(port)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m rov_companion.lab.fuzz",
        description="Fuzz what the daemon parses: MAVLink datagrams, trajectory files and "
        "configurations. Prints one JSON report.",
    )
    sub = p.add_subparsers(dest="what", required=True)
    m = sub.add_parser("mavlink", help="fuzzed MAVLink datagrams over UDP or into the core")
    m.add_argument("--stream", choices=("autopilot", "ground"), default="autopilot")
    where = m.add_mutually_exclusive_group(required=True)
    where.add_argument("--target", type=_address, metavar="HOST:PORT", help="send over UDP")
    where.add_argument(
        "--in-process", type=Path, metavar="SERVICE_YAML", help="feed the core of this config"
    )
    m.add_argument("--rate-hz", type=float, help="UDP pacing (default: as fast as possible)")
    m.add_argument("--kinds", help=f"comma-separated subset of: {', '.join(DATAGRAM_KINDS)}")
    m.add_argument("--autopilot-ids", default="1,1", help="SYS,COMP (1,1)")
    m.add_argument("--daemon-ids", default="255,191", help="SYS,COMP (255,191)")
    m.add_argument("--ground-ids", default="255,190", help="SYS,COMP (255,190)")
    f = sub.add_parser("files", help="fuzzed trajectory files and configurations")
    f.add_argument("--target", choices=("trajectory", "config", "all"), default="all")
    f.add_argument(
        "--seeds",
        type=Path,
        nargs="+",
        default=None,
        help="trajectory seed files (default: configs/trajectories/*)",
    )
    f.add_argument(
        "--config-dir",
        type=Path,
        default=Path("configs"),
        help="folder with service.yaml and vehicles/bluerov2.yaml (configs)",
    )
    f.add_argument("--workdir", type=Path, help="where cases are written (default: a temp dir)")
    f.add_argument("--max-case-s", type=float, default=10.0, help="per case (10)")
    f.add_argument(
        "--max-memory-mb",
        type=int,
        help="address-space limit for this process, so a case cannot exhaust the machine",
    )
    for q in (m, f):
        q.add_argument("--count", type=int, default=1000, help="at most this many cases (1000)")
        q.add_argument("--max-seconds", type=float, default=60.0, help="and this long (60)")
        q.add_argument("--seed", type=int, default=0, help="random seed (0)")
    return p


def _ids(text: str) -> Ids:
    parts = text.split(",")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"{text!r}: expected SYS,COMP")
    sys_id, comp_id = int(parts[0]), int(parts[1])
    if not (0 <= sys_id <= 255 and 0 <= comp_id <= 255):
        raise ValueError(f"{text!r}: ids are 0..255")
    return sys_id, comp_id


def _mavlink(args: argparse.Namespace) -> dict[str, Any]:
    peers = FuzzPeers(_ids(args.autopilot_ids), _ids(args.daemon_ids), _ids(args.ground_ids))
    kinds = tuple(k.strip() for k in args.kinds.split(",")) if args.kinds else DATAGRAM_KINDS
    fuzzer = MavlinkFuzzer(args.seed, args.stream, peers, kinds)
    if args.target is not None:
        datagrams = itertools.islice(fuzzer, args.count)
        report: Any = send_udp(args.target, datagrams, args.max_seconds, args.rate_hz)
    else:
        report = fuzz_service_core(args.in_process, fuzzer, args.count, args.max_seconds)
    return dataclasses.asdict(report)


def _files(args: argparse.Namespace) -> dict[str, Any]:
    if args.max_memory_mb is not None:
        limit = args.max_memory_mb * 2**20
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    targets = []
    if args.target in ("trajectory", "all"):
        seeds = args.seeds or sorted((args.config_dir / "trajectories").glob("*.*"))
        if not seeds:
            raise ValueError("no trajectory seed files")
        targets.append(trajectory_target(seeds))
    if args.target in ("config", "all"):
        targets.append(config_target(args.config_dir))
    with contextlib.ExitStack() as stack:
        workdir = args.workdir or Path(stack.enter_context(tempfile.TemporaryDirectory()))
        report = fuzz_files(
            targets, args.count, args.seed, args.max_seconds, workdir, max_case_s=args.max_case_s
        )
    return report.as_dict()


def main(argv: list[str] | None = None) -> int:
    """Run one fuzzing campaign; exit 1 if a case failed (files) or the core raised."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = _mavlink(args) if args.what == "mavlink" else _files(args)
    except (ValueError, ConfigError, OSError) as exc:
        print(f"fuzz: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result, default=str))
    failed = result.get("failed", 0) or result.get("exceptions", 0)
    return 1 if failed else 0
