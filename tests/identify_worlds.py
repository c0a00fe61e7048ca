"""The identification on each foreign world, measured: `python -m tests.identify_worlds`.

For each world of configs/worlds/ (t200_12v, sim_thrusters, bluff_body, foreign) it runs
`rov-companion sim --world W --vehicle configs/vehicles/bluerov2.yaml --identify
--controllers dobmpc,mpc --out OUT/W` (SITL + daemon + upload processes over loopback,
lockstep; the world's own drifting current; the daemon flies the identification programme,
fits it, writes the identified file, then each controller flies the paper's circle with it),
unless `--from OUT` reads runs already made. It prints one markdown table: the identify
outcome, the programme's duration and its largest distance from the start (the SITL's truth
log), the fitted effective masses and yaw inertia (per commanded newton) against the truth,
the held-out validation per axis, and the truth's DOBMPC and MPC RMS over [30 s, 120 s].

Where the world's hydrodynamics have the fitted form (t200_12v: Table A1 of von Benzon et al.)
the truth column is per commanded newton, the truth's value over the 12 V curve's thrust scale
(`T200_12V_SCALE`, its forward and reverse extremes over the 16 V curve's, 0.707 and 0.717):
the controller commands newtons through the 16 V curve. Elsewhere the truth is not in the
fitted form: the validation is the figure. `--write` also writes the table between the
``identify-worlds`` markers of docs/results/identification.md.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from rov_companion.ground.identify import parse_fitted, parse_validation
from rov_companion.lab.sim_mavlink import read_csv_columns
from sitl.config import load_config
from tests.results_pages import markers, write_section

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "results" / "identification.md"
SECTION = "identify-worlds"
WORLDS = ("t200_12v", "sim_thrusters", "bluff_body", "foreign")
FITTED_FORM = {"t200_12v"}
T200_12V_SCALE = (36.4 / 51.48 + 28.6 / 39.91) / 2.0


def run_world(world: str, out: Path) -> None:
    cmd = [sys.executable, "-m", "rov_companion", "sim", "--world",
           str(REPO / "configs" / "worlds" / f"{world}.yaml"), "--vehicle",
           str(REPO / "configs" / "vehicles" / "bluerov2.yaml"), "--identify",
           "--controllers", "dobmpc,mpc", "--out", str(out / world)]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=REPO)
    (out / f"{world}.txt").write_text(result.stdout + result.stderr)


def row(world: str, out: Path) -> str:
    text = (out / f"{world}.txt").read_text()
    lines = text.splitlines()
    verdict = next((x for x in lines if x.startswith(("identify accepted", "identify refused"))),
                   next((x for x in lines if "stopped" in x), "no verdict"))  # fmt: skip
    fitted: dict[str, float] = {}
    for x in lines:
        if x.startswith("identify fit: "):
            fitted |= parse_fitted(x)
    checked = next((x for x in lines if x.startswith("identify validation")), "")
    shares = parse_validation(verdict if "accepted" in verdict else checked)
    work = out / world / "identify"
    steps = read_csv_columns(work / "steps.csv")
    truth = read_csv_columns(work / "truth.csv")
    flying = (
        steps["mode"] == "identifying"
        if "mode" in steps
        else np.ones(len(steps["time_boot_ms"]), bool)
    )
    t_ms = steps["time_boot_ms"][flying]
    sel = (truth["time_boot_ms"] >= t_ms[0]) & (truth["time_boot_ms"] <= t_ms[-1])
    x, y = truth["x_m"][sel], truth["y_m"][sel]
    distance = float(np.max(np.hypot(x - x[0], y - y[0])))
    duration = float(steps["traj_time_s"][flying][-1])
    p = load_config(REPO / "configs" / "worlds" / f"{world}.yaml").world.truth_params()
    true = {"m_x": p.mass_kg - p.X_udot, "m_y": p.mass_kg - p.Y_vdot,
            "I_z": p.inertia_z_kg_m2 - p.N_rdot}  # fmt: skip
    if world in FITTED_FORM:
        vs = ", ".join(
            f"{n} {fitted.get(n, float('nan')):.4g} (truth {true[n] / T200_12V_SCALE:.4g})"
            for n in true
        )
    else:
        vs = ", ".join(f"{n} {fitted.get(n, float('nan')):.4g}" for n in true) + " (no fitted form)"
    extra = ", ".join(f"{n} {fitted[n]:.3g}" for n in ("lag_s", "dead_band_n") if n in fitted)
    held = ", ".join(f"{a} {v:.0%}" for a, v in shares.items())
    metrics_file = out / world / "metrics.json"
    if metrics_file.exists():
        m = json.loads(metrics_file.read_text())
        dob, mpc = m.get("dobmpc", {}), m.get("mpc", {})
        track = (f"{dob.get('pos_err_rms_m', float('nan')) * 1e3:.2f} mm, "
                 f"{np.degrees(dob.get('yaw_err_rms_rad', float('nan'))):.3f} deg | "
                 f"{mpc.get('pos_err_rms_m', float('nan')) * 1e3:.1f} mm "
                 f"({mpc.get('pos_err_rms_m', 0) / dob.get('pos_err_rms_m', 1):.0f}x)")  # fmt: skip
    else:
        track = "- | -"
    outcome = (
        "accepted"
        if verdict.startswith("identify accepted")
        else re.sub(r"^identify ", "", verdict)
    )
    return (f"| {world} | {outcome} | {duration:.0f} s | {distance:.2f} m | {vs}; {extra} | "
            f"{held} | {track} |")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(REPO / "out" / "identify_worlds"))
    parser.add_argument("--from", dest="from_dir", help="read the runs in this folder")
    parser.add_argument("--worlds", default=",".join(WORLDS))
    parser.add_argument("--write", action="store_true", help=f"write the table into {PAGE}")
    args = parser.parse_args(argv)
    out = Path(args.from_dir or args.out)
    worlds = args.worlds.split(",")
    if not args.from_dir:
        out.mkdir(parents=True, exist_ok=True)
        for w in worlds:
            run_world(w, out)
    lines = [
        "| world | identify | programme | max distance | fitted (per commanded N) | "
        "held-out explained | DOBMPC RMS pos, yaw | MPC RMS |",
        "|---|---|---|---|---|---|---|---|",
        *(row(w, out) for w in worlds),
    ]
    print(*lines, sep="\n")
    if args.write:
        write_section(PAGE, *markers(SECTION), "\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
