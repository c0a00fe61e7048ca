"""MAVLink framing of the simulated vehicle's link: datagrams in, decoded messages out.

Pure: no sockets, no clock. pymavlink's generated codec does the framing.
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.dialects.v20.ardupilotmega import MAVLink_message as Message

Decoded = list[tuple[Message, bool]]


def new_parser() -> mavlink.MAVLink:
    """A MAVLink 2 (and 1) parser that skips bad bytes instead of raising."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return parser


def parse(parser: mavlink.MAVLink, data: bytes) -> Decoded | None:
    """The messages `parser` completes with `data`, each with whether it was MAVLink 2 framed;
    None if the parser choked (its state is then unusable)."""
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
    """The MAVLink messages in one datagram, each with whether it was MAVLink 2 framed.

    A fresh parser per datagram: a datagram is a whole number of frames, so garbage in one
    cannot swallow the frames of the next. Malformed input yields nothing, never an error.
    """
    return parse(new_parser(), data) or []
