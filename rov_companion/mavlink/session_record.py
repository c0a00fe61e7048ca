"""The record of ArduSub's output functions the daemon's set-up changed, for a restore.

Before the set-up writes a thruster output's SERVOn_FUNCTION (ArduSub's Motor1..4, 33..36, to
an RC passthrough, RCIN11..14), the daemon saves what it read (`setup.record_file`), so that
`rov-companion restore` (`rov_companion.ground.restore`) can write it back without the daemon.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path


class RestoreError(Exception):
    """Why nothing was (or not everything was) restored."""


@dataclass(frozen=True)
class OutputsRecord:
    """SERVOn_FUNCTION values before the daemon's set-up changed them, on autopilot `target`."""

    target: tuple[int, int]
    functions: dict[str, int]


def write_record(path: Path, record: OutputsRecord) -> None:
    """Write `record` atomically (a crash never leaves half a file)."""
    tmp = path.with_name(path.name + ".tmp")
    data = {"autopilot": list(record.target), "functions": record.functions}
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def read_record(path: Path) -> OutputsRecord:
    """The record at `path`; RestoreError naming what is wrong with it."""
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise RestoreError(f"{path}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise RestoreError(f"{path}: not JSON ({exc})") from None
    try:
        system, component = (int(v) for v in data["autopilot"])
        functions = {str(k): int(v) for k, v in data["functions"].items()}
    except (KeyError, TypeError, ValueError, AttributeError):
        raise RestoreError(f"{path}: wants autopilot [sys, comp] and functions") from None
    for name, value in functions.items():
        if not (name.startswith("SERVO") and name.endswith("_FUNCTION")) or not 0 <= value < 200:
            raise RestoreError(f"{path}: {name} = {value} is no SERVOn_FUNCTION value")
    if not functions:
        raise RestoreError(f"{path}: no functions recorded")
    return OutputsRecord((system, component), functions)
