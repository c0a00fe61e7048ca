"""The generated sections of the results pages (docs/results/*.md) and the command line of the
scripts that fly their tables.

A generated section is the text between ``<!-- NAME begin -->`` and ``<!-- NAME end -->``
(`markers`); `replace_section` puts a new table there and leaves the rest of the page as it
was. `tests.fault_table`, `tests.navigation_flights` and `tests.latency_flights` write their
pages with it; the last two share their command line too (`flights_main`: print each case's
row as it is flown, `--write` the table into the page).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Generic, TypeVar

C = TypeVar("C")


def markers(name: str) -> tuple[str, str]:
    """The begin and end markers of the generated section `name`."""
    return f"<!-- {name} begin -->", f"<!-- {name} end -->"


def replace_section(text: str, begin: str, end: str, table: str) -> str:
    """`text` with what lies between the markers `begin` and `end` replaced by `table` (on
    its own lines); ValueError when `text` has no such section."""
    head, sep, rest = text.partition(begin)
    if not sep or end not in rest:
        raise ValueError(f"no {begin} ... {end} section")
    return f"{head}{begin}\n{table}\n{end}{rest.split(end, 1)[1]}"


def write_section(page: Path, begin: str, end: str, table: str) -> None:
    """`replace_section` on the file `page`; the ValueError names the page."""
    try:
        page.write_text(replace_section(page.read_text(), begin, end, table))
    except ValueError as exc:
        raise ValueError(f"{page}: {exc}") from None


@dataclass(frozen=True)
class FlightTable(Generic[C]):
    """A results table of flights: its header lines, its cases, how a case is flown into its
    row (in a folder of its own), and the page and section (`markers`) it is written to."""

    description: str
    out: str
    header: tuple[str, ...]
    cases: Sequence[C]
    row: Callable[[C, Path], str]
    page: Path
    section: str


def flights_main(table: FlightTable[C], argv: Sequence[str] | None = None) -> int:
    """The command line of a flights script: each case flown and its row printed, the table
    written into its page's section with --write; --only flies some of the cases."""
    parser = argparse.ArgumentParser(description=table.description)
    parser.add_argument("--out", default=table.out)
    parser.add_argument("--only", type=int, nargs="*", help="indices of the cases to fly")
    parser.add_argument("--write", action="store_true", help=f"write the table into {table.page}")
    args = parser.parse_args(argv)
    lines = list(table.header)
    print(*lines, sep="\n", flush=True)
    for i, case in enumerate(table.cases):
        if args.only and i not in args.only:
            continue
        lines.append(table.row(case, Path(args.out) / f"case{i}"))
        print(lines[-1], flush=True)
    if args.write:
        write_section(table.page, *markers(table.section), "\n".join(lines))
    return 0
