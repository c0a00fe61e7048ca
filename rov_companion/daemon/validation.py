"""The validation flight of a loaded vehicle file: tracking error and the model's predictions.

After `vehicle load` (`rov_companion.daemon.vehicle_files`) the next tracking flight is
recorded step by step; when it ends (its trajectory's end, a stop, the guard) the daemon
reports in one STATUSTEXT starting "validate: " (`report_text`, read back by
`rov_companion.ground.commission.parse_validation`):

- the tracking error: RMS of the horizontal position error and of the yaw error over the
  steps from `settle_s` of trajectory time on (the start of a circle is a velocity step, and
  the vehicle may have drifted from the pose it starts at); the predictions start there too;
- predicted against measured motion: from each step's estimated state, the model of the
  loaded file (eq. 6: M_eta eta_ddot + C_eta eta_dot = B_eta F + d_M, with d_M the observer's
  D_hat of that step, eq. 7-9, held constant in the body frame: the damping it carries turns
  with the vehicle) is integrated over `horizon_s` under the forces the loop sent, and its
  pose compared with the estimate `horizon_s` later; the same for a constant-velocity guess,
  so the share of the motion the model explains is known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rov_companion.control.model import HorizontalModel, rotation_J

FloatArray = NDArray[np.float64]

# Sub-steps per control period of the prediction's integration (RK2 at 10 ms for 0.1 s).
_SUBSTEPS = 10


@dataclass(frozen=True)
class ValidationResult:
    """One validation flight's figures; distances [m], angles [rad], times [s]."""

    trajectory: str
    duration_s: float
    settle_s: float
    tracking_rms_m: float
    tracking_yaw_rms_rad: float
    horizon_s: float
    windows: int
    predict_rms_m: float
    predict_yaw_rms_rad: float
    constant_velocity_rms_m: float


class ValidationRecord:
    """The steps of one tracking flight: time, estimate, forces, D_hat, tracking error."""

    def __init__(self, trajectory: str) -> None:
        self.trajectory = trajectory
        self._t_s: list[float] = []
        self._traj_t_s: list[float] = []
        self._eta: list[FloatArray] = []
        self._eta_dot: list[FloatArray] = []
        self._forces: list[FloatArray] = []
        self._d_hat: list[FloatArray] = []
        self._error: list[FloatArray] = []

    def __len__(self) -> int:
        return len(self._t_s)

    def add(
        self,
        time_boot_ms: int,
        traj_time_s: float,
        eta: FloatArray,
        eta_dot: FloatArray,
        forces_n: FloatArray,
        d_hat: FloatArray,
        error: FloatArray,
    ) -> None:
        """One control step: NED pose and rate, forces sent [N], D_hat (earth frame), E (eq. 13)."""
        self._t_s.append(time_boot_ms * 1e-3)
        self._traj_t_s.append(traj_time_s)
        self._eta.append(np.array(eta, dtype=float))
        self._eta_dot.append(np.array(eta_dot, dtype=float))
        self._forces.append(np.array(forces_n, dtype=float))
        self._d_hat.append(np.array(d_hat, dtype=float))
        self._error.append(np.array(error, dtype=float))

    def result(
        self, model: HorizontalModel, *, settle_s: float, horizon_s: float
    ) -> ValidationResult | None:
        """The flight's figures (None with fewer steps than one prediction window needs)."""
        n = len(self._t_s)
        if n < 3:
            return None
        t = np.array(self._t_s)
        traj_t = np.array(self._traj_t_s)
        err = np.array(self._error)
        sel = traj_t >= settle_s
        if not np.any(sel):
            sel = np.ones(n, dtype=bool)
        pos_err = np.hypot(err[sel, 0], err[sel, 1])
        yaw_err = np.abs(err[sel, 2])
        pred, cv, yaw_pred = self._predictions(model, t, horizon_s, sel)
        return ValidationResult(
            trajectory=self.trajectory,
            duration_s=float(traj_t[-1] - traj_t[0]),
            settle_s=settle_s,
            tracking_rms_m=_rms(pos_err),
            tracking_yaw_rms_rad=_rms(yaw_err),
            horizon_s=horizon_s,
            windows=len(pred),
            predict_rms_m=_rms(np.array(pred)),
            predict_yaw_rms_rad=_rms(np.array(yaw_pred)),
            constant_velocity_rms_m=_rms(np.array(cv)),
        )

    def _predictions(
        self, model: HorizontalModel, t: FloatArray, horizon_s: float, starts: NDArray[np.bool_]
    ) -> tuple[list[float], list[float], list[float]]:
        """Position error of the model's and of constant velocity's predictions [m], and the
        model's yaw error [rad], one per window of `horizon_s` without a gap in the steps
        that starts at a step of `starts` (those after the settling time)."""
        eta, eta_dot = np.array(self._eta), np.array(self._eta_dot)
        forces, d_hat = np.array(self._forces), np.array(self._d_hat)
        pred: list[float] = []
        cv: list[float] = []
        yaw: list[float] = []
        n = len(t)
        for k in np.nonzero(starts)[0]:
            j = int(np.searchsorted(t, t[k] + horizon_s - 1e-6))
            if j >= n or abs(t[j] - t[k] - horizon_s) > 0.02 * horizon_s + 1e-3:
                continue
            gaps = np.diff(t[k : j + 1])
            if len(gaps) == 0 or gaps.max() > 1.6 * gaps.min():
                continue  # a lost step: the forces flown in between are not known
            x, v = eta[k].copy(), eta_dot[k].copy()
            d_body = rotation_J(float(eta[k, 2])).T @ d_hat[k]
            for i in range(k, j):
                x, v = _integrate(model, x, v, forces[i], d_body, float(t[i + 1] - t[i]))
            pred.append(float(np.hypot(*(x[:2] - eta[j, :2]))))
            guess = eta[k, :2] + eta_dot[k, :2] * (t[j] - t[k])
            cv.append(float(np.hypot(*(guess - eta[j, :2]))))
            yaw.append(abs(math.remainder(float(x[2] - eta[j, 2]), math.tau)))
        return pred, cv, yaw


def _integrate(
    model: HorizontalModel,
    eta: FloatArray,
    eta_dot: FloatArray,
    forces_n: FloatArray,
    d_body: FloatArray,
    dt_s: float,
) -> tuple[FloatArray, FloatArray]:
    """eq. 6 over `dt_s` under constant forces and a disturbance constant in the body frame
    (`d_body`, earth frame J(psi) d_body): midpoint steps (RK2)."""
    h = dt_s / _SUBSTEPS
    x, v = eta, eta_dot
    for _ in range(_SUBSTEPS):
        a1 = model.known_acceleration(float(x[2]), v, forces_n) + rotation_J(float(x[2])) @ d_body
        vm = v + 0.5 * h * a1
        xm = x + 0.5 * h * v
        a2 = (
            model.known_acceleration(float(xm[2]), vm, forces_n) + rotation_J(float(xm[2])) @ d_body
        )
        x = x + h * vm
        v = v + h * a2
    return x, v


def _rms(values: FloatArray) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else math.nan


def report_text(r: ValidationResult) -> str:
    """The "validate: ..." STATUSTEXT (its numbers in mm and deg, as the operator reads them)."""
    explained = (
        f"{100.0 * r.predict_rms_m / r.constant_velocity_rms_m:.0f} %"
        if r.constant_velocity_rms_m > 0
        else "n/a"
    )
    return (
        f"validate: tracked {r.trajectory} {r.duration_s:.0f} s; "
        f"tracking RMS {r.tracking_rms_m * 1e3:.2f} mm, "
        f"yaw {math.degrees(r.tracking_yaw_rms_rad):.3f} deg from {r.settle_s:g} s; "
        f"{r.horizon_s:g} s prediction RMS {r.predict_rms_m * 1e3:.2f} mm, "
        f"yaw {math.degrees(r.predict_yaw_rms_rad):.3f} deg over {r.windows} windows "
        f"(constant velocity {r.constant_velocity_rms_m * 1e3:.2f} mm: {explained})"
    )
