"""The shipped BlueROV2 vehicle file, not commissioned, on the foreign worlds (configs/worlds/):
over MAVLink (SITL + daemon + upload processes, `rov-companion sim`) on `foreign`, and in
process on each of them. Truth over [30 s, 120 s] of the paper's circle."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rov_companion.lab.in_process import run_in_process
from rov_companion.lab.scenario import Scenario, load_vehicle, load_world
from rov_companion.lab.sim_metrics import run_metrics

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
WORLDS = REPO / "configs" / "worlds"
BLUEROV2_FILE = REPO / "configs" / "vehicles" / "bluerov2.yaml"

# Measured DOBMPC position RMS / yaw RMS and MPC position RMS, bluerov2.yaml in process (seed 1).
IN_PROCESS = {
    "t200_12v": (4.80e-3, 0.024, 385e-3),
    "sim_thrusters": (7.10e-3, 0.041, 596e-3),
    "bluff_body": (2.21e-3, 0.042, 205e-3),
    "foreign": (4.04e-3, 0.095, 329e-3),
}


def test_the_bluerov2_file_uncommissioned_on_foreign_over_mavlink(tmp_path: Path) -> None:
    """`rov-companion sim --world configs/worlds/foreign.yaml --vehicle
    configs/vehicles/bluerov2.yaml`: measured DOBMPC 3.89 mm RMS (15.5 mm max), 0.118 deg yaw
    RMS; MPC 324 mm, 0.86 deg (seed 1, the default; seed 2: 3.77 mm, 0.125 deg, MPC 338 mm).
    Bands: +-30 % on the DOBMPC's figures, +-20 % on the MPC's."""
    out = tmp_path / "out"
    result = subprocess.run(
        [sys.executable, "-m", "rov_companion", "sim", "--out", str(out),
         "--controllers", "dobmpc,mpc", "--world", str(WORLDS / "foreign.yaml"),
         "--vehicle", str(BLUEROV2_FILE)],
        capture_output=True, text=True, timeout=600.0, check=False, cwd=REPO,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    print(f"\n{result.stdout}")
    assert "position RMS [mm]" in result.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    dob, mpc = metrics["dobmpc"], metrics["mpc"]
    assert "stopped" not in dob and "stopped" not in mpc
    assert 2.7e-3 <= dob["pos_err_rms_m"] <= 5.1e-3
    assert 0.08 <= np.degrees(dob["yaw_err_rms_rad"]) <= 0.16
    assert 0.26 <= mpc["pos_err_rms_m"] <= 0.39
    assert dob["solver_failures"] <= 2  # measured 0 and 1 (seed 2) of 1200 steps


@pytest.mark.slow
@pytest.mark.parametrize("world", sorted(IN_PROCESS))
def test_the_bluerov2_file_uncommissioned_on_each_foreign_world_in_process(world: str) -> None:
    """In process the world's thrusters get the pulses the controller's curve gives; bands
    +-10 % of the measured figures (the run is deterministic; the band is for numerics)."""
    w = load_world(str(WORLDS / f"{world}.yaml"))
    scenario = Scenario(
        truth=w.truth_params(),
        thrusters=w.thruster_model,
        controller=load_vehicle(BLUEROV2_FILE),
        eta0=(*w.initial_pos_ned_m, w.initial_yaw_rad),
    )
    m = {n: run_metrics(run_in_process(n, scenario), scenario) for n in ("dobmpc", "mpc")}
    dob_rms, dob_yaw_deg, mpc_rms = IN_PROCESS[world]
    print(
        f"\n{world}: DOBMPC {m['dobmpc']['pos_err_rms_m'] * 1e3:.2f} mm, "
        f"{np.degrees(m['dobmpc']['yaw_err_rms_rad']):.3f} deg; "
        f"MPC {m['mpc']['pos_err_rms_m'] * 1e3:.1f} mm"
    )
    assert m["dobmpc"]["pos_err_rms_m"] == pytest.approx(dob_rms, rel=0.1)
    assert np.degrees(m["dobmpc"]["yaw_err_rms_rad"]) == pytest.approx(dob_yaw_deg, rel=0.1)
    assert m["mpc"]["pos_err_rms_m"] == pytest.approx(mpc_rms, rel=0.1)
