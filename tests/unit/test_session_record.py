"""The record of ArduSub's output functions (`rov_companion.mavlink.session_record`): what the
set-up saves before it changes a SERVOn_FUNCTION, and how a damaged record is refused."""

from __future__ import annotations

from pathlib import Path

import pytest

from rov_companion.mavlink.session_record import (
    OutputsRecord,
    RestoreError,
    read_record,
    write_record,
)
from rov_companion.mavlink.session_types import EventKind
from tests.unit.test_session import FakeArduSub, Harness, _config


def test_the_set_up_reports_the_functions_it_changes_before_it_writes_them() -> None:
    ardusub = FakeArduSub()
    ardusub.params["SERVO1_FUNCTION"] = 33.0
    ardusub.params["SERVO3_FUNCTION"] = 35.0
    h = Harness(_config(set_params=True, allow_reboot=True), ardusub)
    h.run(5.0)
    assert h.session.originals == {"SERVO1_FUNCTION": 33, "SERVO3_FUNCTION": 35}
    kinds = h.kinds()
    assert kinds.count(EventKind.ORIGINALS) == 1
    # Before the first PARAM_SET: the event comes in the same output, ahead of the writes.
    assert ardusub.params["SERVO1_FUNCTION"] == 61.0


def test_nothing_is_recorded_when_passthrough_is_already_set() -> None:
    h = Harness(_config(set_params=True, allow_reboot=True), FakeArduSub())
    h.run(3.0)
    assert h.session.ready and h.session.originals == {}
    assert EventKind.ORIGINALS not in h.kinds()


def test_a_record_reads_back_what_was_written(tmp_path: Path) -> None:
    path = tmp_path / "r.json"
    record = OutputsRecord((1, 1), {"SERVO1_FUNCTION": 33, "SERVO2_FUNCTION": 34})
    write_record(path, record)
    assert read_record(path) == record
    assert not (tmp_path / "r.json.tmp").exists()


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("{", "not JSON"),
        ('{"functions": {"SERVO1_FUNCTION": 33}}', "autopilot"),
        ('{"autopilot": [1, 1], "functions": {"RC_OVERRIDE_TIME": 3}}', "no SERVOn_FUNCTION"),
        ('{"autopilot": [1, 1], "functions": {"SERVO1_FUNCTION": -1}}', "no SERVOn_FUNCTION"),
        ('{"autopilot": [1, 1], "functions": {}}', "no functions"),
    ],
)
def test_a_damaged_record_is_refused_with_the_reason(tmp_path: Path, text: str, why: str) -> None:
    path = tmp_path / "r.json"
    path.write_text(text)
    with pytest.raises(RestoreError, match=why):
        read_record(path)


def test_a_missing_record_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(RestoreError, match=r"nothing\.json"):
        read_record(tmp_path / "nothing.json")


def test_the_core_hands_the_record_to_its_shell_with_the_writes() -> None:
    from tests.unit.test_service_core import Loop, service_config

    records = []

    class Recording(Loop):
        def take(self, out):  # type: ignore[no-untyped-def]
            if out.record is not None:
                kinds = [s.msg.get_type() for s in out.sends]
                records.append((out.record, kinds))
            return super().take(out)

    ardusub = FakeArduSub()
    ardusub.params["SERVO2_FUNCTION"] = 34.0
    loop = Recording(
        service_config(setup={"set_params": True, "allow_reboot": True}), None, ardusub
    )
    loop.run(3.0)
    ((record, kinds),) = records
    assert record == OutputsRecord((1, 1), {"SERVO2_FUNCTION": 34})
    assert "PARAM_SET" in kinds  # the shell writes the record before it sends these
