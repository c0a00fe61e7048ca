"""`rov-companion sim` end to end: real SITL, daemon and upload processes, files checked."""

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytestmark = pytest.mark.integration

METRIC_KEYS = {
    "pos_err_rms_m", "pos_err_max_m", "yaw_err_rms_rad", "steady_window_s", "step_time_p50_s",
    "step_time_p99_s", "solver_failures", "thrust_saturated_fraction", "wall_time_s",
    "realtime_factor",
}  # fmt: skip
PLOTS = ("fig4a_path.png", "fig4b_errors.png", "fig4c_estimation_error.png", "fig5_thrusts.png")


def short_circle(tmp_path: Path) -> Path:
    path = tmp_path / "circle20.yaml"
    path.write_text("name: circle20\nshape: circle\nradius_m: 5.0\nduration_s: 20.0\n")
    return path


def run_sim(
    *args: str, timeout_s: float = 180.0, cwd: Path | None = None
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rov_companion", "sim", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
        cwd=cwd,
    )


def check_outputs(out: Path, controllers: tuple[str, ...]) -> dict[str, dict[str, object]]:
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == set(controllers)
    for name in controllers:
        assert METRIC_KEYS <= set(metrics[name])
        # Over MAVLink each step ran on the daemon's reply to its state: no lockstep time-out.
        assert metrics[name].get("lockstep_timeouts", 0) == 0
        assert metrics[name]["steady_window_s"] == [5.0, 20.0]
        lines = (out / f"{name}_log.csv").read_text().splitlines()
        assert lines[0].startswith("time_s,") and len(lines) > 150
    for plot in PLOTS:
        assert (out / plot).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return metrics


def test_sim_over_mavlink_writes_metrics_logs_and_plots(tmp_path: Path) -> None:
    """From a working directory of its own, with a relative --out and --trajectory: each path
    means the same to `sim`, the SITL and the daemon it starts."""
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    short_circle(tmp_path)
    result = run_sim("--out", "out", "--trajectory", "../circle20.yaml", cwd=cwd)
    out = cwd / "out"
    assert result.returncode == 0, result.stderr
    assert "DOBMPC" in result.stdout and "MPC" in result.stdout
    metrics = check_outputs(out, ("dobmpc", "mpc"))
    for name in ("dobmpc", "mpc"):
        assert metrics[name]["mode"] == "sitl+daemon over UDP"
        assert metrics[name]["solver_failures"] == 0
    # Over [5 s, 20 s] the baseline has not converged to its steady error yet; DOBMPC has.
    assert metrics["dobmpc"]["pos_err_rms_m"] <= 0.01
    assert metrics["mpc"]["pos_err_rms_m"] >= 5 * metrics["dobmpc"]["pos_err_rms_m"]
    # The daemons, SITLs and their logs stay in per-controller folders.
    assert (out / "dobmpc" / "truth.csv").exists() and (out / "mpc" / "steps.csv").exists()
    assert sorted(p.name for p in (out / "dobmpc").iterdir() if p.is_dir()) == []


def test_sim_in_process_writes_the_same_files(tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = run_sim("--in-process", "--out", str(out), "--trajectory", str(short_circle(tmp_path)))
    assert result.returncode == 0, result.stderr
    metrics = check_outputs(out, ("dobmpc", "mpc"))
    assert metrics["dobmpc"]["mode"] == "in-process"


def test_sim_rejects_a_bad_trajectory_file_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("shape: circle\nradius_m: -5\n")
    result = run_sim("--in-process", "--out", str(tmp_path / "o"), "--trajectory", str(bad))
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "bad.yaml" in result.stderr


CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def test_sim_against_another_world_and_vehicle_file(tmp_path: Path) -> None:
    """--world (the truth) and --vehicle (the controller's model) apart: the BlueROV2 world
    with the BlueROV2 file tracks; the world light in yaw with the paper's file is stopped by
    the daemon's loop guard within 10 s, and `sim` says so."""
    circle = str(short_circle(tmp_path))
    out = tmp_path / "bluerov2"
    result = run_sim(
        "--out", str(out), "--trajectory", circle, "--controllers", "dobmpc",
        "--world", str(CONFIGS / "worlds" / "bluerov2.yaml"),
        "--vehicle", str(CONFIGS / "vehicles" / "bluerov2.yaml"),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["dobmpc"]["pos_err_rms_m"] <= 0.01
    out = tmp_path / "light_yaw"
    result = run_sim(
        "--out", str(out), "--trajectory", circle, "--controllers", "dobmpc",
        "--world", str(CONFIGS / "worlds" / "light_yaw.yaml"),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    stopped = json.loads((out / "metrics.json").read_text())["dobmpc"]
    assert stopped["stopped"].startswith("control unstable: ")
    assert stopped["stopped_at_s"] <= 10.0
    assert "the daemon stopped at t = " in result.stdout


def test_sim_in_process_takes_the_world_and_vehicle_files(tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = run_sim(
        "--in-process", "--out", str(out), "--trajectory", str(short_circle(tmp_path)),
        "--controllers", "dobmpc",
        "--world", str(CONFIGS / "worlds" / "bluerov2.yaml"),
        "--vehicle", str(CONFIGS / "vehicles" / "bluerov2.yaml"),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert json.loads((out / "metrics.json").read_text())["dobmpc"]["pos_err_rms_m"] <= 0.01
    bad = run_sim("--in-process", "--out", str(out), "--world", str(tmp_path / "none.yaml"))
    assert bad.returncode == 2
    assert "none.yaml" in bad.stderr and "Traceback" not in bad.stderr
    assert "loop guard" not in result.stdout
    assert "guard_stop_s" not in json.loads((out / "metrics.json").read_text())["dobmpc"]


def test_sim_in_process_says_where_the_loop_guard_would_stop_the_daemon(tmp_path: Path) -> None:
    """In process the run goes on past the guard's verdict (the figures show the broken loop);
    `sim` says when and why the daemon would have stopped it: light_yaw with the paper's file."""
    out = tmp_path / "out"
    result = run_sim(
        "--in-process", "--out", str(out), "--controllers", "dobmpc", "--duration", "40",
        "--world", str(CONFIGS / "worlds" / "light_yaw.yaml"),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "dobmpc: the loop guard would have stopped the daemon at t = " in result.stdout
    dob = json.loads((out / "metrics.json").read_text())["dobmpc"]
    assert 0.0 < dob["guard_stop_s"] <= 10.0
    assert dob["guard"].startswith("control unstable: ") and "identify" in dob["guard"]


# The worlds that the paper's file cannot fly (the loop guard stops it: tests/integration/
# test_guard.py) and that `sim --identify` makes it fly.
IDENTIFY_WORLDS = ("light_yaw", "bluerov2")


def identify_and_track(
    out: Path, world: str, *flags: str
) -> tuple[dict[str, dict[str, Any]], str, str]:
    """`sim --identify [flags] --world W --out OUT`: it exits 0 having written and flown
    OUT/identified_vehicle.yaml; its metrics, output and that file's text."""
    world_file = str(CONFIGS / "worlds" / f"{world}.yaml")
    result = run_sim(
        *flags, "--identify", "--out", str(out), "--world", world_file, timeout_s=900.0
    )
    assert result.returncode == 0, result.stderr
    assert "I_z" in result.stdout and "identified_vehicle.yaml" in result.stdout
    text = (out / "identified_vehicle.yaml").read_text()
    assert "identified effective (rigid + added) yaw inertia" in text
    return json.loads((out / "metrics.json").read_text()), result.stdout, text


def assert_tracks(metrics: dict[str, dict[str, Any]], label: str) -> None:
    """DOBMPC within 2.5 mm and 0.05 deg over [30 s, 120 s] (5 mm and 0.1 deg required), the
    MPC baseline at least 5x worse and at least 120 mm."""
    dob, mpc = metrics["dobmpc"], metrics["mpc"]
    print(f"\n{label}: DOBMPC {dob['pos_err_rms_m'] * 1e3:.2f} mm, "
          f"{np.degrees(dob['yaw_err_rms_rad']):.4f} deg, MPC "
          f"{mpc['pos_err_rms_m'] * 1e3:.1f} mm")  # fmt: skip
    assert dob["pos_err_rms_m"] <= 2.5e-3
    assert np.degrees(dob["yaw_err_rms_rad"]) <= 0.05
    assert mpc["pos_err_rms_m"] >= max(5 * dob["pos_err_rms_m"], 0.12)


@pytest.mark.parametrize("world", IDENTIFY_WORLDS)
def test_sim_identify_in_process_then_tracks_the_circle(tmp_path: Path, world: str) -> None:
    """`sim --in-process --identify`: the programme flown in process in the world (with its
    current), the fitted file written and then flown. Measured when written (in process the
    runs repeat to the digit): light_yaw DOBMPC 2.28 mm and 0.033 deg, the MPC baseline
    204 mm; bluerov2 1.99 mm and 0.019 deg, 191 mm."""
    metrics, _, _ = identify_and_track(tmp_path / "out", world, "--in-process")
    assert metrics["dobmpc"]["mode"] == "in-process"
    assert_tracks(metrics, f"{world}, identified in process")


@pytest.mark.parametrize("world", IDENTIFY_WORLDS)
def test_sim_identify_through_the_daemon_then_tracks_the_circle(tmp_path: Path, world: str) -> None:
    """`sim --identify` over MAVLink: the programme flown by a daemon against the lockstep
    SITL in the world (its current in), the file the daemon wrote taken as
    OUT/identified_vehicle.yaml and flown over MAVLink. Measured when written: light_yaw
    DOBMPC 2.17 mm and 0.033 deg, the MPC baseline 201 mm; bluerov2 DOBMPC 1.87 mm and
    0.021 deg, the MPC baseline 186 mm."""
    out = tmp_path / "out"
    metrics, stdout, text = identify_and_track(out, world)
    assert "SITL + daemon + identify --connect" in stdout
    verdict = next(x for x in stdout.splitlines() if x.startswith("identify accepted: "))
    assert verdict.startswith("identify accepted: held-out surge ")
    assert verdict.endswith(f"; wrote {(out / 'identified_vehicle.yaml').resolve()}")
    assert "the daemon's identification programme" in text
    assert metrics["dobmpc"]["mode"] == "sitl+daemon over UDP"
    assert_tracks(metrics, f"{world}, identified by the daemon")
