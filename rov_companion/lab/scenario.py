"""What a simulated run is: its scenario (world, start, reference, timing) and its log.

The defaults are the paper's experiment. `rov_companion.lab.in_process` flies a scenario in
this process, `rov_companion.lab.sim_mavlink` through the SITL and daemon processes; both
give a `RunLog`, with truth and controller side by side, for `rov_companion.lab.sim_metrics`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rov_companion.control.controllers import ControllerParams
from rov_companion.control.delay import CompensationParams
from rov_companion.control.estimator import EstimatorParams
from rov_companion.control.guard import GuardConfig, Verdict
from rov_companion.trajectory.base import Trajectory, wrap_angle_rad
from rov_companion.trajectory.shapes import Circle
from sitl.config import ConfigError as SitlConfigError
from sitl.config import WorldConfig, load_config
from sitl.dynamics import ThrusterModelConfig, TruthParams
from sitl.navigation import NavigationConfig
from sitl.sensors import SensorNoise

FloatArray = NDArray[np.float64]


PAPER_START_ETA = (0.2, -0.5, np.pi / 18)


class SimError(Exception):
    """A scenario that cannot be run as asked."""


STEADY_WINDOW_S = (30.0, 120.0)


PAPER_VEHICLE_FILE = Path(__file__).resolve().parents[2] / "configs" / "vehicles" / "paper.yaml"


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run: world, start, reference and timing (defaults: the paper's).

    Navigation (both off by default, when the controller sees the true state of the step):
    `sensor_noise` adds seeded white noise to position, velocity, yaw and yaw rate, and a
    Kalman filter (`estimator`) turns the noisy samples into the controller's state;
    `latency_steps` delivers each state (true or estimated) that many control steps late,
    stamped with the time it was measured, with nothing predicting it forward. Until the
    first delayed state arrives the controller sees the state at t = 0. The sensor noise has
    its own random stream, so switching it on leaves the current's realisation unchanged.

    `navigation` (instead of `latency_steps`): the samples come as the SITL's autopilot reports
    them (`sitl.navigation`: rate, latency, jitter, loss), through the daemon's estimator and,
    as `compensation` says, the daemon's delay compensation (`rov_companion.control.delay`).

    `thrusters` (a world's `thruster_model`): the forces go through the controller's T200 curve
    to pulses [us], as the daemon sends them, and the world's thrusters make forces of those;
    None (the default): the commanded forces act as they are.

    `guard`: the daemon's loop guard (`rov_companion.control.guard`; the default is the
    shipped service file's section) watched over the run in process, as the daemon feeds it.
    The run goes on after its verdict; the log says when the daemon would have stopped.
    """

    truth: TruthParams = field(default_factory=TruthParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    trajectory: Trajectory = field(default_factory=Circle)
    eta0: tuple[float, float, float] = PAPER_START_ETA
    duration_s: float = 120.0
    dt_s: float = 0.1
    seed: int = 1
    steady_window_s: tuple[float, float] = STEADY_WINDOW_S
    sensor_noise: SensorNoise | None = None
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    latency_steps: int = 0
    navigation: NavigationConfig | None = None
    compensation: CompensationParams = field(
        default_factory=lambda: CompensationParams(pairing=False, prediction=False)
    )
    guard: GuardConfig = field(default_factory=GuardConfig)
    thrusters: ThrusterModelConfig | None = None

    def __post_init__(self) -> None:
        if self.navigation is not None and self.latency_steps:
            raise SimError("give either navigation or latency_steps, not both")
        if self.latency_steps < 0:
            raise SimError(f"latency_steps must be >= 0, got {self.latency_steps}")


@dataclass(frozen=True)
class GuardStop:
    """The loop guard's first verdict over a run, at control time `time_s` [s]."""

    time_s: float
    verdict: Verdict


@dataclass(frozen=True)
class RunLog:
    """Per-step record of a run (rows = control steps), truth and controller side by side."""

    controller: str
    time_s: FloatArray
    eta_true: FloatArray  # (n, 3)
    eta_dot_true: FloatArray  # (n, 3)
    eta_ref: FloatArray  # (n, 3)
    d_hat: FloatArray  # (n, 3)
    d_true: FloatArray  # (n, 3), the lumped disturbance d_M the observer estimates
    forces_n: FloatArray  # (n, 4)
    current_earth_m_s: FloatArray  # (n, 2)
    status: list[str]
    iterations: NDArray[np.int64]
    step_time_s: FloatArray
    slack_active: NDArray[np.bool_]
    wall_time_s: float
    # Why the daemon stopped, when it stopped before the trajectory's end (over MAVLink).
    stop_reason: str = ""
    # The loop guard over a run in process: whether it was watched (off over MAVLink, where
    # the daemon acts on it itself), and its first verdict (None: it saw nothing).
    guard_watched: bool = False
    guard_stop: GuardStop | None = None
    # Over MAVLink: the SITL's lockstep time-outs after its last reboot (its truth log;
    # `sitl.lockstep`), None in process: states the daemon did not answer within the SITL's
    # wait, because it was late or because it waits for a later sample (a late position).
    # Their steps ran on the previous answer.
    lockstep_timeouts: int | None = None

    def errors(self) -> FloatArray:
        """Truth tracking error [x, y, yaw wrapped] per step."""
        e = self.eta_true - self.eta_ref
        e[:, 2] = wrap_angle_rad(e[:, 2])
        return e

    def write_csv(self, path: Path) -> None:
        cols = {
            "time_s": self.time_s,
            **{f"{n}_true": self.eta_true[:, i] for i, n in enumerate(("x_m", "y_m", "yaw_rad"))},
            **{f"{n}_ref": self.eta_ref[:, i] for i, n in enumerate(("x_m", "y_m", "yaw_rad"))},
            **{f"d_hat_{a}": self.d_hat[:, i] for i, a in enumerate("xyn")},
            **{f"d_true_{a}": self.d_true[:, i] for i, a in enumerate("xyn")},
            **{f"thrust{i + 1}_n": self.forces_n[:, i] for i in range(4)},
            "current_north_m_s": self.current_earth_m_s[:, 0],
            "current_east_m_s": self.current_earth_m_s[:, 1],
            "iterations": self.iterations.astype(float),
            "step_time_s": self.step_time_s,
            "slack_active": self.slack_active.astype(float),
        }
        header = ",".join([*cols, "status"])
        with path.open("w") as f:
            f.write(header + "\n")
            for k in range(len(self.time_s)):
                values = ",".join(f"{cols[c][k]:.9g}" for c in cols)
                f.write(f"{values},{self.status[k]}\n")


def load_world(path: str | None) -> WorldConfig:
    """The world of a SITL configuration file (the defaults: the paper's), or SimError."""
    try:
        return load_config(path).world
    except SitlConfigError as exc:
        raise SimError(f"{path}: {exc}") from None


def load_vehicle(path: Path) -> ControllerParams:
    from rov_companion.daemon.config_files import load_vehicle_config
    from rov_companion.daemon.strict_yaml import ConfigError

    try:
        return load_vehicle_config(path).controller
    except ConfigError as exc:
        raise SimError(f"{path}: {exc}") from None
