"""The paper's closed loop in-process with DAQP (the default) and with OSQP: the same figures.

The present figures were measured with OSQP (tests/unit/test_paper_scenario.py); the solver
change must leave them as they are: position and yaw RMS within 1e-6 m / 1e-6 rad, seed 1,
DOBMPC and the MPC baseline.
"""

from __future__ import annotations

from dataclasses import replace

import pytest

from rov_companion.lab.in_process import run_in_process
from rov_companion.lab.scenario import Scenario
from rov_companion.lab.sim_metrics import run_metrics


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["dobmpc", "mpc"])
def test_daqp_and_osqp_give_the_papers_figures_alike(controller: str) -> None:
    figures = {}
    for solver in ("daqp", "osqp"):
        base = Scenario(seed=1)
        c = base.controller
        scenario = replace(base, controller=replace(c, mpc=replace(c.mpc, solver=solver)))
        figures[solver] = run_metrics(run_in_process(controller, scenario), scenario)
    for key in ("pos_err_rms_m", "pos_err_max_m", "yaw_err_rms_rad"):
        daqp, osqp = figures["daqp"][key], figures["osqp"][key]
        print(f"\n{controller} {key}: daqp {daqp:.9f}, osqp {osqp:.9f}")
        assert daqp == pytest.approx(osqp, abs=1e-6)
    assert figures["daqp"]["solver_failures"] == figures["osqp"]["solver_failures"] == 0
