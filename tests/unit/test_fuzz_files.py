"""Fuzzed trajectory and configuration files: each is accepted, or rejected with the project's
own error type (TrajectoryError, ConfigError) and a message that names the problem; never
another exception, never a hang.

Three parts: the harness itself (classification, bounds, reproducibility); hand-made cases,
one per kind of defect the fuzzer found (each fixed: a control character in YAML, durations
and routes too long to sample, an unprefixed route error); and a bounded campaign, run as a
separate process with an address-space limit so that a case that allocates without bound
fails there and not in the test process. The campaign passes only when no case crashes,
hangs or is rejected without naming the problem.
"""

from __future__ import annotations

import json
import os
import random
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from rov_companion.daemon.strict_yaml import ConfigError
from rov_companion.lab.fuzz.files import (
    VERDICTS,
    FileTarget,
    config_names_problem,
    fuzz_files,
    load_and_build_service,
    load_and_check_trajectory,
    run_case,
    trajectory_names_problem,
)
from rov_companion.lab.fuzz.mutations import Mutator, mutations_for
from rov_companion.trajectory.validate import InfeasibleTrajectoryError, TrajectoryError
from tests.fault_table import report

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs"
TRAJECTORIES = sorted((CONFIGS / "trajectories").glob("*.*"))

# Failure signatures (see FileFuzzReport) of known, unfixed defects: none. Every defect the
# fuzzer found has its hand-made case below and is fixed; a failure of any kind fails the
# campaign.
KNOWN_FAILURES: tuple[str, ...] = ()


# ---------------------------------------------------------------- the harness


def _raise(exc: BaseException) -> Callable[[Path], object]:
    def load(path: Path) -> object:
        raise exc

    return load


def _accept(path: Path) -> object:
    return path


def _names_path(exc: Exception, path: Path) -> bool:
    return str(path) in str(exc)


@pytest.mark.parametrize(
    ("load", "verdict"),
    [
        (_accept, "accepted"),
        (_raise(TrajectoryError("/x.yaml:1: shape: bad")), "rejected"),
        (_raise(TrajectoryError("bad")), "unclear"),
        (_raise(KeyError("shape")), "crashed"),
        (_raise(MemoryError()), "crashed"),
    ],
)
def test_run_case_classifies(load: Callable[[Path], object], verdict: str) -> None:
    got, _, _, _ = run_case(load, Path("/x.yaml"), (TrajectoryError,), _names_path, 5.0)
    assert got == verdict


def test_run_case_stops_a_case_that_runs_too_long() -> None:
    def spin(path: Path) -> object:
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            pass
        return None

    start = time.monotonic()
    verdict, _, message, elapsed = run_case(spin, Path("/x"), (TrajectoryError,), _names_path, 0.2)
    assert verdict == "timeout"
    assert "0.2 s" in message
    assert time.monotonic() - start < 1.0
    assert elapsed == pytest.approx(0.2, abs=0.2)


def test_a_loader_catching_exception_cannot_swallow_the_time_limit() -> None:
    def stubborn(path: Path) -> object:
        try:
            time.sleep(2.0)
        except Exception:
            return None
        return None

    verdict, _, _, _ = run_case(stubborn, Path("/x"), (TrajectoryError,), _names_path, 0.1)
    assert verdict == "timeout"


def test_problem_naming_rules() -> None:
    p = Path("/tmp/case/line.yaml")
    assert trajectory_names_problem(TrajectoryError(f"{p}:3: speed_m_s: -1 must be positive"), p)
    assert trajectory_names_problem(InfeasibleTrajectoryError(2.0, "speed 3 m/s above 1 m/s"), p)
    assert not trajectory_names_problem(TrajectoryError("the route does not move"), p)
    assert not trajectory_names_problem(TrajectoryError(f"{p}:1: two\nlines"), p)
    s = Path("/tmp/case/service.yaml")
    assert config_names_problem(ConfigError("loop.period_s", "must be > 0"), s)
    assert config_names_problem(ConfigError("", f"{s}: not valid YAML: ...\n  line 3"), s)
    assert config_names_problem(ConfigError("", "the service file must be a mapping"), s)
    assert not config_names_problem(ConfigError("", "bad"), s)
    assert config_names_problem(TrajectoryError("duration 0 s is not positive"), s)


def test_mutations_are_reproducible_and_return_text() -> None:
    for seed_file in [*TRAJECTORIES, CONFIGS / "service.yaml", CONFIGS / "vehicles" / "paper.yaml"]:
        text = seed_file.read_text()
        for name in mutations_for(seed_file.suffix):
            a = getattr(Mutator(random.Random(5)), name)(text)
            b = getattr(Mutator(random.Random(5)), name)(text)
            assert isinstance(a, str)
            assert a == b, (seed_file.name, name)


def test_yaml_tree_mutation_changes_the_document() -> None:
    text = (CONFIGS / "vehicles" / "paper.yaml").read_text()
    original = yaml.safe_load(text)
    changed = 0
    for seed in range(50):
        out = Mutator(random.Random(seed)).yaml_tree(text)
        changed += yaml.safe_load(out) != original
    # Some operations may leave it equal (a value replaced by the same value): rarely.
    assert changed >= 45


def test_fuzz_files_counts_keeps_failures_and_respects_its_bounds(tmp_path: Path) -> None:
    seeds = [CONFIGS / "trajectories" / "line.yaml", CONFIGS / "trajectories" / "slalom.csv"]

    def flaky(path: Path) -> object:
        # Rejects clearly, crashes on CSV, accepts the rest: a loader with one defect.
        if path.suffix == ".csv":
            raise KeyError("t_s")
        raise TrajectoryError(f"{path}:1: rejected")

    target = FileTarget("fake", tuple(seeds), flaky, (TrajectoryError,), trajectory_names_problem)
    found = fuzz_files([target], 40, 3, 60.0, tmp_path, max_case_s=5.0)
    assert found.cases == 40
    assert found.stopped_by == "count"
    assert sum(found.verdicts.values()) == 40
    assert found.verdicts["crashed"] + found.verdicts["rejected"] == 40
    assert found.failed == found.verdicts["crashed"] > 0
    # One signature (KeyError), one case kept, with its input on disk.
    assert list(found.signatures.values()) == [found.verdicts["crashed"]]
    assert len(found.failures) == 1
    assert Path(found.failures[0].kept_at).read_text() != ""
    again = fuzz_files([target], 40, 3, 60.0, tmp_path / "again", max_case_s=5.0)
    assert again.verdicts == found.verdicts

    ticks = iter(range(1000))
    timed = fuzz_files([target], 1000, 3, 5.0, tmp_path / "timed", clock=lambda: float(next(ticks)))
    assert timed.stopped_by == "time"
    assert timed.cases < 10


# ---------------------------------------------------------------- the shipped files


@pytest.mark.parametrize("path", TRAJECTORIES, ids=lambda p: p.name)
def test_shipped_trajectories_are_accepted(path: Path) -> None:
    load_and_check_trajectory(path)


def test_shipped_configuration_is_accepted() -> None:
    load_and_build_service(CONFIGS / "service.yaml")


# ---------------------------------------------------------------- one case per defect found


def _expect_clear_rejection(
    load: Callable[[Path], object],
    path: Path,
    expected: tuple[type[Exception], ...],
    names: Callable[[Exception, Path], bool],
    words: tuple[str, ...] = (),
) -> None:
    start = time.monotonic()
    verdict, error, message, _ = run_case(load, path, expected, names, 5.0)
    print(f"\n{path.name}: {verdict} {error}: {message}")
    assert verdict == "rejected", f"{verdict} {error}: {message}"
    assert time.monotonic() - start < 2.0
    for word in words:
        assert word in message


def _trajectory(tmp_path: Path, name: str, data: bytes | str) -> Path:
    p = tmp_path / name
    p.write_bytes(data.encode() if isinstance(data, str) else data)
    return p


def _rejects_trajectory(path: Path, *words: str) -> None:
    _expect_clear_rejection(
        load_and_check_trajectory, path, (TrajectoryError,), trajectory_names_problem, words
    )


def test_trajectory_not_utf8(tmp_path: Path) -> None:
    _rejects_trajectory(_trajectory(tmp_path, "bad.yaml", b"shape: line\nname: \xff\xfe\n"))


def test_trajectory_yaml_with_a_control_character(tmp_path: Path) -> None:
    _rejects_trajectory(_trajectory(tmp_path, "ctl.yaml", "shape: line\nname: a\x1bb\n"))


def test_trajectory_with_an_enormous_duration(tmp_path: Path) -> None:
    _rejects_trajectory(
        _trajectory(tmp_path, "long.yaml", "shape: circle\nduration_s: 1.0e+12\n"), "duration"
    )


def test_trajectory_with_the_largest_duration(tmp_path: Path) -> None:
    _rejects_trajectory(
        _trajectory(tmp_path, "huge.yaml", "shape: figure8\nduration_s: 1.0e+308\n"), "duration"
    )


def test_route_with_an_enormous_leg(tmp_path: Path) -> None:
    text = (
        "shape: waypoints\nspeed_m_s: 0.3\nwaypoints:\n"
        "  - {x_m: 0.0, y_m: 0.0}\n  - {x_m: 1.0e+12, y_m: 0.0}\n"
    )
    _rejects_trajectory(_trajectory(tmp_path, "far.yaml", text))


def test_qgc_mission_that_does_not_move(tmp_path: Path) -> None:
    row = "0\t3\t16\t0\t0\t0\t0\t47.3977420\t8.5455940\t-2.0\t1"
    text = f"QGC WPL 110\n1\t{row}\n2\t{row}\n"
    _rejects_trajectory(_trajectory(tmp_path, "still.waypoints", text))


def test_figure8_with_a_vanishing_rate(tmp_path: Path) -> None:
    text = "shape: figure8\nrate_rad_s: 5.0e-324\nduration_s: 120.0\n"
    _rejects_trajectory(_trajectory(tmp_path, "slow8.yaml", text), "rate_rad_s")


@pytest.fixture
def config_dir(tmp_path: Path) -> Path:
    # The defects below were found mutating the paper's vehicle file: the copy flies it.
    target = tmp_path / "configs"
    shutil.copytree(CONFIGS, target)
    _edit(target / "service.yaml", lambda d: d.update(vehicle="vehicles/paper.yaml"))
    return target


def _edit(path: Path, edit: Callable[[dict[str, Any]], None]) -> None:
    data = yaml.safe_load(path.read_text())
    edit(data)
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def _rejects_config(config_dir: Path, *words: str) -> None:
    _expect_clear_rejection(
        load_and_build_service,
        config_dir / "service.yaml",
        (ConfigError, TrajectoryError),
        config_names_problem,
        words,
    )


def test_config_with_a_control_character(config_dir: Path) -> None:
    p = config_dir / "service.yaml"
    p.write_text(p.read_text().replace("level: info", "level: in\x1bfo"))
    _rejects_config(config_dir)


def test_config_not_utf8(config_dir: Path) -> None:
    p = config_dir / "vehicles" / "paper.yaml"
    p.write_bytes(p.read_bytes() + b"\xff\xfe")
    _rejects_config(config_dir)


def test_config_trajectory_shape_as_a_list(config_dir: Path) -> None:
    _edit(
        config_dir / "service.yaml",
        lambda d: d["tracking"]["trajectory"].update(shape=["circle"]),
    )
    _rejects_config(config_dir, "tracking.trajectory.shape")


def test_config_thrusters_all_pointing_one_way(config_dir: Path) -> None:
    _edit(
        config_dir / "vehicles" / "paper.yaml",
        lambda d: d["controller"]["geometry"].update(angles_rad=[0.0, 0.0, 0.0, 0.0]),
    )
    _rejects_config(config_dir, "geometry")


def test_config_infinite_thruster_angle(config_dir: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["controller"]["geometry"]["angles_rad"][0] = float("-inf")

    _edit(config_dir / "vehicles" / "paper.yaml", edit)
    _rejects_config(config_dir, "angles_rad")


def test_config_enormous_estimator_std(config_dir: Path) -> None:
    _edit(config_dir / "service.yaml", lambda d: d["estimator"].update(pos_std_m=1e308))
    _rejects_config(config_dir, "pos_std_m")


def test_config_enormous_polygon(config_dir: Path) -> None:
    _edit(
        config_dir / "vehicles" / "paper.yaml",
        lambda d: d["controller"]["mpc"].update(polygon_sides=10**23),
    )
    _rejects_config(config_dir, "polygon_sides")


def test_config_terminal_law_that_does_not_stabilise(config_dir: Path) -> None:
    _edit(
        config_dir / "vehicles" / "paper.yaml",
        lambda d: d["controller"]["mpc"].update(c_s_times_dt=1e-300),
    )
    _rejects_config(config_dir, "mpc")


def test_config_mass_matrix_not_positive_definite(config_dir: Path) -> None:
    # 2 kg m^2 - 10 000 kg * (0.01^2 + 0.01^2) m^2 = 0.
    _edit(
        config_dir / "vehicles" / "paper.yaml",
        lambda d: d["controller"]["rigid_body"].update(mass_kg=1e4),
    )
    _rejects_config(config_dir, "rigid_body")


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy's overflow: the defect itself
def test_config_weight_too_large_for_the_solver(config_dir: Path) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["controller"]["mpc"]["R_diag"][1] = 1e308

    _edit(config_dir / "vehicles" / "paper.yaml", edit)
    _rejects_config(config_dir, "R_diag")


# ---------------------------------------------------------------- the campaign


def _known(signature: str) -> bool:
    return any(re.match(pattern, signature) for pattern in KNOWN_FAILURES)


def test_fuzz_campaign(tmp_path: Path) -> None:
    """400 fuzzed files (trajectories and configurations in turn), at most 90 s."""
    cmd = [
        sys.executable, "-m", "rov_companion.lab.fuzz", "files",
        "--count", "400", "--seed", "11", "--max-seconds", "90", "--max-case-s", "5",
        "--max-memory-mb", "3000", "--workdir", str(tmp_path),
    ]  # fmt: skip
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run(
        cmd, cwd=REPO, capture_output=True, text=True, timeout=180, env=env, check=False
    )
    # LAPACK writes its complaints about non-finite input to stdout: the report is the last line.
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    verdicts = result["verdicts"]
    report(
        "files_fuzz",
        cases=result["cases"],
        verdicts={v: verdicts[v] for v in VERDICTS},
        elapsed_s=round(result["elapsed_s"], 1),
        slowest_case_s=round(result["slowest_case_s"], 2),
    )
    for signature, count in result["signatures"].items():
        print(f"  {count:4d} x {signature}{'' if _known(signature) else '   <- NEW'}")
    assert result["cases"] >= 200
    assert verdicts["accepted"] > 0
    assert verdicts["rejected"] > result["cases"] // 2
    new = [s for s in result["signatures"] if not _known(s)]
    assert not new, f"new kinds of failure: {new}; inputs kept in {tmp_path}"
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
