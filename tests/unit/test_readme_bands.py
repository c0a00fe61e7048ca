"""Bands that are checked (tests/readme_bands.py): a test of the test. A registered band is
compared with the bound its holder test asserts; editing either one alone fails the check."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import pytest

from tests.readme_bands import Band, asserted_bounds, band_problems
from tests.readme_figures import REPO, check, held, problems, read_readme
from tests.readme_registry import FIGURES

TEST_FILE = """
LIMIT_S = 10.0


def _every_100_ms(periods):
    assert periods["on_time"] >= 0.99


def test_flight():
    m = fly()
    assert m["pos_err_rms_m"] <= 0.8e-3
    assert 42e-3 <= m["mpc_rms_m"] <= 56e-3
    assert m["stopped_at_s"] < LIMIT_S
    _every_100_ms(m)
"""
HOLDER = "tests/test_x.py::test_flight"


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_x.py").write_text(TEST_FILE)
    return tmp_path


def _problems(repo: Path, figure: str, band: Band) -> list[str]:
    return band_problems(f"x {{{figure}}}", HOLDER, (band,), [figure], repo)


def test_the_asserted_bounds_are_read_from_the_test_and_its_helpers(repo: Path) -> None:
    assert asserted_bounds(repo, HOLDER, "m['pos_err_rms_m']") == [(None, 0.8e-3)]
    assert asserted_bounds(repo, HOLDER, 'm["mpc_rms_m"]') == [(42e-3, None), (None, 56e-3)]
    assert asserted_bounds(repo, HOLDER, "m['stopped_at_s']") == [(None, 10.0)]  # a constant
    assert asserted_bounds(repo, HOLDER, "periods['on_time']") == [(0.99, None)]  # a helper


def test_a_band_that_is_the_tests_bound_passes(repo: Path) -> None:
    assert _problems(repo, "0.55", Band("<= 0.8", "m['pos_err_rms_m']", scale=1e3)) == []
    assert _problems(repo, "48.9", Band("42-56", "m['mpc_rms_m']", scale=1e3)) == []


def test_a_band_edited_to_differ_from_its_tests_bound_fails(repo: Path) -> None:
    errors = _problems(repo, "0.55", Band("<= 1.0", "m['pos_err_rms_m']", scale=1e3))
    assert len(errors) == 1 and "is not the bound" in errors[0] and "0.8" in errors[0]
    # ... and so does the test's bound edited without the band.
    test = repo / "tests" / "test_x.py"
    test.write_text(TEST_FILE.replace("<= 0.8e-3", "<= 1.2e-3"))
    errors = _problems(repo, "0.55", Band("<= 0.8", "m['pos_err_rms_m']", scale=1e3))
    assert len(errors) == 1 and "is not the bound" in errors[0]


def test_a_figure_outside_its_band_fails(repo: Path) -> None:
    errors = _problems(repo, "0.95", Band("<= 0.8", "m['pos_err_rms_m']", scale=1e3))
    assert errors and "outside its band" in errors[0]


def test_a_band_more_than_twice_the_figure_needs_a_reason(repo: Path) -> None:
    loose = Band("< 10", "m['stopped_at_s']")
    errors = _problems(repo, "3.2", loose)
    assert errors and "more than 2x wider" in errors[0]
    reasoned = Band("< 10", "m['stopped_at_s']", reason="the guard's windows")
    assert _problems(repo, "3.2", reasoned) == []


def test_a_subject_the_test_does_not_assert_fails(repo: Path) -> None:
    errors = _problems(repo, "1", Band("<= 1", "m['gone']"))
    assert errors and "asserts nothing" in errors[0]


def test_the_claims_check_reports_a_bad_band(repo: Path) -> None:
    readme = read_readme("RMS 0.55 mm.")
    fig = held("RMS {0.55} mm.", HOLDER, (Band("<= 0.9", "m['pos_err_rms_m']", scale=1e3),))
    result = check(readme, [fig], repo)
    assert any("is not the bound" in p for p in problems(result, readme))


def test_a_target_constant_the_test_uses_is_an_upper_bound(repo: Path) -> None:
    test = repo / "tests" / "test_x.py"
    test.write_text(
        TEST_FILE
        + "\nTARGETS = {'p50_ms': 2.0}\n\n\ndef _meets(r):\n"
        + "    return r['p50'] <= TARGETS['p50_ms']\n"
        + "\n\ndef test_timed():\n    assert _meets(run())\n"
    )
    timed = "tests/test_x.py::test_timed"
    assert asserted_bounds(repo, timed, "TARGETS['p50_ms']") == [(2.0, 2.0)]
    # A constant the holder does not use bounds nothing.
    assert asserted_bounds(repo, HOLDER, "TARGETS['p50_ms']") == []
    band = Band("<= 2", "TARGETS['p50_ms']", reason="a target for a loaded machine")
    assert band_problems("x {0.56}", timed, (band,), ["0.56"], repo) == []
    errors = band_problems("x {0.56}", timed, (Band("<= 3", "TARGETS['p50_ms']", reason="r"),),
                           ["0.56"], repo)  # fmt: skip
    assert errors and "is not the bound" in errors[0]


def test_an_expected_value_and_an_approx_are_read(repo: Path) -> None:
    test = repo / "tests" / "test_x.py"
    test.write_text(
        "import pytest\n\n\ndef test_regression():\n"
        "    figures = {'dobmpc': (0.56, 1.77)}\n"
        "    assert rms() == pytest.approx(figures['dobmpc'][0], rel=0.1)\n"
        "    assert mean() == pytest.approx(-1.29, rel=0.1)\n"
        "    assert ok() and wall() <= 4.0\n"
        "    assert (blue['mass_kg'], blue['inertia_z_kg_m2']) == (13.5, 0.37)\n"
        "    assert s.window == (30.0, 120.0)\n"
        "    assert [o.rc for o in outputs] == [11, 12, 14, 13]\n"
    )
    holder = "tests/test_x.py::test_regression"
    assert asserted_bounds(repo, holder, "figures['dobmpc'][1]") == [(1.77, 1.77)]
    assert asserted_bounds(repo, holder, "mean()") == [(-1.29, -1.29)]
    assert asserted_bounds(repo, holder, "wall()") == [(None, 4.0)]  # a part of an `and`
    assert asserted_bounds(repo, holder, "blue['inertia_z_kg_m2']") == [(0.37, 0.37)]
    assert asserted_bounds(repo, holder, "s.window[1]") == [(120.0, 120.0)]
    assert asserted_bounds(repo, holder, "[o.rc for o in outputs][2]") == [(14.0, 14.0)]
    ok = Band("= 1.77", "figures['dobmpc'][1]")
    assert band_problems("x {1.77}", holder, (ok,), ["1.77"], repo) == []
    stale = Band("= 1.8", "figures['dobmpc'][1]")
    assert band_problems("x {1.8}", holder, (stale,), ["1.8"], repo)


KINDS_FILE = """
import math

import pytest

PERIOD_MS = 100
LIMIT_MS = 2 * PERIOD_MS
FROM_S, TO_S = 10.0, 20.0
ITERATIONS = {"paper": ((23, 27), (30, 40))}


def _counts(r, p50):
    assert p50[0] <= r["p50"] <= p50[1]


def test_kinds():
    stale_periods = 5
    amp, w = 0.2, 0.1
    fly(delay_s=0.05, jitter_s=0.02)
    assert released - held <= 2 * PERIOD_MS
    assert lost <= stale_periods * PERIOD_MS
    assert mpc["rms"] >= max(5 * dob["rms"], 0.12)
    assert abs(across) < 0.3 * along
    assert d_v <= 1e-5 * -truth.Y_vv * speed
    assert daqp == pytest.approx(osqp, abs=1e-6)
    assert rms_mm == pytest.approx(0.56, rel=0.1)
    assert s.eta0 == pytest.approx((0.2, -0.5, math.radians(10.0)))
    assert light["I"] == pytest.approx(0.13 * paper["I"])
    assert any(r["over"] >= 10.0 for r in runs)
    assert all(round(y, 1) == 1.1 for y in yaw_deg)
    assert s.dt_s == mpc.dt_s == 0.1
    assert SLOW == {"est": {"age_ms": 1000}}
    assert error > 0.3 or residual_m > 3e-3
    _counts(run(), ITERATIONS["paper"][0])
"""
KINDS = "tests/test_x.py::test_kinds"
# subject, the test's (low, high) bounds of it, and a band of a figure that is that bound
READ = [
    ("released - held", [(None, 200.0)], Band("<= 200", "released - held")),
    ("lost", [(None, 500.0)], Band("<= 0.5", "lost", scale=1e-3)),
    ("mpc['rms']", [(0.12, None)], Band(">= 120", "mpc['rms']", scale=1e3)),
    ("mpc['rms'] / dob['rms']", [(5.0, None)], Band(">= 5", "mpc['rms'] / dob['rms']")),
    ("abs(across) / along", [(None, 0.3)], Band("< 0.3", "abs(across) / along")),
    ("d_v / (-truth.Y_vv * speed)", [(None, 1e-5)], Band("<= 1e-5", "d_v / (-truth.Y_vv * speed)")),
    ("abs(daqp - osqp)", [(None, 1e-6)], Band("<= 1e-6", "abs(daqp - osqp)")),
    ("abs(rms_mm / 0.56 - 1)", [(None, 0.1)], Band("<= 10", "abs(rms_mm / 0.56 - 1)", 100.0)),
    ("s.eta0[2]", [(math.radians(10.0),) * 2], Band("= 10", "s.eta0[2]", 180.0 / math.pi)),
    ("light['I'] / paper['I']", [(0.13, 0.13)], Band("= 0.13", "light['I'] / paper['I']")),
    ("r['over']", [(10.0, None)], Band(">= 10", "r['over']")),
    ("round(y, 1)", [(1.1, 1.1)], Band("= 1.1", "round(y, 1)")),
    ("s.dt_s", [(0.1, 0.1)], Band("= 100", "s.dt_s", 1e3)),
    ("SLOW['est']['age_ms']", [(1000.0, 1000.0)], Band("= 1000", "SLOW['est']['age_ms']")),
    ("ITERATIONS['paper'][0]", [(23.0, 27.0)], Band("23-27", "ITERATIONS['paper'][0]")),
    ("delay_s=", [(0.05, 0.05)], Band("= 50", "delay_s=", 1e3)),
    ("amp * w", [(0.02, 0.02)], Band("= 0.02", "amp * w")),
    ("LIMIT_MS", [(200.0, 200.0)], Band("= 200", "LIMIT_MS")),
    ("TO_S - FROM_S", [(10.0, 10.0)], Band("= 10", "TO_S - FROM_S")),
]  # fmt: skip


@pytest.fixture
def kinds(tmp_path: Path) -> Path:
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_x.py").write_text(KINDS_FILE)
    return tmp_path


@pytest.mark.parametrize(("subject", "bounds", "band"), READ, ids=[r[0] for r in READ])
def test_each_kind_of_bound_is_read_and_a_band_edited_from_it_fails(
    kinds: Path, subject: str, bounds: list[tuple[float | None, float | None]], band: Band
) -> None:
    got = asserted_bounds(kinds, KINDS, subject)
    assert len(got) == len(bounds)
    for (lo, hi), (want_lo, want_hi) in zip(got, bounds, strict=True):
        assert (lo is None) == (want_lo is None) and (hi is None) == (want_hi is None)
        assert lo is None or lo == pytest.approx(want_lo)
        assert hi is None or hi == pytest.approx(want_hi)
    lo, hi = band.limits()
    figure = f"{(hi if hi is not None else lo):g}"
    assert band_problems(f"x {{{figure}}}", KINDS, (band,), [figure], kinds) == []
    edited = _scaled(band, 1.5)
    errors = band_problems(f"x {{{figure}}}", KINDS, (edited,), [figure], kinds)
    assert errors and "is not the bound" in errors[0], edited


def test_an_or_is_read_only_for_its_thresholds(kinds: Path) -> None:
    """One side of an `or` holds no figure on its own: read only for a Band marked `either`."""
    assert asserted_bounds(kinds, KINDS, "error") == []
    assert asserted_bounds(kinds, KINDS, "error", either=True) == [(0.3, None)]
    threshold = Band("> 30", "error", 100.0, either=True)
    assert band_problems("x {30}", KINDS, (threshold,), ["30"], kinds) == []
    unmarked = Band("> 30", "error", 100.0)
    assert "asserts nothing" in band_problems("x {30}", KINDS, (unmarked,), ["30"], kinds)[0]


def test_a_setting_the_test_does_not_name_or_a_bare_number_bounds_nothing(kinds: Path) -> None:
    assert asserted_bounds(kinds, KINDS, "speed_s=") == []
    assert asserted_bounds(kinds, KINDS, "2 * 3") == []  # no name of the test's


def _edited(v: float, factor: float) -> float:
    return v * factor if v else 1.0  # 0 scaled stays 0


def _scaled(band: Band, factor: float) -> Band:
    lo, hi = band.limits()
    if lo is not None and hi is not None and lo != hi:
        return dataclasses.replace(band, stated=f"{_edited(lo, factor):g}-{_edited(hi, factor):g}")
    op = band.stated.split()[0]
    v = hi if hi is not None else lo
    assert v is not None
    return dataclasses.replace(band, stated=f"{op} {_edited(v, factor):g}")


def test_every_checked_band_of_the_registry_fails_when_edited_alone() -> None:
    """The test of the test on the real registry: each Band, its stated bound scaled by 1.5
    while its test stays as it is, is reported (and unedited, none is). `band_problems` is
    what the claims check runs on each registered text."""
    edited = 0
    for fig in FIGURES:
        if isinstance(fig.band, str):
            continue
        figures = re.findall(r"\{([^{}]*)\}", fig.text)
        assert band_problems(fig.text, fig.holder, fig.band, figures, REPO) == [], fig.text
        for j, band in enumerate(fig.band):
            if not isinstance(band, Band):
                continue
            bands = (*fig.band[:j], _scaled(band, 1.5), *fig.band[j + 1 :])
            errors = band_problems(fig.text, fig.holder, bands, figures, REPO)
            assert errors, f"{band.stated} scaled in {fig.text!r} was not seen"
            edited += 1
    assert edited >= 460


def _outside(band: Band) -> str:
    """A figure outside the band: above its upper end, or below its lower end."""
    lo, hi = band.limits()
    if hi is not None:
        return f"{hi * 1.5 + 1.0:g}" if hi >= 0 else f"{hi / 1.5 + 1.0:g}"
    assert lo is not None
    return f"{lo / 1.5 - 1.0:g}" if lo >= 0 else f"{lo * 1.5 - 1.0:g}"


def test_every_figure_of_the_registry_edited_outside_its_band_fails() -> None:
    """The other half of one source: a figure of the documents edited alone (its band and its
    test as they are) to a value outside its band is reported."""
    edited = 0
    for fig in FIGURES:
        if isinstance(fig.band, str):
            continue
        figures = re.findall(r"\{([^{}]*)\}", fig.text)
        for j, band in enumerate(fig.band):
            if not isinstance(band, Band):
                continue
            moved = [*figures[:j], _outside(band), *figures[j + 1 :]]
            errors = band_problems(fig.text, fig.holder, fig.band, moved, REPO)
            assert any("outside its band" in e for e in errors), (fig.text, band.stated, moved[j])
            edited += 1
    assert edited >= 460
