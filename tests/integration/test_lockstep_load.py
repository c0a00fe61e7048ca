"""Lockstep beside CPU load: the same flight alone and while two processes of this test burn a
core each gives the same figures, to the last bit (real SITL and daemon processes).

25 s of the paper's circle, twice through `rov-companion sim` (the README's flight, its
metrics.json compared), and twice with the dvl preset's late, irregular, lossy positions
through `rov_companion.lab.sim_mavlink.fly` (its tracking figures and steps compared).
What makes them equal: the SITL holds the world still while the daemon does not drive
(`clock.lockstep_freeze_idle`: the set-up, the reboot and the wait for the start leave no
trace), every state waits for the daemon's answer, and each answer names the state it answers
(`loop.lockstep_echo`), so an idle step taken while the daemon computed its first answer
costs no step of actuation delay. Before, a loaded machine moved the circle's RMS in its
third digit (0.555 mm alone, 0.556 mm beside `stress-ng --cpu 2`), and left every step on the
previous answer before the waiting lockstep (README, delay compensation).

The dvl flight's late, irregular positions make the daemon wait for a later sample in some
states: it answers those with a wait (`sitl.lockstep` rule 5), so no state is left to the
SITL's wall-clock time-out, and the daemon's delay meter does not time the first override of a
drive (a lockstep idle step may have taken it a step late). Each step of the loaded dvl flight
must run on the daemon's answer to the state it starts from (the SITL's truth log against the
daemon's step log), and neither flight may have a time-out.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rov_companion.lab import sim_mavlink
from rov_companion.lab.scenario import RunLog
from rov_companion.lab.sim_metrics import tracking_metrics
from rov_companion.trajectory.files import load_trajectory
from sitl.truthlog import read_truth_log
from tests.navigation_flights import CASES, PAPER_CIRCLE

pytestmark = [pytest.mark.integration, pytest.mark.slow]
BURNERS = 2
DURATION_S = 25.0
# The figures of metrics.json that a flight determines (the wall-clock ones, step times and
# the real-time factor, are the machine's).
FLIGHT_FIGURES = (
    "pos_err_rms_m",
    "pos_err_max_m",
    "yaw_err_rms_rad",
    "yaw_err_mean_rad",
    "solver_failures",
    "solver_solved_fraction",
    "slack_active_steps",
    "thrust_saturated_fraction",
    "disturbance_est_err_rms",
    "lockstep_timeouts",
)


@contextlib.contextmanager
def cpu_burners() -> Iterator[None]:
    """Two processes that each keep a core busy until the context ends."""
    burn = [sys.executable, "-c", "while True: pass"]
    burners = [subprocess.Popen(burn) for _ in range(BURNERS)]
    try:
        yield
    finally:
        for b in burners:
            b.kill()
            b.wait()


def short_circle(work_dir: Path) -> Path:
    """The paper's circle cut to DURATION_S, written into `work_dir` (once)."""
    text = PAPER_CIRCLE.read_text().replace("duration_s: 120.0", f"duration_s: {DURATION_S}")
    assert f"duration_s: {DURATION_S}" in text
    path = work_dir / "circle_25s.yaml"
    if not path.exists():
        path.write_text(text)
    return path


def sim_figures(trajectory: Path, out: Path) -> dict[str, Any]:
    started = time.monotonic()
    result = sim_mavlink.run_cli(
        "sim", "--controllers", "dobmpc", "--trajectory", str(trajectory), "--out", str(out),
        timeout_s=300.0,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    metrics = json.loads((out / "metrics.json").read_text())["dobmpc"]
    print(f"{out.name}: sim took {time.monotonic() - started:.1f} s wall")
    return {k: metrics[k] for k in FLIGHT_FIGURES}


def steps_on_their_answers(work_dir: Path) -> tuple[int, int, int]:
    """Tracking steps of the daemon's step log whose pulses the SITL applied in the step from
    that state on; those it applied one step later; the others. Pulses are compared as sets
    of the four outputs (the wiring orders them differently)."""
    truth = read_truth_log(work_dir / "truth.csv")
    steps = sim_mavlink.read_csv_columns(work_dir / "steps.csv")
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


def dvl_flight(trajectory: Path, work_dir: Path) -> RunLog:
    case = next(c for c in CASES if c.label == "dvl preset, 1 cm" and c.controller == "dobmpc")
    overrides = {**(case.service or {}), "compensation": case.compensation}
    started = time.monotonic()
    log = sim_mavlink.fly(
        case.controller, trajectory, load_trajectory(trajectory), work_dir, 1, case.sitl_args,
        overrides,
    )  # fmt: skip
    print(f"{work_dir.name}: dvl flight took {time.monotonic() - started:.1f} s wall")
    assert not log.stop_reason, log.stop_reason
    assert log.lockstep_timeouts == 0
    return log


def fly_both(work_dir: Path) -> tuple[dict[str, Any], RunLog]:
    """The circle through `rov-companion sim` and the dvl flight, side by side."""
    trajectory = short_circle(work_dir.parent)
    with ThreadPoolExecutor(2) as pool:
        circle = pool.submit(sim_figures, trajectory, work_dir / "circle")
        dvl = pool.submit(dvl_flight, trajectory, work_dir / "dvl")
        return circle.result(), dvl.result()


def test_the_same_flights_give_the_same_figures_alone_and_beside_two_cpu_burners(
    tmp_path: Path,
) -> None:
    # "Alone": the two flights side by side and nothing else of this test; "loaded": the same
    # beside two processes that each keep a core busy (two cores here), so each flight gets
    # far less of the machine and its set-up takes another course on the wall clock.
    started = time.monotonic()
    circle_alone, dvl_alone = fly_both(tmp_path / "alone")
    alone_s = time.monotonic() - started
    with cpu_burners():
        circle_loaded, dvl_loaded = fly_both(tmp_path / "loaded")
    print(f"alone {alone_s:.1f} s, loaded {time.monotonic() - started - alone_s:.1f} s wall")

    # The paper's circle: metrics.json's figures of the flight, exactly.
    print(f"circle alone:  {circle_alone}\ncircle loaded: {circle_loaded}")
    assert circle_alone["lockstep_timeouts"] == 0
    assert circle_loaded == circle_alone

    # The dvl preset: its tracking figures and its steps, exactly.
    window = (DURATION_S / 4, DURATION_S)
    figures = [
        tracking_metrics(f.time_s, f.eta_true, f.eta_ref, window) for f in (dvl_alone, dvl_loaded)
    ]
    print(f"dvl alone:  {figures[0]}\ndvl loaded: {figures[1]}")
    assert figures[1] == figures[0]
    np.testing.assert_array_equal(dvl_loaded.time_s, dvl_alone.time_s)
    np.testing.assert_array_equal(dvl_loaded.eta_true, dvl_alone.eta_true)

    own, later, other = steps_on_their_answers(tmp_path / "loaded" / "dvl")
    print(f"dvl loaded: steps on their own answer {own}, on the previous {later}, other {other}")
    # Every step on its own answer (the states answered with a wait have no step row).
    assert own + later + other == len(dvl_loaded.time_s)
    assert (later, other) == (0, 0)
