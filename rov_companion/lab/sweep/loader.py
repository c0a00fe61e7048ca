"""Loading a sweep file: strict YAML into a `SweepSpec`, every error naming its key path.

Sweep file keys (all optional except `name`):

- ``name``: the sweep's name (letters, digits, ``-``, ``_``); ``description``: free text.
- ``controllers``: list of ``dobmpc | mpc | pid`` (default ``[dobmpc, mpc]``).
- ``trajectories``: list of trajectory files (see `rov_companion.trajectory.files`), relative
  to the sweep file (default: the paper's circle).
- ``seeds``: list of run seeds, or ``{first: F, count: N}`` (default ``[1]``). The seed drives
  the current's Gauss-Markov noise and the sensor noise; every seed is one replication.
- ``seed``: seed of the random draws (default 0).
- ``duration_s`` (120), ``steady_window_s`` ([min(30, duration / 4), duration]): simulated
  time and the window the errors are measured over, on the truth state.
- ``eta0``: start pose [x_m, y_m, yaw_rad] (the paper's [0.2, -0.5, pi/18]).
- ``target_pos_rms_m`` (0.01): the position RMS the markdown table counts runs against.
- ``failure``: a run fails if it raises, if its errors are not finite, if its position error
  in the steady window exceeds ``pos_err_max_m`` (1.0), or if more than
  ``solver_failure_fraction`` (0.05) of its steps are solver fallbacks.
- ``world``: the simulated vehicle (`sitl.dynamics.TruthParams` keys, e.g. quadratic damping
  ``X_uu``, ``Y_vv``, ``N_rr``); the current's speeds and direction are axes, not world keys.
- ``controller``: the controller's nominal model and tuning (`ControllerParams` keys).
- ``sensor_noise``: noise standard deviations at ``sensor_noise_scale`` 1 (`SensorNoise`
  keys; default: the estimator's design values 0.02 m, 0.05 m/s, 0.0087 rad, 0.02 rad/s);
  ``estimator``: the Kalman filter (`EstimatorParams` keys), whose measurement standard
  deviations are scaled with the noise.
- ``axes``: a mapping from axis name (`AXES`) to a value, a list (grid), or one of
  ``{grid: [...]}``, ``{linspace: [start, stop, count]}`` (grids), ``{uniform: [low, high]}``,
  ``{choice: [...]}`` (random draws). Axes left out keep the paper's value.
- ``report``: ``{axis: NAME}``, the grid axis of the markdown table's rows (default:
  ``current_speed_m_s`` when it is a grid of several values), and ``split: NAME``, another
  grid axis whose every value gets its own row within each of those (optional).

With ``--through-sitl`` each run goes over MAVLink instead (`sim_mavlink.fly`: SITL, daemon
and CLI processes on UDP loopback), the world handed to the SITL as a configuration file and
the reference uploaded as timed points; the daemon then uses its own vehicle and service
files, so such a sweep may not change the controller, the estimator or the latency.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import yaml

from rov_companion.control.controllers import CONTROLLER_NAMES, ControllerParams
from rov_companion.control.estimator import EstimatorParams
from rov_companion.daemon.strict_yaml import ConfigError, load_dataclass
from rov_companion.lab.scenario import PAPER_START_ETA, STEADY_WINDOW_S
from rov_companion.lab.sweep.model import (
    AXES,
    Axis,
    AxisInfo,
    FailureLimits,
    GridAxis,
    RandomAxis,
    RunSettings,
    SweepError,
    SweepSpec,
    default_sensor_noise,
    scaled_estimator,
)
from rov_companion.trajectory.base import Trajectory
from rov_companion.trajectory.shapes import Circle
from sitl.dynamics import TruthParams
from sitl.sensors import SensorNoise

T = TypeVar("T")


_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


def _construct_mapping_once(loader: yaml.SafeLoader, node: yaml.MappingNode) -> Any:
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node)
        if key in seen:
            raise SweepError(f"line {key_node.start_mark.line + 1}", f"duplicate key {key!r}")
        seen.add(key)
    return yaml.SafeLoader.construct_mapping(loader, node)


class _StrictLoader(yaml.SafeLoader):
    """Safe YAML that refuses duplicate keys and reads 1e-3 as a number (as YAML 1.2 does)."""


_StrictLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping_once
)
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$"),
    list("-+0123456789."),
)


def _mapping(value: Any, path: str, allowed: Sequence[str]) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise SweepError(path, f"expected a mapping, got {type(value).__name__}")
    for key in value:
        if key not in allowed:
            where = f"{path}.{key}" if path else str(key)
            raise SweepError(where, f"unknown key (expected one of: {', '.join(allowed)})")
    return dict(value)


def _list(value: Any, path: str) -> list[Any]:
    if not isinstance(value, list) or not value:
        raise SweepError(path, "expected a non-empty list")
    return value


def _float(
    value: Any, path: str, low: float, high: float = math.inf, open_low: bool = False
) -> float:
    return AxisInfo("", low, high, low_open=open_low).check(value, path)


def _int(value: Any, path: str, low: int) -> int:
    return int(AxisInfo("", low, math.inf, integer=True).check(value, path))


def _text(value: Any, path: str) -> str:
    if not isinstance(value, str):
        raise SweepError(path, f"expected a string, got {value!r}")
    return value


def _distinct(values: Sequence[Any], path: str) -> None:
    for i, v in enumerate(values):
        if v in values[:i]:
            raise SweepError(f"{path}[{i}]", f"{v!r} is listed twice")


def _parse_axis(name: str, spec: Any, path: str) -> Axis:
    info = AXES[name]
    if isinstance(spec, Mapping):
        kind = _mapping(spec, path, ("grid", "linspace", "uniform", "choice"))
        if len(kind) != 1:
            raise SweepError(path, "give exactly one of grid, linspace, uniform, choice")
        form, raw = next(iter(kind.items()))
        where = f"{path}.{form}"
    else:
        form, raw, where = "grid", spec if isinstance(spec, list) else [spec], path
    if form == "linspace":
        if info.integer:
            raise SweepError(where, "an integer axis takes grid or choice")
        items = _list(raw, where)
        if len(items) != 3:
            raise SweepError(where, "expected [start, stop, count]")
        start = info.check(items[0], f"{where}[0]")
        stop = info.check(items[1], f"{where}[1]")
        count = _int(items[2], f"{where}[2]", 2)
        # Rounded to 12 digits so that grid values print as written (0.3, not 0.30000000000000004).
        values = tuple(float(f"{v:.12g}") for v in np.linspace(start, stop, count))
        return GridAxis(name, values)
    items = _list(raw, where)
    checked = tuple(info.check(v, f"{where}[{i}]") for i, v in enumerate(items))
    _distinct(checked, where)
    if form == "grid":
        return GridAxis(name, checked)
    if form == "uniform":
        if info.integer:
            raise SweepError(where, "an integer axis takes grid or choice")
        if len(checked) != 2 or not checked[0] < checked[1]:
            raise SweepError(where, "expected [low, high] with low < high")
    return RandomAxis(name, form, checked)


def _parse_seeds(value: Any, path: str) -> tuple[int, ...]:
    if isinstance(value, Mapping):
        spec = _mapping(value, path, ("first", "count"))
        first = _int(spec.get("first", 1), f"{path}.first", 0)
        count = _int(spec.get("count", 1), f"{path}.count", 1)
        return tuple(range(first, first + count))
    items = _list(value, path)
    seeds = tuple(_int(v, f"{path}[{i}]", 0) for i, v in enumerate(items))
    _distinct(seeds, path)
    return seeds


def _parse_trajectories(value: Any, path: str, base_dir: Path) -> tuple[Trajectory, ...]:
    from rov_companion.trajectory.files import load_trajectory
    from rov_companion.trajectory.validate import TrajectoryError

    out = []
    for i, item in enumerate(_list(value, path)):
        p = Path(_text(item, f"{path}[{i}]"))
        try:
            out.append(load_trajectory(p if p.is_absolute() else base_dir / p))
        except TrajectoryError as exc:
            raise SweepError(f"{path}[{i}]", str(exc)) from None
    _distinct([t.name for t in out], f"{path} (names)")
    return tuple(out)


def _load(cls: type[T], data: Any, path: str) -> T:
    """`config.load_dataclass` with its errors as SweepError (same text, same key path)."""
    try:
        return load_dataclass(cls, data, path)
    except ConfigError as exc:
        raise SweepError("", str(exc)) from None


def _check_world(world: TruthParams, raw: Mapping[str, Any]) -> None:
    current = raw.get("current")
    if isinstance(current, Mapping):
        for key in ("speed_min_m_s", "speed_max_m_s", "speed_initial_m_s", "direction_rad"):
            if key in current:
                raise SweepError(
                    f"world.current.{key}",
                    "set by the axes current_speed_m_s, current_band_m_s and current_direction_rad",
                )
    for key in ("mass_kg", "inertia_z_kg_m2", "substep_s"):
        if not getattr(world, key) > 0.0:
            raise SweepError(f"world.{key}", "must be > 0")
    for key in ("X_udot", "Y_vdot", "N_rdot", "X_u", "Y_v", "N_r", "X_uu", "Y_vv", "N_rr"):
        if not getattr(world, key) <= 0.0:
            raise SweepError(f"world.{key}", "hydrodynamic derivatives are <= 0 by convention")
    for i, e in enumerate(world.thruster_efficiency):
        if not 0.0 < e <= 2.0:
            raise SweepError(f"world.thruster_efficiency[{i}]", f"{e:g} is not in (0, 2]")


def _check_noise_scales(axes: Sequence[Axis], estimator: EstimatorParams) -> None:
    """The estimator's standard deviations, scaled with the noise, must stay valid."""
    for axis in axes:
        if axis.name != "sensor_noise_scale":
            continue
        k = max(axis.values if isinstance(axis, GridAxis) else axis.params)
        try:
            scaled_estimator(estimator, k)
        except ValueError as exc:
            raise SweepError(f"axes.{axis.name}", f"at {k:g}, {exc}") from None


def _check_controller(controller: ControllerParams) -> None:
    rb = controller.rigid_body
    if not (rb.mass_kg > 0.0 and rb.inertia_z_kg_m2 > 0.0):
        raise SweepError("controller.rigid_body", "mass_kg and inertia_z_kg_m2 must be > 0")


_TOP_KEYS = (
    "name",
    "description",
    "controllers",
    "trajectories",
    "seeds",
    "seed",
    "duration_s",
    "steady_window_s",
    "eta0",
    "target_pos_rms_m",
    "failure",
    "world",
    "controller",
    "sensor_noise",
    "estimator",
    "axes",
    "report",
)


def parse_sweep(data: Any, source: str, base_dir: Path) -> SweepSpec:
    """Build a SweepSpec from parsed YAML; paths are relative to `base_dir`."""
    top = _mapping(data, "", _TOP_KEYS)
    if "name" not in top:
        raise SweepError("name", "missing required key")
    name = _text(top["name"], "name")
    if not _NAME.match(name):
        raise SweepError("name", f"{name!r}: use letters, digits, '-' and '_'")
    controllers = tuple(
        _text(v, f"controllers[{i}]")
        for i, v in enumerate(_list(top.get("controllers", ["dobmpc", "mpc"]), "controllers"))
    )
    for i, c in enumerate(controllers):
        if c not in CONTROLLER_NAMES:
            raise SweepError(
                f"controllers[{i}]", f"{c!r} is not one of {', '.join(CONTROLLER_NAMES)}"
            )
    _distinct(controllers, "controllers")
    trajectories: tuple[Trajectory, ...] = (Circle(),)
    if "trajectories" in top:
        trajectories = _parse_trajectories(top["trajectories"], "trajectories", base_dir)
    duration = _float(top.get("duration_s", 120.0), "duration_s", 0.0, open_low=True)
    window: tuple[float, float] = (min(STEADY_WINDOW_S[0], duration / 4), duration)
    if "steady_window_s" in top:
        items = _list(top["steady_window_s"], "steady_window_s")
        if len(items) != 2:
            raise SweepError("steady_window_s", "expected [start, end]")
        window = (
            _float(items[0], "steady_window_s[0]", 0.0),
            _float(items[1], "steady_window_s[1]", 0.0, duration),
        )
        if not window[0] < window[1]:
            raise SweepError("steady_window_s", "start must be before end")
    eta0: tuple[float, float, float] = PAPER_START_ETA
    if "eta0" in top:
        items = _list(top["eta0"], "eta0")
        if len(items) != 3:
            raise SweepError("eta0", "expected [x_m, y_m, yaw_rad]")
        x, y, yaw = (_float(v, f"eta0[{i}]", -math.inf) for i, v in enumerate(items))
        eta0 = (x, y, yaw)
    failure = FailureLimits()
    if "failure" in top:
        raw = _mapping(top["failure"], "failure", ("pos_err_max_m", "solver_failure_fraction"))
        failure = FailureLimits(
            pos_err_max_m=_float(
                raw.get("pos_err_max_m", failure.pos_err_max_m),
                "failure.pos_err_max_m",
                0.0,
                open_low=True,
            ),
            solver_failure_fraction=_float(
                raw.get("solver_failure_fraction", failure.solver_failure_fraction),
                "failure.solver_failure_fraction",
                0.0,
                1.0,
            ),
        )
    world_raw = top.get("world", {})
    world = _load(TruthParams, world_raw, "world")
    _check_world(world, world_raw)
    controller = _load(ControllerParams, top.get("controller", {}), "controller")
    _check_controller(controller)
    noise = default_sensor_noise()
    if "sensor_noise" in top:
        noise = _load(SensorNoise, top["sensor_noise"], "sensor_noise")
    estimator = _load(EstimatorParams, top.get("estimator", {}), "estimator")
    axes_raw = _mapping(top.get("axes", {}), "axes", tuple(AXES))
    axes = tuple(_parse_axis(n, axes_raw[n], f"axes.{n}") for n in AXES if n in axes_raw)
    _check_noise_scales(axes, estimator)
    report_axis = None
    speed = next((a for a in axes if a.name == "current_speed_m_s"), None)
    if isinstance(speed, GridAxis) and len(speed.values) > 1:
        report_axis = speed.name
    report_split = None
    if "report" in top:
        raw = _mapping(top["report"], "report", ("axis", "split"))
        report_axis = _text(raw.get("axis"), "report.axis")
        chosen = next((a for a in axes if a.name == report_axis), None)
        if not isinstance(chosen, GridAxis):
            raise SweepError("report.axis", f"{report_axis!r} is not a grid axis of this sweep")
        if "split" in raw:
            report_split = _text(raw["split"], "report.split")
            other = next((a for a in axes if a.name == report_split), None)
            if not isinstance(other, GridAxis) or report_split == report_axis:
                raise SweepError(
                    "report.split", f"{report_split!r} is not another grid axis of this sweep"
                )
    return SweepSpec(
        name=name,
        description=_text(top.get("description", ""), "description"),
        source=source,
        draw_seed=_int(top.get("seed", 0), "seed", 0),
        seeds=_parse_seeds(top.get("seeds", [1]), "seeds"),
        controllers=controllers,
        trajectories=trajectories,
        axes=axes,
        settings=RunSettings(
            duration_s=duration,
            steady_window_s=window,
            eta0=eta0,
            world=world,
            controller=controller,
            sensor_noise=noise,
            estimator=estimator,
            failure=failure,
        ),
        target_pos_rms_m=_float(
            top.get("target_pos_rms_m", 0.01), "target_pos_rms_m", 0.0, open_low=True
        ),
        report_axis=report_axis,
        report_split=report_split,
    )


def load_sweep(path: Path) -> SweepSpec:
    """Load and check a sweep file; errors are SweepError ``FILE: KEY.PATH: problem``."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepError("", f"{path}: cannot read: {exc}") from None
    try:
        data = yaml.load(text, Loader=_StrictLoader)
        return parse_sweep(data, str(path), path.parent)
    except yaml.YAMLError as exc:
        raise SweepError("", f"{path}: not valid YAML: {exc}") from None
    except ConfigError as exc:
        raise SweepError("", f"{path}: {exc}") from None
