"""The results pages' generated sections (`tests.results_pages`) and the flights scripts'
`--write` (`tests.navigation_flights`, `tests.latency_flights`), on a copy of each real page
and a small table of cases that fly nothing."""

from __future__ import annotations

import difflib
import re
from dataclasses import replace
from pathlib import Path

import pytest

from tests import fault_table, latency_flights, navigation_flights
from tests.results_pages import FlightTable, flights_main, markers, replace_section


def test_a_section_is_replaced_between_its_markers_only() -> None:
    begin, end = markers("t")
    assert (begin, end) == ("<!-- t begin -->", "<!-- t end -->")
    text = f"# page\nbefore\n{begin}\nold\nrows\n{end}\nafter\n{begin}\nsecond\n{end}\n"
    want = f"# page\nbefore\n{begin}\n| new |\n{end}\nafter\n{begin}\nsecond\n{end}\n"
    assert replace_section(text, begin, end, "| new |") == want
    for broken in ("# no markers\n", f"{begin}\nno end\n", f"{end}\n{begin}\n"):
        with pytest.raises(ValueError, match=re.escape(f"no {begin} ... {end} section")):
            replace_section(broken, begin, end, "| new |")


@pytest.mark.parametrize("script", [navigation_flights, latency_flights, fault_table])
def test_each_page_keeps_all_but_its_section(script: object) -> None:
    """On the page as it is: its own section put back leaves it unchanged; a new table
    changes only the lines between the markers."""
    page = script.PAGE.read_text()  # type: ignore[attr-defined]
    begin, end = script.BEGIN, script.END  # type: ignore[attr-defined]
    section = page.split(begin, 1)[1].split(end, 1)[0]
    assert replace_section(page, begin, end, section.removeprefix("\n").removesuffix("\n")) == page
    new = replace_section(page, begin, end, "| a |\n|---|\n| 1 |")
    changed = [
        d[2:] for d in difflib.ndiff(page.splitlines(), new.splitlines()) if d[:2] in ("- ", "+ ")
    ]
    inside = section.strip("\n").splitlines()
    assert sorted(changed) == sorted([*inside, "| a |", "|---|", "| 1 |"])


@pytest.mark.parametrize("script", [navigation_flights, latency_flights])
def test_write_puts_the_flown_rows_into_the_page(
    script: object, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`main --write` as the scripts run it, with rows made of the cases' labels (no flight):
    the header and one row per case flown, printed, and the same lines in the section."""
    table: FlightTable[object] = script.TABLE  # type: ignore[attr-defined]
    page = tmp_path / "page.md"
    begin, end = markers(table.section)
    page.write_text(f"# results\n\n{begin}\nold\n{end}\n\nmore text\n")
    flown: list[tuple[str, Path]] = []

    def row(case: object, work_dir: Path) -> str:
        flown.append((case.label, work_dir))  # type: ignore[attr-defined]
        return f"| {case.label} |"  # type: ignore[attr-defined]

    fake = replace(table, row=row, page=page)
    assert flights_main(fake, ["--write", "--out", str(tmp_path / "o"), "--only", "0", "2"]) == 0
    labels = [table.cases[0].label, table.cases[2].label]  # type: ignore[attr-defined]
    assert flown == [(labels[0], tmp_path / "o" / "case0"), (labels[1], tmp_path / "o" / "case2")]
    lines = [*table.header, *(f"| {x} |" for x in labels)]
    assert capsys.readouterr().out.splitlines() == lines
    body = "\n".join(lines)
    assert page.read_text() == f"# results\n\n{begin}\n{body}\n{end}\n\nmore text\n"
    page.write_text("# results\n")
    with pytest.raises(ValueError, match=re.escape(f"{page}: no {begin}")):
        flights_main(fake, ["--write", "--only", "0"])


def test_the_scripts_write_their_own_sections_of_the_navigation_page() -> None:
    assert navigation_flights.PAGE == latency_flights.PAGE
    assert navigation_flights.TABLE.section == "navigation-flights"
    assert latency_flights.TABLE.section == "latency-flights"
    assert (navigation_flights.BEGIN, latency_flights.BEGIN, fault_table.BEGIN) == (
        "<!-- navigation-flights begin -->",
        "<!-- latency-flights begin -->",
        "<!-- fault-table begin -->",
    )
