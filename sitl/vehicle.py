"""The simulated vehicle without I/O: autopilot emulation, thrusters, truth plant, sensors.

The ArduSub emulation decides the servo outputs, the world's thrusters
(`sitl.dynamics.ThrusterModel`) turn the pulses on the wired outputs into thruster forces, the
truth plant moves, the sensors report, and each step is written to the truth log. It runs on
simulated time only; the shell (`sitl.server`) hands it decoded messages and decides when it
steps, and whether the world moves in a step: a lockstep idle step may hold it still
(`clock.lockstep_freeze_idle`), with only the autopilot's clock running on. The world then
keeps a clock of its own (the time it has moved); the navigation model runs on it.

In lockstep (or with latency on) a step is cut at every instant inside it at which a streamed
message is due, so a stream asked for faster than the steps (SERVO_OUTPUT_RAW at 100 Hz) keeps
its rate and its stamps; in real time without latency the streams go at the steps' ends, as a
message made inside a step would otherwise leave up to a step late.
With `latency` on (`sitl.latency`), an RC_CHANNELS_OVERRIDE acts its actuation latency after it
arrives (the failsafes hear the GCS on its arrival, as ArduSub's) and what the autopilot sends
arrives its transport latency after it leaves; the step is then also cut where an override
acts and where a navigation report is due, so the timing is that of the simulated clock, not of
the steps. A step returns what has arrived by its end.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20.ardupilotmega import MAVLink_message as Message

from sitl.autopilot.core import ArduSubAutopilot
from sitl.config import SitlConfig
from sitl.dynamics import ThrusterModel, ThrusterModelConfig, TruthPlant, TruthState
from sitl.latency import DelayLine, LatencyConfig
from sitl.navigation import NavigationModel, NavReport
from sitl.sensors import NavMeasurement, Sensors
from sitl.truthlog import TruthLogWriter, TruthRow


class Simulator:
    """Autopilot emulation + thrusters + truth plant + sensors, stepped in simulated time.

    `signing_timestamp` [10 us since 2015-01-01] is when the signing key stored at power-on
    (configuration `signing.key`) was last saved; the shell gives the wall-clock time.
    """

    def __init__(
        self,
        config: SitlConfig,
        truth_log: TruthLogWriter | None = None,
        signing_timestamp: int = 0,
    ) -> None:
        world = config.world
        eta0 = np.array([*world.initial_pos_ned_m, world.initial_yaw_rad], dtype=float)
        self._plant = TruthPlant(world.truth_params(), eta0, seed=config.seed)
        self._sensors = Sensors(
            config.sensors,
            np.random.default_rng([config.seed, 1]),
            depth_m=world.depth_m,
            roll_rad=world.roll_rad,
            pitch_rad=world.pitch_rad,
        )
        self._n_thrusters = len(world.vehicle.thruster_angles_rad)
        self._thrusters = ThrusterModel(
            world.thruster_model or ThrusterModelConfig(reverse_ratio=(1.0,) * self._n_thrusters)
        )
        self._wiring = config.thrusters
        self._log = truth_log
        self._time_us = 0
        self._world_us = 0  # simulated time the world has moved (less the steps held still)
        self._held = False
        self._idle = False  # held in an idle step (`step`)
        self._newest_state_ms = -1  # time_boot_ms of the newest ATTITUDE arrived
        self._held_state_us: int | None = None  # the newest ATTITUDE made while held
        self._navigation = (
            NavigationModel(config.navigation, np.random.default_rng([config.seed, 2]))
            if config.navigation.enabled
            else None
        )
        # Without latency both lines are of zero delay: items out as they come in.
        latency = config.latency if config.latency.enabled else LatencyConfig()
        self._latency_on = config.latency.enabled
        # Real time computes a step after its end: a message made inside it would leave up to
        # a step late, so there the streams go at the steps' ends unless latency is on.
        self._cut_at_streams = config.clock.lockstep or config.latency.enabled
        self._actuation: DelayLine[tuple[Message, bool]] = DelayLine(
            latency.actuation, np.random.default_rng([config.seed, 3])
        )
        self._transport: DelayLine[Message] = DelayLine(
            latency.transport, np.random.default_rng([config.seed, 4])
        )
        self._nav = self._sensors.measure(self._plant.state())
        self.autopilot = ArduSubAutopilot(
            config.autopilot,
            self._nav,
            now_us=0,
            signing_key=config.signing.stored_key(signing_timestamp),
        )

    @property
    def time_us(self) -> int:
        """Simulated time since the simulator started [us] (continuous across reboots)."""
        return self._time_us

    def truth(self) -> TruthState:
        """The true state now (what the truth log records)."""
        return self._plant.state()

    def start(self) -> list[Message]:
        """The first messages (boot banner, first telemetry); logs the initial state."""
        state = self._plant.state()
        out = self.autopilot.start()
        out += self._update_autopilot(self._measure(state), world=True)
        self._write_log(state, self.autopilot.servo_outputs_us(self._time_us))
        return self._sent(out)

    def _sent(self, messages: list[Message]) -> list[Message]:
        """What has arrived by now of what the autopilot sent (all of it without latency)."""
        self._transport_all(messages)
        return self._arrived_by(self._time_us)

    def _arrived_by(self, until_us: int) -> list[Message]:
        """The messages on their way due by `until_us`, noting the newest state among them."""
        out = self._transport.pop_due(until_us)
        for msg in out:
            if msg.get_type() == "ATTITUDE":
                self._newest_state_ms = int(msg.time_boot_ms)
        return out

    def _transport_all(self, messages: list[Message], now_us: int | None = None) -> None:
        """Send `messages` at `now_us` (default: the present). While the world is held they
        take the fixed transport latency only: a held world draws nothing at random (as its
        sensors do not), so how long it was held leaves no trace in the draws after."""
        t = self._time_us if now_us is None else now_us
        for msg in messages:
            self._transport.push(t, msg, jitter=not self._held)
            if self._held and msg.get_type() == "ATTITUDE":
                self._held_state_us = t

    def next_arrival_us(self) -> int | None:
        """When the next message on its way arrives (None: none on its way)."""
        return self._transport.next_due_us()

    def arrived(self, until_us: int) -> list[Message]:
        """The messages on their way that have arrived by `until_us` (real time between
        steps, `sitl.server`)."""
        return self._arrived_by(until_us)

    def next_state_us(self, within_us: int) -> int | None:
        """When the next ATTITUDE on its way arrives, if within `within_us` from now (the
        lockstep's next state, `sitl.server`); None: none on its way that soon."""
        for due, msg in self._transport.due_items():
            if msg.get_type() == "ATTITUDE" and self._time_us < due <= self._time_us + within_us:
                return due
        return None

    def _measure(self, state: TruthState) -> NavMeasurement:
        self._nav = self._sensors.measure(state)
        return self._nav

    def _update_autopilot(self, nav: NavMeasurement, world: bool) -> list[Message]:
        """The autopilot at the present instant; with the navigation model only while the world
        moves (`_held_reports` while it is held still)."""
        if self._navigation is None:
            return self.autopilot.update(self._time_us, nav)
        if not world:
            return self.autopilot.update(self._time_us, nav, self._held_reports(nav))
        # The navigation model runs on the world's time; its reports go out on the autopilot's.
        self._navigation.record(self._world_us, nav)
        offset_us = self._time_us - self._world_us
        reports = [
            dataclasses.replace(r, instant_us=r.instant_us + offset_us)
            for r in self._navigation.reports(self._world_us)
        ]
        return self.autopilot.update(self._time_us, nav, reports)

    def receive(self, msg: Message, mavlink2: bool, now_us: int | None = None) -> list[Message]:
        """Hand one decoded message to the autopilot at `now_us` (default: the present step);
        an override waits its actuation latency (module docstring)."""
        t = self._time_us if now_us is None else max(self._time_us, now_us)
        replies = []
        if msg.get_type() == "RC_CHANNELS_OVERRIDE":
            # Heard on arrival (the failsafes), in force after the actuation latency.
            self.autopilot.override_arrived(msg, t)
            self._actuation.push(t, (msg, mavlink2), jitter=not self._held)
            self._act_due(t)
        else:
            replies = self.autopilot.receive(msg, t, mavlink2)
        self._transport_all(replies, t)
        return self._arrived_by(t)

    def _act_due(self, now_us: int) -> None:
        """The overrides whose actuation latency has passed by `now_us` act."""
        for msg, mavlink2 in self._actuation.pop_due(now_us):
            self.autopilot.override_acts(msg, now_us, mavlink2)

    def thrust_from_outputs(self, outputs_us: tuple[int, ...]) -> NDArray[np.float64]:
        """Force of each of the paper's thrusters [N] for the servo pulses [us]; 0 us -> 0 N."""
        thrust = np.zeros(self._n_thrusters)
        for w in self._wiring:
            pwm = outputs_us[w.output - 1]
            if pwm > 0:
                i = w.paper_thruster - 1
                thrust[i] = w.direction * self._thrusters.thrust_n(i, pwm)
        return thrust

    def _held_periods_us(self) -> tuple[int, int] | None:
        """While the world is held: attitude every first, position every second [us] on the
        autopilot's clock (the navigation model's attitude interval, and its position interval
        in whole attitude intervals); None without a navigation model."""
        if self._navigation is None:
            return None
        attitude_us = round(1e6 / self._navigation.config.attitude.rate_hz)
        position_us = round(1e6 / self._navigation.config.position.rate_hz)
        return attitude_us, attitude_us * max(1, -(-position_us // attitude_us))

    def _held_period_us(self) -> int | None:
        """How often the held world reports now [us]: every attitude interval, but in idle
        steps every position interval (`_held_reports`)."""
        periods = self._held_periods_us()
        if periods is None:
            return None
        return periods[1] if self._idle else periods[0]

    def _next_held_report_us(self) -> int | None:
        """The next instant after now of the held world's reports (`_held_reports`)."""
        period_us = self._held_period_us()
        if period_us is None or self.autopilot.rebooting:
            return None
        since_us = self._time_us - self.autopilot.boot_us
        return self._time_us + period_us - since_us % period_us

    def _held_reports(self, nav: NavMeasurement) -> list[NavReport]:
        """The held world's reports at the present, if it is one of their instants: attitude
        every attitude interval since boot, position every position interval
        (`_held_periods_us`), on the schedule the attitude stream keeps while the world moves,
        whatever the steps are cut at (arrivals, overrides acting). Regular and phase-locked to
        the boot, so what the daemon has seen of them when the world moves again is the same
        however long it was held (`may_resume`), and with transport latency each arrives an
        attitude interval after the one before, as the moving world's states do. In idle
        steps the attitude comes with each position only, so the client's first answer (it
        starts on whichever state arrives after it is told to) is to a position's state, on
        which the world may move at once: how the start fell on the wall clock leaves no
        trace in the order of what follows."""
        periods = self._held_periods_us()
        period_us = self._held_period_us()
        assert periods is not None and period_us is not None
        since_us = self._time_us - self.autopilot.boot_us
        if since_us % period_us:
            return []
        out = [NavReport("attitude", self._time_us, nav)]
        if since_us % periods[1] == 0:
            out.insert(0, NavReport("position", self._time_us, nav))
        return out

    def may_resume(self) -> bool:
        """Whether a driven step may move a held world now: with a navigation model only when
        the newest state that has arrived is a held position's instant (the client answers
        it: it has the position too, which goes just before), else always. A driven step that
        may not is taken held (the daemon's first answers, neutral while it arms)."""
        periods = self._held_periods_us()
        if not self._held or periods is None or self._newest_state_ms < 0:
            return not self._held or periods is None
        return (self._newest_state_ms * 1000) % periods[1] < 1000

    def step(self, dt_s: float, world: bool = True, idle: bool = False) -> list[Message]:
        """Advance by `dt_s`; returns what has arrived by its end (module docstring).

        The step is cut at every instant inside it at which a streamed message is due (in
        lockstep or with latency on: a message asked for at a higher rate than the steps comes
        at its rate, stamped with its instant) and, with latency on, at every override acting
        and navigation report due; between two cuts the outputs are held.

        `world` False holds the world still over the step (vehicle, current, sensor noise and
        the navigation model: a lockstep idle step, `clock.lockstep_freeze_idle`); only the
        autopilot's clock runs on. `idle`: a held step the client does not drive (its states
        every position interval, `_held_reports`). The first step that moves the world again
        restarts the autopilot's streams from the newest state the held world made (the
        heartbeat a second later, the next state one interval after it, as the held ones
        came), so what follows does not depend on how long it was held, nor on the phase the
        streams had, and with transport latency the states still arrive one interval apart
        (`_resume`).
        """
        self._act_due(self._time_us)
        outputs = self.autopilot.servo_outputs_us(self._time_us)
        end_us = self._time_us + round(dt_s * 1e6)
        if world and self._held:
            self._resume()
        elif not world:
            self._held = True
        self._idle = idle and not world
        state = self._plant.state()
        while self._time_us < end_us:
            t = self._next_event_us(end_us, world)
            if world:
                held = self.autopilot.servo_outputs_us(self._time_us)
                dt_us = t - self._time_us
                state = self._plant.step(self.thrust_from_outputs(held), dt_us * 1e-6)
                self._world_us += dt_us
            self._time_us = t
            self._act_due(t)
            nav = self._measure(state) if world else self._nav
            self._transport_all(self._update_autopilot(nav, world))
        self._write_log(state, outputs)
        return self._arrived_by(self._time_us)

    def _resume(self) -> None:
        """The world moves again from now: the streams go on from the newest held state's
        instant (`step`), the navigation model's attitude one interval after it."""
        self._held = False
        since_us = self._time_us if self._held_state_us is None else self._held_state_us
        self._held_state_us = None
        self.autopilot.restart_streams(since_us)
        periods = self._held_periods_us()
        if self._navigation is not None and periods is not None:
            # The held world was reported until now: no report after describes the world
            # before it moved again. On the world's clock (`_update_autopilot`).
            self._navigation.reported_until(self._world_us)
            next_us = max(since_us + periods[0], self._time_us)
            self._navigation.attitude_due(next_us - self._time_us + self._world_us)

    def _next_event_us(self, end_us: int, world: bool = True) -> int:
        """The first instant after now and at most `end_us` at which something happens."""
        now = self._time_us
        nav = self._navigation is not None
        candidates: list[int | None] = [end_us]
        if self._cut_at_streams:
            candidates.append(self.autopilot.next_due_us(now, nav))
        if not world:
            candidates.append(self._next_held_report_us())
        if self._latency_on:
            candidates.append(self._actuation.next_due_us())
            due_us = self._navigation.next_due_us() if self._navigation is not None else None
            if world and due_us is not None:
                # The navigation model runs on the world's time (`_update_autopilot`).
                candidates.append(due_us + self._time_us - self._world_us)
        return min(c for c in candidates if c is not None and now < c <= end_us)

    def _write_log(self, state: TruthState, outputs_us: tuple[int, ...]) -> None:
        if self._log is None:
            return
        ap = self.autopilot
        self._log.write(
            TruthRow(
                state=dataclasses.replace(state, time_s=self._time_us / 1e6),
                time_boot_ms=-1 if ap.rebooting else ap.time_boot_ms(self._time_us),
                servo_us=outputs_us,
                armed=ap.armed,
                mode=ap.mode,
            )
        )
