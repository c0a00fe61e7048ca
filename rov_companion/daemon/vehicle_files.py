"""Which vehicle file the daemon flies: load the identified one, store it, go back.

The `vehicle` command (CMD_VEHICLE, `rov_companion.ground.protocol`), param1:

- VEHICLE_LOAD: read `identify.output` (the file this daemon's identification wrote) and
  check it as the service loader checks a vehicle file (strict keys, rigid body, geometry,
  thrust limits against its curve, the MPC that must build), and against this service: the
  same thruster outputs (the autopilot is set up for them) and the MPC's `dt_s` equal to
  `loop.period_s`. Accepted only while idle with no fit running; then it is flown from the
  next start, and that start's tracking flight is the validation flight
  (`rov_companion.daemon.validation`): its "validate: ..." report comes when it ends.
- VEHICLE_STORE: write the loaded file to `commission.vehicle_file` (a temporary file,
  checked, then renamed over it), which the service loader prefers to `vehicle` at every
  start of the daemon (`config_files.commissioned_vehicle`).
- VEHICLE_REVERT: fly the vehicle the daemon started with again (idle only).
- VEHICLE_CHECK: accepted when a commissioning can run here: idle, no fit running,
  `identify.output` and `commission.vehicle_file` set.

A refusal changes nothing and names why (a STATUSTEXT "command 31011 refused: ..." before
the COMMAND_ACK, as for every command).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.control.model import HorizontalModel
from rov_companion.daemon.config import ServiceConfig
from rov_companion.daemon.config_files import identified_note, load_vehicle_config
from rov_companion.daemon.outputs import CoreOutput, StepRecord
from rov_companion.daemon.state import CoreState
from rov_companion.daemon.strict_yaml import ConfigError
from rov_companion.daemon.validation import ValidationRecord, report_text
from rov_companion.ground.protocol import (
    VEHICLE_CHECK,
    VEHICLE_LOAD,
    VEHICLE_REVERT,
    VEHICLE_STORE,
    Mode,
)
from rov_companion.mavlink.session_types import Severity

# The validation's tracking error is taken from this trajectory time on [s] (the start of a
# trajectory is a step in velocity), and its predictions look this far ahead [s].
VALIDATION_SETTLE_S = 10.0
VALIDATION_HORIZON_S = 1.0

Answer = tuple[int, str]


class VehicleFiles:
    """The vehicle file flown, the command that changes it, the validation flight's record."""

    def __init__(self, s: CoreState) -> None:
        self.s = s
        self._started_with = s.config
        # The loaded file's text, stored as it was checked (not read again at store).
        self._loaded_text: str | None = None
        self._armed_validation = False
        self._record: ValidationRecord | None = None

    def command(self, param1: float, out: CoreOutput) -> Answer:
        """The COMMAND_ACK result and text of a `vehicle` command (see module docstring)."""
        actions = {
            VEHICLE_LOAD: self._load,
            VEHICLE_STORE: self._store,
            VEHICLE_REVERT: self._revert,
            VEHICLE_CHECK: self._check,
        }
        action = actions.get(param1)
        if action is None:
            return mav.MAV_RESULT_DENIED, f"vehicle: param1 {param1:g} is not 0..3"
        return action(out)

    def _busy(self) -> str:
        s = self.s
        if s.mode is not Mode.IDLE or s.start_deadline_s is not None:
            return f"not while {s.mode.name.lower() if s.mode is not Mode.IDLE else 'starting'}"
        if s.fit_job is not None:
            return "the identification's fit is still running"
        return ""

    def _check(self, out: CoreOutput) -> Answer:
        c = self.s.config
        why = self._busy()
        if not why and c.identify.output is None:
            why = "identify.output not set: the identification has nowhere to write"
        if not why and c.commission.vehicle_file is None:
            why = "commission.vehicle_file not set: nowhere to store the commissioned file"
        if why:
            return mav.MAV_RESULT_DENIED, why
        return mav.MAV_RESULT_ACCEPTED, "can commission"

    def _load(self, out: CoreOutput) -> Answer:
        s = self.s
        why = self._busy()
        if why:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED, why
        c = s.config
        if c.identify.output is None:
            return mav.MAV_RESULT_DENIED, "identify.output not set: no identified file"
        path = c.resolve(c.identify.output)
        try:
            text = path.read_text()
            if text == self._loaded_text and c.vehicle_file == str(path):
                # A tool sending again (it resends until the ACK): loaded already, and the
                # checks (they build the MPC: tenths of a second) are not run twice.
                return mav.MAV_RESULT_ACCEPTED, "loaded"
            config = checked_config(self._started_with, path, text)
        except OSError as exc:
            return mav.MAV_RESULT_DENIED, f"cannot read {path}: {exc.strerror or exc}"
        except ConfigError as exc:
            return mav.MAV_RESULT_DENIED, f"{path.name}: {exc}"
        s.use_vehicle(config)
        self._loaded_text = text
        self._armed_validation = True
        self._record = None
        s.say(
            out,
            Severity.NOTICE,
            "vehicle_loaded",
            f"vehicle loaded: {config.vehicle_description()}; flown from the next start",
            path=str(path),
        )
        return mav.MAV_RESULT_ACCEPTED, "loaded"

    def _store(self, out: CoreOutput) -> Answer:
        s = self.s
        c = s.config
        if c.commission.vehicle_file is None:
            return mav.MAV_RESULT_DENIED, "commission.vehicle_file not set: nowhere to store"
        if self._loaded_text is None:
            return mav.MAV_RESULT_DENIED, "no vehicle file loaded (vehicle load first)"
        target = c.resolve(c.commission.vehicle_file)
        try:
            write_checked(target, self._loaded_text, self._started_with)
        except OSError as exc:
            return mav.MAV_RESULT_FAILED, f"cannot write {target}: {exc.strerror or exc}"
        except ConfigError as exc:
            return mav.MAV_RESULT_FAILED, f"{target.name}: {exc}"
        s.say(
            out,
            Severity.NOTICE,
            "vehicle_stored",
            f"vehicle stored: wrote {target.resolve()}; the daemon flies it at every start "
            "(commission.vehicle_file)",
            path=str(target.resolve()),
        )
        return mav.MAV_RESULT_ACCEPTED, "stored"

    def _revert(self, out: CoreOutput) -> Answer:
        why = self._busy()
        if why:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED, why
        if self.s.config is self._started_with:
            return mav.MAV_RESULT_ACCEPTED, "flying the vehicle it started with"
        self.s.use_vehicle(self._started_with)
        self._loaded_text = None
        self._armed_validation = False
        self._record = None
        self.s.say(
            out,
            Severity.NOTICE,
            "vehicle_loaded",
            f"vehicle back: {self._started_with.vehicle_description()}",
        )
        return mav.MAV_RESULT_ACCEPTED, "reverted"

    # -- the validation flight -------------------------------------------------------------

    def after_step(self, out: CoreOutput) -> None:
        """Record a tracking step of the validation flight; report it once tracking ends."""
        s = self.s
        step = out.step
        if s.mode is Mode.TRACKING and isinstance(step, StepRecord) and step.mode == "tracking":
            if self._record is None and self._armed_validation:
                self._armed_validation = False
                name = s.active_traj.name if s.active_traj is not None else "?"
                self._record = ValidationRecord(name)
            if self._record is not None:
                e = step.estimate
                self._record.add(
                    step.time_boot_ms,
                    step.traj_time_s,
                    e.eta,
                    e.eta_dot,
                    step.step.forces_n,
                    step.step.d_hat,
                    step.step.error,
                )
            return
        if s.mode is not Mode.TRACKING:
            self.report(out)

    def report(self, out: CoreOutput) -> None:
        """The validation flight has ended: its "validate: ..." text (none without steps)."""
        record, self._record = self._record, None
        if record is None:
            return
        cp = self.s.config.vehicle.controller
        result = record.result(
            HorizontalModel(cp.rigid_body, cp.geometry),
            settle_s=VALIDATION_SETTLE_S,
            horizon_s=VALIDATION_HORIZON_S,
        )
        text = report_text(result) if result is not None else "validate: too few steps flown"
        self.s.say(out, Severity.NOTICE, "validation", text)


def checked_config(base: ServiceConfig, path: Path, text: str) -> ServiceConfig:
    """`base` flying the vehicle file `path` (its content `text`), checked as the service
    loader checks one, and against `base`'s outputs and loop period (ConfigError)."""
    vehicle = load_vehicle_config(path)
    if text != path.read_text():
        raise ConfigError("vehicle", "the file changed while it was read")
    if vehicle.thrusters.outputs != base.vehicle.thrusters.outputs:
        raise ConfigError(
            "vehicle.thrusters.outputs",
            "not the outputs this daemon set the autopilot up for (restart it with the file)",
        )
    dt = vehicle.controller.mpc.dt_s
    if abs(dt - base.loop.period_s) > 1e-9:
        raise ConfigError(
            "vehicle.controller.mpc.dt_s",
            f"{dt:g} s differs from loop.period_s {base.loop.period_s:g} s",
        )
    if vehicle.thrusters.curve != "t200_16v" and not Path(vehicle.thrusters.curve).is_absolute():
        curve = str(path.parent / vehicle.thrusters.curve)
        vehicle = dataclasses.replace(
            vehicle, thrusters=dataclasses.replace(vehicle.thrusters, curve=curve)
        )
    return dataclasses.replace(
        base,
        vehicle=vehicle,
        vehicle_file=str(path),
        vehicle_identified=identified_note(text),
    )


def write_checked(target: Path, text: str, base: ServiceConfig) -> None:
    """Write `text` to `target` atomically: a temporary file beside it, checked as a vehicle
    file for `base`, then renamed over `target` (a failed check leaves `target` as it was)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp")
    try:
        tmp.write_text(text)
        checked_config(base, tmp, text)
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
