"""The ground tools' subcommands: `status`, `start` / `hold` / `stop`, `upload`, `check`,
`identify`, `commission`; each talks to the daemon (or, `check`, to the autopilot) over MAVLink."""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING

from rov_companion.cli.common import (
    PAPER_VEHICLE,
    SHIPPED_SERVICE,
    CliError,
    Handler,
    add_daemon_ids,
    add_daemon_target,
    add_json,
    add_progress,
    add_signing_key,
    add_timeout,
    run_async,
    signing_key,
)

if TYPE_CHECKING:
    from rov_companion.cli.common import Subparsers
    from rov_companion.daemon.config import ServiceConfig
    from rov_companion.ground.check import Item, Observation


@dataclass(frozen=True)
class _Daemon:
    """Where a ground tool finds the daemon and how it signs (`add_daemon_target`,
    `add_signing_key`): the endpoint, the MAVLink ids (system, component), the key."""

    endpoint: str
    target: tuple[int, int]
    signing_key: bytes | None


def _daemon(args: argparse.Namespace, what: str) -> _Daemon:
    """The daemon of --connect, --target-system/--target-component and --signing-key; a
    CliError for `what` if the key cannot be read."""
    key = signing_key(args, what)
    return _Daemon(args.connect, (args.target_system, args.target_component), key)


def _add_ready_timeout(p: argparse.ArgumentParser, default_s: float, when: str = "") -> None:
    """--ready-timeout [s]: how long the daemon is asked again while it sets its vehicle up."""
    p.add_argument(
        "--ready-timeout", type=float, default=default_s,
        help=f"{when}seconds to wait for the daemon's vehicle to be set up ({default_s:g})",
    )  # fmt: skip


def add_status(sub: Subparsers) -> Handler:
    p = sub.add_parser(
        "status",
        help="show the daemon's mode, tracking errors and health",
        description="Ask the daemon for its status over MAVLink: its HEARTBEAT mode, its "
        "NAMED_VALUE_FLOAT telemetry and a one-line summary.",
    )
    add_daemon_target(p)
    add_timeout(p, 3.0, "to listen")
    add_json(p)
    add_signing_key(p)
    return _cmd_status


def _cmd_status(args: argparse.Namespace) -> int:
    import json

    from rov_companion.ground.protocol import read_status, signing_hint

    d = _daemon(args, "status")
    status = run_async(
        "status", read_status(d.endpoint, d.target, args.timeout, signing_key=d.signing_key)
    )
    if status is None:
        raise CliError(
            f"status: no heartbeat from the daemon at {d.endpoint} ({signing_hint(d.signing_key)})"
        )
    if args.json:
        print(json.dumps({"mode": status.mode, "summary": status.text, "values": status.values}))
        return 0
    v = status.values
    print(status.text or f"mode={status.mode}")
    if v:
        print(
            f"trajectory  {v.get('traj_t', 0.0):.1f} / {v.get('traj_dur', 0.0):.1f} s\n"
            f"error       xy {v.get('err_xy', 0.0):.3f} m  yaw {v.get('err_yaw', 0.0):+.4f} rad\n"
            f"D_hat       {v.get('dhat_x', 0.0):+.4f} {v.get('dhat_y', 0.0):+.4f} m/s^2  "
            f"{v.get('dhat_yaw', 0.0):+.4f} rad/s^2\n"
            f"solver      {v.get('solve_ms', 0.0):.2f} ms  fallbacks {v.get('fallbacks', 0.0):.0f}"
            f" (in a row {v.get('fails', 0.0):.0f})\n"
            f"link        heartbeat {v.get('hb_age', 0.0):.1f} s ago  state age "
            f"{v.get('state_age', 0.0):.0f} ms  rejected {v.get('rejects', 0.0):.0f}  "
            f"bad bytes {v.get('rx_errors', 0.0):.0f}\n"
            f"pilot       {'sticks seen (RC_CHANNELS)' if v.get('pilot') else 'no pilot input'}"
        )
    return 0


def add_control(sub: Subparsers) -> Handler:
    for name, text, command in (
        ("start", "start tracking the uploaded trajectory", "MAV_CMD_MISSION_START"),
        ("hold", "hold station at the present reference point", "MAV_CMD_DO_PAUSE_CONTINUE"),
        (
            "stop",
            "stop tracking: neutral thrust, overrides released",
            "MAV_CMD_DO_FLIGHTTERMINATION",
        ),
    ):
        p = sub.add_parser(
            name, help=text, description=f"{text[0].upper()}{text[1:]} ({command} to the daemon)."
        )
        add_daemon_target(p)
        add_timeout(p, 5.0, "to wait for the ACK")
        if name == "hold":
            how = p.add_mutually_exclusive_group()
            how.add_argument("--resume", action="store_true", help="continue the held trajectory")
            how.add_argument(
                "--here",
                action="store_true",
                help="hold the present pose (also after manual flight or a takeover)",
            )
        add_signing_key(p)
        p.set_defaults(action=name)
    return _cmd_control


def _cmd_control(args: argparse.Namespace) -> int:
    from rov_companion.ground.protocol import control_command

    action = args.action
    if getattr(args, "resume", False):
        action = "continue"
    elif getattr(args, "here", False):
        action = "hold-here"
    d = _daemon(args, action)
    ok, text = run_async(
        action,
        control_command(d.endpoint, action, d.target, args.timeout, signing_key=d.signing_key),
    )
    if not ok:
        raise CliError(text)
    print(text)
    return 0


def add_upload(sub: Subparsers) -> Handler:
    p = sub.add_parser(
        "upload",
        help="upload a trajectory file to the daemon over MAVLink",
        description="Check a trajectory file (finite, increasing time, speed and thrust limits) "
        "and upload it to the daemon's component with the MAVLink mission protocol. The daemon "
        "checks it again and swaps it in only if it is accepted.",
    )
    p.add_argument("file", help="trajectory file (.yaml, .csv, .waypoints)")
    add_daemon_target(p)
    p.add_argument("--source-system", type=int, default=255, help="this tool's system id (255)")
    p.add_argument(
        "--source-component", type=int, default=195, help="this tool's component id (195)"
    )
    p.add_argument("--speed", type=float, default=0.3, help=".waypoints: leg speed [m/s] (0.3)")
    p.add_argument(
        "--origin",
        choices=("first", "home"),
        default="first",
        help=".waypoints: NED origin, the first waypoint or the home row (first)",
    )
    p.add_argument(
        "--sample-period",
        type=float,
        default=0.1,
        help="sample period [s] of parametric shapes (0.1)",
    )
    p.add_argument("--max-speed", type=float, default=1.0, help="speed limit [m/s] (1.0)")
    p.add_argument("--timeout", type=float, default=0.5, help="time-out per message [s] (0.5)")
    p.add_argument("--retries", type=int, default=5, help="retries in a row before giving up (5)")
    add_progress(p)
    p.add_argument("--dry-run", action="store_true", help="check the file, send nothing")
    add_signing_key(p)
    return _cmd_upload


def _cmd_upload(args: argparse.Namespace) -> int:
    import asyncio
    from pathlib import Path

    from rov_companion.ground import upload
    from rov_companion.ground.protocol import tool_signing
    from rov_companion.mavlink.link import parse_endpoint
    from rov_companion.trajectory.validate import TrajectoryError

    try:
        endpoint = parse_endpoint(args.connect)
        settings = upload.UploadSettings(
            source_system=args.source_system,
            source_component=args.source_component,
            target_system=args.target_system,
            target_component=args.target_component,
            timeout_s=args.timeout,
            max_retries=args.retries,
        )
        options = upload.FileOptions(
            speed_m_s=args.speed,
            origin=args.origin,
            sample_period_s=args.sample_period,
            max_speed_m_s=args.max_speed,
        )
    except ValueError as exc:
        raise CliError(f"upload: {exc}") from None
    try:
        prepared = upload.prepare_file(Path(args.file), options)
    except TrajectoryError as exc:
        raise CliError(str(exc)) from None
    summary = upload.summary(prepared)
    if args.dry_run:
        print(f"{summary}: valid (not sent)")
        return 0
    signing = tool_signing(signing_key(args, "upload"))
    show = sys.stderr.isatty() if args.progress is None else args.progress
    bar = upload.ProgressBar(sys.stderr) if show else None
    try:
        report = asyncio.run(
            upload.send(prepared, endpoint, settings, progress=bar, signing=signing)
        )
    except upload.UploadError as exc:
        raise CliError(f"upload: {exc}") from None
    finally:
        if bar is not None:
            bar.close()
    print(
        f"uploaded {summary} to {settings.target_system}/{settings.target_component} "
        f"in {report.elapsed_s:.2f} s ({report.retransmissions} retransmissions)"
    )
    return 0


def add_check(sub: Subparsers) -> Handler:
    p = sub.add_parser(
        "check",
        help="preflight: is the autopilot set up for the daemon? (changes nothing)",
        description="Listen to the autopilot and read its parameters, changing nothing (no "
        "parameter writes, no arming, no overrides, no rate requests), and report each point "
        "as OK, WARN or FAIL with the fix: vehicle type and firmware, frame, SERVOn_FUNCTION "
        "of each configured output, RC_OVERRIDE_TIME, the GCS system id, failsafes, the "
        "message rates achieved, the position estimate, signing. Exit code: 0 all OK, "
        "1 warnings only, 3 at least one FAIL, 2 the check could not run.",
    )
    p.add_argument("--connect", required=True, help="autopilot endpoint, e.g. tcp:127.0.0.1:5760")
    p.add_argument(
        "--config",
        default=str(SHIPPED_SERVICE),
        help="service configuration YAML: outputs, ids, rates, signing (the shipped one)",
    )
    p.add_argument("--listen-s", type=float, default=3.0, help="seconds to listen (3)")
    add_timeout(p, 5.0, "to wait for a heartbeat")
    add_json(p)
    add_signing_key(p)
    return _cmd_check


def _cmd_check(args: argparse.Namespace) -> int:
    return _check(args, args.connect, args.listen_s, args.timeout, as_json=args.json)


def _check(
    args: argparse.Namespace,
    connect: str,
    listen_s: float = 3.0,
    timeout_s: float = 5.0,
    *,
    as_json: bool = False,
) -> int:
    """The preflight check of the autopilot at `connect` against `args.config`; its exit code."""
    import json

    from rov_companion.daemon.config_files import load_service_config
    from rov_companion.daemon.strict_yaml import ConfigError
    from rov_companion.ground import check
    from rov_companion.ground.probe import observe

    try:
        config = load_service_config(args.config)
        key = signing_key(args, "check") if args.signing_key else config.signing_key()
    except ConfigError as exc:
        raise CliError(f"check: {args.config}: {exc}") from None
    expected = check.expectations(config)
    target = (config.autopilot.system_id, config.autopilot.component_id)
    obs = run_async(
        "check",
        observe(
            connect,
            expected,
            target=target,
            listen_s=listen_s,
            timeout_s=timeout_s,
            signing_key=key,
        ),
    )
    items = check.evaluate(obs, expected)
    if obs.heartbeat is not None:
        items.append(_margin_item(config, obs))
    if as_json:
        print(json.dumps(check.as_json(items, connect), indent=2))
    else:
        header = (
            f"autopilot {target[0]}/{target[1]} at {connect}, listened {obs.listen_s:g} s "
            f"(expected by {args.config})"
        )
        print(check.format_text(items, header))
    return check.exit_code(items)


def _margin_item(config: ServiceConfig, obs: Observation) -> Item:
    """The loop margin at the position age the check saw (0 when it saw none)."""
    from rov_companion.daemon.margin_watch import margin_basis_text, margin_for, remedies
    from rov_companion.ground import check

    age_s = (obs.position_age_ms or 0.0) * 1e-3
    seen = "seen" if obs.position_age_ms is not None else "none seen: 0 assumed"
    measured = check.measured_ms(obs)
    result = margin_for(config, age_s, *measured)
    if result is None:
        return check.margin_item(None, "not computed (margin.enabled off, or the pid controller)")
    text = f"{result.text()}; {margin_basis_text(config, age_s, *measured)} ({seen})"
    fix = remedies(config, age_s, *measured) if not result.stable else ""
    return check.margin_item(result.stable, text, f"try {fix}" if fix else "")


def add_identify(sub: Subparsers) -> Handler:
    p = sub.add_parser(
        "identify",
        help="identify the vehicle's model (a running daemon flies it, or from a step log)",
        description="With --connect: ask a running daemon to fly its identification "
        "programme, show its progress, print the fitted values and where the daemon wrote "
        "the vehicle file (its identify.output). With --from-log: fit effective masses, yaw "
        "inertia and damping to a step log the daemon wrote (log.csv_path), print each value "
        "with its uncertainty (or why the log does not identify it) and write a vehicle file "
        "usable by run and sim. Exit 0 only when the fit is accepted.",
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--connect", help="daemon endpoint, e.g. udpout:127.0.0.1:14771")
    source.add_argument("--from-log", metavar="STEPS.csv", help="the step log")
    add_daemon_ids(p)
    _add_ready_timeout(p, 30.0, "with --connect: ")
    add_timeout(p, 600.0, "to wait for the result (with --connect)")
    add_signing_key(p)
    p.add_argument("--out", metavar="VEHICLE.yaml", help="with --from-log: vehicle file to write")
    p.add_argument(
        "--vehicle",
        default=str(PAPER_VEHICLE),
        help="base vehicle file: geometry, rigid-body mass and CG, gains (the paper's)",
    )
    p.add_argument("--pos-std-m", type=float, default=0.01, help="pose noise std [m] (0.01)")
    p.add_argument("--yaw-std-rad", type=float, default=0.005, help="yaw noise std [rad]")
    p.add_argument(
        "--max-relative-std",
        type=float,
        default=0.1,
        help="refuse a parameter whose relative standard deviation exceeds this (0.1)",
    )
    return _cmd_identify


def _cmd_identify(args: argparse.Namespace) -> int:
    from rov_companion.control.identify import IdentificationError
    from rov_companion.daemon import identified_file
    from rov_companion.daemon.strict_yaml import ConfigError

    if args.connect is not None:
        return _identify_connect(args)
    if args.out is None:
        raise CliError("identify: --from-log needs --out VEHICLE.yaml")
    try:
        return identified_file.main_identify(args)
    except (IdentificationError, ConfigError) as exc:
        raise CliError(f"identify: {exc}") from None


def _identify_connect(args: argparse.Namespace) -> int:
    from rov_companion.ground.identify import identify_remote

    d = _daemon(args, "identify")
    result = run_async(
        "identify",
        identify_remote(
            d.endpoint,
            d.target,
            ready_s=args.ready_timeout,
            timeout_s=args.timeout,
            signing_key=d.signing_key,
            say=lambda text: print(text, flush=True),
        ),
    )
    if not result.accepted:
        print(f"rov-companion: {result.text}", file=sys.stderr)
        return 1
    return 0


# `commission`'s exit code for a failed step (2 is argparse's: the command line).
COMMISSION_EXIT = {"preflight": 3, "identify": 4, "validate": 5, "store": 6}


def add_commission(sub: Subparsers) -> Handler:
    p = sub.add_parser(
        "commission",
        help="preflight, identification, validation flight, stored model: one command",
        description="Against a running daemon: (1) preflight: the daemon is idle with its "
        "vehicle set up and can commission (identify.output and commission.vehicle_file set); "
        "with --autopilot also `check` of the autopilot; (2) the identification programme and "
        "fit; (3) the identified file loaded and a small circle flown with it, the "
        "daemon's report of tracking error and predicted against measured motion held against "
        "the bounds; (4) the file stored as commission.vehicle_file, which the daemon then "
        "flies at every start. Each step's outcome is printed, and what to do when one fails. "
        "Exit code: 0 all passed; 3 preflight, 4 identify, 5 validate, 6 store failed.",
    )
    add_daemon_target(p)
    add_signing_key(p)
    p.add_argument("--autopilot", metavar="EP", help="also run `check` against the autopilot at EP")
    p.add_argument(
        "--config",
        default=str(SHIPPED_SERVICE),
        help="with --autopilot: the service file the check expects (the shipped one)",
    )
    _add_ready_timeout(p, 90.0)
    p.add_argument(
        "--identify-timeout", type=float, default=600.0,
        help="seconds to wait for the identification's result (600)",
    )  # fmt: skip
    p.add_argument("--radius", type=float, default=1.0, help="validation circle radius [m] (1)")
    p.add_argument(
        "--circle-s", type=float, default=30.0, help="validation circle duration [s] (30)"
    )
    p.add_argument(
        "--max-tracking-mm", type=float, default=20.0,
        help="validation: tracking RMS bound after 10 s [mm] (20)",
    )  # fmt: skip
    p.add_argument(
        "--max-yaw-deg", type=float, default=0.5, help="validation: yaw RMS bound [deg] (0.5)"
    )
    p.add_argument(
        "--max-prediction-mm", type=float, default=100.0,
        help="validation: RMS bound of the model's 1 s predictions (D_hat held) [mm] (100)",
    )  # fmt: skip
    return _cmd_commission


def _cmd_commission(args: argparse.Namespace) -> int:
    import math

    from rov_companion.ground import commission as c

    d = _daemon(args, "commission")
    try:
        options = c.Options(
            endpoint=d.endpoint,
            target=d.target,
            signing_key=d.signing_key,
            ready_s=args.ready_timeout,
            identify_timeout_s=args.identify_timeout,
            radius_m=args.radius,
            circle_s=args.circle_s,
            bounds=c.Bounds(
                args.max_tracking_mm * 1e-3,
                math.radians(args.max_yaw_deg),
                args.max_prediction_mm * 1e-3,
            ),
        )
        c.validation_circle(0.0, 0.0, 0.0, radius_m=args.radius, duration_s=args.circle_s)
    except ValueError as exc:
        raise CliError(f"commission: {exc}") from None
    if args.autopilot is not None:
        code = _check(args, args.autopilot)
        if code not in (0, 1):  # 1: warnings only
            why = "has a FAIL (above): put it right" if code == 3 else "could not run"
            print(f"rov-companion: commission: FAILED at preflight: the autopilot check {why}"
                  " and run again", file=sys.stderr)  # fmt: skip
            return COMMISSION_EXIT["preflight"]
    run = c.Commissioning(options, say=lambda text: print(text, flush=True))
    try:
        outcome = run_async("commission", run.run())
    except c.CommissionError as exc:
        print(f"rov-companion: commission: FAILED at {exc.step}: {exc}", file=sys.stderr)
        return COMMISSION_EXIT[exc.step]
    except KeyboardInterrupt:
        # Ctrl-C: from the identification on, the flight was stopped (the lines above).
        print(f"rov-companion: commission: interrupted at {run.step or 'the start'}",
              file=sys.stderr)  # fmt: skip
        return 130
    v = outcome.validation
    print(
        f"commission: passed in {outcome.duration_s:.0f} s: tracking RMS "
        f"{v.tracking_rms_m * 1e3:.2f} mm, yaw {math.degrees(v.yaw_rms_rad):.3f} deg, "
        f"prediction RMS {v.prediction_rms_m * 1e3:.2f} mm; identified {outcome.identified_path}"
        f", stored {outcome.stored_path} (commission.vehicle_file: flown at every start)"
    )
    return 0


def add_restore(sub: Subparsers) -> Handler:
    p = sub.add_parser(
        "restore",
        help="give ArduSub its motor functions back (the daemon stopped, autopilot disarmed)",
        description="Write back the SERVOn_FUNCTION values the daemon's set-up saved before it "
        "set passthrough (setup.record_file), then reboot the autopilot, so that the pilot's "
        "joystick drives the thrusters through ArduSub's own mixer again without the daemon "
        "(e.g. after it crashed). Refuses, with the reason, while the autopilot is armed or a "
        "daemon is heard. Exit code 0 restored, 3 refused or failed, 2 could not start.",
    )
    p.add_argument("--connect", required=True, help="autopilot endpoint, e.g. tcp:127.0.0.1:5760")
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--config",
        default=str(SHIPPED_SERVICE),
        help="service configuration YAML whose setup.record_file to read (the shipped one)",
    )
    where.add_argument("--record", help="the saved record itself (JSON)")
    add_timeout(p, 5.0, "to wait for a heartbeat")
    return _cmd_restore


def _cmd_restore(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rov_companion.ground.restore import RestoreError, restore
    from rov_companion.mavlink.session_record import read_record

    try:
        if args.record is not None:
            path = Path(args.record)
        else:
            from rov_companion.daemon.config_files import load_service_config
            from rov_companion.daemon.strict_yaml import ConfigError

            try:
                config = load_service_config(args.config)
            except ConfigError as exc:
                raise CliError(f"restore: {args.config}: {exc}") from None
            if config.setup.record_file is None:
                raise CliError(f"restore: {args.config}: setup.record_file is null: no record")
            path = config.resolve(config.setup.record_file)
        record = read_record(path)
    except RestoreError as exc:
        raise CliError(f"restore: {exc}") from None
    try:
        lines = run_async("restore", restore(args.connect, record, heartbeat_s=args.timeout))
    except RestoreError as exc:
        print(f"restore: refused: {exc}", file=sys.stderr)
        return 3
    for line in lines:
        print(line)
    return 0
