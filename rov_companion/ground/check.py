"""`rov-companion check`: is this autopilot ready for the daemon? The verdicts, without I/O.

`rov_companion.ground.probe` listens to the autopilot and reads its parameters (changing
nothing: no parameter writes, no arming, no overrides, no rate requests) into an
`Observation`; `evaluate` turns it, against what the service configuration expects
(`Expectations`), into one `Item` per point, each OK, WARN or FAIL with the fix:

    vehicle          HEARTBEAT: ArduPilot on a submarine (MAV_TYPE_SUBMARINE)
    firmware         AUTOPILOT_VERSION: ArduSub 4.x
    FRAME_CONFIG     the vectored frame the vehicle file's mapping assumes
    SERVOn_FUNCTION  RC passthrough (RCIN<channel>) on each configured thruster output
    RC_OVERRIDE_TIME how long a thruster keeps its last command if the daemon dies
    MAV_GCS_SYSID    the id ArduSub takes overrides from = the daemon's system id
    FS_GCS_ENABLE, FS_PILOT_INPUT   failsafes that act when the daemon goes silent
    ATTITUDE rate    the rate achieved (not asked for) against the controller's
    position         LOCAL_POSITION_NED streamed: rate and age
    latency          transport latency of what the autopilot sends (TIMESYNC), and the
                     transport and actuation latency the daemon measured, if it is heard
    signing          MAVLink 2 signing on the autopilot link, against the configuration
    pilot input      the sticks in RC_CHANNELS (channels 4-6): a joystick that can take over
    daemon           the daemon's mode, from its HEARTBEAT on this link, if it is heard
    loop margin      the delay the configured loop still takes at the position age seen and
                     the transport and actuation the daemon measures (`measured_ms`; the
                     margin is computed by the caller: this module does no control math)

FAIL is what makes the daemon refuse, or its overrides go nowhere; WARN is what it works
around (it asks for the rates and waits for a position) or a risk to know of; pilot input and
daemon are reported (OK) for the operator to read. Exit code
(`exit_code`): 0 all OK, 1 warnings only, 3 at least one FAIL.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.ground.protocol import ACTUATION_SOURCES, LAG_SOURCES, Mode
from rov_companion.mavlink.session_types import GCS_SYSID_PARAMS, Passthrough, function_name

if TYPE_CHECKING:
    from rov_companion.daemon.config import ServiceConfig

EXIT_OK = 0
EXIT_WARN = 1
EXIT_FAIL = 3
# ArduSub's FRAME_CONFIG values.
FRAMES = {0: "BlueROV1", 1: "vectored (BlueROV2)", 2: "vectored 6DOF (BlueROV2 Heavy)",
          3: "vectored 6DOF 90", 4: "SimpleROV-3", 5: "SimpleROV-4", 6: "SimpleROV-5",
          7: "custom"}  # fmt: skip
VECTORED = 1
FS_GCS_ACTIONS = {0: "off", 1: "warn only", 2: "disarm", 3: "depth hold", 4: "surface"}
FS_PILOT_ACTIONS = {0: "off", 1: "warn only", 2: "disarm"}
FIX_PASSTHROUGH = "or let the daemon do both (setup.set_params: true, setup.allow_reboot: true)"
# A stream counts as achieved at this fraction of the wanted rate (a lost datagram, jitter).
RATE_MARGIN = 0.8


class Level(enum.Enum):
    OK = "OK"
    WARN = "WARN"
    FAIL = "FAIL"


@dataclass(frozen=True)
class Item:
    """One point of the check: what was found, and what to do when it is not OK."""

    name: str
    level: Level
    found: str
    fix: str = ""

    def as_dict(self) -> dict[str, str]:
        return {"name": self.name, "level": self.level.value, "found": self.found, "fix": self.fix}


@dataclass(frozen=True)
class Expectations:
    """What the service configuration needs of the autopilot."""

    passthrough: tuple[Passthrough, ...]
    gcs_system_id: int = 255
    state_rate_hz: float = 10.0
    max_rc_override_time_s: float = 1.0
    signing_key: bool = False
    require_autopilot_signing: bool = False
    daemon: tuple[int, int] = (255, 191)

    def param_names(self) -> tuple[str, ...]:
        """The parameters to read (SYSID_MYGCS only if MAV_GCS_SYSID does not exist)."""
        return (
            *(p.param_id for p in self.passthrough),
            "RC_OVERRIDE_TIME",
            GCS_SYSID_PARAMS[0],
            "FRAME_CONFIG",
            "FS_GCS_ENABLE",
            "FS_GCS_TIMEOUT",
            "FS_PILOT_INPUT",
            "FS_PILOT_TIMEOUT",
        )


@dataclass(frozen=True)
class Stream:
    """A message stream as received: count, rate over the listening time [Hz], age [s] of
    the last one when listening ended (None when none came)."""

    count: int = 0
    rate_hz: float = 0.0
    age_s: float | None = None


@dataclass(frozen=True)
class Observation:
    """What the probe saw of the autopilot in `listen_s` seconds."""

    listen_s: float
    heartbeat: Mapping[str, int] | None = None  # type, autopilot, base_mode, system_status
    flight_sw_version: int | None = None
    params: Mapping[str, float] = field(default_factory=dict)
    streams: Mapping[str, Stream] = field(default_factory=dict)
    frames: int = 0
    frames_signed: int = 0  # frames that carried a signature
    frames_verified: int = 0  # of those, verified with the configured key
    frames_refused: int = 0  # refused by the signing checks (wrong key, replay)
    pilot_rc_us: tuple[int, int, int] | None = None  # last RC_CHANNELS ch 4, 5, 6 [us]
    daemon_mode: int | None = None  # the daemon's HEARTBEAT custom_mode, if heard
    transport_ms: float | None = None  # age of the newest stamp at the autopilot (TIMESYNC)
    round_trip_ms: float | None = None  # TIMESYNC request to answer [ms]
    daemon_delays: Mapping[str, float] = field(default_factory=dict)  # its telemetry [ms]
    # Median age of LOCAL_POSITION_NED on arrival (the newest ATTITUDE's stamp plus the time
    # since it came) [ms].
    position_age_ms: float | None = None


def expectations(config: ServiceConfig) -> Expectations:
    """What a service configuration needs of the autopilot."""
    return Expectations(
        passthrough=tuple(
            Passthrough(o.servo_output, o.rc_channel) for o in config.vehicle.thrusters.outputs
        ),
        gcs_system_id=config.identity.system_id,
        state_rate_hz=1.0 / config.loop.period_s,
        max_rc_override_time_s=config.setup.max_rc_override_time_s,
        signing_key=config.signing.key_file is not None,
        require_autopilot_signing=config.signing.require_autopilot,
        daemon=(config.identity.system_id, config.identity.component_id),
    )


def exit_code(items: list[Item]) -> int:
    levels = {i.level for i in items}
    if Level.FAIL in levels:
        return EXIT_FAIL
    return EXIT_WARN if Level.WARN in levels else EXIT_OK


def evaluate(obs: Observation, exp: Expectations) -> list[Item]:
    """The verdict on each point (see the module docstring)."""
    if obs.heartbeat is None:
        return [
            Item(
                "vehicle",
                Level.FAIL,
                f"no HEARTBEAT from the autopilot in {obs.listen_s:g} s",
                "check --connect (and the router's endpoint), and autopilot.system_id / "
                "component_id in the service file",
            )
        ]
    items = [_vehicle(obs.heartbeat), _firmware(obs.flight_sw_version), _frame(obs.params)]
    items += [_output(p, obs.params) for p in exp.passthrough]
    items += [
        _override_time(obs.params, exp),
        _gcs_id(obs.params, exp),
        _fs_gcs(obs.params),
        _fs_pilot(obs.params),
        _rate(obs.streams.get("ATTITUDE", Stream()), exp),
        _position(obs.streams.get("LOCAL_POSITION_NED", Stream()), exp),
        _signing(obs, exp),
        _latency(obs),
        _pilot(obs.pilot_rc_us),
        _daemon(obs.daemon_mode),
    ]
    return items


def margin_item(stable: bool | None, text: str, remedy: str = "") -> Item:
    """The loop's delay margin (`rov_companion.control.margin`), computed by the caller for
    the configured loop at the position age seen (`Observation.position_age_ms`): FAIL when
    the loop is outside it (the daemon refuses a start), OK with the margin otherwise."""
    if stable is None:
        return Item("loop margin", Level.OK, text)
    if not stable:
        return Item("loop margin", Level.FAIL, text, remedy or "shorten the delays")
    return Item("loop margin", Level.OK, text)


def _pilot(rc_us: tuple[int, int, int] | None) -> Item:
    if rc_us is None:
        return Item("pilot input", Level.OK, "no RC_CHANNELS heard (the daemon asks for it)")
    yaw, forward, lateral = rc_us
    if not any(rc_us):
        return Item(
            "pilot input",
            Level.OK,
            "none: RC_CHANNELS 4-6 are 0 (no joystick on the link; nobody can take over)",
        )
    return Item(
        "pilot input", Level.OK, f"sticks seen: yaw {yaw}, forward {forward}, lateral {lateral} us"
    )


def measured_ms(obs: Observation) -> tuple[float | None, float | None]:
    """(transport, actuation) [ms] for the check's own margin: the daemon's measurements when
    its telemetry is heard, else the check's TIMESYNC and no actuation (None: not known)."""
    d = obs.daemon_delays

    def heard(name: str) -> float | None:
        v = d.get(name, -1.0)
        return None if v < 0 else v

    transport = heard("transport")
    if transport is None and obs.transport_ms is not None:
        transport = max(0.0, obs.transport_ms)
    return transport, heard("actuation")


def _source(names: tuple[str, ...], d: Mapping[str, float], key: str) -> str:
    i = round(d.get(key, -1.0))
    return names[i] if 0 <= i < len(names) else "?"


def _latency(obs: Observation) -> Item:
    """TIMESYNC's transport latency; WARN without an answer (the daemon could not see one)."""
    d = obs.daemon_delays
    heard = ""
    if d:

        def ms(name: str) -> str:
            v = d.get(name, -1.0)
            return "-" if v < 0 else f"{v:.0f} ms"

        heard = (f"; the daemon measures transport {ms('transport')}, actuation "
                 f"{ms('actuation')}, predicts {ms('horizon')} ahead")  # fmt: skip
        if d.get("margin_ms", -1.0) >= 0:
            heard += f"; its margin {ms('margin_ms')} at {ms('loop_dly')} total delay"
            if "act_src" in d:
                # Its basis is sent to the ground link only (GROUND_TELEMETRY_NAMES).
                act = _source(ACTUATION_SOURCES, d, "act_src")
                lag = _source(LAG_SOURCES, d, "lag_src")
                heard += (f", for actuation {ms('mrg_act')} ({act}), thruster lag "
                          f"{ms('mrg_lag')} ({lag})")  # fmt: skip
    if obs.transport_ms is None:
        return Item(
            "latency",
            Level.WARN,
            f"no answer to TIMESYNC{heard}",
            "the daemon cannot see a link that delivers everything late: set "
            "compensation.actuation_latency_s to the whole delay, or route TIMESYNC",
        )
    found = (f"transport {max(0.0, obs.transport_ms):.0f} ms (TIMESYNC, round trip "
             f"{obs.round_trip_ms or 0.0:.0f} ms){heard}")  # fmt: skip
    return Item("latency", Level.OK, found)


def _daemon(mode: int | None) -> Item:
    if mode is None:
        return Item("daemon", Level.OK, "not heard on this link")
    try:
        name = Mode(mode).name.lower()
    except ValueError:
        name = f"mode {mode}"
    return Item("daemon", Level.OK, f"heard: {name}")


def _vehicle(hb: Mapping[str, int]) -> Item:
    kind, autopilot = hb.get("type"), hb.get("autopilot")
    found = f"MAV_TYPE {kind}, MAV_AUTOPILOT {autopilot}"
    if kind == mav.MAV_TYPE_SUBMARINE and autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Item("vehicle", Level.OK, "ArduPilot on a submarine (ArduSub)")
    return Item(
        "vehicle",
        Level.FAIL,
        found,
        "the daemon drives ArduSub (MAV_TYPE_SUBMARINE 12, MAV_AUTOPILOT_ARDUPILOTMEGA 3): "
        "is --connect the right vehicle, and autopilot.system_id / component_id its ids?",
    )


def firmware_text(version: int) -> str:
    """ArduPilot's flight_sw_version: major, minor, patch and the release type."""
    kinds = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "official"}
    major, minor, patch, kind = ((version >> shift) & 255 for shift in (24, 16, 8, 0))
    return f"{major}.{minor}.{patch} ({kinds.get(kind, kind)})"


def _firmware(version: int | None) -> Item:
    if version is None:
        return Item(
            "firmware",
            Level.WARN,
            "no AUTOPILOT_VERSION in reply to MAV_CMD_REQUEST_MESSAGE",
            "ArduSub 4.x is needed (MAV_GCS_SYSID, RCIN passthrough): look it up in the "
            "ground station",
        )
    if (version >> 24) & 255 < 4:
        return Item(
            "firmware", Level.FAIL, f"ArduSub {firmware_text(version)}", "update to ArduSub 4.x"
        )
    return Item("firmware", Level.OK, f"ArduSub {firmware_text(version)}")


def _frame(params: Mapping[str, float]) -> Item:
    value = params.get("FRAME_CONFIG")
    if value is None or not math.isfinite(value):
        return Item(
            "FRAME_CONFIG",
            Level.WARN,
            "not read",
            "the thruster mapping in the vehicle file assumes the vectored frame (1)",
        )
    frame = round(value)
    name = FRAMES.get(frame, f"frame {frame}")
    if frame == VECTORED:
        return Item("FRAME_CONFIG", Level.OK, f"{frame} {name}")
    return Item(
        "FRAME_CONFIG",
        Level.WARN,
        f"{frame} {name}",
        "the shipped thruster mapping (vehicle file, thrusters.outputs) is the vectored "
        "frame's (1): check which outputs drive the horizontal thrusters",
    )


def _output(p: Passthrough, params: Mapping[str, float]) -> Item:
    value = params.get(p.param_id)
    wanted = f"{p.function} ({function_name(p.function)})"
    if value is None:
        return Item(p.param_id, Level.FAIL, "not read (no such parameter?)",
                    f"output {p.servo_output} must exist and be {wanted}")  # fmt: skip
    have = round(value) if math.isfinite(value) else -1
    if have == p.function:
        return Item(p.param_id, Level.OK, f"{wanted}: RC channel {p.rc_channel} passthrough")
    return Item(
        p.param_id,
        Level.FAIL,
        f"{have} ({function_name(have)}); RC channel {p.rc_channel} passthrough needs {wanted}",
        f"set {p.param_id} = {p.function} and reboot the autopilot, {FIX_PASSTHROUGH}",
    )


def _override_time(params: Mapping[str, float], exp: Expectations) -> Item:
    value = params.get("RC_OVERRIDE_TIME")
    limit = exp.max_rc_override_time_s
    fix = f"set RC_OVERRIDE_TIME to {limit:g} s or less (or setup.rc_override_time_s)"
    if value is None or not math.isfinite(value):
        return Item("RC_OVERRIDE_TIME", Level.FAIL, f"reads {value}", fix)
    if value == 0:
        return Item("RC_OVERRIDE_TIME", Level.FAIL, "0: ArduSub ignores RC overrides", fix)
    if value < 0:
        return Item("RC_OVERRIDE_TIME", Level.WARN,
                    f"{value:g}: a thruster keeps its last command forever if the daemon dies",
                    fix)  # fmt: skip
    if value > limit:
        return Item("RC_OVERRIDE_TIME", Level.WARN,
                    f"{value:g} s: a thruster keeps its last command that long if the daemon dies",
                    fix)  # fmt: skip
    return Item("RC_OVERRIDE_TIME", Level.OK, f"{value:g} s")


def _gcs_id(params: Mapping[str, float], exp: Expectations) -> Item:
    name = next((n for n in GCS_SYSID_PARAMS if n in params), GCS_SYSID_PARAMS[0])
    value = params.get(name)
    if value is None:
        return Item(name, Level.WARN, "not read",
                    f"it must be {exp.gcs_system_id}, the daemon's identity.system_id")  # fmt: skip
    if math.isfinite(value) and round(value) == exp.gcs_system_id:
        return Item(name, Level.OK, f"{round(value)} = the daemon's system id")
    return Item(
        name,
        Level.FAIL,
        f"{value:g}, but the daemon sends as system {exp.gcs_system_id}: its overrides would "
        "be ignored",
        f"set {name} = {exp.gcs_system_id}, or identity.system_id to {value:g}",
    )


def _failsafe(
    params: Mapping[str, float],
    names: tuple[str, str],
    actions: Mapping[int, str],
    when: str,
    fix: str,
) -> Item:
    """A failsafe's enable parameter and its timeout: WARN with `fix` when it only warns."""
    enable, timeout_name = names
    value, timeout = params.get(enable), params.get(timeout_name)
    if value is None:
        return Item(enable, Level.WARN, "not read", "")
    action = actions.get(round(value), f"{value:g}")
    after = f" after {timeout:g} s" if timeout is not None else ""
    found = f"{round(value)} ({action}{after} {when})"
    if round(value) in (0, 1):
        return Item(enable, Level.WARN, found, fix)
    return Item(enable, Level.OK, found)


def _fs_gcs(params: Mapping[str, float]) -> Item:
    return _failsafe(
        params, ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT"), FS_GCS_ACTIONS,
        "without the daemon's heartbeat, when armed",
        "FS_GCS_ENABLE = 2 (disarm) or 3 (depth hold): the autopilot then acts "
        "when the daemon's heartbeat stops",
    )  # fmt: skip


def _fs_pilot(params: Mapping[str, float]) -> Item:
    return _failsafe(
        params, ("FS_PILOT_INPUT", "FS_PILOT_TIMEOUT"), FS_PILOT_ACTIONS,
        "without pilot input or overrides",
        "FS_PILOT_INPUT = 2 (disarm); it neutralises channels 1-6 only, the "
        "daemon's neutral covers the passthrough thrusters",
    )  # fmt: skip


def _rate_text(s: Stream) -> str:
    age = f", last {s.age_s:.2f} s ago" if s.age_s is not None else ""
    return f"{s.rate_hz:.1f} Hz ({s.count} received{age})"


def _rate(s: Stream, exp: Expectations) -> Item:
    wanted = exp.state_rate_hz
    if s.rate_hz >= RATE_MARGIN * wanted:
        return Item("ATTITUDE rate", Level.OK, _rate_text(s))
    return Item(
        "ATTITUDE rate",
        Level.WARN,
        f"{_rate_text(s)}; the controller needs {wanted:g} Hz",
        f"the daemon asks for {wanted:g} Hz when it sets the vehicle up; if the rate stays "
        "lower while it runs, another component (a ground station, a DVL driver) sets it",
    )


def _position(s: Stream, exp: Expectations) -> Item:
    wanted = exp.state_rate_hz
    if s.count == 0:
        return Item(
            "position",
            Level.WARN,
            "no LOCAL_POSITION_NED: ArduSub sends it only when asked and once its EKF has a "
            "position",
            f"the daemon asks for it at {wanted:g} Hz and waits; without a position source "
            "(DVL, USBL, GPS at the surface) it never comes",
        )
    stale_s = 3.0 / wanted
    if s.rate_hz < RATE_MARGIN * wanted or (s.age_s is not None and s.age_s > stale_s):
        return Item(
            "position",
            Level.WARN,
            f"LOCAL_POSITION_NED {_rate_text(s)}; the controller needs {wanted:g} Hz, "
            f"at most {stale_s:g} s old",
            "the daemon asks for the rate at set-up; a stream that stops is a position source "
            "lost (check the DVL) or another component changing the rate",
        )
    return Item("position", Level.OK, f"LOCAL_POSITION_NED {_rate_text(s)}")


def _signing(obs: Observation, exp: Expectations) -> Item:
    if obs.frames_refused:
        return Item(
            "signing",
            Level.FAIL,
            f"{obs.frames_refused} frames refused: signed with another key, or replayed",
            "the autopilot and signing.key_file must hold the same key",
        )
    unsigned = obs.frames - obs.frames_signed
    if not exp.signing_key:
        if obs.frames_signed:
            return Item(
                "signing",
                Level.FAIL,
                f"the autopilot signs ({obs.frames_signed} of {obs.frames} frames): it will "
                "refuse the daemon's unsigned frames",
                "give the daemon the key (signing.key_file), or turn signing off on the autopilot",
            )
        return Item("signing", Level.OK, "off on both ends")
    if unsigned and exp.require_autopilot_signing:
        return Item(
            "signing",
            Level.FAIL,
            f"{unsigned} of {obs.frames} frames unsigned, and signing.require_autopilot is on",
            "set the key on the autopilot (SETUP_SIGNING, e.g. MAVProxy `signing setup`), or "
            "signing.require_autopilot: false",
        )
    if unsigned:
        return Item(
            "signing",
            Level.OK,
            f"the daemon signs; the autopilot does not ({unsigned} of {obs.frames} frames "
            "unsigned, accepted: signing.require_autopilot is off)",
        )
    return Item("signing", Level.OK, f"all {obs.frames} frames signed with the configured key")


def format_text(items: list[Item], header: str) -> str:
    """The report for a terminal: one line per point, its fix under it."""
    width = max(len(i.name) for i in items)
    lines = [header]
    for i in items:
        lines.append(f"{i.level.value:<5} {i.name:<{width}}  {i.found}")
        if i.fix and i.level is not Level.OK:
            lines.append(f"{'':<5} {'':<{width}}  fix: {i.fix}")
    counts = {level: sum(i.level is level for i in items) for level in Level}
    lines.append(", ".join(f"{n} {level.value}" for level, n in counts.items()))
    return "\n".join(lines)


def as_json(items: list[Item], endpoint: str) -> dict[str, Any]:
    return {
        "endpoint": endpoint,
        "exit_code": exit_code(items),
        "items": [i.as_dict() for i in items],
    }
