"""Late, slow and noisy navigation over MAVLink (real SITL and daemon, lockstep, 120 s flights).

Figures measured on the SITL's truth over [30 s, 120 s] (README, "Late position samples"):
150 ms late every 0.1 s 1.65 mm; 150 ms late at 5 Hz with 1 cm noise DOBMPC 3.97 mm (4.1-4.9 mm
over runs of earlier code), the MPC baseline 50 mm. Each flight takes 20-90 s of wall time.
"""

from pathlib import Path

import numpy as np
import pytest

from tests.navigation_flights import CASES, fly

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _case(label: str, controller: str):
    return next(c for c in CASES if c.label == label and c.controller == controller)


def _steps_every_100_ms(periods_ms: np.ndarray) -> None:
    # The first steps follow the arming overrides' phase; from then on, one every 0.1 s.
    assert np.median(periods_ms) == 100.0
    assert np.mean(periods_ms == 100.0) >= 0.99, periods_ms


def test_150_ms_late_every_100_ms(tmp_path: Path) -> None:
    f = fly(_case("150 ms late, 10 Hz", "dobmpc"), tmp_path)
    assert not f.stopped, f.stopped
    print(f"DOBMPC, 150 ms late, 10 Hz: RMS {f.pos_rms_m * 1e3:.2f} mm")
    assert f.pos_rms_m <= 0.005  # target 5 mm
    assert f.pos_rms_m <= 0.0025  # the README's 1.65 mm, within 50 %
    _steps_every_100_ms(f.step_periods_ms)


def test_150_ms_late_5_hz_noisy_against_the_mpc_baseline(tmp_path: Path) -> None:
    dob = fly(_case("150 ms late, 5 Hz, 1 cm", "dobmpc"), tmp_path / "dobmpc")
    mpc = fly(_case("150 ms late, 5 Hz, 1 cm", "mpc"), tmp_path / "mpc")
    assert not dob.stopped and not mpc.stopped, (dob.stopped, mpc.stopped)
    print(
        f"150 ms late, 5 Hz, 1 cm: DOBMPC RMS {dob.pos_rms_m * 1e3:.2f} mm, "
        f"MPC {mpc.pos_rms_m * 1e3:.2f} mm ({mpc.pos_rms_m / dob.pos_rms_m:.1f}x)"
    )
    assert dob.pos_rms_m <= 0.015  # target 15 mm
    assert dob.pos_rms_m <= 0.0058  # the README's 3.97 mm, within 45 %
    assert 0.035 <= mpc.pos_rms_m <= 0.065  # the README's 50 mm, within 30 %
    assert mpc.pos_rms_m >= 5.0 * dob.pos_rms_m  # target 5x (measured 12.5x)
    _steps_every_100_ms(dob.step_periods_ms)
    _steps_every_100_ms(mpc.step_periods_ms)


def test_dvl_preset_steps_every_100_ms(tmp_path: Path) -> None:
    """The `dvl` preset (an irregular position about every 1/6 s, late): the step follows the
    attitude, one every 100 ms (the README: one tick skipped in 1199), and DOBMPC tracks
    (the README's 7.2 mm, within 50 %)."""
    f = fly(_case("dvl preset, 1 cm", "dobmpc"), tmp_path)
    assert not f.stopped, f.stopped
    off = int(np.sum(f.step_periods_ms != 100.0))
    print(f"DOBMPC, dvl preset: RMS {f.pos_rms_m * 1e3:.2f} mm, {off} steps off 100 ms")
    _steps_every_100_ms(f.step_periods_ms)
    assert f.pos_rms_m <= 0.011
