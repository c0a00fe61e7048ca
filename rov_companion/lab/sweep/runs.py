"""The runs of a sweep: its tasks in a fixed order, and one run (in process or over MAVLink)
with its metrics and failure verdict.

Runs: every combination of the grid axes (a *condition*) times every seed times every
controller. Random axes are drawn once per (seed, axis) from a generator seeded with
(``seed``, run seed, axis name), so every condition and every controller meets the same draws
(paired comparisons), and adding an axis leaves the draws of the others unchanged.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import math
import shutil
import tempfile
import time
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

import numpy as np
import yaml

from rov_companion.control.controllers import ControllerParams
from rov_companion.control.estimator import EstimatorParams
from rov_companion.lab.in_process import run_in_process
from rov_companion.lab.scenario import RunLog, Scenario, SimError
from rov_companion.lab.sim_metrics import run_metrics
from rov_companion.lab.sweep.model import GridAxis, RandomAxis, Row, RunTask, SweepError, SweepSpec
from rov_companion.lab.sweep.results import (
    GUARD_NOT_RECORDED,
    METRIC_COLUMNS,
    code_version,
    task_id,
)
from sitl.sensors import SensorNoise


def _draw_rng(draw_seed: int, run_seed: int, axis_name: str) -> np.random.Generator:
    return np.random.default_rng([draw_seed, run_seed, zlib.crc32(axis_name.encode())])


def expand(spec: SweepSpec) -> list[RunTask]:
    """Every run of the sweep, in a fixed order: trajectory, condition, seed, controller."""
    grids = [a for a in spec.axes if isinstance(a, GridAxis)]
    randoms = [a for a in spec.axes if isinstance(a, RandomAxis)]
    tasks = []
    for trajectory in spec.trajectories:
        for combo in itertools.product(*(a.values for a in grids)):
            fixed = {a.name: v for a, v in zip(grids, combo, strict=True)}
            for seed in spec.seeds:
                drawn = {a.name: a.draw(_draw_rng(spec.draw_seed, seed, a.name)) for a in randoms}
                for controller in spec.controllers:
                    tasks.append(
                        RunTask(
                            controller=controller,
                            trajectory=trajectory,
                            seed=seed,
                            settings=spec.settings,
                            **fixed,  # type: ignore[arg-type]
                            **drawn,  # type: ignore[arg-type]
                        )
                    )
    return tasks


def run_one(task: RunTask) -> Row:
    """Run one task in this process and return its results row (inputs, metrics, failure).

    Errors are measured on the truth over the steady window. A run that raises is a failed
    row (metrics NaN, counts empty, the exception in `failure`), not an exception. The guard
    columns say whether and when the daemon's loop guard would have stopped the run (the run
    itself goes on to its end, `run_in_process`); over MAVLink they stay empty.
    """
    row: Row = {
        "run_id": task_id(task),
        "controller": task.controller,
        "trajectory": task.trajectory.name,
        "seed": task.seed,
        **task.axis_values(),
        **GUARD_NOT_RECORDED,
        "code_version": code_version(task.settings.through_sitl),
    }
    started = time.perf_counter()
    try:
        scenario = task.scenario()
        if task.settings.through_sitl:
            log = _fly_through_sitl(task.controller, scenario)
        else:
            log = run_in_process(task.controller, scenario)
        m = run_metrics(log, scenario)
    except Exception as exc:
        row.update({c: math.nan for c in METRIC_COLUMNS})
        row.update(
            solver_failures=None,
            slack_active_steps=None,
            failed=True,
            failure=f"error: {type(exc).__name__}: {exc}",
            wall_time_s=time.perf_counter() - started,
        )
        return row
    figures = {
        key: float(cast(float, m[key]))
        for key in (
            "pos_err_rms_m",
            "pos_err_max_m",
            "yaw_err_rms_rad",
            "yaw_err_mean_rad",
            "thrust_saturated_fraction",
        )
    }
    solver_failures = int(cast(int, m["solver_failures"]))
    if log.guard_watched:
        stop = log.guard_stop
        row.update(
            guard_stopped=stop is not None,
            guard_stop_s=None if stop is None else stop.time_s,
            guard_symptom="" if stop is None else stop.verdict.symptom,
            guard_reason="" if stop is None else stop.verdict.text,
        )
    row.update(
        figures,
        solver_failures=solver_failures,
        slack_active_steps=int(cast(int, m["slack_active_steps"])),
    )
    limits = task.settings.failure
    reasons = []
    errors = (figures["pos_err_rms_m"], figures["pos_err_max_m"], figures["yaw_err_rms_rad"])
    if not all(math.isfinite(e) for e in errors):
        reasons.append("nonfinite")
    elif figures["pos_err_max_m"] > limits.pos_err_max_m:
        reasons.append("lost_track")
    if solver_failures > limits.solver_failure_fraction * len(log.status):
        reasons.append("solver")
    row.update(
        failed=bool(reasons),
        failure="+".join(reasons),
        wall_time_s=time.perf_counter() - started,
    )
    return row


def _plain(value: Any) -> Any:
    """Dataclass fields as YAML-safe lists and mappings."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def _fly_through_sitl(controller: str, scenario: Scenario) -> RunLog:
    """One run over MAVLink: the scenario's world as a SITL configuration file, the reference
    as timed points up to the run's duration (the run ends where the upload ends).

    The work folder is removed after a run that worked and kept (named in the error) after
    one that did not.
    """
    from rov_companion.lab import sim_mavlink
    from rov_companion.trajectory.files import load_trajectory

    work_dir = Path(tempfile.mkdtemp(prefix="rov-sweep-"))
    try:
        steps = round(scenario.duration_s / scenario.dt_s)
        reference = work_dir / "reference.csv"
        with reference.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(("t_s", "x_m", "y_m", "yaw_rad"))
            for k in range(steps + 1):
                t = k * scenario.dt_s
                eta = scenario.trajectory.sample(t).eta
                writer.writerow((repr(t), *(repr(float(v)) for v in eta)))
        noise = scenario.sensor_noise or SensorNoise()
        config = {
            "world": {
                "vehicle": _plain(dataclasses.asdict(scenario.truth)),
                "initial_pos_ned_m": list(scenario.eta0[:2]),
                "initial_yaw_rad": scenario.eta0[2],
            },
            "sensors": dataclasses.asdict(noise),
        }
        sitl_config = work_dir / "sitl.yaml"
        sitl_config.write_text(yaml.safe_dump(config))
        log = sim_mavlink.fly(
            controller,
            reference,
            load_trajectory(reference),
            work_dir / "run",
            scenario.seed,
            ["--config", str(sitl_config)],
        )
    except Exception as exc:
        raise SimError(f"{exc} (work folder {work_dir})") from exc
    shutil.rmtree(work_dir, ignore_errors=True)
    return log


def check_through_sitl(spec: SweepSpec) -> None:
    """What a run over MAVLink cannot vary: the daemon brings its own controller and estimator
    (configs/vehicles/paper.yaml, configs/service.yaml), and the link adds no latency of its own."""
    for axis in spec.axes:
        values = axis.values if isinstance(axis, GridAxis) else axis.params
        if axis.name == "latency_steps" and any(v != 0 for v in values):
            raise SweepError(f"axes.{axis.name}", "is not available with --through-sitl")
    if spec.settings.controller != ControllerParams():
        raise SweepError("controller", "with --through-sitl the daemon's vehicle file is used")
    if spec.settings.estimator != EstimatorParams():
        raise SweepError("estimator", "with --through-sitl the daemon's service file is used")
