"""The predicted delay margin against flown ones (`tests.margin_flights`): in-process flights
of the paper's circle with the SITL's truth plant (its thrusters without and with a 50 ms
first-order lag) and navigation model, the position late by
the predicted critical latency minus and plus a band. Stable below: the commanded force
changes step to step by well under a newton (RMS); unstable above: by newtons (a limit
cycle, bounded by the STA's and the thrust limits' saturation)."""

from __future__ import annotations

import pytest

from tests.margin_flights import Case, flown, predicted_s

CALM_N = 0.5
OSCILLATING_N = 2.0


@pytest.mark.slow
@pytest.mark.parametrize(
    ("case", "band_s"),
    [
        (Case("dobmpc", 0), 0.015),
        (Case("mpc", 0), 0.02),
        (Case("dobmpc", 0, thruster_lag_s=0.05), 0.015),
        (Case("mpc", 0, thruster_lag_s=0.05), 0.015),
    ],
    ids=["dobmpc", "mpc", "dobmpc-lag-50ms", "mpc-lag-50ms"],
)
def test_the_loop_goes_unstable_within_the_band_of_the_predicted_latency(
    case: Case, band_s: float
) -> None:
    critical_s = predicted_s(case)
    below = flown(case, critical_s - band_s)[1]
    above = flown(case, critical_s + band_s)[1]
    band_ms = band_s * 1e3
    print(f"\n{case.controller}: predicted {critical_s * 1e3:.0f} ms; force step RMS "
          f"{below:.3f} N at -{band_ms:.0f} ms, {above:.3f} N at +{band_ms:.0f} ms")  # fmt: skip
    assert below < CALM_N
    assert above > OSCILLATING_N


@pytest.mark.slow
def test_the_compensated_loops_narrow_unstable_window_is_flown_where_predicted() -> None:
    """The compensated DOBMPC's linear loop is unstable only in a narrow window about 0.30 s
    of position latency (spectral radius 1.0006; 0.95 at 0.29 s and 0.31 s): the flight at
    the predicted latency oscillates, the ones 20 ms either side do not."""
    case = Case("dobmpc", 3)
    critical_s = predicted_s(case)
    assert critical_s == pytest.approx(0.299, abs=0.005)
    at = flown(case, critical_s)[1]
    sides = [flown(case, critical_s + d)[1] for d in (-0.02, 0.02)]
    print(f"\ncompensated: force step RMS {at:.3f} N at {critical_s * 1e3:.0f} ms, {sides} N")
    assert at > OSCILLATING_N and max(sides) < CALM_N


@pytest.mark.slow
def test_the_thruster_lag_brings_the_compensated_loops_instability_where_predicted() -> None:
    """The compensated DOBMPC with its thrusters 50 ms behind their command (what
    `thrusters.lag_s` brings to the margin): predicted unstable from 89 ms of position
    latency (0.30 s without the lag). Measured when written: force step RMS 0.086 N at 59 ms,
    24.9 N at 90 ms (a limit cycle); calm again at 150 ms (a window, as without the lag)."""
    case = Case("dobmpc", 3, thruster_lag_s=0.05)
    critical_s = predicted_s(case)
    assert critical_s == pytest.approx(0.089, abs=0.005)
    below = flown(case, critical_s - 0.03)[1]
    at = flown(case, critical_s)[1]
    print(f"\ncompensated, lag 50 ms: predicted {critical_s * 1e3:.0f} ms; force step RMS "
          f"{below:.3f} N 30 ms below, {at:.3f} N at it")  # fmt: skip
    assert below < CALM_N
    assert at > OSCILLATING_N
