"""The SITL process's actuation and transport latency over real UDP, real time and lockstep.

A client answers each ATTITUDE as the daemon does (TIMESYNC first when due, then an override on
ArduSub's default passthrough output SERVO9 = RCIN9, its pulse changing every time), and the
daemon's own delay meter (`rov_companion.daemon.delays`) times what comes back: the TIMESYNC
answers and SERVO_OUTPUT_RAW at 100 Hz. Reference: the latencies the SITL was started with.
About 10 s of wall time each.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.daemon.delays import DelayMeter
from rov_companion.mavlink.session_types import Passthrough

pytestmark = pytest.mark.integration


def _measure(sim: Any, seconds_wall: float, lockstep: bool) -> DelayMeter:
    conn = sim.connect()
    for msg_id, interval_us in ((30, 100_000), (36, 10_000)):
        conn.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                   interval_us, 0, 0, 0, 0, 0)  # fmt: skip
    meter = DelayMeter((Passthrough(9, 9),), timesync_period_s=0.3, window=15)
    k = 0
    end_s = time.monotonic() + seconds_wall
    while time.monotonic() < end_s:
        msg = conn.recv_match(blocking=True, timeout=1.0)
        if msg is None or msg.get_srcSystem() != 1:
            continue
        now_s = time.monotonic()
        kind = msg.get_type()
        if kind == "ATTITUDE":
            for request in meter.on_attitude(int(msg.time_boot_ms), now_s, time.monotonic_ns()):
                conn.mav.send(request)
            k += 1
            pwm = 1500 + 20 * (k % 10)
            chans = [65535] * 8 + [pwm] + [0] * 9
            conn.mav.rc_channels_override_send(1, 1, *chans)
            meter.on_override({9: pwm}, now_s)
        elif kind == "TIMESYNC":
            meter.on_timesync(msg, now_s)
        elif kind == "SERVO_OUTPUT_RAW":
            meter.on_servo_output_raw(msg)
    assert k > 20 if not lockstep else k > 50
    return meter


@pytest.mark.parametrize("lockstep", [False, True], ids=["realtime", "lockstep"])
def test_the_latencies_applied_are_those_measured(
    sitl_factory: Callable[..., Any], lockstep: bool
) -> None:
    overrides = {
        "latency": {
            "enabled": True,
            "actuation": {"latency_s": 0.05},
            "transport": {"latency_s": 0.12},
        },
        # Real time in 10 ms steps: the arrivals between steps are on the wall clock.
        "clock": {"realtime_step_s": 0.01},
    }
    sim = sitl_factory(overrides, lockstep=lockstep)
    d = _measure(sim, 8.0, lockstep).delays()
    print(f"\n{'lockstep' if lockstep else 'real time'}: {d}")
    assert d.transport_samples >= 10 and d.actuation_samples >= 10
    assert d.transport_ms is not None and d.actuation_ms is not None
    # Real time: the request's way to the SITL and the client's own scheduling add a few ms.
    slack_ms = 1.0 if lockstep else 10.0
    assert 120.0 - 1.0 <= d.transport_ms <= 120.0 + slack_ms
    # SERVO_OUTPUT_RAW every 10 ms: the midpoint is within 5 ms (plus scheduling in real time).
    assert abs(d.actuation_ms - 50.0) <= 5.0 + (0.0 if lockstep else 5.0)
