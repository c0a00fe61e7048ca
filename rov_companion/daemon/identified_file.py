"""`rov-companion identify --from-log`: fit a step log, print the result, write a vehicle file.

The written file is the base vehicle file (the thruster geometry, outputs, gains and weights,
and the rigid body as weighed) with the identified inertia in the controller's model:

- `rigid_body.added_mass` = [m_x - m, m_y - m, 0]: the identified effective surge and sway
  masses less the rigid-body mass m of the base file (if an effective mass comes out below m,
  m is lowered to it: the motion says the vehicle is not as heavy as the file says);
- `rigid_body.inertia_z_kg_m2` = the identified effective yaw inertia I_z (rigid body and
  added inertia cannot be told apart from motion, so all of it goes here).

The FBL of eq. 11 then cancels the inertia the vehicle has in the water; the damping is left
to the observer, as in the paper, and written as comments only. The thrusters' first-order lag,
when the fit identifies it, is written as `thrusters.lag_s` (the delay margin uses it,
`daemon.margin_watch`); refused, the base file's (if any) is kept. Every number carries a
comment saying where it came from.
"""

from __future__ import annotations

import argparse
import datetime
from pathlib import Path
from typing import Any

import yaml

from rov_companion.control.identify import (
    ALL_PARAMETERS,
    EXTRA_PARAMETERS,
    EXTRA_UNITS,
    PARAMETERS,
    UNITS,
    FitResult,
    IdentificationError,
    KnownRigidBody,
    fit,
)
from rov_companion.daemon.config_files import IDENTIFIED_BY, IDENTIFIED_HEADER, load_vehicle_config
from rov_companion.daemon.logs import read_step_log
from rov_companion.daemon.strict_yaml import ConfigError


def format_result(result: FitResult) -> str:
    """The fit as a table: value, standard deviation, accepted or why refused; then the
    residual and the held-out validation per axis."""
    lines = [f"{'parameter':12s} {'value':>12s} {'std':>10s}  unit            verdict"]
    for name, unit in zip(ALL_PARAMETERS, UNITS + EXTRA_UNITS, strict=True):
        e = result.estimates[name]
        verdict = "identified" if e.accepted else f"refused: {e.refused}"
        lines.append(f"{name:12s} {e.value:12.4f} {e.std:10.4f}  {unit:15s} {verdict}")
    lines.append(
        f"residual: position {result.pos_residual_rms_m * 1e3:.2f} mm RMS, yaw "
        f"{result.yaw_residual_rms_rad * 1e3:.2f} mrad RMS over {result.samples} poses; "
        f"condition number {result.condition_number:.3g}"
    )
    lines.append(
        f"validation on {result.held_out_segments} held-out segments: "
        f"{result.validation_text()} of the motion explained (needs "
        f"{result.min_explained * 100:.0f} %)"
    )
    return "\n".join(lines)


def identified_vehicle_text(
    base_file: Path, result: FitResult, known: KnownRigidBody, source: str
) -> str:
    """The vehicle file (YAML with comments) of the module docstring."""
    return vehicle_text(
        yaml.safe_load(base_file.read_text()), str(base_file), result, known, source
    )


def vehicle_text(
    data: dict[str, Any], base: str, result: FitResult, known: KnownRigidBody, source: str
) -> str:
    """`identified_vehicle_text` from the base vehicle's mapping `data` (named `base`)."""
    m_x, m_y, i_z = (result.value(n) for n in ("m_x", "m_y", "I_z"))
    mass = min(known.mass_kg, m_x, m_y)
    std = {n: result.estimates[n].std for n in PARAMETERS}
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    head = [
        f"{IDENTIFIED_HEADER}from {source} on {stamp}{IDENTIFIED_BY}",
        f"# Base file: {base} (everything not marked identified comes from it).",
        "# Added mass enters the controller's M (rov_companion.control.model.rigid_body_mass): the",
        "# FBL of eq. 11 cancels the inertia the vehicle has in the water, the observer",
        "# carries damping, currents and what the fit left.",
        f"# Fit residual: position {result.pos_residual_rms_m * 1e3:.2f} mm RMS, yaw "
        f"{result.yaw_residual_rms_rad * 1e3:.2f} mrad RMS; condition number "
        f"{result.condition_number:.3g}.",
        f"# Held-out validation ({result.held_out_segments} segments): "
        f"{result.validation_text()} of the motion explained.",
        "# Masses, damping and biases are per commanded newton (the thrust curve below): the",
        "# thrust scale k (true thrust / commanded) divides them all, so the controller needs",
        "# no k of its own; k itself is told apart only through the known m x_g, m y_g terms.",
        "# Identified damping, thruster and current terms (not used by the controller; lag_s",
        "# is written as thrusters.lag_s for the delay margin when identified):",
    ]
    for name, unit in zip(PARAMETERS[3:] + EXTRA_PARAMETERS,
                          UNITS[3:] + EXTRA_UNITS, strict=True):  # fmt: skip
        e = result.estimates[name]
        note = "" if e.accepted else f" (refused: {e.refused})"
        head.append(f"#   {name} = {e.value:.4g} +- {e.std:.2g} {unit}{note}")
    others = {k: v for k, v in data["controller"].items() if k != "rigid_body"}
    body = [
        "",
        "controller:",
        "  rigid_body:",
        f"    mass_kg: {mass:.6g}"
        + ("                 # base file (weighed)" if mass == known.mass_kg else
           "                 # identified: an effective mass below the base file's"),
        f"    inertia_z_kg_m2: {i_z:.6g}         # identified effective (rigid + added) "
        f"yaw inertia, +- {std['I_z']:.2g}",
        f"    cg_body_m: {list(known.cg_body_m)}   # base file",
        f"    added_mass: [{m_x - mass:.6g}, {m_y - mass:.6g}, 0.0]"
        f"   # identified m_x = {m_x:.5g} +- {std['m_x']:.2g} kg, m_y = {m_y:.5g} +- "
        f"{std['m_y']:.2g} kg, less mass_kg; yaw: in inertia_z_kg_m2",
    ]  # fmt: skip
    rest = yaml.safe_dump({"controller": others}, sort_keys=False).splitlines()[1:]
    thrusters = _thrusters_lines(data["thrusters"], result)
    return "\n".join([*head, *body, "  # from the base file:", *rest, "", *thrusters]) + "\n"


def _thrusters_lines(thrusters: dict[str, Any], result: FitResult) -> list[str]:
    """The base file's thrusters section, its `lag_s` the identified one when accepted."""
    base_lag = thrusters.get("lag_s")
    rest = {k: v for k, v in thrusters.items() if k != "lag_s"}
    lines = yaml.safe_dump({"thrusters": rest}, sort_keys=False).splitlines()
    e = result.estimates["lag_s"]
    if e.accepted:
        lines.append(f"  lag_s: {e.value:.4g}   # identified first-order lag, +- {e.std:.2g} s")
    elif base_lag is not None:
        lines.append(f"  lag_s: {base_lag}   # base file (the fit refused its own: {e.refused})")
    return lines


def main_identify(args: argparse.Namespace) -> int:
    """`rov-companion identify --from-log STEPS.csv --out VEHICLE.yaml [--vehicle BASE]`.

    Exit 0 when the fit was accepted (the file is written), 1 when it was refused.
    IdentificationError or ConfigError for a log or base file that cannot be used.
    """
    base = Path(args.vehicle)
    vehicle = load_vehicle_config(base).controller
    known = KnownRigidBody(vehicle.rigid_body.mass_kg, vehicle.rigid_body.cg_body_m)
    log = read_step_log(Path(args.from_log))
    result = fit(
        log,
        vehicle.geometry,
        known,
        pos_std_m=args.pos_std_m,
        yaw_std_rad=args.yaw_std_rad,
        max_relative_std=args.max_relative_std,
    )
    print(format_result(result))
    if not result.accepted:
        print(f"fit refused: {result.refusal}; no file written")
        return 1
    out = Path(args.out)
    text = identified_vehicle_text(base, result, known, str(args.from_log))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    try:
        load_vehicle_config(out)
    except ConfigError as exc:  # the file must load as it is written
        raise IdentificationError(f"{out}: the written file does not load: {exc}") from None
    print(f"wrote {out}")
    return 0
