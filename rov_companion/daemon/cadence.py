"""Whether the control step waits for a position sample, from the position stream's cadence
and its phase against the attitude stream.

When positions come once per control period (ArduSub's EKF output at the stream rate), the
step waits for the period's position as well as its attitude: a step on the attitude alone
after a lost position would run the disturbance observer (eq. 7-9) on the estimator's
extrapolated velocity, which biases D_hat. When positions come more slowly than the control
period (a DVL at 2-5 Hz) or irregularly (a DVL at about 6 Hz), waiting would slow the loop to
the position rate or skip ticks, so the step follows the attitude and the estimator bridges the
gap. The cadence is the median of the last few intervals between the instants the position
samples describe (time_boot_ms) and the share of them within a quarter period of the period,
so one lost sample does not change it.

Which position is the period's depends on the phase of the two streams, which the autopilot
sets when each stream's rate is requested (a lost or retried request moves it). A position
that describes an earlier instant than the newest attitude (it came before it, or it is late)
is the period's when it arrived since the last step. A position that describes the same
instant as the newest attitude or up to a quarter period after it trails the attitude: it is
the period's only when its time is the tick's, since one that arrived just after the last step
belongs to that step's period; taking it for the next would put every step on a position
almost a period old (the stream's phase against the attitude's is the median of the last few
offsets). Pure: no clock is read here.
"""

from __future__ import annotations

import statistics
from collections import deque

# Intervals (and phase offsets) kept for the median, and how many make it count.
INTERVALS_KEPT = 8
INTERVALS_NEEDED = 3
# A stream whose median interval is above this many control periods is slower than the loop.
SLOW_FACTOR = 1.5
# A stream comes once a period when at least this share of its intervals is within a quarter
# period of the period: one lost sample does not change that, an irregular source (a DVL
# whose interval wanders by +-50 % about 1.7 periods) is not taken for it when its median
# dips to 1.5 periods.
REGULAR_SHARE = 0.75


class PositionCadence:
    """The position stream seen by the control step: arrived this period, once a period or not
    (slower, or irregular), and whether it trails the attitude stream."""

    def __init__(self, period_ms: int) -> None:
        self._period_ms = period_ms
        self._intervals_ms: deque[int] = deque(maxlen=INTERVALS_KEPT)
        self._offsets_ms: deque[int] = deque(maxlen=INTERVALS_KEPT)
        self._last_ms: int | None = None
        self._arrived = False

    def reset(self) -> None:
        """A new autopilot clock: forget the old stream."""
        self._intervals_ms.clear()
        self._offsets_ms.clear()
        self._last_ms = None
        self._arrived = False

    def position(self, time_boot_ms: int, attitude_ms: int | None) -> None:
        """An accepted position sample describing `time_boot_ms`, arriving when the newest
        attitude received describes `attitude_ms` (None: none yet)."""
        if self._last_ms is not None and time_boot_ms > self._last_ms:
            self._intervals_ms.append(time_boot_ms - self._last_ms)
        if attitude_ms is not None:
            self._offsets_ms.append(time_boot_ms - attitude_ms)
        self._last_ms = time_boot_ms
        self._arrived = True

    @property
    def slow(self) -> bool:
        """Positions do not come once a control period: more slowly (the median interval), or
        too irregularly to wait for (`REGULAR_SHARE`)."""
        intervals = self._intervals_ms
        if len(intervals) < INTERVALS_NEEDED:
            return False
        if statistics.median(intervals) > SLOW_FACTOR * self._period_ms:
            return True
        quarter = self._period_ms / 4
        regular = sum(abs(i - self._period_ms) <= quarter for i in intervals)
        return regular < REGULAR_SHARE * len(intervals)

    @property
    def trails(self) -> bool:
        """Each position describes the instant of the attitude before it, or up to a quarter
        period after it (it arrives just after that attitude)."""
        if len(self._offsets_ms) < INTERVALS_NEEDED:
            return False
        return 0 <= statistics.median(self._offsets_ms) <= self._period_ms // 4

    def ready(self, tick_ms: int, attitude_ms: int) -> bool:
        """The step for `tick_ms` need not wait for a position, the newest attitude
        describing `attitude_ms`: the stream is slower than the loop; or it trails the
        attitude and the newest position is of the tick and not older than that attitude
        (within a quarter period); or it does not trail and one arrived since the last step."""
        if self.slow:
            return True
        if self.trails:
            newest_ms = self._last_ms if self._last_ms is not None else -1
            return newest_ms >= max(tick_ms, attitude_ms) - self._period_ms // 4
        return self._arrived

    def stepped(self) -> None:
        """A step was taken: the next one waits for a new position (unless the stream is slow)."""
        self._arrived = False
