"""When the lockstep clock takes a step: one per override from the GCS, a fallback otherwise.

Pure: the shell tells it the wall time of each event (its monotonic clock, seconds) and asks
when the fallback is due. The rule, for a client that answers each state (telemetry of a
step) with one override:

1. An override from the GCS id is applied at the present step at once. It then takes the
   next step, unless steps are owed (rule 3): then it pays one and takes none.
2. When no step was taken for `fallback_s` of wall time (the step divided by the speed), the
   fallback takes one on the outputs as they are: the client is late, or silent.
3. A fallback step taken while the client is late, i.e. within `reply_s` (plus the fallback
   period) of its last override, is owed: the client is still computing on an earlier state
   and will answer that one and then each state the fallback sent meanwhile, in order. Those
   answers take no step; the answer to the newest state takes the next one. So after a late
   reply every override is again answered by exactly one step, and step k runs on the answer
   to state k. The fallback steps themselves ran on the old command, as they would have in
   real time at that speed.
4. While owed steps are being paid, each next override may take up to `fallback_s + reply_s`.
   If none comes in that time, the client has answered the newest state already (it answers
   only the newest, or was silent rather than late): nothing more is owed, and the fallback
   takes the step its last override was waiting for.
5. A fallback step with no override within `fallback_s + reply_s` before it is not owed: the
   client is silent (idle, or gone), and nothing it sends later answers those states.

Without the owed count, one late reply would leave every later override a step (or several)
behind its state for the rest of the run: the fallback step has already sent the next state,
and each override would then step once more.
"""

from __future__ import annotations


class LockstepPacer:
    """The lockstep rule above; `fallback_s` and `reply_s` are wall seconds (> 0, >= 0)."""

    def __init__(self, fallback_s: float, reply_s: float, now_s: float) -> None:
        self._fallback_s = fallback_s
        self._window_s = fallback_s + reply_s
        self._last_step_s = now_s
        self._last_override_s: float | None = None
        self._owed = 0
        self._paid_since_step = False

    @property
    def owed(self) -> int:
        """Overrides still to come that take no step (rule 3)."""
        return self._owed

    def on_override(self, now_s: float) -> bool:
        """An override from the GCS id arrived and was applied; True: take the step now."""
        self._last_override_s = now_s
        if self._owed > 0:
            self._owed -= 1
            self._paid_since_step = True
            return False
        self._stepped(now_s)
        return True

    def deadline_s(self) -> float:
        """Wall time at which the fallback step is due if no override takes one before."""
        if self._paid_since_step and self._last_override_s is not None:
            return self._last_override_s + self._window_s
        return self._last_step_s + self._fallback_s

    def on_fallback(self, now_s: float) -> None:
        """The deadline has passed: the caller takes the fallback step."""
        if self._paid_since_step:
            self._owed = 0
        elif self._last_override_s is not None and now_s - self._last_override_s <= self._window_s:
            self._owed += 1
        else:
            self._owed = 0
        self._stepped(now_s)

    def _stepped(self, now_s: float) -> None:
        self._last_step_s = now_s
        self._paid_since_step = False
