"""`rov-companion identify --connect` on the `foreign` world (configs/worlds/foreign.yaml).

Real processes on 127.0.0.1: the lockstep SITL with the foreign world (its own 12 V thrust
curve, dead band, lag, unlike efficiencies, bluff-body drag, sway-yaw coupling, the CG off the
origin) in a steady 0.05 m/s current, the daemon with the shipped BlueROV2 file as the base
(the world's rigid body as weighed: 13.5 kg), the programme on its real station hold with the
adaptive amplitude, and the CLI. The world has no parameters in the fitted form, so what is
checked is the programme (not stopped, within 5 m) and the fit's held-out validation: every
axis explains at least the daemon's 60 % of the held-out motion, and the accepted file loads.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from rov_companion.daemon.config_files import load_vehicle_config
from rov_companion.ground.identify import parse_fitted, parse_validation
from rov_companion.lab.sim_mavlink import daemon_process, read_csv_columns, run_cli, sitl_process
from tests.integration.test_service_e2e import PASSTHROUGH_PARAMS, service_config

pytestmark = pytest.mark.integration

CURRENT = ("--current-min", "0.05", "--current-max", "0.05", "--current-initial", "0.05")
WORLD = ("--config", "configs/worlds/foreign.yaml", *CURRENT)
DURATION_S = 60.0


@pytest.mark.slow
def test_identify_connect_on_foreign_is_not_stopped_and_explains_the_held_out_motion(
    tmp_path: Path,
) -> None:
    started = time.monotonic()
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS, extra_args=WORLD) as sim:
        cfg = service_config(
            tmp_path,
            sim.port,
            setup={"set_params": True, "allow_reboot": True, "retry_s": 0.5},
            tracking={"trajectory": None, "autostart": False},
            identify={"output": str(tmp_path / "identified.yaml"), "duration_s": DURATION_S},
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
    fitted = parse_fitted(
        next(x for x in result.stdout.splitlines() if x.startswith("identify fit: "))
    )
    assert {"m_x", "m_y", "I_z", "thrust_scale", "lag_s", "bias_north_n"} <= set(fitted)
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
