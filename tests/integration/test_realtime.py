"""The control loop's real-time priority (`loop.realtime_priority`): granted, and refused.

The daemon asks for SCHED_FIFO once its links are open; the kernel's answer is read back from
the running process. Refused (here: the daemon run by setpriv without CAP_SYS_NICE), it says
so in a warning and runs on at the default priority. No autopilot is needed: the daemon waits
for one.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

from rov_companion.lab.sim_mavlink import daemon_process, write_service_config

pytestmark = pytest.mark.integration

NO_SYS_NICE = ("setpriv", "--inh-caps=-sys_nice", "--bounding-set=-sys_nice")


def _config(tmp_path: Path, priority: int) -> Path:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        silent_port = s.getsockname()[1]
    return write_service_config(tmp_path, silent_port, {"loop": {"realtime_priority": priority}})


def test_the_daemon_runs_its_loop_at_the_configured_priority(tmp_path: Path) -> None:
    with daemon_process(_config(tmp_path, 10)) as daemon:
        said = daemon.wait_for(lambda e: e.get("event") == "realtime", 10.0, "realtime")
        policy = os.sched_getscheduler(daemon.proc.pid)
        priority = os.sched_getparam(daemon.proc.pid).sched_priority
    assert policy == os.SCHED_FIFO | os.SCHED_RESET_ON_FORK
    assert priority == 10
    assert said["msg"] == "control loop at SCHED_FIFO priority 10"


def test_a_refused_priority_is_said_and_the_daemon_runs_on(tmp_path: Path) -> None:
    with daemon_process(_config(tmp_path, 10), wrapper=NO_SYS_NICE) as daemon:
        said = daemon.wait_for(lambda e: e.get("event") == "realtime_refused", 10.0, "refusal")
        policy = os.sched_getscheduler(daemon.proc.pid)
        running = daemon.proc.poll() is None
    assert running
    assert policy == os.SCHED_OTHER
    assert said["level"] == "warning"
    assert "refused (Operation not permitted)" in said["msg"] and "CAP_SYS_NICE" in said["msg"]
