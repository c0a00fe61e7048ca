"""The paper's experiment as real processes over UDP loopback: SITL, daemon and the CLI.

For each controller: the SITL starts cold in lockstep (motor outputs on SERVO1..4), the daemon
starts with no trajectory, finds the outputs wrong, writes the passthrough parameters, reboots
the autopilot and waits for its position estimate; the trajectory goes up through
`rov-companion upload` and tracking begins with `rov-companion start`, both as separate
processes talking to the daemon's ground port, as from a surface computer. The run ends when
the daemon reports idle after the trajectory (on_end: neutral). Metrics come from the SITL's
truth log, aligned to trajectory time through the daemon's step log.

The process helpers here are the one way this project starts the SITL (`sitl_process`) and
the daemon (`write_service_config`, `daemon_process`) on 127.0.0.1, runs the CLI
(`run_cli`) and reads their logs while they run (`read_csv_columns`, `count_rows`,
`DaemonProcess.events`); the integration tests use them too. Every process is stopped when
its context ends, however it ends.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from rov_companion.control.model import HorizontalModel, RigidBodyParams, ThrusterGeometry
from rov_companion.lab.scenario import RunLog, SimError
from rov_companion.trajectory.base import Trajectory
from sitl.config import merge
from sitl.truthlog import read_truth_log

FloatArray = NDArray[np.float64]

REPO_CONFIGS = Path(__file__).resolve().parents[2] / "configs"
# How long a process may take to start (imports, sockets): a failure detector, not a figure.
# The fault flights start five SITL + daemon pairs at once; beside two CPU-bound processes on
# two cores their daemons took more than 30 s to log their start (issue 20's load runs).
START_TIMEOUT_S = 60.0
SETUP_TIMEOUT_S = 90.0
CLI_TIMEOUT_S = 30.0
# An upload of a long trajectory, or a start while the vehicle is set up, may take longer.
SLOW_CLI_TIMEOUT_S = 60.0
POLL_S = 0.05
# A flight's set-up (power-on, parameters, reboot, EKF) runs on the lockstep SITL's idle clock
# at this speed with the world held still; the start waits until the autopilot has been up
# FLIGHT_EKF_DELAY_S + SETTLE_S of simulated time (`wait_settled`).
SETUP_SPEED = 10.0
FLIGHT_EKF_DELAY_S = 2.0
SETTLE_S = 16.0
TRACKING_MODE = "tracking"
# The daemon's safety.arm_timeout_s in a flight (5 s shipped; see `fly`).
ARM_TIMEOUT_S = 30.0


def _freeze_idle() -> tuple[str, ...]:
    """The SITL's setting that holds the world still while the daemon is idle (set-up)."""
    return ("--set", "clock.lockstep_freeze_idle=true")


# ---------------------------------------------------------------- processes


def stop_process(proc: subprocess.Popen[Any], timeout_s: float = 10.0) -> None:
    """SIGTERM (the daemon's and the SITL's clean exit), then SIGKILL if it does not exit
    within `timeout_s` [s, wall]."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)


def read_line(proc: subprocess.Popen[str], timeout_s: float) -> str:
    """The next line of the process's stdout pipe, waiting at most `timeout_s` [s, wall].

    SimError if nothing comes in time or the process exits first.
    """
    stream = proc.stdout
    if stream is None:
        raise SimError(f"{proc.args!r} has no stdout pipe")
    with selectors.DefaultSelector() as sel:
        sel.register(stream, selectors.EVENT_READ)
        if not sel.select(timeout_s):
            raise SimError(f"no output from {proc.args!r} within {timeout_s:g} s")
    line = stream.readline()
    if not line:
        raise SimError(f"{proc.args!r} exited with {proc.wait()}")
    return line


def parse_sitl_ready_line(line: str) -> dict[str, int]:
    """The ports of the SITL's ready line ``rov-sitl: udp HOST:PORT [tcp HOST:PORT]``.

    Returns {"udp": port} plus "tcp" when it serves TCP; SimError for any other line.
    """
    words = line.split()
    if words[:1] != ["rov-sitl:"] or len(words) % 2 != 1:
        raise SimError(f"not the SITL's ready line: {line.strip()!r}")
    ports: dict[str, int] = {}
    for kind, address in zip(words[1::2], words[2::2], strict=True):
        _, sep, port = address.rpartition(":")
        if not sep or not port.isdigit():
            raise SimError(f"not the SITL's ready line: {line.strip()!r}")
        ports[kind] = int(port)
    if "udp" not in ports:
        raise SimError(f"not the SITL's ready line: {line.strip()!r}")
    return ports


def read_csv_columns(path: Path) -> dict[str, NDArray[Any]]:
    """A CSV log as columns: numbers as float arrays, anything else as string arrays.

    Safe on a log that is still being written: a last row cut short is left out.
    """
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return {}
    header, body = rows[0], [r for r in rows[1:] if len(r) == len(rows[0])]
    cols: dict[str, NDArray[Any]] = {}
    for i, name in enumerate(header):
        values = [r[i] for r in body]
        try:
            cols[name] = np.array([float(v) for v in values])
        except ValueError:
            cols[name] = np.array(values)
    return cols


def count_rows(path: Path) -> int:
    """Data rows written so far to a CSV log (0 before it exists), without parsing it."""
    if not path.exists():
        return 0
    with path.open("rb") as f:
        return max(0, f.read().count(b"\n") - 1)


@dataclass(frozen=True)
class SitlProcess:
    """A running SITL: its process, UDP port (and TCP port if it serves TCP), truth log."""

    proc: subprocess.Popen[str]
    port: int
    truth_path: Path
    tcp_port: int | None = None

    def truth(self) -> dict[str, NDArray[Any]]:
        """The truth log so far (see sitl.truthlog for its columns)."""
        return read_csv_columns(self.truth_path)


@contextlib.contextmanager
def sitl_process(
    work_dir: Path,
    *,
    seed: int = 1,
    params: Sequence[str] = (),
    ekf_delay_s: float = 1.0,
    speed: float = 1.0,
    lockstep: bool = True,
    extra_args: Sequence[str] = (),
    truth_name: str = "truth.csv",
    stderr_path: Path | None = None,
    listen_port: int = 0,
) -> Iterator[SitlProcess]:
    """`python -m sitl` on UDP port `listen_port` of 127.0.0.1 (0: a free one), stopped when
    the context ends.

    `params` are autopilot parameters at power-on (``NAME=VALUE``), `ekf_delay_s` [s] the time
    from boot to a position estimate, `speed` the real-time factor (in lockstep: the pace of
    its fallback steps), `extra_args` more SITL flags (world options, ``--tcp``,
    ``--config``), `truth_name` the truth log's file name in `work_dir`. The SITL's stderr
    goes to `stderr_path`, or is inherited when None.
    """
    truth = work_dir / truth_name
    cmd = [
        sys.executable, "-m", "sitl", "--listen", f"127.0.0.1:{listen_port}",
        *(["--lockstep"] if lockstep else []), "--speed", str(speed),
        "--ekf-delay-s", str(ekf_delay_s), "--seed", str(seed), "--truth-log", str(truth),
        *(a for p in params for a in ("--param", p)), *extra_args,
    ]  # fmt: skip
    with contextlib.ExitStack() as files:
        err = files.enter_context(stderr_path.open("w")) if stderr_path is not None else None
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True)
    try:
        ports = parse_sitl_ready_line(read_line(proc, START_TIMEOUT_S))
        yield SitlProcess(proc, ports["udp"], truth, ports.get("tcp"))
    finally:
        stop_process(proc)
        if proc.stdout is not None:
            proc.stdout.close()


def write_service_config(
    work_dir: Path,
    autopilot_port: int,
    overrides: Mapping[str, Any] | None = None,
    *,
    vehicle: Mapping[str, Any] | None = None,
    vehicle_file: Path | None = None,
    name: str = "service.yaml",
) -> Path:
    """The shipped configs/service.yaml for a daemon on loopback, written to `work_dir/name`.

    The autopilot link goes out to 127.0.0.1:`autopilot_port`, the ground link listens on a
    free port of 127.0.0.1 (the daemon logs it), the step log is `work_dir`/steps.csv (written
    as an absolute path: a relative one would mean the written file's folder). Then
    `overrides` are laid over it (nested mappings merge key by key, anything else replaces,
    so ``{"tracking": {"trajectory": None}}`` leaves no trajectory), and `vehicle` over
    `vehicle_file` (default configs/vehicles/paper.yaml; written inline when `vehicle` is
    given).
    """
    data = yaml.safe_load((REPO_CONFIGS / "service.yaml").read_text())
    if vehicle_file is None:
        vehicle_file = REPO_CONFIGS / "vehicles" / "paper.yaml"
    vehicle_file = vehicle_file.resolve()
    data["vehicle"] = (
        merge(yaml.safe_load(vehicle_file.read_text()), vehicle)
        if vehicle is not None
        else str(vehicle_file)
    )
    data["autopilot"]["endpoint"] = f"udpout:127.0.0.1:{autopilot_port}"
    data["ground"]["endpoint"] = "udpin:127.0.0.1:0"
    data["log"]["csv_path"] = str((work_dir / "steps.csv").resolve())
    path = work_dir / name
    path.write_text(yaml.safe_dump(merge(data, overrides or {})))
    return path


def write_flight_config(
    work_dir: Path, port: int, overrides: Mapping[str, Any], vehicle_file: Path | None
) -> Path:
    """The service file of a flight whose SITL (at `port`) starts cold: `write_service_config`
    with the daemon setting the vehicle up (passthrough parameters, a reboot) and waiting, with
    no trajectory, for the tools' commands; `overrides` are laid over that."""
    cold = {
        "setup": {"set_params": True, "allow_reboot": True, "rc_override_time_s": 0.5,
                  "retry_s": 0.5},
        "tracking": {"trajectory": None, "autostart": False},
    }  # fmt: skip
    return write_service_config(work_dir, port, merge(cold, overrides), vehicle_file=vehicle_file)


@dataclass
class DaemonProcess:
    """A running daemon; its JSON log records (stderr) are read back from `log_path`."""

    proc: subprocess.Popen[bytes]
    log_path: Path
    _events: list[dict[str, Any]] = field(default_factory=list)
    _offset: int = 0

    def events(self) -> list[dict[str, Any]]:
        """The log's JSON records so far, read incrementally (polling stays cheap)."""
        with self.log_path.open("rb") as f:
            f.seek(self._offset)
            data = f.read()
        complete = data[: data.rfind(b"\n") + 1]
        self._offset += len(complete)
        for line in complete.decode(errors="replace").splitlines():
            with contextlib.suppress(json.JSONDecodeError):
                self._events.append(json.loads(line))
        return self._events

    def wait_for(
        self,
        pred: Callable[[dict[str, Any]], bool],
        timeout_s: float = 30.0,
        what: str = "the awaited log record",
    ) -> dict[str, Any]:
        """The first log record that satisfies `pred`, waiting up to `timeout_s` [s, wall].

        SimError, with the log's last lines, if none comes in time or the daemon exits.
        """
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for e in self.events():
                if pred(e):
                    return e
            if self.proc.poll() is not None:
                break
            time.sleep(POLL_S)
        tail = "\n".join(self.log_path.read_text(errors="replace").splitlines()[-15:])
        raise SimError(
            f"daemon: {what} did not happen (exit {self.proc.poll()}); {self.log_path} ends:\n"
            f"{tail}"
        )

    def wait_mode(self, mode: str, timeout_s: float = 30.0) -> dict[str, Any]:
        """The first record of a change to service mode `mode` ("tracking", "idle", ...)."""
        return self.wait_for(
            lambda e: e.get("event") == "mode" and str(e.get("msg", "")).startswith(f"mode {mode}"),
            timeout_s,
            f"mode {mode}",
        )

    @property
    def ground_port(self) -> int:
        """The UDP port of 127.0.0.1 the daemon's ground link listens on."""
        started = self.wait_for(lambda e: e.get("event") == "started", what="start-up")
        return int(started["ground_port"])


def free_udp_port() -> int:
    """A UDP port of 127.0.0.1 free at the moment (for processes started together)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def daemon_process(
    config: Path,
    *,
    args: Sequence[str] = (),
    env: Mapping[str, str] | None = None,
    wait: bool = True,
    wrapper: Sequence[str] = (),
) -> Iterator[DaemonProcess]:
    """`rov-companion run --config CONFIG ARGS` once it has started (its links are open; at
    once if not `wait`), stopped when the context ends. Its log is `daemon-<config stem>.log`
    next to `config`; `env` is added to this process's environment; `wrapper` is a command
    that runs it (e.g. setpriv with a capability dropped)."""
    log_path = config.parent / f"daemon-{config.stem}.log"
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [
                *wrapper,
                *(sys.executable, "-m", "rov_companion", "run", "--config", str(config), *args),
            ],
            stdout=subprocess.DEVNULL,
            stderr=log,
            env={**os.environ, **(env or {})},
        )
    try:
        daemon = DaemonProcess(proc, log_path)
        if wait:
            daemon.wait_for(lambda e: e.get("event") == "started", START_TIMEOUT_S, "start-up")
        yield daemon
    finally:
        stop_process(proc)


def run_cli(*args: str, timeout_s: float = CLI_TIMEOUT_S) -> subprocess.CompletedProcess[str]:
    """`rov-companion ARGS` as its own process; its exit code and output, as text."""
    return subprocess.run(
        [sys.executable, "-m", "rov_companion", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


# ---------------------------------------------------------------- the experiment


def fly(
    controller: str,
    trajectory_file: Path,
    trajectory: Trajectory,
    work_dir: Path,
    seed: int,
    world_args: Sequence[str] = (),
    service_overrides: Mapping[str, Any] | None = None,
    *,
    vehicle_file: Path | None = None,
) -> RunLog:
    """One controller through SITL + daemon + CLI; the RunLog of the tracked part.

    The SITL and the daemon start together, as on a vehicle at power-on. `world_args` are
    SITL flags (``--config WORLD.yaml`` for another truth), `service_overrides` are laid over
    the daemon's configuration, `vehicle_file` is the daemon's vehicle file (default:
    configs/vehicles/paper.yaml). A run the daemon stops before the trajectory's end (the
    loop guard, a fault) ends the log there; its reason is the log's `stop_reason`."""
    work_dir.mkdir(parents=True, exist_ok=True)
    port = free_udp_port()
    flight = {
        "loop": {"controller": controller, "lockstep_echo": True},
        "tracking": {"on_end": "neutral"},
        # The arming waits on the wall clock for the autopilot's armed heartbeat, which a
        # lockstep SITL on a loaded machine sends more slowly than real time.
        "safety": {"arm_timeout_s": ARM_TIMEOUT_S},
    }
    config = write_flight_config(
        work_dir, port, merge(flight, service_overrides or {}), vehicle_file
    )
    with (
        daemon_process(config, wait=False) as daemon,
        sitl_process(
            work_dir,
            seed=seed,
            ekf_delay_s=FLIGHT_EKF_DELAY_S,
            speed=SETUP_SPEED,
            extra_args=(*_freeze_idle(), *world_args),
            stderr_path=work_dir / "sitl.log",
            listen_port=port,
        ) as sim,
    ):
        connect = f"udpout:127.0.0.1:{daemon.ground_port}"
        upload = run_cli(
            "upload", str(trajectory_file), "--connect", connect, "--no-progress",
            timeout_s=SLOW_CLI_TIMEOUT_S,
        )  # fmt: skip
        if upload.returncode != 0:
            raise SimError(f"upload failed: {upload.stderr.strip()}")
        # Not before the vehicle is set up: each refused start is a process started.
        daemon.wait_for(lambda e: e.get("event") == "vehicle_ready", SETUP_TIMEOUT_S, "ready")
        wait_settled(sim, FLIGHT_EKF_DELAY_S + SETTLE_S)
        deadline = time.monotonic() + SETUP_TIMEOUT_S
        while True:
            # The daemon refuses `start` until the vehicle is set up: retry, as an operator.
            result = run_cli("start", "--connect", connect, timeout_s=SLOW_CLI_TIMEOUT_S)
            if result.returncode == 0:
                break
            if time.monotonic() > deadline:
                raise SimError(f"start refused: {result.stderr.strip()}")
            time.sleep(1.0)
        daemon.wait_mode(TRACKING_MODE, SETUP_TIMEOUT_S)
        tracking_since = time.monotonic()
        timeout_s = trajectory.duration_s + SETUP_TIMEOUT_S
        stop = daemon.wait_mode("stopping", timeout_s)
        daemon.wait_for(
            lambda e: (
                e.get("event") == "mode"
                and str(e.get("msg", "")).startswith("mode idle")
                and e.get("previous") == "stopping"
            ),
            timeout_s,
            "the end of the trajectory",
        )
        wall_s = time.monotonic() - tracking_since
    truth = read_truth_log(sim.truth_path)
    steps = read_csv_columns(work_dir / "steps.csv")
    log = replace(
        _run_log(controller, trajectory, truth, steps, wall_s),
        lockstep_timeouts=lockstep_timeouts(truth),
    )
    reason = str(stop.get("msg", "")).removeprefix("mode stopping: ")
    return log if reason.endswith(" ended") else replace(log, stop_reason=reason)


def wait_settled(sim: SitlProcess, since_boot_s: float) -> None:
    """Wait until the autopilot has been up `since_boot_s` of simulated time (truth log).

    A lockstep flight's world is held still until the daemon drives it
    (`clock.lockstep_freeze_idle`), but the daemon's state filter sees each idle sample: after
    about 90 identical ones it is at its fixed point to the last bit (the same gain whatever
    the wait), so a start after SETTLE_S flies the same however long the set-up took."""
    deadline = time.monotonic() + SETUP_TIMEOUT_S
    while time.monotonic() < deadline:
        tb = read_csv_columns(sim.truth_path).get("time_boot_ms")
        if tb is not None and len(tb) and tb[-1] >= since_boot_s * 1000.0:
            return
        time.sleep(POLL_S)
    raise SimError(f"the autopilot was not up {since_boot_s:g} s within {SETUP_TIMEOUT_S:g} s")


def lockstep_timeouts(truth: Mapping[str, NDArray[Any]]) -> int:
    """The SITL's lockstep time-outs over a run after its last reboot (truth log counts)."""
    tb = np.asarray(truth["time_boot_ms"], dtype=float)
    counts = np.asarray(truth["lockstep_timeouts"], dtype=float)
    if len(counts) == 0:
        return 0
    back = np.nonzero(np.diff(tb) < 0)[0]
    first = int(back[-1] + 1) if len(back) else 0
    return int(counts[-1] - counts[first])


def identify(
    work_dir: Path,
    seed: int,
    world_args: Sequence[str] = (),
    *,
    vehicle_file: Path | None = None,
    output: Path,
    timeout_s: float = 900.0,
) -> Path:
    """The identification programme through SITL + daemon + `rov-companion identify
    --connect`: the daemon (base vehicle file `vehicle_file`) flies it, fits it and writes
    `output`; SimError with the daemon's reason when the fit is refused."""
    work_dir.mkdir(parents=True, exist_ok=True)
    with sitl_process(
        work_dir, seed=seed, ekf_delay_s=2.0, extra_args=world_args,
        stderr_path=work_dir / "sitl.log",
    ) as sim:  # fmt: skip
        fit = {"output": str(output.resolve())}
        flight = {"loop": {"lockstep_echo": True}, "identify": fit}
        config = write_flight_config(work_dir, sim.port, flight, vehicle_file)
        with daemon_process(config) as daemon:
            connect = f"udpout:127.0.0.1:{daemon.ground_port}"
            result = run_cli(
                "identify", "--connect", connect, "--ready-timeout", str(SETUP_TIMEOUT_S),
                timeout_s=timeout_s,
            )  # fmt: skip
    print(result.stdout, end="", flush=True)
    if result.returncode != 0:
        raise SimError(f"identification refused: {result.stderr.strip()}")
    return output


def _interval_disturbance(truth: dict[str, FloatArray], first: int) -> FloatArray:
    """The lumped disturbance d_M of eq. 6 over each truth-log interval, from the truth.

    Row k holds the mean over the step that ended at row k: the change of the true
    earth-frame velocity per second less the nominal model's known part under the thrust that
    was applied (constant over a step). Row `first` has no interval and is NaN.
    """
    model = HorizontalModel(RigidBodyParams(), ThrusterGeometry())
    yaw = truth["yaw_rad"][first:]
    c, s = np.cos(yaw), np.sin(yaw)
    u, v, r = (truth[k][first:] for k in ("u_m_s", "v_m_s", "r_rad_s"))
    eta_dot = np.column_stack([c * u - s * v, s * u + c * v, r])
    thrust = np.column_stack([truth[f"thrust{i}_n"][first:] for i in range(1, 5)])
    t_ms = truth["time_boot_ms"][first:]
    out = np.full((len(t_ms), 3), np.nan)
    for k in range(1, len(t_ms)):
        dt = (t_ms[k] - t_ms[k - 1]) * 1e-3  # whole ms: the same however long after boot
        if dt > 0.0:
            known = model.known_acceleration(float(yaw[k - 1]), eta_dot[k - 1], thrust[k])
            out[k] = (eta_dot[k] - eta_dot[k - 1]) / dt - known
    return out


def _run_log(
    controller: str,
    trajectory: Trajectory,
    truth: dict[str, FloatArray],
    steps: dict[str, NDArray[Any]],
    wall_s: float,
) -> RunLog:
    """Truth at each tracking step of the daemon, with the reference at its trajectory time."""
    sel = steps["mode"] == TRACKING_MODE
    if not np.any(sel):
        raise SimError("the daemon's step log has no tracking rows")
    t_ms = steps["time_boot_ms"][sel].astype(float)
    traj_t = steps["traj_time_s"][sel].astype(float)
    tb = truth["time_boot_ms"]
    # The SITL restarts time_boot_ms at its reboot: keep the truth after the last restart.
    restart = int(np.nonzero(np.diff(tb) < 0)[0][-1] + 1) if np.any(np.diff(tb) < 0) else 0
    tb = tb[restart:]
    yaw = np.unwrap(truth["yaw_rad"][restart:])

    def at(name: str, values: FloatArray | None = None) -> FloatArray:
        v = truth[name][restart:] if values is None else values
        result: FloatArray = np.interp(t_ms, tb, v)
        return result

    eta_true = np.column_stack([at("x_m"), at("y_m"), at("yaw_rad", yaw)])
    eta_ref = np.array([trajectory.sample(float(t)).eta for t in traj_t])
    forces = np.column_stack([steps[f"f{i}_n"][sel] for i in range(1, 5)]).astype(float)
    d_hat = np.column_stack(
        [steps[c][sel] for c in ("dhat_x_m_s2", "dhat_y_m_s2", "dhat_yaw_rad_s2")]
    ).astype(float)
    n = len(traj_t)
    d_true = np.column_stack(
        [np.interp(t_ms, tb, d) for d in _interval_disturbance(truth, restart).T]
    )
    return RunLog(
        controller=controller,
        time_s=traj_t,
        eta_true=eta_true,
        eta_dot_true=np.full((n, 3), np.nan),
        eta_ref=eta_ref,
        d_hat=d_hat,
        d_true=d_true,
        forces_n=forces,
        current_earth_m_s=np.column_stack([at("current_north_m_s"), at("current_east_m_s")]),
        status=[str(s) for s in steps["status"][sel]],
        iterations=steps["iterations"][sel].astype(np.int64),
        step_time_s=steps["step_time_s"][sel].astype(float),
        slack_active=steps["slack_active"][sel].astype(bool),
        wall_time_s=wall_s,
    )
