"""Actuation and transport latency over MAVLink (real SITL and daemon, lockstep, 120 s flights).

The shipped service file's compensation, fed by the delays the daemon measures, against what
the SITL applies (`tests.latency_flights`). Figures over [30 s, 120 s] of the SITL's truth,
measured: position 150 ms late at 5 Hz with 1 cm noise and overrides 50 ms late, DOBMPC
5.74 mm, MPC 100.8 mm; overrides 100 ms late, DOBMPC 1.11 mm; every message 150 ms late,
DOBMPC 5.31 mm (the world held still through the set-up, as in every lockstep flight). Each
flight takes 10-25 s of wall time.
"""

from pathlib import Path

import pytest

from tests.latency_flights import CASES, Flight, fly

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _case(label_start: str, controller: str):
    return next(c for c in CASES if c.label.startswith(label_start) and c.controller == controller)


def _in_step(f: Flight) -> None:
    # A time-out can leave the lockstep a step behind (an extra 100 ms of actuation delay).
    assert f.lockstep_timeouts <= f.case.lockstep_timeouts, f"{f.lockstep_timeouts} time-outs"


def _measured_within_10_ms(f: Flight) -> None:
    _in_step(f)
    assert abs(f.transport_ms - f.case.transport_ms) <= 10.0, f.transport_ms
    assert abs(f.actuation_ms - f.case.actuation_ms) <= 10.0, f.actuation_ms


def test_late_position_and_late_overrides_against_the_mpc_baseline(tmp_path: Path) -> None:
    dob = fly(_case("position 150 ms late", "dobmpc"), tmp_path / "dobmpc")
    mpc = fly(_case("position 150 ms late", "mpc"), tmp_path / "mpc")
    print(
        f"\nposition 150 ms late, overrides 50 ms late: DOBMPC {dob.pos_rms_m * 1e3:.2f} mm, "
        f"MPC {mpc.pos_rms_m * 1e3:.2f} mm; measured actuation {dob.actuation_ms:.1f} ms"
    )
    assert not dob.stopped, dob.stopped  # no guard stop
    assert dob.pos_rms_m <= 0.010  # target 10 mm
    assert not mpc.stopped, mpc.stopped
    assert mpc.pos_rms_m >= 3.0 * dob.pos_rms_m  # target 3x (measured 20x)
    _measured_within_10_ms(dob)
    _measured_within_10_ms(mpc)


def test_overrides_100_ms_late(tmp_path: Path) -> None:
    f = fly(_case("overrides 100 ms late", "dobmpc"), tmp_path)
    print(f"\noverrides 100 ms late: DOBMPC {f.pos_rms_m * 1e3:.2f} mm")
    assert not f.stopped, f.stopped  # no guard stop
    assert f.pos_rms_m <= 0.005  # target 5 mm
    _measured_within_10_ms(f)


def test_every_message_150_ms_late(tmp_path: Path) -> None:
    f = fly(_case("every message 150 ms late", "dobmpc"), tmp_path)
    print(f"\nevery message 150 ms late: DOBMPC {f.pos_rms_m * 1e3:.2f} mm, "
          f"transport measured {f.transport_ms:.1f} ms")  # fmt: skip
    assert not f.stopped, f.stopped
    assert f.pos_rms_m <= 0.015  # target 15 mm
    _measured_within_10_ms(f)
