"""`bench --from-log`: the shipped recorded flights replayed give the commands that were flown."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rov_companion.control.controllers import DobMpcController
from rov_companion.lab.bench import FLIGHT, FOREIGN_FLIGHT, drive, logged_flight
from rov_companion.lab.scenario import SimError
from rov_companion.lab.sim_mavlink import read_csv_columns


@pytest.mark.parametrize(("flight", "steps"), [(FLIGHT, 1200), (FOREIGN_FLIGHT, 600)])
def test_the_replayed_flight_gives_the_logged_forces(flight: tuple[Path, Path], steps: int) -> None:
    """Every step of a shipped flight (the daemon's log of a MAVLink flight: the BlueROV2 world,
    120 s; the foreign world, its first 60 s) replayed through a fresh controller: the forces
    equal the logged ones within 1e-4 N (the log keeps forces to 4 decimals and states to 6;
    measured 7.4e-5 N and 7.5e-5 N). Fails when the controller has changed since the flight
    was recorded: then re-record it (docs/results/benchmark.md)."""
    replay = logged_flight(*flight)
    cols = read_csv_columns(flight[0])
    logged = np.column_stack([cols[f"f{i}_n"] for i in range(1, 5)])
    assert replay.steps == len(logged) == steps
    forces = np.array([step.forces_n for _, step in drive(replay, DobMpcController(replay.params))])
    assert np.max(np.abs(forces - logged)) <= 1e-4


def test_a_log_without_the_replay_columns_is_refused(tmp_path: Path) -> None:
    old = tmp_path / "steps.csv"
    old.write_text("time_boot_ms,mode,ref_x_m\n0,tracking,0.0\n")
    with pytest.raises(SimError, match="not a step log with replay columns"):
        logged_flight(old, None)


def test_a_log_with_no_control_rows_is_refused(tmp_path: Path) -> None:
    header = FLIGHT[0].read_text().splitlines()[0]
    row = FLIGHT[0].read_text().splitlines()[1].replace(",tracking,", ",identifying,")
    log = tmp_path / "steps.csv"
    log.write_text(f"{header}\n{row}\n")
    with pytest.raises(SimError, match="no row in a control mode"):
        logged_flight(log, None)
