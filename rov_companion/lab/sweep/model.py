"""The sweep's model: axes (what each means and allows), the settings every run shares, one
run's task (and the closed-loop scenario it makes), and a loaded sweep.

Mismatch axes scale the simulated vehicle (the truth) while the controller keeps its nominal
model: ``mass_scale`` 1.3 is a vehicle 30 % heavier than the controller believes.
"""

from __future__ import annotations

import math
import types
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from rov_companion.control.controllers import ControllerParams
from rov_companion.control.estimator import EstimatorParams
from rov_companion.daemon.strict_yaml import ConfigError
from rov_companion.lab.scenario import PAPER_START_ETA, STEADY_WINDOW_S, Scenario
from rov_companion.lab.sweep import navigation
from rov_companion.trajectory.base import Trajectory
from sitl.dynamics import TruthParams
from sitl.sensors import SensorNoise

Cell = str | int | float | bool | None
Row = dict[str, Cell]


class SweepError(ConfigError):
    """A sweep that cannot be loaded or run as asked; the message names the key or file."""


# ------------------------------------------------------------------------------------ axes


@dataclass(frozen=True)
class AxisInfo:
    """What an axis means: its label (tables, plots), its allowed range, integer or not."""

    label: str
    low: float
    high: float
    low_open: bool = False  # the value must be > low
    integer: bool = False

    def check(self, value: Any, path: str) -> float | int:
        if self.integer:
            if isinstance(value, bool) or not isinstance(value, int):
                raise SweepError(path, f"expected an integer, got {value!r}")
        elif isinstance(value, bool) or not isinstance(value, int | float):
            raise SweepError(path, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise SweepError(path, f"{value} is not finite")
        below = value <= self.low if self.low_open else value < self.low
        if below or value > self.high:
            bracket = "(" if self.low_open else "["
            raise SweepError(path, f"{value:g} is not in {bracket}{self.low:g}, {self.high:g}]")
        return int(value) if self.integer else float(value)


NAVIGATION_AXES: Mapping[str, AxisInfo] = types.MappingProxyType(
    {
        "position_rate_hz": AxisInfo("position reports [Hz] (0: true state)", 0.0, 100.0),
        "position_latency_s": AxisInfo("position latency [s]", 0.0, 5.0),
        "position_noise_m": AxisInfo("position noise [m]", 0.0, 1.0),
        "compensation": AxisInfo("delay compensation (0-3)", 0.0, 3.0, integer=True),
    }
)
NAVIGATION_DEFAULTS: Mapping[str, Any] = types.MappingProxyType(navigation.defaults())

AXES: Mapping[str, AxisInfo] = types.MappingProxyType(
    {
        "current_speed_m_s": AxisInfo("current speed [m/s]", 0.0, 3.0),
        "current_band_m_s": AxisInfo("current band half-width [m/s]", 0.0, 1.0),
        "current_direction_rad": AxisInfo("current direction [rad]", -2 * math.pi, 2 * math.pi),
        "mass_scale": AxisInfo("truth mass / nominal", 0.0, 10.0, low_open=True),
        "inertia_scale": AxisInfo("truth inertia / nominal", 0.0, 10.0, low_open=True),
        "damping_scale": AxisInfo("damping scale", 0.0, 10.0),
        "added_mass_scale": AxisInfo("added mass scale", 0.0, 10.0),
        "cg_scale": AxisInfo("CG offset scale", -10.0, 10.0),
        "thruster_efficiency": AxisInfo("thruster efficiency", 0.0, 2.0, low_open=True),
        "sensor_noise_scale": AxisInfo("sensor noise scale", 0.0, 100.0),
        "latency_steps": AxisInfo("latency [control steps]", 0.0, 100.0, integer=True),
        **NAVIGATION_AXES,
    }
)


@dataclass(frozen=True)
class GridAxis:
    """An axis with listed values: each value is a condition."""

    name: str
    values: tuple[float | int, ...]


@dataclass(frozen=True)
class RandomAxis:
    """An axis drawn per run seed: ``uniform`` on [params[0], params[1]] or ``choice`` of params."""

    name: str
    distribution: str  # "uniform" | "choice"
    params: tuple[float | int, ...]

    def draw(self, rng: np.random.Generator) -> float | int:
        if self.distribution == "uniform":
            return float(rng.uniform(self.params[0], self.params[1]))
        return self.params[int(rng.integers(len(self.params)))]


Axis = GridAxis | RandomAxis


# ------------------------------------------------------------------------- sweep and task


@dataclass(frozen=True)
class FailureLimits:
    """When a run counts as failed (besides raising or non-finite errors)."""

    pos_err_max_m: float = 1.0
    solver_failure_fraction: float = 0.05


def default_sensor_noise() -> SensorNoise:
    defaults = EstimatorParams()
    return SensorNoise(
        pos_m=defaults.pos_std_m,
        vel_m_s=defaults.vel_std_m_s,
        yaw_rad=defaults.yaw_std_rad,
        yaw_rate_rad_s=defaults.yaw_rate_std_rad_s,
    )


def scaled_estimator(estimator: EstimatorParams, k: float) -> EstimatorParams:
    """The estimator tuned for the sensor noise scaled by `k`: measurement stds times k."""
    return replace(
        estimator,
        pos_std_m=estimator.pos_std_m * k,
        vel_std_m_s=estimator.vel_std_m_s * k,
        yaw_std_rad=estimator.yaw_std_rad * k,
        yaw_rate_std_rad_s=estimator.yaw_rate_std_rad_s * k,
    )


@dataclass(frozen=True)
class RunSettings:
    """What every run of a sweep shares: timing, start, world, controller, navigation."""

    duration_s: float = 120.0
    steady_window_s: tuple[float, float] = STEADY_WINDOW_S
    eta0: tuple[float, float, float] = PAPER_START_ETA
    world: TruthParams = field(default_factory=TruthParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    sensor_noise: SensorNoise = field(default_factory=default_sensor_noise)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    failure: FailureLimits = field(default_factory=FailureLimits)
    # Each run over MAVLink: SITL, daemon and CLI as processes (`sim_mavlink.fly`). Added to
    # the run id only when set, so that in-process runs keep the ids they always had.
    through_sitl: bool = field(default=False, metadata={"in_run_id": False})


@dataclass(frozen=True)
class RunTask:
    """One run: controller, trajectory, seed and the value of every axis (defaults: the paper).

    The current's Gauss-Markov speed stays in [speed - band, speed + band] (clipped at 0),
    starting at `current_speed_m_s`, flowing towards `current_direction_rad` (NED). Scales
    multiply the world's values; `thruster_efficiency` multiplies every thruster's.
    """

    controller: str
    trajectory: Trajectory
    seed: int
    settings: RunSettings
    current_speed_m_s: float = 0.05
    current_band_m_s: float = 0.05
    current_direction_rad: float = math.pi / 4
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    damping_scale: float = 1.0
    added_mass_scale: float = 1.0
    cg_scale: float = 1.0
    thruster_efficiency: float = 1.0
    sensor_noise_scale: float = 0.0
    latency_steps: int = 0
    # Navigation as the SITL reports it (`rov_companion.lab.sweep.navigation`); in the run id only
    # when not the default, so that the runs of other sweeps keep the ids they always had.
    position_rate_hz: float = field(default=0.0, metadata={"in_run_id": False})
    position_latency_s: float = field(default=0.0, metadata={"in_run_id": False})
    position_noise_m: float = field(default=0.0, metadata={"in_run_id": False})
    compensation: int = field(default=0, metadata={"in_run_id": False})

    def axis_values(self) -> dict[str, float | int]:
        return {name: getattr(self, name) for name in AXES}

    def scenario(self) -> Scenario:
        """The closed-loop scenario of this run."""
        s = self.settings
        world = s.world.scaled(
            mass=self.mass_scale,
            inertia=self.inertia_scale,
            damping=self.damping_scale,
            added_mass=self.added_mass_scale,
        )
        current = replace(
            world.current,
            speed_min_m_s=max(0.0, self.current_speed_m_s - self.current_band_m_s),
            speed_max_m_s=self.current_speed_m_s + self.current_band_m_s,
            speed_initial_m_s=self.current_speed_m_s,
            direction_rad=self.current_direction_rad,
        )
        truth = replace(
            world,
            cg_body_m=(world.cg_body_m[0] * self.cg_scale, world.cg_body_m[1] * self.cg_scale),
            thruster_efficiency=tuple(
                e * self.thruster_efficiency for e in world.thruster_efficiency
            ),
            current=current,
        )
        noise = None
        estimator = s.estimator
        k = self.sensor_noise_scale
        if k > 0.0:
            n = s.sensor_noise
            noise = SensorNoise(n.pos_m * k, n.vel_m_s * k, n.yaw_rad * k, n.yaw_rate_rad_s * k)
            estimator = scaled_estimator(estimator, k)
        if self.position_rate_hz > 0.0:
            if k > 0.0 or self.latency_steps:
                raise SweepError(
                    "axes", "navigation axes exclude sensor_noise_scale, latency_steps"
                )
            noise = SensorNoise(pos_m=self.position_noise_m) if self.position_noise_m else None
        return Scenario(
            navigation=navigation.navigation_config(self.position_rate_hz, self.position_latency_s),
            compensation=navigation.compensation_params(self.compensation),
            truth=truth,
            controller=s.controller,
            trajectory=self.trajectory,
            eta0=s.eta0,
            duration_s=s.duration_s,
            dt_s=s.controller.mpc.dt_s,
            seed=self.seed,
            steady_window_s=s.steady_window_s,
            sensor_noise=noise,
            estimator=estimator,
            latency_steps=self.latency_steps,
        )


@dataclass(frozen=True)
class SweepSpec:
    """A loaded sweep file."""

    name: str
    description: str
    source: str
    draw_seed: int
    seeds: tuple[int, ...]
    controllers: tuple[str, ...]
    trajectories: tuple[Trajectory, ...]
    axes: tuple[Axis, ...]
    settings: RunSettings
    target_pos_rms_m: float
    report_axis: str | None
    # A second grid axis splitting each row of the markdown table by its values.
    report_split: str | None = None

    def condition_axes(self) -> tuple[GridAxis, ...]:
        """The grid axes that take several values: what tells conditions apart."""
        return tuple(a for a in self.axes if isinstance(a, GridAxis) and len(a.values) > 1)

    def run_count(self) -> int:
        grid = math.prod(len(a.values) for a in self.axes if isinstance(a, GridAxis))
        return grid * len(self.seeds) * len(self.controllers) * len(self.trajectories)
