"""Sweeps: strict loading, seeded draws, stable run ids, the task function, the results file
(resume), backends giving the same rows, summary, table, plots; and the sensor noise and
latency options of the in-process loop that sweeps use."""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rov_companion import cli
from rov_companion.control.controllers import PidController, VehicleState
from rov_companion.control.guard import GuardConfig, LoopGuard
from rov_companion.lab.in_process import run_in_process
from rov_companion.lab.scenario import Scenario
from rov_companion.lab.sim_metrics import run_metrics
from rov_companion.lab.sweep import results as version
from rov_companion.lab.sweep.execution import (
    ProcessPoolBackend,
    ProgressBar,
    SerialBackend,
    SweepOutcome,
    execute,
)
from rov_companion.lab.sweep.loader import load_sweep, parse_sweep
from rov_companion.lab.sweep.model import (
    AXES,
    GridAxis,
    RandomAxis,
    Row,
    RunSettings,
    RunTask,
    SweepError,
)
from rov_companion.lab.sweep.plots import write_plots
from rov_companion.lab.sweep.report import markdown_table, summarize
from rov_companion.lab.sweep.results import (
    COLUMNS,
    GUARD_COLUMNS,
    TIMING_COLUMNS,
    format_cell,
    read_results,
    task_id,
    write_results,
)
from rov_companion.lab.sweep.runs import check_through_sitl, expand, run_one
from rov_companion.trajectory.shapes import Circle
from sitl.dynamics import TruthParams
from sitl.sensors import SensorNoise

REPO = Path(__file__).resolve().parents[2]
QUICK = REPO / "configs" / "sweeps" / "quick.yaml"
SHIPPED = sorted((REPO / "configs" / "sweeps").glob("*.yaml"))


def spec_of(**top: object):
    return parse_sweep({"name": "t", **top}, "test", REPO)


def short(**axes: object) -> dict[str, object]:
    """A sweep of 3 s runs: cheap enough for many of them."""
    return {"duration_s": 3.0, "steady_window_s": [1.0, 3.0], "axes": axes}


def without_timing(row: Row) -> Row:
    return {k: v for k, v in row.items() if k not in TIMING_COLUMNS}


# ----------------------------------------------------------------------------- loading


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_sweeps_load(path: Path) -> None:
    spec = load_sweep(path)
    assert spec.run_count() == len(expand(spec)) > 0


def test_quick_sweep_has_the_runs_its_file_declares() -> None:
    spec = load_sweep(QUICK)
    tasks = expand(spec)
    # 2 current speeds x 2 seeds x 3 controllers; mass and noise are drawn per seed.
    assert len(tasks) == 12
    assert len({task_id(t) for t in tasks}) == 12
    assert {t.current_speed_m_s for t in tasks} == {0.05, 0.3}
    assert {t.latency_steps for t in tasks} == {1}
    assert all(0.8 <= t.mass_scale <= 1.2 for t in tasks)


@pytest.mark.parametrize(
    ("top", "key_path"),
    [
        ({"bogus": 1}, "bogus: unknown key"),
        ({"axes": {"mass_scal": [1.0]}}, "axes.mass_scal: unknown key"),
        ({"axes": {"mass_scale": [1.0, "heavy"]}}, "axes.mass_scale[1]: expected a number"),
        ({"axes": {"mass_scale": [1.0, 0.0]}}, "axes.mass_scale[1]: 0 is not in (0, 10]"),
        ({"axes": {"mass_scale": [1.0, 1.0]}}, "axes.mass_scale[1]: 1.0 is listed twice"),
        ({"axes": {"mass_scale": {"uniform": [1.2, 0.8]}}}, "axes.mass_scale.uniform"),
        ({"axes": {"mass_scale": {"grid": [1], "uniform": [0, 1]}}}, "exactly one of"),
        ({"axes": {"latency_steps": {"uniform": [0, 3]}}}, "integer axis takes grid or choice"),
        ({"axes": {"latency_steps": [0, 1.5]}}, "axes.latency_steps[1]: expected an integer"),
        ({"controllers": ["dobmpc", "lqr"]}, "controllers[1]: 'lqr' is not one of"),
        ({"seeds": {"first": -1, "count": 2}}, "seeds.first"),
        ({"steady_window_s": [50, 40]}, "steady_window_s: start must be before end"),
        ({"duration_s": 20, "steady_window_s": [5, 30]}, "steady_window_s[1]"),
        ({"world": {"X_uuu": -141}}, "world.X_uuu: unknown key"),
        ({"world": {"X_uu": 141}}, "world.X_uu: hydrodynamic derivatives are <= 0"),
        ({"world": {"current": {"speed_max_m_s": 1.0}}}, "world.current.speed_max_m_s: set by"),
        ({"controller": {"mpc": {"horizon": "ten"}}}, "controller.mpc.horizon"),
        ({"sensor_noise": {"pos_m": -1.0}}, "sensor_noise"),
        (
            {"estimator": {"pos_std_m": 50.0}, "axes": {"sensor_noise_scale": [0, 100]}},
            "axes.sensor_noise_scale: at 100, estimator.pos_std_m",
        ),
        ({"report": {"axis": "mass_scale"}}, "report.axis: 'mass_scale' is not a grid axis"),
        (
            {
                "axes": {"current_speed_m_s": [0.0, 0.5], "mass_scale": {"uniform": [0.8, 1.2]}},
                "report": {"axis": "current_speed_m_s", "split": "mass_scale"},
            },
            "report.split: 'mass_scale' is not another grid axis",
        ),
        (
            {
                "axes": {"current_speed_m_s": [0.0, 0.5]},
                "report": {"axis": "current_speed_m_s", "split": "current_speed_m_s"},
            },
            "report.split: 'current_speed_m_s' is not another grid axis",
        ),
        ({"trajectories": ["no/such/file.yaml"]}, "trajectories[0]"),
    ],
)
def test_bad_sweep_files_are_errors_that_name_the_key(top: dict, key_path: str) -> None:
    with pytest.raises(SweepError) as err:
        spec_of(**top)
    assert key_path in str(err.value)


def test_a_missing_name_is_an_error() -> None:
    with pytest.raises(SweepError, match="name: missing required key"):
        parse_sweep({}, "test", REPO)


def test_yaml_duplicate_keys_are_refused_and_exponents_are_numbers(tmp_path: Path) -> None:
    path = tmp_path / "s.yaml"
    path.write_text("name: a\nseed: 1\nseed: 2\n")
    with pytest.raises(SweepError, match=r"s.yaml: line 3: duplicate key 'seed'"):
        load_sweep(path)
    path.write_text("name: a\ntarget_pos_rms_m: 5e-3\n")
    assert load_sweep(path).target_pos_rms_m == 5e-3


def test_axis_forms() -> None:
    spec = spec_of(
        axes={
            "current_speed_m_s": {"linspace": [0, 1, 11]},
            "mass_scale": 1.1,
            "damping_scale": [0.7, 1.3],
            "cg_scale": {"choice": [0, 2]},
            "inertia_scale": {"uniform": [0.9, 1.1]},
        },
        seeds={"first": 5, "count": 3},
    )
    axes = {a.name: a for a in spec.axes}
    # linspace values are the decimals one would write, not 0.30000000000000004.
    assert axes["current_speed_m_s"] == GridAxis(
        "current_speed_m_s", (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
    )
    assert axes["mass_scale"] == GridAxis("mass_scale", (1.1,))
    assert axes["cg_scale"] == RandomAxis("cg_scale", "choice", (0.0, 2.0))
    assert spec.seeds == (5, 6, 7)
    assert [a.name for a in spec.condition_axes()] == ["current_speed_m_s", "damping_scale"]
    assert spec.report_axis == "current_speed_m_s"
    assert spec.run_count() == 11 * 2 * 3 * 2


def test_axis_table_matches_the_task_fields() -> None:
    fields = [f.name for f in dataclasses.fields(RunTask)]
    assert fields[4:] == list(AXES)


# ------------------------------------------------------------------------------- draws


def test_random_draws_are_seeded_paired_and_independent_per_axis() -> None:
    top = {
        "seeds": [1, 2, 3],
        "controllers": ["dobmpc", "mpc"],
        "axes": {"current_speed_m_s": [0.1, 0.5], "mass_scale": {"uniform": [0.7, 1.3]}},
    }
    a = expand(spec_of(**top))
    assert [task_id(t) for t in a] == [task_id(t) for t in expand(spec_of(**top))]
    by_seed: dict[int, set[float]] = {}
    for t in a:
        by_seed.setdefault(t.seed, set()).add(t.mass_scale)
    # One draw per seed, shared by both conditions and both controllers.
    assert all(len(v) == 1 for v in by_seed.values())
    assert len({next(iter(v)) for v in by_seed.values()}) == 3
    # Another random axis leaves the mass draws as they were; another draw seed does not.
    top_more = {**top, "axes": {**top["axes"], "cg_scale": {"uniform": [0, 2]}}}
    assert [t.mass_scale for t in expand(spec_of(**top_more))] == [t.mass_scale for t in a]
    assert [t.mass_scale for t in expand(spec_of(**top, seed=9))] != [t.mass_scale for t in a]


def test_choice_draws_cover_their_values() -> None:
    tasks = expand(
        spec_of(seeds={"first": 0, "count": 40}, axes={"latency_steps": {"choice": [0, 2]}})
    )
    assert {t.latency_steps for t in tasks} == {0, 2}


# ------------------------------------------------------------------------------ run ids


def test_run_id_changes_with_every_input_and_not_otherwise() -> None:
    base = RunTask("dobmpc", Circle(), 1, RunSettings())
    ids = {task_id(base)}
    variants = [
        dataclasses.replace(base, controller="mpc"),
        dataclasses.replace(base, seed=2),
        dataclasses.replace(base, mass_scale=1.1),
        dataclasses.replace(base, latency_steps=1),
        dataclasses.replace(base, trajectory=Circle(radius_m=4.0)),
        dataclasses.replace(base, settings=RunSettings(duration_s=60.0)),
        dataclasses.replace(
            base,
            settings=dataclasses.replace(
                RunSettings(), world=dataclasses.replace(RunSettings().world, X_uu=-141.0)
            ),
        ),
    ]
    for v in variants:
        ids.add(task_id(v))
    assert len(ids) == 1 + len(variants)
    assert task_id(RunTask("dobmpc", Circle(), 1, RunSettings())) == task_id(base)


def test_runs_through_the_sitl_have_their_own_ids() -> None:
    base = RunTask("dobmpc", Circle(), 1, RunSettings())
    sitl = dataclasses.replace(base, settings=RunSettings(through_sitl=True))
    assert task_id(sitl) != task_id(base)


def test_what_a_run_through_the_sitl_cannot_vary_is_refused() -> None:
    check_through_sitl(spec_of(axes={"latency_steps": 0}))
    with pytest.raises(SweepError, match=r"axes\.latency_steps"):
        check_through_sitl(spec_of(axes={"latency_steps": {"choice": [0, 1]}}))
    with pytest.raises(SweepError, match="controller: with --through-sitl"):
        check_through_sitl(spec_of(controller={"pid": {"damping_ratio": [0.8, 0.8, 0.8]}}))
    with pytest.raises(SweepError, match="estimator: with --through-sitl"):
        check_through_sitl(spec_of(estimator={"pos_std_m": 0.05}))


def test_run_ids_are_the_same_in_another_process() -> None:
    code = (
        "import pathlib; from rov_companion.lab.sweep.loader import load_sweep;"
        "from rov_companion.lab.sweep.runs import expand;"
        "from rov_companion.lab.sweep.results import task_id;"
        f"tasks = expand(load_sweep(pathlib.Path({str(QUICK)!r})));"
        "print(' '.join(task_id(t) for t in tasks))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO
    ).stdout.split()
    assert out == [task_id(t) for t in expand(load_sweep(QUICK))]


# ------------------------------------------------------------------------------ a run


def test_a_default_task_is_the_paper_scenario() -> None:
    settings = RunSettings(duration_s=20.0, steady_window_s=(5.0, 20.0))
    row = run_one(RunTask("dobmpc", Circle(), 3, settings))
    scenario = Scenario(duration_s=20.0, steady_window_s=(5.0, 20.0), seed=3)
    m = run_metrics(run_in_process("dobmpc", scenario), scenario)
    for key in ("pos_err_rms_m", "pos_err_max_m", "yaw_err_rms_rad", "solver_failures"):
        assert row[key] == m[key], key
    assert row["failed"] is False and row["failure"] == ""
    assert set(row) == set(COLUMNS)
    assert row["guard_stopped"] is False and row["guard_stop_s"] is None
    assert row["guard_symptom"] == row["guard_reason"] == ""


def test_the_loop_guard_is_recorded_where_the_loop_breaks() -> None:
    """The paper's model on a truth at 0.1x yaw inertia with no added mass (the mismatch
    sweep's breaking corner): the guard's verdict within 10 s, and the run goes on to its end
    (its errors over the whole window). The time is that of a guard fed the run's forces,
    D_hat and error (the true state, which the controller sees here) step by step."""
    world = TruthParams(X_uu=-141.0, Y_vv=-217.0, N_rr=-1.5)
    settings = RunSettings(duration_s=12.0, steady_window_s=(6.0, 12.0), world=world)
    task = RunTask(
        "dobmpc", Circle(), 1, settings, inertia_scale=0.1, added_mass_scale=0.0, mass_scale=0.5
    )
    row = run_one(task)
    assert row["guard_stopped"] is True
    stop_s = float(row["guard_stop_s"])  # type: ignore[arg-type]
    assert 0.0 < stop_s <= 10.0
    assert row["guard_symptom"] in ("saturation", "limit_cycle", "growing_error")
    assert str(row["guard_reason"]).startswith(("thrust", "thruster", "D_hat", "position", "yaw"))
    log = run_in_process("dobmpc", task.scenario())
    assert log.time_s[-1] == 12.0 and np.isfinite(row["pos_err_rms_m"])  # type: ignore[arg-type]
    guard = LoopGuard(GuardConfig(), thrust_min_n=-40.0, thrust_max_n=50.0, period_s=0.1)
    error = np.zeros(6)
    first = None
    for k, t in enumerate(log.time_s):
        error[:3] = log.errors()[k]
        if guard.update(log.forces_n[k], log.d_hat[k], error) is not None:
            first = float(t)
            break
    assert log.guard_stop is not None
    assert first == stop_s == log.guard_stop.time_s


def test_no_guard_no_guard_columns() -> None:
    """A scenario with the guard off leaves the columns as not recorded."""
    log = run_in_process("pid", Scenario(duration_s=1.0, guard=GuardConfig(enabled=False)))
    assert not log.guard_watched and log.guard_stop is None


def test_task_scenario_applies_the_axes() -> None:
    task = RunTask(
        "mpc",
        Circle(),
        1,
        RunSettings(),
        current_speed_m_s=0.02,
        current_band_m_s=0.05,
        current_direction_rad=1.0,
        mass_scale=1.3,
        inertia_scale=0.8,
        damping_scale=0.5,
        added_mass_scale=2.0,
        cg_scale=3.0,
        thruster_efficiency=0.9,
        sensor_noise_scale=2.0,
        latency_steps=2,
    )
    s = task.scenario()
    t = s.truth
    assert (t.mass_kg, t.inertia_z_kg_m2) == pytest.approx((13.0, 1.6), rel=1e-12)
    assert (t.X_u, t.X_udot) == pytest.approx((-3.6, -5.8), rel=1e-12)
    assert t.cg_body_m == pytest.approx((0.03, 0.03), rel=1e-12)
    assert t.thruster_efficiency == pytest.approx((0.9,) * 4, rel=1e-12)
    c = t.current
    assert (c.speed_min_m_s, c.speed_max_m_s, c.speed_initial_m_s) == pytest.approx(
        (0.0, 0.07, 0.02)
    )
    assert c.direction_rad == 1.0
    # The controller keeps the nominal model: the mismatch is the truth's.
    assert s.controller.rigid_body.mass_kg == 10.0
    assert s.sensor_noise is not None and s.sensor_noise.pos_m == pytest.approx(0.04)
    assert s.estimator.pos_std_m == pytest.approx(0.04)
    assert s.latency_steps == 2
    assert dataclasses.replace(task, sensor_noise_scale=0.0).scenario().sensor_noise is None


def test_a_run_that_raises_is_a_failed_row() -> None:
    row = run_one(RunTask("lqr", Circle(), 1, RunSettings(duration_s=1.0, steady_window_s=(0, 1))))
    assert row["failed"] is True
    assert str(row["failure"]).startswith("error: ValueError: unknown controller 'lqr'")
    assert math.isnan(float(row["pos_err_rms_m"]))  # type: ignore[arg-type]
    assert row["solver_failures"] is None


def test_a_run_beyond_the_error_limit_is_lost_track() -> None:
    spec = spec_of(**short(), failure={"pos_err_max_m": 1e-3}, controllers=["pid"])
    row = run_one(expand(spec)[0])
    assert row["failed"] is True and row["failure"] == "lost_track"


# ------------------------------------------------------------------------ results file


def test_results_round_trip_exactly(tmp_path: Path) -> None:
    rows = [run_one(t) for t in expand(spec_of(**short(), controllers=["pid"]))]
    rows.append(
        run_one(RunTask("lqr", Circle(), 1, RunSettings(duration_s=1.0, steady_window_s=(0, 1))))
    )
    path = tmp_path / "r.csv"
    write_results(path, rows)
    back = read_results(path)
    assert without_timing(back[0]) == without_timing(rows[0])
    assert back[0]["wall_time_s"] == rows[0]["wall_time_s"]
    assert back[1]["solver_failures"] is None and back[1]["failed"] is True
    assert math.isnan(float(back[1]["pos_err_rms_m"]))  # type: ignore[arg-type]


def test_a_results_file_with_other_columns_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "r.csv"
    path.write_text("run_id,controller\nabc,dobmpc\n")
    with pytest.raises(SweepError, match="columns are not this version's"):
        read_results(path)


def test_a_results_file_without_the_guard_columns_reads_them_as_not_recorded(
    tmp_path: Path,
) -> None:
    """Files written before the guard was recorded keep their runs (same ids, no rerun); the
    guard reads as not recorded, and the table then has no guard columns."""
    spec = spec_of(**short(current_speed_m_s=[0.0, 0.2]), controllers=["pid"])
    tasks = expand(spec)
    path = tmp_path / "results.csv"
    rows = execute(tasks, path, SerialBackend()).rows
    assert all(r["guard_stopped"] is False for r in rows)
    old = [{k: v for k, v in r.items() if k not in GUARD_COLUMNS} for r in rows]
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        header = [c for c in COLUMNS if c not in GUARD_COLUMNS]
        writer.writerow(header)
        for r in old:
            writer.writerow([format_cell(r[c]) for c in header])
    again = CountingBackend()
    outcome = execute(tasks, path, again)
    assert again.ran == []
    assert [r["guard_stopped"] for r in outcome.rows] == [None, None]
    assert {r["guard_symptom"] for r in outcome.rows} == {""}
    assert "guard" not in markdown_table(spec, outcome.rows, [])
    # Rewritten with the columns, empty: still not recorded.
    assert [r["guard_stopped"] for r in read_results(path)] == [None, None]


class CountingBackend(SerialBackend):
    def __init__(self) -> None:
        self.ran: list[str] = []

    def run(self, tasks):
        for row in super().run(tasks):
            self.ran.append(str(row["run_id"]))
            yield row


def test_rerun_skips_finished_runs_and_completes_an_interrupted_one(tmp_path: Path) -> None:
    tasks = expand(spec_of(**short(current_speed_m_s=[0.0, 0.2]), controllers=["pid", "mpc"]))
    path = tmp_path / "out" / "results.csv"
    first = CountingBackend()
    a = execute(tasks, path, first)
    assert len(first.ran) == 4 and a.new_runs == 4
    again = CountingBackend()
    b = execute(tasks, path, again)
    assert again.ran == [] and b.new_runs == 0 and b.rows == a.rows
    # An interrupted sweep: two whole rows and a line cut short. Only the rest is run.
    text = path.read_text().splitlines()
    path.write_text("\n".join(text[:3]) + "\n" + text[3][:20])
    third = CountingBackend()
    c = execute(tasks, path, third)
    assert third.ran == [task_id(t) for t in tasks[2:]]
    assert [without_timing(r) for r in c.rows] == [without_timing(r) for r in a.rows]
    # The file is whole again and in task order.
    assert [r["run_id"] for r in read_results(path)] == [task_id(t) for t in tasks]


def test_rows_of_other_runs_in_the_file_are_kept(tmp_path: Path) -> None:
    path = tmp_path / "results.csv"
    old = expand(spec_of(**short(), controllers=["pid"]))
    execute(old, path, SerialBackend())
    new = expand(spec_of(**short(), controllers=["mpc"]))
    outcome = execute(new, path, SerialBackend())
    assert [r["controller"] for r in outcome.rows] == ["mpc"]
    assert [r["controller"] for r in read_results(path)] == ["mpc", "pid"]


def test_process_pool_rows_equal_serial_rows(tmp_path: Path) -> None:
    spec = spec_of(
        **short(
            current_speed_m_s=[0.0, 0.3],
            sensor_noise_scale={"choice": [0.0, 1.0]},
            latency_steps=1,
        ),
        controllers=["dobmpc", "pid"],
        seeds=[1, 2],
    )
    tasks = expand(spec)
    serial = execute(tasks, tmp_path / "serial.csv", SerialBackend())
    pool = execute(tasks, tmp_path / "pool.csv", ProcessPoolBackend(2))
    assert pool.new_runs == len(tasks) == 8
    assert [without_timing(r) for r in pool.rows] == [without_timing(r) for r in serial.rows]


def test_two_hundred_runs_through_the_pool_are_all_recorded(tmp_path: Path) -> None:
    spec = spec_of(
        duration_s=0.5,
        steady_window_s=[0.0, 0.5],
        controllers=["mpc", "pid"],
        seeds={"first": 1, "count": 100},
        axes={"mass_scale": {"uniform": [0.7, 1.3]}},
    )
    tasks = expand(spec)
    stream = io.StringIO()
    bar = ProgressBar(stream, interactive=False)
    outcome = execute(tasks, tmp_path / "results.csv", ProcessPoolBackend(2), bar)
    assert outcome.new_runs == 200 and len(read_results(tmp_path / "results.csv")) == 200
    assert stream.getvalue().count("\n") == 10
    assert stream.getvalue().splitlines()[-1].startswith(f"[{'#' * 30}] 200/200 runs")


# ------------------------------------------------------------------- summary and table


def fake_row(controller: str, speed: float, pos_rms_m: float, failed: bool = False) -> Row:
    row: Row = dict.fromkeys(COLUMNS)
    row.update(
        run_id=f"{controller}{speed}{pos_rms_m}",
        controller=controller,
        trajectory="circle",
        seed=1,
        current_speed_m_s=speed,
        mass_scale=1.0,
        pos_err_rms_m=pos_rms_m,
        yaw_err_rms_rad=0.01,
        failed=failed,
        failure="lost_track" if failed else "",
    )
    return row


def fake_outcome(rows: list[Row]) -> SweepOutcome:
    return SweepOutcome(tuple(rows), len(rows), 2.0, "serial", 1)


def test_summary_statistics_per_controller_and_condition() -> None:
    spec = spec_of(axes={"current_speed_m_s": [0.0, 1.0]}, controllers=["dobmpc"])
    rows = [fake_row("dobmpc", 0.0, v * 1e-3) for v in range(1, 21)]
    rows.append(fake_row("dobmpc", 1.0, 2.0, failed=True))
    s = summarize(spec, fake_outcome(rows))
    assert s["runs_per_s"] == pytest.approx(21 / 2.0)
    first, second = s["conditions"]
    assert first["condition"] == {"current_speed_m_s": 0.0}
    assert first["pos_err_rms_m"]["median"] == pytest.approx(10.5e-3)
    assert first["pos_err_rms_m"]["p95"] == pytest.approx(
        np.percentile(np.arange(1, 21), 95) * 1e-3
    )
    # 1..10 mm of 1..20 mm are within the 10 mm target.
    assert first["failure_rate"] == 0.0 and first["within_target_fraction"] == 0.5
    assert second["failure_rate"] == 1.0 and second["within_target_fraction"] == 0.0
    assert s["controllers"]["dobmpc"]["runs"] == 21


def test_markdown_table_and_envelope_line() -> None:
    spec = spec_of(axes={"current_speed_m_s": [0.0, 0.5, 1.0]}, controllers=["dobmpc", "mpc"])
    rows = [
        fake_row("dobmpc", 0.0, 0.001),
        fake_row("dobmpc", 0.5, 0.005),
        fake_row("dobmpc", 1.0, 0.5, failed=True),
        fake_row("mpc", 0.0, 0.05),
        fake_row("mpc", 0.5, 0.005),
        fake_row("mpc", 1.0, 0.5),
    ]
    text = markdown_table(spec, rows, [Path("out/x.png")])
    lines = text.splitlines()
    assert lines[0] == (
        "| current speed [m/s] | DOBMPC pos RMS p95 [mm] | DOBMPC <= 10 mm "
        "| MPC pos RMS p95 [mm] | MPC <= 10 mm |"
    )
    assert lines[2] == "| 0 | 1.00 | 100 % | 50.00 | 0 % |"
    assert lines[4] == "| 1 | 500.00 | 0 % | 500.00 | 0 % |"
    assert "Every run within 10 mm: DOBMPC up to current_speed_m_s = 0.5, MPC: nowhere." in lines
    assert lines[-1] == "![x](out/x.png)"


def guard_row(inertia: float, added: float, pos_rms_m: float, stop_s: float | None) -> Row:
    row = fake_row("dobmpc", 0.05, pos_rms_m)
    row.update(
        run_id=f"{inertia}-{added}-{pos_rms_m}",
        inertia_scale=inertia,
        added_mass_scale=added,
        guard_stopped=stop_s is not None,
        guard_stop_s=stop_s,
        guard_symptom="" if stop_s is None else "limit_cycle",
        guard_reason="" if stop_s is None else "thruster 1 force alternating",
    )
    return row


def test_markdown_table_with_the_guard_and_a_split_axis() -> None:
    spec = spec_of(
        axes={"inertia_scale": [0.1, 1.0], "added_mass_scale": [0.0, 1.0]},
        controllers=["dobmpc"],
        report={"axis": "inertia_scale", "split": "added_mass_scale"},
    )
    rows = [
        guard_row(0.1, 0.0, 3.0, 2.0),
        guard_row(0.1, 0.0, 0.5, 4.0),
        guard_row(0.1, 1.0, 0.005, None),
        guard_row(0.1, 1.0, 0.004, None),
        guard_row(1.0, 0.0, 0.006, None),
        guard_row(1.0, 0.0, 0.007, 30.0),
        guard_row(1.0, 1.0, 0.005, None),
        guard_row(1.0, 1.0, 0.005, None),
    ]
    lines = markdown_table(spec, rows, []).splitlines()
    assert lines[0] == (
        "| truth inertia / nominal | added mass scale | DOBMPC pos RMS p95 [mm] "
        "| DOBMPC <= 10 mm | DOBMPC guard stops | DOBMPC guard stop p95 [s] |"
    )
    p95 = np.percentile([2.0, 4.0], 95)
    assert (
        lines[2] == f"| 0.1 | 0 | {np.percentile([3000, 500], 95):.2f} | 0 % | 2 / 2 | {p95:.1f} |"
    )
    assert lines[3] == "| 0.1 | 1 | 4.95 | 100 % | 0 / 2 | - |"
    assert lines[4] == "| 1 | 0 | 6.95 | 100 % | 1 / 2 | 30.0 |"
    assert lines[5] == "| 1 | 1 | 5.00 | 100 % | 0 / 2 | - |"
    assert "2 runs per cell" in lines[7] and "added_mass_scale" not in lines[7]
    assert "Every run within 10 mm: DOBMPC: nowhere." in lines
    assert lines[-1].endswith(
        "DOBMPC: 3 of 8 runs stopped at 2.0-30.0 s, 1 of the 6 within target."
    )


def test_plots_ring_the_guard_stops_and_follow_the_report_axis(tmp_path: Path) -> None:
    spec = spec_of(
        axes={"inertia_scale": [0.1, 1.0], "added_mass_scale": [0.0, 1.0]},
        controllers=["dobmpc"],
        report={"axis": "inertia_scale", "split": "added_mass_scale"},
    )
    rows = [guard_row(0.1, 0.0, 3.0, 2.0), guard_row(1.0, 1.0, 0.005, None)]
    paths = write_plots(spec, rows, tmp_path)
    assert [p.name for p in paths] == ["error_vs_inertia_scale.png"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plots_are_written_for_the_axes_that_vary(tmp_path: Path) -> None:
    spec = spec_of(axes={"current_speed_m_s": [0.0, 0.5]}, controllers=["dobmpc", "mpc"])
    rows = [fake_row(c, v, 0.002 + v) for c in ("dobmpc", "mpc") for v in (0.0, 0.5)]
    rows[1] = fake_row("dobmpc", 0.5, 0.3, failed=True)
    paths = write_plots(spec, rows, tmp_path)
    # The mass does not vary here: only the current plot.
    assert [p.name for p in paths] == ["error_vs_current_speed.png"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_progress_bar_redraws_in_place_on_a_terminal() -> None:
    stream = io.StringIO()
    now = [0.0]
    bar = ProgressBar(stream, interactive=True, clock=lambda: now[0])
    bar.start(4)
    for _ in range(2):
        now[0] += 1.0
        bar.advance()
    bar.close()
    text = stream.getvalue()
    assert text.count("\r") == 2 and text.endswith("\n")
    assert "2/4 runs, 1.00 runs/s, 2 s left" in text


# ---------------------------------------------------------------------------- command


def test_sweep_command_prints_the_table_and_resumes(tmp_path: Path, capsys) -> None:
    out = tmp_path / "quick"
    args = ["sweep", str(QUICK), "--out", str(out), "--no-progress", "--workers", "2"]
    assert cli.main(args) == 0
    text = capsys.readouterr().out
    assert "12 runs (12 run now in" in text
    assert {p.name for p in out.iterdir()} == {
        "results.csv",
        "summary.json",
        "error_vs_current_speed.png",
        "error_vs_mass_mismatch.png",
    }
    assert cli.main([*args, "--markdown"]) == 0
    table = capsys.readouterr().out
    assert table.startswith("| current speed [m/s] | DOBMPC pos RMS p95 [mm] |")
    assert "12 runs" not in table
    assert cli.main([*args, "--dry-run"]) == 0
    assert "12 runs, 0 to do" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--through-sitl"], "axes.latency_steps: is not available with --through-sitl"),
        (["--address", "auto"], "--address: only with --backend ray"),
        (["--workers", "0"], "--workers: must be >= 1"),
    ],
)
def test_sweep_command_errors(tmp_path: Path, capsys, extra: list[str], message: str) -> None:
    assert cli.main(["sweep", str(QUICK), "--out", str(tmp_path), *extra]) == 2
    assert message in capsys.readouterr().err


# ------------------------------------------------ sim: sensor noise and latency options


def test_latency_gives_the_controller_the_state_of_k_steps_before() -> None:
    latency = 3
    scenario = Scenario(duration_s=6.0, steady_window_s=(0.0, 6.0), latency_steps=latency)
    log = run_in_process("pid", scenario)
    # A second PID fed the logged truth k steps late must give the logged commands.
    pid = PidController(scenario.controller)
    for k, t in enumerate(log.time_s):
        j = max(0, k - latency)
        state = VehicleState(log.time_s[j], log.eta_true[j], log.eta_dot_true[j])
        step = pid.step(state, scenario.trajectory.sample(float(t)))
        np.testing.assert_array_equal(step.forces_n, log.forces_n[k])


def test_sensor_noise_goes_through_the_estimator_and_leaves_the_current_alone() -> None:
    base = Scenario(duration_s=40.0, steady_window_s=(20.0, 40.0))
    metrics = {}
    logs = {}
    for scale in (0.0, 0.25, 1.0):
        noise = (
            None
            if scale == 0
            else SensorNoise(0.02 * scale, 0.05 * scale, 0.0087 * scale, 0.02 * scale)
        )
        s = dataclasses.replace(base, sensor_noise=noise)
        logs[scale] = run_in_process("dobmpc", s)
        metrics[scale] = run_metrics(logs[scale], s)["pos_err_rms_m"]
    np.testing.assert_array_equal(logs[0.0].current_earth_m_s, logs[1.0].current_earth_m_s)
    assert not np.array_equal(logs[0.0].eta_true, logs[1.0].eta_true)
    # More noise, more error; at the estimator's design noise the error stays below 5 cm
    # (measured 22 mm over 120 s).
    assert metrics[0.0] < metrics[0.25] < metrics[1.0] < 0.05


# ---------------------------------------------------------------- code versions
def test_the_code_version_covers_controller_model_truth_loop_and_over_mavlink_the_daemon() -> None:
    in_process = {name for name, _ in version.source_files(through_sitl=False)}
    assert {
        "rov_companion/control/mpc.py",
        "rov_companion/control/model.py",
        "rov_companion/control/observer.py",
        "rov_companion/lab/in_process.py",
        "sitl/dynamics.py",
        "sitl/current.py",
    } <= in_process
    assert "rov_companion/daemon/core.py" not in in_process
    over_mavlink = {name for name, _ in version.source_files(through_sitl=True)}
    assert {"rov_companion/daemon/core.py", "sitl/server.py", "sitl/autopilot/core.py"} <= (
        over_mavlink
    )
    assert version.code_version(False) != version.code_version(True)
    assert len(version.code_version(False)) == version.DIGITS


CODE = '''"""A module."""

GAIN = 1.0  # the gain


class Params:
    """Parameters."""

    rate_hz: float = 10.0
    """How often [Hz]."""

    def period_s(self) -> float:
        """The period."""
        return 1.0 / self.rate_hz
'''


@pytest.mark.parametrize(
    ("edit", "same"),
    [
        (("A module.", "A module, described otherwise."), True),
        (("# the gain", "# the gain, commented otherwise"), True),
        (('"""How often [Hz]."""', '"""How often, per second [Hz]."""'), True),
        (('        """The period."""\n', ""), True),
        (("        return", "\n        # a comment and a blank line\n        return"), True),
        (("GAIN = 1.0", "GAIN = 1.5"), False),
        (("rate_hz: float = 10.0", "rate_hz: float = 20.0"), False),
        (("return 1.0 / self.rate_hz", "return 2.0 / self.rate_hz"), False),
        (('"""The period."""', '"""The period."""\n        print("x")'), False),
    ],
)
def test_the_code_version_follows_the_code_not_its_comments_or_docstrings(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, edit: tuple[str, str], same: bool
) -> None:
    """On a temporary module: an edit of a comment, a docstring, an attribute docstring or the
    layout keeps the version; an edit of what runs changes it."""
    source = tmp_path / "mpc.py"
    monkeypatch.setattr(version, "source_files", lambda through_sitl: [("c/mpc.py", source)])
    compute = version.code_version.__wrapped__
    source.write_text(CODE)
    before = compute(False)
    assert edit[0] in CODE
    source.write_text(CODE.replace(edit[0], edit[1]))
    assert (compute(False) == before) is same
    source.write_text(CODE)
    assert compute(False) == before


def test_the_code_version_is_the_same_in_another_process() -> None:
    out = subprocess.run(
        [sys.executable, "-c", "from rov_companion.lab.sweep import results as version; "
         "print(version.code_version(False), version.code_version(True))"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    assert out.stdout.split() == [version.code_version(False), version.code_version(True)]


def test_rows_of_another_code_version_are_stale_run_again_and_marked_in_the_table(
    tmp_path: Path,
) -> None:
    spec = spec_of(**short(current_speed_m_s=[0.0, 0.2]), controllers=["pid"])
    tasks = expand(spec)
    path = tmp_path / "results.csv"
    rows = execute(tasks, path, SerialBackend()).rows
    assert {r["code_version"] for r in rows} == {version.code_version(False)}
    assert "Stale" not in markdown_table(spec, rows, [], mark_stale=True)
    # One row of other code: only that one is run again.
    write_results(path, [{**rows[0], "code_version": "0123456789ab"}, rows[1]])
    stale_table = markdown_table(spec, read_results(path), [], mark_stale=True)
    assert stale_table.endswith(
        f"**Stale:** 1 of 2 runs were computed by another code version than the present "
        f"({version.code_version(False)}); `rov-companion sweep {spec.source}` runs them again."
    )
    assert "Stale" not in markdown_table(spec, read_results(path), [])
    again = CountingBackend()
    outcome = execute(tasks, path, again)
    assert again.ran == [task_id(tasks[0])]
    assert [r["code_version"] for r in read_results(path)] == [version.code_version(False)] * 2
    assert without_timing(outcome.rows[0]) == without_timing(rows[0])
    # A file written before the version was recorded: every row is stale.
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        header = [c for c in COLUMNS if c != "code_version"]
        writer.writerow(header)
        for r in rows:
            writer.writerow([format_cell(r[c]) for c in header])
    assert [r["code_version"] for r in read_results(path)] == ["", ""]
    everything = CountingBackend()
    execute(tasks, path, everything)
    assert everything.ran == [task_id(t) for t in tasks]


def test_sweep_dry_run_counts_stale_rows_and_prints_the_table_as_it_is(
    tmp_path: Path, capsys
) -> None:
    sweep = tmp_path / "s.yaml"
    sweep.write_text(
        "name: s\ncontrollers: [pid]\nseeds: [1]\nduration_s: 1.0\n"
        "steady_window_s: [0.0, 1.0]\naxes: {current_speed_m_s: [0.0, 0.2]}\n"
    )
    out = tmp_path / "out"
    assert cli.main(["sweep", str(sweep), "--out", str(out)]) == 0
    rows = read_results(out / "results.csv")
    write_results(out / "results.csv", [{**rows[0], "code_version": "old"}, rows[1]])
    capsys.readouterr()
    assert cli.main(["sweep", str(sweep), "--out", str(out), "--dry-run", "--markdown"]) == 0
    text = capsys.readouterr().out
    assert "2 runs, 1 to do (1 of them stale" in text
    assert "**Stale:** 1 of 2 runs" in text
