"""The results file: run ids (a stable hash of everything a run depends on), its columns, and
reading and writing it (CSV, one row per run)."""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rov_companion.lab.sweep.model import (
    AXES,
    NAVIGATION_AXES,
    NAVIGATION_DEFAULTS,
    Cell,
    Row,
    RunTask,
    SweepError,
)

# Part of every task's hash: raise it when `run_one` starts computing its figures otherwise from
# the same inputs, so that results files written before are not taken for finished runs. A
# column added later leaves it (and the ids) alone: older files read it as not recorded.
RESULTS_VERSION = 1


def _in_run_id(f: dataclasses.Field[Any], value: Any) -> bool:
    """Whether a field enters the run id: `in_run_id` False leaves it out, "unless_default"
    leaves it out at its default (a field added later keeps the ids of the results shipped
    before it)."""
    rule = f.metadata.get("in_run_id", True)
    if rule == "unless_default":
        return bool(value != f.default)
    return bool(rule)


def _canonical(value: Any) -> Any:
    """A JSON-able form of a task that only depends on its values (floats exactly)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            "type": type(value).__name__,
            "fields": {
                f.name: _canonical(getattr(value, f.name))
                for f in dataclasses.fields(value)
                if _in_run_id(f, getattr(value, f.name))
            },
        }
    if isinstance(value, bool | str | None):
        return value
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return repr(float(value))
    if isinstance(value, np.ndarray):
        return [_canonical(v) for v in value.tolist()]
    if isinstance(value, list | tuple):
        return [_canonical(v) for v in value]
    raise TypeError(f"cannot hash a {type(value).__name__} into a run id")


def task_id(task: RunTask) -> str:
    """Stable hash of everything a run depends on (16 hex digits of SHA-256)."""
    content: dict[str, Any] = {"version": RESULTS_VERSION, "task": _canonical(task)}
    navigation = {n: _canonical(getattr(task, n)) for n in NAVIGATION_AXES if getattr(task, n)}
    if navigation:
        content["navigation"] = navigation
    if task.settings.through_sitl:
        content["through_sitl"] = True
    payload = json.dumps(content, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


INPUT_COLUMNS: tuple[str, ...] = ("run_id", "controller", "trajectory", "seed", *AXES)
METRIC_COLUMNS: tuple[str, ...] = (
    "pos_err_rms_m",
    "pos_err_max_m",
    "yaw_err_rms_rad",
    "yaw_err_mean_rad",
    "solver_failures",
    "slack_active_steps",
    "thrust_saturated_fraction",
    "failed",
    "failure",
    "wall_time_s",
)
# The daemon's loop guard watched over an in-process run (`run_in_process`): whether and
# when [s after the start] it would have stopped the run, what it saw (symptom, its text).
# Empty in rows of runs over MAVLink and of files written before the guard was recorded.
GUARD_COLUMNS: tuple[str, ...] = ("guard_stopped", "guard_stop_s", "guard_symptom", "guard_reason")
GUARD_NOT_RECORDED: Row = {
    "guard_stopped": None,
    "guard_stop_s": None,
    "guard_symptom": "",
    "guard_reason": "",
}
COLUMNS = INPUT_COLUMNS + METRIC_COLUMNS + GUARD_COLUMNS
# The only column that depends on the machine rather than on the task.
TIMING_COLUMNS = ("wall_time_s",)
_TEXT_COLUMNS = frozenset(
    {"run_id", "controller", "trajectory", "failure", "guard_symptom", "guard_reason"}
)
_BOOL_COLUMNS = frozenset({"failed", "guard_stopped"})
_INT_COLUMNS = frozenset(
    {"seed", "latency_steps", "compensation", "solver_failures", "slack_active_steps"}
)


_DEFAULTS: Row = {**NAVIGATION_DEFAULTS, **GUARD_NOT_RECORDED}


def format_cell(value: Cell) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _parse_cell(column: str, text: str, where: str) -> Cell:
    if column in _TEXT_COLUMNS:
        return text
    if text == "":
        return None
    try:
        if column in _BOOL_COLUMNS:
            if text not in ("true", "false"):
                raise ValueError(text)
            return text == "true"
        if column in _INT_COLUMNS:
            return int(text)
        return float(text)
    except ValueError:
        raise SweepError("", f"{where}: {column}: cannot read {text!r}") from None


def read_results(path: Path) -> list[Row]:
    """The rows of a results file (empty if it does not exist); its columns must be COLUMNS.

    Files written before the navigation axes or the guard columns are read with those at
    their defaults (the guard: not recorded)."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            return []
        columns = tuple(header)
        missing = set(COLUMNS) - set(columns)
        if set(columns) - set(COLUMNS) or not missing <= {*NAVIGATION_AXES, *GUARD_COLUMNS}:
            raise SweepError(
                "", f"{path}: its columns are not this version's; write to another --out"
            )
        rows = []
        for line, cells in enumerate(reader, start=2):
            if len(cells) != len(columns):
                # A line cut short by an interrupted run: that run is simply done again.
                continue
            row: Row = {
                c: _parse_cell(c, t, f"{path}:{line}") for c, t in zip(columns, cells, strict=True)
            }
            rows.append({c: row[c] if c in row else _DEFAULTS[c] for c in COLUMNS})
    return rows


def write_results(path: Path, rows: Sequence[Row]) -> None:
    """Write a whole results file atomically (a temporary file renamed over it)."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        for row in rows:
            writer.writerow([format_cell(row[c]) for c in COLUMNS])
    os.replace(tmp, path)
