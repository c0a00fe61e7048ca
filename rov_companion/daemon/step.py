"""The control loop on the vehicle's clock: state samples in, one override per control period.

A LOCAL_POSITION_NED or ATTITUDE whose time_boot_ms reaches the next tick triggers one step
(estimate at that time -> controller -> thrust curve -> override), so the loop runs the same
against real time and a lockstep simulator. A non-finite or stale state, repeated solver
fallbacks and the loop guard's verdict stop the vehicle (`rov_companion.daemon.safety`).
"""

from __future__ import annotations

import numpy as np

from rov_companion.control.controllers import ControlStep, VehicleState
from rov_companion.control.estimator import (
    AttitudeSample,
    EstimatedState,
    PositionSample,
    RejectReason,
)
from rov_companion.control.observer import StaObserver
from rov_companion.control.thrusters import forces_to_pwm
from rov_companion.daemon.cadence import PositionCadence
from rov_companion.daemon.outputs import CoreOutput, Send, StepRecord, neutral_pwm
from rov_companion.daemon.safety import Safety
from rov_companion.daemon.state import ApplySession, CoreState
from rov_companion.ground.protocol import Mode
from rov_companion.mavlink.link import MavMessage
from rov_companion.mavlink.session_types import Severity
from rov_companion.trajectory.base import ReferencePoint, at_rest


class ControlLoop:
    """State samples, the tick on the vehicle's clock, and the control (or identify) step."""

    def __init__(self, s: CoreState, safety: Safety, apply_session: ApplySession) -> None:
        self.s = s
        self.safety = safety
        self._apply_session = apply_session
        self._period_ms = round(s.config.loop.period_s * 1000)
        self._next_tick_ms: int | None = None
        self._last_pos_ms: int | None = None
        self._last_att_ms: int | None = None
        self._cadence = PositionCadence(self._period_ms)
        self._last_att_rx_s = 0.0
        self._starting = False  # the last attitude came while a start was pending

    def forget_clock(self) -> None:
        """A new autopilot clock (a reboot): forget the old one's samples."""
        s = self.s
        s.estimator.reset()
        s.compensator.reset()
        s.delays.reset()
        self._cadence.reset()
        self._last_pos_ms = self._last_att_ms = self._next_tick_ms = None

    def on_position(self, msg: MavMessage, rx_ns: int, now_s: float, out: CoreOutput) -> None:
        s = self.s
        sample = PositionSample(
            int(msg.time_boot_ms),
            (float(msg.x), float(msg.y), float(msg.z)),
            (float(msg.vx), float(msg.vy), float(msg.vz)),
        )
        result = s.estimator.update(sample)
        if not result.accepted:
            self._on_rejected(result.reason, "LOCAL_POSITION_NED", now_s, out)
            return
        s.compensator.observe(sample)
        s.delays.on_position(sample.time_boot_ms)
        self._last_pos_ms = sample.time_boot_ms
        if self._last_att_ms is not None:
            # The position's age on arrival: the vehicle's present is the newest attitude's
            # stamp plus the time since it came (at most a period), for the loop's margin.
            since_ms = min(max(0.0, (now_s - self._last_att_rx_s) * 1e3), self._period_ms)
            present_ms = self._last_att_ms + since_ms
            s.position_ages_s.append(max(0.0, present_ms - sample.time_boot_ms) * 1e-3)
        self._cadence.position(sample.time_boot_ms, self._last_att_ms)
        if s.link_return is not None:
            # Fresh since the loss, without a gap as long as half the stale limit.
            gap_s = 0.5 * s.stale_limit_s
            last = s.last_pos_wall_s
            if s.fresh_since_s is None or last is None or now_s - last > gap_s:
                s.fresh_since_s = now_s
        s.last_pos_wall_s = now_s
        if s.active or s.start_deadline_s is not None:
            self._maybe_step(rx_ns, out)

    def on_attitude(self, msg: MavMessage, rx_ns: int, now_s: float, out: CoreOutput) -> None:
        s = self.s
        sample = AttitudeSample(
            int(msg.time_boot_ms),
            float(msg.roll),
            float(msg.pitch),
            float(msg.yaw),
            float(msg.rollspeed),
            float(msg.pitchspeed),
            float(msg.yawspeed),
        )
        result = s.estimator.update(sample)
        if not result.accepted:
            self._on_rejected(result.reason, "ATTITUDE", now_s, out)
            return
        s.compensator.observe(sample)
        self._last_att_ms = sample.time_boot_ms
        starting = s.start_deadline_s is not None and not s.active
        if starting and not self._starting and s.config.loop.lockstep_echo:
            # Against a lockstep simulator a start begins on the first state after it, at no
            # fixed place on the simulator's clock (it held the world still until then), and
            # forgets what the held world showed: the delay meter starts again (its TIMESYNC
            # requests then fall on the same states of every flight; its medians stay), and
            # so does the compensation's filter, whose covariance cycles through four values
            # in its last bits and so would carry how many held samples it saw.
            s.delays.reset()
            s.compensator.reset()
        self._starting = starting
        # The TIMESYNC goes before this call's override: in lockstep the override takes the step.
        sync = s.delays.on_attitude(sample.time_boot_ms, now_s, round(now_s * 1e9))
        out.sends.extend(Send(m, "autopilot") for m in sync)
        self._last_att_rx_s = now_s
        if s.start_deadline_s is not None and not s.active:
            self._maybe_step(rx_ns, out)
            return
        if not s.active:
            return
        if self._last_pos_ms is not None:
            # The attitude stream still runs: its clock tells how old the position is.
            age_ms = sample.time_boot_ms - self._last_pos_ms
            if age_ms > s.stale_limit_s * 1e3:
                self.safety.begin_stop(
                    out,
                    f"stale state: position {age_ms} ms old",
                    now_s,
                    fault=True,
                    link_lost=True,
                )
                return
        self._maybe_step(rx_ns, out)

    def _on_rejected(
        self, reason: RejectReason | None, what: str, now_s: float, out: CoreOutput
    ) -> None:
        name = reason.value if reason is not None else "unknown"
        self.s.log(out, "warning", "sample_rejected", f"{what} rejected: {name}", reason=name)
        if reason is RejectReason.NON_FINITE and self.s.active:
            self.safety.begin_stop(out, f"non-finite state ({what})", now_s, fault=True)

    def _maybe_step(self, rx_ns: int, out: CoreOutput) -> None:
        """One override per control period, when the attitude stream reaches the next tick
        and the period's position is in.

        The vehicle's present is the newest time_boot_ms received. ATTITUDE comes from the IMU
        and is stamped with the present; LOCAL_POSITION_NED describes an instant that may be
        in the past (a DVL fused late). When positions come once a period the step also waits
        for the period's position; when they come more slowly than the control period
        (`PositionCadence`), it does not, and their age is bridged by the estimator's
        prediction (`rov_companion.control.delay`). When the position stream trails the
        attitude stream by up to a quarter period (the streams' phases are the autopilot's),
        the step waits for the position of the tick, so it is taken at the position's time.
        If a sample lags by more than half a period, the step goes ahead with the estimator's
        prediction (when positions trail, a position that lags, or an attitude a period and a
        half past the tick: the next position comes just after the next attitude). A step
        that went ahead late (its newest sample well past the tick) moves the next tick on by
        a period when the grid's next one is less than three quarters of a period away, so a
        lost sample never costs two steps a few milliseconds apart.

        While arming for a start the override is neutral, and the arm command follows the
        first one: ArduSub disarms when armed without pilot input for FS_PILOT_TIMEOUT
        (counted from boot, armed or not), and overrides count as pilot input. Both go out on
        the vehicle's clock, so a lockstep simulator gets exactly one override per state.
        """
        s = self.s
        if self._last_pos_ms is None or self._last_att_ms is None:
            return
        newest = max(self._last_pos_ms, self._last_att_ms)
        tick = self._next_tick_ms
        if tick is not None:
            half = self._period_ms // 2
            attitude_in = self._last_att_ms >= tick - self._period_ms // 4
            # A position that trails the attitude is the period's last sample: when one is
            # lost, the next attitude comes just before the next position, and waits for it.
            late_ms = self._last_pos_ms if self._cadence.trails else newest
            one_late = late_ms >= tick + half or newest >= tick + self._period_ms + half
            ready = self._cadence.ready(tick, self._last_att_ms)
            if not ((attitude_in and ready) or one_late):
                return
        nxt = (tick if tick is not None else newest) + self._period_ms
        if nxt <= newest:
            # After a gap, tick from now rather than catching up with a burst of steps.
            nxt = newest + self._period_ms
        elif nxt - newest < self._period_ms * 3 // 4:
            nxt += self._period_ms
        self._next_tick_ms = nxt
        self._cadence.stepped()
        s.echo_answered_state(out, newest)
        if s.active:
            self._control_step(newest, rx_ns, out)
            return
        s.send_override(out, neutral_pwm(s.channels))
        if s.arm_pending and s.start_deadline_s is not None:
            s.arm_pending = False
            self._apply_session(s.session.request_arm(True, s.now_s), out)

    def _reference(self, t_ms: int, out: CoreOutput) -> ReferencePoint | None:
        s = self.s
        if s.mode is Mode.HOLDING:
            return s.hold_ref
        traj = s.active_traj
        if traj is None:
            return None
        if s.t0_ms is None:
            s.t0_ms = t_ms
        s.traj_time_s = s.traj_offset_s + (t_ms - s.t0_ms) * 1e-3
        if s.traj_time_s < traj.duration_s:
            # The predicted state (`_state_for_control`) describes the instant the override
            # acts, `horizon` ahead: the reference is the trajectory's at that instant.
            ahead_s = s.latency_ms() * 1e-3 if s.config.compensation.prediction else 0.0
            return traj.sample(min(s.traj_time_s + ahead_s, traj.duration_s))
        end = traj.sample(traj.duration_s)
        if s.config.tracking.on_end == "neutral":
            self.safety.begin_stop(out, f"{traj.name} ended", s.now_s, fault=False)
            return None
        s.hold_ref = at_rest(end.eta)
        s.traj_offset_s = s.traj_time_s = traj.duration_s
        s.set_mode(out, Mode.HOLDING, f"{traj.name} ended; holding its last point")
        return s.hold_ref

    def _state_for_control(self, t_ms: int, est: EstimatedState) -> VehicleState:
        """The controller's state at `t_ms`: the estimate, or its delay-compensated form."""
        observer = getattr(self.s.controller, "observer", None)
        own = observer.d_hat if isinstance(observer, StaObserver) else np.zeros(3)
        self.s.compensator.set_actuation_latency_ms(self.s.latency_ms())
        cs = self.s.compensator.state(t_ms, est.eta, est.eta_dot, own)
        return VehicleState(time_s=t_ms * 1e-3, eta=cs.eta, eta_dot=cs.eta_dot, d_hat=cs.d_hat)

    def _control_step(self, t_ms: int, rx_ns: int, out: CoreOutput) -> None:
        s = self.s
        est = s.estimator.estimate(t_ms)
        if not (np.all(np.isfinite(est.eta)) and np.all(np.isfinite(est.eta_dot))):
            self.safety.begin_stop(out, "non-finite state estimate", s.now_s, fault=True)
            return
        if not est.valid:
            self.safety.begin_stop(
                out,
                f"stale state: position {est.pos_age_ms} ms, attitude {est.att_age_ms} ms old",
                s.now_s,
                fault=True,
                link_lost=True,
            )
            return
        if s.mode is Mode.IDENTIFYING:
            self._identify_step(t_ms, est, rx_ns, out)
            return
        ref = self._reference(t_ms, out)
        if ref is None or not s.active:
            return
        s.last_ref = ref
        state = self._state_for_control(t_ms, est)
        step = s.controller.step(state, ref)
        try:
            pwm = forces_to_pwm(s.curve, step.forces_n, s.outputs)
        except ValueError:
            pwm = neutral_pwm(s.channels)
            step = ControlStep(
                forces_n=np.zeros(len(s.channels)),
                d_hat=step.d_hat,
                error=step.error,
                status="fallback:nonfinite_forces",
                iterations=step.iterations,
                solve_time_s=step.solve_time_s,
                step_time_s=step.step_time_s,
                slack_active=step.slack_active,
                ok=False,
            )
        s.send_override(out, pwm)
        s.compensator.applied(t_ms, step.forces_n)
        record = StepRecord(
            time_boot_ms=t_ms,
            traj_time_s=s.traj_time_s,
            mode=s.mode.name.lower(),
            reference=ref,
            estimate=est,
            step=step,
            pwm_us=tuple(pwm[ch] for ch in s.channels),
            rx_ns=rx_ns,
            transport_ms=_or_minus_one(s.delays.transport_ms),
            actuation_ms=_or_minus_one(s.delays.actuation_ms),
            horizon_ms=s.latency_ms(),
        )
        out.step = record
        s.last_step = record
        if step.ok and self._guard_stopped(step, out):
            return
        if step.ok:
            s.fails = 0
            return
        s.fails += 1
        s.fallbacks += 1
        s.log(out, "warning", "solver_fallback", f"solver fallback: {step.status}", count=s.fails)
        if s.fails >= s.config.safety.max_solver_failures:
            self.safety.begin_stop(
                out,
                f"solver failed {s.fails} times in a row ({step.status})",
                s.now_s,
                fault=True,
            )

    def _guard_stopped(self, step: ControlStep, out: CoreOutput) -> bool:
        """Feed the loop guard (`rov_companion.control.guard`); True when it stopped the vehicle."""
        s = self.s
        g = s.config.guard
        verdict = s.guard.update(step.forces_n, step.d_hat, step.error) if g.enabled else None
        if verdict is None:
            return False
        s.say(
            out, Severity.CRITICAL, "control_unstable", verdict.status_text, symptom=verdict.symptom
        )
        if g.on_detect == "warn":
            s.guard.reset()
            return False
        self.safety.begin_stop(out, f"control unstable: {verdict.text}", s.now_s, fault=True)
        return True

    def _identify_step(self, t_ms: int, est: EstimatedState, rx_ns: int, out: CoreOutput) -> None:
        """One step of the identification programme (`rov_companion.daemon.identify_mode`)."""
        s = self.s
        run = s.identify_run
        assert run is not None
        forces, ended = run.step(t_ms, est.eta, est.eta_dot)
        s.traj_time_s = run.time_s
        if ended:
            self.safety.begin_stop(out, ended, s.now_s, fault=not run.complete)
            return
        pwm = forces_to_pwm(s.curve, forces, s.outputs)
        s.send_override(out, pwm)
        zero = np.zeros(3)
        step = ControlStep(forces, zero, np.zeros(6), "identify", 0, 0.0, 0.0, False, True)
        record = StepRecord(t_ms, run.time_s, s.mode.name.lower(), at_rest(run.start_pose),
                            est, step, tuple(pwm[ch] for ch in s.channels), rx_ns)  # fmt: skip
        out.step = s.last_step = record


def _or_minus_one(value: float | None) -> float:
    return -1.0 if value is None else value
