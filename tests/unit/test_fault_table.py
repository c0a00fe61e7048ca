"""The README's fault table generator (`tests.fault_table`) on hand-written input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests import fault_table
from tests.fault_table import (
    BEGIN,
    END,
    GROUPS,
    Case,
    Group,
    parse_junit,
    parse_output,
    render_table,
    result,
)

T = "tests/integration/test_faults.py::test_bad[x]"
# The test that checks the state_field group's rule.
CHECK = GROUPS["state_field"].checks[0]


def line(case: str, **figures: object) -> str:
    return f"FAULT {case} {json.dumps({'test': T, **figures})}"


def test_fault_lines_are_found_among_other_output_and_the_last_one_counts() -> None:
    out = [
        "tests/integration/test_faults.py ..",
        line("outage_1s/idle", a=1),
        "  FAULT not a case line",
        "." + line("ignored/glued", a=1),  # a line must start with FAULT
        line("outage_1s/idle", a=2),
        line("state_field/ATTITUDE.yaw=nan", to_neutral_s=0.1),
    ]
    cases = parse_output(out)
    assert [c.name for c in cases] == ["outage_1s/idle", "state_field/ATTITUDE.yaw=nan"]
    assert cases[0].figures == {"test": T, "a": 2}
    assert cases[1].group == "state_field" and cases[1].test == T


def test_junit_outcomes_by_node_id() -> None:
    xml = """<testsuites><testsuite>
      <testcase classname="tests.integration.test_faults" name="test_bad[x]"/>
      <testcase classname="tests.integration.test_faults" name="test_f"><failure/></testcase>
      <testcase classname="tests.integration.test_faults" name="test_e"><error/></testcase>
      <testcase classname="tests.unit.test_a" name="test_x">
        <skipped type="pytest.xfail" message="known"/></testcase>
      <testcase classname="tests.unit.test_a" name="test_s">
        <skipped type="pytest.skip" message="no tool"/></testcase>
    </testsuite></testsuites>"""
    assert parse_junit(xml) == {
        T: "passed",
        "tests/integration/test_faults.py::test_f": "failed",
        "tests/integration/test_faults.py::test_e": "failed",
        "tests/unit/test_a.py::test_x": "xfailed",
        "tests/unit/test_a.py::test_s": "skipped",
    }


def _state(name: str, to_neutral_s: float, rejected: int = 5) -> Case:
    figures = {"test": T, "to_neutral_s": to_neutral_s, "rejected": rejected, "tampered": 5}
    return Case(f"state_field/{name}", figures)


def test_a_group_is_one_row_with_the_range_of_its_figures() -> None:
    cases = [_state("a", 0.6), _state("b", 0.02), _state("c", 0.31)]
    table = render_table(cases, {T: "passed", CHECK: "passed"}).splitlines()
    assert table[:2] == ["| case | required | measured | result |", "|---|---|---|---|"]
    assert len(table) == 2 + len(GROUPS)
    cells = [c.strip() for c in table[2].strip("|").split("|")]
    assert cells[0] == "bad state values"
    assert cells[2] == "3 cases; rejected = injected in all; neutral after 0.02-0.6 s"
    assert cells[3] == "passed"


def test_a_case_not_all_rejected_and_a_missing_outcome_show() -> None:
    table = render_table([_state("a", 0.1), _state("b", 0.1, rejected=4)], {})
    assert "rejected = injected in not all; neutral after 0.1 s" in table
    assert table.splitlines()[2].endswith("| not run |")


def test_a_known_case_without_figures_keeps_its_row_with_its_result() -> None:
    failed = {c: "failed" for c in GROUPS["loss10_udp"].checks}
    rows = render_table([_state("a", 0.1)], failed).splitlines()
    title = GROUPS["loss10_udp"].title
    assert [r for r in rows if r.startswith(f"| {title} |")] == [
        f"| {title} | {GROUPS['loss10_udp'].requirement} | no figures reported | failed |"
    ]


def test_an_unknown_group_is_rendered_from_its_figures() -> None:
    table = render_table([Case("new_case", {"test": T, "n": 3, "ok": True})], {T: "failed"})
    assert table.splitlines()[2] == "| new_case |  | new_case: n=3, ok=true | not checked |"


def test_the_result_is_that_of_the_tests_checking_the_rule() -> None:
    """Not the outcome of the test that reported the figures: a reporter that passed while
    the rule's check failed, was a strict xfail or did not run does not read passed."""
    g = Group("t", "rule", lambda cs: "", ("tests/a.py::test_rule", "tests/a.py::test_other"))
    both = {"tests/a.py::test_rule[x]": "passed", "tests/a.py::test_rule[y]": "passed"}
    assert result(g, {**both, "tests/a.py::test_other": "passed"}) == "passed"
    assert result(g, {**both, "tests/a.py::test_other": "failed"}) == "failed"
    assert result(g, {**both, "tests/a.py::test_other": "xfailed"}) == "open defect"
    assert result(g, {**both, "tests/a.py::test_other": "skipped"}) == "not run"
    assert result(g, both) == "not run"
    assert result(g, {"tests/a.py::test_rule_other": "passed"}) == "not run"
    assert result(Group("t", "rule", lambda cs: ""), {T: "passed"}) == "not checked"


def test_the_page_section_is_replaced_between_its_markers_only(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`--from-output` writes the stamp and the table between the page's markers only."""
    page = tmp_path / "faults.md"
    page.write_text(f"# R\nbefore\n{BEGIN}\nold table\n{END}\nafter\n")
    output, junit = tmp_path / "out.txt", tmp_path / "junit.xml"
    output.write_text(line("state_field/x", rejected=1, tampered=1, to_neutral_s=0.5) + "\n")
    junit.write_text('<testsuite><testcase classname="tests.integration.test_faults" '
                     'name="test_bad[x]"/></testsuite>')  # fmt: skip
    monkeypatch.setattr(fault_table, "PAGE", page)
    assert fault_table.main(["--from-output", str(output), "--junit", str(junit)]) == 0
    head, table_and_tail = page.read_text().split(f"{BEGIN}\n")
    assert head == "# R\nbefore\n"
    stamp, table = table_and_tail.split(f"\n{END}\n")[0].split("\n\n")
    assert stamp.startswith("Rendered by `python -m tests.fault_table --from-output`")
    assert table.splitlines()[0] == "| case | required | measured | result |"
    assert "| 1 cases; rejected = injected in all; neutral after 0.5 s | not run |" in table
    assert table_and_tail.endswith(f"{END}\nafter\n")
    page.write_text("# R\nno markers\n")
    with pytest.raises(ValueError, match=f"{page}: no <!-- fault-table begin"):
        fault_table.main(["--from-output", str(output), "--junit", str(junit)])
