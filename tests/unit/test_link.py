"""MAVLink link: endpoint strings, the codec, and real UDP / TCP sockets on 127.0.0.1."""

from __future__ import annotations

import asyncio
import socket

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from rov_companion.mavlink.link import (
    Endpoint,
    MavlinkCodec,
    MavMessage,
    open_link,
    parse_endpoint,
)


def _heartbeat() -> MavMessage:
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    )


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("udpin:0.0.0.0:14550", Endpoint("udpin", "0.0.0.0", 14550)),
        ("udpout:127.0.0.1:14770", Endpoint("udpout", "127.0.0.1", 14770)),
        ("tcp:localhost:5760", Endpoint("tcp", "localhost", 5760)),
        ("udpin:127.0.0.1:0", Endpoint("udpin", "127.0.0.1", 0)),
    ],
)
def test_parse_endpoint(text: str, expected: Endpoint) -> None:
    assert parse_endpoint(text) == expected
    assert str(expected) == text


@pytest.mark.parametrize(
    "text",
    ["udp:1.2.3.4:5", "udpin:127.0.0.1", "tcp::5760", "udpout:h:port", "udpout:h:70000", "tcp:h:0"],
)
def test_parse_endpoint_rejects(text: str) -> None:
    with pytest.raises(ValueError, match="endpoint"):
        parse_endpoint(text)


def test_codec_round_trip_is_mavlink2_with_our_ids() -> None:
    tx = MavlinkCodec(255, 191)
    rx = MavlinkCodec(1, 1)
    frame = tx.encode(_heartbeat())
    assert frame[0] == 0xFD
    second = tx.encode(_heartbeat())
    (msg,) = rx.decode(frame, datagram=True)
    (msg2,) = rx.decode(second, datagram=True)
    assert msg.get_type() == "HEARTBEAT"
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (255, 191)
    assert msg2.get_seq() == (msg.get_seq() + 1) % 256
    assert rx.parse_errors == 0


def test_rc_override_extension_channels_survive() -> None:
    codec = MavlinkCodec(255, 191)
    override = mavlink2.MAVLink_rc_channels_override_message(
        1, 1, *([65535] * 8), 0, 0, 1700, 1300, 1500, 1500, 0, 0, 0, 0
    )
    (msg,) = MavlinkCodec(1, 1).decode(codec.encode(override), datagram=True)
    assert (msg.chan11_raw, msg.chan12_raw, msg.chan13_raw, msg.chan14_raw) == (
        1700,
        1300,
        1500,
        1500,
    )


def test_truncated_datagram_does_not_swallow_the_next() -> None:
    tx, rx = MavlinkCodec(1, 1), MavlinkCodec(255, 191)
    frame = tx.encode(_heartbeat())
    assert rx.decode(frame[:7], datagram=True) == []
    assert rx.parse_errors == 1
    (msg,) = rx.decode(tx.encode(_heartbeat()), datagram=True)
    assert msg.get_type() == "HEARTBEAT"


@settings(max_examples=200, deadline=None)
@given(junk=st.binary(min_size=1, max_size=300))
def test_garbage_never_raises_and_a_good_frame_follows(junk: bytes) -> None:
    tx, rx = MavlinkCodec(1, 1), MavlinkCodec(255, 191)
    rx.decode(junk, datagram=True)
    msgs = rx.decode(tx.encode(_heartbeat()), datagram=True)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]


def test_garbage_is_counted() -> None:
    rx = MavlinkCodec(255, 191)
    rx.decode(b"\x00\x01\x02 not mavlink", datagram=True)
    bad = bytearray(MavlinkCodec(1, 1).encode(_heartbeat()))
    bad[-1] ^= 0xFF  # wrong checksum
    assert rx.decode(bytes(bad), datagram=True) == []
    assert rx.parse_errors >= 2


async def _wait_for(pred: object, timeout_s: float = 2.0) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not pred():  # type: ignore[operator]
        if loop.time() > end:
            raise AssertionError("timed out")
        await asyncio.sleep(0.005)


def test_udp_in_and_out_on_loopback() -> None:
    async def scenario() -> None:
        got_server: list[MavMessage] = []
        got_a: list[MavMessage] = []
        got_b: list[MavMessage] = []
        server = await open_link(
            "udpin:127.0.0.1:0", MavlinkCodec(255, 191), lambda m, t: got_server.append(m)
        )
        assert not server.has_peer
        assert not server.send(_heartbeat())
        port = server.local_port
        a = await open_link(
            f"udpout:127.0.0.1:{port}", MavlinkCodec(1, 1), lambda m, t: got_a.append(m)
        )
        b = await open_link(
            f"udpout:127.0.0.1:{port}", MavlinkCodec(2, 1), lambda m, t: got_b.append(m)
        )
        try:
            assert a.send(_heartbeat()) and b.send(_heartbeat())
            await _wait_for(lambda: len(got_server) == 2)
            assert {m.get_srcSystem() for m in got_server} == {1, 2}
            # udpin answers every peer it has heard from.
            assert server.send(_heartbeat())
            await _wait_for(lambda: got_a and got_b)
            assert got_a[0].get_srcComponent() == 191
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
                raw.sendto(b"\xfd\x09garbage-bytes", ("127.0.0.1", port))
            await _wait_for(lambda: server.stats.rx_parse_errors >= 1)
            a.send(_heartbeat())
            await _wait_for(lambda: len(got_server) == 3)
            assert server.stats.rx_messages == 3
        finally:
            for link in (server, a, b):
                await link.close()

    asyncio.run(scenario())


def test_udpin_talks_to_pymavlink_mavutil() -> None:
    """An independent client (pymavlink's own connection code) sees our frames."""

    async def scenario() -> None:
        got: list[MavMessage] = []
        server = await open_link(
            "udpin:127.0.0.1:0", MavlinkCodec(255, 191), lambda m, t: got.append(m)
        )
        conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{server.local_port}", source_system=7, source_component=1
        )
        try:
            conn.mav.heartbeat_send(6, 8, 0, 0, 0)
            await _wait_for(lambda: got)
            assert got[0].get_srcSystem() == 7
            server.send(_heartbeat())
            msg = None
            for _ in range(100):
                msg = conn.recv_match(type="HEARTBEAT", blocking=False)
                if msg is not None:
                    break
                await asyncio.sleep(0.01)
            assert msg is not None and msg.get_srcComponent() == 191
        finally:
            conn.close()
            await server.close()

    asyncio.run(scenario())


def test_tcp_client_connects_and_reconnects() -> None:
    async def scenario() -> None:
        server_rx = MavlinkCodec(1, 1)
        received: list[MavMessage] = []
        writers: list[asyncio.StreamWriter] = []

        async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            writers.append(writer)
            writer.write(MavlinkCodec(1, 1).encode(_heartbeat()))
            while data := await reader.read(1024):
                received.extend(server_rx.decode(data, datagram=False))

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        got: list[MavMessage] = []
        link = await open_link(
            f"tcp:127.0.0.1:{port}", MavlinkCodec(255, 191), lambda m, t: got.append(m)
        )
        try:
            await _wait_for(lambda: got)
            assert link.send(_heartbeat())
            await _wait_for(lambda: received)
            writers[0].close()
            await _wait_for(lambda: len(writers) == 2 and len(got) == 2, timeout_s=5.0)
            assert link.send(_heartbeat())
            await _wait_for(lambda: len(received) == 2)
        finally:
            await link.close()
            server.close()
            await server.wait_closed()

    asyncio.run(scenario())


def test_udp_links_ask_for_a_large_receive_queue() -> None:
    """A flood must not push state datagrams out of the kernel's queue: the link asks for
    UDP_RCVBUF_BYTES (Linux reports twice what it grants, capped by net.core.rmem_max)."""
    import socket
    from pathlib import Path

    from rov_companion.mavlink.link import UDP_RCVBUF_BYTES

    rmem_max = int(Path("/proc/sys/net/core/rmem_max").read_text())

    async def scenario() -> None:
        link = await open_link("udpin:127.0.0.1:0", MavlinkCodec(255, 191), lambda m, t: None)
        try:
            sock = link._udp.get_extra_info("socket")  # type: ignore[union-attr]
            granted = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
            assert granted >= min(UDP_RCVBUF_BYTES, rmem_max)
        finally:
            await link.close()

    asyncio.run(scenario())
