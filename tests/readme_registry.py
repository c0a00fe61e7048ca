"""Which test holds each number of README.md (see tests/readme_figures.py for the rule).

One line per figure, or per group of figures with one holder: the README's text around it
(whitespace collapsed to single spaces) with the figure in braces, the test that asserts it,
and the band that test asserts. A number that is no quantity (an equation number, an id, a
version) is registered with `name` and the reason. Keep the lines in the README's order,
one block per README section.
"""

from __future__ import annotations

import math

from tests.readme_bands import Band
from tests.readme_figures import Figure, held, name

E2E = "tests/integration/test_service_e2e.py::"
SAFETY = "tests/integration/test_service_safety.py::"
PAPER = "tests/unit/test_paper_scenario.py::test_seed_1_regression_figures"
CLAIMS = "tests/unit/test_readme_claims.py::"
SCENARIO = CLAIMS + "test_paper_scenario_is_the_default_scenario"
CONTROLLER = CLAIMS + "test_controller_facts"
DAEMON = CLAIMS + "test_daemon_and_safety_facts"
ENVELOPE = CLAIMS + "test_envelope_paragraph"
NAVIGATION = CLAIMS + "test_latency_paragraph"
MONTE_CARLO = CLAIMS + "test_monte_carlo_paragraph"
MISMATCH = CLAIMS + "test_mismatch_paragraph"
MISMATCH_GUARD = CLAIMS + "test_mismatch_guard_paragraph"
NAV_SWEEP = CLAIMS + "test_navigation_paragraphs"
WORLDS = CLAIMS + "test_world_files_facts"
IDENT = CLAIMS + "test_identification_facts"
BLUEROV2 = "tests/unit/test_bluerov2_model.py::"
SIM_CLI = "tests/integration/test_sim_cli.py::"
GUARD_E2E = "tests/integration/test_guard.py::"
GUARD_MAV = GUARD_E2E + "test_guard_stops_the_daemon_over_mavlink_within_10_s"
SIM_IDENTIFY = SIM_CLI + "test_sim_identify_in_process_then_tracks_the_circle"
SIM_IDENTIFY_MAV = SIM_CLI + "test_sim_identify_through_the_daemon_then_tracks_the_circle"
IDENTIFY_BOUNDS = "<= 2.5 mm, <= 0.05 deg, MPC >= 5x DOBMPC and >= 120 mm"
NAV_FLIGHTS = "tests/integration/test_navigation_flights.py::"
BENCH = "tests/integration/test_benchmarks.py::test_bench_meets_its_targets"
SITL_BENCH = "tests/integration/test_sitl_protocol.py::test_paper_scenario_of_120_s_runs_within_4_s_in_lockstep"  # noqa: E501
LATENCY = E2E + "test_latency_benchmark_meets_its_target"
DOB_MAV = E2E + "test_dobmpc_tracks_the_paper_circle"
MPC_MAV = E2E + "test_mpc_baseline_keeps_its_figures"
OBSERVER = "tests/unit/test_observer.py::test_implicit_observer_"
AUTOPILOT = "tests/unit/test_autopilot.py::"
SITL_FACTS = CLAIMS + "test_sitl_facts"
IDENTIFY_MODE = "tests/unit/test_identify_mode.py::"
IDENTIFY_DAEMON = "tests/integration/test_identify_daemon.py::test_identify_connect_fits_light_yaw_within_10_percent"  # noqa: E501
FOREIGN = "tests/integration/test_foreign_worlds.py::"
PILOT = "tests/integration/test_pilot.py::"
PILOT_IDLE = PILOT + "test_idle_daemon_flies_a_60_percent_forward_stick_and_release_is_neutral"
PILOT_RESTORE = PILOT + "test_restore_after_a_daemon_crash_gives_the_joystick_ardusubs_mixer_again"
FOREIGN_MAV = FOREIGN + "test_the_bluerov2_file_uncommissioned_on_foreign_over_mavlink"
FOREIGN_IN_PROCESS = (
    FOREIGN + "test_the_bluerov2_file_uncommissioned_on_each_foreign_world_in_process"
)
WORLD_TESTS = "tests/unit/test_worlds.py::"
FOREIGN_FIT = WORLD_TESTS + "test_the_fit_explains_each_foreign_worlds_held_out_motion"
FOREIGN_FIT_MX = "printed by the test, not held (per commanded newton: no truth in that form)"
FOREIGN_RESIDUAL = Band(
    "< 20",
    "result.pos_residual_rms_m",
    1e3,
    reason="one bound for the four worlds (1.9-10.5 mm): the held-out share is the check",
)
COMMISSIONING = CLAIMS + "test_commissioning_facts"
T200_SHEET = "a T200 data sheet's name (its supply voltage)"
EQ = "an equation or figure number of the paper"
MM = 1e3  # a figure in mm of a test's bound in m
# Checked bands (tests/readme_bands.py) shared by several figures.
QP_SAMPLE = Band("= 60", "osqp['qp_sample_size']")
TIMED = (
    "a target for this shared, loaded 2-core machine, not a band of the figure: the step time"
    " moves with the load; the test takes the best of up to three runs, the benchmark prints it"
)
STEP_P50 = Band("<= 2", "TIMING_TARGETS['step_time_ms_p50']", reason=TIMED)
STEP_P99 = Band("<= 20", "TIMING_TARGETS['step_time_ms_p99']", reason=TIMED)
STEP_MAX = Band("<= 100", "TIMING_TARGETS['step_time_ms_max']", reason=TIMED + "; = the period")
STEP_P50_TARGET = Band("<= 2", "TIMING_TARGETS['step_time_ms_p50']")
STEP_P99_TARGET = Band("<= 20", "TIMING_TARGETS['step_time_ms_p99']")
STEP_MAX_TARGET = Band("<= 100", "TIMING_TARGETS['step_time_ms_max']")
ACTIVE_SET = "a bound on DAQP's active-set changes, which are 1-2 on every scenario"
CLARABEL_DAQP = Band(
    "<= 1e-6",
    "daqp['first_input_vs_clarabel_max_n']",
    reason="the requirement on agreement, far above what DAQP reaches",
)
CLARABEL_OSQP = Band(
    "<= 1e-2",
    "osqp['first_input_vs_clarabel_max_n']",
    reason="OSQP stops at its 1e-5 tolerance; its polish does not always succeed",
)
PERCENT = 100.0  # a figure in % of a test's bound as a fraction
PAPER_REL = Band("<= 10", "abs(m['pos_err_rms_m'] * 1e3 / rms_mm - 1)", PERCENT)
FOREIGN_RMS = Band("2.7-5.1", "dob['pos_err_rms_m']", MM)
FOREIGN_YAW = Band("0.08-0.16", "np.degrees(dob['yaw_err_rms_rad'])")
FOREIGN_MPC = Band("260-390", "mpc['pos_err_rms_m']", MM)
EXACT_FIT = Band(
    "< 0.1", "result.pos_residual_rms_m", MM, reason="the test's bound for an exact fit"
)
# The in-process figures of seed 1: the expected values test_seed_1_regression_figures holds
# each within 10 % (the run is deterministic).
IN_PROCESS_RMS = (("dobmpc", 0.56), ("mpc", 49.4), ("pid", 52.5))
IN_PROCESS_MAX = (("dobmpc", 1.77), ("mpc", 60.9), ("pid", 79.7))
IN_PROCESS_YAW = (("dobmpc", 0.0013), ("mpc", 1.29), ("pid", 0.019))
NOISE_FREE = Band(
    "<= 0.01",
    "max(errors.values())",
    PERCENT,
    reason="noise-free fits land far inside the test's hundredth of a percent (the requirement"
    " is 10 %): a bound that says the fit is exact, not a band of the figure",
)
NOISY_BLUEROV2 = Band(
    "<= 15",
    "max(errors.values())",
    PERCENT,
    reason="one bound for every parameter: the masses (0.44 %) fit better than the damping",
)
LIGHT_NOISY_MASS = Band("<= 1", "max((errors[n] for n in ('m_x', 'm_y')))", PERCENT)
LIGHT_NOISY_IZ = Band("<= 3", "errors['I_z']", PERCENT)
LIGHT_NOISY_ALL = Band("<= 20", "max(errors.values())", PERCENT)
UPLOAD = Band(
    "< 10",
    "min(elapsed)",
    reason="a timing on loopback on the shared machine (2.7-8.9 s as its load varied), on the"
    " best of three uploads",
)
LATENCY_TARGET = Band("= 5", "result['target_p99_ms']")
GUARD_LIMIT = Band("<= 10", "(t_ms[-1] - t_ms[0]) * 1e-3")
SOLVED = Band("= 100", "r['osqp_solved_fraction']", PERCENT)
# Facts of the shipped configuration, each read from its test's equality.
RADIUS = Band("= 5", "s.trajectory.radius_m")
DT = Band("= 0.1", "s.controller.mpc.dt_s")
HORIZON = Band("= 10", "s.controller.mpc.horizon")
CURRENT_MIN = Band("= 0", "current.speed_min_m_s")
CURRENT_MAX = Band("= 0.1", "current.speed_max_m_s")
DURATION = Band("= 120", "s.duration_s")
SEED = Band("= 1", "s.seed")
WINDOW = (Band("= 30", "s.steady_window_s[0]"), Band("= 120", "s.steady_window_s[1]"))
NEUTRAL = Band("= 1500", "PWM_NEUTRAL_US")
MODES = tuple(
    Band(
        f"= {i}", f"[m.value for m in (Mode.IDLE, Mode.TRACKING, Mode.HOLDING, Mode.STOPPING)][{i}]"
    )
    for i in range(4)
)
RC_CHANNEL = tuple(
    Band(f"= {c}", f"[o.rc_channel for o in outputs][{i}]") for i, c in enumerate((11, 12, 14, 13))
)
MOTOR = tuple(
    Band(f"= {m}", f"[o.servo_output for o in outputs][{i}]") for i, m in enumerate((1, 2, 4, 3))
)
DOB_RMS = Band("<= 0.8", "m['pos_err_rms_m']", MM)
DOB_MAX = Band("<= 2.5", "m['pos_err_max_m']", MM)
DOB_YAW = Band("<= 0.005", "m['yaw_err_rms_deg']")
IDENTIFIED_RMS = Band("<= 2.5", "dob['pos_err_rms_m']", MM)
IDENTIFIED_YAW = Band(
    "<= 0.05",
    "np.degrees(dob['yaw_err_rms_rad'])",
    reason="the two worlds share one bound (light_yaw 0.033 deg); the requirement is 0.1 deg",
)
IDENTIFIED_MPC = Band(">= 120", "mpc['pos_err_rms_m']", MM)
IDENTIFIED_RATIO = Band(">= 5", "mpc['pos_err_rms_m'] / dob['pos_err_rms_m']")
GUARD_STOP = Band(
    "<= 10",
    "(t_ms[-1] - t_ms[0]) * 1e-3",
    reason="the requirement (stopped within 10 s), not a band of the figure; 3.1 s is the"
    " earliest the limit-cycle symptom can fire",
)
CONFIG = "= the shipped configuration"
# Each end of OSQP's iteration bands (p50, p99) per scenario, as the bench paragraph lists them.
OSQP_BANDS = tuple(
    (scenario, i, j, f"= {v}")
    for scenario, bands in (
        ("paper's model", ((23, 27), (30, 40))),
        ("BlueROV2 model", ((23, 27), (80, 90))),
        ("recorded flight", ((28, 32), (180, 220))),
    )
    for i, band in enumerate(bands)
    for j, v in enumerate(band)
)
ENVELOPE_SCALE = Band("= 30", "[round(100 * (s - 1.0)) for s in axes['mass_scale']][2]")
NAV_DURATION = Band("= 60", "spec.settings.duration_s")
NO_FALLBACK = Band("= 0", "m['fallbacks']")  # a solver failure is a fallback step
ONE_CM = Band("= 1", "pos_std_m=", 100.0)  # the test's noise
FIVE_HZ = "the test's rate (sample_every=2 of the 10 Hz log: a quotient, not read)"
ZERO_TERM = (
    "a figure the test prints; it holds it under 1e-4 of the quadratic term's force (a bound"
    " computed from the world: not a number)"
)
CELL = "a cell of the sweep (the key or filter the test selects the rows by): not a bound"
CELL_RULE = "the test's rule for a cell (an RMS within 1 cm, in _within_1cm_up_to): not a bound"
HOLDS_1CM = {d: Band(f"= {v}", f"_within_1cm_up_to(rows, {d})[0]") for d, v in
             ((0.7, 0.5), (1.0, 0.3), (1.3, 0.2))}  # fmt: skip
ONE_CM_COUNTS = {
    d: (
        Band("= 3", f"_within_1cm_up_to(rows, {d})[1]"),
        Band("= 6", f"_within_1cm_up_to(rows, {d})[2]"),
    )
    for d in (1.0, 1.3)
}
PAPER_INERTIA = Band("= 2", "vehicle['controller']['rigid_body']['inertia_z_kg_m2']")
ALTERNATION_WINDOW = Band("= 3", "g.alternation_window_s")
WITHIN_FACTOR = Band("= 3", "navigation.WITHIN_FACTOR")
START = (
    Band("= 0.2", "s.eta0[0]"),
    Band("= 0.5", "s.eta0[1]", scale=-1.0),
    Band("= 10", "s.eta0[2]", scale=180.0 / math.pi),
)
LIGHT_YAW = Band("= 0.13", "light['inertia_z_kg_m2'] / paper['inertia_z_kg_m2']")
LIGHT_MASS = Band("= 1.6", "light['mass_kg'] / paper['mass_kg']")
STICK_60 = Band("= 60", "x=", scale=0.1)  # the test's stick: x=600 of 1000
PILOT_60 = (1380, 1380, 1620, 1620)  # ArduSub 4.7's outputs 1-4 at 60 % forward stick

FIGURES: tuple[Figure, ...] = (
    # Quick start
    held(
        "circle of radius {5} m, start [{0.2} m, -{0.5} m, {10} deg]",
        SCENARIO,
        (RADIUS, *START),
    ),
    held(
        "dt = {0.1} s, N = {10}, currents {0}..{0.1} m/s, {120} s)",
        SCENARIO,
        (DT, HORIZON, CURRENT_MIN, CURRENT_MAX, DURATION),
    ),
    held(
        "or flies for more than {60} s.",
        CLAIMS + "test_ci_runs_the_quick_start",
        (Band("= 60", "float(limit.group(1))"),),
    ),
    name("von Benzon et al. {2022}, Table A1", "a publication year"),
    held(
        "m = {13.5} kg, I_z = {0.37} kg m^{2}, added mass {6.36} / {7.12} kg / {0.222} kg m^{2},"
        " linear surge damping {13.7} N s/m, quadratic damping {141} / {217} N s^{2}/m^{2} /"
        " {1.5} N m s^{2};",
        WORLDS,
        (
            *(Band("= 13.5", "blue['mass_kg']"), Band("= 0.37", "blue['inertia_z_kg_m2']"), None),
            *(
                Band("= 6.36", "blue['X_udot']", scale=-1.0),
                Band("= 7.12", "blue['Y_vdot']", scale=-1.0),
            ),
            *(Band("= 0.222", "blue['N_rdot']", scale=-1.0), None),
            *(Band("= 13.7", "blue['X_u']", scale=-1.0), Band("= 141", "blue['X_uu']", scale=-1.0)),
            *(Band("= 217", "blue['Y_vv']", scale=-1.0), None, None),
            *(Band("= 1.5", "blue['N_rr']", scale=-1.0), None),
        ),
    ),
    held("with {0.13}x yaw inertia, {1.6}x mass, no added mass", WORLDS, (LIGHT_YAW, LIGHT_MASS)),
    held(
        "| bluerov2, in-process | bluerov2 | {3.15} |",
        BLUEROV2 + "test_dobmpc_with_the_bluerov2_file_tracks_the_bluerov2_world",
        (Band("<= 3.5", "m['pos_err_rms_m']", MM),),
    ),
    held(
        "| bluerov2, MAVLink | bluerov2 | <= {10} |",
        SIM_CLI + "test_sim_against_another_world_and_vehicle_file",
        (Band("<= 10", "metrics['dobmpc']['pos_err_rms_m']", MM),),
    ),
    held(
        "| bluerov2, in-process | paper | >= {100} (thrust saturated on most steps) |",
        BLUEROV2 + "test_dobmpc_with_the_paper_file_loses_the_bluerov2_world",
        (Band(">= 100", "m['pos_err_rms_m']", MM),),
    ),
    held(
        '| bluerov2, MAVLink | paper | stopped within {10} s: "control unstable: ..." |',
        GUARD_MAV + "[bluerov2]",
        (GUARD_LIMIT,),
    ),
    held(
        '| light_yaw, MAVLink | paper | stopped within {10} s: "control unstable: ..." |',
        SIM_CLI + "test_sim_against_another_world_and_vehicle_file",
        (Band("<= 10", "stopped['stopped_at_s']"),),
    ),
    held(
        "| bluerov2, MAVLink | identified with `--identify` (base: paper) | {1.87} (yaw {0.021}"
        " deg) | {186} |",
        SIM_IDENTIFY_MAV + "[bluerov2]",
        (IDENTIFIED_RMS, IDENTIFIED_YAW, IDENTIFIED_MPC),
    ),
    held(
        "| light_yaw, MAVLink | identified with `--identify` (base: paper) | {2.17} (yaw {0.033}"
        " deg) | {201} |",
        SIM_IDENTIFY_MAV + "[light_yaw]",
        (IDENTIFIED_RMS, IDENTIFIED_YAW, IDENTIFIED_MPC),
    ),
    held("(seed {1}, {120} s, RMS over [{30} s, {120} s];", SCENARIO, (SEED, DURATION, *WINDOW)),
    # Foreign worlds (results/paper.md)
    held(
        "Truth over [{30} s, {120} s] of the paper's circle, seed {1}:",
        SCENARIO,
        (*WINDOW, SEED),
    ),
    held(
        "| foreign, MAVLink | {3.89} (max {15.5}) | {0.118} | {324} |",
        FOREIGN_MAV,
        (
            FOREIGN_RMS,
            "printed by the test, not held",
            FOREIGN_YAW,
            FOREIGN_MPC,
        ),
    ),
    *(
        held(
            f"| {world}, in-process | {{{rms}}} | {{{yaw}}} | {{{mpc}}} |",
            f"{FOREIGN_IN_PROCESS}[{world}]",
            (
                Band(f"= {rms}", f"IN_PROCESS['{world}'][0]", MM),
                Band(f"= {yaw}", f"IN_PROCESS['{world}'][1]"),
                Band(f"= {mpc}", f"IN_PROCESS['{world}'][2]", MM),
            ),
        )
        for world, rms, yaw, mpc in (
            ("t200_12v", "4.80", "0.024", "385"),
            ("sim_thrusters", "7.10", "0.041", "596"),
            ("bluff_body", "2.21", "0.042", "205"),
            ("foreign", "4.04", "0.095", "329"),
        )
    ),
    held(
        "over MAVLink DOBMPC {2.7}-{5.1} mm and {0.08}-{0.16} deg, MPC {260}-{390} mm (the max is"
        " printed, not held); in process each figure within 10 %",
        FOREIGN_MAV,
        (*(FOREIGN_RMS, FOREIGN_RMS, FOREIGN_YAW, FOREIGN_YAW, FOREIGN_MPC, FOREIGN_MPC),),
    ),
    held(
        "in process each figure within {10} %",
        FOREIGN_IN_PROCESS,
        (Band("<= 10", "abs(m['dobmpc']['pos_err_rms_m'] / dob_rms - 1)", PERCENT),),
    ),
    held(
        "the daemon's loop guard, {3.1}-{3.3} s after the start in both worlds)",
        GUARD_MAV,
        (GUARD_STOP, GUARD_STOP),
    ),
    held(
        "(<= {3.5} mm; >= 0.1 m and saturated",
        BLUEROV2 + "test_dobmpc_with_the_bluerov2_file_tracks_the_bluerov2_world",
        (Band("<= 3.5", "m['pos_err_rms_m']", MM),),
    ),
    held(
        "(<= 3.5 mm; >= {0.1} m and saturated",
        BLUEROV2 + "test_dobmpc_with_the_paper_file_loses_the_bluerov2_world",
        (Band(">= 0.1", "m['pos_err_rms_m']"),),
    ),
    held("`tests/integration/test_guard.py` in both worlds (<= {10} s)", GUARD_MAV, (GUARD_LIMIT,)),
    held(
        "in both worlds (<= {2.5} mm, <= {0.05} deg, MPC >= {5}x DOBMPC and >= {120} mm).)",
        SIM_IDENTIFY_MAV,
        (IDENTIFIED_RMS, IDENTIFIED_YAW, IDENTIFIED_RATIO, IDENTIFIED_MPC),
    ),
    # Commissioning a vehicle not shaped like the controller (README)
    held("over MAVLink (truth over [{30} s, {120} s]; written by", SCENARIO, WINDOW),
    # Results
    held("## Results (seed {1})", SCENARIO, (SEED,)),
    held("over t in [{30} s, {120} s] of trajectory time", SCENARIO, WINDOW),
    held("| position RMS [mm] | {0.55} |", DOB_MAV, (DOB_RMS,)),
    held(
        "| position RMS [mm] | 0.55 | {48.6} |", MPC_MAV, (Band("42-56", "m['pos_err_rms_m']", MM),)
    ),
    held(
        "| position RMS [mm] | 0.55 | 48.6 | {0.56} | {49.4} | {52.5} |",
        PAPER,
        tuple(Band(f"= {v}", f"figures['{c}'][0]") for c, v in IN_PROCESS_RMS),
    ),
    held("| position max [mm] | {1.68} |", DOB_MAV, (DOB_MAX,)),
    held(
        "| position max [mm] | 1.68 | {64.5} |", MPC_MAV, (Band("55-75", "m['pos_err_max_m']", MM),)
    ),
    held(
        "| position max [mm] | 1.68 | 64.5 | {1.77} | {60.9} | {79.7} |",
        PAPER,
        tuple(Band(f"= {v}", f"figures['{c}'][1]") for c, v in IN_PROCESS_MAX),
    ),
    held("| yaw RMS [deg] | {0.0037} |", DOB_MAV, (DOB_YAW,)),
    held(
        "| yaw RMS [deg] | 0.0037 | {1.29} (steady) |",
        MPC_MAV,
        (Band("1.15-1.45", "m['yaw_err_rms_deg']"),),
    ),
    held(
        "(steady) | {0.0013} | {1.29} (steady) | {0.019} |",
        PAPER,
        tuple(Band(f"= {v}", f"figures['{c}'][2]") for c, v in IN_PROCESS_YAW),
    ),
    held("| solver failures | {0} | 0 |", DOB_MAV, (NO_FALLBACK,)),
    held("| solver failures | 0 | {0} |", MPC_MAV, (NO_FALLBACK,)),
    held(
        "| solver failures | 0 | 0 | {0} | {0} | - |",
        PAPER,
        (Band("= 0", "m['solver_failures']"),) * 2,
    ),
    name("As in the paper's Fig. {4}b", EQ),
    name("the paper's Fig. {4}a-c and {5};", EQ),
    held(
        "keeps a steady yaw error (-{1.29} deg mean)",
        PAPER,
        (Band("= 1.29", "np.degrees(runs['mpc', 1]['yaw_err_mean_rad'])", scale=-1.0),),
    ),
    held(
        "the T200 curve at {1} us resolution",
        CLAIMS + "test_pulse_widths_are_whole_us",
        (Band("= 1", "resolution_us"),),
    ),
    held("holds each in-process figure within {10} %", PAPER, (PAPER_REL,)),
    held(
        "(DOBMPC: RMS <= {0.8} mm, max <= {2.5} mm, yaw RMS <= {0.005} deg;",
        DOB_MAV,
        (DOB_RMS, DOB_MAX, DOB_YAW),
    ),
    held("the baseline within about {15} %", MPC_MAV, "42-56 mm, 55-75 mm, 1.15-1.45 deg"),
    held(
        "DOBMPC's max was {1.61}-{1.72} mm and its yaw RMS {0.0033}-{0.0037} deg",
        DOB_MAV,
        (DOB_MAX, DOB_MAX, DOB_YAW, DOB_YAW),
    ),
    # Benchmark
    held("over the {1200} steps of the paper's circle", BENCH, (Band("= 1200", "s['steps']"),)),
    held("On a sample of {60} QPs of each solver", BENCH, (QP_SAMPLE,)),
    name("(interior point, tolerance {1e-10})", "a setting of rov_companion/lab/bench.py"),
    name("x86_64, {2} cores, shared with other work, load average {9.5}):", "the machine"),
    *(
        held(
            f"| {scenario} | daqp | {{{p50}}} / {{{p99}}} / {{{mx}}} | {{{q50}}} / {{{q99}}} |"
            f" {{{i50}}} / {{{i99}}} / {{{imax}}} |",
            BENCH,
            (
                *(STEP_P50, STEP_P99, STEP_MAX),
                *("printed: the test checks no QP solve time",) * 2,
                Band("<= 2", "daqp['iterations_p50']", reason=ACTIVE_SET),
                Band("<= 5", "daqp['iterations_p99']", reason=ACTIVE_SET),
                "printed, not held",
            ),
        )
        for scenario, p50, p99, mx, q50, q99, i50, i99, imax in (
            ("paper's model", "0.271", "0.374", "0.60", "0.139", "0.187", "1", "1", "12"),
            ("BlueROV2 model", "0.274", "0.508", "1.12", "0.140", "0.244", "1", "1", "17"),
            ("recorded flight", "0.237", "0.389", "1.08", "0.132", "0.235", "1", "2", "14"),
        )
    ),
    *(
        held(
            f"| {scenario} | osqp | {{{p50}}} / {{{p99}}} / {{{mx}}} | {{{q50}}} / {{{q99}}} |"
            f" {{{i50}}} / {{{i99}}} / {imax} |",
            BENCH,
            (
                *("printed: the test's timing targets are DAQP's",) * 5,
                Band(band50, f"OSQP_ITERATIONS[{scenario!r}][0]"),
                Band(band99, f"OSQP_ITERATIONS[{scenario!r}][1]"),
                *held_max,
            ),
        )
        for scenario, p50, p99, mx, q50, q99, i50, i99, imax, band50, band99, held_max in (
            (
                "paper's model",
                "0.472",
                "0.755",
                "5.26",
                "0.279",
                "0.423",
                "25",
                "35",
                "{740}",
                "23-27",
                "30-40",
                ("printed, not held",),
            ),
            (
                "BlueROV2 model",
                "0.520",
                "0.983",
                "5.62",
                "0.330",
                "0.715",
                "25",
                "85",
                "{875}",
                "23-27",
                "80-90",
                ("printed, not held",),
            ),
            (
                "recorded flight",
                "0.458",
                "2.036",
                "52.8",
                "0.299",
                "1.805",
                "30",
                "200",
                "1405",  # held by test_bench_from_log_on_the_shipped_flight (below)
                "28-32",
                "180-220",
                (),
            ),
        )
    ),
    held(
        "(they move with the machine's load; at the default priority",
        BENCH,
        "printed by the command",
    ),
    held(
        "on every run: {1200} steps and no fallback step in each scenario, for both solvers; DAQP's"
        " iterations p50 <= {2} and p99 <= {5}; OSQP's p50 / p99 within {23}-{27} / {30}-{40}"
        " (paper's model), {23}-{27} / {80}-{90} (BlueROV2 model) and {28}-{32} / {180}-{220}"
        " (recorded flight); and the wide timing targets for a shared machine, DAQP's step p50"
        " <= {2} ms, p99 <= {20} ms and max <= {100} ms (the period)",
        BENCH,
        (
            Band("= 1200", "s['steps']"),
            Band("<= 2", "daqp['iterations_p50']"),
            Band("<= 5", "daqp['iterations_p99']"),
            *(
                Band(stated, f"OSQP_ITERATIONS[{scenario!r}][{i}][{j}]")
                for scenario, i, j, stated in OSQP_BANDS
            ),
            STEP_P50_TARGET,
            STEP_P99_TARGET,
            STEP_MAX_TARGET,
        ),
    ),
    held(
        "| 30 / 200 / {1405} |",
        "tests/integration/test_benchmarks.py::test_bench_from_log_on_the_shipped_flight",
        (Band(">= 1000", "s['solvers']['osqp']['iterations_max']"),),
    ),
    held(
        "({60} QPs per scenario and solver): DAQP's first input within {9.3e-8} N (paper's model),"
        " {1.5e-9} N (BlueROV2 model) and {4.9e-9} N (recorded flight) of Clarabel's, OSQP's within"
        " {9.2e-8} N, {1.5e-3} N (one BlueROV2 QP where OSQP stops at its tolerance) and {5.0e-9}"
        " N; the test requires {1e-6} N for DAQP, {1e-2} N for OSQP (whose tolerance is 1e-5",
        BENCH,
        (
            QP_SAMPLE,
            *(CLARABEL_DAQP,) * 3,
            *(CLARABEL_OSQP,) * 3,
            Band("<= 1e-6", "daqp['first_input_vs_clarabel_max_n']"),
            Band("<= 1e-2", "osqp['first_input_vs_clarabel_max_n']"),
        ),
    ),
    held(
        "OSQP (whose tolerance is {1e-5}",
        CONTROLLER,
        (Band("= 1e-5", "MpcParams.osqp_eps_abs"),),
    ),
    held(
        "SLSQP: {44} of the {60} paper's QPs without success (the test: {40}-{46}), its solve many"
        " times the whole controller step (the test: at least {10}x)",
        BENCH,
        (
            Band("40-46", "r['slsqp']['failures']"),
            QP_SAMPLE,
            None,
            None,
            Band(">= 10", "r['slsqp']['over_controller_step_p50']"),
        ),
    ),
    held(
        "figures equal to {1e-6}). How",
        "tests/unit/test_solver_closed_loop.py::test_daqp_and_osqp_give_the_papers_figures_alike",
        (Band("<= 1e-6", "abs(daqp - osqp)"),),
    ),
    held(
        "DAQP's iterations (p50 <= {2}, held by the same test)",
        BENCH,
        (Band("<= 2", "r['compensated']['iterations_p50']"),),
    ),
    held(
        "average {1.14}), DAQP's whole step took {0.152} / {0.215} ms p50 / p99 on the paper's"
        " model, {0.149} / {0.204} ms on the BlueROV2 model, {0.134} / {0.195} ms on the"
        " recorded flight and {0.133} / {0.180} ms on the foreign-world flight (OSQP: {0.264} /"
        " {0.381}, {0.268} / {0.549}, {0.274} / {1.134} and {0.249} / {1.733} ms), and the"
        " compensated step {0.190} / {0.261} ms against the plain {0.157} / {0.220} ms timed in"
        " the same loop",
        BENCH,
        ("printed by the command, not held",) * 21,
    ),
    held(
        "In the run above: {0.446} / {0.752} ms p50 / p99 against the plain {0.271} ms (printed).",
        BENCH,
        ("printed by the command, not held",) * 3,
    ),
    name("(exit {2}, `not a step log", "an exit code"),
    held(
        "(its maximum above {1000} iterations, held by",
        "tests/integration/test_benchmarks.py::test_bench_from_log_on_the_shipped_flight",
        (Band(">= 1000", "s['solvers']['osqp']['iterations_max']"),),
    ),
    held(
        "(within {1e-4} N, the log's rounding)",
        "tests/unit/test_bench_replay.py::test_the_replayed_flight_gives_the_logged_forces",
        (Band("<= 1e-4", "np.max(np.abs(forces - logged))"),),
    ),
    held("a steady p99 of {5} ms or less", LATENCY, (LATENCY_TARGET,)),
    held("of up to three {20} s runs", LATENCY, (Band("= 20", "LATENCY_RUN_S"),)),
    held(
        "holds the best p99 within {50} ms, which load does not explain",
        LATENCY,
        (Band("<= 50", "best", reason="a blocked loop, not the target: the docstring's argument"),),
    ),
    held(
        "beside `stress-ng --cpu 2` the best run gave {5.51} ms.",
        LATENCY,
        ("printed by the test (the whole suite beside stress-ng), not held",),
    ),
    # The web page
    held(
        "random, mode {600})",
        "tests/unit/test_web_monitor.py::test_token_file_is_made_private_once_and_read_back",
        "= 0o600",
    ),
    held(
        "the answer is {401} and nothing",
        "tests/integration/test_web.py::test_command_without_token_is_refused_and_changes_nothing",
        (Band("= 401", "status"),),
    ),
    held(
        "daemon's mode within {1} s:",
        "tests/integration/test_web.py::test_page_in_chromium",
        (Band("<= 1", "MODE_SHOWN_WITHIN_S"),),
    ),
    name("page open in {5} headless Chromium browsers", "the command's option"),
    name("at nice {19} (`--browser-nice`)", "the command's option"),
    held("a steady p99 of {5} ms or less. The benchmark", LATENCY, (LATENCY_TARGET,)),
    name("in real time on the machine's {2} cores", "the machine"),
    name("shared with other work (load average {8}-{10}): with the page open in {5}", "the load"),
    held(
        "browsers the steady latency p99 was {2.76} ms (max {4.83} ms; controller step p99"
        " {1.50} ms), each page redrawing its path plot {239}-{256} times in the {120} s; with no"
        " browser, {2.47} ms.",
        "tests/integration/test_web.py::test_web_latency_benchmark_runs_and_reports",
        "printed by the command with 5 browsers, not held: the test runs one browser and checks"
        " p99 <= 5 ms (meets_target) and redraws > 0",
    ),
    # The pilot's sticks
    name("are released), {4} identifying", "a protocol value (ground.Mode.IDENTIFYING)"),
    name("{5} manual (the pilot's sticks fly", "a protocol value (ground.Mode.MANUAL)"),
    name("ArduSub's channels {4}, {5} and {6};", "ArduSub's channels"),
    name("(HEARTBEAT `custom_mode` {5})", "a protocol value (ground.Mode.MANUAL)"),
    name("the group scaled into [-{1}, {1}];", "a formula"),
    held(
        "(exit code {3}), while the autopilot is armed",
        PILOT_RESTORE,
        (Band("= 3", "refused.returncode"),),
    ),
    name("load average about {8.8} on the shared {2}-core machine):", "the load and the machine"),
    held(
        "| idle daemon, {60} % forward stick: outputs {1}-{4} | {1380}, {1380}, {1620}, {1620} us"
        " (ArduSub {4.7} gives the same) | within {5} % of ArduSub's offset per thruster |",
        PILOT_IDLE,
        (
            STICK_60,
            *(None, None),
            *(Band(f"= {v}", f"ARDUSUB_60_FORWARD[{i}]") for i, v in enumerate(PILOT_60)),
            *(None, Band("<= 5", "abs(got - ardusub) / abs(ardusub - 1500)", PERCENT)),
        ),
    ),
    held(
        "| ... the vehicle | {8.37} m forward along its heading in {3} s, -{0.01} m across | more"
        " than {0.3} m forward, across under {0.3}x forward |",
        PILOT_IDLE,
        (
            Band("> 0.3", "along", reason="the test's requirement that the vehicle went forward"),
            Band("= 3", "STICK_HELD_S"),
            Band("< 0.3", "abs(across) / along", reason="the test's requirement of a straight run"),
            Band("> 0.3", "along"),
            Band("< 0.3", "abs(across) / along"),
        ),
    ),
    held(
        "| stick released: neutral | {200} ms after the last RC_CHANNELS with the stick |",
        PILOT_IDLE,
        (Band("<= 200", "neutral - last_held"),),
    ),
    held(
        "the stick's outputs {100} ms after the first RC_CHANNELS with it",
        PILOT + "test_takeover_while_tracking_within_one_period_and_no_resume",
        (Band("<= 100", "follows - first_with"),),
    ),
    held(
        "| RC_CHANNELS lost in manual | neutral {500} ms after the loss |",
        PILOT + "test_rc_channels_lost_while_manual_is_neutral_within_the_stale_periods",
        (Band("<= 500", "neutral - (last + PERIOD_MS)"),),
    ),
    held(
        "| position error RMS {0.43} mm over {10} s | <= {5} mm |",
        PILOT + "test_hold_here_after_manual_keeps_the_pose_within_5_mm",
        (
            Band("<= 5", "rms", MM, reason="the test's requirement; 0.35-0.43 mm measured"),
            Band("= 10", "HOLD_TO_S - HOLD_FROM_S"),
            Band("<= 5", "rms", MM),
        ),
    ),
    held(
        "| the {60} % forward stick gives {1380}, {1380}, {1620}, {1620} us through ArduSub's"
        " mixer |",
        PILOT_RESTORE,
        (
            STICK_60,
            *(Band(f"= {v}", f"ARDUSUB_60_FORWARD[{i}]") for i, v in enumerate(PILOT_60)),
        ),
    ),
    held(
        "every output within {1} us over {31} stick combinations",
        "tests/unit/test_manual.py::test_the_daemon_mixer_drives_each_output_as_the_sitls_ardusub_mixer",
        (Band("<= 1", "abs(pwm - ardusub)"), "= the test's cases (every 7th of 216)"),
    ),
    # Install on BlueOS
    name("Python {3.11} slim", "a version"),
    name("Raspberry Pi ({32} and {64} bit)", "architectures"),
    name("mavlink-router on {127.0.0.1}.", "an address"),
    held(
        "telemetry every {0.5} s and the step log on",
        "tests/unit/test_blueos.py::test_default_config_serves_the_page_and_persists_in_config",
        (Band("= 0.5", "config.telemetry.period_s"),),
    ),
    name("`RC_OVERRIDE_TIME` <= {1} s).", "advice"),
    name("(removed in {3.13})", "a version"),
    # Robustness sweeps: configs/sweeps/results/*/results.csv
    name("a SHA-{256} prefix over the sources", "a hash's name"),
    held(
        "({200} runs of {120} s, random current",
        MONTE_CARLO,
        (Band("= 200", "len(expand(spec))"), Band("= 120", "spec.settings.duration_s")),
    ),
    held(
        "RMS {0.60} / {0.76} mm, MPC {56} / {88} mm.",
        MONTE_CARLO,
        (
            Band("= 0.60", "[round(v, 2) for v in stats('dobmpc')][0]"),
            Band("= 0.76", "[round(v, 2) for v in stats('dobmpc')][1]"),
            Band("= 56", "[round(v) for v in stats('mpc')][0]"),
            Band("= 88", "[round(v) for v in stats('mpc')][1]"),
        ),
    ),
    held(
        "currents {0} to {1} m/s, mass and damping +-{30} %",
        ENVELOPE,
        (Band("= 0", "min(speeds_m_s)"), Band("= 1", "max(speeds_m_s)"), ENVELOPE_SCALE),
    ),
    held("delete it to recompute, {540} runs)", ENVELOPE, (Band("= 540", "len(expand(spec))"),)),
    held(
        "DOBMPC holds {1} cm in every run ({6} per damping and speed) up to {0.5} m/s",
        ENVELOPE,
        (CELL_RULE, Band("= 6", "_within_1cm_up_to(rows, 0.7)[2]"), HOLDS_1CM[0.7]),
    ),
    held(
        "damping is {30} % below the model's, up to {0.3} m/s with nominal damping ({3} of {6}"
        " runs at {0.4} m/s, none at {0.5} m/s) and up to {0.2} m/s with +{30} % damping "
        "({3} of {6} at {0.3} m/s). From {0.6} m/s",
        ENVELOPE,
        (
            *(CELL, HOLDS_1CM[1.0], *ONE_CM_COUNTS[1.0], CELL, CELL),
            *(HOLDS_1CM[1.3], CELL, *ONE_CM_COUNTS[1.3], CELL, CELL),
        ),
    ),
    held(
        "(in {1.5} % of the steps or more in the worst run of each cell; never up to {0.3} m/s)",
        ENVELOPE,
        (Band(">= 1.45", "f", PERCENT), CELL),
    ),
    held(
        "from {0.6} m/s (+{30} %), {0.7} m/s (nominal) or {1} m/s (-{30} %). +-{30} % mass",
        ENVELOPE,
        (
            *(Band("= 0.6", "metres_from_m_s[1.3]"), CELL, Band("= 0.7", "metres_from_m_s[1.0]")),
            *(Band("= 1", "metres_from_m_s[0.7]"), CELL, ENVELOPE_SCALE),
        ),
    ),
    held(
        "by less than {3} % up to {0.3} m/s.",
        ENVELOPE,
        (
            Band(
                "<= 3", "max(abs(o / b - 1.0) for o, b in zip(other, base, strict=True))", PERCENT
            ),
            CELL,
        ),
    ),
    held(
        "(about {10} N of drag at the circle's {0.26} m/s)",
        ENVELOPE,
        (Band("= 10", "-world['X_uu'] * speed ** 2"), Band("= 0.26", "speed")),
    ),
    held(
        "reaches {1} cm, even in still water (their best runs: {198} mm and {314} mm)",
        ENVELOPE,
        (
            Band("> 1", "min(_rms_mm(rows, 'mpc') + _rms_mm(rows, 'pid'))", 0.1),
            Band("= 198", "round(min(_rms_mm(rows, 'mpc', current_speed_m_s=0.0)))"),
            Band("= 314", "round(min(_rms_mm(rows, 'pid', current_speed_m_s=0.0)))"),
        ),
    ),
    held(
        "({108} runs of {60} s, DOBMPC",
        MISMATCH,
        (Band("= 108", "len(expand(spec))"), Band("= 60", "spec.settings.duration_s")),
    ),
    held(
        "with the yaw inertia at {0.3}x or {0.1}x and no added mass the loop breaks whatever the"
        " mass ({0.5}-{2}x): {77} mm to {5.2} m RMS with the thrusters saturated on {74}-{100} % of"
        " the steps in {15} of those {18} runs; in the other three ({0.3}x inertia, {3}x damping)"
        " the position stays at {12}-{14} mm but the yaw error is {1.1} deg RMS, a hundred times"
        " that of the holding runs, with thrust saturated on {5}-{10} % of the steps. Everywhere"
        " else DOBMPC holds within {11.8} mm, the runs above {10} mm being those with {3}x"
        " damping.",
        MISMATCH,
        (
            *(CELL, CELL, CELL, CELL),
            Band("= 77", "round(min(rms_mm))"),
            Band("= 5.2", "round(max(rms_mm) / 1e3, 1)"),
            Band("= 74", "round(100 * min(sat))"),
            Band("= 100", "round(100 * max(sat))"),
            *(Band("= 15", "len(breaking)"), Band("= 18", "len(light)")),
            *(Band("= 0.3", "inertia_scale="), Band("= 3", "damping_scale=")),
            *(Band(">= 11.5", "min(held_mm)"), Band("< 14.5", "max(held_mm)")),
            Band("= 1.1", "round(y, 1)"),
            *(Band(">= 4.5", "min(sat_held)", PERCENT), Band("< 10.5", "max(sat_held)", PERCENT)),
            Band("= 11.8", "round(max(others_mm), 1)"),
            CELL,
            Band("= 3", "float(r['damping_scale'])"),
        ),
    ),
    held(
        "inertia ({2} x {0.1} + {3.3} kg m^{2}) stays above the nominal {2} kg m^{2},",
        MISMATCH,
        (
            *(PAPER_INERTIA, CELL, Band("= 3.3", "TruthParams().N_rdot", scale=-1.0), None),
            *(PAPER_INERTIA, None),
        ),
    ),
    held(
        "The guard stops all {18} breaking runs, all at {3.1} s after the start ({3.1} s is the"
        " earliest its limit-cycle symptom can fire (its {3} s window of reversals full after the"
        " first two steps' changes; here on a thruster force or on D_hat yaw)): those loops"
        " oscillate from the start. It stays silent in {86} of the other {90}. The {4} of those"
        " it stops hold the position ({2.7}-{3.0} mm RMS) but not the"
        " thrust: {0.5}x mass with no added mass ({5} kg against the model's {10} kg) at {0.3}x"
        " or {1}x damping and {1}x or {3}x inertia,",
        MISMATCH_GUARD,
        (
            Band("= 18", "len(light)"),
            Band("= 3.1", "round(min(float(r['guard_stop_s']) for r in light), 1)"),
            Band("= 3.1", "round(first * 0.1, 1)"),
            ALTERNATION_WINDOW,
            Band("= 86", "len(others) - len(stopped)"),
            Band("= 90", "len(others)"),
            Band("= 4", "len(stopped)"),
            *(Band("= 2.7", "round(min(rms_mm), 1)"), Band("= 3.0", "round(max(rms_mm), 1)")),
            Band("= 0.5", "mass="),
            Band("= 5", "settings.world.scaled(mass=0.5, added_mass=0.0).mass_kg"),
            Band("= 10", "model.mass_kg"),
            *(CELL, CELL, CELL, CELL),
        ),
    ),
    held(
        "where a thruster force flips by {10} N or more from one step to the next on {80}-{100} %"
        " of the steps of {3} s; the guard stops them {3.1}-{7.3} s after the start.",
        MISMATCH_GUARD,
        (
            Band("= 10", "g.alternation_thrust_n"),
            *(Band("= 80", "min(shares)"), Band("= 100", "max(shares)")),
            ALTERNATION_WINDOW,
            *(Band("= 3.1", "round(min(times), 1)"), Band("= 7.3", "round(max(times), 1)")),
        ),
    ),
    held(
        "with one {100} ms step of measurement delay its error rises from {0.6} mm to {35} mm,"
        " worse than the plain MPC's {24} mm, and at two steps to {255}-{261} mm",
        NAVIGATION,
        (
            CELL,
            Band("= 0.6", "[round(e, 1) for e in rms('dobmpc', 0)][0]"),
            Band("= 35", "[round(e) for e in rms('dobmpc', 1)][0]"),
            Band("= 24", "[round(e) for e in rms('mpc', 1)][0]"),
            Band(">= 255", "min(rms('dobmpc', 2))"),
            Band("<= 261", "round(max(rms('dobmpc', 2)))"),
        ),
    ),
    held(
        "is at {9}-{10} mm, {25}-{29} times better",
        NAVIGATION,
        (
            Band("= 9", "sorted(round(e) for e in rms('mpc', 2))[0]"),
            Band("= 10", "sorted(round(e) for e in rms('mpc', 2))[1]"),
            Band(">= 24.5", "min(ratios)"),
            Band("< 29.5", "max(ratios)"),
        ),
    ),
    held(
        "error is {22} mm (MPC {51}-{55} mm)",
        NAVIGATION,
        (
            Band("= 22", "[round(e) for e in rms('dobmpc', 0, 1.0)][0]"),
            Band(">= 50.5", "min(rms('mpc', 0, 1.0))"),
            Band("< 55.5", "max(rms('mpc', 0, 1.0))"),
        ),
    ),
    # Commissioning (operator/commissioning.md)
    held(
        "feedback linearisation, {1} rad/s in surge and sway, {1.5} rad/s in yaw)",
        IDENT,
        (Band("= 1", "lim.hold_bandwidth_rad_s[0]"), Band("= 1.5", "lim.hold_bandwidth_rad_s[2]")),
    ),
    held(
        "pass {60} % of their bounds",
        IDENT,
        (Band("= 60", "lim.high_use", PERCENT),),
    ),
    held("below {30} %. A light", IDENT, (Band("= 30", "lim.low_use", PERCENT),)),
    held(
        "a real excursion ({1.5} x a speed bound",
        IDENT,
        (Band("= 1.5", "IdentifyConfig().abort_factor"),),
    ),
    held("Every fourth {5} s segment", IDENT, (Band("= 5", "fit['segment_s'].default"),)),
    held(
        "refuses a model below {60} % on any axis",
        IDENT,
        (Band("= 60", "IdentifyConfig().min_explained", PERCENT),),
    ),
    held(
        "one lap of a circle of {1} m radius in {30} s from where it ended",
        COMMISSIONING,
        (Band("= 1", "options.radius_m"), Band("= 30", "options.circle_s")),
    ),
    held(
        "reports the tracking RMS after {10} s and how far its own {1} s prediction",
        COMMISSIONING,
        (
            Band("= 10", "vehicle_files.VALIDATION_SETTLE_S"),
            Band("= 1", "vehicle_files.VALIDATION_HORIZON_S"),
        ),
    ),
    held(
        "It passes with tracking RMS <= {20} mm, yaw RMS <= {0.5} deg and prediction RMS <="
        " {100} mm",
        COMMISSIONING,
        (
            Band("= 20", "bounds.tracking_rms_m", MM),
            Band("= 0.5", "round(math.degrees(bounds.yaw_rms_rad), 9)"),
            Band("= 100", "bounds.prediction_rms_m", MM),
        ),
    ),
    name("Exit code {0} when all passed; {3}, {4}, {5}, {6} when", "exit codes"),
    name("and exits {130} with `rov-companion: commission: interrupted", "an exit code (Ctrl-C)"),
    name(
        "thrusters' lag: with a lag of {50} ms the shipped loop is outside its margin",
        "the lag tests.margin_cost assumes (its input), not a measured figure",
    ),
    held(
        "(`MAV_CMD_USER_2`, {31011}; param1",
        COMMISSIONING,
        (Band("= 31011", "protocol.CMD_VEHICLE"),),
    ),
    name(
        "param1 {0} load `identify.output`, {1} store it as `commission.vehicle_file`, {2} back to"
        " the file it started with, {3} can it commission)",
        "protocol values (ground.protocol.VEHICLE_*)",
    ),
    # Identification by the daemon
    name("(HEARTBEAT `custom_mode` {4})", "a protocol value (ground.Mode.IDENTIFYING)"),
    name("and exits {0} only when the fit is accepted. The service", "an exit code"),
    held(
        "(`duration_s` <= {120},", IDENTIFY_MODE + "test_identify_section_is_strict", "= the check"
    ),
    held(
        "beyond `abort_factor` ({1.5}) x its limit",
        IDENT,
        (Band("= 1.5", "IdentifyConfig().abort_factor"),),
    ),
    held(
        "the world's {16} kg as the weighed rigid mass, a {60} s programme",
        IDENTIFY_DAEMON,
        (Band("= 16", "WEIGHED_MASS_KG"), Band("= 60", "DURATION_S")),
    ),
    held(
        "the effective masses within {1.2} % and the yaw inertia within {5.5} % of the truth's, the"
        " damping within {9.9} % (the linear sway damping, which trades off with the segments'"
        " currents, within {19.7} %)",
        IDENTIFY_DAEMON,
        (
            Band("<= 2", "max((errors[n] for n in ('m_x', 'm_y')))", PERCENT),
            Band("<= 8", "errors['I_z']", PERCENT),
            Band("<= 15", "max((v for n, v in errors.items() if n != 'd_v'))", PERCENT),
            Band("<= 25", "errors['d_v']", PERCENT),
        ),
    ),
    held(
        "DOBMPC {2.17} mm position RMS and {0.033} deg yaw RMS over [30 s, 120 s], the MPC"
        " baseline {201} mm",
        SIM_IDENTIFY_MAV + "[light_yaw]",
        (IDENTIFIED_RMS, IDENTIFIED_YAW, IDENTIFIED_MPC),
    ),
    held("yaw RMS over [{30} s, {120} s], the MPC", SCENARIO, WINDOW),
    held(
        "DOBMPC {1.87} mm and {0.021} deg, the MPC baseline {186} mm (the same test)",
        SIM_IDENTIFY_MAV + "[bluerov2]",
        (IDENTIFIED_RMS, IDENTIFIED_YAW, IDENTIFIED_MPC),
    ),
    # Identification: the foreign worlds
    held(
        "(rigid + added: {19.86} kg)",
        FOREIGN_FIT + "[bluerov2]",
        "= mass_kg - X_udot of configs/worlds/bluerov2.yaml (13.5 + 6.36 kg), as the test computes",
    ),
    held(
        "| bluerov2 (the fitted form) | {19.86} | {0.00} | {100} %, {100} %, {100} % |",
        FOREIGN_FIT + "[bluerov2]",
        (
            "m_x within 0.1 % of the truth (abs(error) < 1e-3)",
            EXACT_FIT,
            *(Band(">= 60", "min(result.validation.values())", PERCENT),) * 3,
        ),
    ),
    *(
        held(
            f"| {world} | {{{m_x}}} | {{{residual}}} | {{{s}}} %, {{{w}}} %, {{{y}}} % |",
            FOREIGN_FIT + f"[{world}]",
            (
                FOREIGN_FIT_MX,
                FOREIGN_RESIDUAL,
                *(Band(">= 60", "min(result.validation.values())", PERCENT),) * 3,
            ),
        )
        for world, m_x, residual, s, w, y in (
            ("t200_12v", "25.21", "1.88", "100", "100", "100"),
            ("sim_thrusters", "32.41", "10.48", "94", "93", "98"),
            ("bluff_body", "19.51", "6.56", "99", "99", "99"),
            ("foreign", "29.86", "7.73", "99", "96", "99"),
        )
    ),
    held(
        "with every axis at {60} % or more of the held-out motion, the bluerov2 row exact (m_x"
        " within {0.1} %, residual under {0.1} mm) and each foreign world's residual under {20} mm",
        FOREIGN_FIT,
        (
            Band(">= 60", "min(result.validation.values())", PERCENT),
            Band("< 0.1", "abs(error)", PERCENT),
            EXACT_FIT,
            Band("< 20", "result.pos_residual_rms_m", MM),
        ),
    ),
    name("on t200_12v (a {12} V battery)", T200_SHEET),
    name("give less than the {16} V curve's thrust", T200_SHEET),
    name("The fit before issue {25} (without", "an issue number"),
    held(
        "the world's drifting current, the {120} s programme,",
        IDENT,
        (Band("= 120", "lim.duration_s"),),
    ),
    held("truth RMS over [{30} s, {120} s], seed {1}) and prints", SCENARIO, (*WINDOW, SEED)),
    held("truth over [{30} s, {120} s], seed {1}) and writes", SCENARIO, (*WINDOW, SEED)),
    held(
        "The validation flight's {1} s prediction error",
        COMMISSIONING,
        (Band("= 1", "vehicle_files.VALIDATION_HORIZON_S"),),
    ),
    held(
        "DOBMPC tracks at {3.89} mm and {0.118} deg, the MPC baseline at {324} mm",
        FOREIGN_MAV,
        (FOREIGN_RMS, FOREIGN_YAW, FOREIGN_MPC),
    ),
    # Navigation sweeps
    name("from a DVL ({2}-{15} Hz)", "the sensors' published rates"),
    name("an instant {100}-{200} ms in the past.", "the sensors' published latency"),
    held(
        "position reports at {10} Hz that are {100} ms late take DOBMPC from {0.5} mm to {60} mm"
        " and {200} ms late to {290} mm",
        NAV_SWEEP,
        (
            *(CELL, CELL, Band("= 0.5", "round(e[0, 10.0, 0, 'dobmpc', 0], 1)")),
            Band("= 60", "round(e[100, 10.0, 0, 'dobmpc', 0], -1)"),
            *(CELL, Band("= 290", "round(e[200, 10.0, 0, 'dobmpc', 0], -1)")),
        ),
    ),
    held(
        "keeps it at {1}-{2} mm (table below)",
        NAV_SWEEP,
        (
            Band(">= 0.95", "e[t, 10.0, 0, 'dobmpc', 3]"),
            Band("< 2.05", "e[t, 10.0, 0, 'dobmpc', 3]"),
        ),
    ),
    held(
        "({216} runs of {60} s in-process:",
        NAV_SWEEP,
        (Band("= 216", "runs_of['navigation']"), NAV_DURATION),
    ),
    held(
        '("within {3}x of its zero-latency error and below every MPC and PID variant") holds in'
        " every cell up to {200} ms except one: at {10} Hz without noise, {200} ms late,"
        " compensated DOBMPC has {1.9} mm against {0.5} mm on time ({3.7}x), still {25} times"
        " below the MPC baseline. Without noise the zero-latency error is so small that the {3}x"
        " bound is the first to go; with {1}-{2} cm of noise it holds up to {300} ms at every"
        " rate.",
        NAV_SWEEP,
        (
            *(WITHIN_FACTOR, CELL, CELL, CELL),
            *(Band("= 1.9", "round(late, 1)"), Band("= 0.5", "round(on_time, 1)")),
            Band("= 3.7", "round(late / on_time, 1)"),
            Band("25-26", "e[200, 10.0, 0, 'mpc', 0] / late"),
            *(WITHIN_FACTOR, CELL, CELL, CELL),
        ),
    ),
    held(
        "`--out configs/sweeps/results/navigation_parts`; {64} runs)",
        NAV_SWEEP,
        (Band("= 64", "runs_of['navigation_parts']"),),
    ),
    held(
        "present force: {16}-{97} mm), both together are best ({1.4}-{3.8} mm at {150} ms).",
        NAV_SWEEP,
        (
            *(Band(">= 15.5", "min(alone)"), Band("97-98", "max(alone)")),
            *(Band("= 1.4", "round(min(both), 1)"), Band("= 3.8", "round(max(both), 1)")),
            CELL,
        ),
    ),
    held(
        "On time at {5} Hz the pairing costs a little ({0.7} -> {1.2} mm",
        NAV_SWEEP,
        (
            CELL,
            Band("= 0.7", "round(p[0, 5.0, 0, 'dobmpc', 0], 1)"),
            Band("= 1.2", "round(p[0, 5.0, 0, 'dobmpc', 1], 1)"),
        ),
    ),
    # Identification
    name("and the residual; exit {0} only when", "an exit code"),
    held(
        "the pose's spread within {3}x both the noise assumed",
        IDENT,
        (Band("= 3", "inspect.signature(identify.motionless).parameters['still_factor'].default"),),
    ),
    name("in one line saying which (exit {2};", "an exit code"),
    name("Fossen's {3}-DOF form", "a model's name"),
    held(
        "(the {9} parameters the controller's file takes)",
        IDENT,
        (Band("= 9", "len(identify.PARAMETERS)"),),
    ),
    held(
        "Below {60} % on any axis the model is refused",
        IDENT,
        (Band("= 60", "fit['min_explained'].default", PERCENT),),
    ),
    held("the log is cut into {5} s segments", IDENT, (Band("= 5", "fit['segment_s'].default"),)),
    name("Uncertainty: s^{2} (J^T J)^-{1} at the solution", "a formula"),
    held(
        "deviation exceeds {10} % (`--max-relative-std`)",
        IDENT,
        (Band("= 10", "fit['max_relative_std'].default", PERCENT),),
    ),
    name("`rigid_body.added_mass` [kg, kg, kg m^{2}]", "a unit"),
    name("= [m_x - m, m_y - m, {0}] and", "a formula"),
    held(
        "four frequencies each ({0.03}-{0.6} Hz)",
        IDENT,
        (Band("= 0.03", "min(freqs)"), Band("= 0.6", "max(freqs)")),
    ),
    held(
        "peak wrench {30} N, {30} N, {1.5} N m; speed {0.5} m/s and yaw rate {1.2} rad/s",
        IDENT,
        (
            *(Band("= 30", "lim.amplitude[0]"), Band("= 30", "lim.amplitude[1]")),
            *(Band("= 1.5", "lim.amplitude[2]"), Band("= 0.5", "lim.max_speed_m_s")),
            Band("= 1.2", "lim.max_yaw_rate_rad_s"),
        ),
    ),
    held("exciting); {4} m from the start", IDENT, (Band("= 4", "lim.max_distance_m"),)),
    held("duration <= {120} s. The amplitude", IDENT, (Band("= 120", "lim.duration_s"),)),
    held(
        "adapts per axis between {0.05} and {2} x that peak: down within a second when the axis"
        " uses more than {60} % of a speed, yaw-rate or distance bound, up over {8} s below {30} %",
        IDENT,
        (
            Band("= 0.05", "lim.min_scale"),
            Band("= 2", "lim.max_scale"),
            Band("= 60", "lim.high_use", PERCENT),
            Band("= 8", "lim.up_s"),
            Band("= 30", "lim.low_use", PERCENT),
        ),
    ),
    held(
        "(`tests/unit/test_identify.py`, {120} s programme,",
        IDENT,
        (Band("= 120", "lim.duration_s"),),
    ),
    held(
        "| every step, noise-free | {0.1} % (I_z; every parameter within it) | | <= {0.2} % |",
        "tests/unit/test_identify.py::test_noise_free_every_parameter_within_a_tenth_of_a_percent",
        (Band("<= 0.2", "max(errors.values())", PERCENT),) * 2,
    ),
    held(
        "| light_yaw | {5} Hz, {1} cm white noise | {0.84} % (m_x), {2.3} % (I_z) | {10.4} %"
        " (d_uu; d_u, d_v refused: they trade off with the segments' currents) | <= {1} % (m_x,"
        " m_y), <= {3} % (I_z), <= {20} % |",
        "tests/unit/test_identify.py::test_one_centimetre_noise_at_5_hz_masses_within_3_and_damping_within_20_percent",
        (
            *(FIVE_HZ, ONE_CM),
            *(LIGHT_NOISY_MASS, LIGHT_NOISY_IZ, LIGHT_NOISY_ALL),
            *(LIGHT_NOISY_MASS, LIGHT_NOISY_IZ, LIGHT_NOISY_ALL),
        ),
    ),
    held(
        "| bluerov2 | every step, noise-free | {0.0034} % (every parameter within it) | | <= {0.01}"
        " %; d_v, d_r ({0} in Table A1) at {2.0e-3} N s/m and {1.1e-6} N m s/rad |",
        "tests/unit/test_identify.py::test_bluerov2_world_noise_free_within_a_hundredth_of_a_percent",
        (NOISE_FREE, NOISE_FREE, "= Table A1", ZERO_TERM, ZERO_TERM),
    ),
    held(
        "| bluerov2 | {5} Hz, {1} cm white noise | {0.44} % | {10.4} % (d_uu); d_v, d_r ({0} in"
        " Table A1) refused | <= {15} % |",
        "tests/unit/test_identify.py::test_bluerov2_world_with_noise_and_its_zero_damping_terms_refused",
        (FIVE_HZ, ONE_CM, NOISY_BLUEROV2, NOISY_BLUEROV2, "= Table A1", NOISY_BLUEROV2),
    ),
    held(
        "| light_yaw, surge-only programme | {5} Hz, {1} cm |",
        "tests/unit/test_identify.py::test_surge_only_excitation_is_refused_with_the_reason",
        (FIVE_HZ, ONE_CM),
    ),
    held("in the world's {0}-{0.1} m/s current", WORLDS, (CURRENT_MIN, CURRENT_MAX)),
    held("over [{30} s, {120} s] and the MPC", SCENARIO, WINDOW),
    held("against the world's {16} kg, and", WORLDS, (Band("= 16", "light['mass_kg']"),)),
    held(
        "baseline's: {2.28} mm, {0.033} deg, MPC {204} mm; with `configs/worlds/bluerov2.yaml`"
        " {1.99} mm, {0.019} deg, MPC {191} mm (held by `tests/integration/test_sim_cli.py` in"
        " both worlds: <= {2.5} mm, <= {0.05} deg, MPC >= {5}x DOBMPC and >= {120} mm)",
        SIM_IDENTIFY,
        (IDENTIFIED_RMS, IDENTIFIED_YAW, IDENTIFIED_MPC) * 2
        + (IDENTIFIED_RMS, IDENTIFIED_YAW, IDENTIFIED_RATIO, IDENTIFIED_MPC),
    ),
    # Architecture
    held(
        "that no module is over {600} lines and no class over {400}",
        "tests/unit/test_layout.py::test_module_and_class_sizes",
        (Band("<= 600", "lines"), Band("<= 400", "size")),
    ),
    # The controller, as implemented
    name("step of eq. {7}-{8} at", EQ),
    held("at dt = {0.1} s chatters", SCENARIO, (DT,)),
    name("(band |xi| ~ (K1 dt/{2})^{2}, D_hat ripple of several m/s^{2})", "a formula"),
    held(
        "its ripple is below {1e-9} m/s^{2}",
        OBSERVER + "converges_to_a_constant_disturbance",
        (Band("< 1e-9", "np.max(np.abs(late))"), None),
    ),
    held(
        "varying at {0.02} m/s^{3} its error stays below {2e-3} m/s^{2}",
        OBSERVER + "follows_a_slowly_varying_disturbance",
        (Band("= 0.02", "amp * w"), None, Band("<= 2e-3", "np.max(np.abs(late[:, :2]))"), None),
    ),
    name("J(psi) M_hRB^-{1} B_h", "a formula"),
    name("(cos {2}psi, sin {2}psi)", "a formula"),
    name("thrust limits (eq. {15},", EQ),
    name("The dynamics (eq. {13}) are eliminated", EQ),
    name("the thrust limits (eq. {15}) and the slacks' signs", EQ),
    held(
        "[-{40}, {50}] N per thruster",
        CONTROLLER,
        (
            Band("= 40", "mpc.thrust_min_n", scale=-1.0),
            Band("= 50", "mpc.thrust_max_n"),
        ),
    ),
    name("The discs of eq. {14} and {16} are", EQ),
    held(
        "at most {7.6} % smaller in radius",
        CONTROLLER,
        (Band("= 7.6", "1.0 - math.cos(math.pi / mpc.polygon_sides)", PERCENT),),
    ),
    name("over stages {1}..N-{1}", "a formula"),
    held(
        "penalised by {100} s + {100} s^{2}:",
        CONTROLLER,
        (
            Band("= 100", "MpcParams.slack_weight"),
            Band("= 100", "MpcParams.slack_quadratic_weight"),
            None,
        ),
    ),
    held("the {1} cm terminal set", CONTROLLER, (Band("= 1", "mpc.eps_terminal[0]", scale=100.0),)),
    name("the feed-forward of eq. {11} alone (F_mpc = {0})", EQ),
    held(
        "the default is {45} deg",
        CONTROLLER,
        (Band("= 45", "math.degrees(current.direction_rad)"),),
    ),
    held(
        "(variance {0.01}) is held over {0.1} s",
        CONTROLLER,
        (Band("= 0.01", "current.noise_variance"), Band("= 0.1", "current.hold_s")),
    ),
    # The daemon
    held(
        "(system {1}, component {1})",
        DAEMON,
        (Band("= 1", "cfg.autopilot.system_id"), Band("= 1", "cfg.autopilot.component_id")),
    ),
    held("{0} idle (no overrides), {1} tracking, {2} holding", DAEMON, MODES[:3]),
    held("{3} stopping (neutral {1500} us", DAEMON, (MODES[3], NEUTRAL)),
    held(
        "default {255}/{191})",
        DAEMON,
        (
            Band("= 255", "service['identity']['system_id']"),
            Band("= 191", "service['identity']['component_id']"),
        ),
    ),
    name("QGC WPL {110}", "a file format's name"),
    held(
        "{10} {000} points upload in {2.7}-{8.9} s on loopback on the shared 2-core machine, as"
        " its load varied (the upload test requires under {10} s",
        "tests/integration/test_upload.py::"
        "test_10000_points_upload_in_a_few_seconds_and_arrive_exactly",
        (Band("= 10", "got['time_s'].shape[0]", 1e-3), None, UPLOAD, UPLOAD, UPLOAD),
    ),
    held(
        "(default {255}). With",
        DAEMON,
        (Band("= 255", "service['ground']['allowed_system_ids'][0]"),),
    ),
    name("({64} hex digits, or a passphrase hashed with SHA-{256}", "the key format"),
    name("mode {600}), the daemon", "a file mode"),
    name("(MAVLink {2}) and accepts", "a protocol version"),
    held("at most once per {5} s,", DAEMON, (Band("= 5", "REFUSAL_REPORT_S"),)),
    # Late position samples
    name("and come at {2}-{15} Hz; the daemon", "the sensors' published rates"),
    name("the STA observer (eq. {7}-{9}) runs on", EQ),
    name("each update integrating eq. {7} with the forces", EQ),
    name("in place of the measured actuation) with eq. {6} under", EQ),
    held("On time at {10} Hz they change nothing", NAV_SWEEP, (CELL,)),
    held(
        "in the fault flight with {50} ms (+-{20} ms) of UDP delay each way",
        "tests/integration/test_faults.py::test_udp_delay_50_ms_each_way_stays_stable",
        "= the flight's delay_s=0.05, jitter_s=0.02",
    ),
    held("applied one step ({100} ms) later", SCENARIO, (Band("= 100", "s.dt_s", 1e3),)),
    held(
        "`estimator.max_age_ms` if longer (shipped: {1000} ms, for a DVL)",
        CLAIMS + "test_navigation_facts",
        (Band("= 1000", 'shipped["estimator"]["max_age_ms"]'),),
    ),
    held(
        "(its `estimator.max_age_ms` of {1000} ms takes the preset's gaps; with the built-in "
        "{500} ms the daemon stops the flight on a stale position)",
        CLAIMS + "test_navigation_facts",
        (
            Band("= 1000", 'shipped["estimator"]["max_age_ms"]'),
            Band("= 500", "EstimatorParams().max_age_ms"),
        ),
    ),
    held(
        "The shipped file's {1000} ms fits a Water Linked A50 DVL",
        CLAIMS + "test_navigation_facts",
        (Band("= 1000", 'shipped["estimator"]["max_age_ms"]'),),
    ),
    held(
        "with {500} ms, the built-in default, that flight stops on a stale position), with",
        CLAIMS + "test_navigation_facts",
        (Band("= 500", "EstimatorParams().max_age_ms"),),
    ),
    held(
        "{5} periods for the rest.",
        CLAIMS + "test_navigation_facts",
        (Band("= 5", 'shipped["safety"]["stale_periods"]'),),
    ),
    held("the paper's circle, truth over [{30} s, {120} s]),", SCENARIO, WINDOW),
    held(
        "The flights step every {100} ms of vehicle time",
        NAV_FLIGHTS + "test_150_ms_late_every_100_ms",
        (Band("= 100", "np.median(periods_ms)"),),
    ),
    held(
        "differences), {5} Hz included;",
        NAV_FLIGHTS + "test_150_ms_late_5_hz_noisy_against_the_mpc_baseline",
        "the 5 Hz flights",
    ),
    held(
        "the `dvl` test holds at least {99} % of the ticks on time:",
        NAV_FLIGHTS + "test_dvl_preset_steps_every_100_ms",
        (Band(">= 99", "np.mean(periods_ms == 100.0)", PERCENT),),
    ),
    # Safety model
    held(
        "`RC_OVERRIDE_TIME` ({3} s by default,",
        SITL_FACTS,
        (Band("= 3", "defaults['RC_OVERRIDE_TIME']"),),
    ),
    held(
        "forever at -{1})",
        AUTOPILOT + "test_override_time_minus_one_holds_forever_and_zero_disables",
        (Band("= 1", "RC_OVERRIDE_TIME=", scale=-1.0),),
    ),
    held("ends in neutral ({1500} us for", DAEMON, (NEUTRAL,)),
    held(
        "`safety.link_return_window_s` ({10} s)",
        DAEMON,
        (Band("= 10", "cfg.safety.link_return_window_s"),),
    ),
    name("keep it at {1} s or less.", "advice"),
    name("real processes on {127.0.0.1} through", "an address"),
    name("on the shared {2}-core machine: when it is heavily loaded", "the machine"),
    # The loop guard
    held(
        "at a thrust limit on {90} % of the steps of {5} s while the position error is above"
        " {0.1} m and not shrinking; a force or D_hat axis reversing its step-to-step change on"
        " {80} % of the steps of {3} s, each change at least {10} N ({2} m/s^{2} for D_hat); or a"
        " position (yaw) error beyond {1} m ({0.5} rad)",
        CLAIMS + "test_guard_facts",
        (
            *(Band("= 90", "g.saturation_fraction", PERCENT), Band("= 5", "g.saturation_window_s")),
            *(
                Band("= 0.1", "g.saturation_error_m"),
                Band("= 80", "g.alternation_fraction", PERCENT),
            ),
            *(Band("= 3", "g.alternation_window_s"), Band("= 10", "g.alternation_thrust_n")),
            *(Band("= 2", "g.alternation_d_hat"), None),
            *(Band("= 1", "g.error_limit_m"), Band("= 0.5", "g.error_limit_rad")),
        ),
    ),
    held("(yaw inertia {0.13}x, mass {1.6}x, no added mass,", WORLDS, (LIGHT_YAW, LIGHT_MASS)),
    held(
        "it stopped the daemon within {10} s of the start",
        "tests/unit/test_guard.py::"
        "test_guard_fires_within_10_s_on_the_paper_file_in_a_world_light_in_yaw",
        (Band("<= 10", "hit[0]"),),
    ),
    held(
        "(`tests/integration/test_guard.py`, both worlds, limit {10} s).",
        GUARD_E2E + "test_guard_stops_the_daemon_over_mavlink_within_10_s",
        (GUARD_LIMIT,),
    ),
    held(
        "with {10} % loss each way",
        "tests/integration/test_faults.py::test_loss_10_percent_each_way_in_process",
        (Band("= 10", "LOSS_EACH_WAY", PERCENT),),
    ),
    held(
        "and with {50} +- {20} ms delay (the in-process fault tests,",
        "tests/integration/test_faults.py::test_delay_50_ms_each_way_in_process",
        (Band("= 50", "delay_s=", 1e3), Band("= 20", "jitter_s=", 1e3)),
    ),
    held(
        "corner at {0.5} m/s of current with mass and damping +-{30} % ({9} runs,",
        "tests/unit/test_guard.py::test_guard_is_silent_in_the_envelope_at_half_a_metre_per_second",
        (Band("= 0.5", "current_speed_m_s="), "the test's parameters (+-30 %, 3 x 3 cases)", None),
    ),
    # Running on a vehicle
    held(
        "--offline=yes`: exposure {1.2})",
        SAFETY + "test_systemd_unit_verifies_and_is_sandboxed",
        (Band("<= 1.2", "exposure"),),
    ),
    name("(root, mode {0600}: {64} hex digits", "the key file's format"),
    held(
        "(SCHED_FIFO {1}-{99}; null in",
        "tests/unit/test_config.py::test_mistakes_name_their_key",
        "0 and 100 refused",
    ),
    name("{20} in the BlueOS extension's file)", "a setting of blueos/defaults/service.yaml"),
    name("has no systemd as PID {1})", "a process id"),
    name("endpoint to {127.0.0.1}:{14770}", "an address"),
    held(
        "(RCIN9..RCIN16 = {59}..{66})",
        SITL_FACTS,
        (Band("= 59", "rcin[8]"), Band("= 66", "rcin[15]")),
    ),
    name("(MAVLink {2}, as the GCS system id", "a protocol version"),
    held(
        "`MAV_GCS_SYSID`, default {255}).",
        SITL_FACTS,
        (Band("= 255", "defaults['MAV_GCS_SYSID']"),),
    ),
    name("Channels {1}-{6} are ArduSub's pilot axes and {9}/{10} usually", "ArduSub's channels"),
    held("uses channels {11}-{14}", DAEMON, (RC_CHANNEL[0], RC_CHANNEL[2])),
    name("to {1} s or less. The paper's", "advice"),
    held(
        "paper thruster {1} -> motor {1}, {2} -> {2}, {3} -> {4}, {4} -> {3}, all reversed",
        DAEMON,
        (None, MOTOR[0], None, MOTOR[1], None, MOTOR[2], None, MOTOR[3]),
    ),
    name("on loopback on the shared {2}-core machine, as its load varied", "the machine"),
    held(
        "[--json]` listens to the autopilot for {3} s",
        CLAIMS + "test_check_and_power_on_facts",
        (Band("= 3", "inspect.signature(check_probe.observe).parameters['listen_s'].default"),),
    ),
    held(
        "it sends as system {254}, not the GCS id)",
        CLAIMS + "test_check_and_power_on_facts",
        (Band("= 254", "check_probe.CHECK_IDS[0]"),),
    ),
    held(
        "code: {0} all OK, {1} warnings only",
        CLAIMS + "test_check_and_power_on_facts",
        (Band("= 0", "check.EXIT_OK"), Band("= 1", "check.EXIT_WARN")),
    ),
    held(
        "`RC_OVERRIDE_TIME`), {3} at least one FAIL",
        CLAIMS + "test_check_and_power_on_facts",
        (Band("= 3", "check.EXIT_FAIL"),),
    ),
    held(
        "go nowhere), {2} it could not run.",
        CLAIMS + "test_check_and_power_on_facts",
        "= cli.main's error code",
    ),
    held(
        "and warns of `RC_OVERRIDE_TIME` {3} s and the {1} Hz rates;",
        CLAIMS + "test_check_and_power_on_facts",
        (
            Band("= 3", "{p.name: p.default for p in PARAMS}['RC_OVERRIDE_TIME']"),
            Band("= 1", "AutopilotConfig().stream_rate_hz"),
        ),
    ),
    name("`time_boot_ms` from {0}). The daemon", "a clock's origin"),
    held(
        "gone on for {0.5} s without the old one;",
        CLAIMS + "test_check_and_power_on_facts",
        (Band("= 0.5", "BootClockConfig().confirm_s"),),
    ),
    held(
        "is asked for again after {5} s.",
        CLAIMS + "test_check_and_power_on_facts",
        (Band("= 5", "SessionConfig.__dataclass_fields__['reboot_retry_s'].default"),),
    ),
    held(
        "an autopilot rebooted {1} s after its boot",
        "tests/integration/test_power_on.py::"
        "test_autopilot_rebooted_1_s_after_boot_is_seen_and_set_up_again",
        (Band("0.8-2.0", "uptimes[0]"),),
    ),
    # The SITL
    held(
        "system {1}/{1}, HEARTBEAT",
        SITL_FACTS,
        (Band("= 1", "SYSTEM_ID"), Band("= 1", "COMPONENT_ID")),
    ),
    name("channels {9}-{18} only in MAVLink {2},", "ArduSub's rule"),
    name("as seen on ArduSub {4.7}", "a version"),
    name("and MAVLink {2} signing", "a protocol version"),
    held(
        "(`clock.lockstep_step_s`, {0.1} s)",
        SITL_FACTS,
        (Band("= 0.1", "load_sitl_config(None).clock.lockstep_step_s"),),
    ),
    held(
        "runs the paper's {120} s scenario with a {10} Hz companion",
        SITL_BENCH,
        (Band("= 120", "report['simulated_s']"), "the companion's rate (1200 overrides in 120 s)"),
    ),
    held(
        "`tests/integration/test_lockstep_load.py` flies {25} s of the paper's circle",
        "tests/integration/test_lockstep_load.py::"
        "test_the_same_flights_give_the_same_figures_alone_and_beside_two_cpu_burners",
        (Band("= 25", "DURATION_S"),),
    ),
    held(
        "has been up {18} simulated seconds before its `start` (the set-up runs at {10}x)",
        SITL_FACTS,
        (
            Band("= 18", "sim_mavlink.FLIGHT_EKF_DELAY_S + sim_mavlink.SETTLE_S"),
            Band("= 10", "sim_mavlink.SETUP_SPEED"),
        ),
    ),
    held(
        "its target is {4} s of wall time (a real-time factor of {30})",
        SITL_BENCH,
        (Band("= 4", "report['budget_wall_s']"), "printed: the wall time's factor, not held"),
    ),
    held(
        "bounds the CPU time to {2} s (half the budget; about {1.1} s measured",
        SITL_BENCH,
        (Band("<= 2", "report['cpu_s']"), "printed by the test: the CPU seconds"),
    ),
    name(
        "on this {2}-core machine: {1415} passed and {1} failed in {1297} s",
        "a run's outcome as pytest printed it: the suite cannot hold its own run",
    ),
    held(
        "(the wall time there: {4.07} s beside",
        SITL_BENCH,
        ("printed by the test beside stress-ng --cpu 2 (wall time, not held)",),
    ),
    held(
        "position at {6} Hz +-{50} % (the A50",
        CLAIMS + "test_navigation_facts",
        (Band("= 6", "pos.rate_hz"), Band("= 50", "pos.irregularity", PERCENT)),
    ),
    name(
        "updates at {5}-{6} Hz at {1.5}-{14} m altitude, {4}-{15} Hz over its range",
        "a figure of the Water Linked DVL A50 documentation",
    ),
    held(
        "range mode), {150} ms + U[{0}, {50} ms] late",
        CLAIMS + "test_navigation_facts",
        (Band("= 150", "pos.latency_s", MM), None, Band("= 50", "pos.jitter_s", MM)),
    ),
    name(
        "example report is sent {189} ms after its `time_of_validity`; TCP adds about {4} ms, at"
        " most {13} ms)",
        "a figure of the DVL protocol document",
    ),
    held(
        "{2} % of reports lost; attitude {10} Hz on time",
        CLAIMS + "test_navigation_facts",
        (Band("= 2", "pos.dropout_probability", PERCENT), Band("= 10", "att.rate_hz")),
    ),
    name("scaled by U[{1} - a, {1} + a])", "a formula"),
    # The SITL's own thrusters, hydrodynamics of another form, worlds
    name("Blue Robotics T200 data at {16} V", T200_SHEET),
    held(
        "the controller's curve between {1200} and {1800} us, within {0.17} N of it",
        WORLD_TESTS + "test_the_default_thrusters_are_the_controllers_curve_away_from_its_ends",
        (
            Band("= 1200", "INNER_US[0]"),
            Band("= 1800", "INNER_US[1]"),
            Band("< 0.2", "np.max(np.abs(diff))"),
        ),
    ),
    name("scales the {16} V points to the {12} V sheet's extremes", T200_SHEET),
    held(
        "extremes ({36.4} N forward, {28.6} N reverse)",
        WORLD_TESTS + "test_the_12v_curve_has_the_12v_sheets_extremes_and_dead_band",
        (
            Band("= 36.4", "model.thrust_n(0, 1900)"),
            Band("= 28.6", "model.thrust_n(0, 1100)", scale=-1.0),
        ),
    ),
    name("(Fossen {2011}, eq. {6.51})", "a publication year and its equation number"),
    name("bluff-body drag {1}/{2} rho C_d A", "a formula"),
    name("on a battery sagged to {12} V", T200_SHEET),
    # Development
    name("(a measured figure of {0.55} mm to <= {0.8} mm, not to <= {10} mm;", "an example"),
)
