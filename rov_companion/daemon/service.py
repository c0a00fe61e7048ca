"""The companion daemon's asyncio shell: links, signals, systemd notify, logs.

`run_service` opens the autopilot and ground links, hands every decoded message and the passage
of time to the pure core (`rov_companion.daemon.core.ServiceCore`) and moves what it returns:
messages to the links, log lines to stderr, step records to the CSV log. SIGTERM / SIGINT go to
the core, which ends in neutral thrust and released channels before the loop exits.
`send_neutral` is `rov-companion neutral`, for whatever way the daemon ended.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import math
import os
import signal
import socket
import sys
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import IO

from rov_companion.daemon.config import ServiceConfig
from rov_companion.daemon.config_files import check_service
from rov_companion.daemon.core import ServiceCore, initial_trajectory
from rov_companion.daemon.logs import CsvStepLog, JsonLog
from rov_companion.daemon.margin_watch import MARGIN_SWITCH_INTERVAL_S
from rov_companion.daemon.outputs import (
    RELEASE_REPEATS,
    CoreOutput,
    LogLine,
    neutral_pwm,
    override_message,
    release_pwm,
)
from rov_companion.daemon.strict_yaml import ConfigError
from rov_companion.mavlink.link import MavlinkCodec, MavlinkLink, MavMessage, open_link
from rov_companion.mavlink.session_record import write_record
from rov_companion.mavlink.signing import LinkSigning, RefusedFrame, StreamTable
from rov_companion.trajectory.validate import TrajectoryError


class SystemdNotifier:
    """sd_notify(3) over $NOTIFY_SOCKET with a plain datagram socket; a no-op without it."""

    def __init__(self, environ: Mapping[str, str] = os.environ) -> None:
        path = environ.get("NOTIFY_SOCKET", "")
        self._address: str | None = None
        if path:
            self._address = "\0" + path[1:] if path.startswith("@") else path
        usec = environ.get("WATCHDOG_USEC", "")
        self.watchdog_s: float | None = int(usec) / 1e6 if usec.isdigit() else None

    @property
    def enabled(self) -> bool:
        return self._address is not None

    def notify(self, text: str) -> None:
        if self._address is None:
            return
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            with contextlib.suppress(OSError):
                s.sendto(text.encode(), self._address)


def link_codecs(
    config: ServiceConfig, wall_clock: Callable[[], float] = time.time
) -> dict[str, MavlinkCodec]:
    """The daemon's codecs by link name, signing with the configured key if there is one.

    Both share one table of signed streams: a frame accepted on one link is a replay on the
    other. `wall_clock` (Unix time [s]) sets the signing timestamps. Raises ConfigError if
    the key file cannot be read.
    """
    own = config.identity
    key = config.signing_key()
    if key is None:
        return {
            name: MavlinkCodec(own.system_id, own.component_id) for name in ("autopilot", "ground")
        }
    sc = config.signing
    streams: StreamTable = {}
    return {
        "autopilot": MavlinkCodec(
            own.system_id,
            own.component_id,
            signing=LinkSigning(key, sc.link_id, sc.require_autopilot),
            streams=streams,
            wall_clock=wall_clock,
        ),
        "ground": MavlinkCodec(
            own.system_id,
            own.component_id,
            signing=LinkSigning(key, sc.link_id + 1, sc.require_ground),
            streams=streams,
            wall_clock=wall_clock,
        ),
    }


def realtime_scheduling(priority: int) -> LogLine:
    """Ask for SCHED_FIFO at `priority` for this process (`loop.realtime_priority`), so that no
    process of the default scheduler (the web page, other extensions, a browser) delays a
    control step once its state has arrived. Children started later get the default scheduler
    (SCHED_RESET_ON_FORK). Refused (no CAP_SYS_NICE, no real-time budget in the cgroup): the
    daemon runs on at the default priority and says so."""
    policy = os.SCHED_FIFO | os.SCHED_RESET_ON_FORK
    try:
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except OSError as exc:
        return LogLine(
            "warning",
            "realtime_refused",
            f"loop.realtime_priority {priority}: refused ({exc.strerror}); the control loop "
            "runs at the default priority (needs CAP_SYS_NICE, or systemd's "
            "CPUSchedulingPolicy=fifo)",
        )
    return LogLine(
        "info",
        "realtime",
        f"control loop at SCHED_FIFO priority {priority}",
        (("priority", priority),),
    )


async def run_service(
    config: ServiceConfig,
    *,
    stderr: IO[str] = sys.stderr,
    environ: Mapping[str, str] = os.environ,
    shutdown: asyncio.Event | None = None,
    tick_s: float = 0.02,
) -> int:
    """Run the daemon until SIGTERM / SIGINT (or `shutdown` is set); returns the exit code."""
    log = JsonLog(stderr, config.log.level)
    notifier = SystemdNotifier(environ)
    try:
        trajectory = initial_trajectory(config)
    except TrajectoryError as exc:
        log.write(LogLine("error", "config", f"tracking trajectory: {exc}"))
        return 2
    try:
        codecs = link_codecs(config)
    except ConfigError as exc:
        log.write(LogLine("error", "config", str(exc)))
        return 2
    # The delay margin's computations while flying (15-60 ms each) run here, off the event
    # loop that handles the autopilot's datagrams and the control step; the interpreter hands
    # the GIL back to the loop within MARGIN_SWITCH_INTERVAL_S while one runs.
    switch_interval_s = sys.getswitchinterval()
    sys.setswitchinterval(MARGIN_SWITCH_INTERVAL_S)
    margin_executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="margin")
    core = ServiceCore(config, trajectory, margin_executor)
    csv_log = CsvStepLog(config.resolve(config.log.csv_path)) if config.log.csv_path else None
    loop = asyncio.get_running_loop()
    clock = time.monotonic
    links: dict[str, MavlinkLink] = {}

    def dispatch(out: CoreOutput) -> None:
        if out.record is not None and config.setup.record_file is not None:
            # Before the PARAM_SETs of the same output go out: a crash right after them
            # still leaves the record for `rov-companion restore`.
            path = config.resolve(config.setup.record_file)
            try:
                write_record(path, out.record)
                log.write(LogLine("info", "outputs_recorded", f"output functions saved to {path}"))
            except OSError as exc:
                log.write(LogLine("error", "outputs_recorded", f"cannot write {path}: {exc}"))
        tx_ns = 0
        for s in out.sends:
            targets = ("autopilot", "ground") if s.to == "both" else (s.to,)
            for name in targets:
                link = links.get(name)
                if link is not None and link.send(s.msg) and not tx_ns and out.step is not None:
                    if s.msg.get_type() == "RC_CHANNELS_OVERRIDE":
                        # Added latency: state datagram in -> override framed and handed to
                        # the socket.
                        tx_ns = link.last_tx_ns
        if out.step is not None and csv_log is not None:
            csv_log.write(out.step, (tx_ns - out.step.rx_ns) * 1e-9 if tx_ns else math.nan)
        for line in out.logs:
            log.write(line)

    def on_autopilot(msg: MavMessage, rx_ns: int) -> None:
        dispatch(core.on_autopilot(msg, rx_ns, clock()))

    def on_ground(msg: MavMessage, rx_ns: int) -> None:
        dispatch(core.on_ground(msg, clock()))

    def on_autopilot_connected() -> None:
        dispatch(core.on_autopilot_link(clock()))

    def on_refused_autopilot(refused: RefusedFrame, rx_ns: int) -> None:
        dispatch(core.on_refused(refused, "autopilot", clock()))

    def on_refused_ground(refused: RefusedFrame, rx_ns: int) -> None:
        dispatch(core.on_refused(refused, "ground", clock()))

    try:
        links["autopilot"] = await open_link(
            config.autopilot.endpoint,
            codecs["autopilot"],
            on_autopilot,
            refusal_handler=on_refused_autopilot,
            connected_handler=on_autopilot_connected,
        )
        if config.ground.endpoint is not None:
            links["ground"] = await open_link(
                config.ground.endpoint,
                codecs["ground"],
                on_ground,
                refusal_handler=on_refused_ground,
            )
    except OSError as exc:
        log.write(LogLine("error", "link", f"cannot open a link: {exc}"))
        for link in links.values():
            await link.close()
        margin_executor.shutdown(wait=False)
        sys.setswitchinterval(switch_interval_s)
        return 1
    stop_event = shutdown or asyncio.Event()

    def on_signal(name: str) -> None:
        notifier.notify(f"STOPPING=1\nSTATUS=stopping: {name} received")
        dispatch(core.request_shutdown(f"{name} received", clock()))

    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, on_signal, sig.name)
    if config.loop.realtime_priority is not None:
        log.write(realtime_scheduling(config.loop.realtime_priority))
    log.write(
        LogLine(
            "info",
            "started",
            f"rov-companion running: autopilot {config.autopilot.endpoint}, "
            f"ground {config.ground.endpoint}, controller {config.loop.controller}",
            (("autopilot_port", links["autopilot"].local_port),)
            + ((("ground_port", links["ground"].local_port),) if "ground" in links else ()),
        )
    )
    path = config.vehicle_file
    log.write(LogLine("info", "vehicle_file", config.vehicle_description(), (("path", path),)))
    # Everything built so far (pymavlink's dialect, the QP, the config) lives as long as the
    # daemon: out of the collector's way, a full collection no longer walks it in mid-step.
    gc.freeze()
    notifier.notify("READY=1\nSTATUS=idle: waiting for the autopilot")
    watchdog_every_s = notifier.watchdog_s / 2 if notifier.watchdog_s else None
    next_watchdog_s = 0.0
    last_status = ""
    try:
        while not core.finished:
            if stop_event.is_set() and not core.shutting_down:
                dispatch(core.request_shutdown("shutdown requested", clock()))
            core.rx_errors = sum(link.stats.rx_parse_errors for link in links.values())
            now = clock()
            dispatch(core.tick(now))
            status = core.status_text()
            if status != last_status:
                last_status = status
                notifier.notify(f"STATUS={status}")
            if watchdog_every_s is not None and now >= next_watchdog_s:
                next_watchdog_s = now + watchdog_every_s
                notifier.notify("WATCHDOG=1")
            await asyncio.sleep(tick_s)
    finally:
        notifier.notify("STOPPING=1")
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.remove_signal_handler(sig)
        for link in links.values():
            await link.close()
        if csv_log is not None:
            csv_log.close()
        margin_executor.shutdown(wait=False, cancel_futures=True)
        sys.setswitchinterval(switch_interval_s)
    log.write(LogLine("info", "exit", f"stopped: {core.stop_reason or 'shutdown'}"))
    return 0


async def send_neutral_async(
    config: ServiceConfig, *, timeout_s: float = 5.0, stderr: IO[str] = sys.stderr
) -> int:
    """Neutral on the passthrough channels for neutral_hold_s, then release; 0 if sent.

    For `rov-companion neutral` (the systemd unit's ExecStopPost): it runs after the daemon,
    whatever way the daemon ended, so that no thruster keeps its last command. On a udpin or
    tcp endpoint it waits (up to `timeout_s`) to hear from the autopilot, to know where to send.
    """
    log = JsonLog(stderr, config.log.level)
    own = config.identity
    try:
        key = config.signing_key()
    except ConfigError as exc:
        log.write(LogLine("error", "neutral", f"{exc}: neutral sent unsigned"))
        key = None
    # Signed as a stream of its own (a daemon that died may have sent later timestamps on
    # its own); it listens only to find the autopilot, so unsigned frames are let in.
    signing = (
        LinkSigning(key, config.signing.link_id + 2, require_signed=False)
        if key is not None
        else None
    )
    heard = asyncio.Event()
    link = await open_link(
        config.autopilot.endpoint,
        MavlinkCodec(own.system_id, own.component_id, signing=signing),
        lambda m, t: heard.set(),
    )
    try:
        if link.endpoint.kind != "udpout":
            # udpin learns where the autopilot is from its first datagram; TCP must connect.
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(heard.wait(), timeout_s)
        if not link.has_peer:
            log.write(LogLine("error", "neutral", "no autopilot heard: neutral not sent"))
            return 1
        target = (config.autopilot.system_id, config.autopilot.component_id)
        channels = tuple(o.rc_channel for o in config.vehicle.thrusters.outputs)
        period_s = config.loop.period_s
        n_neutral = max(1, math.ceil(config.safety.neutral_hold_s / period_s))
        for _ in range(n_neutral):
            link.send(override_message(*target, neutral_pwm(channels)))
            await asyncio.sleep(period_s)
        for _ in range(RELEASE_REPEATS):
            link.send(override_message(*target, release_pwm(channels)))
            await asyncio.sleep(period_s)
        log.write(
            LogLine(
                "info",
                "neutral",
                f"neutral sent to RC channels {', '.join(map(str, channels))}, then released",
            )
        )
        return 0
    finally:
        await link.close()


def send_neutral(config: ServiceConfig, *, timeout_s: float = 5.0) -> int:
    """Blocking form of `send_neutral_async` (for the CLI)."""
    return asyncio.run(send_neutral_async(config, timeout_s=timeout_s))


def apply_overrides(
    config: ServiceConfig,
    *,
    autopilot: str | None = None,
    ground: str | None = None,
    controller: str | None = None,
    csv_path: str | None = None,
    autostart: bool | None = None,
    log_level: str | None = None,
) -> ServiceConfig:
    """The config with the command-line flags that were given laid over it, checked again."""
    c = config
    if autopilot is not None:
        c = replace(c, autopilot=replace(c.autopilot, endpoint=autopilot))
    if ground is not None:
        c = replace(c, ground=replace(c.ground, endpoint=None if ground == "none" else ground))
    if controller is not None:
        c = replace(c, loop=replace(c.loop, controller=controller))  # type: ignore[arg-type]
    if csv_path is not None:
        c = replace(c, log=replace(c.log, csv_path=str(Path(csv_path).resolve())))
    if log_level is not None:
        c = replace(c, log=replace(c.log, level=log_level))  # type: ignore[arg-type]
    if autostart is not None:
        c = replace(c, tracking=replace(c.tracking, autostart=autostart))
    check_service(c)
    return c
