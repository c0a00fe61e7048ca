"""The daemon's delay measurements (rov_companion.daemon.delays) against the SITL's autopilot.

The reference is independent of the meter: the SITL's `Simulator` applies the latencies
(`sitl.latency`) on its own clock; the meter sees only the messages, as the daemon does.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.daemon.delays import DelayMeter
from rov_companion.mavlink.session_types import Passthrough
from sitl.config import build_config
from sitl.vehicle import Simulator

GCS = 255
OUTPUTS = (Passthrough(9, 9),)  # ArduSub's default SERVO9 = RCIN9 passthrough


def _command(msg_id: int, interval_us: int) -> mav.MAVLink_command_long_message:
    return mav.MAVLink_command_long_message(
        1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us, 0, 0, 0, 0, 0
    )


def _override(pwm: int) -> mav.MAVLink_rc_channels_override_message:
    msg = mav.MAVLink_rc_channels_override_message(1, 1, *([65535] * 8 + [pwm] + [0] * 9))
    msg._header = mav.MAVLink_header(msg.id, srcSystem=GCS, srcComponent=191)
    return msg


def _fly(actuation_s: float, transport_s: float, jitter_s: float, steps: int = 150) -> DelayMeter:
    """A lockstep-like exchange: each ATTITUDE answered at once (TIMESYNC first, then an
    override whose pulse changes), the steps ending at each state's arrival."""
    sim = Simulator(
        build_config(
            {
                "latency": {
                    "enabled": True,
                    "actuation": {"latency_s": actuation_s, "jitter_s": jitter_s},
                    "transport": {"latency_s": transport_s, "jitter_s": jitter_s},
                }
            }
        )
    )
    sim.start()
    sim.receive(_command(36, 10_000), True)
    sim.receive(_command(30, 100_000), True)
    meter = DelayMeter(OUTPUTS, timesync_period_s=0.5, window=25)
    wall_s = 0.0  # the daemon's clock: here the same pace as the simulated one
    for k in range(steps):
        nxt = sim.next_state_us(100_000)
        dt_s = 0.1 if nxt is None else (nxt - sim.time_us) * 1e-6
        wall_s += dt_s
        arrived = sim.step(dt_s)
        while arrived:
            msg = arrived.pop(0)
            kind = msg.get_type()
            if kind == "ATTITUDE":
                now_ns = round(wall_s * 1e9)
                for request in meter.on_attitude(int(msg.time_boot_ms), wall_s, now_ns):
                    arrived += sim.receive(request, True)  # without transport: at once
                pwm = 1500 + 100 * ((k % 5) - 2) + k % 3
                sim.receive(_override(pwm), True)
                meter.on_override({9: pwm}, wall_s)
            elif kind == "TIMESYNC":
                meter.on_timesync(msg, wall_s)
            elif kind == "SERVO_OUTPUT_RAW":
                meter.on_servo_output_raw(msg)
    return meter


@pytest.mark.parametrize(
    ("actuation_s", "transport_s"), [(0.05, 0.0), (0.1, 0.0), (0.05, 0.15), (0.0, 0.15)]
)
def test_measured_latencies_are_what_the_sitl_applies(
    actuation_s: float, transport_s: float
) -> None:
    meter = _fly(actuation_s, transport_s, jitter_s=0.0)
    d = meter.delays()
    assert d.transport_samples >= 20 and d.actuation_samples >= 20
    assert d.transport_ms is not None and d.actuation_ms is not None
    # TIMESYNC answered at the instant it arrives: exactly the transport latency.
    assert d.transport_ms == pytest.approx(transport_s * 1e3, abs=1.0)
    # SERVO_OUTPUT_RAW every 10 ms: the midpoint is within 5 ms.
    assert d.actuation_ms == pytest.approx(actuation_s * 1e3, abs=5.0)


def test_with_jitter_the_median_is_within_the_jitter_of_the_fixed_part() -> None:
    meter = _fly(0.05, 0.1, jitter_s=0.02)
    d = meter.delays()
    assert d.transport_ms is not None and d.actuation_ms is not None
    assert 100.0 <= d.transport_ms <= 120.0
    assert 45.0 <= d.actuation_ms <= 75.0


def _servo(time_usec: int, pwm: int) -> mav.MAVLink_servo_output_raw_message:
    return mav.MAVLink_servo_output_raw_message(time_usec % (1 << 32), 0, *([0] * 8), pwm,
                                                *([0] * 7))  # fmt: skip


def test_servo_time_wraps_and_repeated_pulses_are_not_samples() -> None:
    meter = DelayMeter(OUTPUTS)
    meter.on_attitude(4_294_967, 0.0, 0)  # just below the uint32 us wrap (71.6 min)
    # The outputs follow the overrides (they show the one before the next).
    meter.on_override({9: 1500}, -0.1)
    meter.on_servo_output_raw(_servo(4_294_967_000 - 200_000, 1500))
    meter.on_override({9: 1600}, 0.0)
    meter.on_override({9: 1600}, 0.0)  # unchanged: not a second pending one
    wrap = 1 << 32
    raw = mav.MAVLink_servo_output_raw_message((4_294_967_000 + 30_000) % wrap, 0, *([0] * 8),
                                               1600, *([0] * 7))  # fmt: skip
    meter.on_servo_output_raw(raw)
    assert meter.delays().actuation_samples == 1
    # The message before is older than the sending: the midpoint from the sending.
    assert meter.actuation_ms == pytest.approx(15.0)
    # Sent at 100 ms, shown first 130 ms later with nothing between: a bracket too wide.
    meter.on_override({9: 1700}, 0.1)
    late = mav.MAVLink_servo_output_raw_message((4_294_967_000 + 230_000) % wrap, 0,
                                                *([0] * 8), 1700, *([0] * 7))  # fmt: skip
    meter.on_servo_output_raw(late)
    assert meter.delays().actuation_samples == 1
    assert meter.present_ms(0.5) == pytest.approx(4_294_967 + 500.0)


def test_outputs_that_change_for_another_reason_time_nothing() -> None:
    """Disarmed, the outputs show their disarmed pulse while neutral overrides go out; at
    arming they take the neutral sent long before: that change is the arming's, not a
    sample (it gave a 200 ms actuation at a flight's start). The next override, followed,
    is one."""
    meter = DelayMeter(OUTPUTS)
    meter.on_attitude(10_000, 10.0, 0)
    meter.on_override({9: 1500}, 10.0)
    meter.on_servo_output_raw(_servo(10_010_000, 0))  # disarmed: no pulse
    meter.on_servo_output_raw(_servo(10_200_000, 1500))  # armed 200 ms later
    assert meter.delays().actuation_samples == 0
    meter.on_override({9: 1550}, 10.2)
    meter.on_servo_output_raw(_servo(10_240_000, 1500))
    meter.on_servo_output_raw(_servo(10_260_000, 1550))
    assert meter.delays().actuation_samples == 1
    assert meter.actuation_ms == pytest.approx(50.0)


def test_answers_that_are_not_delays_are_not_samples() -> None:
    """A corrupted TIMESYNC answer (tc1 a day off) or an output seen before it was sent is
    dropped: one bad message cannot set the horizon the compensation predicts over."""
    meter = DelayMeter(OUTPUTS, timesync_period_s=0.1)
    (request,) = meter.on_attitude(10_000, 0.0, 1)
    meter.on_timesync(mav.MAVLink_timesync_message(86_400 * 10**12, request.ts1), 0.01)
    assert meter.delays().transport_samples == 0
    (request,) = meter.on_attitude(10_100, 0.1, 2)
    meter.on_timesync(mav.MAVLink_timesync_message(10_102 * 10**6, request.ts1), 0.11)
    assert meter.transport_ms == pytest.approx(2.0)


@pytest.mark.parametrize("local_clock_is_vehicle_time", [True, False])
def test_the_present_counts_local_time_only_when_the_vehicle_clock_runs_meanwhile(
    local_clock_is_vehicle_time: bool,
) -> None:
    # An ATTITUDE stamped 1000 ms arrived at t = 10 s; 25 ms later the present is 1025 ms on a
    # vehicle, and still 1000 ms against a lockstep simulator, whose clock waits for the daemon.
    meter = DelayMeter(
        (Passthrough(1, 9),), local_clock_is_vehicle_time=local_clock_is_vehicle_time
    )
    meter.on_attitude(1000, 10.0, 10_000_000_000)
    present_ms = meter.present_ms(10.025)
    assert present_ms == pytest.approx(1025.0 if local_clock_is_vehicle_time else 1000.0, abs=1e-9)
