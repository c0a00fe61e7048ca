"""The quick sweep on a real local Ray instance (started here with ray.init(), stopped at the
end) gives the same rows as the process pool: the backends share one task function."""

from __future__ import annotations

from pathlib import Path

import pytest

from rov_companion.sweep import (
    TIMING_COLUMNS,
    ProcessPoolBackend,
    RayBackend,
    execute,
    expand,
    load_sweep,
    read_results,
)

ray = pytest.importorskip(
    "ray", reason="Ray is not installed (it is the optional extra: pip install '.[ray]')"
)

QUICK = Path(__file__).resolve().parents[2] / "configs" / "sweeps" / "quick.yaml"


@pytest.mark.integration
def test_ray_backend_gives_the_process_pool_results(tmp_path: Path) -> None:
    tasks = expand(load_sweep(QUICK))
    pool = execute(tasks, tmp_path / "pool" / "results.csv", ProcessPoolBackend(2))
    try:
        on_ray = execute(tasks, tmp_path / "ray" / "results.csv", RayBackend(None, 2))
        # The backend started Ray itself, so it stopped it again.
        assert not ray.is_initialized()
    finally:
        if ray.is_initialized():
            ray.shutdown()
    assert on_ray.backend == "ray" and on_ray.new_runs == len(tasks) == 12

    def strip(rows):
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]

    assert strip(on_ray.rows) == strip(pool.rows)
    assert strip(read_results(tmp_path / "ray" / "results.csv")) == strip(
        read_results(tmp_path / "pool" / "results.csv")
    )


@pytest.mark.integration
def test_ray_already_running_is_used_and_left_running(tmp_path: Path) -> None:
    tasks = expand(load_sweep(QUICK))[:3]
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        outcome = execute(tasks, tmp_path / "results.csv", RayBackend(None, 2))
        assert ray.is_initialized()
        assert [r["run_id"] for r in outcome.rows] == [
            r["run_id"] for r in read_results(tmp_path / "results.csv")
        ]
        assert not any(r["failed"] for r in outcome.rows)
    finally:
        ray.shutdown()
