"""The web page's process: `rov-companion web`, and `run` starting it beside the daemon.

The page runs in a process of its own so that the daemon's control loop never shares an
event loop, a core's time slice or a garbage collector with the HTTP server and its clients.
`run` with `web.listen` starts it (`beside`) and stops it when the daemon exits; `rov-companion
web` runs it alone (beside a daemon under systemd, or on the surface computer).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import secrets
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from aiohttp import web

from rov_companion.daemon.config import ServiceConfig
from rov_companion.daemon.config_files import parse_listen
from rov_companion.daemon.strict_yaml import ConfigError
from rov_companion.mavlink.link import parse_endpoint
from rov_companion.web.server import WebPage

PARENT_POLL_S = 0.5
# Beside the daemon the page runs at a lower CPU priority: on a busy companion computer the
# scheduler then gives the control loop the core first.
BESIDE_NICE = 10


def daemon_endpoint(config: ServiceConfig) -> str:
    """Where a ground tool beside the daemon reaches it: its ground link (udpin) as udpout."""
    if config.ground.endpoint is None:
        raise ConfigError("ground.endpoint", "none: the page has no way to the daemon")
    ep = parse_endpoint(config.ground.endpoint)
    host = "127.0.0.1" if ep.host in ("0.0.0.0", "::", "") else ep.host
    return f"udpout:{host}:{ep.port}"


def read_token(path: Path) -> tuple[str, bool]:
    """The access token in `path`, made (random, mode 600) if the file is missing; and
    whether it was made now. ConfigError if it cannot be read or is empty."""
    created = False
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(secrets.token_urlsafe(24) + "\n")
        created = True
    try:
        token = path.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError("web.token_file", f"cannot read {path}: {exc}") from None
    if len(token) < 8 or any(c.isspace() for c in token):
        raise ConfigError("web.token_file", f"{path}: the token must be 8+ characters, no spaces")
    return token, created


def _log(stream: IO[str], level: str, event: str, text: str, **fields: Any) -> None:
    record = {"ts": round(time.time(), 3), "level": level, "event": event, "msg": text}
    stream.write(json.dumps({**record, **fields}) + "\n")
    stream.flush()


async def serve(
    config: ServiceConfig,
    *,
    endpoint: str | None = None,
    parent_pid: int | None = None,
    stderr: IO[str] = sys.stderr,
) -> int:
    """Serve the page until SIGTERM / SIGINT, or until the process `parent_pid` is gone."""
    if config.web.listen is None or config.web.token_file is None:
        raise ConfigError("web.listen", "none: nothing to serve")
    host, port = parse_listen(config.web.listen)
    if parent_pid is not None:
        os.nice(BESIDE_NICE)
    token_path = config.resolve(config.web.token_file)
    token, created = read_token(token_path)
    if created:
        _log(stderr, "warning", "web_token", f"web access token created in {token_path}")
    page = WebPage(
        endpoint or daemon_endpoint(config),
        (config.identity.system_id, config.identity.component_id),
        token,
        config.signing_key(),
        restore_from=(
            None
            if config.setup.record_file is None
            else (config.autopilot.endpoint, config.resolve(config.setup.record_file))
        ),
    )
    runner = web.AppRunner(page.app(), access_log=None, shutdown_timeout=1.0)
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port)
        await site.start()
        bound = int(runner.addresses[0][1]) if runner.addresses else port
        _log(
            stderr,
            "info",
            "web_started",
            f"web page on http://{host}:{bound}/ (daemon at {page.endpoint})",
            web_port=bound,
        )
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        while not stop.is_set():
            if parent_pid is not None and os.getppid() != parent_pid:
                _log(stderr, "warning", "web_exit", "the daemon is gone: web page stops")
                break
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), PARENT_POLL_S)
    finally:
        await runner.cleanup()
    return 0


@contextlib.contextmanager
def beside(config_path: str, config: ServiceConfig) -> Iterator[subprocess.Popen[bytes] | None]:
    """`rov-companion web` as a child process while the daemon runs (none without web.listen);
    it shares the daemon's stderr, and is stopped (SIGTERM, then SIGKILL) when this ends."""
    if config.web.listen is None:
        yield None
        return
    command = [sys.executable, "-m", "rov_companion", "web", "--config", config_path]
    command += ["--daemon", daemon_endpoint(config), "--parent-pid", str(os.getpid())]
    child = subprocess.Popen(command)
    try:
        yield child
    finally:
        child.terminate()
        try:
            child.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
