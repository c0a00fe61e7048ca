"""What the page shows: the daemon as a ground tool sees it on the daemon's ground link.

`DaemonView` is pure: it takes the daemon's HEARTBEAT, NAMED_VALUE_FLOAT and STATUSTEXT
messages (and the time they arrived) and keeps the mode, the latest telemetry values, a
history of telemetry rounds for the plots, the last status summary and the operator
messages (the guard's and faults' STATUSTEXTs among them). Every change raises `version`.
A change of mode is taken from the daemon's "mode ..." STATUSTEXT, sent the moment the mode
changes, and from each HEARTBEAT's custom_mode.

`DaemonLink` is its asyncio shell: one MAVLink client link to the ground endpoint (signed
with the daemon's key when there is one, as the ground tools sign), a HEARTBEAT every second
so that the daemon counts it as a peer, and a status request now and then.
"""

from __future__ import annotations

import asyncio
import re
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.ground.protocol import (
    CMD_STATUS,
    GROUND_TOOL_IDS,
    TELEMETRY_NAMES,
    Mode,
    tool_signing,
)
from rov_companion.mavlink.link import MavlinkCodec, MavlinkLink, MavMessage, open_link

# The page's own component on the daemon's ground link (its commands and uploads use the
# ground tools' components, through the ground tools' code).
WEB_COMPONENT = mav.MAV_COMP_ID_USER1
HISTORY_ROUNDS = 900
MESSAGES_KEPT = 100
# A status summary is asked for this often, and soon after any other message.
STATUS_EVERY_S = 10.0
STATUS_AFTER_TEXT_S = 0.2
_MODE_TEXT = re.compile(r"^mode (idle|tracking|holding|stopping|identifying|manual): ")


def _severity_name(value: int) -> str:
    entry = mav.enums["MAV_SEVERITY"].get(value)
    return entry.name.removeprefix("MAV_SEVERITY_").lower() if entry is not None else str(value)


@dataclass
class _Texts:
    """MAVLink 2 STATUSTEXT chunks (same id, chunk_seq 0, 1, ...; a short chunk ends one)."""

    parts: dict[int, list[str]] = field(default_factory=dict)

    def add(self, msg: MavMessage) -> str | None:
        piece = str(msg.text)
        if int(msg.id) == 0:
            return piece
        parts = self.parts.setdefault(int(msg.id), [])
        if int(msg.chunk_seq) == len(parts):
            parts.append(piece)
        if len(piece) < 50:
            return "".join(self.parts.pop(int(msg.id)))
        return None


class DaemonView:
    """The daemon's state as its telemetry tells it (see module docstring)."""

    def __init__(self, daemon: tuple[int, int]) -> None:
        self.daemon = daemon
        self.version = 0
        self.mode = "unknown"
        self.mode_since_s: float | None = None
        self.last_heard_s: float | None = None
        self.values: dict[str, float] = {}
        self.status = ""
        self.rounds: deque[dict[str, float]] = deque(maxlen=HISTORY_ROUNDS)
        self.rounds_total = 0
        self.messages: deque[dict[str, Any]] = deque(maxlen=MESSAGES_KEPT)
        self.messages_total = 0
        self._round: dict[str, float] = {}
        self._round_ms: int | None = None
        self._texts = _Texts()
        self.want_status = True

    def handle(self, msg: MavMessage, now_s: float) -> None:
        """One message from the ground link; others than the daemon's are ignored."""
        if (msg.get_srcSystem(), msg.get_srcComponent()) != self.daemon:
            return
        self.last_heard_s = now_s
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            value = int(msg.custom_mode)
            self._set_mode(Mode(value).name.lower() if value < len(Mode) else "?", now_s)
        elif kind == "NAMED_VALUE_FLOAT":
            self._on_value(str(msg.name), float(msg.value), int(msg.time_boot_ms), now_s)
        elif kind == "STATUSTEXT":
            text = self._texts.add(msg)
            if text is not None:
                self._on_text(text, int(msg.severity), now_s)
        else:
            return
        self.version += 1

    def _set_mode(self, mode: str, now_s: float) -> None:
        if mode != self.mode:
            self.mode = mode
            self.mode_since_s = now_s

    def _on_value(self, name: str, value: float, round_ms: int, now_s: float) -> None:
        if self._round_ms is not None and round_ms != self._round_ms:
            self._close_round()
        self._round_ms = round_ms
        self._round.setdefault("t_s", now_s)
        self._round[name] = value
        self.values[name] = value
        if name == TELEMETRY_NAMES[-1]:
            self._close_round()

    def _close_round(self) -> None:
        if self._round:
            self.rounds.append(self._round)
            self.rounds_total += 1
        self._round = {}
        self._round_ms = None

    def _on_text(self, text: str, severity: int, now_s: float) -> None:
        if text.startswith("mode="):
            self.status = text
            return
        match = _MODE_TEXT.match(text)
        if match:
            self._set_mode(match.group(1), now_s)
        self.messages.append({"t_s": now_s, "severity": _severity_name(severity), "text": text})
        self.messages_total += 1
        self.want_status = True

    def snapshot(
        self, now_s: float, rounds_from: int = 0, messages_from: int = 0
    ) -> dict[str, Any]:
        """The state for the page, with the rounds and messages from these counts on."""
        new_rounds = max(0, min(self.rounds_total - rounds_from, len(self.rounds)))
        new_messages = max(0, min(self.messages_total - messages_from, len(self.messages)))
        return {
            "mode": self.mode,
            "mode_since_s": self.mode_since_s,
            "heard_age_s": None if self.last_heard_s is None else now_s - self.last_heard_s,
            "values": dict(self.values),
            "status": self.status,
            "rounds": list(self.rounds)[len(self.rounds) - new_rounds :],
            "rounds_total": self.rounds_total,
            "messages": list(self.messages)[len(self.messages) - new_messages :],
            "messages_total": self.messages_total,
        }


class DaemonLink:
    """`DaemonView` fed from a client link to the daemon's ground endpoint."""

    def __init__(
        self,
        endpoint: str,
        daemon: tuple[int, int],
        signing_key: bytes | None,
        on_change: Callable[[], None],
        clock: Callable[[], float],
    ) -> None:
        self.endpoint = endpoint
        self.view = DaemonView(daemon)
        self._key = signing_key
        self._on_change = on_change
        self._clock = clock
        self._link: MavlinkLink | None = None

    def _on_message(self, msg: MavMessage, rx_ns: int) -> None:
        before = self.view.version
        self.view.handle(msg, self._clock())
        if self.view.version != before:
            self._on_change()

    async def run(self) -> None:
        """Keep the link until cancelled: heartbeats, status requests, messages in."""
        codec = MavlinkCodec(GROUND_TOOL_IDS[0], WEB_COMPONENT, signing=tool_signing(self._key))
        self._link = await open_link(self.endpoint, codec, self._on_message)
        target = self.view.daemon
        next_heartbeat_s = next_status_s = 0.0
        try:
            while True:
                now_s = self._clock()
                if now_s >= next_heartbeat_s:
                    next_heartbeat_s = now_s + 1.0
                    self._link.send(
                        mav.MAVLink_heartbeat_message(
                            mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
                        )
                    )
                if self.view.want_status:
                    self.view.want_status = False
                    next_status_s = min(next_status_s, now_s + STATUS_AFTER_TEXT_S)
                if now_s >= next_status_s:
                    next_status_s = now_s + STATUS_EVERY_S
                    self._link.send(
                        mav.MAVLink_command_long_message(
                            *target, CMD_STATUS, 0, mav.MAVLINK_MSG_ID_STATUSTEXT, 0, 0, 0, 0, 0, 0
                        )
                    )
                await asyncio.sleep(0.05)
        finally:
            await self._link.close()
