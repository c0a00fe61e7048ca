"""The daemon's telemetry: HEARTBEAT at 1 Hz (type ONBOARD_CONTROLLER, custom_mode = mode),
NAMED_VALUE_FLOAT every `telemetry.period_s` (see `TELEMETRY_NAMES`), and the one-line status.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.daemon.outputs import CoreOutput, Destination, Send
from rov_companion.daemon.state import CoreState
from rov_companion.ground.protocol import (
    ACTUATION_SOURCES,
    GROUND_TELEMETRY_NAMES,
    LAG_SOURCES,
    TELEMETRY_NAMES,
    Mode,
)
from rov_companion.mavlink.link import MavMessage


class Telemetry:
    """What the daemon reports of itself, paced on the monotonic clock [s]."""

    def __init__(self, s: CoreState, pilot_seen: Callable[[], bool] = lambda: False) -> None:
        self.s = s
        self._pilot_seen = pilot_seen
        self._next_heartbeat_s = 0.0
        self._next_telemetry_s = 0.0
        self._started_s: float | None = None

    def poll(self, now_s: float, out: CoreOutput) -> None:
        """The heartbeat and the telemetry values when they are due."""
        if self._started_s is None:
            self._started_s = now_s
            self._next_telemetry_s = now_s + self.s.config.telemetry.period_s
        if now_s >= self._next_heartbeat_s:
            self._next_heartbeat_s = now_s + 1.0
            out.sends.append(Send(self._heartbeat(), "both"))
        if now_s >= self._next_telemetry_s:
            self._next_telemetry_s = now_s + self.s.config.telemetry.period_s
            for m in self._telemetry(now_s):
                # The margin's basis goes to the ground tools only (GROUND_TELEMETRY_NAMES).
                to: Destination = "ground" if m.name in GROUND_TELEMETRY_NAMES else "both"
                out.sends.append(Send(m, to))

    def _heartbeat(self) -> MavMessage:
        s = self.s
        if s.mode is Mode.STOPPING and s.fault:
            status = mav.MAV_STATE_CRITICAL
        elif s.active or s.mode is Mode.MANUAL:
            status = mav.MAV_STATE_ACTIVE
        else:
            status = mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(
            mav.MAV_TYPE_ONBOARD_CONTROLLER,
            mav.MAV_AUTOPILOT_INVALID,
            mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            int(s.mode),
            status,
            3,
        )

    def values(self, now_s: float) -> dict[str, float]:
        """The NAMED_VALUE_FLOAT values (see TELEMETRY_NAMES)."""
        st = self.s
        traj = st.active_traj or st.trajectory
        values = dict.fromkeys(TELEMETRY_NAMES, 0.0)
        values["mode"] = float(st.mode)
        values["ready"] = 1.0 if st.session.ready else 0.0
        values["traj_t"] = st.traj_time_s
        values["traj_dur"] = traj.duration_s if traj is not None else 0.0
        values["fails"] = float(st.fails)
        values["fallbacks"] = float(st.fallbacks)
        values["hb_age"] = min(st.session.heartbeat_age_s(now_s), 1e6)
        values["rejects"] = float(st.estimator.rejections.total + st.other_boot)
        values["rx_errors"] = float(st.rx_errors)
        values["refused"] = float(st.refusals.total)
        values["pilot"] = 1.0 if self._pilot_seen() else 0.0
        d = st.delays.delays()
        values["pos_rate"] = st.delays.position_rate_hz or 0.0
        values["transport"] = d.transport_ms if d.transport_ms is not None else -1.0
        values["rtt"] = d.round_trip_ms if d.round_trip_ms is not None else -1.0
        values["actuation"] = d.actuation_ms if d.actuation_ms is not None else -1.0
        values["horizon"] = float(st.latency_ms())
        values["margin_ms"] = st.margin.margin_ms
        values["loop_dly"] = st.margin.delay_ms
        b = st.margin.basis
        values["mrg_act"] = b.actuation_s * 1e3
        values["act_src"] = float(ACTUATION_SOURCES.index(b.actuation_source))
        values["mrg_lag"] = b.thruster_lag_s * 1e3
        values["lag_src"] = float(LAG_SOURCES.index(b.lag_source))
        s = st.last_step
        if s is not None:
            e = s.step.error
            values.update(
                err_xy=float(math.hypot(e[0], e[1])),
                err_x=float(e[0]),
                err_y=float(e[1]),
                err_yaw=float(e[2]),
                dhat_x=float(s.step.d_hat[0]),
                dhat_y=float(s.step.d_hat[1]),
                dhat_yaw=float(s.step.d_hat[2]),
                solve_ms=s.step.solve_time_s * 1e3,
                state_age=float(s.estimate.pos_age_ms) + (d.transport_ms or 0.0),
                ref_x=float(s.reference.eta[0]),
                ref_y=float(s.reference.eta[1]),
                ref_yaw=float(s.reference.eta[2]),
                est_x=float(s.estimate.eta[0]),
                est_y=float(s.estimate.eta[1]),
                est_yaw=float(s.estimate.eta[2]),
            )
        return values

    def _telemetry(self, now_s: float) -> list[MavMessage]:
        uptime_ms = int((now_s - (self._started_s or now_s)) * 1000) & 0xFFFFFFFF
        return [
            mav.MAVLink_named_value_float_message(uptime_ms, name.encode(), value)
            for name, value in self.values(now_s).items()
        ]

    def status_text(self) -> str:
        """One line for `rov-companion status`."""
        s = self.s
        traj = s.active_traj or s.trajectory
        name = traj.name if traj is not None else "none"
        duration = f"{traj.duration_s:g}" if traj is not None else "-"
        parts = [
            f"mode={s.mode.name.lower()}",
            f"traj={name}",
            f"t={s.traj_time_s:.1f}/{duration}s",
            f"vehicle={s.session.phase.value}",
            f"armed={'yes' if s.session.armed else 'no'}",
            f"pilot={'seen' if self._pilot_seen() else 'none'}",
        ]
        parts.append(self.delays_text())
        if s.margin.result is not None:
            parts.append(f"margin={s.margin.margin_ms:.0f}ms@{s.margin.delay_ms:.0f}ms"
                         f"({self.margin_basis_text()})")  # fmt: skip
        if s.session.refusal:
            parts.append(f"refused={s.session.refusal}")
        if s.stop_reason:
            parts.append(f"last_stop={s.stop_reason}")
        return " ".join(parts)

    def margin_basis_text(self) -> str:
        """What the margin was computed for, short (the status line has 200 characters): the
        actuation's source (its figure when it is not the measured one shown beside) and the
        thruster lag's (its figure when known)."""
        b = self.s.margin.basis
        act = f"act:{b.actuation_source}"
        if b.actuation_source != "measured":
            act = f"act={b.actuation_s * 1e3:.0f}ms:{b.actuation_source}"
        lag = f"lag:{b.lag_source}"
        if b.lag_source != "unknown":
            lag = f"lag={b.thruster_lag_s * 1e3:.0f}ms:{b.lag_source}"
        return f"{act},{lag}"

    def delays_text(self) -> str:
        """The measured delays for the status line: `-` where nothing is measured yet."""
        st = self.s
        d = st.delays.delays()

        def ms(v: float | None) -> str:
            return "-" if v is None else f"{v:.0f}ms"

        rate = st.delays.position_rate_hz
        age = "-"
        if st.last_step is not None:
            age = f"{st.last_step.estimate.pos_age_ms + (d.transport_ms or 0.0):.0f}ms"
        return (
            f"transport={ms(d.transport_ms)} rtt={ms(d.round_trip_ms)} "
            f"actuation={ms(d.actuation_ms)} position_age={age} "
            f"position_rate={'-' if rate is None else f'{rate:.1f}Hz'}"
        )
