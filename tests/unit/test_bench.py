"""`rov-companion bench` as a process, with and without Clarabel (not in the base install)."""

from __future__ import annotations

import json
import subprocess
import sys

from rov_companion.lab.bench import CLARABEL_MISSING

# The CLI in a process where `import clarabel` fails, as on the base install.
WITHOUT_CLARABEL = (
    "import sys; sys.modules['clarabel'] = None; from rov_companion.cli import main; "
    "sys.exit(main(sys.argv[1:]))"
)


# OSQP's one unsuccessful solve: the foreign-world flight's step 7 (just after the start, far
# from the path), "solved inaccurate" at its 4000 iterations; DAQP solves it (Clarabel agrees).
FALLBACKS = {("foreign-world flight", "osqp"): 1}


def _bench(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", code, "bench", "--steps", "40"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_bench_without_clarabel_says_what_to_install_in_one_line_and_runs_the_rest() -> None:
    result = _bench(WITHOUT_CLARABEL)
    assert result.returncode == 0, result.stderr
    assert result.stderr == CLARABEL_MISSING + "\n"
    assert "pip install clarabel" in result.stderr
    report = json.loads(result.stdout)
    assert report["clarabel"] == "not installed: comparisons skipped"
    assert [s["steps"] for s in report["scenarios"]] == [40, 40, 1200, 600]
    for scenario in report["scenarios"]:
        for solver in ("daqp", "osqp"):
            expected = FALLBACKS.get((scenario["scenario"], solver), 0)
            assert scenario["solvers"][solver]["fallback_steps"] == expected
            assert "first_input_vs_clarabel_max_n" not in scenario["solvers"][solver]
    # SLSQP against DAQP instead: the same QPs, so close costs (SLSQP's own tolerance).
    assert report["slsqp"]["qp_sample_size"] == 2
    assert report["slsqp"]["rel_cost_vs_daqp_max"] < 0.05


def test_bench_with_clarabel_compares_with_it() -> None:
    result = _bench("import sys; from rov_companion.cli import main; sys.exit(main(sys.argv[1:]))")
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    report = json.loads(result.stdout)
    for scenario in report["scenarios"]:
        assert scenario["solvers"]["daqp"]["first_input_vs_clarabel_max_n"] < 1e-6
