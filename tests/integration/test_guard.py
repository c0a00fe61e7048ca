"""The loop guard in the daemon: "control unstable: ..." and neutral when the loop breaks.

Each test runs in two worlds, both flown with the paper's vehicle file:
configs/worlds/light_yaw.yaml (yaw inertia 0.13 x the paper's, mass 1.6 x, no added mass, the
BlueROV2's quadratic damping) and configs/worlds/bluerov2.yaml (von Benzon et al. 2022: in
the water 19.9 / 20.6 kg and 0.59 kg m^2, against the paper file's 10 kg and 2.0 kg m^2). In
both DOBMPC saturates and the forces flip from one thrust limit to the other; the stop came
3.1-3.2 s after the start in each world, in process and over MAVLink. Measured on the
vehicle's clock, from the first tracking step to the stop. The loops are flown with the delay
compensation off (`NO_COMPENSATION`, the shipped default before issue 21): its paired observer
and prediction change the mismatched loop (in light_yaw with them on it did not break within
40 s, the error up to 97 mm), and what is tested here is the guard on a loop that breaks.
The other side, that the guard stays silent where the loop tracks, is held by the in-process
fault tests with the guard on (sensor noise, 10 % loss each way, 50 ms delay: each must end
with "circle ended") and tests/unit/test_guard.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rov_companion.control.thrusters import PWM_NEUTRAL_US
from rov_companion.daemon.outputs import RC_RELEASE_EXT
from rov_companion.ground.protocol import Mode
from rov_companion.lab.sim_mavlink import daemon_process, sitl_process
from sitl.config import read_yaml
from tests.integration.test_faults import ClosedLoop
from tests.integration.test_service_e2e import PASSTHROUGH_PARAMS
from tests.integration.test_service_safety import (
    _assert_ends_released,
    _first_neutral_ms,
    _start,
    _steps,
)

pytestmark = pytest.mark.integration

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
WORLDS = ("light_yaw", "bluerov2")
LIMIT_S = 10.0
NO_COMPENSATION = {"compensation": {"pairing": False, "prediction": False}}


@pytest.mark.parametrize("world", WORLDS)
def test_guard_stops_the_core_within_10_s_in_process(tmp_path: Path, world: str) -> None:
    loop = ClosedLoop(
        tmp_path, sitl=read_yaml(CONFIGS / "worlds" / f"{world}.yaml"), **NO_COMPENSATION
    )
    assert loop.run(15.0, until=loop.mode_is(Mode.TRACKING))
    assert loop.run(30.0, until=loop.mode_is(Mode.STOPPING))
    reason = loop.core.stop_reason
    first_ms = loop.steps[0][1].time_boot_ms
    last_ms = loop.steps[-1][1].time_boot_ms
    print(f"\nstopped {(last_ms - first_ms) / 1e3:.1f} s after the start: {reason}")
    assert reason.startswith("control unstable: ")
    assert (last_ms - first_ms) * 1e-3 <= LIMIT_S
    stopped_s = loop.now_s
    loop.run(1.0)
    # The step's own command goes out just before the guard's verdict; from the next
    # override on, neutral, then released.
    after = [pwm for t, pwm in loop.overrides if t >= stopped_s - 1e-9][1:]
    assert after[0] == (PWM_NEUTRAL_US,) * 4
    assert all(v in (PWM_NEUTRAL_US, RC_RELEASE_EXT) for pwm in after for v in pwm)
    assert after[-1] == (RC_RELEASE_EXT,) * 4


@pytest.mark.parametrize("world", WORLDS)
def test_guard_stops_the_daemon_over_mavlink_within_10_s(tmp_path: Path, world: str) -> None:
    world_file = CONFIGS / "worlds" / f"{world}.yaml"
    with sitl_process(
        tmp_path, params=PASSTHROUGH_PARAMS, extra_args=("--config", str(world_file))
    ) as sim:
        cfg, _ = _start(tmp_path, sim.port, **NO_COMPENSATION)
        with daemon_process(cfg) as daemon:
            daemon.wait_mode("tracking", timeout_s=60.0)
            said = daemon.wait_for(
                lambda e: e.get("event") == "control_unstable", 60.0, "control unstable"
            )
            stop = daemon.wait_mode("stopping")
            daemon.wait_mode("idle")
        truth = sim.truth()
    steps = _steps(tmp_path)
    t_ms = steps["time_boot_ms"]
    print(f"\n{said['msg']}\nafter {(t_ms[-1] - t_ms[0]) / 1e3:.1f} s of tracking")
    assert said["msg"].startswith("control unstable: ")
    assert "identify" in said["msg"]
    assert "control unstable" in stop["msg"]
    assert (t_ms[-1] - t_ms[0]) * 1e-3 <= LIMIT_S
    forces = np.stack([steps[f"f{i}_n"] for i in range(1, 5)], axis=1)
    assert np.mean(np.any((forces >= 49.0) | (forces <= -39.0), axis=1)) >= 0.5
    neutral_ms = _first_neutral_ms(truth, float(t_ms[-1]))
    assert neutral_ms - t_ms[-1] <= 200
    _assert_ends_released(truth, neutral_ms)
