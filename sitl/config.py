"""SITL configuration: YAML -> frozen dataclasses, strictly.

Unknown keys, wrong types and out-of-range values are errors that name the key path, e.g.
`world.vehicle.current.speed_max_m_s: expected a number, got 'fast'`. Every key is optional;
what is left out keeps the default written here (ArduSub's and the paper's values).

    seed: 0
    world:            truth model (sitl.dynamics.TruthParams under `vehicle`), the thrusters
                      (sitl.dynamics.ThrusterModelConfig under `thruster_model`) and start
    thrusters:        which servo output drives which of the paper's thrusters, and the sign
    sensors:          noise standard deviations on what is reported (never on the truth log)
    navigation:       rate, latency, jitter, loss of ATTITUDE / LOCAL_POSITION_NED
                      (`sitl.navigation`); `preset: dvl` starts from `DVL_PRESET`
    latency:          actuation latency of overrides, transport latency of what the autopilot
                      sends (`sitl.latency`); `preset: navigator` or `pixhawk_usb`
    autopilot:        emulated ArduSub (EKF delay, reboot time, home, parameter defaults)
    clock:            real time or lockstep, step sizes, speed
    network:          UDP listen address, peers to send to from the start, optional TCP
    signing:          MAVLink 2 signing key stored at power-on, and whether it is required
    truth_log:        CSV path (relative to the folder of the file it is written in), or null
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sitl.autopilot.params import NUM_OUTPUTS, AutopilotConfig
from sitl.dynamics import ThrusterModelConfig, TruthParams
from sitl.latency import PRESETS as LATENCY_PRESETS
from sitl.latency import LatencyConfig
from sitl.link import SigningConfig
from sitl.navigation import PRESETS, NavigationConfig
from sitl.sensors import SensorNoise


class ConfigError(ValueError):
    """A configuration problem, its message starting with the key path."""


@dataclass(frozen=True)
class MismatchConfig:
    """Scale factors on the truth model (model mismatch the controller does not know of)."""

    mass: float = 1.0
    """Scale on the truth's mass (the controller is not told)."""
    inertia: float = 1.0
    """Scale on the truth's yaw inertia."""
    damping: float = 1.0
    """Scale on the truth's damping, linear and quadratic."""
    added_mass: float = 1.0
    """Scale on the truth's added mass."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if not getattr(self, f.name) > 0.0:
                raise ValueError(f"{f.name}: must be > 0")


@dataclass(frozen=True)
class WorldConfig:
    """The simulated world: vehicle truth model, its mismatch scaling and its start.

    Depth, roll and pitch are held constant (ArduSub's depth hold) and reported as such.
    """

    vehicle: TruthParams = field(default_factory=TruthParams)
    """The truth model: rigid body, hydrodynamics, thrusters and current."""
    mismatch: MismatchConfig = field(default_factory=MismatchConfig)
    """Scale factors on the truth model."""
    thruster_model: ThrusterModelConfig | None = None
    """Pulse -> force of the thrusters; null: the T200 at 16 V (sitl/data/t200_16v.csv), the
    curve the controller assumes too, and in process the commanded forces act unquantised."""
    initial_pos_ned_m: tuple[float, float] = (0.2, -0.5)
    """Start position, north and east [m]."""
    initial_yaw_rad: float = math.pi / 18
    """Start yaw [rad]."""
    depth_m: float = 2.0
    """Depth held and reported [m]."""
    roll_rad: float = 0.0
    """Roll held and reported [rad]."""
    pitch_rad: float = 0.0
    """Pitch held and reported [rad]."""

    def __post_init__(self) -> None:
        v = self.vehicle
        if not (v.mass_kg > 0.0 and v.inertia_z_kg_m2 > 0.0):
            raise ValueError("vehicle.mass_kg: mass and inertia must be > 0")
        if not v.substep_s > 0.0:
            raise ValueError("vehicle.substep_s: must be > 0")
        if not v.thruster_time_constant_s >= 0.0:
            raise ValueError("vehicle.thruster_time_constant_s: must be >= 0")
        n = len(v.thruster_angles_rad)
        if not len(v.thruster_positions_body_m) == n == len(v.thruster_efficiency):
            raise ValueError(
                "vehicle.thruster_efficiency: thruster positions, angles and efficiencies "
                "must have the same length"
            )
        if any(not 0.0 <= e <= 1.5 for e in v.thruster_efficiency):
            raise ValueError("vehicle.thruster_efficiency: each must be in [0, 1.5]")
        tm = self.thruster_model
        if tm is not None and len(tm.reverse_ratio) != n:
            raise ValueError(f"thruster_model.reverse_ratio: expected {n} values, one a thruster")
        self._check_hydrodynamics(v)
        if not 0.0 <= self.depth_m <= 300.0:
            raise ValueError("depth_m: must be in [0, 300] m")

    @staticmethod
    def _check_hydrodynamics(v: TruthParams) -> None:
        if not np.all(np.linalg.eigvalsh(v.added_mass_matrix()) >= 0.0):
            raise ValueError(
                "vehicle.Y_rdot: the added mass must be positive semi-definite "
                "(Y_rdot^2 <= Y_vdot N_rdot, and X_udot, Y_vdot, N_rdot <= 0)"
            )
        if any(not 0.0 <= c <= 5.0 for c in v.drag_coefficients):
            raise ValueError("vehicle.drag_coefficients: each must be in [0, 5]")
        if any(not 0.0 <= a <= 10.0 for a in v.drag_areas_m2):
            raise ValueError("vehicle.drag_areas_m2: each must be in [0, 10] m^2")
        if not 900.0 <= v.water_density_kg_m3 <= 1100.0:
            raise ValueError("vehicle.water_density_kg_m3: must be in [900, 1100] kg/m^3")
        if not abs(v.centre_of_pressure_x_m) <= 2.0:
            raise ValueError("vehicle.centre_of_pressure_x_m: must be within 2 m of the origin")

    def truth_params(self) -> TruthParams:
        """The truth model with the mismatch scaling applied."""
        m = self.mismatch
        return self.vehicle.scaled(
            mass=m.mass, inertia=m.inertia, damping=m.damping, added_mass=m.added_mass
        )


@dataclass(frozen=True)
class ThrusterWiring:
    """Servo `output` (1..16) drives the paper's thruster `paper_thruster` (1-based).

    The thruster's force along its paper angle is `direction` times the T200 curve of the pulse.
    """

    output: int
    """The servo output (1-16) that drives this thruster."""
    paper_thruster: int
    """The paper's thruster (1-based) it drives."""
    direction: int
    """1, or -1 when a pulse above 1500 us pushes against the paper's angle."""

    def __post_init__(self) -> None:
        if not 1 <= self.output <= NUM_OUTPUTS:
            raise ValueError(f"output: must be in 1..{NUM_OUTPUTS}")
        if self.direction not in (-1, 1):
            raise ValueError("direction: must be +1 or -1")


def _default_wiring() -> tuple[ThrusterWiring, ...]:
    # ArduSub motor 1 (front right) pushes back-starboard for PWM > 1500 while the paper's
    # thruster 1 at front right points forward-port (gamma1 = -pi/4): all four are reversed,
    # and motors 3, 4 sit where the paper has thrusters 4, 3.
    return (
        ThrusterWiring(output=1, paper_thruster=1, direction=-1),
        ThrusterWiring(output=2, paper_thruster=2, direction=-1),
        ThrusterWiring(output=3, paper_thruster=4, direction=-1),
        ThrusterWiring(output=4, paper_thruster=3, direction=-1),
    )


@dataclass(frozen=True)
class ClockConfig:
    """Real time (at `speed` x) or lockstep: one `lockstep_step_s` per override from the GCS id.

    In lockstep, while the client drives the vehicle, each state waits for its reply up to
    `lockstep_reply_s` of wall time (a longer wait is a counted time-out); while it is idle a
    step is taken when none came within `lockstep_step_s / speed` of wall time, so idle phases
    run at `speed` x real time (rule in `sitl.lockstep`). A state the daemon has no override
    for (it waits for a later sample: the dvl preset's late positions) it answers with a wait,
    which steps at once (rule 5), so a time-out means a client that stopped answering or a
    machine that stalled; the 1 s default is 10 of the daemon's periods, below its wall-clock
    limits (heartbeat 3 s).

    `lockstep_freeze_idle` holds the world still while no client drives: the set-up, the reboot
    and the wait for a start leave the vehicle where it was, however long they take on the
    wall clock, so the same seed gives the same flight on a quiet and on a loaded machine.
    """

    lockstep: bool = False
    """Advance one step per override from the GCS id (false: real time)."""
    lockstep_step_s: float = 0.1
    """Simulated time per lockstep step [s]."""
    lockstep_reply_s: float = 1.0
    """While a client drives, how long (wall time) each state waits for its reply before a
    counted time-out steps on the previous answer [s]."""
    lockstep_freeze_idle: bool = False
    """In lockstep, hold the world still (vehicle, current, sensor noise, navigation reports) in the
    steps taken while no client drives; the autopilot's clock runs on (false: the world moves in
    them too)."""
    realtime_step_s: float = 0.1
    """Simulator step in real time [s]."""
    speed: float = 1.0
    """Real time's speed-up factor (and the lockstep fallback's)."""

    def __post_init__(self) -> None:
        for name in ("lockstep_step_s", "realtime_step_s"):
            if not 0.001 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: must be in [0.001, 1] s")
        if not 0.0 < self.lockstep_reply_s <= 60.0:
            raise ValueError("lockstep_reply_s: must be in (0, 60] s")
        if not 0.01 <= self.speed <= 1000.0:
            raise ValueError("speed: must be in [0.01, 1000]")

    @property
    def lockstep_fallback_s(self) -> float:
        """Wall seconds without a step after which the lockstep fallback takes one."""
        return self.lockstep_step_s / self.speed


def parse_address(text: str) -> tuple[str, int]:
    """'HOST:PORT' -> (host, port); ValueError if malformed."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{text!r} is not HOST:PORT")
    return host, int(port)


@dataclass(frozen=True)
class NetworkConfig:
    """UDP `listen` address (port 0 = any free port), UDP peers to send to from the start,
    and an optional TCP listen address (each connection is one more peer)."""

    listen: str = "127.0.0.1:5760"
    """UDP address the simulator binds (port 0: any free port)."""
    out: tuple[str, ...] = ()
    """UDP peers sent to from the start (like ArduPilot's SITL to a ground station)."""
    tcp_listen: str | None = None
    """TCP listen address (each connection is one more peer); null: none."""

    def __post_init__(self) -> None:
        for name, text in (
            ("listen", self.listen),
            *(("out", o) for o in self.out),
            ("tcp_listen", self.tcp_listen),
        ):
            if text is not None:
                try:
                    parse_address(text)
                except ValueError as exc:
                    raise ValueError(f"{name}: {exc}") from None


@dataclass(frozen=True)
class SitlConfig:
    """Everything the simulator needs; see the module docstring for the layout."""

    seed: int = 0
    """Seed of the current and the sensor noise."""
    world: WorldConfig = field(default_factory=WorldConfig)
    """The simulated vehicle, its mismatch and its start."""
    thrusters: tuple[ThrusterWiring, ...] = field(default_factory=_default_wiring)
    """Which servo output drives which of the paper's thrusters, and its direction."""
    sensors: SensorNoise = field(default_factory=SensorNoise)
    """Measurement noise on what is reported (never on the truth log)."""
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    """When position and attitude are reported and which instant they describe."""
    latency: LatencyConfig = field(default_factory=LatencyConfig)
    """How late overrides act and what the autopilot sends arrives."""
    autopilot: AutopilotConfig = field(default_factory=AutopilotConfig)
    """The emulated autopilot's settings that are not ArduSub parameters."""
    clock: ClockConfig = field(default_factory=ClockConfig)
    """Real time or lockstep."""
    network: NetworkConfig = field(default_factory=NetworkConfig)
    """UDP and TCP addresses."""
    signing: SigningConfig = field(default_factory=SigningConfig)
    """MAVLink 2 signing of the vehicle's link."""
    truth_log: str | None = None
    """CSV of the true state, current, pulses and thrust per step, relative to this file; null:
    none."""

    def __post_init__(self) -> None:
        n = len(self.world.vehicle.thruster_angles_rad)
        if sorted(w.paper_thruster for w in self.thrusters) != list(range(1, n + 1)):
            raise ValueError(f"thrusters: paper_thruster values must be 1..{n}, each once")
        outputs = [w.output for w in self.thrusters]
        if len(set(outputs)) != len(outputs):
            raise ValueError("thrusters: an output drives at most one thruster")


# ---------------------------------------------------------------------- strict loading
def _describe(value: object) -> str:
    return repr(value) if not isinstance(value, Mapping | list) else type(value).__name__


def _convert(tp: Any, value: object, path: str) -> object:
    """`value` (from YAML) as type `tp`, or ConfigError naming `path`."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _build(tp, value, path)
    if origin is types.UnionType or origin is typing.Union:
        if value is None:
            return None
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        return _convert(options[0], value, path)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{path}: expected a number, got {_describe(value)}")
        if not math.isfinite(value):
            raise ConfigError(f"{path}: must be finite")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {_describe(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {_describe(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {_describe(value)}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if isinstance(value, str | bytes) or not isinstance(value, Sequence):
            raise ConfigError(f"{path}: expected a list, got {_describe(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{path}: expected a list of {len(args)}, got {len(value)}")
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(_convert(a, v, f"{path}[{i}]") for i, (a, v) in pairs)
    if origin is Mapping:
        key_type, value_type = typing.get_args(tp)
        if not isinstance(value, Mapping):
            raise ConfigError(f"{path}: expected a mapping, got {_describe(value)}")
        return {
            _convert(key_type, k, f"{path}"): _convert(value_type, v, f"{path}.{k}")
            for k, v in value.items()
        }
    raise ConfigError(f"{path}: unsupported type {tp!r}")


def _build(cls: type, data: object, path: str) -> object:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path or '<top>'}: expected a mapping, got {_describe(data)}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    prefix = f"{path}." if path else ""
    for key in data:
        if key not in names:
            raise ConfigError(f"{prefix}{key}: unknown key")
    kwargs = {key: _convert(hints[key], value, f"{prefix}{key}") for key, value in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except ValueError as exc:
        text = str(exc)
        head = text.split(":", 1)[0].split(".", 1)[0]
        if head in names:
            raise ConfigError(f"{prefix}{text}") from None
        raise ConfigError(f"{path or '<top>'}: {text}") from None


def _expand_preset(data: Mapping[str, Any]) -> Mapping[str, Any]:
    """`navigation.preset: NAME` and `latency.preset: NAME` -> the preset's values under the
    keys given beside it."""
    for key, presets in (("navigation", PRESETS), ("latency", LATENCY_PRESETS)):
        section = data.get(key)
        if not isinstance(section, Mapping) or "preset" not in section:
            continue
        name = section["preset"]
        if name not in presets:
            raise ConfigError(
                f"{key}.preset: unknown preset {name!r}; choose one of {', '.join(presets)}"
            )
        rest = {k: v for k, v in section.items() if k != "preset"}
        data = {**data, key: merge(dataclasses.asdict(presets[name]), rest)}
    return data


def _curve_beside(data: dict[str, Any], folder: Path) -> dict[str, Any]:
    """A file's relative `world.thruster_model.curve` CSV path, taken from the file's folder."""
    world = data.get("world")
    model = world.get("thruster_model") if isinstance(world, Mapping) else None
    curve = model.get("curve") if isinstance(model, Mapping) else None
    if not isinstance(curve, str) or not curve.endswith(".csv") or Path(curve).is_absolute():
        return data
    return merge(data, {"world": {"thruster_model": {"curve": str(folder / curve)}}})


def build_config(data: Mapping[str, Any]) -> SitlConfig:
    """A `SitlConfig` from a parsed YAML mapping (strict)."""
    config = _build(SitlConfig, _expand_preset(data), "")
    if not isinstance(config, SitlConfig):
        raise ConfigError("<top>: not a SITL configuration")
    return config


def merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """`base` with `override` laid over it; mappings merge key by key, anything else replaces."""
    result = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(result.get(key), Mapping):
            result[key] = merge(result[key], value)
        else:
            result[key] = value
    return result


def parse_set(assignment: str) -> dict[str, Any]:
    """'a.b.c=VALUE' (VALUE in YAML syntax) -> {'a': {'b': {'c': VALUE}}}."""
    key, sep, text = assignment.partition("=")
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {assignment!r}: expected KEY.PATH=VALUE")
    try:
        value: Any = yaml.safe_load(text) if text else None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{key}: value is not valid YAML ({exc})") from None
    for part in reversed(key.split(".")):
        value = {part: value}
    result: dict[str, Any] = value
    return result


def read_yaml(path: Path | str) -> dict[str, Any]:
    """The top-level mapping of a YAML file ({} for an empty file)."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: {exc}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data


def load_config(
    path: Path | str | None = None, overrides: Sequence[Mapping[str, Any]] = ()
) -> SitlConfig:
    """The configuration from a YAML file (or the defaults) with `overrides` laid over it.

    The file's `truth_log` is relative to the file's folder; one in `overrides` (a command-line
    flag) is left as it is, relative to the working directory.
    """
    data: dict[str, Any] = read_yaml(path) if path is not None else {}
    truth_log = data.get("truth_log")
    if path is not None and isinstance(truth_log, str) and not Path(truth_log).is_absolute():
        data["truth_log"] = str(Path(path).parent / truth_log)
    if path is not None:
        data = _curve_beside(data, Path(path).parent)
    for override in overrides:
        data = merge(data, override)
    return build_config(data)
