"""`rov-companion identify --connect EP`: the ground tool's side of the identification mode.

It sends `identify` (CMD_IDENTIFY, see `rov_companion.ground.protocol`) to the daemon, again
while the
daemon answers "temporarily rejected" (the vehicle is being set up) for up to `ready_s`, then
listens, with a HEARTBEAT a second so the daemon keeps answering it, and prints the
programme's progress (its time, from the daemon's `traj_t`) and the daemon's texts about it.
The daemon's texts are the result (`rov_companion.daemon.identify_mode.FitReport`):
"identify fit: ..." (the values), "identify validation: surge S %, sway W %, yaw Y % of
held-out motion explained (needs N %)", then "identify accepted: held-out ...; wrote PATH"
(exit 0), "identify refused: ..." or any stop of the programme before its end (exit 1).
`RemoteResult` carries them parsed, for a caller (the commissioning) to act on.
"""

from __future__ import annotations

import asyncio
import re
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.ground.protocol import CMD_IDENTIFY, Mode, _tool_link, signing_hint
from rov_companion.mavlink.link import MavlinkLink, MavMessage

PROGRESS_EVERY_S = 10.0


@dataclass(frozen=True)
class RemoteResult:
    """The last word of the daemon on this identification, and whether it was accepted; from
    its texts (`rov_companion.daemon.identify_mode.FitReport`): the vehicle file written
    (`path`, "" unless accepted), the held-out share of the motion explained per axis
    (`validation`, "surge"/"sway"/"yaw" -> 0..1) and the fitted values by name (`fitted`)."""

    accepted: bool
    text: str
    path: str = ""
    validation: dict[str, float] = field(default_factory=dict)
    fitted: dict[str, float] = field(default_factory=dict)


_SHARE = re.compile(r"(surge|sway|yaw) (-?[\d.]+) %")
_VALUE = re.compile(r"(\w+) ([-\d.e+]+|nan|inf)\??(?:,|;|$)")


def parse_validation(text: str) -> dict[str, float]:
    """{"surge": 0.97, ...} from "... surge 97 %, sway 95 %, yaw 91 % ..." (the daemon's
    "identify validation:" and "identify accepted:" texts)."""
    return {axis: float(v) / 100.0 for axis, v in _SHARE.findall(text)}


def parse_fitted(text: str) -> dict[str, float]:
    """The values of an "identify fit: m_x 19.9, ...; residual 2.1 mm" text, by name."""
    body = text.split(": ", 1)[-1].split("; residual", 1)[0]
    return {k: float(v) for k, v in _VALUE.findall(body)}


def _verdict(text: str) -> RemoteResult | None:
    """The result a daemon's text gives, if it ends the identification."""
    if text.startswith("identify accepted:"):
        path = text.rsplit("wrote ", 1)[1] if "wrote " in text else ""
        return RemoteResult(True, text, path, parse_validation(text))
    if text.startswith("identify refused:"):
        return RemoteResult(False, text)
    if text.startswith("mode stopping:") and "identify: programme complete" not in text:
        return RemoteResult(False, f"the programme was stopped: {text.split(': ', 1)[1]}")
    return None


async def _command(
    link: MavlinkLink, inbox: asyncio.Queue[MavMessage], target: tuple[int, int], ready_s: float
) -> tuple[bool, str]:
    """Send `identify` until an accepting or final refusing COMMAND_ACK; (accepted, why)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + max(ready_s, 5.0)
    refusal = ""
    while loop.time() < end:
        link.send(mav.MAVLink_command_long_message(*target, CMD_IDENTIFY, 0, 0, 0, 0, 0, 0, 0, 0))
        resend_at = loop.time() + 1.0
        while loop.time() < resend_at:
            try:
                msg = await asyncio.wait_for(inbox.get(), resend_at - loop.time())
            except TimeoutError:
                break
            if msg.get_type() == "STATUSTEXT" and "refused: " in str(msg.text):
                refusal = str(msg.text).split("refused: ", 1)[1]
            if msg.get_type() != "COMMAND_ACK" or int(msg.command) != CMD_IDENTIFY:
                continue
            result = int(msg.result)
            if result in (mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_IN_PROGRESS):
                return True, "identify: accepted"
            if result != mav.MAV_RESULT_TEMPORARILY_REJECTED:
                entry = mav.enums["MAV_RESULT"].get(result)
                return False, f"identify: {entry.name if entry else result} ({refusal})"
            break  # not ready yet: send again after the pause
        await asyncio.sleep(max(0.0, resend_at - loop.time()))
    return False, f"identify: not accepted within {ready_s:g} s" + (
        f" ({refusal})" if refusal else ""
    )


async def identify_remote(
    endpoint: str,
    target: tuple[int, int] = (255, 191),
    *,
    ready_s: float = 30.0,
    timeout_s: float = 600.0,
    signing_key: bytes | None = None,
    say: Callable[[str], object] = print,
) -> RemoteResult:
    """Ask the daemon at `endpoint` to identify; the result (see the module docstring)."""
    show = say
    inbox: asyncio.Queue[MavMessage] = asyncio.Queue()
    link = await _tool_link(endpoint, inbox, signing_key)
    loop = asyncio.get_running_loop()
    try:
        heard = flying = False
        ok, text = await _command(link, inbox, target, ready_s)
        if not ok:
            return RemoteResult(False, text)
        show(text)
        end = loop.time() + timeout_s
        chunks: dict[int, str] = {}
        fitted: dict[str, float] = {}
        shares: dict[str, float] = {}
        next_beat = next_progress = 0.0
        while loop.time() < end:
            if loop.time() >= next_beat:
                next_beat = loop.time() + 1.0
                link.send(
                    mav.MAVLink_heartbeat_message(
                        mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
                    )
                )
            try:
                msg = await asyncio.wait_for(inbox.get(), 0.2)
            except TimeoutError:
                continue
            if (msg.get_srcSystem(), msg.get_srcComponent()) != target:
                continue
            heard = True
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                flying = int(msg.custom_mode) == Mode.IDENTIFYING
            if kind == "NAMED_VALUE_FLOAT" and msg.name == "traj_t" and flying:
                if loop.time() >= next_progress:
                    next_progress = loop.time() + PROGRESS_EVERY_S
                    show(f"identify: programme at {float(msg.value):.0f} s")
            if kind != "STATUSTEXT":
                continue
            key = int(msg.id)
            piece = str(msg.text)
            chunks[key] = (chunks.get(key, "") if key else "") + piece
            if key and len(piece) >= 50:
                continue  # more chunks follow
            whole = chunks.pop(key, piece)
            if whole.startswith(("identify", "mode ")):
                show(whole)
            if whole.startswith("identify fit: "):
                fitted |= parse_fitted(whole)
            if whole.startswith("identify validation: "):
                shares = parse_validation(whole)
            verdict = _verdict(whole)
            if verdict is not None:
                return replace(verdict, validation=verdict.validation or shares, fitted=fitted)
        why = "no result" if heard else f"no answer ({signing_hint(signing_key)})"
        return RemoteResult(False, f"identify: {why} within {timeout_s:g} s")
    finally:
        await link.close()
