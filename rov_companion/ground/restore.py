"""Giving ArduSub its motor functions back: `restore`, from the record the daemon keeps
(`rov_companion.mavlink.session_record`).

Before its set-up writes a thruster output's SERVOn_FUNCTION (ArduSub's Motor1..4, 33..36, to
an RC passthrough, RCIN11..14), the daemon writes what it read into a small JSON file
(`setup.record_file`, next to the service file). With the daemon stopped or crashed and the
outputs still in passthrough, the pilot has no horizontal thrust at all;
`rov-companion restore --connect EP` reads the record, and, only while the autopilot is
disarmed and no daemon is heard, writes each SERVOn_FUNCTION back (until the PARAM_VALUE echoes
it) and reboots the autopilot (the outputs take their roles at boot), then waits for it to
come back and reads the functions again. It refuses with the reason otherwise.
"""

from __future__ import annotations

import asyncio
import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.mavlink.link import MavlinkCodec, MavMessage, open_link
from rov_companion.mavlink.session_record import OutputsRecord, RestoreError

__all__ = ["OutputsRecord", "RestoreError", "restore"]

RESTORE_IDS = (255, mav.MAV_COMP_ID_MISSIONPLANNER)
RETRY_S = 0.5
ATTEMPTS = 6
DAEMON_QUIET_S = 2.0
REBOOT_WAIT_S = 20.0


class _Listener:
    """What the restore hears: the autopilot's heartbeats, its parameters, a daemon's beat."""

    def __init__(self, target: tuple[int, int], loop: asyncio.AbstractEventLoop) -> None:
        self.target = target
        self.loop = loop
        self.heartbeat: MavMessage | None = None
        self.heartbeat_s = -math.inf
        self.daemon_s = -math.inf
        self.params: dict[str, float] = {}
        self.acks: dict[int, int] = {}

    def __call__(self, msg: MavMessage, rx_ns: int) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        kind = msg.get_type()
        if kind == "HEARTBEAT" and int(msg.type) == mav.MAV_TYPE_ONBOARD_CONTROLLER:
            self.daemon_s = self.loop.time()
        if src != self.target:
            return
        if kind == "HEARTBEAT":
            self.heartbeat, self.heartbeat_s = msg, self.loop.time()
        elif kind == "PARAM_VALUE":
            self.params[str(msg.param_id)] = float(msg.param_value)
        elif kind == "COMMAND_ACK":
            self.acks[int(msg.command)] = int(msg.result)

    @property
    def armed(self) -> bool:
        hb = self.heartbeat
        return hb is not None and bool(int(hb.base_mode) & mav.MAV_MODE_FLAG_SAFETY_ARMED)


async def _until(pred: object, timeout_s: float, step_s: float = 0.05) -> bool:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while loop.time() < end:
        if pred():  # type: ignore[operator]
            return True
        await asyncio.sleep(step_s)
    return bool(pred())  # type: ignore[operator]


async def restore(endpoint: str, record: OutputsRecord, *, heartbeat_s: float = 5.0) -> list[str]:
    """Write the recorded functions back and reboot; the lines to print. RestoreError if not."""
    loop = asyncio.get_running_loop()
    heard = _Listener(record.target, loop)
    link = await open_link(endpoint, MavlinkCodec(*RESTORE_IDS), heard)
    lines: list[str] = []
    try:

        def beat() -> None:
            link.send(
                mav.MAVLink_heartbeat_message(
                    mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
                )
            )

        beat()
        if not await _until(lambda: heard.heartbeat is not None, heartbeat_s):
            raise RestoreError(f"no heartbeat from autopilot {record.target} at {endpoint}")
        # A daemon would set passthrough again at its next set-up: it must be stopped first.
        await asyncio.sleep(DAEMON_QUIET_S / 2)
        if loop.time() - heard.daemon_s < DAEMON_QUIET_S:
            raise RestoreError("a companion daemon is running: stop it first (rov-companion stop, "
                               "then systemctl stop), or it sets passthrough again")  # fmt: skip
        if heard.armed:
            raise RestoreError("the autopilot is armed: disarm it first (a reboot needs it)")
        for name, value in sorted(record.functions.items()):
            for _ in range(ATTEMPTS):
                link.send(
                    mav.MAVLink_param_set_message(
                        *record.target, name.encode(), float(value), mav.MAV_PARAM_TYPE_INT16
                    )
                )
                if await _until(lambda n=name, v=value: heard.params.get(n) == v, RETRY_S):
                    break
            else:
                raise RestoreError(f"could not set {name} = {value}: no echo from the autopilot")
            lines.append(f"{name} = {value}")
        if heard.armed:
            raise RestoreError("the autopilot was armed meanwhile: not rebooting")
        heard.heartbeat = None
        for _ in range(ATTEMPTS):
            beat()
            link.send(
                mav.MAVLink_command_long_message(
                    *record.target, mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0, 1, 0, 0, 0, 0, 0, 0
                )
            )
            cmd = mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
            if await _until(lambda c=cmd: c in heard.acks, RETRY_S):
                break
        result = heard.acks.get(mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)
        if result != mav.MAV_RESULT_ACCEPTED:
            raise RestoreError(f"reboot not accepted (COMMAND_ACK result {result})")
        lines.append("autopilot rebooting")
        await asyncio.sleep(1.0)
        heard.heartbeat, heard.params = None, {}

        def back() -> bool:
            beat()
            return heard.heartbeat is not None

        if not await _until(back, REBOOT_WAIT_S, 0.5):
            raise RestoreError("the autopilot did not come back from its reboot")
        wanted = record.functions
        for _ in range(ATTEMPTS):
            for name in wanted:
                link.send(mav.MAVLink_param_request_read_message(*record.target, name.encode(), -1))
            if await _until(lambda: all(heard.params.get(n) == v for n, v in wanted.items()),
                            RETRY_S):  # fmt: skip
                break
        else:
            raise RestoreError(f"after the reboot the functions read {heard.params}")
        lines.append("motor functions back: ArduSub's mixer drives the thrusters again")
        return lines
    finally:
        await link.close()
