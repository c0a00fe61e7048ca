"""How late an override acts and how late what the autopilot sends arrives.

Two delay lines, both on the simulated clock and pure (the simulator asks what is due; nothing
here reads a clock):

- actuation: an RC_CHANNELS_OVERRIDE that reaches the autopilot at t acts (sets the RC inputs,
  so the outputs and SERVO_OUTPUT_RAW show its pulses) at t + `latency_s` + U[0, `jitter_s`]:
  the autopilot's loop, the output driver and its PWM frame;
- transport: every message the autopilot sends leaves describing its instant (its stamps are
  those of the instant it was made) and arrives `latency_s` + U[0, `jitter_s`] later: a router,
  a serial link, a slow host in between.

Order is kept in each line (a later item is never due before an earlier one), as on a link.

Presets (`PRESETS`); the figures are estimates from the parts of each path, not measurements:

- `navigator`: ArduSub on the Raspberry Pi with a Navigator HAT, the companion on the same Pi.
  Transport 1 ms + up to 1 ms: UDP on the host through mavlink-router (design notes, "Typical
  links"). Actuation 3 ms + up to 20 ms: ArduSub's 400 Hz main loop (2.5 ms, its
  `SCHED_LOOP_RATE`) and the next frame of a 50 Hz PWM output (up to 20 ms; a PWM pulse is
  emitted once a frame).
- `pixhawk_usb`: a Pixhawk on a USB serial link to the companion. Transport 5 ms + up to 5 ms:
  a few ms per message at 115200-921600 baud plus the router (design notes, "Typical links");
  actuation 8 ms + up to 5 ms: the same serial hop inbound, the 400 Hz loop and a 490 Hz PWM
  frame (about 2 ms).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields
from typing import Final, Generic, TypeVar

import numpy as np

T = TypeVar("T")


@dataclass(frozen=True)
class DelayTiming:
    """A fixed delay plus a uniform random one per item."""

    latency_s: float = 0.0
    """Fixed part of the delay [s]."""
    jitter_s: float = 0.0
    """A uniform extra delay U[0, jitter_s] per item [s]."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and 0.0 <= value <= 2.0):
                raise ValueError(f"{f.name}: {value} not in [0, 2] s")

    @property
    def zero(self) -> bool:
        return self.latency_s == 0.0 and self.jitter_s == 0.0


@dataclass(frozen=True)
class LatencyConfig:
    """Actuation and transport latency of the autopilot (module docstring). `enabled: false`
    (the default): overrides act when they arrive and messages arrive when sent."""

    enabled: bool = False
    """Apply the delays below (false: none)."""
    actuation: DelayTiming = DelayTiming()
    """From an RC_CHANNELS_OVERRIDE reaching the autopilot to its pulses being output."""
    transport: DelayTiming = DelayTiming()
    """From a message leaving the autopilot (stamped with its instant) to its arrival."""


NAVIGATOR_PRESET: Final = LatencyConfig(
    enabled=True,
    actuation=DelayTiming(latency_s=0.003, jitter_s=0.02),
    transport=DelayTiming(latency_s=0.001, jitter_s=0.001),
)
PIXHAWK_USB_PRESET: Final = LatencyConfig(
    enabled=True,
    actuation=DelayTiming(latency_s=0.008, jitter_s=0.005),
    transport=DelayTiming(latency_s=0.005, jitter_s=0.005),
)
PRESETS: Final = {"navigator": NAVIGATOR_PRESET, "pixhawk_usb": PIXHAWK_USB_PRESET}


class DelayLine(Generic[T]):
    """Items in, each due `timing` after it entered, out in order (module docstring)."""

    def __init__(self, timing: DelayTiming, rng: np.random.Generator) -> None:
        self._timing = timing
        self._rng = rng
        self._items: deque[tuple[int, T]] = deque()
        self._last_due_us = -1

    def __len__(self) -> int:
        return len(self._items)

    def push(self, now_us: int, item: T, jitter: bool = True) -> int:
        """`item` entered at `now_us`; returns the instant it is due [us]. `jitter` False: the
        fixed delay only, and no random draw."""
        t = self._timing
        extra_s = float(self._rng.uniform(0.0, t.jitter_s)) if jitter and t.jitter_s > 0.0 else 0.0
        due = max(now_us + round((t.latency_s + extra_s) * 1e6), self._last_due_us)
        self._last_due_us = due
        self._items.append((due, item))
        return due

    def next_due_us(self) -> int | None:
        """When the oldest item is due, or None when empty."""
        return self._items[0][0] if self._items else None

    def due_items(self) -> list[tuple[int, T]]:
        """Every (due, item) waiting, oldest first (not removed)."""
        return list(self._items)

    def pop_due(self, now_us: int) -> list[T]:
        """The items due at or before `now_us`, oldest first."""
        out = []
        while self._items and self._items[0][0] <= now_us:
            out.append(self._items.popleft()[1])
        return out

    def clear(self) -> None:
        self._items.clear()
