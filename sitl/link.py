"""MAVLink 2 framing of the simulated vehicle's link, with ArduPilot's signing rules.

Pure: datagrams in, decoded messages out; messages in, frames out. No sockets, no clock.
pymavlink's generated codec does the framing; this module adds what ArduPilot
(GCS_Signing.cpp and the MAVLink C library) does about signing:

- No key loaded: every well-formed frame is accepted, signed or not, and nothing sent is
  signed.
- A key loaded (by SETUP_SIGNING, or stored at power-on): every frame sent is signed. A frame
  received is accepted when its signature is right and its timestamp is newer than the last
  one accepted on its stream (link id, system id, component id); a stream not seen before is
  accepted when its timestamp is at most one minute behind the vehicle's. Unsigned frames
  (MAVLink 1 included) and wrongly signed ones are refused, except RADIO_STATUS and RADIO
  (radios do not sign). ArduPilot accepts everything on its channel 0 (the USB port, SERIAL0)
  while still signing what it sends there; `require=False` makes the link behave so.
- Loading a key sets the vehicle's timestamp to the key's plus one minute (ArduPilot's guard
  against replays after a reboot). The timestamp grows by one per frame sent and follows the
  newest timestamp accepted.
- At most 16 streams (the C library's MAVLINK_MAX_SIGNING_STREAMS); more are refused.
- The signature is checked before the timestamp, as the C library does, so a forged frame
  cannot move a stream's timestamp. (pymavlink's own check records the timestamp first; it
  is replaced here.)

Timestamps are in 10 us units since 2015-01-01 00:00 UTC, as MAVLink defines them.
"""

from __future__ import annotations

import hashlib
import hmac
import string
import struct
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Final

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.dialects.v20.ardupilotmega import MAVLink_message as Message

SIGNING_EPOCH_UNIX_S: Final = 1_420_070_400
TIMESTAMP_UNITS_PER_S: Final = 100_000
_MINUTE: Final = 60 * TIMESTAMP_UNITS_PER_S
_MAX_TIMESTAMP: Final = 2**48 - 1  # six bytes in the frame
_MAX_STREAMS: Final = 16
_KEY_BYTES: Final = 32
_SIGNATURE_BLOCK_BYTES: Final = 13  # link id (1), timestamp (6, little-endian), signature (6)
_SIGNATURE_BYTES: Final = 6
_ACCEPTED_UNSIGNED: Final = frozenset(
    {mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO}
)

Decoded = list[tuple[Message, bool]]


def signing_timestamp(unix_s: float) -> int:
    """MAVLink signing timestamp [10 us since 2015-01-01] for a UNIX time [s]."""
    return max(0, round((unix_s - SIGNING_EPOCH_UNIX_S) * TIMESTAMP_UNITS_PER_S))


@dataclass(frozen=True)
class SigningKey:
    """A signing key as ArduPilot stores it: 32 secret bytes and a timestamp [10 us units].

    A key of 32 zero bytes with timestamp 0 is ArduPilot's way of turning signing off.
    """

    secret_key: bytes
    timestamp: int

    def __post_init__(self) -> None:
        if len(self.secret_key) != _KEY_BYTES:
            raise ValueError(f"secret_key: must be {_KEY_BYTES} bytes")
        # Loading adds a minute; a frame carries six bytes of timestamp.
        if not 0 <= self.timestamp <= _MAX_TIMESTAMP - _MINUTE:
            raise ValueError(f"timestamp: must be in [0, {_MAX_TIMESTAMP - _MINUTE}]")

    @property
    def disables(self) -> bool:
        """True for the all-zero key and timestamp that turns signing off."""
        return self.timestamp == 0 and not any(self.secret_key)


@dataclass(frozen=True)
class SigningConfig:
    """Signing of the simulated vehicle's link.

    `key`: 64 hex digits, the key stored at power-on (ArduPilot keeps it over reboots), or
    null for none until a SETUP_SIGNING sets one. `require`: with a key loaded, refuse
    unsigned and wrongly signed frames (ArduPilot on every link but channel 0); false accepts
    them as ArduPilot does on channel 0, while still signing what is sent.
    """

    key: str | None = None
    """Signing key stored at power-on, 64 hex digits; null: none until a SETUP_SIGNING sets one."""
    require: bool = True
    """With a key: refuse unsigned and wrongly signed frames (false accepts them, as ArduPilot on
    its channel 0)."""

    def __post_init__(self) -> None:
        if self.key is not None and (
            len(self.key) != 2 * _KEY_BYTES or any(c not in string.hexdigits for c in self.key)
        ):
            raise ValueError(f"key: must be {2 * _KEY_BYTES} hex digits")

    def stored_key(self, timestamp: int) -> SigningKey | None:
        """The key stored at power-on, last saved at `timestamp` [10 us units], if any."""
        if self.key is None:
            return None
        return SigningKey(bytes.fromhex(self.key), min(timestamp, _MAX_TIMESTAMP - _MINUTE))


@dataclass(frozen=True)
class LinkCounts:
    """Frames the link accepted and refused since it started, by reason."""

    signed: int = 0
    unsigned_accepted: int = 0
    unsigned_refused: int = 0
    bad_signature: int = 0
    replayed: int = 0
    old_stream: int = 0
    too_many_streams: int = 0

    @property
    def refused(self) -> int:
        return (
            self.unsigned_refused
            + self.bad_signature
            + self.replayed
            + self.old_stream
            + self.too_many_streams
        )

    def summary(self) -> str:
        """'name n, ...' of the non-zero counts."""
        parts = [f"{f.name} {getattr(self, f.name)}" for f in fields(self) if getattr(self, f.name)]
        return ", ".join(parts) or "none"


class _Parser(mavlink.MAVLink):  # type: ignore[misc]  # pymavlink ships no type information
    """pymavlink's parser with the link's signature check in place of its own."""

    def __init__(
        self, signing: mavlink.MAVLinkSigning, check: Callable[[bytes, int, int], bool]
    ) -> None:
        super().__init__(None)
        self.robust_parsing = True
        self.signing = signing
        self._check = check

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        return self._check(bytes(msgbuf), srcSystem, srcComponent)


def new_parser() -> mavlink.MAVLink:
    """A MAVLink 2 (and 1) parser that skips bad bytes instead of raising; no signing."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return parser


def parse(parser: mavlink.MAVLink, data: bytes) -> Decoded | None:
    """The messages `parser` completes with `data`, each with whether it was MAVLink 2 framed;
    None if the parser choked (its state is then unusable). Refused frames are left out."""
    try:
        messages = parser.parse_buffer(data) or []
    except (mavlink.MAVError, struct.error, ValueError, IndexError):
        return None
    return [
        (m, m.get_msgbuf()[0] == mavlink.PROTOCOL_MARKER_V2)
        for m in messages
        if m.get_type() != "BAD_DATA"
    ]


def decode_datagram(data: bytes) -> Decoded:
    """The MAVLink messages in one datagram (no signing), each with whether it was MAVLink 2.

    A fresh parser per datagram: a datagram is a whole number of frames, so garbage in one
    cannot swallow the frames of the next. Malformed input yields nothing, never an error.
    """
    return parse(new_parser(), data) or []


class MavlinkLink:
    """The vehicle's end of the link: decodes what arrives, encodes what it sends."""

    def __init__(self, system_id: int, component_id: int, require_signing: bool = True) -> None:
        self._packer = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        # One signing state for the packer and every parser: the timestamp the vehicle signs
        # with follows what it accepts, and streams are shared across peers (no replay from
        # one peer to another), as ArduPilot shares them across channels.
        self._signing = self._packer.signing
        self._signing.allow_unsigned_callback = self._on_unsigned
        self._signing.link_id = 1 if require_signing else 0
        self._require = require_signing
        self._streams: dict[tuple[int, int, int], int] = {}
        self._key: SigningKey | None = None
        self._failure = "unsigned_refused"
        self._counts = dict.fromkeys((f.name for f in fields(LinkCounts)), 0)

    @property
    def signing(self) -> bool:
        """True while a key is loaded (frames sent are signed, received ones checked)."""
        return self._signing.secret_key is not None

    def counts(self) -> LinkCounts:
        return LinkCounts(**self._counts)

    def use_key(self, key: SigningKey | None) -> None:
        """Load `key` if it is not the one loaded (compared by identity: each SETUP_SIGNING
        loads again, as ArduPilot does); None or the all-zero key turns signing off."""
        if key is self._key:
            return
        self._key = key
        if key is None or key.disables:
            self._signing.secret_key = None
            self._signing.sign_outgoing = False
            return
        self._signing.secret_key = key.secret_key
        self._signing.timestamp = key.timestamp + _MINUTE
        self._signing.sign_outgoing = True

    # ----------------------------------------------------------------- receiving
    def new_parser(self) -> mavlink.MAVLink:
        """A stream parser (e.g. for a TCP connection) under this link's signing rules."""
        return _Parser(self._signing, self._check)

    def decode(self, data: bytes) -> Decoded:
        """The accepted messages in one datagram, each with whether it was MAVLink 2 framed."""
        return self.parse(self.new_parser(), data) or []

    def parse(self, parser: mavlink.MAVLink, data: bytes) -> Decoded | None:
        """`parse` with a parser from `new_parser`, counting accepted signed frames."""
        decoded = parse(parser, data)
        if decoded is not None and self.signing:
            self._counts["signed"] += sum(1 for m, _ in decoded if m.get_signed())
        return decoded

    def _check(self, frame: bytes, src_system: int, src_component: int) -> bool:
        key = self._signing.secret_key
        if key is None:  # pymavlink checks signatures only while a key is loaded
            return False
        expected = hashlib.sha256(key + frame[:-_SIGNATURE_BYTES]).digest()[:_SIGNATURE_BYTES]
        if not hmac.compare_digest(expected, frame[-_SIGNATURE_BYTES:]):
            self._failure = "bad_signature"
            return False
        block = frame[-_SIGNATURE_BLOCK_BYTES:]
        timestamp = int.from_bytes(block[1:7], "little")
        stream = (block[0], src_system, src_component)
        last = self._streams.get(stream)
        if last is not None and timestamp <= last:
            self._failure = "replayed"
            return False
        if last is None and len(self._streams) >= _MAX_STREAMS:
            self._failure = "too_many_streams"
            return False
        if last is None and timestamp + _MINUTE < self._signing.timestamp:
            self._failure = "old_stream"
            return False
        self._streams[stream] = timestamp
        self._signing.timestamp = max(self._signing.timestamp, timestamp)
        return True

    def _on_unsigned(self, parser: mavlink.MAVLink, msg_id: int) -> bool:
        """pymavlink asks this for each unsigned frame, and each whose signature failed."""
        failure, self._failure = self._failure, "unsigned_refused"
        if not self._require or msg_id in _ACCEPTED_UNSIGNED:
            self._counts["unsigned_accepted"] += 1
            return True
        self._counts[failure] += 1
        return False

    # ----------------------------------------------------------------- sending
    def encode(self, msg: Message) -> bytes:
        """One MAVLink 2 frame of `msg`, signed while a key is loaded."""
        frame = bytes(msg.pack(self._packer))
        self._packer.seq = (self._packer.seq + 1) % 256
        return frame
