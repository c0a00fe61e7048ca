"""Running the tasks: backends (this process, a process pool, Ray), the progress bar, and
`execute`, which runs what the results file does not hold yet and appends each row."""

from __future__ import annotations

import csv
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, TextIO

from rov_companion.lab.sweep.model import Row, RunTask, SweepError
from rov_companion.lab.sweep.results import (
    COLUMNS,
    format_cell,
    is_current,
    read_results,
    task_id,
    write_results,
)
from rov_companion.lab.sweep.runs import run_one


class Backend(Protocol):
    """Runs `run_one` on tasks and yields the rows as they finish, in any order."""

    name: str
    workers: int

    def run(self, tasks: Sequence[RunTask]) -> Iterator[Row]: ...


class SerialBackend:
    """One run after another in this process (debugging, profiling, reference results)."""

    name = "serial"
    workers = 1

    def run(self, tasks: Sequence[RunTask]) -> Iterator[Row]:
        for task in tasks:
            yield run_one(task)


class ProcessPoolBackend:
    """A pool of fresh worker processes on this machine (spawned, not forked)."""

    name = "process"

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise SweepError("--workers", f"must be >= 1, got {workers}")
        self.workers = workers

    def run(self, tasks: Sequence[RunTask]) -> Iterator[Row]:
        if not tasks:
            return
        executor = ProcessPoolExecutor(
            max_workers=min(self.workers, len(tasks)),
            mp_context=multiprocessing.get_context("spawn"),
        )
        try:
            futures: list[Future[Row]] = [executor.submit(run_one, t) for t in tasks]
            for future in as_completed(futures):
                yield future.result()
        finally:
            executor.shutdown(wait=True, cancel_futures=True)


class RayBackend:
    """Ray tasks: a local Ray instance started here, or an existing cluster at `address`.

    On a cluster every node needs this package installed (the tasks import it). A Ray that is
    already initialised in this process is used as it is and left running.
    """

    name = "ray"

    def __init__(self, address: str | None, workers: int) -> None:
        self.address = address
        self.workers = workers

    def run(self, tasks: Sequence[RunTask]) -> Iterator[Row]:
        if not tasks:
            return
        try:
            import ray
        except ImportError:
            raise SweepError(
                "--backend", "ray is not installed (pip install 'rov-companion[ray]')"
            ) from None
        owner = not ray.is_initialized()
        if owner:
            if self.address is None:
                ray.init(
                    num_cpus=self.workers,
                    include_dashboard=False,
                    log_to_driver=False,
                    # Ray's default store takes 30 % of the memory; rows are a few hundred bytes.
                    object_store_memory=100 * 1024 * 1024,
                )
            else:
                ray.init(address=self.address, log_to_driver=False)
        remote = ray.remote(num_cpus=1)(run_one)
        pending = [remote.remote(t) for t in tasks]
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield ray.get(done[0])
        finally:
            for ref in pending:
                ray.cancel(ref)
            if owner:
                ray.shutdown()


def make_backend(name: str, workers: int | None, address: str | None) -> Backend:
    """Backend by name: ``process`` (default), ``ray`` or ``serial``."""
    count = (os.cpu_count() or 1) if workers is None else workers
    if address is not None and name != "ray":
        raise SweepError("--address", "only with --backend ray")
    if name == "process":
        return ProcessPoolBackend(count)
    if name == "ray":
        return RayBackend(address, count)
    if name == "serial":
        return SerialBackend()
    raise SweepError("--backend", f"{name!r} is not one of process, ray, serial")


# ------------------------------------------------------------------------------- progress


class ProgressBar:
    """Runs done, rate and time left on a stream: redrawn in place on a terminal, else a
    line per tenth of the runs. The clock is for the display only."""

    def __init__(
        self,
        stream: TextIO,
        interactive: bool,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._stream = stream
        self._interactive = interactive
        self._clock = clock
        self._started = clock()
        self._total = 0
        self._done = 0
        self._last_tenth = 0

    def start(self, total: int) -> None:
        """Begin counting `total` runs from now."""
        self._started = self._clock()
        self._total = total
        self._done = 0
        self._last_tenth = 0

    def advance(self) -> None:
        self._done += 1
        tenth = self._done * 10 // max(self._total, 1)
        if self._interactive:
            self._stream.write("\r" + self._line())
        elif tenth > self._last_tenth or self._done == self._total:
            self._stream.write(self._line() + "\n")
        self._last_tenth = tenth
        self._stream.flush()

    def _line(self) -> str:
        elapsed = self._clock() - self._started
        rate = self._done / elapsed if elapsed > 0 else 0.0
        left = (self._total - self._done) / rate if rate > 0 else math.inf
        width = 30
        filled = width * self._done // max(self._total, 1)
        eta = f"{left:.0f} s left" if math.isfinite(left) else "-"
        return (
            f"[{'#' * filled}{'.' * (width - filled)}] {self._done}/{self._total} runs, "
            f"{rate:.2f} runs/s, {eta}   "
        )

    def close(self) -> None:
        if self._interactive and self._done:
            self._stream.write("\n")
            self._stream.flush()


# ------------------------------------------------------------------------------- execution


@dataclass(frozen=True)
class SweepOutcome:
    """Rows of the sweep's tasks (in task order), how many were run now, and how fast."""

    rows: tuple[Row, ...]
    new_runs: int
    elapsed_s: float
    backend: str
    workers: int

    @property
    def runs_per_s(self) -> float | None:
        return self.new_runs / self.elapsed_s if self.new_runs and self.elapsed_s > 0 else None


def _current(task: RunTask, row: Row | None) -> bool:
    return row is not None and is_current(row, task.settings.through_sitl)


def execute(
    tasks: Sequence[RunTask],
    results_path: Path,
    backend: Backend,
    progress: ProgressBar | None = None,
) -> SweepOutcome:
    """Run the tasks not yet in `results_path`, or there only as a row of another code
    version (stale: `results.code_version`), appending each row as it finishes.

    At the end the file is rewritten with this sweep's rows in task order, followed by any
    rows of other runs it held before (they are kept, not lost).
    """
    results_path.parent.mkdir(parents=True, exist_ok=True)
    existing = read_results(results_path)
    by_id = {str(r["run_id"]): r for r in existing}
    ids = [task_id(t) for t in tasks]
    todo = [t for t, i in zip(tasks, ids, strict=True) if not _current(t, by_id.get(i))]
    if todo:
        # Rewritten first so that a file cut short by an interrupted run is whole again.
        write_results(results_path, existing)
    if progress is not None:
        progress.start(len(todo))
    started = time.perf_counter()
    with results_path.open("a", newline="") as f:
        writer = csv.writer(f)
        for row in backend.run(todo):
            writer.writerow([format_cell(row[c]) for c in COLUMNS])
            f.flush()
            by_id[str(row["run_id"])] = row
            if progress is not None:
                progress.advance()
    elapsed = time.perf_counter() - started
    mine = set(ids)
    rows = tuple(by_id[i] for i in ids)
    others = [r for r in existing if str(r["run_id"]) not in mine]
    write_results(results_path, [*rows, *others])
    return SweepOutcome(rows, len(todo), elapsed, backend.name, backend.workers)
