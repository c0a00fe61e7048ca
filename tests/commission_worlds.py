"""The commissioning on each foreign world, measured: `python -m tests.commission_worlds`.

For each world of configs/worlds/ (t200_12v, sim_thrusters, bluff_body, foreign) it runs
`rov-companion sim --world W --vehicle configs/vehicles/bluerov2.yaml --commission --out OUT/W`
(the lockstep SITL with the world and its drifting current, the daemon started with it as at
power-on on the shipped BlueROV2 file, `rov-companion commission --connect` over loopback:
preflight, identification, validation flight, store; then DOBMPC and the MPC baseline fly the
paper's circle with the stored file over MAVLink), unless `--from OUT` reads runs already made
(each run's output in OUT/W.txt, its figures in OUT/W/metrics.json). A world takes about 40-80 s
of wall time. It prints two markdown tables: the short one of the README (the commissioning's
outcome, its duration on the SITL's clock, its largest distance from the programme's start, the
truth's DOBMPC and MPC position RMS and DOBMPC's yaw RMS over [30 s, 120 s]) and the detailed
one of docs/results/identification.md (the held-out motion explained, the fitted effective
masses and yaw inertia per commanded newton, the validation flight's tracking and 1 s
prediction RMS, the time spent waiting for the fit). `--write` also writes them between the
``commission-worlds`` markers of README.md and the ``commission-worlds-detail`` markers of the
results page.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from rov_companion.ground.identify import parse_fitted, parse_validation
from tests.results_pages import markers, write_section

REPO = Path(__file__).resolve().parents[1]
WORLDS = ("t200_12v", "sim_thrusters", "bluff_body", "foreign")
README = REPO / "README.md"
PAGE = REPO / "docs" / "results" / "identification.md"
SHORT, DETAIL = "commission-worlds", "commission-worlds-detail"

SHORT_HEADER = (
    "| world | commissioning | duration [s] | max distance [m] | DOBMPC RMS [mm] "
    "| MPC RMS [mm] | DOBMPC yaw RMS [deg] |\n|---|---|---:|---:|---:|---:|---:|"
)
DETAIL_HEADER = (
    "| world | held-out motion explained | fitted m_x, m_y [kg], I_z [kg m^2] "
    "| validation: tracking RMS [mm] | validation: 1 s prediction RMS [mm] (constant velocity) "
    "| waiting for the fit [s] | MPC / DOBMPC |\n|---|---|---|---:|---:|---:|---:|"
)
_VALIDATE = re.compile(
    r"tracking RMS (?P<track>[\d.]+) mm.*1 s prediction RMS (?P<pred>[\d.]+) mm.*"
    r"constant velocity (?P<cv>[\d.]+) mm"
)


def run_world(world: str, out: Path) -> None:
    cmd = [sys.executable, "-m", "rov_companion", "sim", "--world",
           str(REPO / "configs" / "worlds" / f"{world}.yaml"), "--vehicle",
           str(REPO / "configs" / "vehicles" / "bluerov2.yaml"), "--commission",
           "--out", str(out / world)]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=REPO)
    (out / f"{world}.txt").write_text(result.stdout + result.stderr)


def outcome(text: str) -> str:
    """The verdict: passed, or the failed step and why (the CLI's stderr line)."""
    failed = next((x for x in text.splitlines() if x.startswith("commission: FAILED at ")), "")
    if failed:
        return failed.removeprefix("commission: ").split(";")[0]
    if any(x.startswith("commission: passed") for x in text.splitlines()):
        return "passed"
    return "no verdict (see the run's output)"


def _metrics(world: str, out: Path) -> Mapping[str, Any]:
    file = out / world / "metrics.json"
    return json.loads(file.read_text()) if file.exists() else {}


def _mm(m: Mapping[str, Any], name: str) -> str:
    value = m.get(name, {}).get("pos_err_rms_m")
    return f"{value * 1e3:.2f}" if isinstance(value, float) else "-"


def short_row(world: str, out: Path) -> str:
    text = (out / f"{world}.txt").read_text()
    m = _metrics(world, out)
    c = m.get("commission", {})
    yaw = m.get("dobmpc", {}).get("yaw_err_rms_rad")
    return (
        (
            f"| {world} | {outcome(text)} | {c['duration_s']:.0f} | {c['max_distance_m']:.2f} | "
            if c
            else f"| {world} | {outcome(text)} | - | - | "
        )
        + f"{_mm(m, 'dobmpc')} | {_mm(m, 'mpc')} | "
        + (f"{np.degrees(yaw):.3f} |" if isinstance(yaw, float) else "- |")
    )


def detail_row(world: str, out: Path) -> str:
    lines = (out / f"{world}.txt").read_text().splitlines()
    fitted: dict[str, float] = {}
    for x in lines:
        if x.startswith("identify fit: "):
            fitted |= parse_fitted(x)
    checked = next((x for x in lines if x.startswith("identify validation")), "")
    held = ", ".join(f"{a} {v:.0%}" for a, v in parse_validation(checked).items()) or "-"
    masses = ", ".join(f"{fitted[n]:.4g}" for n in ("m_x", "m_y", "I_z") if n in fitted) or "-"
    flight = next((x for x in lines if x.startswith("validate: tracked ")), "")
    v = _VALIDATE.search(flight)
    track, pred = (v["track"], f"{v['pred']} ({v['cv']})") if v else ("-", "-")
    m = _metrics(world, out)
    waiting = m.get("commission", {}).get("waiting_s")
    d = m.get("dobmpc", {}).get("pos_err_rms_m")
    p = m.get("mpc", {}).get("pos_err_rms_m")
    ratio = f"{p / d:.0f}x" if isinstance(d, float) and isinstance(p, float) else "-"
    return (
        f"| {world} | {held} | {masses} | {track} | {pred} | "
        f"{f'{waiting:.0f}' if isinstance(waiting, float) else '-'} | {ratio} |"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(REPO / "out" / "commission_worlds"))
    parser.add_argument("--from", dest="from_dir", help="read the runs in this folder")
    parser.add_argument("--worlds", default=",".join(WORLDS))
    parser.add_argument(
        "--write", action="store_true", help=f"write the tables into {README} and {PAGE}"
    )
    args = parser.parse_args(argv)
    out = Path(args.from_dir or args.out)
    worlds = args.worlds.split(",")
    if not args.from_dir:
        out.mkdir(parents=True, exist_ok=True)
        for w in worlds:
            run_world(w, out)
    short = "\n".join([SHORT_HEADER, *(short_row(w, out) for w in worlds)])
    detail = "\n".join([DETAIL_HEADER, *(detail_row(w, out) for w in worlds)])
    print(short, "", detail, sep="\n")
    if args.write:
        write_section(README, *markers(SHORT), short)
        write_section(PAGE, *markers(DETAIL), detail)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
