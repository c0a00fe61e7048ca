"""The vehicle session's set-up: telemetry rates, passthrough parameters, GCS id, reboot.

Once locked on, the session asks for the rates the controller needs and reads the
parameters per-thruster passthrough depends on; `SessionSetup` decides from what it read:
set what may be set, reboot when a re-assigned output needs it and that is allowed, refuse
(with the reason) otherwise, then wait for a position estimate.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.mavlink.session_requests import Params, SessionRequests
from rov_companion.mavlink.session_types import (
    GCS_SYSID_PARAMS,
    JS_GAIN_PARAM,
    MSG_ID_ATTITUDE,
    MSG_ID_LOCAL_POSITION_NED,
    MSG_ID_RC_CHANNELS,
    MSG_ID_SERVO_OUTPUT_RAW,
    EventKind,
    Phase,
    SessionConfig,
    Severity,
    function_name,
)


class SessionSetup(SessionRequests):
    """The set-up steps of `VehicleSession`."""

    def __init__(self, config: SessionConfig) -> None:
        super().__init__(config)
        self._needs_reboot: list[str] = []
        self._reboot_started_s = 0.0
        self._reboot_sent_s = 0.0
        self._position_seen_s: float | None = None
        self._waiting_since_s = 0.0
        self._last_position_report_s = 0.0
        self._last_stream_s: dict[int, float] = {}
        # SERVOn_FUNCTION values the set-up changed from (ArduSub's own), for a restore.
        self.originals: dict[str, int] = {}

    def _param_names(self) -> list[str]:
        return [p.param_id for p in self.config.passthrough] + [
            "RC_OVERRIDE_TIME",
            GCS_SYSID_PARAMS[0],
        ]

    def _start_configuration(self, now_s: float) -> None:
        self.phase = Phase.CONFIGURING
        self.refusal = None
        self._params = Params()
        self._param_sets.clear()
        # Read again once configured; a read left over must not hold the set-up up.
        self._param_reads.pop(JS_GAIN_PARAM, None)
        self._needs_reboot = []
        self._position_seen_s = None
        self._request_rates(now_s)
        for name in self._param_names():
            self._read_param(name, now_s)

    def _request_rates(self, now_s: float) -> None:
        for msg_id, label in (
            (MSG_ID_ATTITUDE, "ATTITUDE"),
            (MSG_ID_LOCAL_POSITION_NED, "LOCAL_POSITION_NED"),
            # The pilot's sticks, once a period: manual flight and takeover.
            (MSG_ID_RC_CHANNELS, "RC_CHANNELS"),
            # The pulses output, often: when an override acts (`rov_companion.daemon.delays`).
            (MSG_ID_SERVO_OUTPUT_RAW, "SERVO_OUTPUT_RAW"),
        ):
            self._command(
                mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                (float(msg_id), self._interval_us(msg_id)),
                f"rate of {label}",
                now_s,
            )
        hz = max(1, round(1.0 / self.config.state_interval_s))
        for stream in (mav.MAV_DATA_STREAM_POSITION, mav.MAV_DATA_STREAM_EXTRA1):
            # Legacy stream request as well: ArduSub honours both; a ground station may reset
            # one of them.
            self._msgs.append(
                mav.MAVLink_request_data_stream_message(
                    self.config.target_system, self.config.target_component, stream, hz, 1
                )
            )
        self._last_stream_s = {
            MSG_ID_ATTITUDE: now_s,
            MSG_ID_LOCAL_POSITION_NED: now_s,
            MSG_ID_RC_CHANNELS: now_s,
            MSG_ID_SERVO_OUTPUT_RAW: now_s,
        }

    def _interval_us(self, msg_id: int) -> float:
        """The interval asked for `msg_id` [us]."""
        if msg_id == MSG_ID_SERVO_OUTPUT_RAW:
            return float(round(self.config.servo_output_interval_s * 1e6))
        return float(round(self.config.state_interval_s * 1e6))

    def _refresh_quiet_streams(self, now_s: float) -> None:
        quiet = [
            mid
            for mid, seen in self._last_stream_s.items()
            if now_s - seen > self.config.stream_quiet_s
        ]
        if not quiet:
            return
        for mid in quiet:
            self._last_stream_s[mid] = now_s
            self._msgs.append(
                mav.MAVLink_command_long_message(
                    self.config.target_system,
                    self.config.target_component,
                    mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                    0,
                    float(mid),
                    self._interval_us(mid),
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )

    def _advance_configuration(self, now_s: float) -> None:
        if self._param_reads or self._param_sets:
            return
        values = self._params.values
        c = self.config
        # Parameters the autopilot does not know are reported once, after all reads ended.
        for p in c.passthrough:
            if p.param_id in self._params.missing:
                self._refuse(f"{p.param_id} does not exist on the autopilot")
                return
        if "RC_OVERRIDE_TIME" in self._params.missing:
            self._refuse("RC_OVERRIDE_TIME does not exist on the autopilot")
            return
        if not self._check_gcs_id(now_s):
            return
        if self.phase is not Phase.CONFIGURING:
            return
        changes: list[tuple[str, float]] = []
        for p in c.passthrough:
            raw = values[p.param_id]
            have = round(raw) if math.isfinite(raw) else -1
            if have == p.function:
                continue
            if not c.set_params:
                self._refuse(
                    f"{p.param_id} is {have} ({function_name(have)}); passthrough of RC channel "
                    f"{p.rc_channel} needs {p.function} ({function_name(p.function)}): set it and "
                    "reboot the autopilot, or enable vehicle_setup.set_params"
                )
                return
            changes.append((p.param_id, float(p.function)))
            self._needs_reboot.append(f"{p.param_id} {have} -> {p.function}")
        rc_time = values["RC_OVERRIDE_TIME"]
        if not math.isfinite(rc_time):
            self._refuse(f"RC_OVERRIDE_TIME reads {rc_time}")
            return
        if (
            c.set_params
            and c.rc_override_time_s is not None
            and abs(rc_time - c.rc_override_time_s) > 1e-3
        ):
            changes.append(("RC_OVERRIDE_TIME", c.rc_override_time_s))
        originals = {name: round(values[name]) for name, _ in changes if name.endswith("_FUNCTION")}
        if originals:
            self.originals = originals
            listed = ", ".join(f"{k}={v}" for k, v in sorted(originals.items()))
            self._event(EventKind.ORIGINALS, f"output functions before the set-up: {listed}")
        if changes:
            for name, value in changes:
                self._set_param(name, value, now_s)
            # Completed when the PARAM_VALUE echoes arrive (handle -> here again).
            for name, value in changes:
                self._params.values[name] = value
            return
        if rc_time == 0:
            self._refuse("RC_OVERRIDE_TIME is 0: ArduSub ignores RC overrides")
            return
        self._report_override_time(rc_time)
        if self._needs_reboot:
            self._reboot_or_refuse(now_s)
            return
        self._configured(now_s)

    def _check_gcs_id(self, now_s: float) -> bool:
        """True when the GCS id matches (or cannot be read); may start a read of the old name."""
        new, old = GCS_SYSID_PARAMS
        values, missing = self._params.values, self._params.missing
        if new in missing and old not in values and old not in missing:
            self._read_param(old, now_s)
            return False
        gcs = values.get(new, values.get(old))
        if gcs is None:
            if "gcs_unknown" not in self._params.types:
                self._params.types["gcs_unknown"] = 0
                self._event(
                    EventKind.WARNING,
                    "cannot read MAV_GCS_SYSID / SYSID_MYGCS: overrides may be ignored",
                    Severity.WARNING,
                )
            return True
        if not math.isfinite(gcs) or round(gcs) != self.config.gcs_system_id:
            self._refuse(
                f"the autopilot's GCS id is {gcs:g} but this service sends as system "
                f"{self.config.gcs_system_id}: ArduSub would ignore its overrides"
            )
            return False
        return True

    def _report_override_time(self, rc_time: float) -> None:
        limit = self.config.max_rc_override_time_s
        if rc_time < 0:
            self._event(
                EventKind.WARNING,
                "RC_OVERRIDE_TIME is -1: a thruster keeps its last command forever if this "
                f"service dies; set it to {limit:g} s or less",
                Severity.WARNING,
            )
        elif rc_time > limit:
            self._event(
                EventKind.WARNING,
                f"RC_OVERRIDE_TIME is {rc_time:g} s: a thruster keeps its last command that long "
                f"if this service dies; {limit:g} s or less is advised",
                Severity.WARNING,
            )
        else:
            self._event(EventKind.PARAM, f"RC_OVERRIDE_TIME is {rc_time:g} s")

    def _reboot_or_refuse(self, now_s: float) -> None:
        changed = ", ".join(self._needs_reboot)
        if not self.config.allow_reboot:
            self._refuse(
                f"{changed}: a re-assigned output works only after an autopilot reboot; reboot "
                "it, or enable vehicle_setup.allow_reboot"
            )
            return
        if self.armed:
            self._refuse(f"{changed}: needs an autopilot reboot, and the vehicle is armed")
            return
        self.phase = Phase.REBOOTING
        self._reboot_started_s = self._reboot_sent_s = now_s
        self._event(EventKind.REBOOT, f"{changed}: rebooting the autopilot", Severity.NOTICE)
        self._command(mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, (1.0,), "reboot", now_s)

    def _configured(self, now_s: float) -> None:
        outputs = ", ".join(f"{p.param_id}={p.function}" for p in self.config.passthrough)
        self._event(EventKind.PARAM, f"passthrough ok: {outputs}")
        # The pilot's stick scale (`rov_companion.daemon.manual`): read, waited for by nothing.
        self._read_param(JS_GAIN_PARAM, now_s)
        if self._position_seen_s is not None:
            self.phase = Phase.READY
            self._event(EventKind.READY, "position estimate available: ready")
            return
        self.phase = Phase.WAITING_POSITION
        self._waiting_since_s = now_s
        self._last_position_report_s = now_s
        self._event(
            EventKind.WAITING_POSITION,
            "waiting for LOCAL_POSITION_NED: the autopilot has no position estimate yet",
            Severity.NOTICE,
        )
