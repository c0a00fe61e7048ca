"""The truth log: what really happened in the simulated world, one CSV row per control step.

Metrics are computed on this, not on what a controller believed. Each row is written and
flushed at once, so a test can read the file while the simulator runs and nothing is lost
when the process is terminated.

Columns: time_s (simulated, continuous across autopilot reboots), time_boot_ms (the
autopilot's clock, -1 while it reboots), x_m, y_m (NED), yaw_rad (continuous, not wrapped),
u_m_s, v_m_s, r_rad_s (body frame, over ground), current_north_m_s, current_east_m_s,
servo1_us..servo4_us (pulse on outputs 1..4 during the step, 0 = no pulse),
thrust1_n..thrust4_n (applied force, the paper's thruster numbering), armed (0/1),
mode (ArduSub custom_mode number), lockstep_timeouts (lockstep replies not awaited to the end
of this step: the count so far, `sitl.lockstep`; 0 in real time).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Final, TextIO

import numpy as np
from numpy.typing import NDArray

from sitl.dynamics import TruthState

LOGGED_OUTPUTS: Final = 4
LOGGED_THRUSTERS: Final = 4
COLUMNS: Final = (
    "time_s",
    "time_boot_ms",
    "x_m",
    "y_m",
    "yaw_rad",
    "u_m_s",
    "v_m_s",
    "r_rad_s",
    "current_north_m_s",
    "current_east_m_s",
    *(f"servo{n}_us" for n in range(1, LOGGED_OUTPUTS + 1)),
    *(f"thrust{n}_n" for n in range(1, LOGGED_THRUSTERS + 1)),
    "armed",
    "mode",
    "lockstep_timeouts",
)


@dataclass(frozen=True)
class TruthRow:
    """One logged step: the true state at its end and what the outputs sent during it."""

    state: TruthState
    time_boot_ms: int
    servo_us: tuple[int, ...]
    armed: bool
    mode: int


class TruthLogWriter:
    """Writes `TruthRow`s as CSV to an open text stream, flushing each row.

    `lockstep_timeouts` is set by the shell that counts them (`sitl.server`); each row carries
    the count at its writing.
    """

    def __init__(self, stream: TextIO) -> None:
        self.lockstep_timeouts = 0
        self._stream = stream
        self._writer = csv.writer(stream, lineterminator="\n")
        self._writer.writerow(COLUMNS)
        stream.flush()

    def write(self, row: TruthRow) -> None:
        s = row.state
        if len(row.servo_us) < LOGGED_OUTPUTS or len(s.thrust_applied_n) != LOGGED_THRUSTERS:
            raise ValueError("truth row needs 4 outputs and 4 thrusters")
        values = [
            f"{s.time_s:.6f}",
            str(row.time_boot_ms),
            *(f"{v:.9g}" for v in (*s.eta, *s.nu, *s.current_earth_m_s)),
            *(str(int(p)) for p in row.servo_us[:LOGGED_OUTPUTS]),
            *(f"{f:.9g}" for f in s.thrust_applied_n),
            "1" if row.armed else "0",
            str(row.mode),
            str(self.lockstep_timeouts),
        ]
        self._writer.writerow(values)
        self._stream.flush()


def read_truth_log(path: Path | str) -> dict[str, NDArray[np.float64]]:
    """Column name -> values of a truth log (also of one still being written)."""
    with Path(path).open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows or tuple(rows[0]) != COLUMNS:
        raise ValueError(f"{path}: not a truth log (unexpected header)")
    complete = [r for r in rows[1:] if len(r) == len(COLUMNS)]
    data = np.array(complete, dtype=float).reshape(len(complete), len(COLUMNS))
    return {name: data[:, i] for i, name in enumerate(COLUMNS)}
