"""When the lockstep clock takes a step: on the client's answer to the present state while it
drives, on its own clock while it is idle.

Pure: the shell tells it the wall time of each event (its monotonic clock, seconds), which state
an override answers when the client names it, and asks when the next step is due without a
reply. The rule, for a client that answers each state (telemetry of a step) with one override
while it drives the vehicle (the daemon tracking, holding, identifying, arming or stopping):

1. While the client drives, every override from the GCS id is applied at the present step and
   takes the next step, unless it names a state older than the present (rule 4). Each state is
   awaited, however long its reply takes, up to `timeout_s` of wall time. A reply later than
   that is a *time-out*: the step is taken on the outputs as they are, counted, and the next
   state is awaited in the same way. A second time-out in a row makes the client idle (it has
   stopped answering). A time-out is never silent: the shell logs it and writes the count into
   the truth log.
2. An override that drives no channel (each one released or ignored: the daemon's release at
   the end of a stop) takes its step and makes the client idle.
3. While the client is idle (set-up, boot, EKF wait, no overrides at all) a step is taken when
   none came for `fallback_s` of wall time (the step divided by the speed), so those phases
   run at `speed` x real time. These are *idle steps*: the shell may hold the world still in
   them (`clock.lockstep_freeze_idle`), so that how long a set-up took on the wall clock leaves
   no trace in the flight that follows. A reboot of the autopilot makes the client idle
   (`idle`): it cannot answer states that are not sent. A client that says it has handled a
   state it does not answer (a wait, rule 5, while it is idle: `on_handled`; the daemon does
   with `loop.lockstep_echo`) is *echoing*: then an idle step also waits until the present
   state has been handled, up to `timeout_s` of wall time, so what the client sends on a
   state (a TIMESYNC request, its first override) reaches the autopilot at that state's
   instant, on a loaded machine too. A state not handled within `timeout_s` is an *idle
   wait* (counted): the step is taken, and the client is taken to echo no longer until it
   says it has handled a state again.
4. A client may name the state an override answers (its time_boot_ms, `answers_ms`; the daemon
   does with `loop.lockstep_echo`). An override that answers a state older than the present
   one (an idle step sent a newer state while the client computed it) is applied but takes no
   step: the answer to the newest state is still to come, and takes it (the time-out counts
   from the latest answer). So from the first answer to the newest state on, step k runs on
   the answer to state k, whatever the wall clock did; the idle steps before it held the
   world still, if the shell holds it. An override that names no state is taken to answer
   the present one.
5. The shell ends each state it sends with a marker (the state is all out); a client that
   has no override for it (the daemon waits for a later sample: a late position) answers it
   with a *wait*: the step is taken on the outputs as they are, at once, as a time-out would
   after `timeout_s`, but counted apart and not as a fault. A wait for an older state than
   the present one takes no step; one while the client is idle says it has handled that
   state (rule 3).

So no wall-clock guess decides what a step runs on while the daemon drives: step k runs on the
answer to state k, on a quiet machine and on a loaded one alike, or the run says that it did
not (the time-out count).
"""

from __future__ import annotations

from collections.abc import Iterable
from enum import Enum
from typing import Final

# RC_CHANNELS_OVERRIDE: 0 and UINT16_MAX leave a channel as it is; UINT16_MAX - 1 on
# channels 9..18 (and 0 on 1..8) releases it. Anything else is a pulse that drives it.
_IGNORE_OR_RELEASE: Final = frozenset({0, 65534, 65535})


def drives_a_channel(channels_us: Iterable[int]) -> bool:
    """True when an override's 18 channel values set at least one pulse (rules 2 and 3)."""
    return any(int(v) not in _IGNORE_OR_RELEASE for v in channels_us)


class StepKind(Enum):
    """Why a step was taken: an answer, a time-out (rule 1), or the idle clock (rule 3)."""

    ANSWER = "answer"
    TIMEOUT = "timeout"
    IDLE = "idle"


class LockstepPacer:
    """The lockstep rule above; `fallback_s` and `timeout_s` are wall seconds (> 0)."""

    def __init__(self, fallback_s: float, timeout_s: float, now_s: float) -> None:
        if not (fallback_s > 0.0 and timeout_s > 0.0):
            raise ValueError("lockstep fallback and time-out must be > 0 s")
        self._fallback_s = fallback_s
        self._timeout_s = timeout_s
        self._last_s = now_s  # the last step
        self._answering = False
        self._timeouts = 0
        self._in_a_row = 0
        self._stale = 0
        self._waits = 0
        self._echoing = False
        self._handled = True  # the present state, by an echoing client (rule 3)
        self._idle_waits = 0

    @property
    def answering(self) -> bool:
        """True while each state is awaited (rule 1)."""
        return self._answering

    @property
    def timeouts(self) -> int:
        """Replies that did not come within the time-out since the start (rule 1)."""
        return self._timeouts

    @property
    def idle_waits(self) -> int:
        """Idle steps taken on a state an echoing client did not handle in time (rule 3)."""
        return self._idle_waits

    def on_state_sent(self) -> None:
        """A new state went out: the present one, not handled yet (rule 3)."""
        self._handled = False

    def on_handled(self, handled_ms: int, present_ms: int) -> None:
        """The client has handled the state at `handled_ms` and answers it with no override
        (rule 3); `present_ms`: the present state's. Ignored while it drives (rule 1)."""
        if self._answering:
            return
        self._echoing = True
        if handled_ms >= present_ms:
            self._handled = True

    @property
    def stale_answers(self) -> int:
        """Overrides that answered a state older than the present (rule 4)."""
        return self._stale

    @property
    def waits(self) -> int:
        """States the client answered with a wait (rule 5)."""
        return self._waits

    def on_wait(self, now_s: float, answers_ms: int, present_ms: int) -> bool:
        """The client answered the state `answers_ms` with a wait; True: take the step now
        (rule 5: the present state's, while the client drives; while it is idle, the state is
        handled, rule 3)."""
        if not self._answering:
            self.on_handled(answers_ms, present_ms)
            return False
        if answers_ms < present_ms:
            return False
        self._waits += 1
        self._in_a_row = 0
        self._last_s = now_s
        return True

    def on_override(
        self, now_s: float, drives: bool, answers_ms: int | None = None, present_ms: int = 0
    ) -> bool:
        """An override from the GCS id arrived and was applied; True: take the step now.

        `answers_ms`: the time_boot_ms of the state it answers, if the client named it;
        `present_ms`: the present state's (rule 4).
        """
        if not drives:
            self._answering = False
            self._in_a_row = 0
            self._last_s = now_s
            return True
        if answers_ms is not None and answers_ms < present_ms:
            # Driving from now on: the newest state's answer is awaited, not the idle clock,
            # and each older one answered shows the client is still catching up.
            self._stale += 1
            self._answering = True
            self._last_s = now_s
            return False
        self._answering = True
        self._in_a_row = 0
        self._last_s = now_s
        return True

    def deadline_s(self) -> float:
        """Wall time at which a step is due if no override takes one before."""
        waiting = self._answering or (self._echoing and not self._handled)
        return self._last_s + (self._timeout_s if waiting else self._fallback_s)

    def on_deadline(self, now_s: float) -> StepKind:
        """The deadline has passed: the caller takes the step, of the kind returned."""
        self._last_s = now_s
        if not self._answering:
            if self._echoing and not self._handled:
                self._idle_waits += 1
                self._echoing = False
            return StepKind.IDLE
        self._timeouts += 1
        self._in_a_row += 1
        if self._in_a_row >= 2:
            self._answering = False
            self._in_a_row = 0
        return StepKind.TIMEOUT

    def idle(self) -> None:
        """The client cannot answer (the autopilot reboots): step on the own clock (rule 3)."""
        self._answering = False
        self._in_a_row = 0
