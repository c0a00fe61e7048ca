"""The ArduSub vehicle session: a pure state machine between the link and the service.

It locks on to the autopilot (system 1, component 1 by default) and ignores every other
component's heartbeat, asks for the telemetry rates the controller needs
(MAV_CMD_SET_MESSAGE_INTERVAL, retried; REQUEST_DATA_STREAM if never acknowledged), reads
(and, when allowed, writes) the parameters that make per-thruster passthrough work, reboots
the autopilot when a re-assigned output needs it and the configuration allows it (else it
refuses, with the reason), arms and disarms on request, notices heartbeat loss and autopilot
reboots, and waits, saying so, while the autopilot has no position estimate.

Reboots, asked for or not, however long the autopilot had been up: its clock stepping back
(`rov_companion.mavlink.boot`: any step after the reboot command, a short one once confirmed),
a heartbeat gap after the reboot command, or the link (TCP) coming back after the command
(`link_up`). Each timed message's `SessionOutput.current` says whether it belongs to the
present boot: samples from before and after a reboot are never mixed. A reboot asked for and
not seen within `reboot_retry_s` is asked for again (a restart that left no trace on the
clock and the heartbeat, as when the autopilot had been up for less than the restart took).

Only the locked autopilot's messages count: a heartbeat, PARAM_VALUE or stepped-back clock
from any other system or component changes nothing. A refusal stands until `recheck` (the
service calls it on a start) reads the parameters again.

No I/O and no clock of its own: `handle(msg, now_s)` takes a received message and
`poll(now_s)` the passage of time (any monotonic clock, in seconds); both return the
messages to send and the events to report. Messages are pymavlink message objects; the
link packs them.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav
from pymavlink.dialects.v20.ardupilotmega import MAVLink_message as MavMessage

from rov_companion.mavlink.boot import BootClock, Verdict
from rov_companion.mavlink.session_setup import SessionSetup
from rov_companion.mavlink.session_types import (
    TIMED_MESSAGES,
    EventKind,
    Phase,
    SessionConfig,
    SessionOutput,
    Severity,
)


class VehicleSession(SessionSetup):
    """ArduSub set-up and supervision (see module docstring)."""

    def __init__(self, config: SessionConfig) -> None:
        super().__init__(config)
        self._last_heartbeat_s = -math.inf
        self._locked_once = False
        self.clock = BootClock()
        self._link_ups = 0

    # -- public state -------------------------------------------------------------------

    @property
    def ready(self) -> bool:
        """Set up, position available and the autopilot's heartbeat alive."""
        return self.phase is Phase.READY and self.alive

    def heartbeat_age_s(self, now_s: float) -> float:
        """Seconds since the autopilot's last heartbeat (inf before the first)."""
        return now_s - self._last_heartbeat_s

    # -- requests from the service ------------------------------------------------------

    def request_arm(self, arm: bool, now_s: float) -> SessionOutput:
        """Arm (True) or disarm (False) with MAV_CMD_COMPONENT_ARM_DISARM, retried until ACKed."""
        self._command(
            mav.MAV_CMD_COMPONENT_ARM_DISARM,
            (1.0 if arm else 0.0,),
            "arm" if arm else "disarm",
            now_s,
        )
        return self._out()

    def request_mode(self, custom_mode: int, now_s: float) -> SessionOutput:
        """Set the autopilot's mode (e.g. ALT_HOLD = 2) with MAV_CMD_DO_SET_MODE."""
        self._command(
            mav.MAV_CMD_DO_SET_MODE,
            (float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(custom_mode)),
            f"set mode {custom_mode}",
            now_s,
        )
        return self._out()

    def recheck(self, now_s: float) -> SessionOutput:
        """After a refusal, read the set-up parameters again (an operator's start asks).

        A refusal may rest on a reading that is wrong no longer: a forged or garbled
        PARAM_VALUE, or a parameter the operator has put right since. The refusal clears
        when the values read now are right, and comes back, with its reason, when they are
        still wrong. Nothing happens in any other phase or while the autopilot is silent.
        """
        if self.phase is Phase.REFUSED and self.alive:
            self._event(
                EventKind.PARAM,
                f"reading the vehicle's parameters again (refused: {self.refusal})",
                Severity.NOTICE,
            )
            self._start_configuration(now_s)
        return self._out()

    # -- inputs -------------------------------------------------------------------------

    def handle(self, msg: MavMessage, now_s: float) -> SessionOutput:
        """Take one received message (from any system; only the autopilot's matter)."""
        if not self._from_autopilot(msg):
            return self._out()
        kind = msg.get_type()
        sample = None
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg, now_s)
        elif kind == "COMMAND_ACK":
            self._on_ack(msg)
        elif kind == "PARAM_VALUE":
            self._on_param(msg, now_s)
        elif kind in TIMED_MESSAGES:
            sample = self._on_timed(msg, now_s)
        elif kind in ("RC_CHANNELS", "SERVO_OUTPUT_RAW"):
            # Not used for the clock: only that the stream runs (`_refresh_quiet_streams`).
            self._last_stream_s[msg.get_msgId()] = now_s
        if self.phase is Phase.CONFIGURING:
            self._advance_configuration(now_s)
        return self._out(sample)

    def link_up(self, now_s: float) -> SessionOutput:
        """The link to the autopilot (TCP) is connected; the first time, or again after a drop.

        Back after the reboot command, it is the reboot (ArduPilot's restart drops its TCP
        connections). Back at any other time, the rates are asked for again (a restart resets
        them); the clock tells whether the autopilot restarted.
        """
        self._link_ups += 1
        if self._link_ups == 1:
            return self._out()
        if self.phase is Phase.REBOOTING:
            self.clock.new_boot(now_s)
            self._on_new_boot(now_s, "the link came back")
        elif self._locked_once and self.phase is not Phase.REFUSED:
            self._event(EventKind.RATES, "link to the autopilot back: asking for the rates again")
            self._request_rates(now_s)
        return self._out()

    def poll(self, now_s: float) -> SessionOutput:
        """Let time pass: retries, heartbeat loss, waiting reports, quiet streams."""
        if self.alive and now_s - self._last_heartbeat_s > self.config.heartbeat_timeout_s:
            self.alive = False
            self._event(
                EventKind.HEARTBEAT_LOST,
                f"autopilot heartbeat lost ({self.config.heartbeat_timeout_s:.1f} s)",
                Severity.CRITICAL,
            )
        self._retry(now_s)
        if self.phase is Phase.CONFIGURING:
            self._advance_configuration(now_s)
        if self.clock.poll(now_s):
            self._on_new_boot(now_s, "time_boot_ms stepped back")
        if self.phase is Phase.REBOOTING:
            self._supervise_reboot(now_s)
        if self.phase is Phase.WAITING_POSITION and self.alive:
            if now_s - self._last_position_report_s >= self.config.position_report_s:
                self._last_position_report_s = now_s
                waited = now_s - self._waiting_since_s
                self._event(
                    EventKind.WAITING_POSITION,
                    f"waiting for LOCAL_POSITION_NED: no position estimate yet ({waited:.0f} s)",
                    Severity.NOTICE,
                )
        if self.phase in (Phase.READY, Phase.WAITING_POSITION) and self.alive:
            self._refresh_quiet_streams(now_s)
        return self._out()

    # -- heartbeat, reboot --------------------------------------------------------------

    def _on_heartbeat(self, msg: MavMessage, now_s: float) -> None:
        was_alive = self.alive
        gap_s = now_s - self._last_heartbeat_s
        self._last_heartbeat_s = now_s
        self.alive = True
        armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        if self._locked_once and int(msg.custom_mode) != self.custom_mode:
            self._event(EventKind.MODE_CHANGED, f"autopilot mode {int(msg.custom_mode)}")
        self.custom_mode = int(msg.custom_mode)
        self.system_status = int(msg.system_status)
        if armed != self.armed:
            self.armed = armed
            if armed:
                self._event(EventKind.ARMED, "autopilot armed")
            else:
                self._event(EventKind.DISARMED, "autopilot disarmed", Severity.WARNING)
        if not self._locked_once:
            self._locked_once = True
            if msg.type != mav.MAV_TYPE_SUBMARINE:
                self._event(
                    EventKind.WARNING,
                    f"autopilot 1/1 reports MAV_TYPE {msg.type}, not a submarine",
                    Severity.WARNING,
                )
            self._event(
                EventKind.LOCKED,
                f"locked on to autopilot {msg.get_srcSystem()}/{msg.get_srcComponent()}",
            )
            self._start_configuration(now_s)
        elif self.phase is Phase.REBOOTING and gap_s > self.config.reboot_gap_s:
            # Heartbeats come at 1 Hz; a longer silence after the reboot command is the reboot.
            if not was_alive:
                self._event(EventKind.HEARTBEAT_BACK, "autopilot heartbeat back", Severity.NOTICE)
            self.clock.new_boot(now_s)
            self._on_new_boot(now_s, f"heartbeat silent for {gap_s:.1f} s")
        elif not was_alive:
            self._event(EventKind.HEARTBEAT_BACK, "autopilot heartbeat back", Severity.NOTICE)
            if self.phase is not Phase.REFUSED:
                # Rates do not survive an autopilot restart; ask again.
                self._start_configuration(now_s)

    def _on_timed(self, msg: MavMessage, now_s: float) -> Verdict:
        """Follow the autopilot's clock; whether `msg` is of its present boot."""
        t_ms = int(msg.time_boot_ms)
        verdict = self.clock.observe(
            msg.get_type(), t_ms, now_s, expecting=self.phase is Phase.REBOOTING
        )
        if verdict is Verdict.NEW_BOOT:
            self._on_new_boot(now_s, "time_boot_ms stepped back")
        elif verdict is not Verdict.CURRENT:
            return verdict
        self.last_time_boot_ms = t_ms
        self._last_stream_s[msg.get_msgId()] = now_s
        if msg.get_type() == "LOCAL_POSITION_NED":
            self._position_seen_s = now_s
            if self.phase is Phase.WAITING_POSITION:
                self.phase = Phase.READY
                self._event(EventKind.READY, "position estimate available: ready")
        return verdict

    def _on_new_boot(self, now_s: float, how: str) -> None:
        """A new boot of the autopilot (`self.clock` has begun it): set it up again. A reboot
        command still waiting for its ACK (lost with the old boot's link) is not sent again:
        the new boot would take it as a second reboot."""
        self._commands.pop("reboot", None)
        if self.phase is Phase.REBOOTING:
            self._event(EventKind.REBOOTED, f"autopilot rebooted ({how})", Severity.NOTICE)
            self._start_configuration(now_s)
            return
        self._event(EventKind.REBOOTED, f"autopilot restarted ({how})", Severity.WARNING)
        if self.phase not in (Phase.REFUSED, Phase.WAITING_HEARTBEAT):
            self._start_configuration(now_s)

    def _supervise_reboot(self, now_s: float) -> None:
        """Give up after `reboot_timeout_s`; ask again when no reboot was seen for a while."""
        if now_s - self._reboot_started_s > self.config.reboot_timeout_s:
            self._refuse("the autopilot did not come back from the reboot")
        elif (
            now_s - self._reboot_sent_s > self.config.reboot_retry_s
            and self.alive
            and not self.clock.pending
        ):
            self._reboot_sent_s = now_s
            self._event(
                EventKind.REBOOT,
                f"no reboot seen {self.config.reboot_retry_s:g} s after the command: asking again",
                Severity.NOTICE,
            )
            self._command(mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, (1.0,), "reboot", now_s)
