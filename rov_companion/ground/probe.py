"""`rov-companion check`'s I/O: listen to the autopilot and read its parameters, changing nothing.

It sends PARAM_REQUEST_READ for each parameter the check needs (repeated until answered),
MAV_CMD_REQUEST_MESSAGE for AUTOPILOT_VERSION and TIMESYNC requests (answered, changing
nothing: the transport latency, as the daemon measures it, `rov_companion.daemon.delays`), and
nothing else: no heartbeat, no parameter write, no rate request, no arming, no override. It
sends from ids of its own (system 254 by default, not the GCS id: ArduSub's GCS failsafe and
override rules never count it). For
`listen_s` seconds after the autopilot's first heartbeat it counts what the autopilot streams,
at the rates the autopilot sends now. The verdicts are `rov_companion.ground.check`'s.
"""

from __future__ import annotations

import asyncio
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.ground.check import Expectations, Observation, Stream
from rov_companion.mavlink.link import MavlinkCodec, MavMessage, open_link
from rov_companion.mavlink.session_types import GCS_SYSID_PARAMS
from rov_companion.mavlink.signing import LinkSigning

CHECK_IDS = (254, mav.MAV_COMP_ID_MISSIONPLANNER)
RETRY_S = 0.5
ATTEMPTS = 6
STREAMS = ("ATTITUDE", "LOCAL_POSITION_NED", "HEARTBEAT")
# The daemon's telemetry of the delays it measures and its margin (`TELEMETRY_NAMES`), if heard.
DAEMON_DELAYS = (
    "transport",
    "actuation",
    "horizon",
    "margin_ms",
    "loop_dly",
    "mrg_act",
    "act_src",
    "mrg_lag",
    "lag_src",
)
_MAGIC_V2 = 0xFD


@dataclass
class _Seen:
    heartbeat: dict[str, int] | None = None
    version: int | None = None
    params: dict[str, float] = field(default_factory=dict)
    arrivals_s: dict[str, list[float]] = field(default_factory=dict)
    frames: int = 0
    signed: int = 0
    verified: int = 0
    pilot_rc_us: tuple[int, int, int] | None = None
    daemon_mode: int | None = None
    attitude: tuple[int, float] | None = None  # the newest ATTITUDE: time_boot_ms, arrival [s]
    position_ages_ms: list[float] = field(default_factory=list)
    # TIMESYNC ts1 -> (sent [s], the newest ATTITUDE's stamp then [ms]); the transport [ms]
    # and round trip [ms] of each answer.
    syncs: dict[int, tuple[float, float]] = field(default_factory=dict)
    transport_ms: list[float] = field(default_factory=list)
    round_trip_ms: list[float] = field(default_factory=list)
    daemon_values: dict[str, float] = field(default_factory=dict)


def _median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


def _stream(arrivals_s: list[float], since_s: float, end_s: float) -> Stream:
    times = [t for t in arrivals_s if since_s <= t <= end_s]
    if not times:
        return Stream()
    span_s = times[-1] - times[0]
    rate_hz = (len(times) - 1) / span_s if len(times) > 1 and span_s > 0 else 0.0
    return Stream(len(times), rate_hz, end_s - times[-1])


def _requests(target: tuple[int, int], params: list[str], version: bool) -> list[MavMessage]:
    """The reads still to send: each parameter, and AUTOPILOT_VERSION if `version`."""
    out: list[MavMessage] = [
        mav.MAVLink_param_request_read_message(*target, name.encode(), -1) for name in params
    ]
    if version:
        msg_id = float(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        out.append(
            mav.MAVLink_command_long_message(
                *target, mav.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0
            )
        )
    return out


async def observe(
    endpoint: str,
    expected: Expectations,
    *,
    target: tuple[int, int] = (1, 1),
    source: tuple[int, int] = CHECK_IDS,
    listen_s: float = 3.0,
    timeout_s: float = 5.0,
    signing_key: bytes | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> Observation:
    """What the autopilot at `endpoint` shows in `listen_s` [s] (after a heartbeat within
    `timeout_s` [s]); ValueError for a bad endpoint, OSError when it cannot be opened."""
    seen = _Seen()

    def on_message(m: MavMessage, rx_ns: int) -> None:
        src = (m.get_srcSystem(), m.get_srcComponent())
        if src == expected.daemon and m.get_type() == "HEARTBEAT":
            seen.daemon_mode = int(m.custom_mode)
        if src == expected.daemon and m.get_type() == "NAMED_VALUE_FLOAT":
            seen.daemon_values[str(m.name)] = float(m.value)
        if src != target:
            return
        seen.frames += 1
        buf = m.get_msgbuf()
        if buf[0] == _MAGIC_V2 and buf[2] & mav.MAVLINK_IFLAG_SIGNED:
            seen.signed += 1
            seen.verified += bool(m.get_signed())
        kind = m.get_type()
        seen.arrivals_s.setdefault(kind, []).append(clock())
        if kind == "HEARTBEAT" and seen.heartbeat is None:
            seen.heartbeat = {
                "type": int(m.type), "autopilot": int(m.autopilot),
                "base_mode": int(m.base_mode), "system_status": int(m.system_status),
            }  # fmt: skip
        elif kind == "PARAM_VALUE":
            seen.params[str(m.param_id)] = float(m.param_value)
        elif kind == "AUTOPILOT_VERSION":
            seen.version = int(m.flight_sw_version)
        elif kind == "RC_CHANNELS":
            seen.pilot_rc_us = (int(m.chan4_raw), int(m.chan5_raw), int(m.chan6_raw))
        elif kind == "ATTITUDE":
            seen.attitude = (int(m.time_boot_ms), clock())
        elif kind == "LOCAL_POSITION_NED" and seen.attitude is not None:
            # On arrival, as the daemon takes it: the present is the newest attitude's stamp
            # plus the time since it came (at most 0.1 s, the period it is asked for at).
            stamp_ms, rx_s = seen.attitude
            present_ms = stamp_ms + min(max(0.0, clock() - rx_s), 0.1) * 1e3
            seen.position_ages_ms.append(max(0.0, present_ms - int(m.time_boot_ms)))
        elif kind == "TIMESYNC" and int(m.tc1) != 0 and int(m.ts1) in seen.syncs:
            sent_s, present_ms = seen.syncs.pop(int(m.ts1))
            seen.transport_ms.append(int(m.tc1) * 1e-6 - present_ms)
            seen.round_trip_ms.append((clock() - sent_s) * 1000.0)

    signing = None if signing_key is None else LinkSigning(signing_key, 0, require_signed=False)
    codec = MavlinkCodec(*source, signing=signing)
    link = await open_link(endpoint, codec, on_message)
    wanted = list(expected.param_names())
    started_s = clock()
    listen_from_s: float | None = None
    attempts = 0
    next_send_s = next_sync_s = started_s
    try:
        while True:
            now_s = clock()
            if listen_from_s is None and seen.heartbeat is not None:
                listen_from_s = now_s
            missing = [n for n in wanted if n not in seen.params]
            if listen_from_s is None:
                if now_s - started_s > timeout_s:
                    break
            elif now_s - listen_from_s >= listen_s and (not missing or attempts >= ATTEMPTS):
                break
            # Reads count once they can go out (udpin: after the autopilot was heard).
            if now_s >= next_send_s and attempts < ATTEMPTS and link.has_peer:
                attempts += 1
                next_send_s = now_s + RETRY_S
                if attempts == 3 and GCS_SYSID_PARAMS[0] in missing:
                    wanted.append(GCS_SYSID_PARAMS[1])  # firmware before ArduSub 4.7
                for msg in _requests(target, missing, seen.version is None):
                    link.send(msg)
            if seen.attitude is not None and now_s >= next_sync_s and link.has_peer:
                # The autopilot's present per its newest stamp, carried to now.
                next_sync_s = now_s + RETRY_S
                present_ms = seen.attitude[0] + (now_s - seen.attitude[1]) * 1000.0
                ts1 = time.monotonic_ns()
                seen.syncs[ts1] = (now_s, present_ms)
                link.send(mav.MAVLink_timesync_message(0, ts1))
            await asyncio.sleep(0.02)
    finally:
        await link.close()
    end_s = clock()
    since_s = listen_from_s if listen_from_s is not None else started_s
    return Observation(
        listen_s=round(end_s - since_s, 2) if listen_from_s is not None else timeout_s,
        heartbeat=seen.heartbeat,
        flight_sw_version=seen.version,
        params=dict(seen.params),
        streams={k: _stream(seen.arrivals_s.get(k, []), since_s, end_s) for k in STREAMS},
        frames=seen.frames,
        frames_signed=seen.signed,
        frames_verified=seen.verified,
        frames_refused=codec.refused,
        pilot_rc_us=seen.pilot_rc_us,
        daemon_mode=seen.daemon_mode,
        transport_ms=_median(seen.transport_ms),
        round_trip_ms=_median(seen.round_trip_ms),
        daemon_delays={k: v for k, v in seen.daemon_values.items() if k in DAEMON_DELAYS},
        position_age_ms=(
            float(statistics.median(seen.position_ages_ms)) if seen.position_ages_ms else None
        ),
    )
