"""`rov-companion sim`: the paper's experiment in-process or over MAVLink, with metrics and plots.

The scenario comes from the command's flags (`rov_companion.lab.scenario`); each controller
flies it in process (`rov_companion.lab.in_process`: the SITL's truth model, no sockets) or
through the SITL, daemon and upload processes (`rov_companion.lab.sim_mavlink`), optionally
after identifying the vehicle; the metrics (`rov_companion.lab.sim_metrics`) are always
computed on the truth state, never on what the controller believed.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from rov_companion.control.controllers import ControllerParams
from rov_companion.control.delay import CompensationParams
from rov_companion.lab import sim_mavlink
from rov_companion.lab.in_process import identification_log, run_in_process
from rov_companion.lab.scenario import (
    PAPER_VEHICLE_FILE,
    STEADY_WINDOW_S,
    RunLog,
    Scenario,
    SimError,
    load_vehicle,
    load_world,
)
from rov_companion.lab.sim_metrics import format_table, run_metrics, write_plots
from sitl.navigation import NavigationConfig, StreamTiming
from sitl.sensors import SensorNoise


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The in-process scenario the `sim` flags describe (the paper's by default)."""
    from rov_companion.trajectory.files import load_trajectory
    from rov_companion.trajectory.validate import TrajectoryError

    try:
        trajectory = load_trajectory(Path(args.trajectory))
    except TrajectoryError as exc:
        raise SimError(str(exc)) from None
    duration = float(args.duration) if args.duration is not None else trajectory.duration_s
    if not np.isfinite(duration) or duration <= 0.0:
        raise SimError("give --duration for a trajectory without an end")
    world = load_world(args.world)
    truth = world.truth_params()
    if args.current_max is not None:
        truth = replace(truth, current=replace(truth.current, speed_max_m_s=args.current_max))
    controller = ControllerParams() if args.vehicle is None else load_vehicle(Path(args.vehicle))
    noise = None
    if args.noise_pos_m > 0.0 or args.noise_yaw_deg > 0.0:
        noise = SensorNoise(
            pos_m=float(args.noise_pos_m), yaw_rad=float(np.radians(args.noise_yaw_deg))
        )
    navigation = None
    if args.nav_pos_rate_hz > 0.0:
        try:
            timing = StreamTiming(rate_hz=args.nav_pos_rate_hz, latency_s=args.nav_pos_latency_s)
        except ValueError as exc:
            raise SimError(f"--nav-pos-*: {exc}") from None
        navigation = NavigationConfig(True, timing, StreamTiming())
    on = navigation is not None and not args.no_compensation
    return Scenario(
        navigation=navigation,
        compensation=CompensationParams(pairing=on, prediction=on),
        truth=truth.scaled(mass=float(args.mass_scale)),
        controller=controller,
        eta0=(*world.initial_pos_ned_m, world.initial_yaw_rad),
        trajectory=trajectory,
        duration_s=duration,
        seed=int(args.seed),
        steady_window_s=(min(STEADY_WINDOW_S[0], duration / 4), duration),
        sensor_noise=noise,
        thrusters=world.thruster_model,
    )


def _identify(args: argparse.Namespace, scenario: Scenario, out_dir: Path) -> Path:
    """`sim --in-process --identify`: the programme flown in process against the scenario's
    world (its current and sensor noise included), the fit, and OUT/identified_vehicle.yaml."""
    from rov_companion.control.identify import IdentificationError, KnownRigidBody, fit
    from rov_companion.daemon.identified_file import format_result, identified_vehicle_text

    base = Path(args.vehicle) if args.vehicle is not None else PAPER_VEHICLE_FILE
    rb = scenario.controller.rigid_body
    known = KnownRigidBody(rb.mass_kg, rb.cg_body_m)
    noise = scenario.sensor_noise.pos_m if scenario.sensor_noise is not None else 0.0
    print("identification programme (in process) ...", flush=True)
    log = identification_log(
        scenario.truth,
        scenario.controller.geometry,
        seed=scenario.seed,
        pos_std_m=noise,
        thrusters=scenario.thrusters,
    )
    try:
        result = fit(log, scenario.controller.geometry, known, pos_std_m=max(noise, 0.01))
    except IdentificationError as exc:
        raise SimError(f"identification: {exc}") from None
    print(format_result(result))
    if not result.accepted:
        raise SimError("identification refused: the programme did not identify the model")
    path = out_dir / "identified_vehicle.yaml"
    path.write_text(identified_vehicle_text(base, result, known, "sim --identify (in process)"))
    print(f"wrote {path}")
    return path


def _sitl_world_args(args: argparse.Namespace) -> list[str]:
    """The same world options as SITL flags."""
    out = ["--config", str(args.world)] if args.world is not None else []
    if args.current_max is not None:
        out += ["--current-max", str(float(args.current_max))]
    if args.noise_pos_m > 0.0:
        out += ["--noise-pos-m", str(float(args.noise_pos_m))]
    if args.noise_yaw_deg > 0.0:
        out += ["--noise-yaw-rad", str(float(np.radians(args.noise_yaw_deg)))]
    if args.mass_scale != 1.0:
        out += ["--scale-mass", str(float(args.mass_scale))]
    if args.nav_pos_rate_hz > 0.0:
        out += ["--nav-pos-rate-hz", str(float(args.nav_pos_rate_hz))]
        out += ["--nav-pos-latency-s", str(float(args.nav_pos_latency_s))]
    return out


def _fly_all(
    names: list[str], args: argparse.Namespace, scenario: Scenario, out_dir: Path
) -> list[RunLog]:
    """Each controller's flight over MAVLink, all at once: each has its own SITL, daemon and
    folder, and waits on its processes (threads suffice)."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(len(names)) as pool:
        futures = [
            pool.submit(
                sim_mavlink.fly,
                name,
                Path(args.trajectory),
                scenario.trajectory,
                out_dir / name,
                scenario.seed,
                _sitl_world_args(args),
                {
                    "compensation": {
                        "pairing": scenario.compensation.pairing,
                        "prediction": scenario.compensation.prediction,
                    }
                },
                vehicle_file=Path(args.vehicle) if args.vehicle is not None else None,
            )
            for name in names
        ]
        return [f.result() for f in futures]


def main_sim(args: argparse.Namespace, started_s: float | None = None) -> int:
    """`rov-companion sim`: run each controller, print the table, write metrics, logs, plots.

    The time it prints runs from `started_s` (monotonic [s]; default: now).
    """
    started_s = time.monotonic() if started_s is None else started_s
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = [n.strip() for n in str(args.controllers).split(",") if n.strip()]
    scenario = scenario_from_args(args)
    commissioned = None
    if args.commission:
        if args.in_process or args.identify:
            raise SimError("--commission runs over MAVLink: without --in-process, --identify")
        from rov_companion.lab.sim_commission import commission

        print("commissioning: SITL + daemon + rov-companion commission --connect ...", flush=True)
        base = Path(args.vehicle) if args.vehicle is not None else None
        commissioned = commission(
            out_dir / "commission", scenario.seed, _sitl_world_args(args), vehicle_file=base
        )
        print(f"commissioning: passed in {commissioned.duration_s:.0f} s simulated, "
              f"{commissioned.waiting_s:.0f} s of it for the fit, the load and the upload "
              f"({commissioned.wall_s:.0f} s wall), at most {commissioned.max_distance_m:.2f} m "
              "from the programme's start")  # fmt: skip
        scenario = replace(scenario, controller=load_vehicle(commissioned.vehicle_file))
        args.vehicle = str(commissioned.vehicle_file)
    if args.identify and not args.in_process:
        print("identification programme: SITL + daemon + identify --connect ...", flush=True)
        base = Path(args.vehicle) if args.vehicle is not None else None
        vehicle_file = sim_mavlink.identify(
            out_dir / "identify", scenario.seed, _sitl_world_args(args), vehicle_file=base,
            output=out_dir / "identified_vehicle.yaml",
        )  # fmt: skip
        scenario = replace(scenario, controller=load_vehicle(vehicle_file))
        args.vehicle = str(vehicle_file)
    elif args.identify:
        vehicle_file = _identify(args, scenario, out_dir)
        scenario = replace(scenario, controller=load_vehicle(vehicle_file))
        args.vehicle = str(vehicle_file)
    if args.in_process:
        flown = [run_in_process(name, scenario) for name in names]
    else:
        print(f"{', '.join(names)}: SITL + daemon + upload over UDP loopback ...", flush=True)
        flown = _fly_all(names, args, scenario, out_dir)
    logs = []
    metrics: dict[str, dict[str, object]] = {}
    for name, log in zip(names, flown, strict=True):
        log.write_csv(out_dir / f"{name}_log.csv")
        if log.stop_reason:
            # Stopped by the daemon before the steady window: no tracking figures to give.
            print(f"{name}: the daemon stopped at t = {log.time_s[-1]:.1f} s: {log.stop_reason}")
            metrics[name] = {"stopped": log.stop_reason, "stopped_at_s": float(log.time_s[-1])}
        else:
            metrics[name] = run_metrics(log, scenario)
            logs.append(log)
            stop = log.guard_stop
            if stop is not None:
                # In process the run goes on; the daemon would have stopped here.
                text = stop.verdict.status_text
                print(
                    f"{name}: the loop guard would have stopped the daemon at "
                    f"t = {stop.time_s:.1f} s: {text}"
                )
                metrics[name].update(guard_stop_s=stop.time_s, guard=text)
        metrics[name]["mode"] = "in-process" if args.in_process else "sitl+daemon over UDP"
        if log.lockstep_timeouts is not None:
            # Each step ran on the daemon's reply to its state unless this says otherwise.
            metrics[name]["lockstep_timeouts"] = log.lockstep_timeouts
            if log.lockstep_timeouts:
                print(
                    f"{name}: {log.lockstep_timeouts} lockstep time-outs: states the daemon did "
                    "not answer within clock.lockstep_reply_s (late, or waiting for a later "
                    "sample); their steps ran on its previous answer"
                )
    if logs:
        write_plots(logs, out_dir)
    print(format_table(metrics))
    if commissioned is not None:
        from rov_companion.lab.sim_commission import TABLE_HEADER, table_row

        metrics["commission"] = {
            "duration_s": commissioned.duration_s,
            "wall_s": commissioned.wall_s,
            "max_distance_m": commissioned.max_distance_m,
            "waiting_s": commissioned.waiting_s,
            "vehicle_file": str(commissioned.vehicle_file),
        }
        world = Path(args.world).stem if args.world is not None else "paper"
        print(TABLE_HEADER)
        print(table_row(world, metrics, commissioned))
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    print(f"wrote {out_dir}/metrics.json, per-controller logs and plots")
    print(f"took {time.monotonic() - started_s:.1f} s")
    return 0
