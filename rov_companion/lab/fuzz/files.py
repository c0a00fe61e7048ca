"""Fuzzed files (`fuzz_files`): trajectory files (YAML, CSV, QGC WPL; loaded with
`load_trajectory` and checked with `validate_trajectory`, as the daemon and `rov-companion
upload` do) and service configurations (`load_service_config`, the configured trajectory, and
the daemon's core built from them, as `rov-companion run` does), mutated by `mutations`.

Every case must be accepted or rejected with the project's own error type and a message that
names the problem; anything else is counted as a failure, and its input is kept for
reproduction.
"""

from __future__ import annotations

import contextlib
import dataclasses
import random
import re
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal

from rov_companion.daemon.config_files import load_service_config
from rov_companion.daemon.strict_yaml import ConfigError
from rov_companion.lab.fuzz.mutations import Mutator, mutations_for
from rov_companion.trajectory.validate import (
    FeasibilityLimits,
    InfeasibleTrajectoryError,
    TrajectoryError,
    validate_trajectory,
)

_DIGITS: Final = re.compile(r"\d+")

Verdict = Literal["accepted", "rejected", "unclear", "crashed", "timeout"]
VERDICTS: Final = ("accepted", "rejected", "unclear", "crashed", "timeout")
FAILURES: Final = ("unclear", "crashed", "timeout")


class _CaseTimeout(BaseException):
    """Raised by the alarm inside a case that ran too long (not an Exception: loaders that
    catch Exception must not swallow it)."""


@dataclass(frozen=True)
class CaseResult:
    """One fuzzed file: what was done to it, the verdict and the error (if any)."""

    target: str
    seed_file: str
    mutations: tuple[str, ...]
    verdict: Verdict
    error: str
    message: str
    elapsed_s: float
    kept_at: str = ""


@dataclass(frozen=True)
class FileFuzzReport:
    """Counts per verdict (and per mutation), the slowest case, and the failing cases.

    Failures are grouped by signature (verdict, error type and message with the numbers
    blanked): `signatures` counts each, `failures` holds the first case of each.
    """

    cases: int
    verdicts: dict[str, int]
    by_mutation: dict[str, dict[str, int]]
    elapsed_s: float
    slowest_case_s: float
    signatures: dict[str, int]
    failures: tuple[CaseResult, ...]
    stopped_by: Literal["count", "time"]

    @property
    def failed(self) -> int:
        return sum(self.verdicts[v] for v in FAILURES)

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["failed"] = self.failed
        return d


# A loader runs one case: it raises the project's error, anything else, or returns.
Loader = Callable[[Path], object]
# Whether an error of the expected type names its problem (for this case's file).
NamesProblem = Callable[[Exception, Path], bool]


@contextlib.contextmanager
def _time_limit(seconds: float | None) -> Iterator[None]:
    """Raise `_CaseTimeout` after `seconds` (only in the main thread; SIGALRM)."""
    if seconds is None or threading.current_thread() is not threading.main_thread():
        yield
        return

    def expire(signum: int, frame: object) -> None:
        raise _CaseTimeout

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def run_case(
    load: Loader,
    path: Path,
    expected: tuple[type[Exception], ...],
    names_problem: NamesProblem,
    max_case_s: float | None,
    *,
    clock: Callable[[], float] = time.perf_counter,
) -> tuple[Verdict, str, str, float]:
    """(verdict, error type, message, seconds) of loading `path` with `load`."""
    start = clock()
    verdict: Verdict
    try:
        with _time_limit(max_case_s):
            load(path)
        verdict, error, message = "accepted", "", ""
    except _CaseTimeout:
        verdict, error, message = "timeout", "", f"still running after {max_case_s} s"
    except expected as exc:
        error, message = type(exc).__name__, str(exc)
        verdict = "rejected" if names_problem(exc, path) else "unclear"
    except Exception as exc:
        verdict, error, message = "crashed", type(exc).__name__, str(exc)
    return verdict, error, message[:500], clock() - start


def _one_line(message: str) -> bool:
    return bool(message.strip()) and "\n" not in message.strip() and "Traceback" not in message


def trajectory_names_problem(exc: Exception, path: Path) -> bool:
    """A loader error starts with the file (``FILE:LINE: KEY: problem``); a feasibility
    error names the time and the reason; either is one line."""
    message = str(exc)
    if not _one_line(message):
        return False
    return message.startswith(str(path)) or isinstance(exc, InfeasibleTrajectoryError)


def config_names_problem(exc: Exception, path: Path) -> bool:
    """A ConfigError names its key path, or the file it could not read or parse; an error
    in the configured trajectory is one line (the daemon reports it as "tracking
    trajectory: ...", and a trajectory file's error starts with that file)."""
    message = str(exc)
    if not message.strip() or "Traceback" in message:
        return False
    if isinstance(exc, ConfigError):
        return bool(exc.key_path) or any(
            word in message for word in ("service file", "vehicle file", str(path.parent))
        )
    return _one_line(message)


def load_and_check_trajectory(path: Path) -> object:
    """What the daemon and `rov-companion upload` do with a trajectory file."""
    from rov_companion.trajectory.files import load_trajectory

    trajectory = load_trajectory(path)
    validate_trajectory(trajectory, FeasibilityLimits())
    return trajectory


def load_and_build_service(path: Path) -> object:
    """What `rov-companion run` does with a configuration before it opens a socket."""
    from rov_companion.daemon.core import ServiceCore, initial_trajectory

    config = load_service_config(path)
    return ServiceCore(config, initial_trajectory(config))


@dataclass(frozen=True)
class FileTarget:
    """A kind of file to fuzz: seed files, how to load one, what counts as a clear rejection.

    `bundle` (for configurations) is a folder copied next to every case, so that relative
    paths (the vehicle file, trajectory files) resolve; the mutated seed replaces its copy.
    """

    name: str
    seeds: tuple[Path, ...]
    load: Loader
    expected: tuple[type[Exception], ...]
    names_problem: NamesProblem
    bundle: Path | None = None


def trajectory_target(seeds: Sequence[Path]) -> FileTarget:
    return FileTarget(
        "trajectory",
        tuple(seeds),
        load_and_check_trajectory,
        (TrajectoryError,),
        trajectory_names_problem,
    )


def config_target(
    config_dir: Path, files: Sequence[str] = ("service.yaml", "vehicles/bluerov2.yaml")
) -> FileTarget:
    """Mutate `files` inside a copy of `config_dir`, then load its service.yaml."""
    return FileTarget(
        "config",
        tuple(config_dir / f for f in files),
        load_and_build_service,
        (ConfigError, TrajectoryError),
        config_names_problem,
        bundle=config_dir,
    )


def fuzz_files(
    targets: Sequence[FileTarget],
    count: int,
    seed: int,
    max_seconds: float,
    workdir: Path,
    *,
    max_case_s: float | None = 10.0,
    keep_failures: int = 20,
    clock: Callable[[], float] = time.perf_counter,
) -> FileFuzzReport:
    """Run up to `count` mutated files (targets in turn) within `max_seconds`.

    Each case applies 1 to 3 mutations to a seed file and writes it under `workdir`; the
    input of the first case of each failure signature stays there (``failure-N/``, at most
    `keep_failures` of them).
    """
    rng = random.Random(seed)
    mutator = Mutator(rng)
    verdicts = dict.fromkeys(VERDICTS, 0)
    by_mutation: dict[str, dict[str, int]] = {}
    failures: list[CaseResult] = []
    signatures: dict[str, int] = {}
    slowest = 0.0
    start = clock()
    done = 0
    stopped_by: Literal["count", "time"] = "count"
    for i in range(count):
        if clock() - start >= max_seconds:
            stopped_by = "time"
            break
        target = targets[i % len(targets)]
        seed_file = rng.choice(target.seeds)
        suffix = seed_file.suffix.lower()
        names = tuple(rng.choice(mutations_for(suffix)) for _ in range(rng.randint(1, 3)))
        text = seed_file.read_text(encoding="utf-8")
        for name in names:
            text = getattr(mutator, name)(text)
        data = text.encode("utf-8", errors="surrogatepass")
        if rng.random() < 0.03:
            data = data + bytes([0xFF, 0xFE, 0x80])  # invalid UTF-8
        case_dir = workdir / "case"
        if case_dir.exists():
            shutil.rmtree(case_dir)
        if target.bundle is not None:
            shutil.copytree(target.bundle, case_dir)
            path = case_dir / seed_file.relative_to(target.bundle)
            load_path = case_dir / "service.yaml"
        else:
            case_dir.mkdir(parents=True)
            path = case_dir / seed_file.name
            load_path = path
        path.write_bytes(data)
        verdict, error, message, elapsed = run_case(
            target.load, load_path, target.expected, target.names_problem, max_case_s
        )
        done += 1
        slowest = max(slowest, elapsed)
        verdicts[verdict] += 1
        for name in set(names):
            by_mutation.setdefault(name, dict.fromkeys(VERDICTS, 0))[verdict] += 1
        if verdict not in FAILURES:
            continue
        signature = f"{target.name} {verdict} {error}: {_DIGITS.sub('#', message)[:80]}"
        signatures[signature] = signatures.get(signature, 0) + 1
        if signatures[signature] > 1 or len(failures) >= keep_failures:
            continue
        kept_dir = workdir / f"failure-{len(failures)}"
        if kept_dir.exists():
            shutil.rmtree(kept_dir)
        case_dir.rename(kept_dir)
        kept = str(kept_dir / path.relative_to(case_dir))
        failures.append(
            CaseResult(target.name, seed_file.name, names, verdict, error, message, elapsed, kept)
        )
    return FileFuzzReport(
        cases=done,
        verdicts=verdicts,
        by_mutation=by_mutation,
        elapsed_s=clock() - start,
        slowest_case_s=slowest,
        signatures=signatures,
        failures=tuple(failures),
        stopped_by=stopped_by,
    )
