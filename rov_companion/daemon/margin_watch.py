"""The loop's delay margin as the daemon keeps it (`rov_companion.control.margin`).

Computed when the daemon starts (with the configured delays), again at a start command and,
while flying, once a second (`watch`) when the median position age differs from the one
computed by more than `margin.recompute_threshold_s`; never in the control step (a
computation takes 15-60 ms). A loop outside its margin is refused before it is flown, and
stopped (neutral) with the reason when a delay that grew takes it outside while flying, before
the loop guard would see it oscillate (or, with `margin.on_outside: warn`, flown with a
warning); the refusal names the settings that would keep it inside: the DOBMPC's
finite-difference observer loop cannot be slowed by the MPC's weights (`control.margin`), so
the remedies are the delay compensation or the MPC baseline.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence

from rov_companion.control.estimator import EstimatorParams
from rov_companion.control.margin import LoopDelays, MarginResult, loop_margin
from rov_companion.control.model import HorizontalModel
from rov_companion.daemon.config import ServiceConfig

# The daemon looks for the margin up to this much more delay [s] (the cost grows with it).
DAEMON_MAX_ADDED_S = 0.5
# While flying, the position's age is looked at this often [s] (monotonic clock).
WATCH_PERIOD_S = 1.0


def margin_for(config: ServiceConfig, position_age_s: float) -> MarginResult | None:
    """The margin of the configured loop with the position `position_age_s` old (None for
    the PID controller or with `margin.enabled` off)."""
    if not config.margin.enabled or config.loop.controller == "pid":
        return None
    return _margin(config, config.loop.controller == "dobmpc", _compensated(config),
                   position_age_s)  # fmt: skip


def _compensated(config: ServiceConfig) -> bool:
    c = config.compensation
    return c.pairing and c.prediction


def _margin(config: ServiceConfig, observer: bool, compensated: bool,
            position_age_s: float) -> MarginResult:  # fmt: skip
    cp = config.vehicle.controller
    m = config.margin
    # compensation.actuation_latency_s null: the daemon measures it (`daemon.delays`); the
    # margin, computed from the configuration, takes 0 for it then.
    fixed = config.compensation.actuation_latency_s or 0.0
    actuation = m.actuation_delay_s
    if actuation is None:
        actuation = fixed
    delays = LoopDelays(
        measurement_s=(position_age_s, position_age_s, 0.0),
        actuation_s=actuation,
        thruster_lag_s=m.thruster_lag_s,
        compensated_s=fixed if compensated else None,
    )
    estimator: EstimatorParams = config.estimator
    return loop_margin(HorizontalModel(cp.rigid_body, cp.geometry), cp.mpc, estimator, delays,
                       observer=observer, max_added_s=DAEMON_MAX_ADDED_S)  # fmt: skip


def remedies(config: ServiceConfig, position_age_s: float) -> str:
    """What would keep the loop inside its margin at this delay, as a sentence ("" if none)."""
    found = []
    if config.loop.controller == "dobmpc" and not _compensated(config):
        r = _margin(config, True, True, position_age_s)
        if r.stable:
            ms = r.margin_s * 1e3
            found.append(f"compensation pairing+prediction ({ms:.0f} ms margin)")
    if config.loop.controller != "mpc":
        r = _margin(config, False, False, position_age_s)
        if r.stable:
            found.append(f"controller mpc ({r.margin_s * 1e3:.0f} ms margin)")
    return " or ".join(found)


class MarginWatch:
    """The margin computed last, for which position age, and the start's verdict."""

    def __init__(self, config: ServiceConfig) -> None:
        self.config = config
        self.position_age_s = 0.0
        self.result = margin_for(config, 0.0)
        self._next_watch_s = 0.0

    @staticmethod
    def median_age_s(ages_s: Sequence[float]) -> float:
        """The position age the margin is computed for: the median of the recent ones [s]."""
        return statistics.median(ages_s) if ages_s else 0.0

    def watch(self, now_s: float, ages_s: Sequence[float]) -> str:
        """While flying, once per WATCH_PERIOD_S: the margin again if the median position age
        moved by more than the threshold; why the loop is now outside it, or ""."""
        if now_s < self._next_watch_s:
            return ""
        self._next_watch_s = now_s + WATCH_PERIOD_S
        age_s = self.median_age_s(ages_s)
        if abs(age_s - self.position_age_s) <= self.config.margin.recompute_threshold_s:
            return ""
        result = self.update(age_s)
        if result is None or result.stable:
            return ""
        return f"delay margin lost: {result.text()}"

    def update(self, position_age_s: float) -> MarginResult | None:
        """Recompute when the position's age moved by more than the threshold."""
        threshold = self.config.margin.recompute_threshold_s
        if abs(position_age_s - self.position_age_s) > threshold:
            self.position_age_s = position_age_s
            self.result = margin_for(self.config, position_age_s)
        return self.result

    def refusal(self, position_age_s: float) -> str:
        """Why the loop must not be flown at this delay ("" when it may)."""
        result = self.update(position_age_s)
        if result is None or result.stable:
            return ""
        fix = remedies(self.config, position_age_s)
        return f"outside the delay margin: {result.text()}" + (f"; try {fix}" if fix else "")

    @property
    def margin_ms(self) -> float:
        """The added delay the loop takes [ms] (-1: not computed)."""
        return -1.0 if self.result is None else self.result.margin_s * 1e3

    @property
    def delay_ms(self) -> float:
        """The total delay the margin was computed for [ms] (-1: not computed)."""
        return -1.0 if self.result is None else self.result.binding.total_delay_s * 1e3

    def text(self) -> str:
        return "not computed" if self.result is None else self.result.text()
