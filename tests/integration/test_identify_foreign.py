"""`rov-companion identify --connect` on foreign worlds (configs/worlds/).

Real processes on 127.0.0.1: the lockstep SITL with the world in a steady 0.05 m/s current,
the daemon with the shipped BlueROV2 file as the base (the world's rigid body as weighed:
13.5 kg), a 60 s programme on its real station hold with the adaptive amplitude, and the CLI.
Checked: the programme is not stopped and stays within 5 m of its start (the SITL's truth
log), the fit is accepted with every axis explaining at least the daemon's 60 % of the
held-out motion, the file loads and says it was identified; and, where the world has its
parameters in the fitted form (t200_12v: Table A1 hydrodynamics, the T200 at 12 V), the
fitted effective masses and yaw inertia against the truth's per commanded newton. `foreign`
(its own 12 V thrust curve, dead band, lag, unlike efficiencies, bluff-body drag, sway-yaw
coupling, the CG off the origin) has none: there the validation is the figure.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from rov_companion.daemon.config_files import load_vehicle_config
from rov_companion.ground.identify import parse_fitted, parse_validation
from rov_companion.lab.sim_mavlink import (
    daemon_process,
    read_csv_columns,
    run_cli,
    sitl_process,
    write_service_config,
)
from sitl.config import merge
from tests.integration.test_service_e2e import PASSTHROUGH_PARAMS, TEST_SERVICE

pytestmark = pytest.mark.integration

CURRENT = ("--current-min", "0.05", "--current-max", "0.05", "--current-initial", "0.05")
DURATION_S = 60.0
BLUEROV2_FILE = Path(__file__).resolve().parents[2] / "configs" / "vehicles" / "bluerov2.yaml"
# The 12 V curve's thrust over the 16 V curve's (the controller's), forward and reverse
# extremes (sitl/data/t200_12v_scaled.csv): the truth per commanded newton is over this.
T200_12V_SCALE = (36.4 / 51.48 + 28.6 / 39.91) / 2.0
# t200_12v's effective masses and yaw inertia (Table A1: m - X_udot, m - Y_vdot, I_z - N_rdot).
T200_12V_TRUTH = {"m_x": 13.5 + 6.36, "m_y": 13.5 + 7.12, "I_z": 0.37 + 0.222}


@pytest.mark.slow
@pytest.mark.parametrize("world", ["foreign", "t200_12v"])
def test_identify_connect_on_a_foreign_world_is_not_stopped_and_explains_the_held_out_motion(
    tmp_path: Path, world: str
) -> None:
    started = time.monotonic()
    args = ("--config", f"configs/worlds/{world}.yaml", *CURRENT)
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS, extra_args=args) as sim:
        sections = {
            "setup": {"set_params": True, "allow_reboot": True, "retry_s": 0.5},
            "tracking": {"trajectory": None, "autostart": False},
            "identify": {"output": str(tmp_path / "identified.yaml"), "duration_s": DURATION_S},
        }
        cfg = write_service_config(
            tmp_path, sim.port, merge(TEST_SERVICE, sections), vehicle_file=BLUEROV2_FILE
        )
        with daemon_process(cfg) as daemon:
            connect = f"udpout:127.0.0.1:{daemon.ground_port}"
            result = run_cli("identify", "--connect", connect, timeout_s=300.0)
            print(result.stdout, result.stderr)
            daemon.wait_for(lambda e: e.get("msg", "").startswith("mode idle"), 30.0, "idle")
        truth = sim.truth()
    print(f"wall {time.monotonic() - started:.0f} s")
    assert "identify stopped" not in result.stdout + result.stderr
    assert result.returncode == 0, result.stderr
    out = (tmp_path / "identified.yaml").resolve()
    verdict = next(x for x in result.stdout.splitlines() if x.startswith("identify accepted:"))
    assert verdict.endswith(f"; wrote {out}")
    shares = parse_validation(verdict)
    assert set(shares) == {"surge", "sway", "yaw"} and min(shares.values()) >= 0.6, shares
    fitted: dict[str, float] = {}
    for line in result.stdout.splitlines():
        if line.startswith("identify fit: "):
            fitted |= parse_fitted(line)
    assert {"m_x", "m_y", "I_z", "thrust_scale", "lag_s", "dead_band_n", "bias_north_n",
            "current_north_m_s"} <= set(fitted)  # fmt: skip
    load_vehicle_config(out)
    assert out.read_text().startswith("# Vehicle file identified ")
    # The programme flown to its end, within 5 m of its start, by the truth's own record.
    steps = read_csv_columns(tmp_path / "steps.csv")
    assert steps["traj_time_s"][-1] >= DURATION_S - 0.2
    t0, t1 = float(steps["time_boot_ms"][0]), float(steps["time_boot_ms"][-1])
    flown = (truth["time_boot_ms"] >= t0) & (truth["time_boot_ms"] <= t1)
    x, y = truth["x_m"][flown], truth["y_m"][flown]
    distance = np.hypot(x - x[0], y - y[0])
    print(f"max distance {distance.max():.2f} m over {(t1 - t0) / 1e3:.0f} s; {shares}; {fitted}")
    assert distance.max() <= 5.0 and math.isfinite(distance.max())
    if world == "t200_12v":
        errors = {n: fitted[n] * T200_12V_SCALE / v - 1.0 for n, v in T200_12V_TRUTH.items()}
        print({n: f"{e:+.1%}" for n, e in errors.items()})
        # The fit's dead band is a shift of the thrust, the 12 V curve's a dead band moved
        # and a shape scaled: the per-newton masses come out within 15 %.
        assert max(abs(e) for e in errors.values()) <= 0.15, errors
