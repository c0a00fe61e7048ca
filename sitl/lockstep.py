"""When the lockstep clock takes a step: on the client's reply while it answers, on its own clock
while it is idle.

Pure: the shell tells it the wall time of each event (its monotonic clock, seconds) and asks
when the next step is due without a reply. The rule, for a client that answers each state
(telemetry of a step) with one override while it drives the vehicle (the daemon tracking,
holding, identifying, arming or stopping):

1. While the client is answering, every override from the GCS id is applied at the present
   step and takes the next step. Each state is awaited, however long its reply takes, up to
   `timeout_s` of wall time. A reply later than that is a *time-out*: the step is taken on
   the outputs as they are, counted, and the client is idle again. A time-out is never
   silent: the shell logs it and writes the count into the truth log.
2. An override that drives no channel (each one released or ignored: the daemon's release at
   the end of a stop) takes its step and makes the client idle.
3. While the client is idle (set-up, boot, EKF wait, no overrides at all) a step is taken when
   none came for `fallback_s` of wall time (the step divided by the speed), so those phases
   run at `speed` x real time. A reboot of the autopilot makes the client idle (`idle`): it
   cannot answer states that are not sent.
4. The first driving override after idleness takes no step at once: the clock may have
   stepped on its own while the client computed it, so it may answer the state before the
   newest, with the newest queued (the client answers each state in order, back to back).
   A second override within `sync_s` is that queued answer: it takes the step. When `sync_s`
   passes without one, the first answered the newest state, and the step is taken then. From
   then on step k runs on the answer to state k. Without this, a client slower than one idle
   period at its first reply stays one step behind (a silent actuation delay of a step) for
   the rest of its run. A client slower than two idle periods at its first reply is still
   one behind: the rule catches up one step, not more, so that a client that sends overrides
   of its own accord (`rov-companion neutral`) has each after its first take a step.

So no wall-clock guess decides what a step runs on while the daemon drives: step k runs on the
answer to state k, on a quiet machine and on a loaded one alike, or the run says that it did
not (the time-out count). `sync_s` bounds the one wait at each start of driving; it only needs
to exceed the time the client takes to answer a queued state.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Final

# RC_CHANNELS_OVERRIDE: 0 and UINT16_MAX leave a channel as it is; UINT16_MAX - 1 on
# channels 9..18 (and 0 on 1..8) releases it. Anything else is a pulse that drives it.
_IGNORE_OR_RELEASE: Final = frozenset({0, 65534, 65535})


def drives_a_channel(channels_us: Iterable[int]) -> bool:
    """True when an override's 18 channel values set at least one pulse (rules 2 and 3)."""
    return any(int(v) not in _IGNORE_OR_RELEASE for v in channels_us)


class LockstepPacer:
    """The lockstep rule above; `fallback_s`, `timeout_s` and `sync_s` are wall seconds (> 0)."""

    def __init__(
        self, fallback_s: float, timeout_s: float, now_s: float, sync_s: float = 0.25
    ) -> None:
        if not (fallback_s > 0.0 and timeout_s > 0.0 and sync_s > 0.0):
            raise ValueError("lockstep fallback, time-out and sync wait must be > 0 s")
        self._fallback_s = fallback_s
        self._timeout_s = timeout_s
        self._sync_s = sync_s
        self._last_s = now_s  # the last step, or (syncing) the last override
        self._answering = False
        self._syncing = False
        self._timeouts = 0
        self._queued = 0

    @property
    def answering(self) -> bool:
        """True while each state is awaited (rule 1)."""
        return self._answering

    @property
    def timeouts(self) -> int:
        """Replies that did not come within the time-out since the start (rule 1)."""
        return self._timeouts

    @property
    def queued_answers(self) -> int:
        """Second overrides within the sync wait at the starts of driving (rule 4)."""
        return self._queued

    def on_override(self, now_s: float, drives: bool) -> bool:
        """An override from the GCS id arrived and was applied; True: take the step now."""
        if not drives:
            self._answering = self._syncing = False
            self._last_s = now_s
            return True
        if self._answering:
            self._last_s = now_s
            return True
        if self._syncing:
            self._queued += 1
            self._syncing, self._answering = False, True
            self._last_s = now_s
            return True
        self._syncing = True
        self._last_s = now_s
        return False

    def deadline_s(self) -> float:
        """Wall time at which a step is due if no override takes one before."""
        if self._syncing:
            return self._last_s + self._sync_s
        return self._last_s + (self._timeout_s if self._answering else self._fallback_s)

    def on_deadline(self, now_s: float) -> bool:
        """The deadline has passed: the caller takes the step. True if it is a time-out."""
        timed_out = self._answering
        if timed_out:
            self._timeouts += 1
            self._answering = False
        elif self._syncing:
            self._syncing = False
            self._answering = True
        self._last_s = now_s
        return timed_out

    def idle(self) -> None:
        """The client cannot answer (the autopilot reboots): step on the own clock (rule 3)."""
        self._answering = self._syncing = False
