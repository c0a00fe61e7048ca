"""The paper's experiment as real processes over UDP loopback: SITL, daemon and the CLI.

For each controller: the SITL starts cold in lockstep (motor outputs on SERVO1..4), the daemon
starts with no trajectory, finds the outputs wrong, writes the passthrough parameters, reboots
the autopilot and waits for its position estimate; the trajectory goes up through
`rov-companion upload` and tracking begins with `rov-companion start`, both as separate
processes talking to the daemon's ground port, as from a surface computer. The run ends when
the daemon reports idle after the trajectory (on_end: neutral). Metrics come from the SITL's
truth log, aligned to trajectory time through the daemon's step log.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import selectors
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import yaml
from numpy.typing import NDArray

from rov_companion.model import HorizontalModel, RigidBodyParams, ThrusterGeometry
from rov_companion.sim import RunLog, SimError
from rov_companion.trajectory.base import Trajectory
from sitl.truthlog import read_truth_log

FloatArray = NDArray[np.float64]

REPO_CONFIGS = Path(__file__).resolve().parents[1] / "configs"
PAPER_TRAJECTORY = REPO_CONFIGS / "trajectories" / "paper_circle.yaml"
START_TIMEOUT_S = 30.0
SETUP_TIMEOUT_S = 90.0
TRACKING_MODE = "tracking"


def _stop(proc: subprocess.Popen[Any], timeout_s: float = 10.0) -> None:
    """SIGTERM, then SIGKILL if the process does not exit in time."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)


def _read_line(stream: IO[str], proc: subprocess.Popen[str], timeout_s: float) -> str:
    with selectors.DefaultSelector() as sel:
        sel.register(stream, selectors.EVENT_READ)
        if not sel.select(timeout_s):
            raise SimError(f"no output from {proc.args!r} within {timeout_s:g} s")
    line = stream.readline()
    if not line:
        raise SimError(f"{proc.args!r} exited with {proc.wait()}")
    return line


@contextlib.contextmanager
def sitl_process(
    work_dir: Path, seed: int, world_args: Sequence[str]
) -> Iterator[tuple[int, Path]]:
    """A lockstep SITL on a free loopback port: yields (port, truth-log path)."""
    truth = work_dir / "truth.csv"
    cmd = [
        sys.executable, "-m", "sitl", "--listen", "127.0.0.1:0", "--lockstep",
        "--ekf-delay-s", "2", "--seed", str(seed), "--truth-log", str(truth), *world_args,
    ]  # fmt: skip
    with (work_dir / "sitl.log").open("w") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True)
    try:
        assert proc.stdout is not None
        line = _read_line(proc.stdout, proc, START_TIMEOUT_S)
        # Ready line: "rov-sitl: udp 127.0.0.1:PORT ..."
        port = int(line.split("udp ", 1)[1].split()[0].rsplit(":", 1)[1])
        yield port, truth
    finally:
        _stop(proc)
        if proc.stdout is not None:
            proc.stdout.close()


def service_config(work_dir: Path, autopilot_port: int, controller: str) -> Path:
    """The shipped service file, pointed at the SITL, with set-up allowed and no trajectory."""
    data = yaml.safe_load((REPO_CONFIGS / "service.yaml").read_text())
    data["vehicle"] = str(REPO_CONFIGS / "vehicle.yaml")
    data["autopilot"]["endpoint"] = f"udpout:127.0.0.1:{autopilot_port}"
    data["ground"]["endpoint"] = "udpin:127.0.0.1:0"
    data["setup"].update(set_params=True, allow_reboot=True, rc_override_time_s=0.5, retry_s=0.5)
    data["loop"]["controller"] = controller
    data["tracking"].update(trajectory=None, autostart=False, on_end="neutral")
    data["log"]["csv_path"] = str(work_dir / "steps.csv")
    path = work_dir / "service.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@dataclass
class DaemonProcess:
    """The daemon as a process; its JSON log lines on stderr are read back from a file."""

    proc: subprocess.Popen[bytes]
    log_path: Path

    def events(self) -> list[dict[str, Any]]:
        out = []
        for line in self.log_path.read_text().splitlines():
            with contextlib.suppress(json.JSONDecodeError):
                out.append(json.loads(line))
        return out

    def wait_for(
        self, pred: Callable[[dict[str, Any]], bool], timeout_s: float, what: str
    ) -> dict[str, Any]:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for e in self.events():
                if pred(e):
                    return e
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise SimError(f"daemon: {what} did not happen (see {self.log_path})")


@contextlib.contextmanager
def daemon_process(config: Path) -> Iterator[DaemonProcess]:
    log_path = config.parent / "daemon.log"
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "rov_companion", "run", "--config", str(config)],
            stdout=subprocess.DEVNULL,
            stderr=log,
        )
    try:
        daemon = DaemonProcess(proc, log_path)
        daemon.wait_for(lambda e: e.get("event") == "started", START_TIMEOUT_S, "start-up")
        yield daemon
    finally:
        _stop(proc)


def cli(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    """`rov-companion ARGS` as its own process."""
    return subprocess.run(
        [sys.executable, "-m", "rov_companion", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _columns(path: Path) -> dict[str, NDArray[Any]]:
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], [r for r in rows[1:] if len(r) == len(rows[0])]
    cols: dict[str, NDArray[Any]] = {}
    for i, name in enumerate(header):
        values = [r[i] for r in body]
        try:
            cols[name] = np.array([float(v) for v in values])
        except ValueError:
            cols[name] = np.array(values)
    return cols


def fly(
    controller: str,
    trajectory_file: Path,
    trajectory: Trajectory,
    work_dir: Path,
    seed: int,
    world_args: Sequence[str] = (),
) -> RunLog:
    """One controller through SITL + daemon + CLI; the RunLog of the tracked part."""
    work_dir.mkdir(parents=True, exist_ok=True)
    with sitl_process(work_dir, seed, world_args) as (port, truth_path):
        config = service_config(work_dir, port, controller)
        with daemon_process(config) as daemon:
            started = daemon.wait_for(lambda e: e.get("event") == "started", 1.0, "start-up")
            connect = f"udpout:127.0.0.1:{int(started['ground_port'])}"
            upload = cli("upload", str(trajectory_file), "--connect", connect, "--no-progress")
            if upload.returncode != 0:
                raise SimError(f"upload failed: {upload.stderr.strip()}")
            deadline = time.monotonic() + SETUP_TIMEOUT_S
            while True:
                # The daemon refuses `start` until the vehicle is set up: retry, as an operator.
                result = cli("start", "--connect", connect)
                if result.returncode == 0:
                    break
                if time.monotonic() > deadline:
                    raise SimError(f"start refused: {result.stderr.strip()}")
                time.sleep(1.0)
            daemon.wait_for(
                lambda e: (
                    e.get("event") == "mode" and str(e.get("msg", "")).startswith("mode tracking")
                ),
                SETUP_TIMEOUT_S,
                "tracking",
            )
            tracking_since = time.monotonic()
            daemon.wait_for(
                lambda e: (
                    e.get("event") == "mode"
                    and str(e.get("msg", "")).startswith("mode idle")
                    and e.get("previous") == "stopping"
                ),
                trajectory.duration_s + SETUP_TIMEOUT_S,
                "the end of the trajectory",
            )
            wall_s = time.monotonic() - tracking_since
        truth = read_truth_log(truth_path)
    steps = _columns(work_dir / "steps.csv")
    return _run_log(controller, trajectory, truth, steps, wall_s)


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
    t = truth["time_boot_ms"][first:] / 1000.0
    out = np.full((len(t), 3), np.nan)
    for k in range(1, len(t)):
        dt = t[k] - t[k - 1]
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
