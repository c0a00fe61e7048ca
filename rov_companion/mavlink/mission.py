"""Trajectory upload over MAVLink's mission protocol: the encoding and both state machines.

A trajectory travels as timed points, one MISSION_ITEM_INT each, mission_type
MAV_MISSION_TYPE_MISSION, addressed to the daemon's own component (never the autopilot's):

    frame         MAV_FRAME_LOCAL_NED (1): the vehicle's local NED frame
    command       MAV_CMD_NAV_WAYPOINT (16)
    x, y          north, east [m] * 1e4, int32 (0.1 mm steps, +-214 km)
    z             0 (depth is not part of the horizontal reference)
    param1        time since the first point [s], float32 (61 us steps at 1000 s)
    param2        on item k, character k of the trajectory name as its ASCII code; 0 after it
    param3        0
    param4        yaw [deg], float32, unwrapped (consecutive items may leave +-180)
    current 0, autocontinue 1

The receiver rebuilds a `SampledTrajectory` from the points, so the sender checks the very
points the receiver will see (`quantized`). The handshake is the standard one:

    sender: MISSION_COUNT(n)  ->  receiver: MISSION_REQUEST_INT(0)  ->  sender: MISSION_ITEM_INT(0)
    ... -> receiver: MISSION_REQUEST_INT(n-1) -> sender: MISSION_ITEM_INT(n-1)
    -> receiver: MISSION_ACK(MAV_MISSION_ACCEPTED or an error)

Both sides re-send their last message after `timeout_s` without an answer, up to
`max_retries` times in a row. The receiver ignores duplicate items (it re-requests only on its
own time-out, so losses never multiply the traffic) and answers a repeated last item with its
final ACK again, in case that ACK was lost. An error ACK comes with a STATUSTEXT (severity
ERROR) that says why, in one line.

Both classes are pure: they take decoded pymavlink messages and return the messages to send;
time comes from an injected monotonic clock [s] and advances only through `handle` / `poll`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.dialects.v20.ardupilotmega import MAVLink_message as Message

from rov_companion.trajectory.base import FloatArray
from rov_companion.trajectory.sampled import SampledTrajectory
from rov_companion.trajectory.validate import TrajectoryError

Clock = Callable[[], float]
Validator = Callable[[SampledTrajectory], None]

MISSION_TYPE = mavlink2.MAV_MISSION_TYPE_MISSION
FRAME = mavlink2.MAV_FRAME_LOCAL_NED
COMMAND = mavlink2.MAV_CMD_NAV_WAYPOINT
XY_SCALE = 1e4
NAME_MAX_CHARS = 32
MAX_POINTS = 65535  # MISSION_COUNT.count and seq are uint16
_INT32_MAX = 2**31 - 1
_TEXT_CHUNK = 50
_TEXT_MAX = 200

ACCEPTED = mavlink2.MAV_MISSION_ACCEPTED
ERROR = mavlink2.MAV_MISSION_ERROR
UNSUPPORTED_FRAME = mavlink2.MAV_MISSION_UNSUPPORTED_FRAME
UNSUPPORTED = mavlink2.MAV_MISSION_UNSUPPORTED
NO_SPACE = mavlink2.MAV_MISSION_NO_SPACE
INVALID = mavlink2.MAV_MISSION_INVALID
INVALID_PARAM1 = mavlink2.MAV_MISSION_INVALID_PARAM1
INVALID_PARAM2 = mavlink2.MAV_MISSION_INVALID_PARAM2
INVALID_PARAM4 = mavlink2.MAV_MISSION_INVALID_PARAM4
DENIED = mavlink2.MAV_MISSION_DENIED
CANCELLED = mavlink2.MAV_MISSION_OPERATION_CANCELLED


def result_name(result: int) -> str:
    """MAV_MISSION_RESULT name of a code, e.g. 'MAV_MISSION_INVALID'."""
    entry = mavlink2.enums["MAV_MISSION_RESULT"].get(result)
    return str(entry.name) if entry is not None else f"MAV_MISSION_RESULT {result}"


# ---------------------------------------------------------------- encoding


@dataclass(frozen=True)
class TimedPoint:
    """One point of a trajectory: time since the first point [s], NED position [m], yaw [rad]."""

    time_s: float
    x_m: float
    y_m: float
    yaw_rad: float


class ItemError(Exception):
    """A MISSION_ITEM_INT that is not a timed point: the ACK code to answer and why."""

    def __init__(self, result: int, detail: str) -> None:
        super().__init__(detail)
        self.result = result
        self.detail = detail


def _f32(value: float) -> float:
    """`value` rounded to float32 as the frame carries it (inf when out of range)."""
    with np.errstate(over="ignore"):
        return float(np.float32(value))


def points_from_arrays(time_s: FloatArray, eta: FloatArray) -> tuple[TimedPoint, ...]:
    """Timed points from times [s] and poses [x_m, y_m, yaw_rad] (N x 3), times from 0."""
    t0 = float(time_s[0])
    return tuple(
        TimedPoint(float(t) - t0, float(p[0]), float(p[1]), float(p[2]))
        for t, p in zip(time_s, eta, strict=True)
    )


def clean_name(name: str) -> str:
    """The name as it travels: printable ASCII (others become '_'), at most NAME_MAX_CHARS."""
    return "".join(c if " " <= c <= "~" else "_" for c in name)[:NAME_MAX_CHARS]


def encode_item(
    seq: int, point: TimedPoint, name: str, target_system: int, target_component: int
) -> Message:
    """MISSION_ITEM_INT number `seq` carrying `point` (and character `seq` of `name`)."""
    x = round(point.x_m * XY_SCALE)
    y = round(point.y_m * XY_SCALE)
    if abs(x) > _INT32_MAX or abs(y) > _INT32_MAX:
        raise TrajectoryError(f"point {seq}: position beyond +-214 km cannot be encoded")
    time_f32 = _f32(point.time_s)
    yaw_f32 = _f32(math.degrees(point.yaw_rad))
    if not (math.isfinite(time_f32) and math.isfinite(yaw_f32)):
        raise TrajectoryError(f"point {seq}: time or yaw cannot be encoded as float32")
    cleaned = clean_name(name)
    char = float(ord(cleaned[seq])) if seq < len(cleaned) else 0.0
    return mavlink2.MAVLink_mission_item_int_message(
        target_system, target_component, seq, FRAME, COMMAND, 0, 1,
        time_f32, char, 0.0, yaw_f32, x, y, 0.0, MISSION_TYPE,
    )  # fmt: skip


def decode_item(msg: Message) -> tuple[TimedPoint, str]:
    """The point in a MISSION_ITEM_INT and its name character ('' past the name's end).

    Raises ItemError with the MAV_MISSION_RESULT code that names the bad field.
    """
    if msg.frame != FRAME:
        raise ItemError(UNSUPPORTED_FRAME, f"item {msg.seq}: frame {msg.frame}, expected {FRAME}")
    if msg.command != COMMAND:
        raise ItemError(UNSUPPORTED, f"item {msg.seq}: command {msg.command}, expected {COMMAND}")
    if not math.isfinite(msg.param1):
        raise ItemError(INVALID_PARAM1, f"item {msg.seq}: time is not finite")
    if not math.isfinite(msg.param4):
        raise ItemError(INVALID_PARAM4, f"item {msg.seq}: yaw is not finite")
    code = msg.param2
    if code == 0.0:
        char = ""
    elif code == int(code) and 32 <= code <= 126:
        char = chr(int(code))
    else:
        raise ItemError(INVALID_PARAM2, f"item {msg.seq}: name character {code!r}")
    point = TimedPoint(
        time_s=float(msg.param1),
        x_m=msg.x / XY_SCALE,
        y_m=msg.y / XY_SCALE,
        yaw_rad=math.radians(msg.param4),
    )
    return point, char


def quantized(points: Sequence[TimedPoint]) -> tuple[TimedPoint, ...]:
    """The points exactly as a receiver decodes them (float32 time and yaw, 0.1 mm x / y)."""
    return tuple(decode_item(encode_item(k, p, "", 0, 0))[0] for k, p in enumerate(points))


def trajectory_from_points(name: str, points: Sequence[TimedPoint]) -> SampledTrajectory:
    """The SampledTrajectory both ends build from timed points."""
    times = np.array([p.time_s for p in points], dtype=float)
    eta = np.array([[p.x_m, p.y_m, p.yaw_rad] for p in points], dtype=float).reshape(-1, 3)
    return SampledTrajectory.from_points(name, times, eta)


def status_texts(text: str, chunk_id: int) -> list[Message]:
    """STATUSTEXT (severity ERROR) chunks of `text`: MAVLink 2 `id` / `chunk_seq` framing.

    A chunk shorter than 50 characters ends the text; a text that fills its last chunk gets
    an empty one after it, so that a reader knows it has ended.
    """
    data = text.encode("ascii", errors="replace")[:_TEXT_MAX]
    chunks = [data[i : i + _TEXT_CHUNK] for i in range(0, len(data), _TEXT_CHUNK)] or [b""]
    if len(chunks[-1]) == _TEXT_CHUNK:
        chunks.append(b"")
    single = len(chunks) == 1
    return [
        mavlink2.MAVLink_statustext_message(
            mavlink2.MAV_SEVERITY_ERROR, chunk, 0 if single else chunk_id, seq
        )
        for seq, chunk in enumerate(chunks)
    ]


def _ack(target: tuple[int, int], result: int, mission_type: int = MISSION_TYPE) -> Message:
    return mavlink2.MAVLink_mission_ack_message(target[0], target[1], result, mission_type)


def _addressed_to(msg: Message, system: int, component: int) -> bool:
    return bool(msg.target_system == system and msg.target_component == component)


def _source(msg: Message) -> tuple[int, int]:
    return int(msg.get_srcSystem()), int(msg.get_srcComponent())


# ---------------------------------------------------------------- sender


class SendState(Enum):
    IDLE = "idle"
    SENDING = "sending"
    ACCEPTED = "accepted"
    FAILED = "failed"


@dataclass(frozen=True)
class SendOutcome:
    """How an upload ended: `result` is the MAV_MISSION_RESULT received (or CANCELLED on a
    time-out), `detail` one line for the user (the receiver's STATUSTEXT when it sent one)."""

    accepted: bool
    result: int
    detail: str


class MissionSender:
    """Uploads timed points to one component: MISSION_COUNT, then items on request.

    `start()` returns the MISSION_COUNT; feed every received message to `handle` and call
    `poll` regularly (at least every `timeout_s / 4`); send whatever they return. The upload
    is over when `outcome` is set.
    """

    def __init__(
        self,
        points: Sequence[TimedPoint],
        name: str,
        *,
        own_system: int,
        own_component: int,
        target_system: int,
        target_component: int,
        clock: Clock,
        timeout_s: float = 0.5,
        max_retries: int = 5,
    ) -> None:
        if not 2 <= len(points) <= MAX_POINTS:
            raise TrajectoryError(f"{len(points)} points: an upload carries 2 to {MAX_POINTS}")
        self._points = tuple(points)
        self.name = clean_name(name)
        self._own = (own_system, own_component)
        self._target = (target_system, target_component)
        self._clock = clock
        self._timeout_s = timeout_s
        self._max_retries = max_retries
        self.state = SendState.IDLE
        self.outcome: SendOutcome | None = None
        self.retransmissions = 0
        self._highest_requested = -1
        self._retries = 0
        self._last: Message | None = None
        self._deadline_s: float | None = None
        self._texts: list[str] = []

    @property
    def count(self) -> int:
        return len(self._points)

    @property
    def items_delivered(self) -> int:
        """Items the receiver has confirmed by asking for a later one (or by its ACK)."""
        if self.state is SendState.ACCEPTED:
            return self.count
        return max(self._highest_requested, 0)

    @property
    def deadline_s(self) -> float | None:
        """Clock time at which `poll` next has something to do (None when not sending)."""
        return self._deadline_s if self.state is SendState.SENDING else None

    def start(self) -> list[Message]:
        self.state = SendState.SENDING
        count = mavlink2.MAVLink_mission_count_message(
            self._target[0], self._target[1], self.count, MISSION_TYPE
        )
        return [self._send(count)]

    def _send(self, msg: Message) -> Message:
        self._last = msg
        self._deadline_s = self._clock() + self._timeout_s
        return msg

    def _finish(self, outcome: SendOutcome) -> None:
        self.outcome = outcome
        self.state = SendState.ACCEPTED if outcome.accepted else SendState.FAILED
        self._deadline_s = None

    def handle(self, msg: Message) -> list[Message]:
        if self.state is not SendState.SENDING or _source(msg) != self._target:
            return []
        kind = msg.get_type()
        if kind == "STATUSTEXT":
            if msg.severity <= mavlink2.MAV_SEVERITY_ERROR:
                self._texts.append(str(msg.text))
            return []
        if kind not in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"):
            return []
        if not _addressed_to(msg, *self._own) or msg.mission_type != MISSION_TYPE:
            return []
        if kind == "MISSION_ACK":
            self._on_ack(int(msg.type))
            return []
        seq = int(msg.seq)
        if not 0 <= seq < self.count:
            return []
        if seq > self._highest_requested:
            self._highest_requested = seq
            self._retries = 0
        else:
            self.retransmissions += 1
        item = encode_item(seq, self._points[seq], self.name, *self._target)
        return [self._send(item)]

    def _on_ack(self, result: int) -> None:
        text = "".join(self._texts).strip()
        if result == ACCEPTED and self._highest_requested == self.count - 1:
            self._finish(SendOutcome(True, result, text or "accepted"))
        elif result == ACCEPTED:
            self._finish(SendOutcome(False, ERROR, "accepted before every item was sent"))
        else:
            self._finish(SendOutcome(False, result, text or result_name(result)))

    def poll(self) -> list[Message]:
        if self.state is not SendState.SENDING or self._deadline_s is None:
            return []
        if self._clock() < self._deadline_s or self._last is None:
            return []
        if self._retries >= self._max_retries:
            waiting = "MISSION_REQUEST_INT(0)" if self._highest_requested < 0 else "an answer"
            self._finish(
                SendOutcome(
                    False,
                    CANCELLED,
                    f"no {waiting} from {self._target[0]}/{self._target[1]} after "
                    f"{self._max_retries} retries of {self._timeout_s:g} s",
                )
            )
            return [_ack(self._target, CANCELLED)]
        self._retries += 1
        self.retransmissions += 1
        return [self._send(self._last)]


# ---------------------------------------------------------------- receiver


@dataclass(frozen=True)
class ReceiveResult:
    """How the last upload to a receiver ended (for logs and status)."""

    peer: tuple[int, int]
    accepted: bool
    result: int
    detail: str
    points: int


class _Transfer:
    """An upload in progress: who sends, how many items, what has arrived."""

    def __init__(self, peer: tuple[int, int], count: int) -> None:
        self.peer = peer
        self.count = count
        self.points: list[TimedPoint] = []
        self.name_chars: list[str] = []
        self.name_ended = False
        self.retries = 0
        self.deadline_s = 0.0


class MissionReceiver:
    """Receives trajectory uploads addressed to (`own_system`, `own_component`).

    Feed it every decoded message (`handle`) and call `poll` regularly; send what they
    return, framed with this component's ids. A complete upload becomes a SampledTrajectory
    that `validator` checks (raise TrajectoryError to refuse); only an accepted one is offered
    by `take_completed`, and the receiver never changes anything else: an upload that fails in
    any way leaves the running trajectory alone and ends with an error ACK.
    """

    def __init__(
        self,
        own_system: int,
        own_component: int,
        clock: Clock,
        validator: Validator,
        *,
        timeout_s: float = 0.25,
        max_retries: int = 8,
        max_points: int = MAX_POINTS,
    ) -> None:
        self._own = (own_system, own_component)
        self._clock = clock
        self._validator = validator
        self._timeout_s = timeout_s
        self._max_retries = max_retries
        self._max_points = min(max_points, MAX_POINTS)
        self._transfer: _Transfer | None = None
        self._completed: SampledTrajectory | None = None
        # The last upload's closing replies, re-sent if its sender repeats an item (lost ACK).
        self._final: tuple[tuple[int, int], list[Message]] | None = None
        self._text_id = 0
        self.last_result: ReceiveResult | None = None

    @property
    def progress(self) -> tuple[int, int] | None:
        """(items received, items announced) while an upload is in progress."""
        t = self._transfer
        return (len(t.points), t.count) if t is not None else None

    def take_completed(self) -> SampledTrajectory | None:
        """The last accepted trajectory, once; None if there is no new one."""
        done, self._completed = self._completed, None
        return done

    def handle(self, msg: Message) -> list[Message]:
        kind = msg.get_type()
        if kind not in (
            "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK",
            "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL",
        ):  # fmt: skip
            return []
        if not _addressed_to(msg, *self._own):
            return []
        peer = _source(msg)
        if msg.mission_type != MISSION_TYPE:
            if kind in ("MISSION_COUNT", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL"):
                return [_ack(peer, UNSUPPORTED, int(msg.mission_type))]
            return []
        if kind == "MISSION_COUNT":
            return self._on_count(peer, int(msg.count))
        if kind == "MISSION_ITEM_INT":
            return self._on_item(peer, msg)
        if kind == "MISSION_ACK":
            if self._transfer is not None and self._transfer.peer == peer:
                self._end(peer, False, CANCELLED, "cancelled by the sender")
            return []
        if kind == "MISSION_ITEM":
            if self._transfer is not None and self._transfer.peer == peer:
                return self._fail(UNSUPPORTED, "send MISSION_ITEM_INT, not MISSION_ITEM")
            return []
        return self._reply_error(peer, UNSUPPORTED, "trajectory download and clear not supported")

    def _on_count(self, peer: tuple[int, int], count: int) -> list[Message]:
        if self._transfer is not None and self._transfer.peer != peer:
            return self._reply_error(peer, DENIED, "busy with another upload")
        if count < 2:
            return self._reply_error(peer, INVALID, f"{count} points: a trajectory needs 2 or more")
        if count > self._max_points:
            return self._reply_error(peer, NO_SPACE, f"{count} points: at most {self._max_points}")
        # A repeated COUNT from the same peer restarts its upload (its first request was lost,
        # or the sender started over).
        self._transfer = _Transfer(peer, count)
        self._final = None
        return [self._request()]

    def _request(self) -> Message:
        t = self._transfer
        if t is None:
            raise RuntimeError("no upload in progress")
        t.deadline_s = self._clock() + self._timeout_s
        return mavlink2.MAVLink_mission_request_int_message(
            t.peer[0], t.peer[1], len(t.points), MISSION_TYPE
        )

    def _on_item(self, peer: tuple[int, int], msg: Message) -> list[Message]:
        t = self._transfer
        if t is None or t.peer != peer:
            if self._final is not None and self._final[0] == peer:
                return list(self._final[1])
            return []
        if int(msg.seq) != len(t.points):
            return []
        try:
            point, char = decode_item(msg)
        except ItemError as exc:
            return self._fail(exc.result, exc.detail)
        if t.points and point.time_s <= t.points[-1].time_s:
            return self._fail(
                INVALID_PARAM1,
                f"item {msg.seq}: time {point.time_s:g} s does not increase "
                f"(previous {t.points[-1].time_s:g} s)",
            )
        t.points.append(point)
        if char and not t.name_ended:
            t.name_chars.append(char)
        else:
            t.name_ended = True
        t.retries = 0
        if len(t.points) < t.count:
            return [self._request()]
        return self._complete(t)

    def _complete(self, t: _Transfer) -> list[Message]:
        name = "".join(t.name_chars) or "upload"
        try:
            trajectory = trajectory_from_points(name, t.points)
            self._validator(trajectory)
        except TrajectoryError as exc:
            return self._fail(INVALID, f"{name} rejected: {exc}")
        self._completed = trajectory
        replies = [_ack(t.peer, ACCEPTED)]
        self._end(t.peer, True, ACCEPTED, f"{name}: {t.count} points, {trajectory.duration_s:g} s")
        self._final = (t.peer, replies)
        return list(replies)

    def _fail(self, result: int, detail: str) -> list[Message]:
        t = self._transfer
        if t is None:
            raise RuntimeError("no upload in progress")
        replies = self._reply_error(t.peer, result, detail)
        self._final = (t.peer, replies)
        self._end(t.peer, False, result, detail)
        return list(replies)

    def _reply_error(self, peer: tuple[int, int], result: int, detail: str) -> list[Message]:
        self._text_id = self._text_id % 65535 + 1
        return [*status_texts(detail, self._text_id), _ack(peer, result)]

    def _end(self, peer: tuple[int, int], accepted: bool, result: int, detail: str) -> None:
        points = len(self._transfer.points) if self._transfer is not None else 0
        self.last_result = ReceiveResult(peer, accepted, result, detail, points)
        self._transfer = None

    def poll(self) -> list[Message]:
        t = self._transfer
        if t is None or self._clock() < t.deadline_s:
            return []
        if t.retries >= self._max_retries:
            return self._fail(CANCELLED, f"timed out waiting for item {len(t.points)} of {t.count}")
        t.retries += 1
        return [self._request()]
