"""The identification programme as a daemon mode: bounds, the step log, the fit off the loop.

`ServiceCore` enters `Mode.IDENTIFYING` on the `identify` command (as `start` enters
tracking) and, while in it, asks `IdentifyRun.step` for each control step's thruster forces
instead of the controller; every exit path of that mode is the core's stop to neutral (a stop
command, SIGTERM, a stale state, a silent autopilot). The run ends by itself to neutral:

- complete: the programme's duration flown: the fit starts (`FitJob`, a process of its own, so
  the control loop keeps its timing while it sends neutral) and its report comes as a
  series of STATUSTEXTs (`FitReport`: the values, the held-out validation, then "identify
  accepted: held-out ...; wrote PATH" or "identify refused: ...");
- a bound crossed: distance from the start (`max_distance_m`), speed or yaw rate more than
  `abort_factor` times its limit (nearer the bounds the programme lowers its amplitude, at
  them it brakes the axis, see `rov_companion.control.excitation`): "identify stopped:
  <which bound>", no fit.

The programme holds the start pose with the vehicle file's weighed rigid body (its station
hold's M_w); the thrust amplitude and the duration (<= 120 s) are bounded by the programme.
"""

from __future__ import annotations

import math
import multiprocessing
import multiprocessing.connection
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rov_companion.control.excitation import ExcitationProgramme
from rov_companion.control.identify import (
    ALL_PARAMETERS,
    EXTRA_PARAMETERS,
    PARAMETERS,
    IdentificationError,
    KnownRigidBody,
    StepLog,
    fit,
)
from rov_companion.control.model import RigidBodyParams, ThrusterGeometry, rotation_J
from rov_companion.daemon.config import IdentifyConfig

FloatArray = NDArray[np.float64]


class IdentifyRun:
    """One flight of the programme from the pose of its first step; the step log it flew."""

    def __init__(
        self, config: IdentifyConfig, geometry: ThrusterGeometry, rigid_body: RigidBodyParams
    ) -> None:
        self.config = config
        self._geometry = geometry
        self._rigid_body = rigid_body
        self._programme: ExcitationProgramme | None = None
        self.start_pose = np.zeros(3)
        self._t0_ms: int | None = None
        self.time_s = 0.0
        self.complete = False
        self._times: list[float] = []
        self._forces: list[FloatArray] = []
        self._poses: list[FloatArray] = []

    def step(self, t_ms: int, eta: FloatArray, eta_dot: FloatArray) -> tuple[FloatArray, str]:
        """The forces [N] of the step at vehicle time `t_ms` (NED pose and its rate), and why
        the run ended ("" while it flies; then the forces are zero and `complete` says
        whether the programme was flown to its end)."""
        if self._programme is None:
            rb = self._rigid_body
            self._programme = ExcitationProgramme(
                self.config.limits(), self._geometry, eta, rb.mass_kg, rb.inertia_z_kg_m2
            )
            self.start_pose = np.asarray(eta, dtype=float).copy()
            self._t0_ms = t_ms
        assert self._t0_ms is not None
        self.time_s = (t_ms - self._t0_ms) * 1e-3
        nu = rotation_J(float(eta[2])).T @ np.asarray(eta_dot, dtype=float)
        zeros = np.zeros(len(self._geometry.positions_body_m))
        c = self.config
        bounds = (
            ("speed", math.hypot(nu[0], nu[1]), c.max_speed_m_s, "m/s"),
            ("yaw rate", abs(float(nu[2])), c.max_yaw_rate_rad_s, "rad/s"),
        )
        for name, value, limit, unit in bounds:
            if value > c.abort_factor * limit:
                return zeros, (
                    f"identify stopped: {name} {value:.2f} {unit} beyond "
                    f"{c.abort_factor:g} x {limit:g} {unit}"
                )
        forces = self._programme.step(self.time_s, eta, nu)
        done = self._programme.done
        if done:
            self.complete = done.startswith("programme complete")
            return zeros, ("identify: " if self.complete else "identify stopped: ") + done
        self._times.append(self.time_s)
        self._forces.append(forces.copy())
        self._poses.append(np.asarray(eta, dtype=float).copy())
        return forces, ""

    def log(self) -> StepLog:
        return StepLog(np.array(self._times), np.array(self._forces), np.array(self._poses))


@dataclass(frozen=True)
class FitRequest:
    """What the fit needs, picklable (it runs in a process of its own)."""

    log: StepLog
    geometry: ThrusterGeometry
    known: KnownRigidBody
    base_vehicle: dict[str, Any]
    output: str
    pos_std_m: float
    max_relative_std: float
    min_explained: float = 0.6


@dataclass(frozen=True)
class FitReport:
    """The fit's verdict: accepted (the file written at `path`) or refused; its texts, the
    last one the verdict, and the held-out share of the motion explained per axis.

    The texts, each a STATUSTEXT (the interface `rov_companion.ground.identify` reads):
    three "identify fit: NAME VALUE[?], ..." (every parameter of `ALL_PARAMETERS`, "?"
    where not identified; the first ends "; residual R mm"), "identify validation: surge S
    %, sway W %, yaw Y % of held-out motion explained (needs N %)", then "identify
    accepted: held-out surge S %, sway W %, yaw Y %; wrote PATH" or "identify refused:
    WHY"."""

    accepted: bool
    texts: tuple[str, ...]
    values: dict[str, float]
    path: str = ""
    validation: dict[str, float] = field(default_factory=dict)


def plain(value: Any) -> Any:
    """A dataclass dump as YAML-safe lists and dicts (tuples become lists)."""
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    return value


def vehicle_mapping(vehicle: Any) -> dict[str, Any]:
    """The service's vehicle (a `VehicleConfig`) as the mapping of a vehicle file."""
    data: dict[str, Any] = plain(asdict(vehicle))
    return data


def run_fit(request: FitRequest) -> FitReport:
    """Fit the flown log, write the vehicle file when accepted (`identified_file`)."""
    from rov_companion.daemon.config_files import load_vehicle_config
    from rov_companion.daemon.identified_file import vehicle_text
    from rov_companion.daemon.strict_yaml import ConfigError

    r = request
    try:
        result = fit(
            r.log,
            r.geometry,
            r.known,
            pos_std_m=r.pos_std_m,
            max_relative_std=r.max_relative_std,
            min_explained=r.min_explained,
        )
    except IdentificationError as exc:
        return FitReport(False, (f"identify refused: {exc}",), {})
    values = {n: result.value(n) for n in ALL_PARAMETERS}

    def listed(names: tuple[str, ...]) -> str:
        return "identify fit: " + ", ".join(
            f"{n} {values[n]:.4g}" + ("" if result.estimates[n].accepted else "?") for n in names
        )

    # One STATUSTEXT each, under 200 characters: the model's, the thrusters' and current's,
    # the biases and couplings.
    fits = (
        listed(PARAMETERS) + f"; residual {result.pos_residual_rms_m * 1e3:.2f} mm",
        listed(EXTRA_PARAMETERS[:2] + EXTRA_PARAMETERS[9:])
        + ", current_north_m_s {:.3g}, current_east_m_s {:.3g}".format(*result.current_ned_m_s),
        listed(EXTRA_PARAMETERS[2:9]),
    )
    checked = (
        f"identify validation: {result.validation_text()} of held-out motion explained "
        f"(needs {result.min_explained * 100:.0f} %)"
    )
    shares = dict(result.validation)
    if not result.accepted:
        return FitReport(False, (*fits, checked, f"identify refused: {result.refusal}"), values,
                         validation=shares)  # fmt: skip
    out = Path(r.output)
    text = vehicle_text(r.base_vehicle, "the daemon's vehicle", result, r.known,
                        "the daemon's identification programme")  # fmt: skip
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        load_vehicle_config(out)
    except (OSError, ConfigError) as exc:
        why = f"identify refused: cannot write {out}: {exc}"
        return FitReport(False, (*fits, checked, why), values, validation=shares)
    path = str(out.resolve())
    verdict = f"identify accepted: held-out {result.validation_text()}; wrote {path}"
    return FitReport(True, (*fits, checked, verdict), values, path, shares)


def _child(request: FitRequest, conn: multiprocessing.connection.Connection) -> None:
    try:
        conn.send(run_fit(request))
    except Exception as exc:
        conn.send(FitReport(False, (f"identify refused: the fit failed: {exc}",), {}))
    finally:
        conn.close()


class FitJob:
    """`run_fit` in a process of its own (spawned: nothing of the daemon's state is shared),
    so the daemon's loop keeps its timing; `poll()` is the report once there is one."""

    def __init__(self, request: FitRequest) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_child, args=(request, child), daemon=True)
        self._proc.start()
        child.close()

    def poll(self) -> FitReport | None:
        if self._conn.poll():
            try:
                report: FitReport = self._conn.recv()
            except EOFError:
                report = FitReport(False, ("identify refused: the fit process ended",), {})
            self._proc.join(timeout=1.0)
            return report
        if not self._proc.is_alive():
            self._proc.join()
            why = f"identify refused: the fit exited ({self._proc.exitcode})"
            return FitReport(False, (why,), {})
        return None

    def cancel(self) -> None:
        if self._proc.is_alive():
            self._proc.kill()
        self._proc.join(timeout=1.0)
