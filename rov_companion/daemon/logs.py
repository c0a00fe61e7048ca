"""The daemon's logs: structured lines on stderr (journald) and the per-step CSV log, and that
log read back for the identification fit (`read_step_log`)."""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from rov_companion.control.identify import FloatArray, IdentificationError, StepLog
from rov_companion.daemon.outputs import LogLine, StepRecord

_LEVELS = {"debug": 10, "info": 20, "warning": 30, "error": 40, "critical": 50}


class JsonLog:
    """Structured log lines on a stream (stderr: journald keeps one record per line)."""

    def __init__(self, stream: IO[str], level: str, clock: Callable[[], float] = time.time) -> None:
        self._stream = stream
        self._min = _LEVELS[level]
        self._clock = clock

    def write(self, line: LogLine) -> None:
        if _LEVELS.get(line.level, 20) < self._min:
            return
        record: dict[str, Any] = {
            "ts": round(self._clock(), 3),
            "level": line.level,
            "event": line.event,
            "msg": line.text,
        }
        record.update(line.fields)
        self._stream.write(json.dumps(record) + "\n")
        self._stream.flush()


CSV_COLUMNS = (
    "time_boot_ms", "traj_time_s", "mode",
    "ref_x_m", "ref_y_m", "ref_yaw_rad",
    "est_x_m", "est_y_m", "est_yaw_rad", "est_vx_m_s", "est_vy_m_s", "est_yaw_rate_rad_s",
    "err_x_m", "err_y_m", "err_yaw_rad",
    "dhat_x_m_s2", "dhat_y_m_s2", "dhat_yaw_rad_s2",
    "f1_n", "f2_n", "f3_n", "f4_n",
    "pwm1_us", "pwm2_us", "pwm3_us", "pwm4_us",
    "status", "ok", "iterations", "solve_time_s", "step_time_s", "slack_active",
    "pos_age_ms", "latency_s",
    # What a replay of the controller needs besides the above (`rov-companion bench --from-log`):
    # the velocity error and the reference's rate and acceleration.
    "err_vx_m_s", "err_vy_m_s", "err_yaw_rate_rad_s",
    "ref_vx_m_s", "ref_vy_m_s", "ref_yaw_rate_rad_s",
    "ref_ax_m_s2", "ref_ay_m_s2", "ref_yaw_acc_rad_s2",
    # The delays measured (`rov_companion.daemon.delays`; -1: none yet) and how far ahead of
    # the newest stamp the compensation predicted.
    "transport_ms", "actuation_ms", "horizon_ms",
)  # fmt: skip


class CsvStepLog:
    """The per-step log: reference, estimate, errors, D_hat, forces, PWM, solver, timing."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = path.open("w", newline="")
        self._writer = csv.writer(self._file)
        self._writer.writerow(CSV_COLUMNS)
        self._file.flush()

    def write(self, r: StepRecord, latency_s: float) -> None:
        s, e = r.step, r.estimate
        self._writer.writerow(
            [
                r.time_boot_ms, f"{r.traj_time_s:.3f}", r.mode,
                *(f"{v:.6f}" for v in r.reference.eta),
                *(f"{v:.6f}" for v in e.eta), *(f"{v:.6f}" for v in e.eta_dot),
                *(f"{v:.6f}" for v in s.error[:3]),
                *(f"{v:.6f}" for v in s.d_hat),
                *(f"{v:.4f}" for v in s.forces_n),
                *r.pwm_us,
                s.status, int(s.ok), s.iterations, f"{s.solve_time_s:.6f}",
                f"{s.step_time_s:.6f}", int(s.slack_active), e.pos_age_ms, f"{latency_s:.6f}",
                *(f"{v:.6f}" for v in s.error[3:6]),
                *(f"{v:.6f}" for v in r.reference.eta_dot),
                *(f"{v:.6f}" for v in r.reference.eta_ddot),
                f"{r.transport_ms:.1f}", f"{r.actuation_ms:.1f}", r.horizon_ms,
            ]
        )  # fmt: skip
        # Row by row, after the override went out: a crash loses nothing of what was flown.
        self._file.flush()

    def close(self) -> None:
        self._file.close()


# ---------------------------------------------------------------------- reading step logs back

LOG_COLUMNS = ("time_boot_ms", "est_x_m", "est_y_m", "est_yaw_rad", "f1_n", "f2_n", "f3_n", "f4_n")
FIT_MODES = frozenset({"tracking", "holding", "identifying"})


def read_step_log(path: Path) -> StepLog:
    """The daemon's per-step CSV log (`log.csv_path`): the rows flown by a controller.

    The pose is the daemon's estimate at each step (not finite: not measured there); the
    forces are the commands of that step. IdentificationError naming the file for a missing
    column, a time or force not finite, or too few rows.
    """
    try:
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as exc:
        raise IdentificationError(f"{path}: {exc.strerror}") from None
    if not rows:
        raise IdentificationError(f"{path}: no rows")
    missing = [c for c in LOG_COLUMNS if c not in rows[0]]
    if missing:
        raise IdentificationError(f"{path}: not a step log (no column {', '.join(missing)})")
    rows = [r for r in rows if r.get("mode", "tracking") in FIT_MODES]
    try:
        data = np.array([[float(r[c]) for c in LOG_COLUMNS] for r in rows], dtype=float)
    except ValueError as exc:
        raise IdentificationError(f"{path}: {exc}") from None
    bad = np.flatnonzero(~np.all(np.isfinite(data[:, [0, 4, 5, 6, 7]]), axis=1))
    if bad.size:
        raise IdentificationError(
            f"{path}: a time or force not finite on {bad.size} of {len(data)} flown rows, the "
            f"first at time_boot_ms {rows[bad[0]]['time_boot_ms']}"
        )
    if len(data) < 20:
        raise IdentificationError(f"{path}: {len(data)} flown steps, too few to fit")
    return regular_log(data[:, 0] * 1e-3, data[:, 4:8], data[:, 1:4])


def regular_log(
    time_s: Sequence[float] | FloatArray, forces_n: FloatArray, pose: FloatArray
) -> StepLog:
    """Rows on a regular grid of the median step: a missing step (a lost state) is a row
    with the previous forces and no pose."""
    t = np.asarray(time_s, dtype=float)
    dt = float(np.median(np.diff(t)))
    k = np.round((t - t[0]) / dt).astype(int)
    n = int(k[-1]) + 1
    forces = np.full((n, forces_n.shape[1]), np.nan)
    poses = np.full((n, 3), np.nan)
    forces[k] = forces_n
    poses[k] = pose
    for i in range(1, n):
        if np.isnan(forces[i, 0]):
            forces[i] = forces[i - 1]
    return StepLog(t[0] + dt * np.arange(n), forces, poses)
