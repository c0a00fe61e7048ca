"""Lockstep beside CPU load: the same flight alone and while two processes of this test burn a
core each gives the same figures, to the last bit (real SITL and daemon processes).

25 s of the paper's circle, twice through `rov-companion sim` (the README's flight, its
metrics.json compared), twice with the dvl preset's late, irregular, lossy positions and twice
with the first latency flight (position 150 ms late at 5 Hz, overrides acting 50 ms late, the
SITL's latency, `tests.latency_flights`), both through `rov_companion.lab.sim_mavlink.fly`
(their tracking figures and steps compared).
What makes them equal: the SITL holds the world still while the daemon does not drive
(`clock.lockstep_freeze_idle`: the set-up, the reboot and the wait for the start leave no
trace), every state waits for the daemon's answer, and each answer names the state it answers
(`loop.lockstep_echo`), so an idle step taken while the daemon computed its first answer
costs no step of actuation delay. The set-up is in step too: the SITL marks the end of each
state, the daemon answers each one it does not step on with a wait (`sitl.lockstep` rules 3
and 5), and the SITL's idle clock waits for that, so its TIMESYNC requests and its first
override reach the autopilot at the state's instant; while it drives, a wait steps at once, so
no state the daemon waits on (the dvl preset's late positions) is left to the wall-clock
time-out. The held world's idle states come with its positions, so the first answer moves
the world at once; and a start begins the daemon's delay meter and compensation filter afresh
(the filter's covariance cycles in its last bits, which carried how many held samples it had
seen). Before, a loaded machine moved the circle's RMS in its third digit (0.555 mm alone,
0.556 mm beside `stress-ng --cpu 2`), and left every step on the previous answer before the
waiting lockstep (README, delay compensation).

Each step of the loaded dvl flight must run on the daemon's answer to the state it starts from
(the SITL's truth log against the daemon's step log), and no flight may have a time-out.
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
from tests.latency_flights import CASES as LATENCY_CASES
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


def latency_flight(trajectory: Path, work_dir: Path) -> RunLog:
    """The first latency flight (DOBMPC, the shipped service file) on the short circle."""
    case = LATENCY_CASES[0]
    started = time.monotonic()
    log = sim_mavlink.fly(
        case.controller, trajectory, load_trajectory(trajectory), work_dir, 1, case.sitl_args, {}
    )
    print(f"{work_dir.name}: latency flight took {time.monotonic() - started:.1f} s wall")
    assert not log.stop_reason, log.stop_reason
    assert log.lockstep_timeouts == 0
    return log


def fly_all(work_dir: Path) -> tuple[dict[str, Any], RunLog, RunLog]:
    """The circle through `rov-companion sim`, the dvl flight and the latency flight, side by
    side."""
    trajectory = short_circle(work_dir.parent)
    with ThreadPoolExecutor(3) as pool:
        circle = pool.submit(sim_figures, trajectory, work_dir / "circle")
        dvl = pool.submit(dvl_flight, trajectory, work_dir / "dvl")
        late = pool.submit(latency_flight, trajectory, work_dir / "latency")
        return circle.result(), dvl.result(), late.result()


def test_the_same_flights_give_the_same_figures_alone_and_beside_two_cpu_burners(
    tmp_path: Path,
) -> None:
    # "Alone": the two flights side by side and nothing else of this test; "loaded": the same
    # beside two processes that each keep a core busy (two cores here), so each flight gets
    # far less of the machine and its set-up takes another course on the wall clock.
    started = time.monotonic()
    circle_alone, dvl_alone, late_alone = fly_all(tmp_path / "alone")
    alone_s = time.monotonic() - started
    with cpu_burners():
        circle_loaded, dvl_loaded, late_loaded = fly_all(tmp_path / "loaded")
    print(f"alone {alone_s:.1f} s, loaded {time.monotonic() - started - alone_s:.1f} s wall")

    # The paper's circle: metrics.json's figures of the flight, exactly.
    print(f"circle alone:  {circle_alone}\ncircle loaded: {circle_loaded}")
    assert circle_alone["lockstep_timeouts"] == 0
    assert circle_loaded == circle_alone

    # The dvl preset and the latency flight: their tracking figures, exactly, and the same
    # steps and truth.
    window = (DURATION_S / 4, DURATION_S)
    for name, alone, loaded in (
        ("dvl", dvl_alone, dvl_loaded), ("latency", late_alone, late_loaded)
    ):  # fmt: skip
        figures = [
            tracking_metrics(f.time_s, f.eta_true, f.eta_ref, window) for f in (alone, loaded)
        ]
        print(f"{name} alone:  {figures[0]}, {alone.lockstep_timeouts} time-outs")
        print(f"{name} loaded: {figures[1]}, {loaded.lockstep_timeouts} time-outs")
        assert figures[1] == figures[0], name
        assert loaded.lockstep_timeouts == alone.lockstep_timeouts
        np.testing.assert_array_equal(loaded.time_s, alone.time_s)
        np.testing.assert_array_equal(loaded.eta_true, alone.eta_true)

    own, later, other = steps_on_their_answers(tmp_path / "loaded" / "dvl")
    print(f"dvl loaded: steps on their own answer {own}, on the previous {later}, other {other}")
    # Every step on its own answer (the states answered with a wait have no step row).
    assert own + later + other == len(dvl_loaded.time_s)
    assert (later, other) == (0, 0)
