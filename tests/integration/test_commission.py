"""`rov-companion commission --connect`: preflight, identification, validation flight, store.

Real processes on 127.0.0.1: the lockstep SITL with configs/worlds/light_yaw.yaml in still
water, the daemon (the paper's vehicle file with the world's rigid-body mass, as weighed, and a
40 s programme), the CLI. One commissioning that passes: every step printed, the stored file the one
the fit wrote, and a daemon started again on the same service file flies it. One that fails
at the identification (a distance bound the programme cannot keep): the step named in the
exit code and on stderr, neutral then released on the SITL's truth log, the daemon still
running and answering, nothing stored. One that fails at the validation (a prediction bound
no model meets): the flight flown and stopped, the daemon back on the vehicle it started with.
One interrupted (Ctrl-C) during the programme: the tool stops the daemon's flight.
"""

from __future__ import annotations

import asyncio
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from rov_companion.daemon.config_files import load_service_config
from rov_companion.ground.protocol import read_status
from rov_companion.lab.sim_mavlink import daemon_process, read_csv_columns, run_cli, sitl_process
from tests.integration.test_service_e2e import PASSTHROUGH_PARAMS, service_config
from tests.integration.test_service_safety import (
    PERIOD_MS,
    _assert_ends_released,
    _first_neutral_ms,
)

pytestmark = pytest.mark.integration

STILL = ("--config", "configs/worlds/light_yaw.yaml", "--current-max", "0",
         "--current-initial", "0")  # fmt: skip
WEIGHED_MASS_KG = 16.0
DURATION_S = 40.0
REPO = Path(__file__).resolve().parents[2]


def _assert_neutral_then_released(truth: dict[str, NDArray[np.float64]], last_ms: float) -> None:
    """Neutral within two periods of the daemon's last step (plus one period for each
    lockstep time-out in between: the SITL stepped on its own with the previous command,
    seen on a loaded machine), then released."""
    neutral_ms = _first_neutral_ms(truth, last_ms)
    tb, counts = truth["time_boot_ms"], truth["lockstep_timeouts"]
    after = tb >= last_ms
    between = (tb >= last_ms) & (tb <= neutral_ms)
    timeouts = float(counts[between][-1] - counts[after][0]) if np.any(between) else 0.0
    assert neutral_ms - last_ms <= (2 + timeouts) * PERIOD_MS, (neutral_ms - last_ms, timeouts)
    _assert_ends_released(truth, neutral_ms)


def _config(tmp_path: Path, port: int, **identify: float) -> Path:
    return service_config(
        tmp_path,
        port,
        vehicle={"controller": {"rigid_body": {"mass_kg": WEIGHED_MASS_KG}}},
        setup={"set_params": True, "allow_reboot": True, "retry_s": 0.5},
        tracking={"trajectory": None, "autostart": False},
        identify={"output": str(tmp_path / "identified.yaml"), "duration_s": DURATION_S,
                  **identify},
        commission={"vehicle_file": str(tmp_path / "commissioned.yaml")},
    )  # fmt: skip


def test_commission_passes_and_the_daemon_flies_the_stored_file(tmp_path: Path) -> None:
    started = time.monotonic()
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS, extra_args=STILL) as sim:
        cfg = _config(tmp_path, sim.port)
        with daemon_process(cfg) as daemon:
            connect = f"udpout:127.0.0.1:{daemon.ground_port}"
            result = run_cli("commission", "--connect", connect, timeout_s=300.0)
            print(result.stdout, result.stderr)
            events = daemon.events()
    wall_s = time.monotonic() - started
    print(f"commission flight: {wall_s:.1f} s wall")
    assert result.returncode == 0, result.stderr
    for step in ("preflight: OK", "identify: OK", "validate: OK", "store: OK"):
        assert step in result.stdout
    stored = tmp_path / "commissioned.yaml"
    assert stored.read_text() == (tmp_path / "identified.yaml").read_text()
    assert any(e.get("event") == "validation" for e in events)
    # The daemon's next start flies the stored file (commission.vehicle_file).
    config = load_service_config(cfg)
    assert Path(config.vehicle_file) == stored
    assert config.vehicle_identified
    # The validation's figures as the CLI printed them, within the default bounds.
    line = next(x for x in result.stdout.splitlines() if x.startswith("commission: passed"))
    assert "tracking RMS" in line


def test_commission_failing_identification_is_named_neutral_and_daemon_runs(
    tmp_path: Path,
) -> None:
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS, extra_args=STILL) as sim:
        # 5 cm: the programme's first seconds take the vehicle beyond it.
        cfg = _config(tmp_path, sim.port, max_distance_m=0.05)
        with daemon_process(cfg) as daemon:
            connect = f"udpout:127.0.0.1:{daemon.ground_port}"
            result = run_cli("commission", "--connect", connect, timeout_s=300.0)
            print(result.stdout, result.stderr)
            daemon.wait_mode("idle", 30.0)
            time.sleep(0.3)
            status = asyncio.run(read_status(connect))
            alive = daemon.proc.poll() is None
        truth = sim.truth()
    assert result.returncode == 4, result.stderr
    assert "FAILED at identify" in result.stderr
    assert "identify stopped" in result.stderr or "programme was stopped" in result.stderr
    assert "preflight: OK" in result.stdout
    assert alive and status is not None and status.mode == "idle"
    assert not (tmp_path / "commissioned.yaml").exists()
    steps = read_csv_columns(tmp_path / "steps.csv")
    _assert_neutral_then_released(truth, float(steps["time_boot_ms"][-1]))


def test_commission_failing_validation_stops_reverts_and_stores_nothing(tmp_path: Path) -> None:
    # A prediction bound no model meets (0.01 mm): the validation flight is flown and judged.
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS, extra_args=STILL) as sim:
        cfg = _config(tmp_path, sim.port)
        with daemon_process(cfg) as daemon:
            connect = f"udpout:127.0.0.1:{daemon.ground_port}"
            result = run_cli("commission", "--connect", connect, "--max-prediction-mm", "0.01",
                             timeout_s=300.0)  # fmt: skip
            print(result.stdout, result.stderr)
            daemon.wait_mode("idle", 30.0)
            time.sleep(0.3)
            status = asyncio.run(read_status(connect))
            events = daemon.events()
            alive = daemon.proc.poll() is None
        truth = sim.truth()
    assert result.returncode == 5, result.stderr
    assert "FAILED at validate: the model did not hold: prediction RMS" in result.stderr
    assert "validate: stopped; the daemon flies its previous vehicle file again" in result.stdout
    assert alive and status is not None and status.mode == "idle"
    assert not (tmp_path / "commissioned.yaml").exists()
    loaded = [e["msg"] for e in events if e.get("event") == "vehicle_loaded"]
    assert loaded[0].startswith("vehicle loaded: vehicle identified.yaml: identified")
    assert loaded[-1].startswith("vehicle back: vehicle inline in the service file")
    # The validation flight ended in its hold; the stop then went to neutral and released.
    steps = read_csv_columns(tmp_path / "steps.csv")
    assert "tracking" in set(steps["mode"])
    _assert_neutral_then_released(truth, float(steps["time_boot_ms"][-1]))


@pytest.mark.xfail(
    strict=False,
    reason="races the lockstep: within the whole suite the commissioning has been seen to "
    "finish (exit 0) before the test's Ctrl-C reached it; alone it passes",
)
def test_an_interrupted_commissioning_stops_the_daemons_flight(tmp_path: Path) -> None:
    with sitl_process(tmp_path, params=PASSTHROUGH_PARAMS, extra_args=STILL) as sim:
        cfg = _config(tmp_path, sim.port)
        with daemon_process(cfg) as daemon:
            connect = f"udpout:127.0.0.1:{daemon.ground_port}"
            tool = subprocess.Popen(
                [sys.executable, "-m", "rov_companion", "commission", "--connect", connect],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
            )  # fmt: skip
            try:
                daemon.wait_mode("identifying", 60.0)
                tool.send_signal(signal.SIGINT)  # Ctrl-C
                out, err = tool.communicate(timeout=30.0)
            finally:
                if tool.poll() is None:
                    tool.kill()
                    tool.wait()
            daemon.wait_mode("idle", 30.0)
            time.sleep(0.3)
            events = daemon.events()
            alive = daemon.proc.poll() is None
        truth = sim.truth()
    print(out, err)
    assert tool.returncode == 130
    assert "commission: interrupted: stopping the daemon's flight" in out
    assert any(e.get("msg") == "mode stopping: stop command" for e in events)
    assert not any(e.get("event") == "identify_fit" for e in events)  # cut short: no fit
    assert alive and not (tmp_path / "commissioned.yaml").exists()
    steps = read_csv_columns(tmp_path / "steps.csv")
    _assert_neutral_then_released(truth, float(steps["time_boot_ms"][-1]))
