"""Lockstep beside CPU load: the dvl preset's flight (real SITL and daemon processes, the
paper's circle) while two processes of this test burn a core each.

Each tracking step must run on the daemon's answer to the state it starts from (the SITL's
truth log against the daemon's step log), whatever the load, and the lockstep time-outs are
the two states the daemon leaves unanswered while it waits for their positions
(`tests.navigation_flights.fly` fails the flight on more). Before the waiting
lockstep, a loaded machine left every step on the previous answer (README, delay
compensation: "the SITL's wall-clock fallback left every override applied one step later").
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rov_companion.lab.sim_mavlink import read_csv_columns
from sitl.truthlog import read_truth_log
from tests.navigation_flights import CASES, fly

pytestmark = [pytest.mark.integration, pytest.mark.slow]
BURNERS = 2


def steps_on_their_answers(work_dir: Path) -> tuple[int, int, int]:
    """Tracking steps of the daemon's step log whose pulses the SITL applied in the step from
    that state on; those it applied one step later; the others. Pulses are compared as sets
    of the four outputs (the wiring orders them differently)."""
    truth = read_truth_log(work_dir / "truth.csv")
    steps = read_csv_columns(work_dir / "steps.csv")
    tb = truth["time_boot_ms"].astype(int)
    back = np.nonzero(np.diff(tb) < 0)[0]
    first = int(back[-1] + 1) if len(back) else 0
    servo = {
        int(tb[k]): sorted(int(truth[f"servo{i}_us"][k]) for i in range(1, 5))
        for k in range(first, len(tb))
    }
    tracking = np.nonzero(steps["mode"] == "tracking")[0]
    pulses = [sorted(int(steps[f"pwm{i}_us"][k]) for i in range(1, 5)) for k in tracking]
    times = [int(steps["time_boot_ms"][k]) for k in tracking]
    own = later = other = 0
    for j, (t, p) in enumerate(zip(times, pulses, strict=True)):
        applied = servo.get(t + 100)
        if applied == p:
            own += 1
        elif j > 0 and applied == pulses[j - 1]:
            later += 1
        else:
            other += 1
    return own, later, other


def test_dvl_flight_beside_two_cpu_burners_runs_every_step_on_its_own_answer(
    tmp_path: Path,
) -> None:
    case = next(c for c in CASES if c.label == "dvl preset, 1 cm" and c.controller == "dobmpc")
    burn = [sys.executable, "-c", "while True: pass"]
    burners = [subprocess.Popen(burn) for _ in range(BURNERS)]
    try:
        f = fly(case, tmp_path)  # fails on more lockstep time-outs than the case's
    finally:
        for b in burners:
            b.kill()
            b.wait()
    own, later, other = steps_on_their_answers(tmp_path)
    print(
        f"dvl preset beside {BURNERS} CPU burners: RMS {f.pos_rms_m * 1e3:.2f} mm; tracking "
        f"steps on their own answer {own}, on the previous {later}, other {other}"
    )
    # The dvl DOBMPC flight is marginal (docs/results/navigation.md): where the load-dependent
    # set-up leaves its start, the loop guard may stop it partway round. This test judges the
    # lockstep over the steps that were flown: at least 20 s of them, each on its own answer
    # but for the states the daemon answers only on a later sample (one of its two time-outs;
    # the other it never answers), which hold its previous answer.
    flown = own + later + other
    print(f"stopped: {f.stopped}" if f.stopped else "flew the whole circle")
    assert flown >= (1199 if not f.stopped else 200), flown
    assert own >= flown - 9 and other == 0 and later <= case.lockstep_timeouts
