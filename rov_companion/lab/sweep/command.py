"""`rov-companion sweep FILE`: run what is not done yet, then summary, plots and table.

A row is done when its run id (the inputs) is in the results file and its code version
(`results.code_version`) is the present one; `--dry-run` counts the rest, and with
`--markdown` prints the table of the file as it is, saying how many of its rows are stale."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from rov_companion.lab.sweep.execution import ProgressBar, execute, make_backend
from rov_companion.lab.sweep.loader import load_sweep
from rov_companion.lab.sweep.plots import write_plots
from rov_companion.lab.sweep.report import format_summary, markdown_table, summarize
from rov_companion.lab.sweep.results import code_version, is_current, read_results, task_id
from rov_companion.lab.sweep.runs import check_through_sitl, expand


def main_sweep(args: argparse.Namespace) -> int:
    """`rov-companion sweep FILE`: run what is not done yet, then summary, plots, table."""
    spec = load_sweep(Path(args.file))
    if args.through_sitl:
        check_through_sitl(spec)
        spec = replace(spec, settings=replace(spec.settings, through_sitl=True))
    backend = make_backend(args.backend, args.workers, args.address)
    out_dir = Path(args.out) if args.out else Path("out") / "sweep" / spec.name
    results_path = out_dir / "results.csv"
    tasks = expand(spec)
    if args.dry_run:
        by_id = {str(r["run_id"]): r for r in read_results(results_path)}
        found = [by_id.get(task_id(t)) for t in tasks]
        left = sum(r is None for r in found)
        stale = sum(r is not None and not is_current(r, spec.settings.through_sitl) for r in found)
        print(
            f"sweep {spec.name}: {len(tasks)} runs, {left + stale} to do ({stale} of them "
            f"stale: of another code version than {code_version(spec.settings.through_sitl)}), "
            f"results in {results_path}"
        )
        rows = [r for r in found if r is not None]
        if args.markdown and rows:
            # The table of the file as it is, and how much of it is stale.
            plots = sorted(out_dir.glob("*.png"))
            print(markdown_table(spec, rows, plots, mark_stale=True))
        return 0
    show = sys.stderr.isatty() if args.progress is None else args.progress
    bar = ProgressBar(sys.stderr, interactive=sys.stderr.isatty()) if show else None
    try:
        outcome = execute(tasks, results_path, backend, bar)
    finally:
        if bar is not None:
            bar.close()
    summary = summarize(spec, outcome)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    plots = write_plots(spec, outcome.rows, out_dir)
    if args.markdown:
        print(markdown_table(spec, outcome.rows, plots))
    else:
        print(format_summary(summary))
        print(f"wrote {results_path}, {out_dir / 'summary.json'} and {len(plots)} plots")
    return 0
