"""The results file: run ids (a stable hash of everything a run depends on), code versions,
its columns, and reading and writing it (CSV, one row per run).

A row's `run_id` names its inputs (`task_id`); its `code_version` names the code that turned
them into figures: the controller, model, observer, solver set-up and estimator
(rov_companion/control), the reference (rov_companion/trajectory), the loop in process and
the metrics (rov_companion/lab), the SITL's truth (sitl/dynamics.py, current, sensors,
navigation), and the solver libraries' versions (their defaults are solver settings too);
of each source, what runs (its syntax tree), not its comments and docstrings.
Over MAVLink the whole daemon, its MAVLink layer and the whole SITL enter as well. A row of
another version is stale: `rov-companion sweep` runs it again.
"""

from __future__ import annotations

import ast
import csv
import dataclasses
import functools
import hashlib
import json
import os
import sys
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any, Final

import numpy as np

import rov_companion
import sitl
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


# ---------------------------------------------------------------- code versions
_PACKAGE: Final = Path(rov_companion.__file__).resolve().parent
_SITL: Final = Path(sitl.__file__).resolve().parent
# (root, glob): the sources of a row computed in process.
IN_PROCESS_SOURCES: Final = (
    (_PACKAGE, "control/*.py"),
    (_PACKAGE, "trajectory/*.py"),
    (_PACKAGE, "lab/in_process.py"),
    (_PACKAGE, "lab/scenario.py"),
    (_PACKAGE, "lab/sim_metrics.py"),
    (_PACKAGE, "lab/sweep/runs.py"),
    (_PACKAGE, "lab/sweep/model.py"),
    (_SITL, "dynamics.py"),
    (_SITL, "current.py"),
    (_SITL, "sensors.py"),
    (_SITL, "navigation.py"),
)
# More for a row flown over MAVLink (`--through-sitl`): the daemon and the SITL process.
THROUGH_SITL_SOURCES: Final = (
    (_PACKAGE, "daemon/*.py"),
    (_PACKAGE, "mavlink/*.py"),
    (_PACKAGE, "lab/sim_mavlink.py"),
    (_SITL, "**/*.py"),
)
SOLVER_LIBRARIES: Final = ("daqp", "osqp", "numpy", "scipy", "filterpy")
DIGITS: Final = 12


def _library_version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "absent"


def source_files(through_sitl: bool) -> list[tuple[str, Path]]:
    """The files a row's version hashes, as (name relative to its package root, path)."""
    groups = IN_PROCESS_SOURCES + (THROUGH_SITL_SOURCES if through_sitl else ())
    files: dict[str, Path] = {}
    for root, pattern in groups:
        for path in root.glob(pattern):
            if "__pycache__" not in path.parts:
                files[f"{root.name}/{path.relative_to(root).as_posix()}"] = path
    return sorted(files.items())


def _without_text(node: ast.AST) -> ast.AST:
    """The tree without its bare string statements: docstrings, attribute docstrings (they do
    nothing when the code runs). Changes `node` in place."""
    for child in ast.walk(node):
        for field in ("body", "orelse", "finalbody"):
            body = getattr(child, field, None)
            if isinstance(body, list):
                body[:] = [
                    s
                    for s in body
                    if not (
                        isinstance(s, ast.Expr)
                        and isinstance(s.value, ast.Constant)
                        and isinstance(s.value.value, str)
                    )
                ]
    return node


def code_text(source: str) -> str:
    """What of a module's source runs: its syntax tree without comments, docstrings or layout
    (`ast.dump` of the tree with the bare strings taken out, no line numbers)."""
    return ast.dump(_without_text(ast.parse(source)))


@functools.cache
def code_version(through_sitl: bool = False) -> str:
    """12 hex digits of SHA-256 over each source's name and `code_text`, the Python version
    (its syntax trees' form) and the library versions: an edit of a comment or a docstring
    leaves it, and the results computed before, as they are."""
    digest = hashlib.sha256()
    digest.update(f"python {sys.version_info[0]}.{sys.version_info[1]}\0".encode())
    for name, path in source_files(through_sitl):
        data = code_text(path.read_text(encoding="utf-8")).encode()
        digest.update(f"{name}\0{len(data)}\0".encode())
        digest.update(data)
    for lib in SOLVER_LIBRARIES:
        digest.update(f"{lib}=={_library_version(lib)}\0".encode())
    return digest.hexdigest()[:DIGITS]


# ---------------------------------------------------------------- columns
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
# The code that computed the row (`code_version`); empty in files written before it
# was recorded, which are stale as a row of another version is.
VERSION_COLUMNS: tuple[str, ...] = ("code_version",)
COLUMNS = INPUT_COLUMNS + METRIC_COLUMNS + GUARD_COLUMNS + VERSION_COLUMNS
# The only column that depends on the machine rather than on the task.
TIMING_COLUMNS = ("wall_time_s",)
_TEXT_COLUMNS = frozenset(
    {
        "run_id",
        "controller",
        "trajectory",
        "failure",
        "guard_symptom",
        "guard_reason",
        "code_version",
    }
)
_BOOL_COLUMNS = frozenset({"failed", "guard_stopped"})
_INT_COLUMNS = frozenset(
    {"seed", "latency_steps", "compensation", "solver_failures", "slack_active_steps"}
)


_DEFAULTS: Row = {**NAVIGATION_DEFAULTS, **GUARD_NOT_RECORDED, "code_version": ""}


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

    Files written before the navigation axes, the guard or the code version columns are read
    with those at their defaults (the guard and the version: not recorded)."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            return []
        columns = tuple(header)
        missing = set(COLUMNS) - set(columns)
        if set(columns) - set(COLUMNS) or not missing <= {
            *NAVIGATION_AXES,
            *GUARD_COLUMNS,
            *VERSION_COLUMNS,
        }:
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


def is_current(row: Row, through_sitl: bool) -> bool:
    """Whether `row` was computed by the present code (a row of a file written before the
    version was recorded never counts as that); else it is stale."""
    return row.get("code_version") == code_version(through_sitl)


def write_results(path: Path, rows: Sequence[Row]) -> None:
    """Write a whole results file atomically (a temporary file renamed over it)."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        for row in rows:
            writer.writerow([format_cell(row[c]) for c in COLUMNS])
    os.replace(tmp, path)
