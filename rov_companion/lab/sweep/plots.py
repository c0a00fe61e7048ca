"""A sweep's plots: error against current speed, against mass mismatch and against the
report axis when it is another."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rov_companion.lab.sweep import navigation
from rov_companion.lab.sweep.model import AXES, NAVIGATION_AXES, Row, SweepSpec
from rov_companion.lab.sweep.report import num

# Colour groups drawn with a median line each; more distinct values (random draws) are drawn
# as one group.
_MAX_COLOUR_GROUPS = 12


def _plot_panel(
    ax: Any,
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    failed: NDArray[np.bool_],
    stopped: NDArray[np.bool_],
    groups: NDArray[np.float64] | None,
    group_name: Callable[[float], str],
    colours: Any,
) -> None:
    """Runs as dots (failed: crosses) with a median line per colour group; the runs the loop
    guard stops ringed in red."""
    values = [None] if groups is None else sorted(set(groups.tolist()))
    for i, g in enumerate(values):
        sel = np.ones(len(x), dtype=bool) if g is None else groups == g
        colour = "k" if g is None else colours(i / max(len(values) - 1, 1))
        label = "median" if g is None else group_name(g)
        ok, bad = sel & ~failed, sel & failed
        ax.scatter(x[ok], y[ok], s=12, alpha=0.5, color=colour)
        ax.scatter(x[bad], y[bad], s=20, marker="x", color=colour)
        distinct = np.unique(x[sel])
        if len(distinct) <= 25:
            medians = [
                np.nanmedian(y[sel & (x == v)])
                if np.any(np.isfinite(y[sel & (x == v)]))
                else np.nan
                for v in distinct
            ]
            ax.plot(distinct, medians, "-", color=colour, lw=1.2, label=label)
    if np.any(stopped):
        ax.scatter(
            x[stopped],
            y[stopped],
            s=60,
            facecolors="none",
            edgecolors="red",
            linewidths=0.8,
            label="guard stops",
        )


def write_plots(spec: SweepSpec, rows: Sequence[Row], out_dir: Path) -> list[Path]:
    """Error against current speed and against mass mismatch, one column per controller, and
    against the report axis when it is neither.

    Each plot colours the runs by the other plot's axis (mass mismatch, current speed; the
    report's split axis, else the mass, for the report axis) when it takes a few values, with
    one median line per colour; crosses are failed runs, red rings the runs the loop guard
    stops. A plot is skipped when its axis takes one value only in this sweep.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def speed(r: Row) -> float:
        return num(r, "current_speed_m_s")

    def mass_percent(r: Row) -> float:
        return 100.0 * (num(r, "mass_scale") - 1.0)

    def mass_name(g: float) -> str:
        return f"mass {g:+.0f} %"

    def speed_name(g: float) -> str:
        return f"current {g:g} m/s"

    figures = [
        ("error_vs_current_speed.png", "current speed [m/s]", speed, mass_percent, mass_name),
        ("error_vs_mass_mismatch.png", "truth mass - nominal [%]", mass_percent, speed, speed_name),
    ]
    axis = spec.report_axis
    if axis is not None and axis not in ("current_speed_m_s", "mass_scale"):
        by = spec.report_split

        def axis_value(r: Row) -> float:
            return num(r, str(axis))

        def by_value(r: Row) -> float:
            return num(r, by) if by is not None else mass_percent(r)

        def by_name(g: float) -> str:
            return f"{by} {g:g}" if by is not None else mass_name(g)

        figures.append((f"error_vs_{axis}.png", AXES[axis].label, axis_value, by_value, by_name))
    paths = []
    if spec.report_axis in NAVIGATION_AXES:
        path = navigation.write_navigation_plot(rows, out_dir)
        return [] if path is None else [path]
    n = len(spec.controllers)
    colours = plt.get_cmap("viridis")
    for filename, xlabel, x_of, group_of, group_name in figures:
        if len({x_of(r) for r in rows}) < 2:
            continue
        group_values = {group_of(r) for r in rows}
        grouped = 1 < len(group_values) <= _MAX_COLOUR_GROUPS
        fig, axes = plt.subplots(
            2, n, figsize=(4.2 * n, 6.5), sharex=True, sharey="row", squeeze=False
        )
        for col, controller in enumerate(spec.controllers):
            mine = [r for r in rows if r["controller"] == controller]
            x = np.array([x_of(r) for r in mine])
            groups = np.array([group_of(r) for r in mine]) if grouped else None
            failed = np.array([bool(r["failed"]) for r in mine], dtype=bool)
            stopped = np.array([bool(r["guard_stopped"]) for r in mine], dtype=bool)
            for row_i, (key, scale, ylabel) in enumerate(
                (
                    ("pos_err_rms_m", 1e3, "position RMS [mm]"),
                    ("yaw_err_rms_rad", 180 / math.pi, "yaw RMS [deg]"),
                )
            ):
                ax = axes[row_i, col]
                y = np.array([num(r, key) for r in mine]) * scale
                _plot_panel(ax, x, y, failed, stopped, groups, group_name, colours)
                if key == "pos_err_rms_m":
                    ax.axhline(
                        spec.target_pos_rms_m * 1e3, color="green", ls="--", lw=1, label="target"
                    )
                    ax.set_title(controller.upper())
                ax.set_yscale("log")
                if x.size and np.min(x) > 0 and np.max(x) >= 10 * np.min(x):
                    ax.set_xscale("log")
                ax.grid(True, which="both", alpha=0.3)
                if col == 0:
                    ax.set_ylabel(ylabel)
                if row_i == 1:
                    ax.set_xlabel(xlabel)
        axes[0, 0].legend(fontsize=7)
        rings = ", red ring: the loop guard stops" if any(r["guard_stopped"] for r in rows) else ""
        fig.suptitle(f"sweep {spec.name}: {len(rows)} runs (x: failed{rings})")
        paths.append(out_dir / filename)
        fig.savefig(paths[-1], dpi=100, bbox_inches="tight")
        plt.close(fig)
    return paths
