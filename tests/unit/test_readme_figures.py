"""Every number in README.md and the docs pages has a holder (tests/readme_registry.py),
checked in the suite; and the checker itself (tests/readme_figures.py) on hand-written text."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.readme_bands import Band
from tests.readme_figures import (
    NOT_A_FIGURE,
    band_summary,
    check,
    documents,
    held,
    holder_exists,
    name,
    problems,
    read_documents,
    read_readme,
)
from tests.readme_registry import FIGURES

HOLDER = "tests/unit/test_readme_figures.py::test_the_readme_has_a_holder_for_every_figure"


def test_the_readme_has_a_holder_for_every_figure() -> None:
    docs = read_documents()
    assert problems(check(docs, FIGURES), docs) == []


def test_the_docs_pages_are_read_and_the_readme_is_short() -> None:
    paths = [p.name for p in documents()]
    assert paths[0] == "README.md" and "faults.md" in paths and "configuration.md" in paths
    readme = documents()[0].read_text()
    assert len(readme.splitlines()) <= 250


def test_a_number_in_a_docs_page_needs_a_holder_too() -> None:
    docs = {"README.md": read_readme("Holds 3 s."), "docs/x.md": read_readme("And 7 m.")}
    result = check(docs, [held("Holds {3} s.", HOLDER, "= 3")])
    assert [(path, n.value) for path, n in result.unheld] == [("docs/x.md", "7")]
    assert problems(result, docs)[0].startswith("docs/x.md:1: 7 has no holder")


def _values(text: str) -> list[str]:
    return [n.value for n in read_readme(text).numbers]


def test_numbers_in_prose_and_tables_are_found_and_code_is_not() -> None:
    text = (
        "Radius 5 m, 0.55 mm, 10,000 points, 6e-10, 127.0.0.1, 0..0.1 m/s, 98x.\n"
        "| a | 1.29 (steady) |\n"
        "`--set clock.step_s=0.01` and SERVO1, T200, x86_64, fig4a are names.\n"
        "```\nrov-companion sim --seed 3\n```\n"
        "![plot](out/run 2.png) <!-- note 7 -->\n"
    )
    assert _values(text) == ["5", "0.55", "10,000", "6e-10", "127.0.0.1", "0", "0.1", "98",
                             "1.29"]  # fmt: skip


def test_a_generated_section_is_skipped_and_must_be_known() -> None:
    text = "Before 3.\n<!-- fault-table begin -->\n| 12 |\n<!-- fault-table end -->\n"
    readme = read_readme(text)
    assert [n.value for n in readme.numbers] == ["3"]
    assert check(readme, [held("Before {3}.", HOLDER, "= 3")]).unknown_sections == []
    other = read_readme("<!-- made-up begin -->\n| 12 |\n<!-- made-up end -->\n")
    assert other.numbers == () and check(other, []).unknown_sections == ["made-up"]


def test_each_braced_figure_is_held_and_the_others_are_reported() -> None:
    text = "The circle of radius 5 m\nat 0.26 m/s, (eq. 24)."
    readme = read_readme(text)
    figures = [held("radius {5} m at 0.26", HOLDER, "= config"), name("(eq. {24})", "eq.")]
    result = check(readme, figures)
    assert [n.value for _, n in result.unheld] == ["0.26"]
    assert [f.text for f in result.holders["README.md", readme.numbers[0].start]] == [
        figures[0].text
    ]
    assert "README.md:2: 0.26 has no holder" in problems(result, readme)[0]


def test_stale_text_braces_off_a_number_and_missing_tests_are_errors() -> None:
    readme = read_readme("Holds 0.55 mm and 12 s.")
    result = check(
        readme,
        [
            held("Holds {0.56} mm", HOLDER, "<= 0.8 mm"),  # not in the README
            held("Holds {0.5}5 mm", HOLDER, "<= 0.8 mm"),  # part of a number
            held("and {12} s.", "tests/unit/test_nothing.py::test_x", "= 12"),
        ],
    )
    assert [f.text for f in result.not_found] == ["Holds {0.56} mm"]
    assert [f.text for f in result.bad_braces] == ["Holds {0.5}5 mm"]
    assert [f.holder for f in result.missing_holders] == ["tests/unit/test_nothing.py::test_x"]
    assert [n.value for _, n in result.unheld] == ["0.55"]


def test_holders_name_tests_that_exist(tmp_path: Path) -> None:
    assert holder_exists(HOLDER)
    assert holder_exists(
        "tests/unit/test_paper_scenario.py::test_dobmpc_meets_the_paper_figures[1]"
    )
    assert not holder_exists("tests/unit/test_readme_figures.py::test_not_there")
    assert not holder_exists("tests/unit/test_readme_figures.py")
    assert not holder_exists(NOT_A_FIGURE)


def test_registered_text_uses_single_spaces() -> None:
    with pytest.raises(ValueError, match="single spaces"):
        held("two  spaces {1}", HOLDER, "= 1").spans()


def test_the_generators_write_into_the_pages_that_hold_their_sections() -> None:
    """fault_table and navigation_flights --write replace only their page's section."""
    from tests import fault_table, navigation_flights
    from tests.results_pages import replace_section

    page = navigation_flights.PAGE.read_text()
    begin, end = navigation_flights.BEGIN, navigation_flights.END
    table = page.split(begin)[1].split(end)[0].strip()
    assert replace_section(page, begin, end, table) == page
    assert "| new |" in replace_section(page, begin, end, "| new |")
    with pytest.raises(ValueError, match="navigation-flights"):
        replace_section("no markers", begin, end, "| new |")
    assert fault_table.BEGIN in fault_table.PAGE.read_text()
    assert {"fault-table", "navigation-flights"} <= set(read_readme(
        fault_table.PAGE.read_text() + navigation_flights.PAGE.read_text()
    ).markers)  # fmt: skip


def test_the_band_summary_counts_each_kind_of_band() -> None:
    figures = [
        held("RMS {0.55} mm, max {1.7} mm", HOLDER, (Band("<= 0.8", "rms"), "<= 2.5 mm")),
        held("{44} of {60}", HOLDER, (Band("40-46", "n"), None)),
        held("p50 {0.27} ms", HOLDER, "printed by the command, not held"),
        held("within {10} s", HOLDER, "= the test's limit"),
        name("eq. {24}", "an equation number"),
    ]
    per_figure, per_line, in_words = band_summary(figures)
    assert per_figure == {"checked": 2, "words": 2, "printed": 1, "none": 1}
    assert per_line == {"checked": 1, "checked and words or printed": 1, "words": 1, "printed": 1}
    assert [w.split()[0] for w in in_words] == ["1.7", "10"]


def test_the_worlds_generators_write_their_sections_and_read_a_run(tmp_path: Path) -> None:
    """commission_worlds and identify_worlds --write replace only their sections; a run's
    output and metrics become the README's row and the results page's row, and a failed
    commissioning is named by its step."""
    import json

    from tests import commission_worlds, identify_worlds
    from tests.results_pages import markers, replace_section

    readme, page = commission_worlds.README.read_text(), commission_worlds.PAGE.read_text()
    for text, section in ((readme, commission_worlds.SHORT), (page, commission_worlds.DETAIL),
                          (page, identify_worlds.SECTION)):  # fmt: skip
        begin, end = markers(section)
        table = text.split(begin)[1].split(end)[0].strip()
        assert replace_section(text, begin, end, table) == text
        assert "| new |" in replace_section(text, begin, end, "| new |")
    with pytest.raises(ValueError, match="commission-worlds"):
        replace_section("no markers", *markers(commission_worlds.SHORT), "| new |")
    (tmp_path / "w.txt").write_text(
        "identify fit: m_x 24.29, m_y 25.21, I_z 0.7491, d_u 7.558?; residual 6.19 mm\n"
        "identify validation: surge 98 %, sway 99 %, yaw 97 % of held-out motion explained"
        " (needs 60 %)\n"
        "validate: tracked commission_circle 30 s; tracking RMS 4.38 mm, yaw 0.014 deg from 10 s;"
        " 1 s prediction RMS 29.30 mm, yaw 0.389 deg over 190 windows (constant velocity"
        " 22.87 mm: 128 %)\n"
        "commission: passed in 16 s: tracking RMS 4.38 mm\n"
    )
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "metrics.json").write_text(json.dumps({
        "dobmpc": {"pos_err_rms_m": 0.00221, "yaw_err_rms_rad": 0.000265},
        "mpc": {"pos_err_rms_m": 0.21428, "yaw_err_rms_rad": 0.0054},
        "commission": {"duration_s": 156.9, "max_distance_m": 1.78, "waiting_s": 7.1},
    }))  # fmt: skip
    assert commission_worlds.short_row("w", tmp_path) == (
        "| w | passed | 157 | 1.78 | 2.21 | 214.28 | 0.015 |"
    )
    assert commission_worlds.detail_row("w", tmp_path) == (
        "| w | surge 98%, sway 99%, yaw 97% | 24.29, 25.21, 0.7491 | 4.38 | 29.30 (22.87) | 7 "
        "| 97x |"
    )
    (tmp_path / "f.txt").write_text(
        "commission: FAILED at identify: identify stopped: speed 0.80 m/s; fly it further out\n"
    )
    assert commission_worlds.short_row("f", tmp_path) == (
        "| f | FAILED at identify: identify stopped: speed 0.80 m/s | - | - | - | - | - |"
    )
