"""MAVLink 2 signing of the SITL process, seen from pymavlink's `mavutil` over UDP.

With a key the vehicle signs what it sends and obeys only frames signed with that key, each
newer than the last of its stream; RADIO_STATUS passes unsigned, as on ArduPilot. Refusals
are silent on the link (no COMMAND_ACK, no PARAM_VALUE) and counted on the SITL's stderr.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.link import signing_timestamp
from tests.integration.test_sitl_protocol import wait_message

pytestmark = pytest.mark.integration

KEY = bytes(range(100, 132))
OTHER_KEY = bytes(range(32))
Factory = Callable[..., Any]


def no_message(conn: Any, kind: str, cond: Callable[[Any], bool], duration_s: float = 1.0) -> bool:
    deadline = time.monotonic() + duration_s
    while (left := deadline - time.monotonic()) > 0:
        msg = conn.recv_match(type=kind, blocking=True, timeout=left)
        if msg is not None and cond(msg):
            return False
    return True


def heartbeat(conn: Any) -> None:
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def gcs(sim: Any, key: bytes | None) -> Any:
    """A ground station on the SITL, signing with `key` (None: unsigned) from the wall clock.

    Its first heartbeat is unsigned: it makes the SITL send to it, and the SITL's first frame
    switches mavutil to MAVLink 2 (a fresh codec, which is why signing is set up after it).
    """
    conn = sim.connect()
    heartbeat(conn)
    wait_message(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == 1)
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
        heartbeat(conn)
    return conn


def signed_frame(msg: Any) -> bool:
    """Whether the frame carried a signature (whether or not this end could check it)."""
    return bool(msg.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED)


def param_set_frame(conn: Any, name: str, value: float) -> bytes:
    msg = mavlink.MAVLink_param_set_message(
        1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32
    )
    return bytes(msg.pack(conn.mav))


def param_value(conn: Any, name: str) -> float:
    conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    return float(wait_message(conn, "PARAM_VALUE", lambda m: m.param_id == name).param_value)


def arm_command(conn: Any) -> None:
    conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)


def is_ack_of_arming(msg: Any) -> bool:
    return bool(msg.command == 400)


def stderr_link_line(sim: Any) -> str:
    lines = [ln for ln in sim.stderr().splitlines() if ln.startswith("rov-sitl: link: ")]
    assert len(lines) == 1, sim.stderr()
    return lines[0]


def test_with_a_stored_key_only_frames_signed_with_it_are_obeyed(
    sitl_factory: Factory, tmp_path: Path
) -> None:
    key_file = tmp_path / "signing.key"
    key_file.write_text(KEY.hex() + "\n")
    sim = sitl_factory({"autopilot": {"params": {"FS_PILOT_INPUT": 0, "FS_GCS_ENABLE": 0}}},
                       args=["--signing-key-file", str(key_file)])  # fmt: skip
    good = gcs(sim, KEY)
    hb = wait_message(good, "HEARTBEAT", lambda m: m.get_srcSystem() == 1)
    assert hb.get_signed()  # the vehicle signs what it sends, with the key

    unsigned = gcs(sim, None)
    arm_command(unsigned)
    assert no_message(unsigned, "COMMAND_ACK", is_ack_of_arming)
    unsigned.write(param_set_frame(unsigned, "RC_OVERRIDE_TIME", 0.7))
    wrong = gcs(sim, OTHER_KEY)
    arm_command(wrong)
    wrong.write(param_set_frame(wrong, "RC_OVERRIDE_TIME", 0.8))
    radio = sim.connect(source_system=51)
    radio.mav.radio_status_send(200, 180, 90, 40, 35, 0, 0)  # radios do not sign
    assert no_message(good, "HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert param_value(good, "RC_OVERRIDE_TIME") == 3.0  # neither PARAM_SET took

    arm_command(good)
    assert wait_message(good, "COMMAND_ACK", is_ack_of_arming).result == 0
    wait_message(good, "HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert sim.stop() == 0
    line = stderr_link_line(sim)
    print(line)
    # Unsigned: each client's first heartbeat, the arm command and the PARAM_SET; wrongly
    # signed: a heartbeat, the arm command and the PARAM_SET.
    assert "unsigned_refused 5" in line and "bad_signature 3" in line
    assert "unsigned_accepted 1" in line  # the RADIO_STATUS


def test_a_replayed_signed_frame_is_refused(sitl_factory: Factory, tmp_path: Path) -> None:
    # A passphrase key file, as MAVProxy's `signing setup` and the daemon take: its SHA-256.
    key_file = tmp_path / "signing.key"
    key_file.write_text("correct horse battery staple\n")
    sim = sitl_factory(args=["--signing-key-file", str(key_file)])
    conn = gcs(sim, hashlib.sha256(b"correct horse battery staple").digest())
    wait_message(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == 1)
    first = param_set_frame(conn, "RC_OVERRIDE_TIME", 1.5)
    conn.write(first)
    reply = wait_message(conn, "PARAM_VALUE", lambda m: m.param_id == "RC_OVERRIDE_TIME")
    assert reply.param_value == 1.5
    conn.write(param_set_frame(conn, "RC_OVERRIDE_TIME", 2.5))
    assert wait_message(conn, "PARAM_VALUE", lambda m: m.param_value == 2.5)
    conn.write(first)  # the very same bytes, signature and timestamp included
    assert no_message(conn, "PARAM_VALUE", lambda m: m.param_value == 1.5)
    assert param_value(conn, "RC_OVERRIDE_TIME") == 2.5
    sim.stop()
    assert "replayed 1" in stderr_link_line(sim)


def test_setup_signing_turns_signing_on_and_the_all_zero_key_off(sitl_factory: Factory) -> None:
    sim = sitl_factory()
    conn = gcs(sim, None)
    wait_message(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == 1)
    assert param_value(conn, "RC_OVERRIDE_TIME") == 3.0  # no key yet: unsigned is fine
    now = signing_timestamp(time.time())
    conn.mav.setup_signing_send(1, 1, list(KEY), now)
    wait_message(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == 1 and signed_frame(m))
    conn.mav.param_request_read_send(1, 1, b"RC_OVERRIDE_TIME", -1)
    assert no_message(conn, "PARAM_VALUE", lambda m: True)  # unsigned now: refused
    conn.setup_signing(KEY, sign_outgoing=True, initial_timestamp=now)
    # The vehicle signs from a minute past `now` (ArduPilot's replay guard). A peer's stream
    # more than a minute behind is refused, so a GCS reads a signed frame first: pymavlink
    # then signs from the vehicle's timestamp.
    wait_message(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == 1 and m.get_signed())
    assert param_value(conn, "RC_OVERRIDE_TIME") == 3.0
    conn.mav.setup_signing_send(1, 1, [0] * 32, 0)  # signed, with the all-zero key
    conn.disable_signing()
    wait_message(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == 1 and not signed_frame(m))
    assert param_value(conn, "RC_OVERRIDE_TIME") == 3.0


def test_a_link_that_does_not_require_signing_takes_unsigned_frames_but_signs(
    sitl_factory: Factory,
) -> None:
    sim = sitl_factory({"signing": {"key": KEY.hex(), "require": False}})
    conn = gcs(sim, None)
    hb = wait_message(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == 1)
    assert signed_frame(hb)
    assert param_value(conn, "RC_OVERRIDE_TIME") == 3.0
