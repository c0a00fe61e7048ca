"""`bench --from-log`: the shipped recorded flight replayed gives the commands that were flown."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rov_companion.control.controllers import DobMpcController
from rov_companion.lab.bench import FLIGHT, drive, logged_flight
from rov_companion.lab.scenario import SimError
from rov_companion.lab.sim_mavlink import read_csv_columns


def test_the_replayed_flight_gives_the_logged_forces() -> None:
    """Every step of the shipped flight (the daemon's log of a MAVLink flight) replayed through
    a fresh controller: the forces equal the logged ones within 1e-4 N (the log keeps forces to
    4 decimals and states to 6; measured 7.4e-5 N). Fails when the controller has changed since
    the flight was recorded: then re-record it (docs/results/benchmark.md)."""
    replay = logged_flight(*FLIGHT)
    cols = read_csv_columns(FLIGHT[0])
    logged = np.column_stack([cols[f"f{i}_n"] for i in range(1, 5)])
    assert replay.steps == len(logged) == 1200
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
