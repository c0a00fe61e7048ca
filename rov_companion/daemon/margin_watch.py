"""The loop's delay margin as the daemon keeps it (`rov_companion.control.margin`).

What the margin is computed for, and where each figure comes from (`MarginBasis`):

- measured: the position's age on arrival (the median of the recent ones, against the newest
  attitude's stamp), the transport latency of what the autopilot sends and the actuation
  latency (`daemon.delays`, TIMESYNC and SERVO_OUTPUT_RAW medians). The measurement age of x
  and y is the position's age plus the transport, of yaw the transport (the attitude's stamp
  is the present the daemon reads); the transport is the part of those ages the stamps do not
  show (`LoopDelays.transport_s`).
- configured: `margin.actuation_delay_s` replaces the measured actuation (before the first
  sample the compensation's `actuation_latency_s` stands for it, else 0);
  `margin.thruster_lag_s`, or the vehicle file's `thrusters.lag_s` (identified or written by
  hand), is the thrusters' lag (0 when neither is known).
- what the compensation bridges is its horizon exactly as the step forms it
  (`daemon.delays.horizon_ms`: the measured transport plus `compensation.actuation_latency_s`
  or the measured actuation), less the transport the measurement ages already hold.

Computed when the daemon starts and when a vehicle file is loaded, again at a start command
and, while flying, once a second (`watch`) when the position age, the transport or the
actuation differs from the one computed by more than `margin.recompute_threshold_s` (or one
of them was first measured); never in the control step (a computation takes 5-15 ms on the
2-core test machine, more on a vehicle's computer): while flying on the daemon's thread for
it (`executor`), whose result the next look takes, so a state that arrives meanwhile is not
held up (`python -m tests.margin_bench`). A loop
outside its margin is refused before it is flown, and stopped (neutral) with the reason when a
delay that grew takes it outside while flying, before the loop guard would see it oscillate
(or, with `margin.on_outside: warn`, flown with a warning); the refusal names the settings that
would keep it inside: the DOBMPC's finite-difference observer loop cannot be slowed by the
MPC's weights (`control.margin`), so the remedies are the delay compensation or the MPC
baseline.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from concurrent.futures import Executor, Future
from dataclasses import dataclass

from rov_companion.control.estimator import EstimatorParams
from rov_companion.control.margin import LoopDelays, MarginResult, loop_margin
from rov_companion.control.model import HorizontalModel
from rov_companion.daemon.config import ServiceConfig
from rov_companion.daemon.delays import DelayMeter, horizon_ms
from rov_companion.ground.protocol import ACTUATION_SOURCES, LAG_SOURCES

# The daemon looks for the margin up to this much more delay [s] (the cost grows with it).
DAEMON_MAX_ADDED_S = 0.5
# While flying, the position's age is looked at this often [s] (monotonic clock).
WATCH_PERIOD_S = 1.0
# While a margin is computed on the daemon's thread for it, the interpreter hands the GIL back
# to the event loop within this long [s] (`sys.setswitchinterval`; Python's default is 5 ms,
# which a state arriving then would wait: `python -m tests.margin_bench`).
MARGIN_SWITCH_INTERVAL_S = 0.0005


@dataclass(frozen=True)
class Measured:
    """What the daemon measured, as the margin reads it [s]; None: not measured (yet)."""

    position_age_s: float = 0.0
    transport_s: float | None = None
    actuation_s: float | None = None

    @classmethod
    def from_meter(cls, meter: DelayMeter, position_ages_s: Sequence[float]) -> Measured:
        return _measured(median_age_s(position_ages_s), meter.transport_ms, meter.actuation_ms)

    def moved(self, other: Measured, threshold_s: float) -> bool:
        """True when any figure moved by more than `threshold_s`, or was measured in one only."""
        pairs = (
            (self.position_age_s, other.position_age_s),
            (self.transport_s, other.transport_s),
            (self.actuation_s, other.actuation_s),
        )
        for a, b in pairs:
            if (a is None) != (b is None):
                return True
            if a is not None and b is not None and abs(a - b) > threshold_s:
                return True
        return False


def median_age_s(ages_s: Sequence[float]) -> float:
    """The position age the margin is computed for: the median of the recent ones [s]."""
    return statistics.median(ages_s) if ages_s else 0.0


@dataclass(frozen=True)
class MarginBasis:
    """The delays a margin is computed for [s], with where the configured ones came from."""

    position_age_s: float
    transport_s: float
    actuation_s: float
    actuation_source: str  # one of ACTUATION_SOURCES
    thruster_lag_s: float
    lag_source: str  # one of LAG_SOURCES
    horizon_s: float  # what the compensation predicts past the newest stamp (step's horizon)
    compensated: bool

    def delays(self) -> LoopDelays:
        """The linearised loop's delays (`control.margin.LoopDelays`, module docstring)."""
        t = self.transport_s
        return LoopDelays(
            measurement_s=(self.position_age_s + t, self.position_age_s + t, t),
            actuation_s=self.actuation_s,
            thruster_lag_s=self.thruster_lag_s,
            compensated_s=max(0.0, self.horizon_s - t) if self.compensated else None,
            transport_s=t,
        )

    def text(self) -> str:
        """The delays for status and check: each figure and its source."""
        comp = f", predicts {self.horizon_s * 1e3:.0f} ms ahead" if self.compensated else ""
        return (
            f"position age {self.position_age_s * 1e3:.0f} ms, transport "
            f"{self.transport_s * 1e3:.0f} ms, actuation {self.actuation_s * 1e3:.0f} ms "
            f"({self.actuation_source}), thruster lag {self.thruster_lag_s * 1e3:.0f} ms "
            f"({self.lag_source}){comp}"
        )


def basis_for(config: ServiceConfig, measured: Measured, compensated: bool) -> MarginBasis:
    """The delays of the configured loop with what was `measured` (module docstring)."""
    m, fixed = config.margin, config.compensation.actuation_latency_s
    if m.actuation_delay_s is not None:
        actuation, act_src = m.actuation_delay_s, ACTUATION_SOURCES[2]
    elif measured.actuation_s is not None:
        actuation, act_src = measured.actuation_s, ACTUATION_SOURCES[1]
    elif fixed is not None:
        actuation, act_src = fixed, ACTUATION_SOURCES[3]
    else:
        actuation, act_src = 0.0, ACTUATION_SOURCES[0]
    lag, lag_src = thruster_lag(config)
    transport_ms = None if measured.transport_s is None else measured.transport_s * 1e3
    actuation_ms = None if measured.actuation_s is None else measured.actuation_s * 1e3
    horizon_s = horizon_ms(transport_ms, actuation_ms, fixed) * 1e-3
    return MarginBasis(measured.position_age_s, measured.transport_s or 0.0, actuation, act_src,
                       lag, lag_src, horizon_s, compensated)  # fmt: skip


def thruster_lag(config: ServiceConfig) -> tuple[float, str]:
    """The thrusters' lag the margin takes [s] and its source (one of LAG_SOURCES)."""
    if config.margin.thruster_lag_s is not None:
        return config.margin.thruster_lag_s, LAG_SOURCES[1]
    lag = config.vehicle.thrusters.lag_s
    if lag is None:
        return 0.0, LAG_SOURCES[0]
    return lag, LAG_SOURCES[3] if config.vehicle_identified else LAG_SOURCES[2]


def margin_for(
    config: ServiceConfig,
    position_age_s: float,
    transport_ms: float | None = None,
    actuation_ms: float | None = None,
) -> MarginResult | None:
    """The margin of the configured loop with the position `position_age_s` old and the
    transport and actuation latency measured [ms] (None: not measured); None for the PID
    controller or with `margin.enabled` off."""
    return _result(config, _measured(position_age_s, transport_ms, actuation_ms))[0]


def margin_basis_text(
    config: ServiceConfig,
    position_age_s: float,
    transport_ms: float | None = None,
    actuation_ms: float | None = None,
) -> str:
    """What `margin_for` computes the margin for, with the sources (`MarginBasis.text`)."""
    measured = _measured(position_age_s, transport_ms, actuation_ms)
    return basis_for(config, measured, _compensated(config)).text()


def _measured(position_age_s: float, transport_ms: float | None,
              actuation_ms: float | None) -> Measured:  # fmt: skip
    def s(ms: float | None) -> float | None:
        return None if ms is None else max(0.0, ms) * 1e-3

    return Measured(position_age_s, s(transport_ms), s(actuation_ms))


def _result(config: ServiceConfig, measured: Measured) -> tuple[MarginResult | None, MarginBasis]:
    basis = basis_for(config, measured, _compensated(config))
    if not config.margin.enabled or config.loop.controller == "pid":
        return None, basis
    return _margin(config, config.loop.controller == "dobmpc", basis), basis


def _compensated(config: ServiceConfig) -> bool:
    c = config.compensation
    return c.pairing and c.prediction


def _margin(config: ServiceConfig, observer: bool, basis: MarginBasis) -> MarginResult:
    cp = config.vehicle.controller
    estimator: EstimatorParams = config.estimator
    return loop_margin(HorizontalModel(cp.rigid_body, cp.geometry), cp.mpc, estimator,
                       basis.delays(), observer=observer,
                       max_added_s=DAEMON_MAX_ADDED_S)  # fmt: skip


def remedies(
    config: ServiceConfig,
    position_age_s: float,
    transport_ms: float | None = None,
    actuation_ms: float | None = None,
) -> str:
    """What would keep the loop inside its margin at these delays, as a sentence ("" if none)."""
    return _remedies(config, _measured(position_age_s, transport_ms, actuation_ms))


def _remedies(config: ServiceConfig, measured: Measured) -> str:
    found = []
    if config.loop.controller == "dobmpc" and not _compensated(config):
        r = _margin(config, True, basis_for(config, measured, True))
        if r.stable:
            ms = r.margin_s * 1e3
            found.append(f"compensation pairing+prediction ({ms:.0f} ms margin)")
    if config.loop.controller != "mpc":
        r = _margin(config, False, basis_for(config, measured, False))
        if r.stable:
            found.append(f"controller mpc ({r.margin_s * 1e3:.0f} ms margin)")
    return " or ".join(found)


class MarginWatch:
    """The margin computed last, what it was computed for, and the start's verdict.

    `meter`: the daemon's delay measurements (transport, actuation), read at each look.
    `executor`: where `watch` computes a margin while flying (the daemon's shell gives a
    thread of its own, so that a 15-60 ms computation does not hold up the event loop and a
    control step behind it); None: in the call (deterministic, for tests in simulated time).
    The start's `refusal` always computes in the call: its answer is the command's."""

    def __init__(
        self, config: ServiceConfig, meter: DelayMeter, executor: Executor | None = None
    ) -> None:
        self.config = config
        self._meter = meter
        self._executor = executor
        self._pending: tuple[Measured, Future[tuple[MarginResult | None, MarginBasis]]] | None
        self._pending = None
        self._held = False
        self.measured = Measured.from_meter(meter, ())
        self.result, self.basis = _result(config, self.measured)
        self._next_watch_s = 0.0

    def watch(self, now_s: float, ages_s: Sequence[float]) -> str:
        """While flying, once per WATCH_PERIOD_S: the margin again if a delay moved by more
        than the threshold; why the loop is now outside it, or ""."""
        if now_s < self._next_watch_s:
            return ""
        self._next_watch_s = now_s + WATCH_PERIOD_S
        before = self.result
        if self._executor is None:
            result = self.update(ages_s)
            act = result is not before
        else:
            result, act = self._update_in_background(ages_s, self._executor)
        if not act or result is None or result.stable:
            return ""
        return f"delay margin lost: {result.text()}; {self.basis.text()}"

    def _update_in_background(
        self, ages_s: Sequence[float], executor: Executor
    ) -> tuple[MarginResult | None, bool]:
        """The computation handed to the executor, once it is done, gives the result; then a
        new one is handed over when a delay moved (the present result stays until it is done).
        Also whether to act on the result: it was just taken and is for the present figures,
        or the one taken before was not (a stop waits for one computation of the present
        figures, not longer)."""
        taken = False
        if self._pending is not None:
            measured, future = self._pending
            if not future.done():
                return self.result, False
            self._pending = None
            self.measured = measured
            self.result, self.basis = future.result()
            taken = True
        measured = Measured.from_meter(self._meter, ages_s)
        moved = measured.moved(self.measured, self.config.margin.recompute_threshold_s)
        if moved:
            self._pending = (measured, executor.submit(_result, self.config, measured))
        act = taken and (not moved or self._held)
        if taken:
            self._held = moved and not act
        return self.result, act

    def update(self, ages_s: Sequence[float]) -> MarginResult | None:
        """Recompute when a delay measured moved by more than the threshold (`Measured.moved`)."""
        measured = Measured.from_meter(self._meter, ages_s)
        if measured.moved(self.measured, self.config.margin.recompute_threshold_s):
            # A computation still in the background is for older figures: not taken.
            self._pending = None
            self.measured = measured
            self.result, self.basis = _result(self.config, measured)
        return self.result

    def refusal(self, ages_s: Sequence[float]) -> str:
        """Why the loop must not be flown at the delays measured ("" when it may)."""
        result = self.update(ages_s)
        if result is None or result.stable:
            return ""
        fix = _remedies(self.config, self.measured)
        return (f"outside the delay margin: {result.text()}" + (f"; try {fix}" if fix else "")
                + f"; {self.basis.text()}")  # fmt: skip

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
