"""`sim --commission`: `rov-companion commission --connect` flown by SITL + daemon, then the
paper's circle with the file it stored, and the table row of the run.

The commissioning runs as on a vehicle (`rov_companion.ground.commission`): the lockstep
SITL with the world and the daemon start together at power-on, the daemon sets the vehicle up,
and the CLI runs the preflight, the identification, the validation flight and the store. Its
figures come from the SITL's truth log and the daemon's step log: how long it took on the
simulated clock (the first step of the programme to the last of the validation flight, the
fit's time included) and how far the vehicle went from where the programme started.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rov_companion.lab.scenario import SimError
from rov_companion.lab.sim_mavlink import (
    SETUP_TIMEOUT_S,
    daemon_process,
    read_csv_columns,
    run_cli,
    sitl_process,
    write_flight_config,
)
from sitl.config import merge
from sitl.truthlog import read_truth_log

# The whole `commission` command: set-up, programme, fit, validation flight [s, wall].
COMMISSION_TIMEOUT_S = 900.0


@dataclass(frozen=True)
class CommissionRun:
    """A commissioning that passed: the stored file, its duration [s] on the simulated clock
    and in wall time, the largest distance from the programme's start [m], the CLI's output,
    and how much of the duration [s] passed between the programme and the validation flight
    (the fit, the load, the upload: the fit's share depends on the machine's load)."""

    vehicle_file: Path
    duration_s: float
    wall_s: float
    max_distance_m: float
    output: str
    waiting_s: float = 0.0


def commission(
    work_dir: Path,
    seed: int,
    world_args: Sequence[str] = (),
    *,
    vehicle_file: Path | None = None,
    service_overrides: Mapping[str, Any] | None = None,
) -> CommissionRun:
    """SITL + daemon (base vehicle file `vehicle_file`) + `rov-companion commission`; the run's
    figures (`commission_figures`); SimError with the failing step when it does not pass."""
    work_dir.mkdir(parents=True, exist_ok=True)
    stored = (work_dir / "commissioned.yaml").resolve()
    with sitl_process(
        work_dir, seed=seed, ekf_delay_s=2.0, extra_args=world_args,
        stderr_path=work_dir / "sitl.log",
    ) as sim:  # fmt: skip
        flight = {
            "identify": {"output": str((work_dir / "identified.yaml").resolve())},
            "commission": {"vehicle_file": str(stored)},
        }
        config = write_flight_config(
            work_dir, sim.port, merge(flight, service_overrides or {}), vehicle_file
        )
        with daemon_process(config) as daemon:
            connect = f"udpout:127.0.0.1:{daemon.ground_port}"
            started = time.monotonic()
            result = run_cli(
                "commission", "--connect", connect, "--ready-timeout", str(SETUP_TIMEOUT_S),
                timeout_s=COMMISSION_TIMEOUT_S,
            )  # fmt: skip
            wall_s = time.monotonic() - started
    print(result.stdout, end="", flush=True)
    if result.returncode != 0:
        raise SimError(f"commissioning failed: {result.stderr.strip()}")
    truth = read_truth_log(sim.truth_path)
    steps = read_csv_columns(work_dir / "steps.csv")
    duration_s, distance_m, waiting_s = commission_figures(truth, steps)
    return CommissionRun(stored, duration_s, wall_s, distance_m, result.stdout, waiting_s)


def commission_figures(
    truth: Mapping[str, NDArray[Any]], steps: Mapping[str, NDArray[Any]]
) -> tuple[float, float, float]:
    """(duration [s], max distance [m], waiting [s]) of a commissioning: from the programme's
    first step to the validation flight's last, on the SITL's clock after its last reboot;
    the largest horizontal distance of the true position from where the programme started;
    the time from the programme's last step to the validation flight's first."""
    mode = np.asarray(steps["mode"])
    t_steps = np.asarray(steps["time_boot_ms"], dtype=float)
    flown = np.nonzero(np.isin(mode, ("identifying", "tracking")))[0]
    if not np.any(mode == "identifying") or not np.any(mode == "tracking"):
        raise SimError("the step log has no programme or no validation flight")
    t0, t1 = t_steps[flown[0]], t_steps[flown[-1]]
    waiting_s = (t_steps[mode == "tracking"][0] - t_steps[mode == "identifying"][-1]) * 1e-3
    tb = np.asarray(truth["time_boot_ms"], dtype=float)
    back = np.nonzero(np.diff(tb) < 0)[0]
    first = int(back[-1] + 1) if len(back) else 0
    rows = np.arange(len(tb)) >= first
    rows &= (tb >= t0) & (tb <= t1)
    if not np.any(rows):
        raise SimError("the truth log does not cover the commissioning")
    x = np.asarray(truth["x_m"], dtype=float)[rows]
    y = np.asarray(truth["y_m"], dtype=float)[rows]
    distance = float(np.max(np.hypot(x - x[0], y - y[0])))
    return (t1 - t0) * 1e-3, distance, float(waiting_s)


def table_row(world: str, metrics: Mapping[str, Mapping[str, object]], run: CommissionRun) -> str:
    """The markdown row: world, DOBMPC and MPC position RMS [mm] over the steady window and
    their ratio, DOBMPC yaw RMS [deg], the commissioning's duration [s] and distance [m]."""

    def cell(name: str, key: str, scale: float, fmt: str) -> str:
        value = metrics.get(name, {}).get(key)
        if isinstance(value, int | float):
            return fmt.format(float(value) * scale)
        stopped = metrics.get(name, {}).get("stopped")
        return f"stopped: {stopped}" if stopped else "-"

    d = metrics.get("dobmpc", {}).get("pos_err_rms_m")
    m = metrics.get("mpc", {}).get("pos_err_rms_m")
    ratio = f"{float(m) / float(d):.1f}x" if isinstance(d, float) and isinstance(m, float) else "-"
    return (
        f"| {world} | {cell('dobmpc', 'pos_err_rms_m', 1e3, '{:.2f}')} | "
        f"{cell('mpc', 'pos_err_rms_m', 1e3, '{:.2f}')} | {ratio} | "
        f"{cell('dobmpc', 'yaw_err_rms_rad', 180 / np.pi, '{:.4f}')} | "
        f"{run.duration_s:.0f} ({run.waiting_s:.0f}) | {run.max_distance_m:.2f} |"
    )


TABLE_HEADER = (
    "| world | DOBMPC RMS [mm] | MPC RMS [mm] | MPC / DOBMPC | DOBMPC yaw RMS [deg] "
    "| commissioning (of it waiting for the fit) [s] | max distance [m] |\n"
    "|---|---|---|---|---|---|---|"
)
