"""The daemon's logs: structured lines on stderr (journald) and the per-step CSV log."""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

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
