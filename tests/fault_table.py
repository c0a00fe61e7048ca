"""The table of fault cases (docs/results/faults.md), made from what the fault tests measure.

Each fault test prints one line per case with `report`: ``FAULT <case> <json figures>``,
the figures carrying the test that measured them. `python -m tests.fault_table` runs the
fault tests (about five minutes on two cores), reads those lines and each test's outcome
(pytest's JUnit XML), and writes the table between the ``fault-table`` markers of
docs/results/faults.md;
`--print` shows it instead. The run's output and XML are kept in `out/fault_table/`;
`--from-output FILE --junit FILE` renders a saved run again.

Cases group by the part of their name before ``/``: a group's figures are summarised in one
row (ranges of numbers over its cases). The requirement column states the rule; the figures
column is rendered from the measured figures only. The result column is the outcome of the
tests that check the row's rule (`Group.checks`), not of the test that reported the figures:
"passed", "failed", "open defect" (a strict xfail: the rule is known not to hold, and the
test fails once it does), or "not run"; a group with no checking test reads "not checked".
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from tests.results_pages import markers, write_section

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "results" / "faults.md"
KEEP = REPO / "out" / "fault_table"
BEGIN, END = markers("fault-table")
FAULT_TESTS = (
    "tests/integration/test_faults.py",
    "tests/integration/test_service_safety.py::test_sigkill_then_neutral_command",
    "tests/integration/test_signing.py",
    "tests/unit/test_fuzz_files.py::test_fuzz_campaign",
)
_LINE = re.compile(r"^FAULT (\S+) (\{.*\})\s*$")


def report(case: str, **figures: Any) -> None:
    """Print the case's FAULT line (see module docstring); `case` has no spaces."""
    test = os.environ.get("PYTEST_CURRENT_TEST", "").rsplit(" (", 1)[0]
    print(f"\nFAULT {case} {json.dumps({'test': test, **figures}, default=float)}")


@dataclass(frozen=True)
class Case:
    name: str
    figures: dict[str, Any]

    @property
    def group(self) -> str:
        return self.name.split("/", 1)[0]

    @property
    def label(self) -> str:
        """The name within its group (the whole name when it has no group part)."""
        return self.name.split("/", 1)[-1]

    @property
    def test(self) -> str:
        return str(self.figures.get("test", ""))


def parse_output(lines: Iterable[str]) -> list[Case]:
    """The FAULT lines among pytest's output, in order; a later line for a case replaces it."""
    cases: dict[str, Case] = {}
    for line in lines:
        m = _LINE.match(line.strip())
        if m:
            cases[m.group(1)] = Case(m.group(1), json.loads(m.group(2)))
    return list(cases.values())


def parse_junit(xml_text: str) -> dict[str, str]:
    """Test node id -> passed | failed | xfailed | skipped, from pytest's JUnit XML."""
    outcomes: dict[str, str] = {}
    for tc in ET.fromstring(xml_text).iter("testcase"):
        path = tc.get("classname", "").replace(".", "/") + ".py"
        node = f"{path}::{tc.get('name', '')}"
        skipped = tc.find("skipped")
        if tc.find("failure") is not None or tc.find("error") is not None:
            outcomes[node] = "failed"
        elif skipped is not None:
            xfail = (skipped.get("type") or "") == "pytest.xfail"
            outcomes[node] = "xfailed" if xfail else "skipped"
        else:
            outcomes[node] = "passed"
    return outcomes


# ---------------------------------------------------------------- figures into words


def _num(x: float) -> str:
    return f"{x:.3g}" if abs(x) < 1000 else f"{x:,.0f}"


def _span(values: Sequence[float], unit: str = "") -> str:
    lo, hi = min(values), max(values)
    text = _num(lo) if lo == hi else f"{_num(lo)}-{_num(hi)}"
    return f"{text} {unit}".rstrip()


def _rms(d: Mapping[str, Any]) -> float:
    return float(d.get("pos_err_rms_mm", 0.0))


def _state_fields(cs: Sequence[Case]) -> str:
    f = [c.figures for c in cs]
    all_rejected = all(x["rejected"] == x["tampered"] > 0 for x in f)
    return (
        f"{len(f)} cases; rejected = injected in {'all' if all_rejected else 'not all'}; "
        f"neutral after {_span([x['to_neutral_s'] for x in f], 's')}"
    )


def _duplicates(cs: Sequence[Case]) -> str:
    f = cs[0].figures
    inj, rej = f["injected"], f["rejected"]
    return (
        f"injected {inj['duplicate']} duplicate / {inj['out_of_order']} late, rejected "
        f"{rej['duplicate']} / {rej['out_of_order']}; {f['steps']} steps "
        f"(clean run {f['clean_steps']})"
    )


def _each(fmt: Callable[[Mapping[str, Any]], str]) -> Callable[[Sequence[Case]], str]:
    """A group's cell from one formatter per case: "label: figures; label: figures"."""

    def render(cs: Sequence[Case]) -> str:
        return "; ".join(f"{c.label}: {fmt(c.figures)}" for c in cs)

    return render


def _loss(f: Mapping[str, Any]) -> str:
    a, b = f["lossless"], f["lossy"]
    return f"{_num(_rms(a))} -> {_num(_rms(b))} mm ({f['rms_ratio']}x)"


def _delay(f: Mapping[str, Any]) -> str:
    if "delay50" in f:
        rms, base = _rms(f["delay50"]), _rms(f["lossless"])
    else:
        rms, base = _rms(f), float(f["lossless_rms_mm"])
    return f"{_num(rms)} mm RMS (no delay {_num(base)} mm)"


def _dup_reorder_udp(cs: Sequence[Case]) -> str:
    f = cs[0].figures
    return (
        f"relay duplicated {f['relay_duplicated']}, held back {f['relay_held']}; rejected "
        f"{f['rejected_duplicate']} duplicate, {f['rejected_out_of_order']} out of order; "
        f"{_num(_rms(f))} mm RMS"
    )


def _outage(f: Mapping[str, Any]) -> str:
    text = f"neutral after {_num(f['daemon_to_neutral_s'])} s"
    if "link_back_to_tracking_s" in f:
        return text + (
            f", tracking {_num(f['link_back_to_tracking_s'])} s after the link came back, "
            f"from t = {_num(f['traj_time_resumed_s'])} s (stopped at "
            f"{_num(f['traj_time_lost_s'])} s), {_num(f['err_at_return_mm'])} mm off, "
            f"under 10 mm after {_num(f['settle_to_10mm_s'])} s"
        )
    return text + f", then mode {f['mode_after']}, start command's exit status {f['restart_rc']}"


def _core_fuzz(cs: Sequence[Case]) -> str:
    f = [c.figures for c in cs]
    return (
        f"{sum(x['datagrams'] for x in f):,} datagrams, "
        f"{sum(x['parse_errors'] for x in f):,} parse errors counted "
        f"({sum(x['truncated_sent'] for x in f):,} truncated sent), "
        f"{sum(x['rejected_samples'] for x in f):,} state samples rejected "
        f"({sum(x['nonfinite_state_sent'] for x in f):,} non-finite sent), "
        f"{sum(x['exceptions'] for x in f)} exceptions"
    )


def _fuzz_ports(f: Mapping[str, Any]) -> str:
    text = (
        f"{sum(f['sent'].values()):,} sent, {f['parse_errors_counted']:,.0f} parse errors "
        f"counted ({f['truncated_sent']:,} truncated sent, {f['kernel_dropped']:,} dropped "
        f"by the kernel), memory +{f['rss_growth_kb']} kB"
    )
    if "truncated_only" in f:
        only, well = f["truncated_only"], f["well_formed_only"]
        text += (
            f", {only['sent']:,} truncated only: {only['parse_errors']:,.0f} counted, "
            f"{well['sent']:,} well-formed only: {well['parse_errors']:,.0f} counted"
        )
    if "neutral_phases" in f:
        text += (
            f", {f['stops']} stops, {f['neutral_phases']} neutral phases on the vehicle "
            f"({f['released_after_neutral']} then released), tracking again {f['tracking_again']}"
        )
    if "latency_p99_ms" in f:
        text += f", steps {_span(f['step_interval_ms'], 'ms')} apart"
        text += f", latency p99 {_num(f['latency_p99_ms'])} ms"
    if "heartbeat_max_gap_s" in f:
        text += f", heartbeat gap <= {_num(f['heartbeat_max_gap_s'])} s"
    return text


def _sigkill(cs: Sequence[Case]) -> str:
    f = cs[0].figures
    return (
        f"last command held {_num(f['held_after_kill_s'])} s until `neutral` ran; neutral, then "
        f"released; restarted daemon: {f['restart_overrides']} overrides in "
        f"{_num(f['restart_watched_s'])} s"
    )


def _figures(f: Mapping[str, Any]) -> str:
    return ", ".join(f"{k} {v}" for k, v in _own(f))


def _files(cs: Sequence[Case]) -> str:
    f = cs[0].figures
    verdicts = ", ".join(f"{v} {n}" for v, n in f["verdicts"].items())
    return f"{f['cases']} mutated files: {verdicts}"


def _own(f: Mapping[str, Any]) -> list[tuple[str, Any]]:
    return [(k, v) for k, v in f.items() if k != "test"]


def _generic(cs: Sequence[Case]) -> str:
    return "; ".join(
        f"{c.name}: " + ", ".join(f"{k}={json.dumps(v)}" for k, v in _own(c.figures)) for c in cs
    )


@dataclass(frozen=True)
class Group:
    """A row: its title, its rule, how its figures read, and the tests that check the rule
    (node ids; a parametrized test stands for all its cases)."""

    title: str
    requirement: str
    render: Callable[[Sequence[Case]], str]
    checks: tuple[str, ...] = ()


FAULTS = "tests/integration/test_faults.py::"
SIGNING = "tests/integration/test_signing.py::"


GROUPS: dict[str, Group] = {
    "state_field": Group(
        "bad state values",
        "NaN, +-inf and absurd values in each state field: rejected, counted, neutral within "
        "the stale limit + 3 periods (1.3 s: the shipped 1 s age limit) if they persist",
        _state_fields,
        (FAULTS + "test_bad_values_in_every_state_field_are_rejected_counted_and_neutral",),
    ),
    "duplicate_out_of_order": Group(
        "duplicate / late state (in process)",
        "no control step on stale data",
        _duplicates,
        (FAULTS + "test_duplicate_and_out_of_order_state_never_make_a_step",),
    ),
    "dup_reorder_udp": Group(
        "duplicate / reordered state (UDP)",
        "no control step on stale data",
        _dup_reorder_udp,
        (FAULTS + "test_udp_duplicated_and_reordered_state",),
    ),
    "loss10_in_process": Group(
        "10 % loss each way (in process)",
        "position RMS within 2x of lossless, with sensor noise (noise-free: held to 3x)",
        _each(_loss),
        (FAULTS + "test_loss_10_percent_each_way_in_process",),
    ),
    "loss10_udp": Group(
        "10 % loss each way (UDP)",
        "position RMS within 2x of lossless, with sensor noise",
        _each(_loss),
        (FAULTS + "test_udp_loss_10_percent_rms_within_2x",),
    ),
    "delay50": Group(
        "50 +- 20 ms delay each way",
        "stable; report the error",
        _each(_delay),
        (
            FAULTS + "test_delay_50_ms_each_way_in_process",
            FAULTS + "test_udp_delay_50_ms_each_way_stays_stable",
        ),
    ),
    "outage_1s": Group(
        "1 s total link loss",
        "neutral within the stale limit + 3 periods (0.8 s); idle or resumes as configured; "
        "no crash",
        _each(_outage),
        (FAULTS + "test_one_second_outage",),
    ),
    "core_fuzz": Group(
        "fuzzed datagrams into the core",
        "no exception, every rejection counted",
        _core_fuzz,
        (FAULTS + "test_core_survives_fuzzed_datagrams",),
    ),
    "fuzz_ports": Group(
        "10 000 fuzzed datagrams per port",
        "daemon stays up, keeps its period, memory bounded, rejections counted",
        _each(_fuzz_ports),
        (FAULTS + "test_fuzzed_datagrams_at_each_daemon_port",),
    ),
    "files_fuzz": Group(
        "fuzzed trajectory and config files",
        "accepted, or rejected naming the problem; never a traceback",
        _files,
        ("tests/unit/test_fuzz_files.py::test_fuzz_campaign",),
    ),
    "sigkill": Group(
        "SIGKILL mid-trajectory",
        "`rov-companion neutral` brings neutral; a restarted daemon does not thrust unless "
        "configured to",
        _sigkill,
        ("tests/integration/test_service_safety.py::test_sigkill_then_neutral_command",),
    ),
    "signing": Group(
        "signing on",
        "unsigned, wrongly signed and replayed commands and uploads refused",
        _each(_figures),
        (
            SIGNING + "test_unsigned_and_wrongly_signed_commands_and_uploads_are_refused",
            SIGNING + "test_a_replayed_signed_command_is_refused",
            SIGNING + "test_a_signed_upload_is_accepted_and_waits_for_the_next_start",
        ),
    ),
}


def render_table(cases: Sequence[Case], outcomes: Mapping[str, str]) -> str:
    """The markdown table: one row per group, in the order first reported."""
    groups: dict[str, list[Case]] = {}
    for c in cases:
        groups.setdefault(c.group, []).append(c)
    rows = ["| case | required | measured | result |", "|---|---|---|---|"]
    for name, cs in groups.items():
        g = GROUPS.get(name, Group(name, "", _generic))
        rows.append(f"| {g.title} | {g.requirement} | {g.render(cs)} | {result(g, outcomes)} |")
    # A known case that reported nothing (its test failed before its figures, or did not run)
    # keeps its row.
    for name, g in GROUPS.items():
        if name not in groups:
            rows.append(f"| {g.title} | {g.requirement} | no figures reported | "
                        f"{result(g, outcomes)} |")  # fmt: skip
    return "\n".join(rows)


_WORDS = {"xfailed": "open defect", "skipped": "not run"}


def result(group: Group, outcomes: Mapping[str, str]) -> str:
    """The outcome of the tests that check the group's rule (see the module docstring)."""
    if not group.checks:
        return "not checked"
    found = []
    for check in group.checks:
        mine = [o for node, o in outcomes.items() if node == check or node.startswith(check + "[")]
        found += mine or ["not run"]
    words = {_WORDS.get(o, o) for o in found}
    for worst in ("failed", "not run", "open defect"):
        if worst in words:
            return worst
    return "passed"


def _run_tests(output: Path, junit: Path) -> None:
    cmd = [sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider"]
    cmd += [f"--junitxml={junit}", *FAULT_TESTS]
    print("running:", " ".join(cmd[3:]), file=sys.stderr)
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=False)
    output.write_text(done.stdout)
    sys.stderr.write(done.stdout[-2000:])


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.fault_table", description=__doc__)
    ap.add_argument("--print", action="store_true", help="print the table, leave the page")
    ap.add_argument("--from-output", type=Path, help="pytest -s output of a run to render")
    ap.add_argument("--junit", type=Path, help="that run's --junitxml file")
    args = ap.parse_args(argv)
    if args.from_output is not None:
        if args.junit is None:
            ap.error("--from-output needs --junit")
        output, junit = args.from_output, args.junit
    else:
        KEEP.mkdir(parents=True, exist_ok=True)
        output, junit = KEEP / "pytest.txt", KEEP / "junit.xml"
        _run_tests(output, junit)
    outcomes = parse_junit(junit.read_text())
    cases = parse_output(output.read_text().splitlines())
    if not cases:
        print("error: no FAULT lines in the output", file=sys.stderr)
        return 1
    table = render_table(cases, outcomes)
    if args.print:
        print(table)
        return 0
    when = datetime.now(UTC).strftime("%Y-%m-%d")
    if args.from_output is None:
        machine = f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at its end"
        stamp = (
            f"Generated by `python -m tests.fault_table` on {when} ({machine}); "
            "the figures are those of that run."
        )
    else:
        stamp = (
            f"Rendered by `python -m tests.fault_table --from-output` on {when} from a saved "
            "run; the figures are those of that run."
        )
    write_section(PAGE, BEGIN, END, f"{stamp}\n\n{table}")
    print(f"wrote the table of {len(cases)} cases to {PAGE}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
