"""`rov-companion bench` run as a command, its figures checked against the README's targets.

The counts (steps, each solver's iterations and fallbacks, the QP sample, SLSQP's unsuccessful
runs) and the agreement with Clarabel are deterministic: they are held close to the figures
measured (docs/results/benchmark.md). The timings depend on a machine shared with other work:
they are printed, and held to the wide targets the benchmark page states next to them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]


# BLAS on one thread: on a shared machine more threads only contend (SLSQP's solves were
# seen 20x slower so), and the thread count changes SLSQP's rounding, hence its count.
ONE_THREAD = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
TIMING_TARGETS = {  # the README's targets for a shared machine [ms]
    "step_time_ms_p50": 2.0,
    "step_time_ms_p99": 20.0,
    "step_time_ms_max": 100.0,  # the control period
}
COMPENSATED_OVER_PLAIN_MS = 0.1  # the README's target for the compensated step [ms]
# OSQP's iterations per scenario, p50 and p99 (low, high): deterministic, held close to the
# figures measured (docs/results/benchmark.md).
OSQP_ITERATIONS = {
    "paper's model": ((23, 27), (30, 40)),
    "BlueROV2 model": ((23, 27), (80, 90)),
    "recorded flight": ((28, 32), (180, 220)),
}
# The same on the foreign-world flight (`_foreign_counts_hold`).
FOREIGN_OSQP_ITERATIONS = ((23, 27), (290, 340))


def _bench(*args: str) -> dict[str, Any]:
    run = subprocess.run(
        [sys.executable, "-m", "rov_companion", "bench", *args],
        capture_output=True, text=True, timeout=900, check=False, env={**os.environ, **ONE_THREAD},
        cwd=REPO,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    result: dict[str, Any] = json.loads(run.stdout)
    print(f"\nrov-companion bench: {json.dumps(result)}")
    return result


def _scenario(r: dict[str, Any], name: str) -> dict[str, Any]:
    found: dict[str, Any] = next(s for s in r["scenarios"] if s["scenario"].startswith(name))
    return found


def _meets_step_targets(s: dict[str, Any]) -> bool:
    """The default solver's (DAQP's) step on a scenario within the targets."""
    return all(s["solvers"]["daqp"][k] <= v for k, v in TIMING_TARGETS.items())


def _each_scenario_met_the_targets(runs: list[dict[str, Any]]) -> None:
    """Every scenario within the timing targets in at least one of the runs."""
    names = [s["scenario"] for s in runs[0]["scenarios"]]
    for name in names:
        met = [_meets_step_targets(_scenario(r, name)) for r in runs]
        assert any(met), (name, [_scenario(r, name)["solvers"]["daqp"] for r in runs])


def _counts_hold(s: dict[str, Any], osqp_p50: tuple[int, int], osqp_p99: tuple[int, int]) -> None:
    """A scenario's deterministic figures: 1200 steps, no fallback, DAQP's 1-2 active-set
    changes (p99 <= 5), OSQP's iterations in their bands, and, where Clarabel ran, every
    sampled QP's first input within 1e-6 N of Clarabel's for DAQP (1e-2 N for OSQP, whose
    tolerance is 1e-5 and whose polish does not always succeed)."""
    daqp, osqp = s["solvers"]["daqp"], s["solvers"]["osqp"]
    assert s["steps"] == 1200
    assert daqp["fallback_steps"] == osqp["fallback_steps"] == 0
    assert daqp["iterations_p50"] <= 2 and daqp["iterations_p99"] <= 5
    assert osqp_p50[0] <= osqp["iterations_p50"] <= osqp_p50[1]
    assert osqp_p99[0] <= osqp["iterations_p99"] <= osqp_p99[1]
    if "first_input_vs_clarabel_max_n" in daqp:
        assert daqp["qp_sample_size"] == osqp["qp_sample_size"] == 60
        assert daqp["clarabel_failures"] == 0
        assert daqp["first_input_vs_clarabel_max_n"] <= 1e-6
        assert osqp["first_input_vs_clarabel_max_n"] <= 1e-2


def _foreign_counts_hold(flight: dict[str, Any]) -> None:
    """The foreign-world flight's deterministic figures, as `_counts_hold` with what differs
    there: 600 steps (a sample of 30 QPs), DAQP's longer active-set searches (p99 <= 6,
    measured 5.01), OSQP's iterations in FOREIGN_OSQP_ITERATIONS and its one unsuccessful
    solve (step 7, just after the start: "solved inaccurate" at its 4000 iterations, which
    DAQP and Clarabel solve)."""
    f_daqp, f_osqp = flight["solvers"]["daqp"], flight["solvers"]["osqp"]
    (p50_low, p50_high), (p99_low, p99_high) = FOREIGN_OSQP_ITERATIONS
    assert flight["steps"] == 600
    assert f_daqp["fallback_steps"] == 0 and f_osqp["fallback_steps"] == 1
    assert f_daqp["iterations_p50"] <= 2 and f_daqp["iterations_p99"] <= 6
    assert p50_low <= f_osqp["iterations_p50"] <= p50_high
    assert p99_low <= f_osqp["iterations_p99"] <= p99_high
    if "first_input_vs_clarabel_max_n" in f_daqp:
        assert f_daqp["qp_sample_size"] == f_osqp["qp_sample_size"] == 30
        assert f_daqp["clarabel_failures"] == 0
        assert f_daqp["first_input_vs_clarabel_max_n"] <= 1e-6
        assert f_osqp["first_input_vs_clarabel_max_n"] <= 1e-2


def _compensation_within_target(r: dict[str, Any]) -> bool:
    """The compensated step (late position) within COMPENSATED_OVER_PLAIN_MS of the plain
    step of the same loop, at the p50 (the README's target; measured 0.04-0.06 ms at load
    averages 8-10)."""
    return bool(r["compensated"]["over_plain_ms_p50"] <= COMPENSATED_OVER_PLAIN_MS)


def test_bench_meets_its_targets() -> None:
    """`bench`: the four scenarios (paper's model, BlueROV2 model, the two shipped flights)
    with every solver; every run's counts; the timing targets, scenario by scenario, and the
    compensated step's, on the best of up to three runs (another process's time slices land
    in a run's p99 and max on a shared machine, and with four scenarios a run has four chances
    to catch one)."""
    runs = []
    for _ in range(3):
        r = _bench()
        runs.append(r)
        assert len(r["scenarios"]) == 4
        for name, (osqp_p50, osqp_p99) in OSQP_ITERATIONS.items():
            _counts_hold(_scenario(r, name), osqp_p50, osqp_p99)
        _foreign_counts_hold(_scenario(r, "foreign-world flight"))
        assert r["compensated"]["iterations_p50"] <= 2
        assert 40 <= r["slsqp"]["failures"] <= 46
        assert r["slsqp"]["rel_cost_vs_clarabel_max"] <= 1e-2
        if all(_meets_step_targets(s) for s in r["scenarios"]) and _compensation_within_target(r):
            break
    _each_scenario_met_the_targets(runs)
    assert any(_compensation_within_target(r) for r in runs), [r["compensated"] for r in runs]
    assert any(r["slsqp"]["over_controller_step_p50"] >= 10.0 for r in runs)


def test_bench_on_the_bluerov2_model() -> None:
    """`bench --world bluerov2 --vehicle bluerov2`: that scenario alone, its iterations
    (deterministic) and the timing targets on the best of up to three runs."""
    runs = []
    for _ in range(3):
        r = _bench(
            "--no-reference-solvers",
            "--world", "configs/worlds/bluerov2.yaml",
            "--vehicle", "configs/vehicles/bluerov2.yaml",
        )  # fmt: skip
        runs.append(r)
        (s,) = r["scenarios"]
        assert s["world"] == "configs/worlds/bluerov2.yaml"
        _counts_hold(s, *OSQP_ITERATIONS["BlueROV2 model"])
        if _meets_step_targets(s):
            break
    _each_scenario_met_the_targets(runs)


def test_bench_from_log_on_the_shipped_flight() -> None:
    """`bench --from-log` on the shipped recorded flight (BlueROV2 world and vehicle over
    MAVLink): the QPs that are hard for OSQP (p99 in the hundreds of iterations) are 1-2
    active-set changes for DAQP, agree with Clarabel, and the step meets the targets (best of
    up to three runs)."""
    runs = []
    for _ in range(3):
        r = _bench(
            "--from-log", "configs/bench/bluerov2_flight_steps.csv",
            "--vehicle", "configs/vehicles/bluerov2.yaml",
        )  # fmt: skip
        runs.append(r)
        (s,) = r["scenarios"]
        assert s["scenario"] == "recorded flight"
        _counts_hold(s, *OSQP_ITERATIONS["recorded flight"])
        assert s["solvers"]["osqp"]["iterations_max"] >= 1000
        if _meets_step_targets(s):
            break
    _each_scenario_met_the_targets(runs)


def test_bench_from_log_refuses_a_file_that_is_not_a_step_log(tmp_path: Path) -> None:
    bad = tmp_path / "steps.csv"
    bad.write_text("time_boot_ms,mode\n0,tracking\n")
    run = subprocess.run(
        [sys.executable, "-m", "rov_companion", "bench", "--from-log", str(bad)],
        capture_output=True, text=True, timeout=300, check=False, cwd=REPO,
    )  # fmt: skip
    assert run.returncode == 2
    assert "not a step log with replay columns" in run.stderr
