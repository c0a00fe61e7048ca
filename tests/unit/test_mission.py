"""The mission-upload encoding and the sender / receiver state machines, in pure code.

Messages go through real MAVLink 2 framing (pymavlink pack / parse) on a simulated channel
with seeded loss; time is a fake clock advanced by the channel, 1 ms per step.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.dialects.v20.ardupilotmega import MAVLink_message as Message

from rov_companion.mavlink.link import MavlinkCodec
from rov_companion.mavlink.mission import (
    ACCEPTED,
    CANCELLED,
    DENIED,
    INVALID,
    INVALID_PARAM1,
    INVALID_PARAM4,
    NAME_MAX_CHARS,
    NO_SPACE,
    UNSUPPORTED,
    UNSUPPORTED_FRAME,
    MissionReceiver,
    MissionSender,
    SendState,
    TimedPoint,
    clean_name,
    decode_item,
    encode_item,
    points_from_arrays,
    quantized,
    status_texts,
)
from rov_companion.trajectory.sampled import SampledTrajectory
from rov_companion.trajectory.validate import TrajectoryError

SENDER_IDS = (255, 195)
RECEIVER_IDS = (255, 191)


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


Drop = Callable[[str, Message], bool]  # (direction "up" / "down", message) -> lose it


class Channel:
    """Sender <-> receiver over MAVLink 2 bytes, one step = 1 ms of fake time."""

    def __init__(self, clock: FakeClock, drop: Drop | None = None) -> None:
        self.clock = clock
        self.drop = drop or (lambda direction, msg: False)
        self.up = MavlinkCodec(*SENDER_IDS)
        self.down = MavlinkCodec(*RECEIVER_IDS)
        self.to_receiver: list[bytes] = []
        self.to_sender: list[bytes] = []
        self.sent_up: list[Message] = []
        self.sent_down: list[Message] = []

    def push_up(self, msgs: list[Message]) -> None:
        for m in msgs:
            self.sent_up.append(m)
            if not self.drop("up", m):
                self.to_receiver.append(self.up.encode(m))

    def push_down(self, msgs: list[Message]) -> None:
        for m in msgs:
            self.sent_down.append(m)
            if not self.drop("down", m):
                self.to_sender.append(self.down.encode(m))

    def step(self, sender: MissionSender | None, receiver: MissionReceiver) -> None:
        inbound, self.to_receiver = self.to_receiver, []
        for data in inbound:
            for msg in self.down.decode(data, datagram=True):
                self.push_down(receiver.handle(msg))
        outbound, self.to_sender = self.to_sender, []
        if sender is not None:
            for data in outbound:
                for msg in self.up.decode(data, datagram=True):
                    self.push_up(sender.handle(msg))
        self.clock.now_s += 0.001
        if sender is not None:
            self.push_up(sender.poll())
        self.push_down(receiver.poll())

    def run(self, sender: MissionSender, receiver: MissionReceiver, max_s: float = 60.0) -> None:
        self.push_up(sender.start())
        end = self.clock.now_s + max_s
        while sender.outcome is None and self.clock.now_s < end:
            self.step(sender, receiver)
        # Let the last replies land.
        for _ in range(5):
            self.step(sender, receiver)


def _points(n: int, period_s: float = 0.1) -> tuple[TimedPoint, ...]:
    t = np.arange(n, dtype=np.float64) * period_s
    eta = np.stack([0.2 * t, np.sin(0.05 * t), 0.01 * t], axis=1)
    return quantized(points_from_arrays(t, eta))


def _sender(points: tuple[TimedPoint, ...], clock: FakeClock, name: str = "test",
            **kwargs: object) -> MissionSender:  # fmt: skip
    return MissionSender(
        points, name,
        own_system=SENDER_IDS[0], own_component=SENDER_IDS[1],
        target_system=RECEIVER_IDS[0], target_component=RECEIVER_IDS[1],
        clock=clock, **kwargs,  # type: ignore[arg-type]
    )  # fmt: skip


class Recorder:
    """A validator that accepts everything and remembers what it saw."""

    def __init__(self, reject: str | None = None) -> None:
        self.seen: list[SampledTrajectory] = []
        self.reject = reject

    def __call__(self, trajectory: SampledTrajectory) -> None:
        self.seen.append(trajectory)
        if self.reject is not None:
            raise TrajectoryError(self.reject)


def _receiver(clock: FakeClock, validator: Recorder | None = None,
              **kwargs: object) -> MissionReceiver:  # fmt: skip
    return MissionReceiver(
        *RECEIVER_IDS,
        clock,
        validator or Recorder(),
        **kwargs,  # type: ignore[arg-type]
    )


def _assert_same(trajectory: SampledTrajectory, points: tuple[TimedPoint, ...]) -> None:
    np.testing.assert_array_equal(trajectory.time_s, [p.time_s - points[0].time_s for p in points])
    np.testing.assert_array_equal(trajectory.eta[:, :2], [[p.x_m, p.y_m] for p in points])
    np.testing.assert_allclose(trajectory.eta[:, 2], [p.yaw_rad for p in points], atol=1e-12)


# ---------------------------------------------------------------- encoding


@settings(max_examples=300, deadline=None)
@given(
    time_s=st.floats(0.0, 20_000.0),
    x_m=st.floats(-100_000.0, 100_000.0),
    y_m=st.floats(-100_000.0, 100_000.0),
    yaw_rad=st.floats(-50.0, 50.0),
    seq=st.integers(0, 65534),
)
def test_item_round_trip_through_mavlink_framing(
    time_s: float, x_m: float, y_m: float, yaw_rad: float, seq: int
) -> None:
    point = TimedPoint(time_s, x_m, y_m, yaw_rad)
    item = encode_item(seq, point, "", *RECEIVER_IDS)
    up, down = MavlinkCodec(*SENDER_IDS), MavlinkCodec(*RECEIVER_IDS)
    (parsed,) = down.decode(up.encode(item), datagram=True)
    assert (parsed.frame, parsed.command, parsed.seq, parsed.mission_type) == (1, 16, seq, 0)
    assert (parsed.target_system, parsed.target_component) == RECEIVER_IDS
    got, char = decode_item(parsed)
    assert char == ""
    # x, y in 0.1 mm steps; time and yaw float32 (relative 2^-24).
    assert abs(got.x_m - x_m) <= 0.5e-4 + 1e-9 and abs(got.y_m - y_m) <= 0.5e-4 + 1e-9
    assert abs(got.time_s - time_s) <= 2.0**-24 * max(time_s, 1e-30)
    assert (
        abs(math.degrees(got.yaw_rad) - math.degrees(yaw_rad))
        <= 2.0**-24 * abs(math.degrees(yaw_rad)) + 1e-12
    )
    # Quantisation is idempotent: what a receiver decodes is what the sender checked.
    assert quantized([got]) == (got,)


def test_encoding_fields_as_documented() -> None:
    item = encode_item(2, TimedPoint(12.5, 1.23456, -7.0, math.pi / 2), "abc", 1, 191)
    assert (item.frame, item.command, item.current, item.autocontinue) == (1, 16, 0, 1)
    assert (item.x, item.y, item.z) == (12346, -70000, 0.0)
    assert (item.param1, item.param2, item.param3, item.param4) == (12.5, ord("c"), 0.0, 90.0)
    assert encode_item(3, TimedPoint(0, 0, 0, 0), "abc", 1, 191).param2 == 0.0


def test_encoding_refuses_what_it_cannot_carry() -> None:
    with pytest.raises(TrajectoryError, match="beyond"):
        encode_item(0, TimedPoint(0.0, 300_000.0, 0.0, 0.0), "", 1, 191)
    with pytest.raises(TrajectoryError, match="float32"):
        encode_item(0, TimedPoint(1e39, 0.0, 0.0, 0.0), "", 1, 191)


def test_names_are_cleaned_and_bounded() -> None:
    assert clean_name("pâth\tone") == "p_th_one"
    assert len(clean_name("x" * 100)) == NAME_MAX_CHARS


def test_status_text_chunks() -> None:
    (single,) = status_texts("short", 7)
    assert (single.text, single.id, single.chunk_seq) == ("short", 0, 0)
    parts = status_texts("y" * 120, 7)
    assert [len(p.text) for p in parts] == [50, 50, 20]
    assert {p.id for p in parts} == {7} and [p.chunk_seq for p in parts] == [0, 1, 2]
    exact = status_texts("z" * 50, 9)
    assert [len(p.text) for p in exact] == [50, 0]  # an empty chunk says the text has ended
    assert all(p.severity == mavlink2.MAV_SEVERITY_ERROR for p in parts)


# ---------------------------------------------------------------- transfers


def test_clean_transfer_delivers_exactly_the_points_and_the_name() -> None:
    clock = FakeClock()
    points = _points(500)
    recorder = Recorder()
    sender, receiver = _sender(points, clock, name="lap-1"), _receiver(clock, recorder)
    channel = Channel(clock)
    channel.run(sender, receiver)
    assert sender.state is SendState.ACCEPTED
    assert sender.outcome is not None and sender.outcome.accepted
    assert sender.retransmissions == 0 and sender.items_delivered == 500
    trajectory = receiver.take_completed()
    assert trajectory is not None and trajectory.name == "lap-1"
    _assert_same(trajectory, points)
    assert receiver.take_completed() is None  # offered once
    assert len(recorder.seen) == 1
    assert receiver.last_result is not None and receiver.last_result.accepted
    # One request per item, one ACK; 1 COUNT and 500 items the other way.
    kinds_down = [m.get_type() for m in channel.sent_down]
    assert kinds_down.count("MISSION_REQUEST_INT") == 500 and kinds_down[-1] == "MISSION_ACK"
    assert len(channel.sent_up) == 501


@pytest.mark.parametrize(("drop_rate", "seed"), [(0.05, 1), (0.2, 2), (0.35, 3)])
def test_lossy_channel_transfer_completes_and_is_exact(drop_rate: float, seed: int) -> None:
    clock = FakeClock()
    rng = random.Random(seed)
    points = _points(300)
    sender = _sender(points, clock, timeout_s=0.05, max_retries=20)
    receiver = _receiver(clock, timeout_s=0.03, max_retries=20)
    channel = Channel(clock, drop=lambda direction, msg: rng.random() < drop_rate)
    channel.run(sender, receiver, max_s=300.0)
    assert sender.outcome is not None and sender.outcome.accepted, sender.outcome
    assert sender.retransmissions > 0
    trajectory = receiver.take_completed()
    assert trajectory is not None
    _assert_same(trajectory, points)
    # Losses never snowball: at most a few messages per item (ideal: one each way).
    assert len(channel.sent_up) < 3 * len(points)
    assert len(channel.sent_down) < 3 * len(points)


def test_lost_final_ack_is_answered_again() -> None:
    clock = FakeClock()
    points = _points(20)
    acks_lost = [0]

    def drop(direction: str, msg: Message) -> bool:
        if msg.get_type() == "MISSION_ACK" and acks_lost[0] < 2:
            acks_lost[0] += 1
            return True
        return False

    sender, receiver = _sender(points, clock, timeout_s=0.1), _receiver(clock)
    Channel(clock, drop).run(sender, receiver)
    assert sender.outcome is not None and sender.outcome.accepted
    assert sender.retransmissions == 2  # the last item, twice
    assert receiver.take_completed() is not None


def test_lost_first_request_repeats_the_count_and_restarts() -> None:
    clock = FakeClock()
    lost = [False]

    def drop(direction: str, msg: Message) -> bool:
        if msg.get_type() == "MISSION_REQUEST_INT" and not lost[0]:
            lost[0] = True
            return True
        return False

    sender = _sender(_points(10), clock, timeout_s=0.1)
    receiver = _receiver(clock, timeout_s=10.0)  # the sender's time-out acts first
    channel = Channel(clock, drop)
    channel.run(sender, receiver)
    assert sender.outcome is not None and sender.outcome.accepted
    assert [m.get_type() for m in channel.sent_up[:2]] == ["MISSION_COUNT", "MISSION_COUNT"]


def test_interrupted_upload_times_out_then_a_retry_succeeds() -> None:
    clock = FakeClock()
    points = _points(200)
    recorder = Recorder()
    receiver = _receiver(clock, recorder, timeout_s=0.05, max_retries=4)
    # The first sender vanishes after 80 items (its process died).
    first = _sender(points, clock)
    channel = Channel(clock)
    channel.push_up(first.start())
    while first.items_delivered < 80:
        channel.step(first, receiver)
    channel.step(None, receiver)  # the item in flight still arrives
    assert receiver.progress == (81, 200)
    for _ in range(1000):
        channel.step(None, receiver)
    assert receiver.progress is None
    assert receiver.last_result is not None
    assert not receiver.last_result.accepted and receiver.last_result.result == CANCELLED
    assert "timed out waiting for item" in receiver.last_result.detail
    assert receiver.take_completed() is None and recorder.seen == []
    re_requests = [m for m in channel.sent_down if m.get_type() == "MISSION_REQUEST_INT"]
    assert [m.seq for m in re_requests[-5:]] == [81] * 5  # 1 request and 4 retries
    # The user runs the upload again: it goes through from the start.
    second = _sender(points, clock)
    Channel(clock).run(second, receiver)
    assert second.outcome is not None and second.outcome.accepted
    done = receiver.take_completed()
    assert done is not None
    _assert_same(done, points)


def test_sender_gives_up_after_its_retries_and_cancels() -> None:
    clock = FakeClock()
    sender = _sender(_points(5), clock, timeout_s=0.2, max_retries=3)
    (count,) = sender.start()
    assert count.get_type() == "MISSION_COUNT" and count.count == 5
    sent: list[Message] = []
    start_s = clock.now_s
    while sender.outcome is None:
        clock.now_s += 0.01
        sent.extend(sender.poll())
    assert clock.now_s - start_s == pytest.approx(0.8, abs=0.011)  # (1 + 3 retries) * 0.2 s
    assert [m.get_type() for m in sent] == ["MISSION_COUNT"] * 3 + ["MISSION_ACK"]
    assert sent[-1].type == CANCELLED
    assert not sender.outcome.accepted and sender.outcome.result == CANCELLED
    assert "no MISSION_REQUEST_INT(0) from 255/191 after 3 retries" in sender.outcome.detail


def test_rejected_trajectory_is_not_offered_and_the_sender_hears_why() -> None:
    clock = FakeClock()
    recorder = Recorder(reject="t=3.20 s: speed 1.400 m/s above 1 m/s")
    receiver = _receiver(clock, recorder)
    sender = _sender(_points(50), clock, name="fast")
    Channel(clock).run(sender, receiver)
    assert sender.outcome is not None and not sender.outcome.accepted
    assert sender.outcome.result == INVALID
    assert sender.outcome.detail == "fast rejected: t=3.20 s: speed 1.400 m/s above 1 m/s"
    assert receiver.take_completed() is None
    assert len(recorder.seen) == 1


def test_a_bad_upload_leaves_the_accepted_trajectory_alone() -> None:
    clock = FakeClock()
    recorder = Recorder()
    receiver = _receiver(clock, recorder)
    good = _points(30)
    Channel(clock).run(_sender(good, clock, name="good"), receiver)
    first = receiver.take_completed()
    assert first is not None and first.name == "good"
    recorder.reject = "no"
    Channel(clock).run(_sender(_points(40), clock, name="bad"), receiver)
    assert receiver.take_completed() is None
    _assert_same(first, good)  # the object handed out earlier is untouched (frozen arrays)
    assert not first.eta.flags.writeable


def _one_item_upload(
    receiver: MissionReceiver, clock: FakeClock, item: Message, count: int = 3
) -> list[Message]:
    """COUNT, then `item` as item 0: the receiver's replies to the item."""
    channel = Channel(clock)
    channel.push_up([mavlink2.MAVLink_mission_count_message(*RECEIVER_IDS, count, 0)])
    channel.step(None, receiver)
    before = len(channel.sent_down)
    channel.push_up([item])
    channel.step(None, receiver)
    return channel.sent_down[before:]


@pytest.mark.parametrize(
    ("change", "result", "text"),
    [
        ({"frame": 5}, UNSUPPORTED_FRAME, "item 0: frame 5, expected 1"),
        ({"command": 17}, UNSUPPORTED, "item 0: command 17, expected 16"),
        ({"param1": float("nan")}, INVALID_PARAM1, "item 0: time is not finite"),
        ({"param4": float("inf")}, INVALID_PARAM4, "item 0: yaw is not finite"),
    ],
)
def test_bad_items_end_the_upload_with_the_matching_code(
    change: dict[str, float], result: int, text: str
) -> None:
    clock = FakeClock()
    receiver = _receiver(clock)
    item = encode_item(0, TimedPoint(0.0, 0.0, 0.0, 0.0), "", *RECEIVER_IDS)
    for key, value in change.items():
        setattr(item, key, value)
    replies = _one_item_upload(receiver, clock, item)
    assert [m.get_type() for m in replies] == ["STATUSTEXT", "MISSION_ACK"]
    assert replies[0].text == text and replies[1].type == result
    assert receiver.progress is None and receiver.take_completed() is None


def test_time_must_increase_between_items() -> None:
    clock = FakeClock()
    receiver = _receiver(clock)
    channel = Channel(clock)
    channel.push_up([mavlink2.MAVLink_mission_count_message(*RECEIVER_IDS, 3, 0)])
    for seq, t in enumerate((0.0, 1.0, 1.0)):
        channel.step(None, receiver)
        channel.push_up([encode_item(seq, TimedPoint(t, 0.0, 0.0, 0.0), "", *RECEIVER_IDS)])
    channel.step(None, receiver)
    ack = channel.sent_down[-1]
    assert ack.get_type() == "MISSION_ACK" and ack.type == INVALID_PARAM1
    assert channel.sent_down[-2].text == "item 2: time 1 s does not increase (previous 1 s)"


def test_counts_outside_the_limits_are_refused() -> None:
    clock = FakeClock()
    receiver = _receiver(clock, max_points=100)
    channel = Channel(clock)
    for count, expected in ((1, INVALID), (101, NO_SPACE), (0, INVALID)):
        channel.push_up([mavlink2.MAVLink_mission_count_message(*RECEIVER_IDS, count, 0)])
        channel.step(None, receiver)
        assert channel.sent_down[-1].get_type() == "MISSION_ACK"
        assert channel.sent_down[-1].type == expected
    assert receiver.progress is None


def test_second_uploader_is_denied_while_the_first_goes_on() -> None:
    clock = FakeClock()
    receiver = _receiver(clock)
    first = _sender(_points(50), clock)
    channel = Channel(clock)
    channel.push_up(first.start())
    for _ in range(20):
        channel.step(first, receiver)
    intruder = MavlinkCodec(255, 190)
    count = mavlink2.MAVLink_mission_count_message(*RECEIVER_IDS, 5, 0)
    (parsed,) = MavlinkCodec(*RECEIVER_IDS).decode(intruder.encode(count), datagram=True)
    replies = receiver.handle(parsed)
    assert replies[-1].get_type() == "MISSION_ACK" and replies[-1].type == DENIED
    assert (replies[-1].target_system, replies[-1].target_component) == (255, 190)
    while first.outcome is None:
        channel.step(first, receiver)
    assert first.outcome.accepted


def test_messages_for_others_and_other_mission_types() -> None:
    clock = FakeClock()
    receiver = _receiver(clock)
    codec_up, codec_down = MavlinkCodec(*SENDER_IDS), MavlinkCodec(*RECEIVER_IDS)

    def deliver(msg: Message) -> list[Message]:
        (parsed,) = codec_down.decode(codec_up.encode(msg), datagram=True)
        return receiver.handle(parsed)

    # A mission for the autopilot (1/1) is none of this receiver's business.
    assert deliver(mavlink2.MAVLink_mission_count_message(1, 1, 5, 0)) == []
    assert deliver(mavlink2.MAVLink_mission_count_message(255, 0, 5, 0)) == []
    # A fence upload to this component: unsupported, answered for that mission type.
    (ack,) = deliver(mavlink2.MAVLink_mission_count_message(*RECEIVER_IDS, 5, 1))[-1:]
    assert (ack.type, ack.mission_type) == (UNSUPPORTED, 1)
    # Downloads and clears are refused, not half-done.
    replies = deliver(mavlink2.MAVLink_mission_request_list_message(*RECEIVER_IDS, 0))
    assert replies[-1].type == UNSUPPORTED
    replies = deliver(mavlink2.MAVLink_mission_clear_all_message(*RECEIVER_IDS, 0))
    assert replies[-1].type == UNSUPPORTED
    assert receiver.progress is None and receiver.take_completed() is None


def test_sender_ignores_strangers_and_refuses_a_premature_ack() -> None:
    clock = FakeClock()
    sender = _sender(_points(5), clock)
    sender.start()
    stranger, ours = MavlinkCodec(1, 1), MavlinkCodec(*RECEIVER_IDS)
    codec = MavlinkCodec(*SENDER_IDS)
    request = mavlink2.MAVLink_mission_request_int_message(*SENDER_IDS, 0, 0)
    (from_stranger,) = codec.decode(stranger.encode(request), datagram=True)
    assert sender.handle(from_stranger) == []
    ack = mavlink2.MAVLink_mission_ack_message(*SENDER_IDS, ACCEPTED, 0)
    (premature,) = codec.decode(ours.encode(ack), datagram=True)
    assert sender.handle(premature) == []
    assert sender.outcome is not None and not sender.outcome.accepted
    assert sender.outcome.detail == "accepted before every item was sent"


def test_sender_refuses_empty_or_oversized_uploads() -> None:
    clock = FakeClock()
    with pytest.raises(TrajectoryError, match="1 points"):
        _sender(_points(1), clock)
