"""The emulated autopilot: its parts composed per boot, the routing of inbound messages, and
the periodic update (failsafes, then the telemetry due); see `sitl.autopilot` for the rules."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Final

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.dialects.v20.ardupilotmega import MAVLink_message as Message

from sitl.autopilot.buttons import Buttons
from sitl.autopilot.clock import BootClock, us
from sitl.autopilot.commands import Commands
from sitl.autopilot.failsafes import Failsafes
from sitl.autopilot.messages import COMPONENT_ID, SYSTEM_ID, statustext
from sitl.autopilot.modes import Modes
from sitl.autopilot.motor_test import MotorTest
from sitl.autopilot.outputs import RcInputs, ServoOutputs
from sitl.autopilot.params import NUM_OUTPUTS, AutopilotConfig, Parameters, canonical_param
from sitl.autopilot.telemetry import Streams, Telemetry
from sitl.link import SigningKey
from sitl.navigation import NavReport
from sitl.sensors import NavMeasurement

_BANNER: Final = "ArduSub V4.7.0-dev (rov-companion SITL)"


class ArduSubAutopilot:
    """The autopilot of the simulated vehicle; every method takes the simulated time `now_us`."""

    def __init__(
        self,
        config: AutopilotConfig,
        nav: NavMeasurement,
        now_us: int = 0,
        signing_key: SigningKey | None = None,
    ) -> None:
        self._config = config
        self._params = Parameters(config.params)
        self._nav = nav
        self._signing_key = signing_key
        self._rebooting_until_us: int | None = None
        self._boot_messages = self._boot(now_us)

    # ----------------------------------------------------------------- state at (re)boot
    def _boot(self, now_us: int) -> list[Message]:
        """Everything but the parameters and the signing key starts again at `now_us`."""
        self._clock = BootClock(now_us, self._config.ekf_position_delay_s)
        self._motor_test = MotorTest(now_us)
        self._modes = Modes(self._clock, self._motor_test)
        self._rc = RcInputs(self._params)
        self._outputs = ServoOutputs(self._params, self._rc, self._modes, self._motor_test)
        self._failsafes = Failsafes(self._params, self._rc, self._modes, self._motor_test, now_us)
        self._buttons = Buttons(self._params, self._modes)
        self._telemetry = Telemetry(
            self._config,
            self._clock,
            self._nav,
            self._modes,
            self._failsafes,
            self._rc,
            self._outputs,
        )
        self._streams = Streams(self._config, self._telemetry, now_us)
        commands = Commands(
            self._modes,
            self._motor_test,
            self._outputs,
            self._telemetry,
            self._streams,
            reboot=self._reboot,
        )
        self._handlers: dict[str, Callable[[Message, int, bool], list[Message]]] = {
            "HEARTBEAT": self._on_heartbeat,
            "RC_CHANNELS_OVERRIDE": self._on_rc_override,
            "MANUAL_CONTROL": self._on_manual_control,
            "COMMAND_LONG": commands.on_command,
            "COMMAND_INT": commands.on_command,
            "SET_MODE": commands.on_set_mode,
            "PARAM_REQUEST_LIST": self._params.on_request_list,
            "PARAM_REQUEST_READ": self._params.on_request_read,
            "PARAM_SET": self._params.on_set,
            "REQUEST_DATA_STREAM": self._streams.on_request_data_stream,
            "SETUP_SIGNING": self._on_setup_signing,
            "TIMESYNC": self._on_timesync,
        }
        return [
            statustext(mavlink.MAV_SEVERITY_INFO, _BANNER),
            statustext(mavlink.MAV_SEVERITY_INFO, "Frame: VECTORED"),
        ]

    def _reboot(self, now_us: int) -> None:
        self._rebooting_until_us = now_us + us(self._config.reboot_duration_s)

    # ----------------------------------------------------------------- public queries
    @property
    def armed(self) -> bool:
        return self._modes.armed

    @property
    def mode(self) -> int:
        return self._modes.mode

    @property
    def rebooting(self) -> bool:
        return self._rebooting_until_us is not None

    @property
    def boot_us(self) -> int:
        """Simulated time of the last boot [us] (time_boot_ms counts from it)."""
        return self._clock.boot_us

    @property
    def signing_key(self) -> SigningKey | None:
        """The stored signing key: the one at power-on or from the last SETUP_SIGNING."""
        return self._signing_key

    @property
    def gcs_sysid(self) -> int:
        return self._params.gcs_sysid

    def param(self, name: str) -> float:
        """Present value of a parameter (id or alias); KeyError if not emulated."""
        canonical = canonical_param(name)
        if canonical is None:
            raise KeyError(name)
        return self._params[canonical]

    def time_boot_ms(self, now_us: int) -> int:
        """The autopilot's clock: milliseconds since its last boot."""
        return self._clock.time_boot_ms(now_us)

    def ekf_has_position(self, now_us: int) -> bool:
        return not self.rebooting and self._clock.ekf_has_position(now_us)

    def next_due_us(self, now_us: int, nav_reported: bool) -> int | None:
        """When the next message streamed at an interval is due after `now_us` (None: none);
        `nav_reported`: the navigation streams follow `sitl.navigation`."""
        return None if self.rebooting else self._streams.next_due_us(now_us, nav_reported)

    def failsafe_active(self) -> bool:
        return self._failsafes.active()

    def start(self) -> list[Message]:
        """Messages of the first boot (banner); call once before the first `update`."""
        messages, self._boot_messages = self._boot_messages, []
        return messages

    def rc_in_us(self, channel: int, now_us: int) -> int:
        """RC input channel value (1-based) as the autopilot sees it: active override or 0."""
        return self._rc.rc_in_us(channel, now_us)

    def servo_outputs_us(self, now_us: int) -> tuple[int, ...]:
        """Pulse width [us] on outputs 1..16 now; 0 = no pulse."""
        if self.rebooting:
            return (0,) * NUM_OUTPUTS
        return self._outputs.outputs_us(now_us)

    # ----------------------------------------------------------------- periodic work
    def update(
        self, now_us: int, nav: NavMeasurement, reports: Sequence[NavReport] | None = None
    ) -> list[Message]:
        """Failsafes, time-outs and the telemetry due at `now_us` with the latest navigation.

        With `reports` (`sitl.navigation`), ATTITUDE and LOCAL_POSITION_NED follow them, when
        their stream is on, instead of their intervals: one message per report, stamped with
        the instant it describes."""
        self._nav = nav
        if self._rebooting_until_us is not None:
            if now_us < self._rebooting_until_us:
                return []
            self._rebooting_until_us = None
            out = self._boot(now_us)
        else:
            out = []
        self._telemetry.nav = nav
        out += self._failsafes.check(now_us)
        out += self._streams.due(now_us, reports)
        return out

    def restart_streams(self, since_us: int) -> None:
        """Every telemetry stream (heartbeat included) next due one interval after `since_us`."""
        self._streams.restart(since_us)

    # ----------------------------------------------------------------- inbound messages
    def receive(self, msg: Message, now_us: int, mavlink2: bool) -> list[Message]:
        """Act on one decoded message; `mavlink2` says whether it came in a MAVLink 2 frame."""
        if self.rebooting or not self._addressed_to_us(msg):
            return []
        src = msg.get_srcSystem()
        if src == SYSTEM_ID and msg.get_srcComponent() == COMPONENT_ID:
            return []
        handler = self._handlers.get(msg.get_type())
        if handler is None:
            return []
        return handler(msg, now_us, mavlink2)

    @staticmethod
    def _addressed_to_us(msg: Message) -> bool:
        # ArduPilot's routing hands a message to the vehicle only if it is broadcast or for it.
        target_system = getattr(msg, "target_system", getattr(msg, "target", 0))
        target_component = getattr(msg, "target_component", 0)
        return target_system in (0, SYSTEM_ID) and target_component in (0, COMPONENT_ID)

    def _from_gcs(self, msg: Message) -> bool:
        return bool(msg.get_srcSystem() == self.gcs_sysid)

    def _on_heartbeat(self, msg: Message, now_us: int, mavlink2: bool) -> list[Message]:
        if self._from_gcs(msg):
            self._failsafes.gcs_heard(now_us)
        return []

    def _on_rc_override(self, msg: Message, now_us: int, mavlink2: bool) -> list[Message]:
        self.override_arrived(msg, now_us)
        self.override_acts(msg, now_us, mavlink2)
        return []

    def override_arrived(self, msg: Message, now_us: int) -> None:
        """An RC_CHANNELS_OVERRIDE reached the autopilot at `now_us`: its failsafes hear the
        GCS and the pilot then (GCS_MAVLINK_Sub::handle_rc_channels_override), whenever its
        pulses act (`override_acts`, later with actuation latency, `sitl.latency`)."""
        if self.rebooting or not self._addressed_to_us(msg) or not self._from_gcs(msg):
            return
        self._failsafes.pilot_heard(now_us)
        self._failsafes.gcs_heard(now_us)

    def override_acts(self, msg: Message, now_us: int, mavlink2: bool) -> None:
        """An RC_CHANNELS_OVERRIDE's pulses take effect at `now_us` (the RC inputs)."""
        if self.rebooting or not self._addressed_to_us(msg) or not self._from_gcs(msg):
            return
        self._rc.on_rc_override(msg, now_us, mavlink2)

    def _on_manual_control(self, msg: Message, now_us: int, mavlink2: bool) -> list[Message]:
        if not self._from_gcs(msg) or msg.target != SYSTEM_ID:
            return []
        self._rc.on_manual_control(msg, now_us)
        self._failsafes.pilot_heard(now_us)
        self._failsafes.gcs_heard(now_us)
        return self._buttons.update(int(msg.buttons), now_us)

    def _on_timesync(self, msg: Message, now_us: int, mavlink2: bool) -> list[Message]:
        # GCS_MAVLINK::handle_timesync: a request (tc1 = 0) is answered with tc1 = the time
        # since boot in ns (AP_HAL::micros64() * 1000) and ts1 echoed.
        if int(msg.tc1) != 0:
            return []
        tc1_ns = max(0, now_us - self._clock.boot_us) * 1000
        return [mavlink.MAVLink_timesync_message(tc1_ns, int(msg.ts1))]

    def _on_setup_signing(self, msg: Message, now_us: int, mavlink2: bool) -> list[Message]:
        if self._modes.armed:
            text = "ERROR: Won't setup signing when armed"
            return [statustext(mavlink.MAV_SEVERITY_WARNING, text)]
        try:
            key = SigningKey(bytes(msg.secret_key), int(msg.initial_timestamp))
        except ValueError:
            # A timestamp past what a frame's six bytes carry: ArduPilot would sign with a
            # wrapped one that no peer accepts; the SITL keeps the key it has.
            return []
        self._signing_key = key
        return []
