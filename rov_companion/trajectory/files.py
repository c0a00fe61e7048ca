"""Trajectory files: YAML shapes and waypoint lists, CSV timed points, QGC WPL 110 missions.

All positions are NED metres (x north, y east) in the vehicle's local frame, yaw in radians
(about down, 0 = north). Every error is a `TrajectoryError` with one line
``FILE:LINE: KEY: problem``.

YAML (``.yaml`` / ``.yml``): a mapping with ``shape`` and an optional ``name`` (default: the
file's stem); unknown keys are errors, omitted keys take the defaults shown.

- ``shape: circle``: the paper's circle (eq. 24): ``radius_m`` (5), ``rate_rad_s`` (pi/60),
  ``phase0_rad`` (-pi/2), ``center_offset_m`` ([0, 0]), ``duration_s`` (120).
- ``shape: figure8``: ``size_m`` (4), ``rate_rad_s`` (pi/60), ``duration_s`` (120).
- ``shape: line``: ``start_m`` ([0, 0]), ``heading_rad`` (0), ``speed_m_s`` (0.2),
  ``ramp_s`` (0), ``duration_s`` (60).
- ``shape: hold``: ``pose`` ([x_m, y_m, yaw_rad], required), ``duration_s`` (required).
- ``shape: waypoints`` with a ``speed_m_s``: a rest-to-rest route along straight legs
  (`RouteOptions`): keys ``speed_m_s``, ``yaw_rate_rad_s`` (0.3), ``ramp_s`` (2),
  ``yaw_rad`` (none: face along each leg), ``sample_period_s`` (0.2), and ``waypoints``: a list
  of ``{x_m, y_m, yaw_rad?, dwell_s?, speed_m_s?}``.
- ``shape: waypoints`` without a speed: timed points, every waypoint ``{t_s, x_m, y_m,
  yaw_rad?}``, yaw per waypoint or from a top-level ``yaw_rad``; interpolated like a CSV (the
  path passes through the points and curves between them).

CSV (``.csv``): a header ``t_s,x_m,y_m,yaw_rad`` (or ``t,x,y,yaw``, same units), then one timed
point per row; ``#`` starts a comment line. Times are shifted so the first row is t = 0. Rows are
interpolated by `SampledTrajectory`: a position repeated on the next row is a stop there.

QGC WPL 110 (``.waypoints``, as written by QGroundControl and Mission Planner): tab-separated
rows ``INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE``. Row 0 is the home
position (the ArduPilot convention), not a waypoint. MAV_CMD_NAV_WAYPOINT (16) rows are the
route (P1 = hold time [s], used as dwell; P4 and ALT are ignored: the route faces along each leg
and depth is not controlled here); MAV_CMD_DO_CHANGE_SPEED (178, P2 = speed [m/s]) changes the
speed of the following legs; any other command is an error. Latitude and longitude map to NED
metres on the tangent plane at the origin (the first waypoint, or home with
``origin="home"``): north = R * dlat, east = R * cos(lat_origin) * dlon with R = 6 378 100 m,
the spherical scale ArduPilot itself uses for local positions.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import yaml

from rov_companion.trajectory.base import FloatArray, Trajectory
from rov_companion.trajectory.sampled import (
    RouteOptions,
    SampledTrajectory,
    Waypoint,
    route_trajectory,
)
from rov_companion.trajectory.shapes import Circle, FigureEight, Hold, Line
from rov_companion.trajectory.validate import MAX_DURATION_S, TrajectoryError

__all__ = ["QgcOptions", "TrajectoryError", "load_trajectory"]

EARTH_RADIUS_M = 6_378_100.0
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_DO_CHANGE_SPEED = 178
# MAV_FRAME_GLOBAL, _GLOBAL_RELATIVE_ALT, _GLOBAL_INT, _GLOBAL_RELATIVE_ALT_INT,
# _GLOBAL_TERRAIN_ALT, _GLOBAL_TERRAIN_ALT_INT: latitude / longitude in degrees in the file.
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})


@dataclass(frozen=True)
class QgcOptions:
    """How a QGC WPL mission becomes a route: speeds and ramps (`RouteOptions`), and the origin."""

    route: RouteOptions = field(default_factory=RouteOptions)
    origin: Literal["first", "home"] = "first"


def load_trajectory(path: Path, qgc: QgcOptions | None = None) -> Trajectory:
    """Load a trajectory file by its suffix (.yaml/.yml, .csv, .waypoints)."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TrajectoryError(f"{path}: cannot read: {exc}") from None
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return _load_yaml(path, text)
    if suffix == ".csv":
        return _load_csv(path, text)
    if suffix == ".waypoints":
        return _load_qgc(path, text, qgc or QgcOptions())
    raise TrajectoryError(f"{path}: unknown file type {suffix!r} (use .yaml, .csv or .waypoints)")


# ---------------------------------------------------------------- YAML, with line numbers


class _Node:
    """A YAML node with its file, line and key path, for one-line error messages."""

    def __init__(self, path: Path, node: yaml.Node, key: str, loader: yaml.SafeLoader) -> None:
        self._path = path
        self.node = node
        self.key = key
        self._loader = loader

    def error(self, problem: str) -> TrajectoryError:
        line = self.node.start_mark.line + 1
        where = f"{self.key}: " if self.key else ""
        return TrajectoryError(f"{self._path}:{line}: {where}{problem}")

    def _child(self, node: yaml.Node, key: str) -> _Node:
        return _Node(self._path, node, key, self._loader)

    def mapping(self, allowed: frozenset[str]) -> dict[str, _Node]:
        if not isinstance(self.node, yaml.MappingNode):
            raise self.error("expected a mapping of keys to values")
        out: dict[str, _Node] = {}
        for key_node, value_node in self.node.value:
            key = self._loader.construct_object(key_node)
            child_key = f"{self.key}.{key}" if self.key else str(key)
            child = self._child(value_node, child_key)
            if not isinstance(key, str) or key not in allowed:
                raise self._child(key_node, child_key).error(
                    f"unknown key (allowed: {', '.join(sorted(allowed))})"
                )
            if key in out:
                raise self._child(key_node, child_key).error("duplicate key")
            out[key] = child
        return out

    def sequence(self) -> list[_Node]:
        if not isinstance(self.node, yaml.SequenceNode):
            raise self.error("expected a list")
        return [self._child(n, f"{self.key}[{i}]") for i, n in enumerate(self.node.value)]

    def number(self) -> float:
        value = self._loader.construct_object(self.node)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise self.error(f"{value} is not a finite number")
        return float(value)

    def text(self) -> str:
        value = self._loader.construct_object(self.node)
        if not isinstance(value, str) or not value.strip():
            raise self.error(f"expected a non-empty string, got {value!r}")
        return value

    def vector(self, size: int) -> tuple[float, ...]:
        items = self.sequence()
        if len(items) != size:
            raise self.error(f"expected a list of {size} numbers, got {len(items)}")
        return tuple(item.number() for item in items)


# The slowest shape rate accepted [rad/s]: a lap then takes 73 days, longer than any trajectory.
MIN_RATE_RAD_S = 1e-6


def _rate(node: _Node, signed: bool) -> float:
    """A shape's angular rate [rad/s]: at least MIN_RATE_RAD_S in size (positive unless signed)."""
    value = node.number()
    if not signed and value <= 0.0:
        raise node.error(f"{value:g} must be positive")
    if value == 0.0:
        raise node.error("must not be zero")
    if abs(value) < MIN_RATE_RAD_S:
        raise node.error(f"{value:g} rad/s is slower than {MIN_RATE_RAD_S:g} rad/s")
    return value


def _duration(node: _Node) -> float:
    """A trajectory duration [s]: positive and at most MAX_DURATION_S."""
    value = _positive(node)
    if value > MAX_DURATION_S:
        raise node.error(f"{value:g} s is longer than the {MAX_DURATION_S:g} s limit")
    return value


def _positive(node: _Node) -> float:
    value = node.number()
    if value <= 0.0:
        raise node.error(f"{value:g} must be positive")
    return value


def _not_negative(node: _Node) -> float:
    value = node.number()
    if value < 0.0:
        raise node.error(f"{value:g} must not be negative")
    return value


def _load_yaml(path: Path, text: str) -> Trajectory:
    try:
        loader = yaml.SafeLoader(text)
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise TrajectoryError(f"{path}:1: YAML: {problem}") from None
    try:
        root_node = loader.get_single_node()
        if root_node is None:
            raise TrajectoryError(f"{path}:1: empty file")
        root = _Node(path, root_node, "", loader)
        if not isinstance(root_node, yaml.MappingNode):
            raise root.error("expected a mapping with a 'shape' key")
        shape_node = next(
            (v for k, v in root_node.value if loader.construct_object(k) == "shape"), None
        )
        if shape_node is None:
            raise root.error(f"missing key 'shape' (one of: {', '.join(sorted(_SHAPES))})")
        shape = _Node(path, shape_node, "shape", loader).text()
        builder = _SHAPES.get(shape)
        if builder is None:
            raise _Node(path, shape_node, "shape", loader).error(
                f"unknown shape {shape!r} (one of: {', '.join(sorted(_SHAPES))})"
            )
        allowed, build = builder
        keys = root.mapping(allowed | {"shape", "name"})
        name = keys["name"].text() if "name" in keys else path.stem
        return build(name, keys, root)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f"{mark.line + 1}" if mark is not None else "1"
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise TrajectoryError(f"{path}:{line}: YAML syntax: {problem}") from None
    finally:
        loader.dispose()


Keys = dict[str, _Node]


def _build_circle(name: str, keys: Keys, root: _Node) -> Trajectory:
    d = Circle()
    rate = _rate(keys["rate_rad_s"], signed=True) if "rate_rad_s" in keys else d.rate_rad_s
    cx, cy = keys["center_offset_m"].vector(2) if "center_offset_m" in keys else (0.0, 0.0)
    return Circle(
        radius_m=_positive(keys["radius_m"]) if "radius_m" in keys else d.radius_m,
        rate_rad_s=rate,
        phase0_rad=keys["phase0_rad"].number() if "phase0_rad" in keys else d.phase0_rad,
        center_offset_m=(cx, cy),
        duration=_duration(keys["duration_s"]) if "duration_s" in keys else d.duration,
        name=name,
    )


def _build_figure8(name: str, keys: Keys, root: _Node) -> Trajectory:
    d = FigureEight()
    return FigureEight(
        size_m=_positive(keys["size_m"]) if "size_m" in keys else d.size_m,
        rate_rad_s=_rate(keys["rate_rad_s"], signed=False)
        if "rate_rad_s" in keys
        else d.rate_rad_s,
        duration=_duration(keys["duration_s"]) if "duration_s" in keys else d.duration,
        name=name,
    )


def _build_line(name: str, keys: Keys, root: _Node) -> Trajectory:
    d = Line()
    x0, y0 = keys["start_m"].vector(2) if "start_m" in keys else d.start_m
    return Line(
        start_m=(x0, y0),
        heading_rad=keys["heading_rad"].number() if "heading_rad" in keys else d.heading_rad,
        speed_m_s=_positive(keys["speed_m_s"]) if "speed_m_s" in keys else d.speed_m_s,
        ramp_s=_not_negative(keys["ramp_s"]) if "ramp_s" in keys else d.ramp_s,
        duration=_duration(keys["duration_s"]) if "duration_s" in keys else d.duration,
        name=name,
    )


def _build_hold(name: str, keys: Keys, root: _Node) -> Trajectory:
    for required in ("pose", "duration_s"):
        if required not in keys:
            raise root.error(f"missing key {required!r} for shape 'hold'")
    x, y, yaw = keys["pose"].vector(3)
    return Hold(eta_hold=(x, y, yaw), duration=_duration(keys["duration_s"]), name=name)


_ROUTE_KEYS = frozenset({"x_m", "y_m", "yaw_rad", "dwell_s", "speed_m_s"})
_TIMED_KEYS = frozenset({"t_s", "x_m", "y_m", "yaw_rad"})


def _build_waypoints(name: str, keys: Keys, root: _Node) -> Trajectory:
    if "waypoints" not in keys:
        raise root.error("missing key 'waypoints'")
    items = keys["waypoints"].sequence()
    if len(items) < 2:
        raise keys["waypoints"].error(f"needs at least 2 waypoints, got {len(items)}")
    fixed_yaw = keys["yaw_rad"].number() if "yaw_rad" in keys else None
    if "speed_m_s" not in keys:
        for key in ("yaw_rate_rad_s", "ramp_s", "sample_period_s"):
            if key in keys:
                raise keys[key].error("only for routes with a speed_m_s")
        return _timed_waypoints(name, items, fixed_yaw)
    d = RouteOptions()
    options = RouteOptions(
        speed_m_s=_positive(keys["speed_m_s"]),
        yaw_rate_rad_s=_positive(keys["yaw_rate_rad_s"])
        if "yaw_rate_rad_s" in keys
        else d.yaw_rate_rad_s,
        ramp_s=_positive(keys["ramp_s"]) if "ramp_s" in keys else d.ramp_s,
        yaw_rad=fixed_yaw,
        sample_period_s=_positive(keys["sample_period_s"])
        if "sample_period_s" in keys
        else d.sample_period_s,
    )
    waypoints = []
    for item in items:
        wp = item.mapping(_ROUTE_KEYS)
        for required in ("x_m", "y_m"):
            if required not in wp:
                raise item.error(f"missing key {required!r}")
        waypoints.append(
            Waypoint(
                x_m=wp["x_m"].number(),
                y_m=wp["y_m"].number(),
                yaw_rad=wp["yaw_rad"].number() if "yaw_rad" in wp else None,
                dwell_s=_not_negative(wp["dwell_s"]) if "dwell_s" in wp else 0.0,
                speed_m_s=_positive(wp["speed_m_s"]) if "speed_m_s" in wp else None,
            )
        )
    try:
        return route_trajectory(name, waypoints, options)
    except TrajectoryError as exc:
        raise root.error(str(exc)) from None


def _timed_waypoints(name: str, items: list[_Node], fixed_yaw: float | None) -> Trajectory:
    times: list[float] = []
    poses: list[tuple[float, float, float]] = []
    for item in items:
        wp = item.mapping(_TIMED_KEYS)
        for required in ("t_s", "x_m", "y_m"):
            if required not in wp:
                raise item.error(f"missing key {required!r} (timed waypoints; or give speed_m_s)")
        t = wp["t_s"].number()
        if times and t <= times[-1]:
            raise wp["t_s"].error(f"time {t:g} s does not increase (previous {times[-1]:g} s)")
        if "yaw_rad" in wp:
            yaw = wp["yaw_rad"].number()
        elif fixed_yaw is not None:
            yaw = fixed_yaw
        else:
            raise item.error("missing key 'yaw_rad' (per waypoint or as the top-level yaw_rad)")
        times.append(t)
        poses.append((wp["x_m"].number(), wp["y_m"].number(), yaw))
    return SampledTrajectory.from_points(name, times, _as_array(poses))


_SHAPES: dict[str, tuple[frozenset[str], Callable[[str, Keys, _Node], Trajectory]]] = {
    "circle": (
        frozenset({"radius_m", "rate_rad_s", "phase0_rad", "center_offset_m", "duration_s"}),
        _build_circle,
    ),
    "figure8": (frozenset({"size_m", "rate_rad_s", "duration_s"}), _build_figure8),
    "line": (
        frozenset({"start_m", "heading_rad", "speed_m_s", "ramp_s", "duration_s"}),
        _build_line,
    ),
    "hold": (frozenset({"pose", "duration_s"}), _build_hold),
    "waypoints": (
        frozenset(
            {"waypoints", "speed_m_s", "yaw_rate_rad_s", "ramp_s", "yaw_rad", "sample_period_s"}
        ),
        _build_waypoints,
    ),
}


def _as_array(poses: list[tuple[float, float, float]]) -> FloatArray:
    return np.array(poses, dtype=float)


# ---------------------------------------------------------------- CSV

_CSV_HEADERS = (("t_s", "x_m", "y_m", "yaw_rad"), ("t", "x", "y", "yaw"))


def _load_csv(path: Path, text: str) -> Trajectory:
    rows = csv.reader(text.splitlines())
    header_seen = False
    times: list[float] = []
    poses: list[tuple[float, float, float]] = []
    for line_no, row in enumerate(rows, start=1):
        fields = [f.strip() for f in row]
        if not fields or fields == [""] or fields[0].startswith("#"):
            continue
        if not header_seen:
            if tuple(f.lower() for f in fields) not in _CSV_HEADERS:
                raise TrajectoryError(
                    f"{path}:{line_no}: header {','.join(fields)!r}: expected "
                    "'t_s,x_m,y_m,yaw_rad' (or 't,x,y,yaw')"
                )
            header_seen = True
            continue
        if len(fields) != 4:
            raise TrajectoryError(f"{path}:{line_no}: expected 4 columns, got {len(fields)}")
        values = []
        for column, field_text in zip(_CSV_HEADERS[0], fields, strict=True):
            try:
                value = float(field_text)
            except ValueError:
                raise TrajectoryError(
                    f"{path}:{line_no}: {column}: {field_text!r} is not a number"
                ) from None
            if not math.isfinite(value):
                raise TrajectoryError(f"{path}:{line_no}: {column}: {value} is not finite")
            values.append(value)
        t, x, y, yaw = values
        if times and t <= times[-1]:
            raise TrajectoryError(
                f"{path}:{line_no}: t_s: time {t:g} s does not increase (previous {times[-1]:g} s)"
            )
        times.append(t)
        poses.append((x, y, yaw))
    if not header_seen:
        raise TrajectoryError(f"{path}:1: empty file (expected a 't_s,x_m,y_m,yaw_rad' header)")
    if len(times) < 2:
        raise TrajectoryError(f"{path}: needs at least 2 points, got {len(times)}")
    return SampledTrajectory.from_points(path.stem, times, _as_array(poses))


# ---------------------------------------------------------------- QGC WPL 110


def _load_qgc(path: Path, text: str, options: QgcOptions) -> Trajectory:
    lines = text.splitlines()
    if not lines or lines[0].strip() != "QGC WPL 110":
        raise TrajectoryError(f"{path}:1: expected the header 'QGC WPL 110'")
    home: tuple[float, float] | None = None
    geo: list[tuple[int, float, float, float, float | None]] = []  # line, lat, lon, hold, speed
    speed: float | None = None
    for line_no, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split()
        if len(fields) != 12:
            raise TrajectoryError(f"{path}:{line_no}: expected 12 fields, got {len(fields)}")
        try:
            index, frame, command = int(fields[0]), int(fields[2]), int(fields[3])
            p1, p2, lat, lon = (float(fields[i]) for i in (4, 5, 8, 9))
        except ValueError:
            raise TrajectoryError(f"{path}:{line_no}: a field is not a number") from None
        if index == 0:
            home = (lat, lon)
            continue
        if command == MAV_CMD_DO_CHANGE_SPEED:
            if p2 > 0.0 and math.isfinite(p2):
                speed = p2
            elif p2 != -1.0:
                raise TrajectoryError(f"{path}:{line_no}: DO_CHANGE_SPEED: speed {p2:g} m/s")
            continue
        if command != MAV_CMD_NAV_WAYPOINT:
            raise TrajectoryError(
                f"{path}:{line_no}: command {command} not supported (only 16 NAV_WAYPOINT "
                "and 178 DO_CHANGE_SPEED)"
            )
        if frame not in GLOBAL_FRAMES:
            raise TrajectoryError(
                f"{path}:{line_no}: frame {frame} not supported (global frames only)"
            )
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise TrajectoryError(f"{path}:{line_no}: latitude/longitude {lat}, {lon} out of range")
        if not (math.isfinite(p1) and p1 >= 0.0):
            raise TrajectoryError(f"{path}:{line_no}: hold time {p1:g} s must not be negative")
        geo.append((line_no, lat, lon, p1, speed))
    if len(geo) < 2:
        raise TrajectoryError(f"{path}: needs at least 2 waypoints after home, got {len(geo)}")
    if options.origin == "home":
        if home is None:
            raise TrajectoryError(f"{path}: origin 'home' but the file has no home row (index 0)")
        lat0, lon0 = home
    else:
        lat0, lon0 = geo[0][1], geo[0][2]
    scale_m_per_deg = EARTH_RADIUS_M * math.pi / 180.0
    cos_lat0 = math.cos(math.radians(lat0))
    waypoints = [
        Waypoint(
            x_m=(lat - lat0) * scale_m_per_deg,
            y_m=_wrap_degrees(lon - lon0) * scale_m_per_deg * cos_lat0,
            dwell_s=hold,
            speed_m_s=leg_speed,
        )
        for _, lat, lon, hold, leg_speed in geo
    ]
    try:
        return route_trajectory(path.stem, waypoints, options.route)
    except TrajectoryError as exc:
        raise TrajectoryError(f"{path}: {exc}") from None


def _wrap_degrees(delta_deg: float) -> float:
    """A longitude difference across the antimeridian, in (-180, 180]."""
    return -math.remainder(-delta_deg, 360.0)
