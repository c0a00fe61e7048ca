"""The service and vehicle files: reading them, building the configuration, checks across keys.

The service file's `vehicle` key is a path relative to it, or the vehicle mapping inline; a
trajectory in `tracking.trajectory` is a shape with its parameters. After the strict load
(`rov_companion.daemon.strict_yaml`) come the checks no single key can make: ids and
endpoints, the rigid body and thruster geometry, thrust limits against the thrust curve, the
MPC that must build, the loop period against its discretization step, safety and set-up
ranges, the web page's needs. Each failure is a `ConfigError` naming the key path.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import osqp

from rov_companion.control.controllers import CONTROLLER_NAMES, make_controller
from rov_companion.control.model import rigid_body_mass
from rov_companion.control.mpc import MpcError
from rov_companion.control.thrusters import ThrustCurve
from rov_companion.daemon.config import (
    ServiceConfig,
    TrajectorySpec,
    VehicleConfig,
    load_thrust_curve,
)
from rov_companion.daemon.strict_yaml import ConfigError, load_dataclass, read_yaml
from rov_companion.mavlink.link import parse_endpoint
from rov_companion.trajectory.shapes import Circle, FigureEight, Hold, Line

_SHAPES: dict[str, type[Any]] = {
    "circle": Circle,
    "figure8": FigureEight,
    "line": Line,
    "hold": Hold,
}


def check_vehicle(v: VehicleConfig, base_dir: Path, path: str = "vehicle") -> ThrustCurve:
    """Cross-key checks of a vehicle; returns its thrust curve."""
    cp = v.controller
    mpc_path = f"{path}.controller.mpc"
    rb = cp.rigid_body
    if not (math.isfinite(rb.mass_kg) and rb.mass_kg > 0):
        raise ConfigError(f"{path}.controller.rigid_body.mass_kg", "must be > 0")
    if not (math.isfinite(rb.inertia_z_kg_m2) and rb.inertia_z_kg_m2 > 0):
        raise ConfigError(f"{path}.controller.rigid_body.inertia_z_kg_m2", "must be > 0")
    if np.linalg.eigvalsh(rigid_body_mass(rb)).min() <= 0.0:
        raise ConfigError(
            f"{path}.controller.rigid_body",
            "the mass matrix is not positive definite: inertia_z_kg_m2 must exceed "
            "mass_kg * (x_g^2 + y_g^2)",
        )
    geo = cp.geometry
    n = len(geo.angles_rad)
    if len(geo.positions_body_m) != n:
        raise ConfigError(
            f"{path}.controller.geometry.positions_body_m",
            f"{len(geo.positions_body_m)} positions for {n} angles",
        )
    if n < 3 or np.linalg.matrix_rank(geo.B_h()) < 3:
        raise ConfigError(
            f"{path}.controller.geometry",
            "the thrusters cannot produce every horizontal force and moment (rank < 3)",
        )
    outs = v.thrusters.outputs
    if len(outs) != n:
        raise ConfigError(f"{path}.thrusters.outputs", f"{len(outs)} outputs for {n} thrusters")
    for i, o in enumerate(outs):
        opath = f"{path}.thrusters.outputs[{i}]"
        if not 9 <= o.rc_channel <= 16:
            raise ConfigError(
                f"{opath}.rc_channel",
                f"{o.rc_channel} not in 9..16 (1-8 carry ArduSub's pilot axes; "
                "RCIN passthrough ends at 16)",
            )
        if not 1 <= o.servo_output <= 16:
            raise ConfigError(f"{opath}.servo_output", f"{o.servo_output} not in 1..16")
        if o.direction not in (-1, 1):
            raise ConfigError(f"{opath}.direction", f"{o.direction} is not 1 or -1")
    for attr in ("rc_channel", "servo_output"):
        seen = [getattr(o, attr) for o in outs]
        for i, value in enumerate(seen):
            if value in seen[:i]:
                raise ConfigError(f"{path}.thrusters.outputs[{i}].{attr}", f"{value} is used twice")
    try:
        curve = load_thrust_curve(v.thrusters.curve, base_dir)
    except (OSError, ValueError, KeyError) as exc:
        raise ConfigError(f"{path}.thrusters.curve", f"cannot load: {exc}") from exc
    # The paper's -40 / 50 N against the data sheet's -39.9 / 51.5 N: a 1 % margin is the
    # reading accuracy of the curve; more is a limit the thrusters cannot give.
    margin = 0.01
    if cp.mpc.thrust_min_n < curve.thrust_min_n * (1 + margin):
        raise ConfigError(
            f"{mpc_path}.thrust_min_n",
            f"{cp.mpc.thrust_min_n:g} N is beyond the thrust curve's {curve.thrust_min_n:.2f} N",
        )
    if cp.mpc.thrust_max_n > curve.thrust_max_n * (1 + margin):
        raise ConfigError(
            f"{mpc_path}.thrust_max_n",
            f"{cp.mpc.thrust_max_n:g} N is beyond the thrust curve's {curve.thrust_max_n:.2f} N",
        )
    try:
        # Builds the MPC (terminal law, Lyapunov P, QP set-up): what the daemon will run.
        make_controller("dobmpc", cp)
    except (MpcError, ValueError, np.linalg.LinAlgError, osqp.OSQPException) as exc:
        raise ConfigError(
            f"{path}.controller.mpc", f"the controller cannot be built: {exc}"
        ) from exc
    return curve


def _check_ids(path: str, system_id: int, component_id: int) -> None:
    if not 1 <= system_id <= 255:
        raise ConfigError(f"{path}.system_id", f"{system_id} not in 1..255")
    if not 1 <= component_id <= 255:
        raise ConfigError(f"{path}.component_id", f"{component_id} not in 1..255")


def check_service(c: ServiceConfig) -> None:
    """Cross-key checks of a whole service configuration (ConfigError naming the key)."""
    _check_ids("identity", c.identity.system_id, c.identity.component_id)
    _check_ids("autopilot", c.autopilot.system_id, c.autopilot.component_id)
    for key, endpoint in (
        ("autopilot.endpoint", c.autopilot.endpoint),
        ("ground.endpoint", c.ground.endpoint),
    ):
        if endpoint is None:
            continue
        try:
            parse_endpoint(endpoint)
        except ValueError as exc:
            raise ConfigError(key, str(exc)) from exc
    ids = c.ground.allowed_system_ids
    if not ids:
        raise ConfigError("ground.allowed_system_ids", "empty: no tool could command the daemon")
    for i, system_id in enumerate(ids):
        key = f"ground.allowed_system_ids[{i}]"
        if not 1 <= system_id <= 255:
            raise ConfigError(key, f"{system_id} not in 1..255")
        if system_id in ids[:i]:
            raise ConfigError(key, f"{system_id} is listed twice")
    if not 0 <= c.signing.link_id <= 253:
        raise ConfigError(
            "signing.link_id", f"{c.signing.link_id} not in 0..253 (it, +1 and +2 are used)"
        )
    c.signing_key()
    dt = c.vehicle.controller.mpc.dt_s
    if not (math.isfinite(c.loop.period_s) and c.loop.period_s > 0):
        raise ConfigError("loop.period_s", "must be > 0")
    if abs(c.loop.period_s - dt) > 1e-9:
        raise ConfigError(
            "loop.period_s",
            f"{c.loop.period_s:g} s differs from the MPC's dt_s {dt:g} s "
            "(its model is discretized at dt_s)",
        )
    if c.loop.controller not in CONTROLLER_NAMES:
        raise ConfigError("loop.controller", f"{c.loop.controller!r} is not a controller")
    rt = c.loop.realtime_priority
    if rt is not None and (isinstance(rt, bool) or not 1 <= rt <= 99):
        raise ConfigError("loop.realtime_priority", f"{rt!r} is not in 1..99 (or null)")
    s = c.safety
    if s.stale_periods < 1:
        raise ConfigError("safety.stale_periods", "must be >= 1")
    if s.max_solver_failures < 1:
        raise ConfigError("safety.max_solver_failures", "must be >= 1")
    for key in ("heartbeat_timeout_s", "neutral_hold_s", "arm_timeout_s", "link_return_window_s"):
        value = getattr(s, key)
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"safety.{key}", "must be > 0")
    if c.safety.heartbeat_timeout_s < 1.5:
        raise ConfigError(
            "safety.heartbeat_timeout_s", "ArduSub sends heartbeats at 1 Hz: use >= 1.5 s"
        )
    st = c.setup
    if st.rc_override_time_s is not None and not (
        st.rc_override_time_s == -1 or st.rc_override_time_s > 0
    ):
        raise ConfigError("setup.rc_override_time_s", "must be > 0 or -1 (0 disables overrides)")
    if not st.max_rc_override_time_s > 0:
        raise ConfigError("setup.max_rc_override_time_s", "must be > 0")
    if st.attempts < 1 or not st.retry_s > 0:
        raise ConfigError("setup.attempts", "attempts >= 1 and retry_s > 0 needed")
    if st.allow_reboot and not st.set_params:
        raise ConfigError("setup.allow_reboot", "only meaningful with set_params: true")
    if not c.telemetry.period_s > 0:
        raise ConfigError("telemetry.period_s", "must be > 0")
    if c.web.listen is not None:
        _check_web(c)
    if c.tracking.trajectory is not None and c.tracking.trajectory_file is not None:
        raise ConfigError("tracking", "give trajectory or trajectory_file, not both")
    if (
        c.tracking.autostart
        and c.tracking.trajectory is None
        and c.tracking.trajectory_file is None
    ):
        raise ConfigError("tracking.autostart", "needs a trajectory or trajectory_file")


def parse_listen(text: str) -> tuple[str, int]:
    """HOST:PORT (port 0: any free port) -> (host, port); ValueError if malformed."""
    host, sep, port_text = text.rpartition(":")
    if not sep or not host or not port_text.isdigit() or int(port_text) > 65535:
        raise ValueError(f"{text!r}: expected HOST:PORT, e.g. 0.0.0.0:9200")
    return host, int(port_text)


def _check_web(c: ServiceConfig) -> None:
    try:
        parse_listen(c.web.listen or "")
    except ValueError as exc:
        raise ConfigError("web.listen", str(exc)) from None
    if c.web.token_file is None:
        raise ConfigError("web.token_file", "required with web.listen (commands need a token)")
    ground = c.ground.endpoint
    if ground is None or parse_endpoint(ground).kind != "udpin" or parse_endpoint(ground).port == 0:
        raise ConfigError(
            "web.listen",
            "the page talks to the daemon at ground.endpoint: it must be udpin:HOST:PORT "
            "with a fixed port",
        )


def _load_trajectory(data: Any, path: str) -> TrajectorySpec | None:
    if data is None:
        return None
    if not isinstance(data, Mapping) or "shape" not in data:
        raise ConfigError(path, f"expected a mapping with shape: {' | '.join(_SHAPES)}")
    shape = data["shape"]
    if not isinstance(shape, str) or shape not in _SHAPES:
        raise ConfigError(f"{path}.shape", f"{shape!r} is not one of {', '.join(_SHAPES)}")
    spec: TrajectorySpec = load_dataclass(
        _SHAPES[shape], {k: v for k, v in data.items() if k != "shape"}, path
    )
    return spec


def load_vehicle_config(path: Path | str) -> VehicleConfig:
    """Load and check a vehicle file on its own (for the in-process simulation)."""
    p = Path(path)
    vehicle = load_dataclass(VehicleConfig, read_yaml(p), "vehicle")
    check_vehicle(vehicle, p.parent)
    return vehicle


# The first line `rov-companion identify` writes into a vehicle file (daemon.identified_file).
IDENTIFIED_HEADER = "# Vehicle file identified "
IDENTIFIED_BY = " by `rov-companion identify`."


def identified_note(text: str) -> str:
    """The "from SOURCE on STAMP" of an identified vehicle file's header; "" for any other file."""
    first = text.split("\n", 1)[0]
    if not (first.startswith(IDENTIFIED_HEADER) and first.endswith(IDENTIFIED_BY)):
        return ""
    return first[len(IDENTIFIED_HEADER) : -len(IDENTIFIED_BY)]


def commissioned_vehicle(raw: Mapping[str, Any], base_dir: Path) -> Path | None:
    """The path of `commission.vehicle_file` in a parsed service file, or None when unset
    (its key errors are the strict load's, later)."""
    section = raw.get("commission")
    name = section.get("vehicle_file") if isinstance(section, Mapping) else None
    if not isinstance(name, str) or not name:
        return None
    p = Path(name)
    return p if p.is_absolute() else base_dir / p


def parse_service_config(data: Any, base_dir: Path) -> ServiceConfig:
    """Build and check a ServiceConfig from parsed YAML (paths relative to `base_dir`)."""
    if not isinstance(data, Mapping):
        raise ConfigError("", "the service file must be a mapping")
    raw = dict(data)
    vehicle_data = raw.get("vehicle")
    commissioned = commissioned_vehicle(raw, base_dir)
    if commissioned is not None and commissioned.exists():
        vehicle_data = str(commissioned)
    vehicle_dir = base_dir
    vehicle_file = identified = ""
    if isinstance(vehicle_data, str):
        vp = Path(vehicle_data)
        vp = vp if vp.is_absolute() else base_dir / vp
        vehicle_dir = vp.parent
        try:
            vehicle_data = read_yaml(vp)
        except ConfigError as exc:
            raise ConfigError("vehicle", str(exc)) from exc
        vehicle_file = str(vp)
        identified = identified_note(vp.read_text(errors="replace"))
    if vehicle_data is None:
        raise ConfigError("vehicle", "missing required key")
    vehicle = load_dataclass(VehicleConfig, vehicle_data, "vehicle")
    if vehicle.thrusters.curve != "t200_16v" and not Path(vehicle.thrusters.curve).is_absolute():
        vehicle = dataclasses.replace(
            vehicle,
            thrusters=dataclasses.replace(
                vehicle.thrusters, curve=str(vehicle_dir / vehicle.thrusters.curve)
            ),
        )
    check_vehicle(vehicle, vehicle_dir)
    raw["vehicle"] = {}
    tracking = raw.get("tracking")
    trajectory = None
    if isinstance(tracking, Mapping):
        trajectory = _load_trajectory(tracking.get("trajectory"), "tracking.trajectory")
        raw["tracking"] = {k: v for k, v in tracking.items() if k != "trajectory"}
    for key in ("base_dir", "vehicle_file", "vehicle_identified"):
        if key in raw:
            raise ConfigError(key, "unknown key (set from the files themselves)")
    # Load the rest with a placeholder vehicle, then put the checked pieces in.
    placeholder: dict[str, Any] = {"controller": {}, "thrusters": {"outputs": []}}
    raw["vehicle"] = placeholder
    config = load_dataclass(ServiceConfig, raw)
    config = dataclasses.replace(
        config,
        vehicle=vehicle,
        tracking=dataclasses.replace(config.tracking, trajectory=trajectory),
        base_dir=str(base_dir),
        vehicle_file=vehicle_file,
        vehicle_identified=identified,
    )
    check_service(config)
    return config


def load_service_config(path: Path | str) -> ServiceConfig:
    """Load and check the service file (and the vehicle file it names)."""
    p = Path(path)
    return parse_service_config(read_yaml(p), p.parent)
