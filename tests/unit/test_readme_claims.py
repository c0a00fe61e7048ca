"""What the README says about its configuration and its shipped sweep results, checked.

Configuration facts are read from the shipped files and the defaults; the sweep paragraphs
are recomputed from the shipped results files (configs/sweeps/results/*/results.csv), and the
envelope table is rendered again from its results and compared with the README's section.
The registry of which test holds which README figure is tests/readme_registry.py.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from rov_companion.control.estimator import EstimatorParams
from rov_companion.control.guard import GuardConfig, LoopGuard
from rov_companion.control.mpc import MpcParams
from rov_companion.control.thrusters import PWM_NEUTRAL_US
from rov_companion.daemon.config import IdentifyConfig, SafetyConfig, load_thrust_curve
from rov_companion.daemon.config_files import load_service_config, load_vehicle_config
from rov_companion.daemon.state import REFUSAL_REPORT_S
from rov_companion.ground.protocol import Mode
from rov_companion.lab import sim_mavlink
from rov_companion.lab.scenario import Scenario
from rov_companion.lab.sweep import navigation
from rov_companion.lab.sweep.loader import load_sweep
from rov_companion.lab.sweep.model import Row
from rov_companion.lab.sweep.report import markdown_table
from rov_companion.lab.sweep.results import read_results, task_id
from rov_companion.lab.sweep.runs import expand
from rov_companion.trajectory.shapes import Circle
from sitl.autopilot.messages import COMPONENT_ID, SYSTEM_ID
from sitl.autopilot.params import FUNCTION_RCIN1, FUNCTION_RCIN16, PARAMS, AutopilotConfig
from sitl.config import load_config as load_sitl_config
from sitl.dynamics import TruthParams

REPO = Path(__file__).resolve().parents[2]
README = (REPO / "README.md").read_text()
# README.md and the documentation pages, where the generated sections now live.
DOCS = "\n".join(
    p.read_text() for p in [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
)
RESULTS = REPO / "configs" / "sweeps" / "results"


def _section(name: str) -> str:
    begin, end = f"<!-- {name} begin -->\n", f"\n<!-- {name} end -->"
    return DOCS.split(begin, 1)[1].split(end, 1)[0]


# ---------------------------------------------------------------- configuration facts


def test_paper_scenario_is_the_default_scenario() -> None:
    """Quick start and Results: circle of radius 5 m, start [0.2 m, -0.5 m, 10 deg],
    dt = 0.1 s, N = 10, currents 0..0.1 m/s, 120 s, window [30 s, 120 s], seed 1."""
    s = Scenario()
    assert isinstance(s.trajectory, Circle) and s.trajectory.radius_m == 5.0
    assert s.trajectory.duration == s.duration_s == 120.0
    assert s.eta0 == pytest.approx((0.2, -0.5, math.radians(10.0)))
    assert s.dt_s == s.controller.mpc.dt_s == 0.1
    assert s.controller.mpc.horizon == 10
    current = s.truth.current
    assert (current.speed_min_m_s, current.speed_max_m_s) == (0.0, 0.1)
    assert s.steady_window_s == (30.0, 120.0)
    assert s.seed == 1


def test_controller_facts() -> None:
    """The controller section: thrust limits, octagons, slack penalty, terminal set, current;
    OSQP's tolerance."""
    mpc = load_vehicle_config(REPO / "configs" / "vehicles" / "paper.yaml").controller.mpc
    assert (mpc.thrust_min_n, mpc.thrust_max_n) == (-40.0, 50.0)
    # An inscribed regular octagon's apothem is cos(pi / 8) of the radius: 7.6 % smaller.
    assert mpc.polygon_sides == 8
    assert 1.0 - math.cos(math.pi / mpc.polygon_sides) == pytest.approx(0.076, abs=5e-4)
    assert (MpcParams.slack_weight, MpcParams.slack_quadratic_weight) == (100.0, 100.0)
    assert (MpcParams.osqp_eps_abs, MpcParams.osqp_eps_rel) == (1e-5, 1e-5)  # OSQP's tolerance
    assert mpc.eps_terminal[0] == 0.01  # the 1 cm terminal set
    current = Scenario().truth.current
    assert math.degrees(current.direction_rad) == pytest.approx(45.0)
    assert (current.noise_variance, current.hold_s) == (0.01, 0.1)


def test_daemon_and_safety_facts(tmp_path: Path) -> None:
    """Modes 0..3, neutral 1500 us, ids 255/191 and 1/1, refusals reported per 5 s, the
    10 s link-return window, channels 11-14 through SERVO1..4_FUNCTION = 61..64, the paper's
    thrusters on motors 1, 2, 4, 3 reversed, and the unit's WatchdogSec=3."""
    assert [m.value for m in (Mode.IDLE, Mode.TRACKING, Mode.HOLDING, Mode.STOPPING)] == [
        0, 1, 2, 3,
    ]  # fmt: skip
    assert PWM_NEUTRAL_US == 1500
    assert REFUSAL_REPORT_S == 5.0
    service = yaml.safe_load((REPO / "configs" / "service.yaml").read_text())
    assert (service["identity"]["system_id"], service["identity"]["component_id"]) == (255, 191)
    assert service["ground"]["allowed_system_ids"] == [255]
    cfg = load_service_config(REPO / "configs" / "service.yaml")
    assert (cfg.autopilot.system_id, cfg.autopilot.component_id) == (1, 1)
    assert cfg.safety.link_return_window_s == 10.0
    outputs = load_vehicle_config(REPO / "configs" / "vehicles" / "paper.yaml").thrusters.outputs
    assert [o.servo_output for o in outputs] == [1, 2, 4, 3]
    assert [o.rc_channel for o in outputs] == [11, 12, 14, 13]
    assert all(o.direction == -1 for o in outputs)
    assert [FUNCTION_RCIN1 - 1 + o.rc_channel for o in outputs] == [61, 62, 64, 63]
    assert (FUNCTION_RCIN1 - 1 + 9, FUNCTION_RCIN1 - 1 + 16) == (59, 66)
    unit = (REPO / "systemd" / "rov-companion.service").read_text()
    assert re.search(r"^WatchdogSec=3$", unit, flags=re.M)


def test_sitl_facts() -> None:
    """The SITL's ArduSub: system 1/1, RC_OVERRIDE_TIME 3 s and MAV_GCS_SYSID 255 by
    default, RCIN9..RCIN16 = 59..66, lockstep steps of 0.1 s."""
    assert (SYSTEM_ID, COMPONENT_ID) == (1, 1)
    defaults = {p.name: p.default for p in PARAMS}
    assert defaults["RC_OVERRIDE_TIME"] == 3.0
    assert defaults["MAV_GCS_SYSID"] == 255.0
    rcin = range(FUNCTION_RCIN1, FUNCTION_RCIN16 + 1)
    assert (rcin[8], rcin[15]) == (59, 66)  # RCIN9, RCIN16
    assert load_sitl_config(None).clock.lockstep_step_s == 0.1
    # sim's flights over MAVLink: the set-up at 10x, the start 18 simulated seconds after boot.
    assert sim_mavlink.SETUP_SPEED == 10.0
    assert sim_mavlink.FLIGHT_EKF_DELAY_S + sim_mavlink.SETTLE_S == 18.0


def test_world_files_facts() -> None:
    """Quick start: the BlueROV2 world (von Benzon et al. 2022, Table A1) and light_yaw (the
    paper's vehicle with 0.13x yaw inertia, 1.6x mass, no added mass, quadratic damping)."""
    worlds = REPO / "configs" / "worlds"
    blue = yaml.safe_load((worlds / "bluerov2.yaml").read_text())["world"]["vehicle"]
    assert (blue["mass_kg"], blue["inertia_z_kg_m2"]) == (13.5, 0.37)
    assert (blue["X_udot"], blue["Y_vdot"], blue["N_rdot"]) == (-6.36, -7.12, -0.222)
    assert blue["X_u"] == -13.7
    assert (blue["X_uu"], blue["Y_vv"], blue["N_rr"]) == (-141.0, -217.0, -1.5)
    light = yaml.safe_load((worlds / "light_yaw.yaml").read_text())["world"]["vehicle"]
    vehicle = yaml.safe_load((REPO / "configs" / "vehicles" / "paper.yaml").read_text())
    paper = vehicle["controller"]["rigid_body"]
    assert light["inertia_z_kg_m2"] == pytest.approx(0.13 * paper["inertia_z_kg_m2"])
    assert light["mass_kg"] == pytest.approx(1.6 * paper["mass_kg"])
    assert (light["X_udot"], light["Y_vdot"], light["N_rdot"]) == (0.0, 0.0, 0.0)
    assert (light["X_uu"], light["Y_vv"], light["N_rr"]) == (-141.0, -217.0, -1.5)
    assert light["mass_kg"] == 16.0
    current = load_sitl_config(worlds / "light_yaw.yaml").world.truth_params().current
    assert (current.speed_min_m_s, current.speed_max_m_s) == (0.0, 0.1)


def test_ci_runs_the_quick_start() -> None:
    """Quick start: .ci/run fails the first command if it flies for more than 60 s."""
    ci = (REPO / ".ci" / "run").read_text()
    limit = re.search(r"t <= (\d+)\)", ci)
    assert limit and "limit 60 s" in ci
    assert float(limit.group(1)) == 60.0


def test_navigation_facts() -> None:
    """Late position samples and the SITL's navigation: the estimator's 500 ms age limit
    built in, 1000 ms and 5 stale periods in the shipped file, 1000 ms and 30 periods for the
    `dvl` flights; the `dvl` preset: position at 6 Hz +-50 %, 150 ms + U[0, 50 ms] late, 2 %
    lost, attitude 10 Hz on time."""
    from sitl.navigation import DVL_PRESET
    from tests.navigation_flights import SLOW_POSITION

    shipped = yaml.safe_load((REPO / "configs" / "service.yaml").read_text())
    assert EstimatorParams().max_age_ms == 500
    assert shipped["estimator"]["max_age_ms"] == 1000
    assert shipped["safety"]["stale_periods"] == 5
    assert SafetyConfig().stale_periods == 5
    assert SLOW_POSITION == {"safety": {"stale_periods": 30}, "estimator": {"max_age_ms": 1000}}
    pos, att = DVL_PRESET.position, DVL_PRESET.attitude
    assert (pos.rate_hz, pos.irregularity, pos.latency_s, pos.jitter_s) == (6.0, 0.5, 0.15, 0.05)
    assert pos.dropout_probability == 0.02
    assert (att.rate_hz, att.latency_s, att.jitter_s) == (10.0, 0.0, 0.0)


def test_guard_facts() -> None:
    """The loop guard's symptoms: 90 % of 5 s at a limit with the error above 0.1 m; 80 % of
    3 s reversing by at least 10 N (2 m/s^2 for D_hat); an error beyond 1 m (0.5 rad)."""
    g = GuardConfig()
    assert (g.saturation_fraction, g.saturation_window_s, g.saturation_error_m) == (0.9, 5.0, 0.1)
    assert (g.alternation_fraction, g.alternation_window_s) == (0.8, 3.0)
    assert (g.alternation_thrust_n, g.alternation_d_hat) == (10.0, 2.0)
    assert (g.error_limit_m, g.error_limit_rad) == (1.0, 0.5)
    assert g.on_detect == "stop"


def test_check_and_power_on_facts() -> None:
    """`check`: listens 3 s as system 254; exit 0 / 1 / 3 (and 2 for a CLI error); the SITL's
    defaults it warns of (RC_OVERRIDE_TIME 3 s, streams at 1 Hz). Power-on:
    a clock step back is taken after 0.5 s of the new clock, a reboot retried after 5 s."""
    import inspect

    from rov_companion import cli
    from rov_companion.ground import check
    from rov_companion.ground import probe as check_probe
    from rov_companion.mavlink.boot import BootClockConfig
    from rov_companion.mavlink.session_types import SessionConfig

    assert inspect.signature(check_probe.observe).parameters["listen_s"].default == 3.0
    assert check_probe.CHECK_IDS[0] == 254
    assert (check.EXIT_OK, check.EXIT_WARN, check.EXIT_FAIL) == (0, 1, 3)
    assert "return 2" in inspect.getsource(cli.main)
    assert BootClockConfig().confirm_s == 0.5
    assert SessionConfig.__dataclass_fields__["reboot_retry_s"].default == 5.0
    # Against the SITL's defaults `check` warns of RC_OVERRIDE_TIME 3 s and 1 Hz streams.
    assert AutopilotConfig().stream_rate_hz == 1.0
    assert {p.name: p.default for p in PARAMS}["RC_OVERRIDE_TIME"] == 3.0


def test_identification_facts() -> None:
    """Identification: 9 parameters, 5 s segments, 10 % refusal bound, a motionless log within
    3x the noise; the multisine's four frequencies per axis (0.03-0.6 Hz, none shared) and its
    bounds: 30 N, 30 N, 1.5 N m, 0.5 m/s, 1.2 rad/s, 4 m, <= 120 s; the daemon's mode stops a
    run at `abort_factor` 1.5 x a bound by default."""
    import inspect

    from rov_companion.control import excitation, identify

    assert len(identify.PARAMETERS) == 9
    fit = inspect.signature(identify.fit).parameters
    assert (fit["segment_s"].default, fit["max_relative_std"].default) == (5.0, 0.1)
    assert inspect.signature(identify.motionless).parameters["still_factor"].default == 3.0
    freqs = [f for axis in excitation.FREQUENCIES_HZ for f in axis]
    assert all(len(axis) == 4 for axis in excitation.FREQUENCIES_HZ)
    assert (min(freqs), max(freqs)) == (0.03, 0.6) and len(set(freqs)) == len(freqs)
    lim = excitation.ExcitationLimits()
    assert lim.amplitude == (30.0, 30.0, 1.5)
    assert (lim.max_speed_m_s, lim.max_yaw_rate_rad_s, lim.max_distance_m) == (0.5, 1.2, 4.0)
    assert lim.duration_s == 120.0
    with pytest.raises(ValueError, match="120"):
        excitation.ExcitationLimits(duration_s=121.0)
    assert IdentifyConfig().abort_factor == 1.5
    # The station hold and the amplitude's adaptation (issue 25).
    assert lim.hold_bandwidth_rad_s == (1.0, 1.0, 1.5)
    assert (lim.high_use, lim.low_use) == (0.6, 0.3)
    assert (lim.min_scale, lim.max_scale, lim.up_s) == (0.05, 2.0, 8.0)
    assert fit["holdout_every"].default == 4
    assert fit["min_explained"].default == 0.6
    assert IdentifyConfig().min_explained == 0.6


def test_commissioning_facts() -> None:
    """`commission`: a validation circle of 1 m radius in 30 s, figures from 10 s on, the
    model's prediction over 1 s; passed at tracking RMS <= 20 mm, yaw <= 0.5 deg, prediction
    <= 100 mm by default; the daemon's `vehicle` command is MAV_CMD_USER_2 (31011)."""
    from rov_companion.cli.ground import COMMISSION_EXIT
    from rov_companion.daemon import vehicle_files
    from rov_companion.ground import commission, protocol

    options = commission.Options("udpout:127.0.0.1:14771")
    assert (options.radius_m, options.circle_s) == (1.0, 30.0)
    assert vehicle_files.VALIDATION_SETTLE_S == 10.0
    assert vehicle_files.VALIDATION_HORIZON_S == 1.0
    bounds = commission.Bounds()
    assert bounds.tracking_rms_m == 0.02 and bounds.prediction_rms_m == 0.1
    assert round(math.degrees(bounds.yaw_rms_rad), 9) == 0.5
    assert protocol.CMD_VEHICLE == 31011
    assert COMMISSION_EXIT == {"preflight": 3, "identify": 4, "validate": 5, "store": 6}


def test_pulse_widths_are_whole_us() -> None:
    """Forces go to whole microseconds: 1 us resolution through the T200 curve."""
    curve = load_thrust_curve("t200_16v", REPO)
    assert curve.pwm_us(np.linspace(-40.0, 50.0, 901)).dtype.kind == "i"
    # Every whole microsecond outside the dead band is reached: a force for each comes back.
    resolution_us = 1
    grid = np.arange(1600, 1800, resolution_us)
    np.testing.assert_array_equal(curve.pwm_us(curve.thrust_n(grid)), grid)


# ---------------------------------------------------------------- the envelope sweep


def _rows(name: str) -> list[Row]:
    spec = load_sweep(REPO / "configs" / "sweeps" / f"{name}.yaml")
    wanted = {task_id(t) for t in expand(spec)}
    rows = [r for r in read_results(RESULTS / name / "results.csv") if r["run_id"] in wanted]
    assert len(rows) == len(wanted), "the shipped results are not those of the sweep file"
    return rows


def _rms_mm(rows: list[Row], controller: str, **where: float) -> list[float]:
    return [
        float(r["pos_err_rms_m"]) * 1e3
        for r in rows
        if r["controller"] == controller and all(float(r[k]) == v for k, v in where.items())
    ]


def test_envelope_section_is_the_sweeps_table(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(REPO)  # the table names the sweep file as given, from the repository
    spec = load_sweep(Path("configs/sweeps/envelope.yaml"))
    rows = _rows("envelope")
    plots = [
        Path("configs/sweeps/results/envelope") / f"{p}.png"
        for p in ("error_vs_current_speed", "error_vs_mass_mismatch")
    ]
    assert (
        _section("sweep-envelope").strip()
        == markdown_table(spec, rows, plots, mark_stale=True).strip()
    )


@pytest.mark.parametrize(
    ("name", "plot_names"),
    [
        ("mismatch", ("error_vs_mass_mismatch", "error_vs_inertia_scale")),
        ("navigation", ("error_vs_latency",)),
        ("navigation_parts", ("error_vs_latency",)),
    ],
)
def test_sweep_sections_are_the_sweeps_tables(
    name: str, plot_names: tuple[str, ...], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The mismatch, navigation and navigation_parts sections are `sweep --markdown` of
    their shipped results."""
    monkeypatch.chdir(REPO)
    spec = load_sweep(Path(f"configs/sweeps/{name}.yaml"))
    rows = _rows(name)
    plots = [Path(f"configs/sweeps/results/{name}") / f"{p}.png" for p in plot_names]
    assert all(p.exists() for p in plots)
    section = _section("sweep-" + name.replace("_", "-"))
    assert section.strip() == markdown_table(spec, rows, plots, mark_stale=True).strip()


def _within_1cm_up_to(rows: list[Row], damping: float) -> tuple[float, int, int]:
    """The highest current speed up to which every DOBMPC run with this damping scale holds
    1 cm, and how many of the 6 runs do at the next speed."""
    speeds = sorted({float(r["current_speed_m_s"]) for r in rows})
    reach = 0.0
    for v in speeds:
        err = _rms_mm(rows, "dobmpc", current_speed_m_s=v, damping_scale=damping)
        if max(err) > 10.0:
            return reach, sum(e <= 10.0 for e in err), len(err)
        reach = v
    return reach, 0, 0


def test_envelope_paragraph() -> None:
    """The paragraph under the envelope table, from its results file."""
    spec = load_sweep(REPO / "configs" / "sweeps" / "envelope.yaml")
    assert len(expand(spec)) == 540
    axes = yaml.safe_load((REPO / "configs" / "sweeps" / "envelope.yaml").read_text())["axes"]
    speeds_m_s = axes["current_speed_m_s"]
    assert (min(speeds_m_s), max(speeds_m_s)) == (0.0, 1.0)
    assert axes["mass_scale"] == axes["damping_scale"] == [0.7, 1.0, 1.3]  # +-30 %
    assert [round(100 * (s - 1.0)) for s in axes["mass_scale"]] == [-30, 0, 30]
    rows = _rows("envelope")
    assert _within_1cm_up_to(rows, 0.7) == (0.5, 0, 6)
    assert _within_1cm_up_to(rows, 1.0) == (0.3, 3, 6)
    assert _rms_mm(rows, "dobmpc", current_speed_m_s=0.5, damping_scale=1.0) and all(
        e > 10.0 for e in _rms_mm(rows, "dobmpc", current_speed_m_s=0.5, damping_scale=1.0)
    )
    assert _within_1cm_up_to(rows, 1.3) == (0.2, 3, 6)
    # From 0.6 m/s the thrusters saturate at every damping (in 1.5 % of the steps or more in
    # the worst run of each cell); never up to 0.3 m/s.
    sat: dict[tuple[float, float], float] = {}
    for r in rows:
        if r["controller"] == "dobmpc":
            key = (float(r["current_speed_m_s"]), float(r["damping_scale"]))
            sat[key] = max(sat.get(key, 0.0), float(r["thrust_saturated_fraction"]))
    assert all(f >= 0.0145 for (v, _), f in sat.items() if v >= 0.6)
    assert all(f == 0.0 for (v, _), f in sat.items() if v <= 0.3)
    # The error grows to metres from 0.6 m/s (+30 %), 0.7 m/s (nominal), 1 m/s (-30 %).
    metres_from_m_s = {1.3: 0.6, 1.0: 0.7, 0.7: 1.0}  # damping scale -> first speed
    for damping, first in metres_from_m_s.items():
        speeds = sorted({v for v, d in sat if d == damping})
        metres = [
            v
            for v in speeds
            if max(_rms_mm(rows, "dobmpc", current_speed_m_s=v, damping_scale=damping)) > 1000
        ]
        assert metres[0] == first and metres == [v for v in speeds if v >= first]
    # +-30 % mass: DOBMPC's RMS within 3 % of the nominal-mass run's, wherever it holds 1 cm.
    for v in (0.0, 0.1, 0.2, 0.3):
        for d in (0.7, 1.0, 1.3):
            base = _rms_mm(rows, "dobmpc", current_speed_m_s=v, damping_scale=d, mass_scale=1.0)
            for m in (0.7, 1.3):
                other = _rms_mm(rows, "dobmpc", current_speed_m_s=v, damping_scale=d, mass_scale=m)
                assert len(other) == len(base) > 0
                assert max(abs(o / b - 1.0) for o, b in zip(other, base, strict=True)) <= 0.03
    # Neither baseline reaches 1 cm, even in still water: their best runs.
    assert round(min(_rms_mm(rows, "mpc", current_speed_m_s=0.0))) == 198
    assert round(min(_rms_mm(rows, "pid", current_speed_m_s=0.0))) == 314
    assert min(_rms_mm(rows, "mpc") + _rms_mm(rows, "pid")) > 10.0
    # About 10 N of drag at the circle's speed (2 pi R / T) from X_|u|u of the sweep's world.
    world = yaml.safe_load((REPO / "configs" / "sweeps" / "envelope.yaml").read_text())["world"]
    speed = 2 * math.pi * 5.0 / 120.0
    assert speed == pytest.approx(0.26, abs=0.005)
    assert -world["X_uu"] * speed**2 == pytest.approx(10.0, abs=0.5)


# ---------------------------------------------------------------- the latency-steps sweep


def test_latency_paragraph() -> None:
    """The latency paragraph, from the latency-steps sweep's shipped results (per seed)."""
    rows = _rows("latency_steps")

    def rms(controller: str, latency: int, noise: float = 0.0) -> list[float]:
        return _rms_mm(rows, controller, latency_steps=latency, sensor_noise_scale=noise)

    assert [round(e, 1) for e in rms("dobmpc", 0)] == [0.6, 0.6]
    assert [round(e) for e in rms("dobmpc", 1)] == [35, 35]
    assert [round(e) for e in rms("mpc", 1)] == [24, 24]
    assert 255 <= min(rms("dobmpc", 2)) and round(max(rms("dobmpc", 2))) <= 261
    assert sorted(round(e) for e in rms("mpc", 2)) == [9, 10]
    ratios = [d / m for d, m in zip(rms("dobmpc", 2), rms("mpc", 2), strict=True)]
    assert 24.5 <= min(ratios) and max(ratios) < 29.5
    assert [round(e) for e in rms("dobmpc", 0, 1.0)] == [22, 22]
    assert 50.5 <= min(rms("mpc", 0, 1.0)) and max(rms("mpc", 0, 1.0)) < 55.5


# ---------------------------------------------------------------- the Monte Carlo sweep


def test_monte_carlo_paragraph() -> None:
    """The Monte Carlo line of the sweep section, from its shipped results."""
    spec = load_sweep(REPO / "configs" / "sweeps" / "monte_carlo.yaml")
    assert len(expand(spec)) == 200 and spec.settings.duration_s == 120.0
    rows = _rows("monte_carlo")

    def stats(controller: str) -> tuple[float, float]:
        e = _rms_mm(rows, controller)
        return float(np.median(e)), float(np.percentile(e, 95))

    assert [round(v, 2) for v in stats("dobmpc")] == [0.60, 0.76]
    assert [round(v) for v in stats("mpc")] == [56, 88]


# ---------------------------------------------------------------- the mismatch sweep


def test_mismatch_paragraph() -> None:
    """The paragraph under the mismatch table, from its shipped results."""
    spec = load_sweep(REPO / "configs" / "sweeps" / "mismatch.yaml")
    assert len(expand(spec)) == 108 and spec.settings.duration_s == 60.0
    rows = _rows("mismatch")

    def pick(**where: float) -> list[Row]:
        return [r for r in rows if all(float(r[k]) == v for k, v in where.items())]

    light = [r for r in rows if float(r["inertia_scale"]) <= 0.3 and r["added_mass_scale"] == 0]
    assert len(light) == 18 and {float(r["mass_scale"]) for r in light} == {0.5, 1.0, 2.0}
    holding = pick(inertia_scale=0.3, added_mass_scale=0.0, damping_scale=3.0)
    breaking = [r for r in light if r not in holding]
    assert len(breaking) == 15 and len(holding) == 3
    rms_mm = [float(r["pos_err_rms_m"]) * 1e3 for r in breaking]
    assert round(min(rms_mm)) == 77 and round(max(rms_mm) / 1e3, 1) == 5.2
    sat = [float(r["thrust_saturated_fraction"]) for r in breaking]
    assert round(100 * min(sat)) == 74 and round(100 * max(sat)) == 100
    held_mm = [float(r["pos_err_rms_m"]) * 1e3 for r in holding]
    assert 11.5 <= min(held_mm) and max(held_mm) < 14.5
    yaw_deg = [math.degrees(float(r["yaw_err_rms_rad"])) for r in holding]
    assert all(round(y, 1) == 1.1 for y in yaw_deg)
    sat_held = [float(r["thrust_saturated_fraction"]) for r in holding]
    assert 0.045 <= min(sat_held) and max(sat_held) < 0.105
    others = [r for r in rows if r not in light]
    others_yaw = [math.degrees(float(r["yaw_err_rms_rad"])) for r in others]
    assert max(y for y in others_yaw) * 100 <= max(yaw_deg) * 10  # "a hundred times"
    others_mm = [float(r["pos_err_rms_m"]) * 1e3 for r in others]
    assert round(max(others_mm), 1) == 11.8
    assert all(float(r["damping_scale"]) == 3.0 for r in others if float(r["pos_err_rms_m"]) > 0.01)
    # With the paper's added mass in, the effective yaw inertia 2 x 0.1 + 3.3 > 2 kg m^2.
    vehicle = yaml.safe_load((REPO / "configs" / "vehicles" / "paper.yaml").read_text())
    assert vehicle["controller"]["rigid_body"]["inertia_z_kg_m2"] == 2.0
    assert TruthParams().N_rdot == -3.3


def _alternation_shares(rows: list[Row]) -> list[int]:
    """The share [%] of steps alternating, from the guard's reason of each run."""
    shares = []
    for r in rows:
        found = re.search(
            r"alternating step to step on (\d+)% of the steps", str(r["guard_reason"])
        )
        assert found, r["guard_reason"]
        shares.append(int(found.group(1)))
    return shares


def test_mismatch_guard_paragraph() -> None:
    """The loop guard over the mismatch sweep, from the guard columns of its shipped results:
    every breaking run stopped at 3.1 s; 4 of the 90 others stopped, which hold the position
    with a thruster force alternating (0.5x mass, no added mass, 0.3x or 1x damping)."""
    rows = _rows("mismatch")
    assert all(r["guard_stopped"] is not None for r in rows), "the guard is not recorded"
    light = [r for r in rows if float(r["inertia_scale"]) <= 0.3 and r["added_mass_scale"] == 0]
    assert len(light) == 18 and all(r["guard_stopped"] for r in light)
    assert round(min(float(r["guard_stop_s"]) for r in light), 1) == 3.1
    assert round(max(float(r["guard_stop_s"]) for r in light), 1) == 3.1
    assert {r["guard_symptom"] for r in light} == {"limit_cycle"}
    channels = {str(r["guard_reason"]).split(" alternating")[0] for r in light}
    assert channels <= {"thruster 1 force", "thruster 2 force", "thruster 3 force",
                        "thruster 4 force", "D_hat yaw"} and "D_hat yaw" in channels  # fmt: skip
    others = [r for r in rows if r not in light]
    stopped = [r for r in others if r["guard_stopped"]]
    assert len(others) == 90 and len(others) - len(stopped) == 86 and len(stopped) == 4
    assert {float(r["mass_scale"]) for r in stopped} == {0.5}
    assert {float(r["added_mass_scale"]) for r in stopped} == {0.0}
    assert {float(r["damping_scale"]) for r in stopped} == {0.3, 1.0}
    assert {float(r["inertia_scale"]) for r in stopped} == {1.0, 3.0}
    rms_mm = [float(r["pos_err_rms_m"]) * 1e3 for r in stopped]
    assert round(min(rms_mm), 1) == 2.7 and round(max(rms_mm), 1) == 3.0
    assert {r["guard_symptom"] for r in stopped} == {"limit_cycle"}
    assert all(str(r["guard_reason"]).startswith("thruster") for r in stopped)
    shares = _alternation_shares(stopped)
    assert (min(shares), max(shares)) == (80, 100)
    times = [float(r["guard_stop_s"]) for r in stopped]
    assert round(min(times), 1) == 3.1 and round(max(times), 1) == 7.3
    g = GuardConfig()
    assert (g.alternation_thrust_n, g.alternation_window_s) == (10.0, 3.0)
    # 3.1 s: the earliest verdict, 30 reversals of 0.1 s steps after the first two changes.
    reversals = round(g.alternation_window_s / 0.1)
    assert round((reversals + 1) * 0.1, 1) == 3.1
    quiet = LoopGuard(g, thrust_min_n=-40.0, thrust_max_n=50.0, period_s=0.1)
    flip = [np.full(4, 30.0), np.full(4, -30.0)]
    first = next(
        k for k in range(100) if quiet.update(flip[k % 2], np.zeros(3), np.zeros(6)) is not None
    )
    assert round(first * 0.1, 1) == 3.1
    # 5 kg against the model's 10 kg: the truth at 0.5x mass with no added mass, the model
    # (the paper's vehicle file) with none.
    settings = load_sweep(REPO / "configs" / "sweeps" / "mismatch.yaml").settings
    assert settings.world.scaled(mass=0.5, added_mass=0.0).mass_kg == 5.0
    model = settings.controller.rigid_body
    assert (
        model
        == load_vehicle_config(REPO / "configs" / "vehicles" / "paper.yaml").controller.rigid_body
    )
    assert (model.mass_kg, model.added_mass[:2]) == (10.0, (0.0, 0.0))


# ---------------------------------------------------------------- the navigation sweeps


Cell = tuple[int, float, int, str, int]


def _navigation_rms_mm(name: str) -> dict[Cell, float]:
    """Mean position RMS [mm] per (latency [ms], rate [Hz], noise [cm], controller,
    compensation), as the table shows it."""
    groups: dict[Cell, list[float]] = {}
    for r in _rows(name):
        key = (
            round(float(r["position_latency_s"]) * 1e3),
            float(r["position_rate_hz"]),
            round(float(r["position_noise_m"]) * 1e2),
            str(r["controller"]),
            int(r["compensation"]),
        )
        groups.setdefault(key, []).append(float(r["pos_err_rms_m"]) * 1e3)
    return {k: float(np.mean(v)) for k, v in groups.items()}


def test_navigation_paragraphs() -> None:
    """The navigation section's prose, from the navigation and navigation_parts results."""
    runs_of = {"navigation": 216, "navigation_parts": 64}
    for name, runs in runs_of.items():
        spec = load_sweep(REPO / "configs" / "sweeps" / f"{name}.yaml")
        assert len(expand(spec)) == runs and spec.settings.duration_s == 60.0
    e = _navigation_rms_mm("navigation")
    # 10 Hz, no noise: none 0.5 -> 60 (100 ms) -> 290 mm (200 ms); compensated 1-2 mm.
    assert round(e[(0, 10.0, 0, "dobmpc", 0)], 1) == 0.5
    assert round(e[(100, 10.0, 0, "dobmpc", 0)], -1) == 60
    assert round(e[(200, 10.0, 0, "dobmpc", 0)], -1) == 290
    assert all(0.95 <= e[(t, 10.0, 0, "dobmpc", 3)] < 2.05 for t in (100, 200))
    # On time at 10 Hz the compensation changes nothing (to the table's 0.1 mm).
    for noise in (0, 1, 2):
        on, off = e[(0, 10.0, noise, "dobmpc", 3)], e[(0, 10.0, noise, "dobmpc", 0)]
        assert round(on, 1) == round(off, 1)
    # The one cell up to 200 ms where the rule fails: 1.9 mm against 0.5 mm (3.7x), 25x
    # below the MPC baseline; with noise the rule holds up to 300 ms at every rate.
    late, on_time = e[(200, 10.0, 0, "dobmpc", 3)], e[(0, 10.0, 0, "dobmpc", 3)]
    assert (round(late, 1), round(on_time, 1)) == (1.9, 0.5)
    assert round(late / on_time, 1) == 3.7
    assert 25.0 <= e[(200, 10.0, 0, "mpc", 0)] / late < 26.0  # "still 25 times below"
    assert navigation.WITHIN_FACTOR == 3.0
    table = navigation.navigation_table(_rows("navigation"), "navigation.yaml")
    failing = [
        tuple(c.strip() for c in line.split("|")[1:4])
        for line in table.splitlines()
        if line.startswith("| ") and line.rstrip(" |").endswith("(3x)")
    ]
    assert [f for f in failing if int(f[0]) <= 200] == [("200", "10", "0")]
    assert all(f[2] == "0" for f in failing)
    # navigation_parts at 150 ms: prediction alone 16-97 mm, both 1.4-3.8 mm; on time at
    # 5 Hz without noise the pairing costs 0.7 -> 1.2 mm.
    p = _navigation_rms_mm("navigation_parts")
    alone = [v for (t, _, _, c, k), v in p.items() if (t, c, k) == (150, "dobmpc", 2)]
    assert 15.5 <= min(alone) and 97.0 <= max(alone) < 98.0
    both = [v for (t, _, _, c, k), v in p.items() if (t, c, k) == (150, "dobmpc", 3)]
    assert (round(min(both), 1), round(max(both), 1)) == (1.4, 3.8)
    assert round(p[(0, 5.0, 0, "dobmpc", 0)], 1) == 0.7
    assert round(p[(0, 5.0, 0, "dobmpc", 1)], 1) == 1.2
