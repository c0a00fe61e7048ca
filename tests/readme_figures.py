"""Every number in README.md and the documentation pages (docs/**/*.md), and what holds it.

A number in the prose or tables of README.md or of a page under docs/ is one of:
- held by a test: the test asserts the figure within a band close to it (a measured figure
  claimed as 0.55 mm is held to <= 0.8 mm; a configuration fact is read from the shipped
  configuration and compared exactly); or
- in a generated section: between ``<!-- NAME begin -->`` and ``<!-- NAME end -->``, written
  by a command of the project from a run (`GENERATED` names the command); or
- not a quantity: an equation or figure number of the paper, an identifier, a version, a
  protocol constant (`name`, with the reason).

Numbers inside code (fenced blocks and backtick spans), link targets and HTML comments are
not figures. The registry `FIGURES` has one line per figure (or per group of figures with one
holder): the README's text around it, whitespace collapsed, with each figure it registers in
braces, e.g. ``held("position RMS [mm] | {0.55} |", E2E + "test_x", "<= 0.8 mm")``. The text
must occur in one of the documents; every number outside code must be in braces in some
registered text; every holder must name a test that exists; a band given as `Band`s
(tests/readme_bands.py) must be the bound its test asserts and hold its figure.
`python -m tests.readme_figures` lists each figure with its file, line, holder and band and
exits 1 on a figure without a holder; tests/unit/test_readme_figures.py runs the same check in
the suite. `python -m tests.readme_figures --bands` counts the figures by kind of band
(checked, in words, printed) and lists those whose band is still in words.
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from tests.readme_bands import Band, band_problems, parse_source

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = REPO / "docs"


def documents(repo: Path = REPO) -> list[Path]:
    """README.md and every page of the documentation site."""
    return [repo / "README.md", *sorted((repo / "docs").rglob("*.md"))]


NOT_A_FIGURE = "not a figure"

# Generated sections: marker name -> the command that writes it (and the test that checks
# that it is what the command writes, where there is one).
GENERATED: dict[str, str] = {
    "fault-table": "python -m tests.fault_table (tests/unit/test_fault_table.py)",
    "navigation-flights": "python -m tests.navigation_flights --write "
    "(its figures held by tests/integration/test_navigation_flights.py)",
    "latency-flights": "python -m tests.latency_flights --write (its figures held by"
    " tests/integration/test_latency_flights.py)",
    "identify-worlds": "python -m tests.identify_worlds --write (a run of sim --identify per"
    " foreign world; on docs/results/identification.md)",
    "commission-worlds": "python -m tests.commission_worlds --write (a run of sim --commission"
    " per foreign world; the README's short table)",
    "commission-worlds-detail": "python -m tests.commission_worlds --write (the same runs; on"
    " docs/results/identification.md)",
    "config-reference": "python -m tests.config_reference "
    "(tests/unit/test_config_reference.py::test_the_committed_page_is_what_the_command_writes)",
    "sweep-envelope": "rov-companion sweep configs/sweeps/envelope.yaml "
    "--out configs/sweeps/results/envelope --markdown "
    "(tests/unit/test_readme_claims.py::test_envelope_section_is_the_sweeps_table)",
    "sweep-mismatch": "rov-companion sweep configs/sweeps/mismatch.yaml "
    "--out configs/sweeps/results/mismatch --markdown "
    "(tests/unit/test_readme_claims.py::test_sweep_sections_are_the_sweeps_tables)",
    "sweep-navigation": "rov-companion sweep configs/sweeps/navigation.yaml "
    "--out configs/sweeps/results/navigation --markdown "
    "(tests/unit/test_readme_claims.py::test_sweep_sections_are_the_sweeps_tables)",
    "sweep-navigation-parts": "rov-companion sweep configs/sweeps/navigation_parts.yaml "
    "--out configs/sweeps/results/navigation_parts --markdown "
    "(tests/unit/test_readme_claims.py::test_sweep_sections_are_the_sweeps_tables)",
}

# A number: digits, with decimals, thousands groups (10,000), a dotted address (127.0.0.1)
# or an exponent; not part of a word (SERVO1, T200, x86_64) nor the tail of a decimal.
_NUMBER = re.compile(r"(?<![\w])(?<!\d\.)\d+(?:\.\d+|,\d{3}(?!\d))*(?:e-?\d+)?")
_MARKER = re.compile(r"^<!-- (\S+) (begin|end) -->$", flags=re.M)


@dataclass(frozen=True)
class Figure:
    """README `text` (figures in braces), the test that holds them, and the band it asserts
    (or, for `NOT_A_FIGURE`, why the number is not a quantity)."""

    text: str
    holder: str
    band: str | tuple[Band | str | None, ...]

    @property
    def plain(self) -> str:
        return _collapse(self.text.replace("{", "").replace("}", ""))

    def spans(self) -> list[tuple[int, int]]:
        """Offsets of the braced figures within `plain`."""
        out, pos, plain = [], 0, ""
        for part in re.split(r"(\{[^{}]*\})", self.text):
            if part.startswith("{") and part.endswith("}"):
                out.append((pos, pos + len(part) - 2))
                plain += part[1:-1]
            else:
                plain += part
            pos = len(plain)
        if _collapse(plain) != plain:
            raise ValueError(f"registered text must have single spaces: {self.text!r}")
        return out


def held(text: str, holder: str, band: str | tuple[Band | str | None, ...]) -> Figure:
    """`band`: the test's band in words, or one entry per braced figure: a `Band`, checked
    against the bound the test asserts; a string (the band in words, not checked); None (not
    a measured figure, e.g. a count the band of another entry names)."""
    return Figure(text, holder, band)


def name(text: str, why: str) -> Figure:
    return Figure(text, NOT_A_FIGURE, why)


@dataclass(frozen=True)
class Number:
    value: str
    line: int
    start: int  # offset in the collapsed text


@dataclass(frozen=True)
class Readme:
    """The README with whitespace collapsed, the line of each character, and its numbers."""

    text: str
    lines: tuple[int, ...]
    numbers: tuple[Number, ...]
    markers: tuple[str, ...]

    def context(self, start: int, width: int = 40) -> str:
        return self.text[max(0, start - width) : start + width]


def _collapse(text: str) -> str:
    return re.sub(r"\s+", " ", text).strip()


def _masked(raw: str) -> tuple[list[bool], list[str]]:
    """Which characters can hold a figure (not code, link target, comment or generated)."""
    countable = [True] * len(raw)

    def mask(a: int, b: int) -> None:
        countable[a:b] = [False] * (b - a)

    markers: list[str] = []
    open_at: dict[str, int] = {}
    for m in _MARKER.finditer(raw):
        if m.group(2) == "begin":
            open_at[m.group(1)] = m.start()
            markers.append(m.group(1))
        elif m.group(1) in open_at:
            mask(open_at.pop(m.group(1)), m.end())
    for pattern in (r"```.*?```", r"<!--.*?-->", r"\]\([^)]*\)"):
        for m in re.finditer(pattern, raw, flags=re.S):
            mask(m.start(), m.end())
    fenced = "".join(c if ok else " " for c, ok in zip(raw, countable, strict=True))
    for m in re.finditer(r"`[^`]+`", fenced):
        mask(m.start(), m.end())
    return countable, markers


def read_readme(raw: str) -> Readme:
    countable, markers = _masked(raw)
    text: list[str] = []
    lines: list[int] = []
    ok: list[bool] = []
    line = 1
    for c, c_ok in zip(raw, countable, strict=True):
        if c.isspace():
            if text and text[-1] != " ":
                text.append(" ")
                lines.append(line)
                ok.append(False)
        else:
            text.append(c)
            lines.append(line)
            ok.append(c_ok)
        line += c == "\n"
    joined = "".join(text)
    numbers = tuple(
        Number(m.group(0), lines[m.start()], m.start())
        for m in _NUMBER.finditer(joined)
        if ok[m.start()]
    )
    return Readme(joined, tuple(lines), numbers, tuple(markers))


@dataclass(frozen=True)
class Check:
    holders: dict[tuple[str, int], list[Figure]]  # (document, number's offset) -> its figures
    unheld: list[tuple[str, Number]]
    not_found: list[Figure]  # registered text in none of the documents
    bad_braces: list[Figure]  # a braced part that is not one of the documents' numbers
    missing_holders: list[Figure]  # a holder test that does not exist
    unknown_sections: list[str]
    bad_bands: list[str] = field(default_factory=list)  # a band that is not its test's bound


Docs = Mapping[str, Readme]


def as_docs(docs: Docs | Readme) -> Docs:
    return {"README.md": docs} if isinstance(docs, Readme) else docs


def check(docs: Docs | Readme, figures: Sequence[Figure], repo: Path = REPO) -> Check:
    docs = as_docs(docs)
    holders: dict[tuple[str, int], list[Figure]] = {}
    found: set[Figure] = set()
    bad: list[Figure] = []
    for path, readme in docs.items():
        starts = {n.start: n for n in readme.numbers}
        for fig in figures:
            for at in [m.start() for m in re.finditer(re.escape(fig.plain), readme.text)]:
                found.add(fig)
                for a, b in fig.spans():
                    n = starts.get(at + a)
                    if n is None or len(n.value) != b - a:
                        bad.append(fig)
                        continue
                    holders.setdefault((path, n.start), []).append(fig)
    unheld = [
        (path, n)
        for path, readme in docs.items()
        for n in readme.numbers
        if (path, n.start) not in holders
    ]
    not_found = [f for f in figures if f not in found]
    missing = [f for f in figures if f.holder != NOT_A_FIGURE and not holder_exists(f.holder, repo)]
    unknown = [m for readme in docs.values() for m in readme.markers if m not in GENERATED]
    bands = [
        e
        for f in figures
        if not isinstance(f.band, str)
        for e in band_problems(f.text, f.holder, f.band, _braced(f), repo)
    ]
    return Check(holders, unheld, not_found, list(dict.fromkeys(bad)), missing, unknown, bands)


def _braced(fig: Figure) -> list[str]:
    return re.findall(r"\{([^{}]*)\}", fig.text)


def holder_exists(holder: str, repo: Path = REPO) -> bool:
    """`tests/x.py::test_name` (a parametrized id's ``[..]`` aside) is a test in that file."""
    path, _, func = holder.partition("::")
    file = repo / path
    if not func or not file.is_file():
        return False
    func = func.split("[", 1)[0]
    tree = parse_source(file.read_text())
    return any(
        isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name == func
        for node in ast.walk(tree)
    )


def problems(result: Check, docs: Docs | Readme) -> list[str]:
    docs = as_docs(docs)
    out = [
        f"{path}:{n.line}: {n.value} has no holder (...{docs[path].context(n.start)}...)"
        for path, n in result.unheld
    ]
    out += [f"registered text in no document: {f.text!r}" for f in result.not_found]
    out += [f"braces not around a number of the documents: {f.text!r}" for f in result.bad_braces]
    out += [f"holder is no test: {f.holder} (for {f.text!r})" for f in result.missing_holders]
    out += [
        f"generated section without a command in GENERATED: {m}" for m in result.unknown_sections
    ]
    out += result.bad_bands
    return out


def listing(docs: Docs, result: Check) -> Iterable[str]:
    for path, readme in docs.items():
        for n in readme.numbers:
            for f in result.holders.get((path, n.start), []):
                yield f"{path}:{n.line}  {n.value:>10}  {f.holder}  [{f.band}]"
        for marker in readme.markers:
            yield f"{path}  section {marker}: generated by {GENERATED.get(marker, '?')}"


def read_documents(repo: Path = REPO) -> dict[str, Readme]:
    return {str(p.relative_to(repo)): read_readme(p.read_text()) for p in documents(repo)}


PRINTED = "printed"  # a band in words that starts so: a figure a command prints, not held


def band_kind(band: Band | str | None) -> str:
    """ "checked" (a `Band`), "printed" (printed by a command or a test, not held), "words" (a
    band stated in words, not checked) or "none" (not a measured figure)."""
    if isinstance(band, Band):
        return "checked"
    if band is None:
        return "none"
    return "printed" if band.startswith(PRINTED) else "words"


def band_summary(figures: Sequence[Figure]) -> tuple[dict[str, int], dict[str, int], list[str]]:
    """Counts of the registered figures by kind of band, of the registry lines by the kinds
    they hold, and the figures whose band is in words (figure, holder, the words)."""
    per_figure = {"checked": 0, "words": 0, "printed": 0, "none": 0}
    per_line = {"checked": 0, "checked and words or printed": 0, "words": 0, "printed": 0}
    in_words: list[str] = []
    for fig in figures:
        if fig.holder == NOT_A_FIGURE:
            continue
        braced = _braced(fig)
        bands = (fig.band,) * len(braced) if isinstance(fig.band, str) else fig.band
        kinds = {band_kind(b) for b in bands}
        for figure, band in zip(braced, bands, strict=False):
            per_figure[band_kind(band)] += 1
            if band_kind(band) == "words":
                in_words.append(f"{figure:>8}  {fig.holder}  [{band}]")
        if "checked" in kinds:
            per_line[
                "checked" if kinds <= {"checked", "none"} else "checked and words or printed"
            ] += 1
        else:
            per_line["words" if "words" in kinds else "printed"] += 1
    return per_figure, per_line, in_words


def main(argv: Sequence[str] | None = None) -> int:
    from tests.readme_registry import FIGURES

    ap = argparse.ArgumentParser(prog="python -m tests.readme_figures", description=__doc__)
    ap.add_argument(
        "--bands",
        action="store_true",
        help="count the registered figures by kind of band (checked, in words, printed) and"
        " list those whose band is in words",
    )
    args = ap.parse_args(argv)
    if args.bands:
        per_figure, per_line, in_words = band_summary(FIGURES)
        print("figures:", ", ".join(f"{k} {v}" for k, v in per_figure.items()))
        print("registry lines:", ", ".join(f"{k} {v}" for k, v in per_line.items()))
        print("bands in words:", *in_words, sep="\n")
        return 0
    docs = read_documents()
    result = check(docs, FIGURES)
    for row in listing(docs, result):
        print(row)
    errors = problems(result, docs)
    for e in errors:
        print(f"error: {e}", file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    raise SystemExit(main())
