"""What the autopilot's navigation reports, and when: late, slow, irregular and lossy samples.

ArduSub's EKF fuses a DVL (or an acoustic fix) that describes an instant already in the past
and reports a smoothed, lagged estimate. This model stands for that output: every report
describes an instant `latency` before it is sent, and is stamped with the time of the instant
it describes (time_boot_ms of that instant), as an EKF output fused from a late sensor is.

Per stream (position = LOCAL_POSITION_NED, attitude = ATTITUDE):

- rate: a report is due every 1 / rate_hz, each interval scaled by a uniform draw in
  [1 - irregularity, 1 + irregularity]; the report goes out at the first simulator step at or
  after it is due, so in a simulator stepping every 0.1 s a 5 Hz stream goes every 1-3 steps;
- latency: the instant described is `latency_s + U[0, jitter_s]` before the report is sent;
  stamps never go backwards (a report that would describe an instant older than the previous
  one describes the same instant plus 1 ms);
- dropouts: each report is lost with probability `dropout_probability`.

What a report carries is the navigation measurement (`sitl.sensors`, noise included) at the
instant it describes, interpolated linearly between the simulator's steps (yaw along the
shortest arc). The model is pure: the simulator records a measurement per step and asks which
reports are due; it never reads a clock.

The `dvl` preset (`DVL_PRESET`) is a Water Linked DVL A50 through BlueOS into ArduSub's EKF3:
position every 1/6 s with +-50 % irregularity (A50 update rate 5-6 Hz at 1.5-14 m altitude, 4-15
Hz over its range: Water Linked DVL A50 documentation, range mode), 150 ms + up to 50 ms late
(the protocol document's example report has time_of_transmission 189 ms after its
time_of_validity, and TCP delivery adds about 4 ms, at most 13 ms: Water Linked DVL protocol
documentation), 2 % of reports lost; attitude every 0.1 s on time (it comes from the IMU at the
autopilot's loop rate, not from the DVL).
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass, fields
from typing import Final, Literal

import numpy as np

from sitl.sensors import NavMeasurement, wrap_pi

StreamKind = Literal["position", "attitude"]


@dataclass(frozen=True)
class StreamTiming:
    """Rate, irregularity, latency, jitter and loss of one reported stream."""

    rate_hz: float = 10.0
    """Reports per second [Hz]."""
    irregularity: float = 0.0
    """Each interval is scaled by U[1 - a, 1 + a] (0: regular)."""
    latency_s: float = 0.0
    """How long before it is sent the reported instant is (stamped with that instant's time_boot_ms)
    [s]."""
    jitter_s: float = 0.0
    """A uniform extra latency U[0, jitter_s] per report [s]."""
    dropout_probability: float = 0.0
    """Share of reports lost."""

    def __post_init__(self) -> None:
        for f in fields(self):
            if not math.isfinite(getattr(self, f.name)):
                raise ValueError(f"{f.name}: must be finite")
        if not 0.0 < self.rate_hz <= 100.0:
            raise ValueError(f"rate_hz: {self.rate_hz} not in (0, 100]")
        if not 0.0 <= self.irregularity < 1.0:
            raise ValueError(f"irregularity: {self.irregularity} not in [0, 1)")
        if not (0.0 <= self.latency_s <= 5.0 and 0.0 <= self.jitter_s <= 5.0):
            raise ValueError("latency_s: latency and jitter must be in [0, 5] s")
        if not 0.0 <= self.dropout_probability < 1.0:
            raise ValueError(f"dropout_probability: {self.dropout_probability} not in [0, 1)")


@dataclass(frozen=True)
class NavigationConfig:
    """Timing of what the autopilot reports. `enabled: false` (the default) keeps the
    autopilot's own stream scheduling: every message describes the present."""

    enabled: bool = False
    """Apply the timing below (false: each message describes the present, at its stream's rate)."""
    position: StreamTiming = StreamTiming()
    """Timing of LOCAL_POSITION_NED."""
    attitude: StreamTiming = StreamTiming()
    """Timing of ATTITUDE."""


DVL_PRESET: Final = NavigationConfig(
    enabled=True,
    position=StreamTiming(
        rate_hz=6.0, irregularity=0.5, latency_s=0.15, jitter_s=0.05, dropout_probability=0.02
    ),
    attitude=StreamTiming(rate_hz=10.0),
)
PRESETS: Final = {"dvl": DVL_PRESET}


@dataclass(frozen=True)
class NavReport:
    """One report: which stream, the instant it describes [us of simulated time], the content."""

    kind: StreamKind
    instant_us: int
    nav: NavMeasurement


def interpolate(a: NavMeasurement, b: NavMeasurement, w: float) -> NavMeasurement:
    """(1 - w) a + w b per field, yaw along the shortest arc; w in [0, 1]."""

    def mix(x: tuple[float, ...], y: tuple[float, ...]) -> tuple[float, float, float]:
        return (
            x[0] + w * (y[0] - x[0]),
            x[1] + w * (y[1] - x[1]),
            x[2] + w * (y[2] - x[2]),
        )

    return NavMeasurement(
        pos_ned_m=mix(a.pos_ned_m, b.pos_ned_m),
        vel_ned_m_s=mix(a.vel_ned_m_s, b.vel_ned_m_s),
        roll_rad=a.roll_rad + w * (b.roll_rad - a.roll_rad),
        pitch_rad=a.pitch_rad + w * (b.pitch_rad - a.pitch_rad),
        yaw_rad=wrap_pi(a.yaw_rad + w * wrap_pi(b.yaw_rad - a.yaw_rad)),
        yaw_rate_rad_s=a.yaw_rate_rad_s + w * (b.yaw_rate_rad_s - a.yaw_rate_rad_s),
    )


class _Stream:
    def __init__(self, kind: StreamKind, timing: StreamTiming, rng: np.random.Generator) -> None:
        self.kind: StreamKind = kind
        self.timing = timing
        self._rng = rng
        self._due_us: int | None = None
        self._last_instant_us: int | None = None

    @property
    def due_us(self) -> int | None:
        return self._due_us

    def _interval_us(self) -> int:
        t = self.timing
        scale = 1.0 + float(self._rng.uniform(-t.irregularity, t.irregularity))
        return max(1, round(scale * 1e6 / t.rate_hz))

    def next_instant(self, now_us: int) -> int | None:
        """The instant the report due at `now_us` describes, or None (not due, or lost)."""
        if self._due_us is None:
            self._due_us = now_us
        if now_us < self._due_us:
            return None
        self._due_us += self._interval_us()
        if self._due_us <= now_us:
            # Behind by more than an interval (a long step): do not burst.
            self._due_us = now_us + self._interval_us()
        t = self.timing
        lost = t.dropout_probability > 0.0 and self._rng.random() < t.dropout_probability
        jitter = float(self._rng.uniform(0.0, t.jitter_s)) if t.jitter_s > 0.0 else 0.0
        if lost:
            return None
        instant = now_us - round((t.latency_s + jitter) * 1e6)
        if self._last_instant_us is not None and instant <= self._last_instant_us:
            instant = self._last_instant_us + 1000
        if instant > now_us:
            return None
        self._last_instant_us = instant
        return instant

    def due_at(self, due_us: int) -> None:
        self._due_us = due_us

    def reported_until(self, instant_us: int) -> None:
        last = self._last_instant_us
        self._last_instant_us = instant_us if last is None else max(last, instant_us)


class NavigationModel:
    """`record(time_us, nav)` at every simulator step, then `reports(now_us)` (module docstring)."""

    def __init__(self, config: NavigationConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._streams = (
            _Stream("position", config.position, rng),
            _Stream("attitude", config.attitude, rng),
        )
        longest = max(s.latency_s + s.jitter_s for s in (config.position, config.attitude))
        self._keep_us = round(longest * 1e6) + 1_000_000
        self._history: deque[tuple[int, NavMeasurement]] = deque()

    def record(self, time_us: int, nav: NavMeasurement) -> None:
        """The measurement of the present step (times must increase)."""
        if self._history and time_us <= self._history[-1][0]:
            self._history[-1] = (time_us, nav)
            return
        self._history.append((time_us, nav))
        while len(self._history) > 2 and self._history[1][0] < time_us - self._keep_us:
            self._history.popleft()

    def at(self, instant_us: int) -> NavMeasurement:
        """The recorded measurement at `instant_us`, interpolated (held at the ends)."""
        h = self._history
        if not h:
            raise ValueError("no measurement recorded yet")
        if instant_us <= h[0][0]:
            return h[0][1]
        for (t0, a), (t1, b) in itertools.pairwise(h):
            if instant_us <= t1:
                return interpolate(a, b, (instant_us - t0) / (t1 - t0))
        return h[-1][1]

    def reported_until(self, instant_us: int) -> None:
        """Reports up to `instant_us` went out by other means (the autopilot's own streams while
        the world was held still): the next of each stream describes a later instant."""
        for stream in self._streams:
            stream.reported_until(instant_us)

    def attitude_due(self, due_us: int) -> None:
        """The next attitude report is due at `due_us` (the intervals go on from there): the
        simulator keeps the held world's schedule when the world moves again."""
        self._streams[1].due_at(due_us)

    def next_due_us(self) -> int | None:
        """When the next report of any stream is due (None before the first `reports`)."""
        due = [s.due_us for s in self._streams if s.due_us is not None]
        return min(due) if due else None

    def reports(self, now_us: int) -> list[NavReport]:
        """The reports due at `now_us`, position first (ArduSub's stream order)."""
        out = []
        for stream in self._streams:
            instant = stream.next_instant(now_us)
            if instant is not None:
                out.append(NavReport(stream.kind, instant, self.at(instant)))
        return out
