"""The paper's closed loop in-process (circle, start [0.2, -0.5, pi/18], dt 0.1 s, N 10, 120 s).

Errors are measured on the truth state over t in [30 s, 120 s]. Targets: DOBMPC position RMS
<= 2 mm and yaw RMS <= 0.05 deg; the MPC baseline at least 10 times worse in position with a
steady yaw error (the paper's Fig. 4b).
"""

import numpy as np
import pytest

from rov_companion.sim import Scenario, run_in_process, run_metrics

SEEDS = [1, 2, 3, 4, 5, 6]


@pytest.fixture(scope="module")
def runs() -> dict[tuple[str, int], dict[str, object]]:
    out = {}
    for seed in SEEDS:
        scenario = Scenario(seed=seed)
        for name in ("dobmpc", "mpc"):
            out[(name, seed)] = run_metrics(run_in_process(name, scenario), scenario)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_dobmpc_meets_the_paper_figures(runs, seed: int) -> None:
    m = runs[("dobmpc", seed)]
    assert m["pos_err_rms_m"] <= 2e-3
    assert np.degrees(m["yaw_err_rms_rad"]) <= 0.05
    assert m["solver_failures"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_mpc_baseline_is_ten_times_worse_with_a_steady_yaw_error(runs, seed: int) -> None:
    dob, mpc = runs[("dobmpc", seed)], runs[("mpc", seed)]
    assert mpc["pos_err_rms_m"] >= 10 * dob["pos_err_rms_m"]
    # Steady yaw error: a mean offset that dominates the RMS and exceeds 0.25 deg.
    assert abs(np.degrees(mpc["yaw_err_mean_rad"])) > 0.25
    assert abs(mpc["yaw_err_mean_rad"]) > 0.9 * mpc["yaw_err_rms_rad"]


@pytest.mark.slow
def test_seed_1_regression_figures(runs) -> None:
    """Fixed-seed figures (measured 0.56 mm, 0.0013 deg; baseline 49 mm, 1.29 deg): a
    regression beyond these bands fails."""
    dob, mpc = runs[("dobmpc", 1)], runs[("mpc", 1)]
    assert dob["pos_err_rms_m"] <= 1.0e-3
    assert np.degrees(dob["yaw_err_rms_rad"]) <= 0.005
    assert 0.03 <= mpc["pos_err_rms_m"] <= 0.08
