"""The BlueOS extension's command (the Dockerfile's CMD) as a real process against the SITL.

The image cannot be built here (its base image comes from a registry this machine cannot
reach), so its command runs as it would in the container, with the paths adapted only: the
image's /app/blueos is the repository's blueos/, the bound /config a fresh folder, and
`rov-companion` the installed package's entry point. The SITL sends to the daemon's
autopilot port as BlueOS's mavlink-router does through a "UDP Client" endpoint. The ports of
the shipped configuration are moved to free ones (the machine is shared).

    docker stop    SIGTERM to the command: the daemon stops in neutral, the command exits 0
    crash          the daemon killed mid-trajectory: the command sends neutral and releases
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rov_companion.lab.sim_mavlink import DaemonProcess, SitlProcess, sitl_process, stop_process
from tests.unit.test_blueos import DOCKERFILE, dockerfile_instructions
from tests.webstack import PASSTHROUGH_PARAMS, REPO_ROOT, free_udp_port, wait_until

pytestmark = pytest.mark.integration
CIRCLE = REPO_ROOT / "configs/trajectories/paper_circle.yaml"


def _container_command() -> list[str]:
    (cmd,) = [r for w, r in dockerfile_instructions(DOCKERFILE.read_text()) if w == "CMD"]
    return [part.replace("/app/blueos", str(REPO_ROOT / "blueos")) for part in json.loads(cmd)]


def _http(url: str, *, token: str | None = None, body: bytes | None = None) -> Any:
    request = urllib.request.Request(url, data=body, method="POST" if body is not None else "GET")
    if token is not None:
        request.add_header("Authorization", f"Bearer {token}")
    with urllib.request.urlopen(request, timeout=10) as r:
        return json.loads(r.read())


@dataclass
class Container:
    proc: subprocess.Popen[bytes]
    log: DaemonProcess
    sitl: SitlProcess
    config_dir: Path
    shipped: str
    url: str


@contextlib.contextmanager
def container(tmp_path: Path) -> Iterator[Container]:
    """The command running against the SITL, its page answering and the vehicle ready."""
    # The image's /app/blueos/defaults, as its COPY lines fill it.
    defaults = tmp_path / "defaults"
    defaults.mkdir()
    shutil.copy(REPO_ROOT / "blueos/defaults/service.yaml", defaults)
    shutil.copy(REPO_ROOT / "configs/vehicles/bluerov2.yaml", defaults / "vehicle.yaml")
    config_dir = tmp_path / "config"
    config_dir.mkdir()
    autopilot_port, ground_port = free_udp_port(), free_udp_port()
    shipped = (defaults / "service.yaml").read_text()
    for old, new in (("14770", str(autopilot_port)), ("14771", str(ground_port)), (":9200", ":0")):
        assert old in shipped
        shipped = shipped.replace(old, new)
    (config_dir / "service.yaml").write_text(shipped)
    env = {
        **os.environ,
        "PATH": f"{Path(sys.executable).parent}:{os.environ.get('PATH', '')}",
        "ROV_COMPANION_CONFIG": str(config_dir),
        "ROV_COMPANION_DEFAULTS": str(defaults),
    }
    log_path = tmp_path / "container.log"
    with sitl_process(
        tmp_path,
        params=PASSTHROUGH_PARAMS,
        lockstep=False,
        extra_args=["--out", f"127.0.0.1:{autopilot_port}"],
        stderr_path=tmp_path / "sitl.log",
    ) as sitl:
        with log_path.open("wb") as log:
            proc = subprocess.Popen(_container_command(), stderr=log, env=env)
        try:
            daemon = DaemonProcess(proc, log_path)  # type: ignore[arg-type]
            started = daemon.wait_for(lambda e: e.get("event") == "started", 30.0, "start-up")
            assert started["autopilot_port"] == autopilot_port
            web = daemon.wait_for(lambda e: e.get("event") == "web_started", 20.0, "web page")
            url = f"http://127.0.0.1:{web['web_port']}/"
            # Through the page's link: the daemon has locked on to the SITL and is ready.
            wait_until(
                lambda: (
                    (s := _http(url + "api/state"))["values"].get("ready") == 1.0
                    and s["mode"] == "idle"
                ),
                30.0,
                "vehicle ready, daemon idle",
            )
            yield Container(proc, daemon, sitl, config_dir, shipped, url)
        finally:
            stop_process(proc)


def test_container_command_starts_the_service_and_stops_on_sigterm(tmp_path: Path) -> None:
    with container(tmp_path) as c:
        assert _http(c.url + "register_service")["name"] == "ROV Companion"
        # First start: the missing default copied, the operator's file kept; token, logs.
        assert (c.config_dir / "service.yaml").read_text() == c.shipped
        vehicle = (c.config_dir / "vehicle.yaml").read_text()
        assert vehicle == (REPO_ROOT / "configs/vehicles/bluerov2.yaml").read_text()
        assert stat.S_IMODE((c.config_dir / "web.token").stat().st_mode) == 0o600
        assert (c.config_dir / "logs/steps.csv").exists()
        # docker stop: SIGTERM to the command (PID 1 in the container).
        c.proc.send_signal(signal.SIGTERM)
        assert c.proc.wait(timeout=15.0) == 0
        events = c.log.events()
        assert any(e.get("event") == "exit" for e in events)
        time.sleep(0.5)
        with pytest.raises(OSError):
            urllib.request.urlopen(c.url + "register_service", timeout=2)


def _children(pid: int) -> list[int]:
    text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    return [int(p) for p in text.split()]


def test_a_killed_daemon_is_followed_by_neutral(tmp_path: Path) -> None:
    with container(tmp_path) as c:
        token = (c.config_dir / "web.token").read_text().strip()
        boundary = b'--B\r\nContent-Disposition: form-data; name="file"; filename="c.yaml"'
        form = boundary + b"\r\n\r\n" + CIRCLE.read_bytes() + b"\r\n--B--\r\n"
        request = urllib.request.Request(c.url + "api/upload", data=form, method="POST")
        request.add_header("Authorization", f"Bearer {token}")
        request.add_header("Content-Type", "multipart/form-data; boundary=B")
        with urllib.request.urlopen(request, timeout=15) as r:
            assert json.loads(r.read())["ok"]
        assert _http(c.url + "api/command/start", token=token, body=b"")["ok"]
        c.log.wait_mode("tracking", 10.0)
        time.sleep(2.0)
        (daemon_pid,) = _children(c.proc.pid)
        os.kill(daemon_pid, signal.SIGKILL)
        # The command exits as the shell reports the daemon's end (128 + SIGKILL), after neutral.
        assert c.proc.wait(timeout=15.0) == 128 + signal.SIGKILL
        assert [e for e in c.log.events() if e.get("event") == "neutral"][-1]["level"] == "info"
        truth = c.sitl.truth()
        servo = np.column_stack([truth[f"servo{n}_us"] for n in range(1, 5)])
    active = np.flatnonzero(np.any((servo != 1500) & (servo != 0), axis=1))
    assert active.size > 10
    tail = servo[active[-1] + 1 :]
    assert np.any(np.all(tail == 1500, axis=1)) and np.all(tail[-1] == 0), tail[-5:]
    assert np.all((tail == 1500) | (tail == 0))
