"""A state the daemon has no override for is answered with a wait (`loop.lockstep_echo`).

A lockstep simulator ends each state with a NAMED_VALUE_INT "LOCKSTEP" naming it
(`sitl.lockstep` rule 5). The daemon answers every state it steps on with an override named
by a "LOCKSTEP" before it; a state it has no override for (the period's position is lost and
the step waits for the next one) it answers with a "LOCKWAIT" naming it, so the simulator
steps on at once rather than after its wall-clock time-out. Without `loop.lockstep_echo` (a
vehicle) the marker is ignored.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.daemon.core import initial_trajectory
from rov_companion.ground.protocol import Mode
from rov_companion.mavlink.link import MavMessage
from tests.unit.test_service_core import Loop, service_config


class LockstepLoop(Loop):
    """The scripted ArduSub ending each period's state with the simulator's marker."""

    def _vehicle_period(self) -> None:
        super()._vehicle_period()
        if self.ardusub.streaming:
            marker = mav.MAVLink_named_value_int_message(self.ardusub.boot_ms, b"LOCKSTEP", 0)
            self._from_autopilot(self.ardusub.frame(marker))


def lockstep_loop(echo: bool) -> LockstepLoop:
    config = service_config(loop={"lockstep_echo": echo})
    return LockstepLoop(config, initial_trajectory(config))


def named(messages: list[tuple[float, MavMessage]], name: str) -> list[int]:
    """time_boot_ms of each NAMED_VALUE_INT `name` the daemon sent, in order."""
    return [
        int(m.time_boot_ms)
        for _, m in messages
        if m.get_type() == "NAMED_VALUE_INT" and str(m.name).rstrip("\x00") == name
    ]


def test_each_state_is_answered_by_an_override_or_a_wait() -> None:
    loop = lockstep_loop(echo=True)
    loop.tracking(1.0)
    k = loop.periods + 1
    lost = {k + 3, k + 7}
    loop.lose = {("LOCAL_POSITION_NED", n) for n in lost}
    mark, first = len(loop.to_autopilot), loop.ardusub.boot_ms + 100
    loop.run(2.0)
    assert loop.core.mode is Mode.TRACKING
    after = loop.to_autopilot[mark:]
    answered, waited = named(after, "LOCKSTEP"), named(after, "LOCKWAIT")
    states = list(range(first, loop.ardusub.boot_ms + 1, 100))
    # Every state exactly once, by one or the other; the waits are the lost positions' states.
    assert sorted(answered + waited) == states
    assert waited == [first + 100 * (n - k) for n in sorted(lost)]
    # Each wait names a state no override answered, and no override followed it.
    kinds = [m.get_type() for _, m in after]
    for i, (_, m) in enumerate(after):
        if m.get_type() == "NAMED_VALUE_INT" and str(m.name).rstrip("\x00") == "LOCKWAIT":
            assert "RC_CHANNELS_OVERRIDE" not in kinds[i + 1 : i + 2]


def test_without_the_echo_the_marker_is_ignored() -> None:
    loop = lockstep_loop(echo=False)
    loop.tracking(1.0)
    loop.lose = {("LOCAL_POSITION_NED", loop.periods + 2)}
    mark = len(loop.to_autopilot)
    loop.run(1.0)
    assert named(loop.to_autopilot[mark:], "LOCKWAIT") == []
    assert named(loop.to_autopilot[mark:], "LOCKSTEP") == []
