"""The delays the daemon measures itself: transport from the autopilot, and actuation.

Pure: messages and the monotonic time [s] of the call in; TIMESYNC requests out.

- The autopilot's present, as the daemon sees it, is the newest ATTITUDE's time_boot_ms (the
  IMU's stream, stamped when it is made). A link that delivers everything late hides that
  delay from the stamps.
- Transport: a TIMESYNC request (tc1 = 0) every `timesync_period_s`, sent in the same call as
  the ATTITUDE that sets the present, so before that call's override. ArduPilot answers it
  with tc1 = its clock (AP_HAL::micros64() * 1000 ns) at the instant it handles the request
  (GCS_MAVLINK::handle_timesync). `tc1 - (stamp + local time since the stamp arrived)` is the
  age of the newest stamp when the request reached the autopilot: the transport latency of
  what the autopilot sends, plus the request's own way there (loopback or a serial hop: a few
  ms at most). TIMESYNC is used rather than SYSTEM_TIME because its tc1 is read when the
  daemon's request arrives: SYSTEM_TIME is stamped when it is made and comes over the same
  late link as everything else, so it shows no more than ATTITUDE does. The local round trip
  (answer received - request sent) is the bound kept beside it: on a link late both ways it
  is the sum of both; in a lockstep simulation it is wall time, not the simulated clock.
- Actuation: every override whose pulses differ from the one before is noted with the instant
  it was sent on the autopilot's clock (present + transport). SERVO_OUTPUT_RAW shows each
  output's pulse at its time_usec (autopilot's clock, wrapping at 2^32 us); the first one that
  shows an override's pulses on every thruster output, against the one before it, brackets the
  instant they went out: the midpoint minus the sending instant is one sample, when the outputs
  showed the override before it until then (outputs that change for another reason, a disarmed
  autopilot arming with the neutral override sent long before, time nothing). A bracket wider
  than `max_bracket_ms` (the autopilot sends SERVO_OUTPUT_RAW more slowly than asked) times
  nothing to the precision wanted and is not a sample: the actuation stays unmeasured.

Each figure is the median of its last `window` samples (robust to one late datagram).
"""

from __future__ import annotations

import statistics
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Final

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.mavlink.link import MavMessage
from rov_companion.mavlink.session_types import Passthrough

_WRAP_US: Final = 1 << 32
# Overrides awaiting their pulses; older ones are forgotten (their outputs moved on).
_MAX_PENDING: Final = 64
# A TIMESYNC answer later than this [s] is dropped (the request is forgotten).
_TIMESYNC_FORGET_S: Final = 5.0
# Samples outside these ranges [ms] are not delays but a wrong answer (a clock that jumped, a
# forged or corrupted message): not used. Slightly negative ones are measurement noise.
TRANSPORT_RANGE_MS: Final = (-20.0, 5000.0)
ACTUATION_RANGE_MS: Final = (-20.0, 2000.0)
# The longest delay the compensation predicts over [ms] (`set_actuation_latency_ms` takes
# 0-1000): the eq. 6 model over longer is not a prediction the loop can stand on.
MAX_HORIZON_MS: Final = 1000


@dataclass(frozen=True)
class MeasuredDelays:
    """The medians measured so far [ms]; None before the first sample."""

    transport_ms: float | None
    """Age of the autopilot's newest stamp on arrival (TIMESYNC, module docstring)."""
    round_trip_ms: float | None
    """TIMESYNC request to answer on the daemon's monotonic clock."""
    actuation_ms: float | None
    """From an override being sent to its pulses being output (SERVO_OUTPUT_RAW)."""
    transport_samples: int
    actuation_samples: int


def horizon_ms(
    transport_ms: float | None, actuation_ms: float | None, fixed_actuation_s: float | None
) -> int:
    """How far ahead of the newest stamp a force sent now acts [ms], as the compensation
    predicts it: the transport latency measured (0 before any) plus the actuation latency
    (`fixed_actuation_s`, `compensation.actuation_latency_s`, when set, else the measured one,
    0 before any), rounded, within [0, MAX_HORIZON_MS]. The step and the margin both use it."""
    if fixed_actuation_s is not None:
        act_ms = fixed_actuation_s * 1000.0
    else:
        act_ms = actuation_ms or 0.0
    return max(0, min(MAX_HORIZON_MS, round((transport_ms or 0.0) + act_ms)))


def _median(values: Sequence[float]) -> float | None:
    return statistics.median(values) if values else None


class DelayMeter:
    """Transport and actuation latency, measured continuously (module docstring)."""

    def __init__(
        self,
        outputs: Sequence[Passthrough],
        timesync_period_s: float = 1.0,
        window: int = 15,
        max_bracket_ms: float = 30.0,
        local_clock_is_vehicle_time: bool = True,
    ) -> None:
        """`local_clock_is_vehicle_time` False: the autopilot's clock stands still while the
        daemon computes (a lockstep simulator, `loop.lockstep_echo`), so the local time since
        the newest stamp arrived is not time on the autopilot's clock (`present_ms`), and the
        TIMESYNC requests are timed on the stamps."""
        self._outputs = tuple(outputs)
        self._local_elapses = local_clock_is_vehicle_time
        self._max_bracket_us = max_bracket_ms * 1000.0
        self._period_s = timesync_period_s
        self._transport: deque[float] = deque(maxlen=window)
        self._round_trip: deque[float] = deque(maxlen=window)
        self._actuation: deque[float] = deque(maxlen=window)
        self._stamp_ms: int | None = None
        self._stamp_rx_s = 0.0
        self._next_sync_s: float | None = None
        # ts1 [ns, monotonic] -> (sent at [s], the autopilot's present then per the stamp [ms])
        self._requests: dict[int, tuple[float, float]] = {}
        # (sent at on the autopilot's clock [us], pulse per thruster output, the pulses of the
        # override before it), oldest first
        self._pending: deque[tuple[int, tuple[int, ...], tuple[int, ...] | None]] = deque(
            maxlen=_MAX_PENDING
        )
        self._last_pwm: tuple[int, ...] | None = None
        self._last_servo_us: int | None = None
        self._last_shown: tuple[int, ...] | None = None
        self._transport_count = 0
        self._actuation_count = 0
        self._positions: deque[int] = deque(maxlen=max(2, window))

    def reset(self) -> None:
        """A new autopilot clock (a reboot): what was pending refers to the old one."""
        self._stamp_ms = None
        self._next_sync_s = None
        self._requests.clear()
        self._pending.clear()
        self._last_pwm = None
        self._last_servo_us = None
        self._last_shown = None
        self._positions.clear()

    # ----------------------------------------------------------------- what is measured
    @property
    def transport_ms(self) -> float | None:
        return _median(self._transport)

    @property
    def actuation_ms(self) -> float | None:
        return _median(self._actuation)

    @property
    def position_rate_hz(self) -> float | None:
        """Position samples per second over the latest `window` of them (their stamps)."""
        p = self._positions
        if len(p) < 2 or p[-1] <= p[0]:
            return None
        return (len(p) - 1) * 1000.0 / (p[-1] - p[0])

    def on_position(self, time_boot_ms: int) -> None:
        """A position sample accepted (its stamp: the instant it describes)."""
        self._positions.append(time_boot_ms)

    def delays(self) -> MeasuredDelays:
        return MeasuredDelays(
            self.transport_ms,
            _median(self._round_trip),
            self.actuation_ms,
            self._transport_count,
            self._actuation_count,
        )

    def present_ms(self, now_s: float) -> float | None:
        """The autopilot's clock now [ms]: the newest stamp, its age since it arrived and the
        transport latency measured (0 before any)."""
        if self._stamp_ms is None:
            return None
        elapsed_ms = (now_s - self._stamp_rx_s) * 1000.0 if self._local_elapses else 0.0
        return self._stamp_ms + elapsed_ms + (self.transport_ms or 0.0)

    # ----------------------------------------------------------------- inbound
    def on_attitude(self, time_boot_ms: int, now_s: float, now_ns: int) -> list[MavMessage]:
        """The newest present; the TIMESYNC request to send now (before any override)."""
        self._stamp_ms, self._stamp_rx_s = time_boot_ms, now_s
        # Against a lockstep simulator the requests go on the autopilot's clock, so the same
        # states carry them however fast the simulation runs.
        clock_s = now_s if self._local_elapses else time_boot_ms * 1e-3
        if self._next_sync_s is not None and clock_s < self._next_sync_s:
            return []
        self._next_sync_s = clock_s + self._period_s
        for ts1 in [k for k, (sent_s, _) in self._requests.items()
                    if now_s - sent_s > _TIMESYNC_FORGET_S]:  # fmt: skip
            del self._requests[ts1]
        ts1 = now_ns
        while ts1 in self._requests:
            ts1 += 1
        self._requests[ts1] = (now_s, float(time_boot_ms))
        return [mav.MAVLink_timesync_message(0, ts1)]

    def on_timesync(self, msg: MavMessage, now_s: float) -> None:
        """An answer (tc1 != 0) to one of the requests sent."""
        if int(msg.tc1) == 0:
            return
        request = self._requests.pop(int(msg.ts1), None)
        if request is None:
            return
        sent_s, stamp_ms = request
        transport_ms = int(msg.tc1) * 1e-6 - stamp_ms
        if not TRANSPORT_RANGE_MS[0] <= transport_ms <= TRANSPORT_RANGE_MS[1]:
            return
        self._transport.append(transport_ms)
        self._round_trip.append((now_s - sent_s) * 1000.0)
        self._transport_count += 1

    def on_override(self, pwm: Mapping[int, int], now_s: float) -> None:
        """An override sent now: `pwm` per RC channel [us]."""
        pulses = tuple(int(pwm.get(o.rc_channel, 0)) for o in self._outputs)
        present = self.present_ms(now_s)
        before = self._last_pwm
        self._last_pwm = pulses
        if present is None or pulses == before:
            return
        self._pending.append((round(present * 1000.0), pulses, before))

    def on_servo_output_raw(self, msg: MavMessage) -> None:
        """Pulses out at time_usec: the first showing of a pending override is a sample."""
        raw_us = int(msg.time_usec)
        ref_us = self._pending[-1][0] if self._pending else self._last_servo_us
        t_us = raw_us if ref_us is None else self._unwrap(raw_us, ref_us)
        previous_us, self._last_servo_us = self._last_servo_us, t_us
        shown = tuple(int(getattr(msg, f"servo{o.servo_output}_raw", 0)) for o in self._outputs)
        shown_before, self._last_shown = self._last_shown, shown
        if not self._pending:
            return
        for i in range(len(self._pending) - 1, -1, -1):
            sent_us, pulses, pulses_before = self._pending[i]
            if pulses != shown or t_us < sent_us:
                continue
            low_us = sent_us if previous_us is None else max(sent_us, previous_us)
            actuation_ms = ((low_us + t_us) / 2.0 - sent_us) / 1000.0
            in_range = ACTUATION_RANGE_MS[0] <= actuation_ms <= ACTUATION_RANGE_MS[1]
            # The outputs followed the overrides: before the bracket they showed the one sent
            # before this one (else they changed for another reason, e.g. at arming, a
            # disarmed output taking the neutral override sent long before: not a sample).
            followed = shown_before is not None and shown_before == pulses_before
            if t_us - low_us <= self._max_bracket_us and in_range and followed:
                self._actuation.append(actuation_ms)
                self._actuation_count += 1
            for _ in range(i + 1):
                self._pending.popleft()
            return

    @staticmethod
    def _unwrap(raw_us: int, ref_us: int) -> int:
        """time_usec (uint32) as the full count nearest `ref_us`."""
        base = ref_us - ref_us % _WRAP_US
        candidates = (base - _WRAP_US + raw_us, base + raw_us, base + _WRAP_US + raw_us)
        return min(candidates, key=lambda c: abs(c - ref_us))
