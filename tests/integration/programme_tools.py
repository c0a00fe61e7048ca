"""What the integration tests of the daemon's identification programme share
(tests/integration/test_identify_daemon.py, tests/integration/test_commission.py).

The world (configs/worlds/light_yaw.yaml in still water), the daemon's service file for a
programme (the paper's vehicle file with a rigid-body mass as weighed), and a ground
tool (`rov-companion identify`, `rov-companion commission`) started as its own process whose
output is read while it runs, as an operator at a terminal reads it; and a hold of the world
at a known point of the programme (`world_hold`), for a test that acts while it flies.
"""

from __future__ import annotations

import contextlib
import os
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from tests.integration.test_service_e2e import service_config

REPO = Path(__file__).resolve().parents[2]
STILL = ("--config", "configs/worlds/light_yaw.yaml", "--current-max", "0",
         "--current-initial", "0")  # fmt: skip
POLL_S = 0.02


def programme_config(
    tmp_path: Path, port: int, duration_s: float, mass_kg: float,
    identify: dict[str, Any] | None = None, **sections: Any,
) -> Path:  # fmt: skip
    """The daemon's service file for a programme of `duration_s` [s] against the SITL at
    `port`, the vehicle's rigid-body mass `mass_kg` (weighed: the fit takes it as known): it
    sets the vehicle up (passthrough, reboot), has no trajectory, writes the fit to
    `tmp_path`/identified.yaml; `identify` keys and other `sections` are laid over it."""
    return service_config(
        tmp_path,
        port,
        vehicle={"controller": {"rigid_body": {"mass_kg": mass_kg}}},
        setup={"set_params": True, "allow_reboot": True, "retry_s": 0.5},
        tracking={"trajectory": None, "autostart": False},
        identify={"output": str(tmp_path / "identified.yaml"), "duration_s": duration_s,
                  **(identify or {})},
        **sections,
    )  # fmt: skip


@dataclass
class ToolProcess:
    """A running ground tool; the lines it has written so far on stdout and stderr."""

    proc: subprocess.Popen[str]
    out: list[str] = field(default_factory=list)
    err: list[str] = field(default_factory=list)
    _readers: list[threading.Thread] = field(default_factory=list)

    def wait_line(self, prefix: str, timeout_s: float) -> str:
        """The first stdout line that starts with `prefix`, waiting up to `timeout_s` [s,
        wall]; AssertionError, with what it wrote, if none comes or the tool exits first."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            line = next((x for x in self.out if x.startswith(prefix)), None)
            if line is not None:
                return line
            if self.proc.poll() is not None and not any(t.is_alive() for t in self._readers):
                break
            time.sleep(POLL_S)
        raise AssertionError(
            f"no line {prefix!r} from the tool within {timeout_s:g} s (exit {self.proc.poll()})"
            f":\n{''.join(self.out)}{''.join(self.err)}"
        )

    def finish(self, timeout_s: float) -> tuple[int, str, str]:
        """Its exit code, stdout and stderr, once it has exited within `timeout_s` [s]."""
        code = self.proc.wait(timeout_s)
        for t in self._readers:
            t.join(5.0)
        return code, "".join(self.out), "".join(self.err)


def _read(stream: Any, lines: list[str]) -> None:
    for line in stream:
        lines.append(line)


def _terminal_signals() -> None:
    # A job started in the background by a non-interactive shell inherits SIGINT ignored,
    # and Python then installs no KeyboardInterrupt handler: the tool would not hear Ctrl-C.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@contextlib.contextmanager
def tool_process(*args: str) -> Iterator[ToolProcess]:
    """`rov-companion ARGS` as its own process, with Ctrl-C (SIGINT) as at a terminal
    whatever this test's own signal dispositions; killed if it still runs when the context
    ends."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "rov_companion", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
        env={**os.environ, "PYTHONUNBUFFERED": "1"}, preexec_fn=_terminal_signals,
    )  # fmt: skip
    tool = ToolProcess(proc)
    for stream, lines in ((proc.stdout, tool.out), (proc.stderr, tool.err)):
        reader = threading.Thread(target=_read, args=(stream, lines), daemon=True)
        reader.start()
        tool._readers.append(reader)
    try:
        yield tool
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for t in tool._readers:
            t.join(5.0)
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


# ---------------------------------------------------------------- holding the world


def is_thrust_command(msg: Any) -> bool:
    """An RC_OVERRIDE with a pulse off neutral (1500 us) on some channel: a flight's command,
    not the set-up's neutral or a release (0, 65534, 65535: no pulse, channel left alone)."""
    if msg.get_type() != "RC_CHANNELS_OVERRIDE":
        return False
    pulses = [getattr(msg, f"chan{i}_raw") for i in range(1, 19)]
    return any(1000 <= p <= 2000 and p != 1500 for p in pulses)


# While the world is held the daemon hears no state and no heartbeat from the autopilot: a
# test that holds it raises the daemon's wall-clock limits for both (its `safety` section)
# above the hold, so that a flight stopped then is stopped by the test's command, not by a
# lost link.
HELD_LINK_SAFETY = {"stale_periods": 100, "heartbeat_timeout_s": 10.0}


@dataclass
class WorldHold:
    """A relay on 127.0.0.1 between the daemon (`port`) and the SITL that stops the SITL's
    process (SIGSTOP: its lockstep clock stops with it) before it passes on the daemon's
    `after`-th thrust command; `held` is set then, `release` continues the SITL."""

    port: int
    sitl: subprocess.Popen[str]
    held: threading.Event = field(default_factory=threading.Event)
    released: bool = False

    def release(self) -> None:
        if self.held.is_set() and not self.released:
            os.kill(self.sitl.pid, signal.SIGCONT)
            self.released = True


def _relay(hold: WorldHold, down: socket.socket, up: socket.socket, after: int,
           stop: threading.Event) -> None:  # fmt: skip
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    daemon: tuple[str, int] | None = None
    seen = 0
    with selectors.DefaultSelector() as sel:
        sel.register(down, selectors.EVENT_READ)
        sel.register(up, selectors.EVENT_READ)
        while not stop.is_set():
            for key, _ in sel.select(0.1):
                try:
                    if key.fileobj is up:
                        data = up.recv(65535)
                        if daemon is not None:
                            down.sendto(data, daemon)
                        continue
                    data, daemon = down.recvfrom(65535)
                    if not hold.held.is_set():
                        messages = parser.parse_buffer(data) or []
                        seen += sum(is_thrust_command(m) for m in messages)
                        if seen >= after:
                            os.kill(hold.sitl.pid, signal.SIGSTOP)
                            hold.held.set()
                    up.send(data)
                except OSError:  # a peer gone (ICMP port unreachable): the test ends
                    continue


@contextlib.contextmanager
def world_hold(sitl: subprocess.Popen[str], sitl_port: int, after: int) -> Iterator[WorldHold]:
    """A `WorldHold` relaying to the SITL at `sitl_port` (the daemon's autopilot endpoint is
    its `port`); the SITL is continued and the relay closed when the context ends."""
    down = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    down.bind(("127.0.0.1", 0))
    up.bind(("127.0.0.1", 0))
    up.connect(("127.0.0.1", sitl_port))
    hold = WorldHold(int(down.getsockname()[1]), sitl)
    stop = threading.Event()
    thread = threading.Thread(target=_relay, args=(hold, down, up, after, stop), daemon=True)
    thread.start()
    try:
        yield hold
    finally:
        stop.set()
        thread.join(5.0)
        hold.release()
        down.close()
        up.close()
