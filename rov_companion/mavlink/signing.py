"""MAVLink 2 signing and sender checks: who may command the daemon, and proof that it is them.

The key is 32 bytes. A key file holds either the key as 64 hex digits or a passphrase, whose
SHA-256 digest is the key (as MAVProxy's ``signing setup PASSPHRASE`` derives it, so a ground
station set up with the same passphrase signs with the same key). ArduPilot stores the key
it is given with SETUP_SIGNING; an all-zero key means "signing off" there and is refused here.

A signed frame ends with a 13-byte block: the sender's link id, a 48-bit timestamp (10 us
units since 2015-01-01 00:00 UTC) and the first 6 bytes of SHA-256(key + the frame up to
them). A receiver keeps the last timestamp of every stream (link id, system id, component
id) and refuses a frame whose timestamp is not newer: a recorded frame played back is
refused. A stream it has not seen yet is accepted when its timestamp is at most a minute
behind the receiver's own, so a recording older than that is refused after a restart too.

pymavlink's codec does the signing and the timestamp rules (`SigningMavlink` subclasses it).
What it adds: the signature is checked before the timestamp is recorded (pymavlink records
first, so one forged frame with a far-future timestamp would lock a genuine sender out for
good); a frame with a bad signature or an old timestamp is refused even on a link that
accepts unsigned frames (pymavlink would hand it on as unsigned); outgoing timestamps follow
the wall clock (pymavlink adds one per frame, so after an hour a fresh receiver would find
the stream more than a minute old and refuse it); and each refusal is recorded with its
reason and sender.

`SenderPolicy` is the check on what a link let through: commands and uploads are accepted
only from the configured ground system ids, and with a key only when signed with it.
`RefusalReport` counts refusals and words them for the operator at a limited rate.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import math
import stat
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.dialects.v20.ardupilotmega import MAVLink_message as MavMessage

KEY_BYTES = 32
# 2015-01-01 00:00:00 UTC as a Unix time [s]: the signing timestamp's epoch.
SIGNING_EPOCH_S = 1_420_070_400
TIMESTAMP_UNITS_PER_S = 100_000
# The signature proper: the last bytes of the 13-byte signature block.
SIGNATURE_BYTES = 6
# A key file is a key or a passphrase: anything longer is the wrong file.
MAX_KEY_FILE_BYTES = 4096

WallClock = Callable[[], float]
# (link id, system id, component id) -> last accepted timestamp; shared by the links of one
# process so that a frame accepted on one link cannot be replayed on another.
StreamTable = dict[tuple[int, int, int], int]

__all__ = [
    "KEY_BYTES",
    "LinkSigning",
    "Refusal",
    "RefusalReport",
    "RefusedFrame",
    "SenderPolicy",
    "SigningKeyError",
    "SigningMavlink",
    "StreamTable",
    "WallClock",
    "key_from_text",
    "load_key",
    "signing_timestamp",
]


class SigningKeyError(ValueError):
    """A key file that cannot be used; the message says why in one line."""


def key_from_text(text: str) -> bytes:
    """The key a key file's text stands for: 64 hex digits, or SHA-256 of a passphrase.

    Surrounding white space (the file's final newline) is not part of either.
    """
    body = text.strip()
    if not body:
        raise SigningKeyError("empty: expected 64 hex digits or a passphrase")
    if len(body) == 2 * KEY_BYTES and all(c in "0123456789abcdefABCDEF" for c in body):
        key = bytes.fromhex(body)
    else:
        key = hashlib.sha256(body.encode("utf-8")).digest()
    if key == bytes(KEY_BYTES):
        raise SigningKeyError("an all-zero key turns signing off in ArduPilot")
    return key


def load_key(path: Path) -> bytes:
    """The key in `path` (see `key_from_text`); the file must be readable by its owner only."""
    try:
        info = path.stat()
        if not stat.S_ISREG(info.st_mode):
            raise SigningKeyError(f"{path}: not a regular file")
        if info.st_mode & 0o077:
            raise SigningKeyError(
                f"{path}: readable or writable by others (mode {stat.S_IMODE(info.st_mode):o}); "
                "chmod 600 it"
            )
        if info.st_size > MAX_KEY_FILE_BYTES:
            raise SigningKeyError(f"{path}: {info.st_size} bytes, a key file is at most 4 kB")
        data = path.read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except ValueError as exc:
        # A path with a NUL byte in it.
        raise SigningKeyError(f"{path!r}: {exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SigningKeyError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    try:
        return key_from_text(text)
    except SigningKeyError as exc:
        raise SigningKeyError(f"{path}: {exc}") from None


def signing_timestamp(wall_s: float) -> int:
    """The signing timestamp [10 us since 2015-01-01 UTC] of a Unix time [s]."""
    if not math.isfinite(wall_s):
        return 0
    return max(0, int((wall_s - SIGNING_EPOCH_S) * TIMESTAMP_UNITS_PER_S))


@dataclass(frozen=True)
class LinkSigning:
    """How one link signs and checks: the key, this end's link id, and whether a frame
    without a signature is refused (otherwise it passes on as unsigned)."""

    key: bytes = field(repr=False)
    link_id: int
    require_signed: bool

    def __post_init__(self) -> None:
        if len(self.key) != KEY_BYTES:
            raise ValueError(f"a signing key is {KEY_BYTES} bytes, got {len(self.key)}")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"link_id {self.link_id} not in 0..255")


class Refusal(enum.Enum):
    """Why a frame or message was refused."""

    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAY = "replay"
    SENDER = "sender"

    @property
    def text(self) -> str:
        return _REFUSAL_TEXT[self]


_REFUSAL_TEXT = {
    Refusal.UNSIGNED: "not signed",
    Refusal.BAD_SIGNATURE: "bad signature (another key?)",
    Refusal.REPLAY: "replayed (timestamp not newer than the stream's, or over a minute old)",
    Refusal.SENDER: "system id not allowed",
}


@dataclass(frozen=True)
class RefusedFrame:
    """A frame or message refused by the signing or sender checks, and who sent it."""

    reason: Refusal
    src_system: int
    src_component: int
    msg_id: int

    @property
    def msg_name(self) -> str:
        cls = mavlink2.mavlink_map.get(self.msg_id)
        return str(cls.msgname) if cls is not None else f"message {self.msg_id}"

    @classmethod
    def of_message(cls, msg: MavMessage, reason: Refusal) -> RefusedFrame:
        return cls(
            reason, int(msg.get_srcSystem()), int(msg.get_srcComponent()), int(msg.get_msgId())
        )

    @classmethod
    def of_frame(cls, frame: bytes | bytearray, reason: Refusal) -> RefusedFrame:
        """From the header of a whole MAVLink 2 or MAVLink 1 frame."""
        if frame[0] == mavlink2.PROTOCOL_MARKER_V2:
            return cls(reason, frame[5], frame[6], frame[7] | frame[8] << 8 | frame[9] << 16)
        return cls(reason, frame[3], frame[4], frame[5])


class SigningMavlink(mavlink2.MAVLink):  # type: ignore[misc]  # pymavlink has no py.typed
    """pymavlink's MAVLink 2 codec with signing on (see the module docstring).

    Signs every frame it packs with `signing`'s key and link id. Of the frames it decodes,
    a signed one passes only with a good signature and a newer timestamp; an unsigned one
    only when the link does not require signing (`MAVLink_message.get_signed()` then says
    False). Refused frames come out of `parse_buffer` as BAD_DATA; what they were is kept
    for `take_refused`.
    """

    def __init__(
        self,
        source_system: int,
        source_component: int,
        signing: LinkSigning,
        streams: StreamTable,
        wall_clock: WallClock,
    ) -> None:
        super().__init__(None, srcSystem=source_system, srcComponent=source_component)
        self._wall_clock = wall_clock
        self._require = signing.require_signed
        self._frame = bytearray()
        self._failed: Refusal | None = None
        self._refused: list[RefusedFrame] = []
        s = self.signing
        s.secret_key = signing.key
        s.link_id = signing.link_id
        s.sign_outgoing = True
        s.allow_unsigned_callback = self._allow_unsigned
        s.stream_timestamps = streams
        s.timestamp = signing_timestamp(wall_clock())

    def take_refused(self) -> list[RefusedFrame]:
        """The frames refused since the last call, oldest first."""
        refused, self._refused = self._refused, []
        return refused

    def sync_clock(self) -> None:
        """Bring the outgoing timestamp up to the wall clock (never back); before packing."""
        s = self.signing
        s.timestamp = max(s.timestamp, signing_timestamp(self._wall_clock()))

    def decode(self, msgbuf: bytearray) -> MavMessage:
        self._frame = msgbuf
        self._failed = None
        return super().decode(msgbuf)

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key: bytes = self.signing.secret_key
        body = bytes(msgbuf[:-SIGNATURE_BYTES])
        expected = hashlib.sha256(key + body).digest()[:SIGNATURE_BYTES]
        if not hmac.compare_digest(expected, bytes(msgbuf[-SIGNATURE_BYTES:])):
            self._failed = Refusal.BAD_SIGNATURE
            return False
        # Genuine: now pymavlink's timestamp rules (and its record of the stream).
        if not super().check_signature(msgbuf, srcSystem, srcComponent):
            self._failed = Refusal.REPLAY
            return False
        return True

    def _allow_unsigned(self, mav: mavlink2.MAVLink, msg_id: int) -> bool:
        # pymavlink asks here for unsigned frames and for signed ones that failed the check.
        failed, self._failed = self._failed, None
        if failed is None and not self._require:
            return True
        self._refused.append(RefusedFrame.of_frame(self._frame, failed or Refusal.UNSIGNED))
        return False


# -- what the daemon accepts from ground tools --------------------------------------------


@dataclass(frozen=True)
class SenderPolicy:
    """Who may command the daemon and upload to it: system ids, and a signature with a key.

    `require_signature` is on when the daemon has a key: a message its link passed on
    unsigned (a link that does not require signing) is then refused as a command.
    """

    allowed_system_ids: frozenset[int]
    require_signature: bool

    def check(self, msg: MavMessage) -> Refusal | None:
        """None if `msg` (a command or mission message for the daemon) may act."""
        if int(msg.get_srcSystem()) not in self.allowed_system_ids:
            return Refusal.SENDER
        if self.require_signature and not msg.get_signed():
            return Refusal.UNSIGNED
        return None


class RefusalReport:
    """Counts refusals and words them for the operator, at most once per `period_s` [s].

    The first refusal is reported at once; later ones are summed and reported when the
    period has passed (`record` or `poll` returns the line), so a flood of refused frames
    costs one STATUSTEXT per period.
    """

    def __init__(self, period_s: float) -> None:
        if not period_s > 0:
            raise ValueError("period_s must be > 0")
        self._period_s = period_s
        self.totals: dict[Refusal, int] = dict.fromkeys(Refusal, 0)
        self._pending: dict[Refusal, int] = dict.fromkeys(Refusal, 0)
        self._last: tuple[RefusedFrame, str] | None = None
        self._next_report_s = -math.inf
        self._last_report_s = 0.0

    @property
    def total(self) -> int:
        return sum(self.totals.values())

    def record(self, refused: RefusedFrame, link: str, now_s: float) -> str | None:
        """Count one refusal on `link`; the line to report, if one is due."""
        self.totals[refused.reason] += 1
        self._pending[refused.reason] += 1
        self._last = (refused, link)
        return self.poll(now_s)

    def poll(self, now_s: float) -> str | None:
        """The summary of refusals not yet reported, once the period has passed."""
        pending = sum(self._pending.values())
        if pending == 0 or now_s < self._next_report_s or self._last is None:
            return None
        first = self._next_report_s == -math.inf
        refused, link = self._last
        last = (
            f"{refused.msg_name} from {refused.src_system}/{refused.src_component} "
            f"on the {link} link: {refused.reason.text}"
        )
        if pending == 1:
            text = f"refused {last}"
        else:
            counts = ", ".join(
                f"{n} {reason.value.replace('_', ' ')}"
                for reason, n in self._pending.items()
                if n > 0
            )
            since = "" if first else f" in {now_s - self._last_report_s:.0f} s"
            text = f"refused {pending} messages{since} ({counts}); last {last}"
        self._pending = dict.fromkeys(Refusal, 0)
        self._last_report_s = now_s
        self._next_report_s = now_s + self._period_s
        return text
