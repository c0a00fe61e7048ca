"""`rov-sitl` / `python -m sitl`: run the simulated BlueROV2 + ArduSub over MAVLink.

Flags override the YAML configuration only when given. Once the sockets are bound, one line
`rov-sitl: udp HOST:PORT [tcp HOST:PORT]` goes to stdout (so `--listen 127.0.0.1:0` can be
used and the port read back); everything else goes to stderr. SIGTERM and SIGINT end it
cleanly, with the truth log flushed; while signing was on, a last line on stderr counts the
frames the link accepted and refused (`rov-sitl: link: signed N, replayed M, ...`).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import hashlib
import signal
import string
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from sitl.config import ConfigError, SitlConfig, load_config, parse_set
from sitl.latency import PRESETS as LATENCY_PRESETS
from sitl.link import LinkCounts, signing_timestamp
from sitl.navigation import PRESETS
from sitl.server import SitlServer
from sitl.truthlog import TruthLogWriter
from sitl.vehicle import Simulator


def _floats(count: int) -> Callable[[str], list[float]]:
    def parse(text: str) -> list[float]:
        try:
            values = [float(v) for v in text.split(",")]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {count} comma-separated numbers") from None
        if len(values) != count:
            raise argparse.ArgumentTypeError(f"expected {count} comma-separated numbers")
        return values

    return parse


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rov-sitl",
        description="Simulated BlueROV2 running ArduSub, over MAVLink 2 on UDP.",
    )
    p.add_argument("--config", help="SITL configuration YAML (default: built-in defaults)")
    net = p.add_argument_group("network")
    net.add_argument("--listen", metavar="HOST:PORT", help="UDP address to bind (port 0: any)")
    net.add_argument(
        "--out",
        action="append",
        metavar="HOST:PORT",
        help="UDP peer to send to from the start (repeatable; replaces the configured list)",
    )
    net.add_argument("--tcp", metavar="HOST:PORT", help="also serve MAVLink on this TCP address")
    clock = p.add_argument_group("clock")
    clock.add_argument("--lockstep", action="store_true", help="one step per override from the GCS")
    clock.add_argument("--lockstep-step-s", type=float, help="simulated seconds per lockstep step")
    clock.add_argument("--speed", type=float, help="real-time factor (and lockstep fallback pace)")
    p.add_argument("--seed", type=int, help="random seed (current, sensor noise)")
    p.add_argument(
        "--signing-key-file",
        metavar="PATH",
        help="MAVLink 2 signing key stored at power-on: a file of 64 hex digits or a passphrase",
    )
    p.add_argument("--truth-log", metavar="PATH", help="write the truth log CSV here")
    world = p.add_argument_group("world")
    world.add_argument("--current-min", type=float, metavar="M_S", help="current speed minimum")
    world.add_argument("--current-max", type=float, metavar="M_S", help="current speed maximum")
    world.add_argument("--current-initial", type=float, metavar="M_S", help="current speed at 0 s")
    world.add_argument(
        "--current-direction-rad", type=float, metavar="RAD", help="current flows towards (NED)"
    )
    world.add_argument("--noise-pos-m", type=float, help="position noise std [m]")
    world.add_argument("--noise-vel-m-s", type=float, help="velocity noise std [m/s]")
    world.add_argument("--noise-yaw-rad", type=float, help="yaw noise std [rad]")
    world.add_argument("--noise-yaw-rate-rad-s", type=float, help="yaw rate noise std [rad/s]")
    world.add_argument(
        "--quadratic-damping",
        type=_floats(3),
        metavar="XUU,YVV,NRR",
        help="X_|u|u, Y_|v|v, N_|r|r (negative; BlueROV2 about -141,-217,-1.5)",
    )
    world.add_argument("--thruster-lag-s", type=float, help="thruster first-order time constant")
    world.add_argument(
        "--thruster-efficiency", type=_floats(4), metavar="E1,E2,E3,E4", help="per paper thruster"
    )
    for name in ("mass", "inertia", "damping", "added-mass"):
        world.add_argument(
            f"--scale-{name}", type=float, metavar="K", help=f"{name} x K (mismatch)"
        )
    nav = p.add_argument_group(
        "navigation", "what the autopilot reports and when (sitl.navigation); any of these on"
    )
    nav.add_argument("--navigation", choices=sorted(PRESETS), help="start from this preset")
    for flag, key, text in _NAV_FLAGS:
        nav.add_argument(f"--nav-{flag}", type=float, dest=f"nav_{key}", help=text)
    lat = p.add_argument_group(
        "latency", "how late overrides act and what the autopilot sends arrives (sitl.latency)"
    )
    lat.add_argument("--latency", choices=sorted(LATENCY_PRESETS), help="start from this preset")
    for flag, key, text in _LATENCY_FLAGS:
        dest = f"latency_{key.replace('.', '_')}"
        lat.add_argument(f"--{flag}", type=float, dest=dest, metavar="S", help=text)
    ap = p.add_argument_group("autopilot")
    ap.add_argument("--ekf-delay-s", type=float, help="seconds from boot to an EKF position")
    ap.add_argument(
        "--param", action="append", default=[], metavar="NAME=VALUE", help="parameter at power-on"
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="any configuration key, VALUE in YAML syntax (repeatable)",
    )
    return p


_NAV_FLAGS = (
    ("pos-rate-hz", "position.rate_hz", "LOCAL_POSITION_NED reports per second"),
    ("pos-irregularity", "position.irregularity", "interval spread, fraction of the period"),
    ("pos-latency-s", "position.latency_s", "how old a position report is when sent [s]"),
    ("pos-jitter-s", "position.jitter_s", "extra latency, uniform in [0, this] [s]"),
    ("pos-dropout", "position.dropout_probability", "probability a position report is lost"),
    ("att-rate-hz", "attitude.rate_hz", "ATTITUDE reports per second"),
    ("att-latency-s", "attitude.latency_s", "how old an attitude report is when sent [s]"),
)


_LATENCY_FLAGS = (
    ("actuation-latency-s", "actuation.latency_s", "override arrival -> pulses out [s]"),
    ("actuation-jitter-s", "actuation.jitter_s", "extra actuation delay, uniform in [0, this] [s]"),
    ("transport-latency-s", "transport.latency_s", "message leaves -> arrives [s]"),
    ("transport-jitter-s", "transport.jitter_s", "extra transport delay, uniform in [0, this] [s]"),
)


def _latency_overrides(args: argparse.Namespace) -> dict[str, Any]:
    latency: dict[str, Any] = {}
    if args.latency is not None:
        latency["preset"] = args.latency
    for _, key, _ in _LATENCY_FLAGS:
        value = getattr(args, f"latency_{key.replace('.', '_')}")
        if value is not None:
            line, name = key.split(".")
            latency.setdefault(line, {})[name] = value
    if latency:
        latency["enabled"] = True
    return latency


def _navigation_overrides(args: argparse.Namespace) -> dict[str, Any]:
    nav: dict[str, Any] = {}
    if args.navigation is not None:
        nav["preset"] = args.navigation
    for _, key, _ in _NAV_FLAGS:
        value = getattr(args, f"nav_{key}")
        if value is not None:
            stream, name = key.split(".")
            nav.setdefault(stream, {})[name] = value
    if nav:
        nav["enabled"] = True
    return nav


def _read_key_file(path: str) -> str:
    """The key in a key file as 64 hex digits: the file holds them, or a passphrase whose
    SHA-256 is the key (as MAVProxy's `signing setup` and the daemon's key files do)."""
    try:
        text = Path(path).read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"--signing-key-file {path}: {exc}") from None
    if not text:
        raise ConfigError(f"--signing-key-file {path}: empty")
    if len(text) == 64 and all(c in string.hexdigits for c in text):
        return text
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _overrides(args: argparse.Namespace) -> list[dict[str, Any]]:
    """The configuration overrides the given flags stand for, in order of precedence."""
    vehicle: dict[str, Any] = {}
    current: dict[str, Any] = {}
    for flag, key in (
        ("current_min", "speed_min_m_s"),
        ("current_max", "speed_max_m_s"),
        ("current_initial", "speed_initial_m_s"),
        ("current_direction_rad", "direction_rad"),
    ):
        if getattr(args, flag) is not None:
            current[key] = getattr(args, flag)
    if current:
        vehicle["current"] = current
    if args.quadratic_damping is not None:
        vehicle.update(zip(("X_uu", "Y_vv", "N_rr"), args.quadratic_damping, strict=True))
    if args.thruster_lag_s is not None:
        vehicle["thruster_time_constant_s"] = args.thruster_lag_s
    if args.thruster_efficiency is not None:
        vehicle["thruster_efficiency"] = args.thruster_efficiency
    world: dict[str, Any] = {"vehicle": vehicle} if vehicle else {}
    mismatch = {
        key: getattr(args, f"scale_{key}")
        for key in ("mass", "inertia", "damping", "added_mass")
        if getattr(args, f"scale_{key}") is not None
    }
    if mismatch:
        world["mismatch"] = mismatch
    sensors = {
        key: getattr(args, f"noise_{key}")
        for key in ("pos_m", "vel_m_s", "yaw_rad", "yaw_rate_rad_s")
        if getattr(args, f"noise_{key}") is not None
    }
    network: dict[str, Any] = {}
    if args.listen is not None:
        network["listen"] = args.listen
    if args.out is not None:
        network["out"] = args.out
    if args.tcp is not None:
        network["tcp_listen"] = args.tcp
    clock: dict[str, Any] = {}
    if args.lockstep:
        clock["lockstep"] = True
    if args.lockstep_step_s is not None:
        clock["lockstep_step_s"] = args.lockstep_step_s
    if args.speed is not None:
        clock["speed"] = args.speed
    autopilot: dict[str, Any] = {}
    if args.ekf_delay_s is not None:
        autopilot["ekf_position_delay_s"] = args.ekf_delay_s
    params: dict[str, Any] = {}
    for assignment in args.param:
        name, sep, value = assignment.partition("=")
        try:
            if not sep or not name:
                raise ValueError(assignment)
            params[name] = float(value)
        except ValueError:
            raise ConfigError(f"--param {assignment!r}: expected NAME=NUMBER") from None
    if params:
        autopilot["params"] = params
    top: dict[str, Any] = {}
    for key, section in (
        ("world", world),
        ("sensors", sensors),
        ("navigation", _navigation_overrides(args)),
        ("latency", _latency_overrides(args)),
        ("network", network),
        ("clock", clock),
        ("autopilot", autopilot),
    ):
        if section:
            top[key] = section
    if args.seed is not None:
        top["seed"] = args.seed
    if args.signing_key_file is not None:
        top["signing"] = {"key": _read_key_file(args.signing_key_file)}
    if args.truth_log is not None:
        top["truth_log"] = args.truth_log
    return [top, *(parse_set(a) for a in args.set)]


async def _serve(config: SitlConfig, truth_log: TruthLogWriter | None) -> None:
    loop = asyncio.get_running_loop()
    shutdown = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, shutdown.set)

    def ready(line: str) -> None:
        print(f"rov-sitl: {line}", flush=True)

    # The key stored at power-on counts as saved now (as if the vehicle's clock were set).
    sim = Simulator(config, truth_log, signing_timestamp=signing_timestamp(time.time()))
    server = SitlServer(sim, config, truth_log)
    await server.run(shutdown, ready)
    if server.lockstep_idle_waits:
        print(
            f"rov-sitl: lockstep: {server.lockstep_idle_waits} idle waits",
            file=sys.stderr,
            flush=True,
        )
    if server.lockstep_timeouts or server.lockstep_waits:
        print(
            f"rov-sitl: lockstep: {server.lockstep_timeouts} time-outs, "
            f"{server.lockstep_waits} waits",
            file=sys.stderr,
            flush=True,
        )
    counts = server.link.counts()
    if counts != LinkCounts():
        print(f"rov-sitl: link: {counts.summary()}", file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        config = load_config(args.config, _overrides(args))
    except ConfigError as exc:
        print(f"rov-sitl: error: {exc}", file=sys.stderr)
        return 2
    try:
        with contextlib.ExitStack() as stack:
            truth_log = None
            if config.truth_log is not None:
                path = Path(config.truth_log)
                path.parent.mkdir(parents=True, exist_ok=True)
                truth_log = TruthLogWriter(stack.enter_context(path.open("w", newline="")))
            asyncio.run(_serve(config, truth_log))
    except OSError as exc:
        print(f"rov-sitl: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
