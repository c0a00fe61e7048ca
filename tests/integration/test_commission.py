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
import time
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from rov_companion.daemon.config_files import load_service_config
from rov_companion.ground.protocol import read_status
from rov_companion.lab.sim_mavlink import daemon_process, read_csv_columns, run_cli, sitl_process
from tests.integration.programme_tools import (
    HELD_LINK_SAFETY,
    STILL,
    programme_config,
    tool_process,
    world_hold,
)
from tests.integration.test_service_e2e import PASSTHROUGH_PARAMS
from tests.integration.test_service_safety import (
    PERIOD_MS,
    _assert_ends_released,
    _first_neutral_ms,
)

pytestmark = pytest.mark.integration

WEIGHED_MASS_KG = 16.0
DURATION_S = 40.0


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


def _config(tmp_path: Path, port: int, **sections: object) -> Path:
    commission = {"vehicle_file": str(tmp_path / "commissioned.yaml")}
    return programme_config(
        tmp_path, port, DURATION_S, WEIGHED_MASS_KG, commission=commission, **sections
    )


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
        cfg = _config(tmp_path, sim.port, identify={"max_distance_m": 0.05})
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


# The world is held before the programme's 10th thrust command reaches it (1 s of the 40).
HOLD_AFTER = 10


def test_an_interrupted_commissioning_stops_the_daemons_flight(tmp_path: Path) -> None:
    """Ctrl-C while the programme flies: the tool stops the daemon's flight and exits 130.

    The lockstep programme runs as fast as the daemon answers (its 40 s in about a second of
    wall time), faster than a Ctrl-C sent on what the tool or the daemon prints: the world is
    held (`world_hold`: the SITL stopped, its clock with it) at its 10th thrust command, the
    Ctrl-C sent, and the world let go once the daemon has taken the tool's stop."""
    started = time.monotonic()
    with (
        sitl_process(tmp_path, params=PASSTHROUGH_PARAMS, extra_args=STILL) as sim,
        world_hold(sim.proc, sim.port, HOLD_AFTER) as hold,
    ):
        cfg = _config(tmp_path, hold.port, safety=HELD_LINK_SAFETY)
        with daemon_process(cfg) as daemon:
            connect = f"udpout:127.0.0.1:{daemon.ground_port}"
            with tool_process("commission", "--connect", connect) as tool:
                assert hold.held.wait(120.0), "".join(tool.out + tool.err)
                tool.proc.send_signal(signal.SIGINT)  # Ctrl-C
                stop = daemon.wait_for(
                    lambda e: str(e.get("msg", "")).startswith("mode stopping: "), 30.0,
                    "the stop of the programme",
                )  # fmt: skip
                hold.release()
                code, out, err = tool.finish(30.0)
            daemon.wait_mode("idle", 30.0)
            time.sleep(0.3)
            events = daemon.events()
            alive = daemon.proc.poll() is None
        truth = sim.truth()
    print(out, err)
    print(f"interrupted commissioning: {time.monotonic() - started:.1f} s wall")
    steps = read_csv_columns(tmp_path / "steps.csv")
    print(f"stopped at {steps['traj_time_s'][-1]:.1f} s of the programme")
    assert stop["msg"] == "mode stopping: stop command", stop
    assert code == 130, (code, err)
    assert "commission: interrupted: stopping the daemon's flight" in out
    assert "commission: stopped; the daemon flies its previous vehicle file again" in out
    assert "commission: interrupted at identify" in err
    assert not any(e.get("event") == "identify_fit" for e in events)  # cut short: no fit
    assert alive and not (tmp_path / "commissioned.yaml").exists()
    assert set(steps["mode"]) == {"identifying"}
    assert steps["traj_time_s"][-1] < DURATION_S / 2  # stopped well before the programme's end
    _assert_neutral_then_released(truth, float(steps["time_boot_ms"][-1]))
