"""`rov-companion bench` run as a command, its figures checked against the README's targets.

The counts (steps, OSQP iterations and status, the QP sample, SLSQP's unsuccessful runs) and
the agreement with Clarabel are deterministic: they are held close to the figures the README
quotes. The timings depend on a machine shared with other work: they are printed, and held
to the wide targets the README states next to them.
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
    "step_time_p50_ms": 2.0,
    "step_time_p99_ms": 20.0,
    "step_time_max_ms": 100.0,  # the control period
}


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


def _meets_step_targets(r: dict[str, Any]) -> bool:
    return all(r[k] <= v for k, v in TIMING_TARGETS.items())


def _meets_timing(r: dict[str, Any]) -> bool:
    return _meets_step_targets(r) and r["slsqp_over_controller_step_p50"] >= 10.0


def test_bench_meets_its_targets() -> None:
    """Every run's counts; the timing targets on the best of up to three runs (another
    process's time slices land in a run's p99 and max on a shared machine)."""
    runs = []
    for _ in range(3):
        r = _bench()
        runs.append(r)
        assert r["steps"] == 1200
        assert 23 <= r["osqp_iterations_p50"] <= 27
        assert 30 <= r["osqp_iterations_p99"] <= 40
        assert 23 <= r["compensated_osqp_iterations_p50"] <= 27
        assert r["osqp_solved_fraction"] == 1.0 and r["fallback_steps"] == 0
        assert r["qp_sample_size"] == 60
        assert r["osqp_vs_clarabel_rel_cost_max"] <= 1e-9
        assert 36 <= r["slsqp_failures"] <= 42
        if _meets_timing(r):
            break
    assert any(_meets_timing(r) for r in runs), [{k: r[k] for k in TIMING_TARGETS} for r in runs]


def test_bench_on_the_bluerov2_model() -> None:
    """`bench --world bluerov2 --vehicle bluerov2`: its OSQP iterations (deterministic) and the
    timing targets on the best of up to three runs."""
    runs = []
    for _ in range(3):
        r = _bench(
            "--no-reference-solvers",
            "--world", "configs/worlds/bluerov2.yaml",
            "--vehicle", "configs/vehicles/bluerov2.yaml",
        )  # fmt: skip
        runs.append(r)
        assert r["world"] == "configs/worlds/bluerov2.yaml"
        assert 23 <= r["osqp_iterations_p50"] <= 27
        assert 80 <= r["osqp_iterations_p99"] <= 90
        assert r["osqp_solved_fraction"] == 1.0 and r["fallback_steps"] == 0
        if _meets_step_targets(r):
            break
    assert any(_meets_step_targets(r) for r in runs), [
        {k: r[k] for k in TIMING_TARGETS} for r in runs
    ]
