"""The loop's delay margin against flights: the position latency at which the in-process loop
(the SITL's truth plant and navigation model, the daemon's estimator and compensation) goes
unstable, and the one `rov_companion.control.margin` predicts for it.

The prediction is for the SITL's paper vehicle as it is (added mass and damping, which the
controller does not know) and, beside it, for the controller's own model. A flight counts as
unstable when its truth position RMS over the window is more than `UNSTABLE_RATIO` times the
same controller's at zero latency (a stable loop's error grows by a few times near its margin,
an unstable one's by tens: the STA's and the thrust limits' saturation then bound it).

    python -m tests.margin_flights        # prints the table (the report's figures)
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, replace

import numpy as np

from rov_companion.control.estimator import EstimatorParams
from rov_companion.control.margin import LoopDelays, axis_plants, loop_margin
from rov_companion.control.model import HorizontalModel
from rov_companion.lab.in_process import run_in_process
from rov_companion.lab.scenario import Scenario
from rov_companion.lab.sweep.navigation import compensation_params, navigation_config
from sitl.dynamics import TruthParams

WINDOW_S = (30.0, 60.0)
UNSTABLE_RATIO = 5.0


@dataclass(frozen=True)
class Case:
    controller: str  # dobmpc | mpc
    compensation: int  # 0 none, 3 pairing and prediction (`lab.sweep.navigation`)
    thruster_lag_s: float = 0.0  # the world's thrusters' time constant


def scenario(case: Case, latency_s: float) -> Scenario:
    """The paper's circle, 60 s, positions at 10 Hz `latency_s` late, attitude on time."""
    truth = replace(TruthParams(), thruster_time_constant_s=case.thruster_lag_s)
    return Scenario(
        truth=truth,
        duration_s=WINDOW_S[1],
        steady_window_s=WINDOW_S,
        navigation=navigation_config(10.0, latency_s),
        compensation=compensation_params(case.compensation),
    )


def predicted_s(case: Case, own_model: bool = False) -> float:
    """The position latency [s] at which the linearised loop goes unstable."""
    s = scenario(case, 0.0)
    c, t = s.controller, s.truth
    model = HorizontalModel(c.rigid_body, c.geometry)
    truth_mass = np.array(
        [t.mass_kg - t.X_udot, t.mass_kg - t.Y_vdot, t.inertia_z_kg_m2 - t.N_rdot]
    )
    plants = None if own_model else axis_plants(model, truth_mass, -np.array([t.X_u, t.Y_v, t.N_r]))
    delays = LoopDelays(
        thruster_lag_s=case.thruster_lag_s, compensated_s=0.0 if case.compensation else None
    )
    observer = case.controller == "dobmpc"
    result = loop_margin(model, c.mpc, EstimatorParams(), delays, observer=observer,
                         plants=plants, vary="position")  # fmt: skip
    return result.margin_s


def flown(case: Case, latency_s: float) -> tuple[float, float]:
    """(truth position RMS [m], RMS of the step-to-step change of the commanded force [N])
    over the window: the second rises by orders of magnitude in a limit cycle."""
    log = run_in_process(case.controller, scenario(case, latency_s))
    e = log.errors()
    sel = (log.time_s >= WINDOW_S[0]) & (log.time_s <= WINDOW_S[1])
    rms = float(np.sqrt(np.mean(np.sum(e[sel, :2] ** 2, axis=1))))
    return rms, float(np.sqrt(np.mean(np.diff(log.forces_n[sel], axis=0) ** 2)))


def position_rms_m(case: Case, latency_s: float) -> float:
    return flown(case, latency_s)[0]


def main() -> int:
    cases = (Case("dobmpc", 0), Case("mpc", 0), Case("dobmpc", 3), Case("dobmpc", 0, 0.05),
             Case("mpc", 0, 0.05))  # fmt: skip
    for case in cases:
        base, base_df = flown(case, 0.0)
        p, own = predicted_s(case), predicted_s(case, own_model=True)
        print(f"{case.controller} compensation {case.compensation} thruster lag "
              f"{case.thruster_lag_s * 1e3:.0f} ms: predicted {p * 1e3:.0f} ms "
              f"(own model {own * 1e3:.0f} ms); at 0: RMS {base * 1e3:.2f} mm, "
              f"force step {base_df:.3f} N")  # fmt: skip
        for d in (-0.04, -0.02, -0.01, 0.0, 0.01, 0.02, 0.04, 0.06, 0.08, 0.1):
            lat = max(0.0, p + d)
            rms, df = flown(case, lat)
            flag = "unstable" if rms > UNSTABLE_RATIO * base else "stable"
            print(f"  latency {lat * 1e3:5.0f} ms: RMS {rms * 1e3:8.2f} mm, force step "
                  f"{df:7.3f} N  {flag}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
