"""A sweep's summary (JSON), its text table and the README's markdown table."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rov_companion.lab.sweep import navigation
from rov_companion.lab.sweep.execution import SweepOutcome
from rov_companion.lab.sweep.model import AXES, NAVIGATION_AXES, Axis, GridAxis, Row, SweepSpec
from rov_companion.lab.sweep.results import code_version, is_current


def num(row: Row, key: str) -> float:
    value = row[key]
    return math.nan if value is None or isinstance(value, str) else float(value)


def _stats(values: Sequence[float]) -> dict[str, float | None]:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return {"median": None, "p95": None, "max": None}
    return {
        "median": float(np.median(finite)),
        "p95": float(np.percentile(finite, 95)),
        "max": float(np.max(finite)),
    }


def _guard_recorded(rows: Sequence[Row]) -> list[Row]:
    return [r for r in rows if r["guard_stopped"] is not None]


def _guard_stats(rows: Sequence[Row]) -> dict[str, Any]:
    """The loop guard over the runs that record it: how many it stops, and when [s]."""
    recorded = _guard_recorded(rows)
    stops = [num(r, "guard_stop_s") for r in recorded if r["guard_stopped"]]
    return {
        "guard_recorded": len(recorded),
        "guard_stops": len(stops),
        "guard_stop_s": _stats(stops),
    }


def _group_stats(rows: Sequence[Row], target_m: float) -> dict[str, Any]:
    failed = sum(bool(r["failed"]) for r in rows)
    within = sum((not r["failed"]) and num(r, "pos_err_rms_m") <= target_m for r in rows)
    return {
        "runs": len(rows),
        "failed": failed,
        "failure_rate": failed / len(rows),
        "within_target_fraction": within / len(rows),
        "pos_err_rms_m": _stats([num(r, "pos_err_rms_m") for r in rows]),
        "yaw_err_rms_rad": _stats([num(r, "yaw_err_rms_rad") for r in rows]),
        **_guard_stats(rows),
    }


def _axis_description(axis: Axis) -> dict[str, list[float | int]]:
    if isinstance(axis, GridAxis):
        return {"grid": list(axis.values)}
    return {axis.distribution: list(axis.params)}


def summarize(spec: SweepSpec, outcome: SweepOutcome) -> dict[str, Any]:
    """Per controller and condition: median and p95 of position and yaw RMS, failure rate."""
    keys = [a.name for a in spec.condition_axes()]
    groups: dict[tuple[Any, ...], list[Row]] = {}
    for row in outcome.rows:
        key = (row["controller"], row["trajectory"], *(row[k] for k in keys))
        groups.setdefault(key, []).append(row)
    conditions = []
    for key, rows in groups.items():
        conditions.append(
            {
                "controller": key[0],
                "trajectory": key[1],
                "condition": dict(zip(keys, key[2:], strict=True)),
                **_group_stats(rows, spec.target_pos_rms_m),
            }
        )
    per_controller = {
        c: _group_stats([r for r in outcome.rows if r["controller"] == c], spec.target_pos_rms_m)
        for c in spec.controllers
    }
    return {
        "sweep": spec.name,
        "source": spec.source,
        "description": spec.description,
        "runs": len(outcome.rows),
        "new_runs": outcome.new_runs,
        "elapsed_s": outcome.elapsed_s,
        "runs_per_s": outcome.runs_per_s,
        "backend": outcome.backend,
        "workers": outcome.workers,
        "target_pos_rms_m": spec.target_pos_rms_m,
        "steady_window_s": list(spec.settings.steady_window_s),
        "trajectories": [t.name for t in spec.trajectories],
        "seeds": list(spec.seeds),
        "axes": {a.name: _axis_description(a) for a in spec.axes},
        "controllers": per_controller,
        "conditions": conditions,
    }


def _mm(value: float | None) -> str:
    return "-" if value is None else f"{value * 1e3:.2f}"


def _deg(value: float | None) -> str:
    return "-" if value is None else f"{math.degrees(value):.3f}"


def format_summary(summary: Mapping[str, Any]) -> str:
    """The summary as a text table, one line per controller and condition (the guard's stops
    of the runs that record it, "-" where none do)."""
    lines = [
        f"{'controller':<10} {'trajectory':<14} {'condition':<44} {'runs':>5} "
        f"{'pos RMS med/p95 [mm]':>22} {'yaw RMS med/p95 [deg]':>23} {'failed':>7} "
        f"{'guard stops':>11}"
    ]
    for c in summary["conditions"]:
        label = " ".join(f"{k}={v:g}" for k, v in c["condition"].items()) or "-"
        pos, yaw = c["pos_err_rms_m"], c["yaw_err_rms_rad"]
        stops = f"{c['guard_stops']}/{c['guard_recorded']}" if c["guard_recorded"] else "-"
        lines.append(
            f"{c['controller']:<10} {c['trajectory']:<14} {label:<44} {c['runs']:>5} "
            f"{_mm(pos['median']) + ' / ' + _mm(pos['p95']):>22} "
            f"{_deg(yaw['median']) + ' / ' + _deg(yaw['p95']):>23} "
            f"{100 * c['failure_rate']:>6.0f}% {stops:>11}"
        )
    rate = summary["runs_per_s"]
    lines.append(
        f"{summary['runs']} runs ({summary['new_runs']} run now"
        + (
            f" in {summary['elapsed_s']:.1f} s, {rate:.2f} runs/s on {summary['backend']} "
            f"with {summary['workers']} workers)"
            if rate is not None
            else ", all others read from the results file)"
        )
    )
    return "\n".join(lines)


def _describe_other_axes(spec: SweepSpec) -> str:
    parts = []
    for a in spec.axes:
        if a.name in (spec.report_axis, spec.report_split):
            continue
        if isinstance(a, GridAxis):
            values = ", ".join(f"{v:g}" for v in a.values)
            parts.append(
                f"{a.name} in {{{values}}}" if len(a.values) > 1 else f"{a.name} = {values}"
            )
        elif a.distribution == "uniform":
            parts.append(f"{a.name} ~ U({a.params[0]:g}, {a.params[1]:g})")
        else:
            parts.append(f"{a.name} drawn from {{{', '.join(f'{v:g}' for v in a.params)}}}")
    return "; ".join(parts)


def _guard_cells(group: Sequence[Row]) -> list[str]:
    """Runs the loop guard stops (of those that recorded it) and the p95 of its time [s]."""
    stats = _guard_stats(group)
    p95 = stats["guard_stop_s"]["p95"]
    return [
        f"{stats['guard_stops']} / {stats['guard_recorded']}",
        "-" if p95 is None else f"{p95:.1f}",
    ]


def _guard_line(spec: SweepSpec, rows: Sequence[Row]) -> str:
    """What the loop guard did over the sweep, per controller."""
    parts = []
    for c in spec.controllers:
        recorded = _guard_recorded([r for r in rows if r["controller"] == c])
        stopped = [r for r in recorded if r["guard_stopped"]]
        within = [
            r
            for r in recorded
            if not r["failed"] and num(r, "pos_err_rms_m") <= spec.target_pos_rms_m
        ]
        text = f"{c.upper()}: {len(stopped)} of {len(recorded)} runs stopped"
        if stopped:
            times = [num(r, "guard_stop_s") for r in stopped]
            text += f" at {min(times):.1f}-{max(times):.1f} s"
        text += (
            f", {sum(bool(r['guard_stopped']) for r in within)} of the {len(within)} within target"
        )
        parts.append(text)
    return (
        "Loop guard (the daemon's, default settings; where it stops, the run goes on so the "
        "errors show the loop it stops; time from the start): " + "; ".join(parts) + "."
    )


def stale_line(spec: SweepSpec, rows: Sequence[Row]) -> str | None:
    """What a table says of rows computed by other code than the present (None: all current)."""
    through_sitl = spec.settings.through_sitl
    stale = sum(not is_current(r, through_sitl) for r in rows)
    if not stale:
        return None
    return (
        f"**Stale:** {stale} of {len(rows)} runs were computed by another code version than "
        f"the present ({code_version(through_sitl)}); `rov-companion sweep {spec.source}` "
        "runs them again."
    )


def markdown_table(
    spec: SweepSpec, rows: Sequence[Row], plots: Sequence[Path], *, mark_stale: bool = False
) -> str:
    """The README table: per value of the report axis (and of the split axis), per controller,
    the p95 of the position RMS, the share of runs within the target and, when the results
    record it, the runs the loop guard stops and the p95 of its time. `mark_stale`: a last
    line says how many rows are stale (`stale_line`), if any."""
    table = _table(spec, rows, plots)
    note = stale_line(spec, rows) if mark_stale else None
    return table if note is None else f"{table}\n\n{note}"


def _table(spec: SweepSpec, rows: Sequence[Row], plots: Sequence[Path]) -> str:
    axis, split = spec.report_axis, spec.report_split
    if axis in NAVIGATION_AXES:
        table = navigation.navigation_table(rows, spec.source)
        return "\n".join([table, *(f"![{p.stem}]({p.as_posix()})" for p in plots)])
    guard = bool(_guard_recorded(rows))
    target_mm = spec.target_pos_rms_m * 1e3
    header = [AXES[axis].label if axis else "runs"]
    if split is not None:
        header.append(AXES[split].label)
    for c in spec.controllers:
        header += [f"{c.upper()} pos RMS p95 [mm]", f"{c.upper()} <= {target_mm:g} mm"]
        if guard:
            header += [f"{c.upper()} guard stops", f"{c.upper()} guard stop p95 [s]"]
    values: list[float | None] = [None]
    if axis is not None:
        values = [*sorted({num(r, axis) for r in rows})]
    splits: list[float | None] = [None]
    if split is not None:
        splits = [*sorted({num(r, split) for r in rows})]
    lines = ["| " + " | ".join(header) + " |", "|" + "---:|" * len(header)]
    envelope: dict[str, Any] = {c: None for c in spec.controllers}
    broken = dict.fromkeys(spec.controllers, False)
    for v in values:
        at_v = [r for r in rows if axis is None or r[axis] == v]
        for c in spec.controllers:
            stats = _group_stats([r for r in at_v if r["controller"] == c], spec.target_pos_rms_m)
            if stats["within_target_fraction"] == 1.0 and not broken[c]:
                envelope[c] = v
            else:
                broken[c] = True
        for w in splits:
            cells = ["all" if axis is None else f"{v:g}"]
            if split is not None:
                cells.append(f"{w:g}")
            for c in spec.controllers:
                group = [
                    r for r in at_v if r["controller"] == c and (split is None or r[split] == w)
                ]
                stats = _group_stats(group, spec.target_pos_rms_m)
                cells += [
                    _mm(stats["pos_err_rms_m"]["p95"]),
                    f"{100 * stats['within_target_fraction']:.0f} %",
                ]
                if guard:
                    cells += _guard_cells(group)
            lines.append("| " + " | ".join(cells) + " |")
    window = spec.settings.steady_window_s
    n_cells = len(values) * len(splits) * len(spec.controllers)
    n_per_cell = len(rows) // max(n_cells, 1)
    lines += [
        "",
        f"Sweep `{spec.name}` (`{spec.source}`): position RMS of the truth over t in "
        f"[{window[0]:g} s, {window[1]:g} s], {n_per_cell} runs per cell "
        f"({len(spec.seeds)} seeds; {_describe_other_axes(spec) or 'no other axes'}).",
    ]
    if axis is not None:
        reach = []
        for c in spec.controllers:
            v = envelope[c]
            reach.append(
                f"{c.upper()} up to {axis} = {v:g}" if v is not None else f"{c.upper()}: nowhere"
            )
        lines.append(f"Every run within {target_mm:g} mm: " + ", ".join(reach) + ".")
    if guard:
        lines.append(_guard_line(spec, rows))
    lines += [f"![{p.stem}]({p.as_posix()})" for p in plots]
    return "\n".join(lines)
