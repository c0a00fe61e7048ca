"""How the suite shares the machine on two workers (pytest-xdist: `pytest -n 2 --dist
loadgroup`, the README's test command).

The integration tests that bound a time or a rate they measure (latency, delays, reboot
times, the loop's period, an upload's duration, stream rates, a fit of a flight that the
machine's load changes) are one group: they run one at a time, on one worker, while the
other worker takes the rest, one module at a time (so a module's fixtures are built once):
the unit tests, CPU-bound flights in process, and the integration tests that bound no time
of their own. Without xdist the markers do nothing. `UNDER_LOAD` names the timed modules shown
to hold beside CPU-bound processes; `python tests/conftest.py` prints the paths of those that
.ci/run runs once more beside `stress-ng --cpu 2` (`CI_UNDER_LOAD`, what fits its time limit).
"""

from __future__ import annotations

import pytest

TIMED = frozenset(
    {
        "test_benchmarks",
        "test_blueos_command",
        "test_check_cli",
        "test_faults",
        "test_guard",
        "test_identify_daemon",
        "test_lockstep_load",
        "test_navigation_flights",
        "test_power_on",
        "test_relay",
        "test_service_e2e",
        "test_service_safety",
        "test_sitl_mavproxy",
        "test_sitl_protocol",
        "test_upload",
        "test_web",
    }
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        module = item.nodeid.split("::", 1)[0]
        timed = module.startswith("tests/integration/") and (
            module.rsplit("/", 1)[-1].removesuffix(".py") in TIMED
        )
        item.add_marker(pytest.mark.xdist_group("timed" if timed else module))


# Of the timed group, the modules that passed beside stress-ng --cpu 2 once their bounds were
# made to hold under load: the lockstep flights fly the same to the last bit at any load; the
# others bound no time that load moves, or bound it with an argued margin, or print the
# machine's figure. In the whole suite's run beside stress-ng --cpu 2 (docs/development.md)
# every timed module passed.
UNDER_LOAD = TIMED
# What .ci/run reruns beside stress-ng --cpu 2 after the suite, within CI's time limit (about
# 3 min at that load): the lockstep flight beside its own burners, the power-on set-up, and the
# timed modules of the relay, the upload, the benchmark and MAVProxy. The other UNDER_LOAD
# modules (test_faults about 4 min, test_navigation_flights about 2 min, test_service_safety
# about 5 min, test_web and test_sitl_protocol about 1 min each beside stress-ng) passed there
# too but do not fit beside the suite in CI's 25 minutes.
CI_UNDER_LOAD = frozenset(
    {
        "test_benchmarks",
        "test_lockstep_load",
        "test_power_on",
        "test_relay",
        "test_sitl_mavproxy",
        "test_upload",
    }
)
assert CI_UNDER_LOAD <= UNDER_LOAD


def under_load_paths(names: frozenset[str] = CI_UNDER_LOAD) -> list[str]:
    """The modules `names` (by default what CI reruns under load), as paths from the root."""
    return [f"tests/integration/{name}.py" for name in sorted(names)]


if __name__ == "__main__":
    print(" ".join(under_load_paths()))
