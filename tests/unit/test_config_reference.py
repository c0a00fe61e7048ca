"""The generated configuration reference (tests/config_reference.py): the committed page is
what the command writes, and every key has a description."""

from __future__ import annotations

from dataclasses import dataclass

from tests.config_reference import BEGIN, END, FILES, PAGE, field_docs, keys, render

# Owners whose keys have no attribute docstring yet, named so that the list can only shrink:
# a key of any other dataclass without a description fails, and so does an entry here whose
# keys are all described (remove it then). Empty: every key is described.
NOT_YET_DESCRIBED: frozenset[str] = frozenset()
# The daemon's own file is complete: none of its dataclasses may appear above.
COMPLETE_MODULE = "rov_companion/daemon/config.py"


def test_the_committed_page_is_what_the_command_writes() -> None:
    page = PAGE.read_text()
    assert BEGIN in page and END in page
    section = page.split(BEGIN, 1)[1].split(END, 1)[0]
    assert section.strip() == render().strip(), "run: python -m tests.config_reference"


def test_every_key_has_a_description() -> None:
    all_keys = [k for _, root, _ in FILES for k in keys(root)]
    undescribed = [k for k in all_keys if not k.doc]
    unexpected = [f"{k.path} ({k.owner})" for k in undescribed if k.owner not in NOT_YET_DESCRIBED]
    assert unexpected == [], "give each field an attribute docstring"
    still_listed = {k.owner for k in undescribed}
    assert NOT_YET_DESCRIBED <= still_listed, NOT_YET_DESCRIBED - still_listed


def test_the_service_files_own_keys_are_all_described() -> None:
    service_owned = [
        k for _, root, module in FILES for k in keys(root) if module == COMPLETE_MODULE
    ]
    from rov_companion.daemon import config

    own = {
        name
        for name, obj in vars(config).items()
        if isinstance(obj, type) and obj.__module__ == config.__name__
    }
    mine = [k for k in service_owned if k.owner in own]
    assert len(mine) >= 70
    assert [k.path for k in mine if not k.doc] == []


def test_attribute_docstrings_are_read_and_a_missing_one_is_seen() -> None:
    @dataclass(frozen=True)
    class Example:
        described: float = 1.0
        """What it does [m]."""
        bare: int = 2

    assert field_docs(Example) == {"described": "What it does [m]."}
    got = {k.path: (k.type, k.default, k.doc) for k in keys(Example)}
    assert got == {"described": ("float", "1", "What it does [m]."), "bare": ("int", "2", "")}
