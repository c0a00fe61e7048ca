"""The margin computed from what the daemon measures (`rov_companion.daemon.margin_watch`) and
the thrusters' lag as a vehicle property (`thrusters.lag_s`).

References are written out by hand from the module docstrings: the delays the linearised loop
gets for a set of measured figures, and the margin `control.margin.loop_margin` gives for them.
"""

from __future__ import annotations

import dataclasses
import re
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import yaml

from rov_companion.control.identify import (
    EXTRA_PARAMETERS,
    PARAMETERS,
    Estimate,
    FitResult,
    KnownRigidBody,
)
from rov_companion.control.margin import LoopDelays, MarginResult, loop_margin
from rov_companion.control.model import HorizontalModel
from rov_companion.daemon.config import ServiceConfig
from rov_companion.daemon.config_files import load_vehicle_config, parse_service_config
from rov_companion.daemon.delays import DelayMeter, horizon_ms
from rov_companion.daemon.identified_file import identified_vehicle_text
from rov_companion.daemon.margin_watch import (
    DAEMON_MAX_ADDED_S,
    MarginWatch,
    Measured,
    basis_for,
    margin_basis_text,
    margin_for,
    thruster_lag,
)
from rov_companion.daemon.strict_yaml import ConfigError
from rov_companion.ground.protocol import ACTUATION_SOURCES, LAG_SOURCES
from tests.unit.test_delays import OUTPUTS, _fly
from tests.unit.test_service_core import CONFIGS, service_config

AGE_S, TRANSPORT_S, ACTUATION_S = 0.15, 0.02, 0.05


def _reference(config: ServiceConfig, delays: LoopDelays, observer: bool = True) -> MarginResult:
    cp = config.vehicle.controller
    model = HorizontalModel(cp.rigid_body, cp.geometry)
    return loop_margin(model, cp.mpc, config.estimator, delays, observer=observer,
                       max_added_s=DAEMON_MAX_ADDED_S)  # fmt: skip


def test_the_measured_delays_make_the_loop_delays_written_out_by_hand() -> None:
    """Position 150 ms old on its stamps, transport 20 ms, actuation 50 ms measured, the
    compensation fed by them (actuation_latency_s null): x, y are 170 ms old, yaw 20 ms
    (the attitude's stamp is the present the daemon reads), 20 ms of each unseen in the
    stamps; the horizon is 70 ms past the newest stamp, 50 ms past the measurement ages."""
    config = service_config()
    assert config.compensation.actuation_latency_s is None
    basis = basis_for(config, Measured(AGE_S, TRANSPORT_S, ACTUATION_S), compensated=True)
    d = basis.delays()
    assert d.measurement_s == pytest.approx((0.17, 0.17, 0.02), abs=1e-12)
    assert (d.actuation_s, d.thruster_lag_s, d.transport_s) == (0.05, 0.0, 0.02)
    assert d.compensated_s == pytest.approx(0.05, abs=1e-12)
    assert basis.horizon_s == pytest.approx(0.07, abs=1e-12)
    assert (basis.actuation_source, basis.lag_source) == ("measured", "unknown")
    result = margin_for(config, AGE_S, TRANSPORT_S * 1e3, ACTUATION_S * 1e3)
    assert result is not None and result.compensated
    assert [a.total_delay_s for a in result.axes] == pytest.approx([0.22, 0.22, 0.07])
    hand = LoopDelays((0.17, 0.17, 0.02), 0.05, 0.0, 0.05, 0.02)
    assert result.margin_s == pytest.approx(_reference(config, hand).margin_s, abs=1e-9)


def test_the_overrides_and_the_compensations_own_figure() -> None:
    """compensation.actuation_latency_s sets what is bridged, not the plant's delay (measured,
    50 ms); margin.actuation_delay_s sets the plant's; before a measurement the compensation's
    figure stands for it."""
    fixed = service_config(compensation={"actuation_latency_s": 0.03})
    b = basis_for(fixed, Measured(AGE_S, TRANSPORT_S, ACTUATION_S), compensated=True)
    assert b.actuation_s == ACTUATION_S and b.actuation_source == "measured"
    assert b.horizon_s == pytest.approx(0.05) and b.delays().compensated_s == pytest.approx(0.03)
    # The compensation short of the plant's delay by 20 ms leaves less margin than a matched one.
    matched = basis_for(service_config(), Measured(AGE_S, TRANSPORT_S, ACTUATION_S), True)
    short = _reference(fixed, b.delays()).margin_s
    assert short < _reference(fixed, matched.delays()).margin_s
    early = basis_for(fixed, Measured(AGE_S, TRANSPORT_S, None), compensated=True)
    assert (early.actuation_s, early.actuation_source) == (0.03, "compensation_setting")
    over = service_config(margin={"actuation_delay_s": 0.08})
    b = basis_for(over, Measured(AGE_S, None, ACTUATION_S), compensated=True)
    assert (b.actuation_s, b.actuation_source, b.transport_s) == (0.08, "margin_override", 0.0)
    none = basis_for(service_config(), Measured(AGE_S), compensated=False)
    assert (none.actuation_s, none.actuation_source, none.delays().compensated_s) == (
        0.0, "unmeasured", None)  # fmt: skip
    assert set(ACTUATION_SOURCES) == {"unmeasured", "measured", "margin_override",
                                      "compensation_setting"}  # fmt: skip


@pytest.mark.parametrize(
    ("transport_ms", "actuation_ms", "fixed_s", "expected_ms"),
    [
        (None, None, None, 0),
        (20.4, 50.2, None, 71),
        (20.0, 50.0, 0.03, 50),
        (900.0, 300.0, None, 1000),
        (-3.0, None, None, 0),
    ],
)
def test_the_horizon_the_step_and_the_margin_share(
    transport_ms: float | None, actuation_ms: float | None, fixed_s: float | None,
    expected_ms: int,
) -> None:  # fmt: skip
    assert horizon_ms(transport_ms, actuation_ms, fixed_s) == expected_ms


def test_the_compensation_bridges_transport_as_it_bridges_a_stamped_age() -> None:
    """With pairing and prediction, x's loop is the same whether 40 ms of its measurement age
    shows in the stamps or is the link's transport: the prediction bridges both from the
    sample's instant and the paired observer runs on the samples' instants (the estimator's
    filter, the one place the difference enters, is not in x's control path then)."""
    config = service_config()
    seen = LoopDelays((0.19, 0.19, 0.0), 0.05, 0.0, compensated_s=0.05)
    unseen = LoopDelays((0.19, 0.19, 0.04), 0.05, 0.0, compensated_s=0.05, transport_s=0.04)
    a, b = _reference(config, seen), _reference(config, unseen)
    assert b.axes[0].margin_s == pytest.approx(a.axes[0].margin_s, abs=2e-3)
    assert b.axes[0].spectral_radius == pytest.approx(a.axes[0].spectral_radius, abs=1e-9)
    # Uncompensated, the estimator moves the sample over the age it sees only: the transport
    # the stamps hide is not moved over, and the loop is not the same.
    bare_seen = _reference(config, dataclasses.replace(seen, compensated_s=None), False)
    bare_unseen = _reference(config, dataclasses.replace(unseen, compensated_s=None), False)
    assert abs(bare_seen.axes[0].spectral_radius - bare_unseen.axes[0].spectral_radius) > 1e-3
    with pytest.raises(ValueError, match="transport_s"):
        LoopDelays((0.1, 0.1, 0.0), transport_s=0.02)


def test_moved_is_the_threshold_on_any_figure_or_a_first_measurement() -> None:
    base = Measured(0.15, 0.02, 0.05)
    assert not base.moved(Measured(0.155, 0.025, 0.045), 0.01)
    assert base.moved(Measured(0.15, 0.02, 0.065), 0.01)
    assert base.moved(Measured(0.15, 0.035, 0.05), 0.01)
    assert base.moved(Measured(0.17, 0.02, 0.05), 0.01)
    assert Measured(0.15, None, None).moved(Measured(0.15, 0.0, None), 0.01)


# ------------------------------------------------------------------ the thrusters' lag


def test_the_thruster_lag_and_its_source() -> None:
    assert thruster_lag(service_config()) == (0.0, "unknown")
    assert thruster_lag(service_config({"thrusters": {"lag_s": 0.12}})) == (0.12, "vehicle_file")
    both = service_config({"thrusters": {"lag_s": 0.12}}, margin={"thruster_lag_s": 0.05})
    assert thruster_lag(both) == (0.05, "config")
    assert LAG_SOURCES.index("identified") == 3
    b = basis_for(service_config({"thrusters": {"lag_s": 0.12}}), Measured(0.1), True)
    assert b.delays().thruster_lag_s == 0.12
    assert "thruster lag 120 ms (vehicle_file)" in margin_basis_text(
        service_config({"thrusters": {"lag_s": 0.12}}), 0.1
    )


def test_a_thruster_lag_lowers_the_margin() -> None:
    """The same loop with a 100 ms lag after its delay takes less added delay (the lag's phase
    loss), as `control.margin` models it (the in-process check is tests/margin_flights.py)."""
    plain = margin_for(service_config(), 0.1, 0.0, 50.0)
    lagged = margin_for(service_config({"thrusters": {"lag_s": 0.1}}), 0.1, 0.0, 50.0)
    assert plain is not None and lagged is not None
    assert lagged.margin_s < plain.margin_s - 0.01


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (-0.1, "lag_s: must be in [0, 1] s or null"),
        (1.5, "lag_s: must be in [0, 1] s or null"),
        ("fast", "vehicle.thrusters.lag_s"),
    ],
)
def test_a_wrong_thruster_lag_is_refused_naming_the_key(value: object, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        service_config({"thrusters": {"lag_s": value}})


def test_a_misspelled_lag_key_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"vehicle\.thrusters\.lag: unknown key"):
        service_config({"thrusters": {"lag": 0.1}})
    with pytest.raises(ConfigError, match="thruster_lag_s"):
        service_config(margin={"thruster_lag_s": 2.0})


def _fit(lag_refused: str = "") -> FitResult:
    """A fit result as `identify` has it (values of the order the BlueROV2 gives)."""
    values = dict(
        zip(PARAMETERS, (20.0, 21.0, 0.6, 13.7, 5.0, 1.0, 141.0, 217.0, 1.5), strict=True)
    ) | dict(
        zip(EXTRA_PARAMETERS, (1.0, 0.083, 0.1, -0.1, 0.01, 0.1, 0.2, -0.1, 0.5, 0.3), strict=True)
    )
    estimates = {n: Estimate(n, v, 0.01 * v, "") for n, v in values.items()}
    if lag_refused:
        estimates["lag_s"] = Estimate("lag_s", 0.083, 0.2, lag_refused)
    return FitResult(estimates=estimates, residual_rms=1.0, pos_residual_rms_m=0.002,
                     yaw_residual_rms_rad=0.001, condition_number=1e3, samples=1000,
                     validation={"surge": 0.97, "sway": 0.95, "yaw": 0.91}, min_explained=0.6,
                     held_out_segments=6)  # fmt: skip


def test_the_identification_writes_the_lag_as_a_key_the_loader_reads(tmp_path: Path) -> None:
    base = CONFIGS / "vehicles" / "bluerov2.yaml"
    out = tmp_path / "identified.yaml"
    out.write_text(identified_vehicle_text(base, _fit(), KnownRigidBody(13.5), "steps.csv"))
    assert yaml.safe_load(out.read_text())["thrusters"]["lag_s"] == pytest.approx(0.083)
    assert load_vehicle_config(out).thrusters.lag_s == pytest.approx(0.083)
    data = yaml.safe_load((CONFIGS / "service.yaml").read_text())
    data["vehicle"] = str(out)
    config = parse_service_config(data, CONFIGS)
    lag, source = thruster_lag(config)
    assert lag == pytest.approx(0.083) and source == "identified"


def test_a_refused_lag_is_not_written(tmp_path: Path) -> None:
    base = CONFIGS / "vehicles" / "bluerov2.yaml"
    out = tmp_path / "identified.yaml"
    fit = _fit("relative std 2.4 > 0.25")
    out.write_text(identified_vehicle_text(base, fit, KnownRigidBody(13.5), "steps.csv"))
    assert "lag_s" not in yaml.safe_load(out.read_text())["thrusters"]
    assert load_vehicle_config(out).thrusters.lag_s is None


@pytest.mark.parametrize(("actuation_s", "transport_s"), [(0.05, 0.0), (0.05, 0.15)])
def test_the_watch_computes_for_what_the_meter_measured_of_the_sitl(
    actuation_s: float, transport_s: float
) -> None:
    """The meter measures the SITL's autopilot applying the latencies on its own clock
    (tests/unit/test_delays.py); the margin the watch computes from the measurements is the
    one of the SITL's figures within 10 ms (the meter's 10 ms, the added delay's slope 1)."""

    config = service_config()
    watch = MarginWatch(config, _fly(actuation_s, transport_s, jitter_s=0.0))
    assert watch.basis.actuation_source == "measured"
    assert abs(watch.basis.actuation_s - actuation_s) <= 0.01
    assert abs(watch.basis.transport_s - transport_s) <= 0.01
    truth = basis_for(config, Measured(0.0, transport_s, actuation_s), compensated=True)
    reference = _reference(config, truth.delays())
    assert watch.result is not None
    assert abs(watch.delay_ms - reference.binding.total_delay_s * 1e3) <= 10.0
    assert abs(watch.margin_ms - reference.margin_s * 1e3) <= 10.0
    print(
        f"\nSITL {actuation_s * 1e3:.0f}/{transport_s * 1e3:.0f} ms: margin "
        f"{watch.margin_ms:.0f} ms at {watch.delay_ms:.0f} ms (reference "
        f"{reference.margin_s * 1e3:.0f} at {reference.binding.total_delay_s * 1e3:.0f})"
    )


def test_the_watch_in_the_background_says_what_the_watch_in_the_call_says() -> None:
    """With an executor (the daemon's thread) the look hands the computation over and returns
    at once; a later look takes its result: the same verdict as computed in the call."""

    config = service_config(compensation={"pairing": False, "prediction": False})
    ages = [0.15] * 5
    inline = MarginWatch(config, DelayMeter(OUTPUTS)).watch(0.0, ages)
    assert inline.startswith("delay margin lost: unstable now"), inline
    with ThreadPoolExecutor(max_workers=1) as executor:
        watch = MarginWatch(config, DelayMeter(OUTPUTS), executor)
        before = watch.result
        assert before is not None and before.stable
        assert watch.watch(0.0, ages) == ""  # handed over
        assert watch.result is before
        said = ""
        for k in range(1, 200):
            said = watch.watch(float(k), ages)
            if said:
                break
            time.sleep(0.01)
    assert said == inline
    assert watch.result is not None and not watch.result.stable


def test_a_stop_waits_for_one_computation_of_the_present_figures_not_longer() -> None:
    """In the background, a result taken when the figures have moved since is not acted on
    (it may be a start's stale sample); the next one is, even if they moved again."""
    config = service_config(compensation={"pairing": False, "prediction": False})

    def settled(watch: MarginWatch, now_s: float, ages: list[float]) -> str:
        """A look once the computation handed over is done (polled on the wall clock)."""
        for _ in range(200):
            if watch._pending is None or watch._pending[1].done():
                break
            time.sleep(0.01)
        return watch.watch(now_s, ages)

    with ThreadPoolExecutor(max_workers=1) as executor:
        watch = MarginWatch(config, DelayMeter(OUTPUTS), executor)
        assert watch.watch(0.0, [0.15] * 5) == ""  # handed over
        assert settled(watch, 1.0, [0.17] * 5) == ""  # taken, but the age moved: held
        assert watch.result is not None and not watch.result.stable
        said = settled(watch, 2.0, [0.19] * 5)  # moved again: acted on all the same
    assert said.startswith("delay margin lost: unstable now"), said
    assert "position age 170 ms" in said
