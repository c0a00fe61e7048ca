"""`rov-companion commission --connect EP`: from the preflight to a validated, stored model.

Four steps against the daemon at EP, each printed with its outcome, and on a failure what to
do about it; the first that fails ends the run (`CommissionError` names it):

1. preflight: the daemon answers, is idle and its vehicle is set up (its own set-up is the
   preflight of the autopilot: it read SERVOn_FUNCTION, RC_OVERRIDE_TIME and the GCS id,
   wrote or refused them, and has a position estimate; `ready` says all of that held), and it
   can commission (`vehicle check`: identify.output and commission.vehicle_file set). With
   `--autopilot EP` the full `rov-companion check` runs against the autopilot as well.
2. identify: the daemon's identification programme and fit (`identify --connect`).
3. validate: `vehicle load` of the file the fit wrote, a small circle from the pose of the
   daemon's last step (`validation_circle`) uploaded and started; the daemon's
   "validate: ..." report (`rov_companion.daemon.validation`) is read back
   (`parse_validation`) and held against the bounds (`Bounds`).
4. store: `vehicle store`: the daemon writes the file to commission.vehicle_file, which it
   flies at every start from then on; the path is printed.

A failed validation sends the vehicle to neutral (`stop`) and the daemon back to the vehicle
file it started with (`vehicle revert`).
"""

from __future__ import annotations

import asyncio
import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.ground import upload
from rov_companion.ground.identify import identify_remote
from rov_companion.ground.protocol import (
    DaemonStatus,
    _tool_link,
    control_command,
    read_status,
    signing_hint,
    tool_signing,
)
from rov_companion.mavlink.link import MavlinkLink, MavMessage, parse_endpoint
from rov_companion.trajectory.shapes import Circle
from rov_companion.trajectory.validate import FeasibilityLimits

STEPS = ("preflight", "identify", "validate", "store")


class CommissionError(Exception):
    """A step failed: `step` is its name, the message what happened and what to do."""

    def __init__(self, step: str, text: str) -> None:
        super().__init__(text)
        self.step = step


@dataclass(frozen=True)
class Bounds:
    """What the validation flight must show: tracking RMS [m] and yaw RMS [rad] after the
    settling time, and the model's prediction RMS over the horizon [m].

    The prediction is the DOBMPC's own (the file's model with D_hat held over the MPC's
    horizon, 10 steps of 0.1 s): its error is floored by what D_hat carries that changes
    within a second (damping the controller's model leaves out, thruster lag), 6-30 mm on
    the 1 m validation circle of the SITL's worlds with a model that tracks to 1-2 mm. The
    default bound refuses gross errors (a model off by 10 cm within its own horizon), not
    that floor; the figure is printed either way. It cannot judge the masses alone: the
    observer's D_hat is relative to the model flown, and predictions with the masses scaled
    by 0.8 or 1.25 were worse for every model tried, right or wrong."""

    tracking_rms_m: float = 0.02
    yaw_rms_rad: float = math.radians(0.5)
    prediction_rms_m: float = 0.1

    def __post_init__(self) -> None:
        for key in ("tracking_rms_m", "yaw_rms_rad", "prediction_rms_m"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{key} must be > 0")


@dataclass(frozen=True)
class Validation:
    """The figures of a daemon's "validate: ..." report (SI units)."""

    trajectory: str
    duration_s: float
    tracking_rms_m: float
    yaw_rms_rad: float
    settle_s: float
    horizon_s: float
    prediction_rms_m: float
    prediction_yaw_rad: float
    windows: int
    constant_velocity_rms_m: float

    def failures(self, b: Bounds) -> list[str]:
        """Each bound the flight did not hold, in words (empty: it passed)."""
        out = []
        if not self.tracking_rms_m <= b.tracking_rms_m:
            out.append(
                f"tracking RMS {self.tracking_rms_m * 1e3:.2f} mm > {b.tracking_rms_m * 1e3:g} mm"
            )
        if not self.yaw_rms_rad <= b.yaw_rms_rad:
            out.append(
                f"yaw RMS {math.degrees(self.yaw_rms_rad):.3f} deg > "
                f"{math.degrees(b.yaw_rms_rad):g} deg"
            )
        if self.windows == 0 or not self.prediction_rms_m <= b.prediction_rms_m:
            out.append(
                f"prediction RMS {self.prediction_rms_m * 1e3:.2f} mm > "
                f"{b.prediction_rms_m * 1e3:g} mm over {self.windows} windows"
            )
        return out


_VALIDATE = re.compile(
    r"validate: tracked (?P<name>\S+) (?P<dur>[\d.]+) s; tracking RMS (?P<trk>[\d.]+|nan) mm, "
    r"yaw (?P<yaw>[\d.]+|nan) deg from (?P<settle>[\d.]+) s; (?P<hor>[\d.]+) s prediction RMS "
    r"(?P<pred>[\d.]+|nan) mm, yaw (?P<pyaw>[\d.]+|nan) deg over (?P<win>\d+) windows "
    r"\(constant velocity (?P<cv>[\d.]+|nan) mm"
)


def parse_validation(text: str) -> Validation | None:
    """The figures of a "validate: ..." text; None for any other text."""
    m = _VALIDATE.match(text)
    if m is None:
        return None
    g = m.groupdict()
    return Validation(
        trajectory=g["name"],
        duration_s=float(g["dur"]),
        tracking_rms_m=float(g["trk"]) * 1e-3,
        yaw_rms_rad=math.radians(float(g["yaw"])),
        settle_s=float(g["settle"]),
        horizon_s=float(g["hor"]),
        prediction_rms_m=float(g["pred"]) * 1e-3,
        prediction_yaw_rad=math.radians(float(g["pyaw"])),
        windows=int(g["win"]),
        constant_velocity_rms_m=float(g["cv"]) * 1e-3,
    )


def validation_circle(
    x_m: float, y_m: float, yaw_rad: float, *, radius_m: float = 1.0, duration_s: float = 30.0
) -> Circle:
    """One lap of a circle of `radius_m` in `duration_s` that starts at the NED pose (x, y,
    yaw), heading along it (eq. 24 turned and moved: phi0 = yaw - pi/2)."""
    if not (radius_m > 0 and duration_s > 0):
        raise ValueError("radius_m and duration_s must be > 0")
    phase0 = yaw_rad - math.pi / 2
    centre = (x_m - radius_m * math.cos(phase0), y_m - radius_m * (1.0 + math.sin(phase0)))
    return Circle(
        radius_m=radius_m,
        rate_rad_s=2.0 * math.pi / duration_s,
        phase0_rad=phase0,
        center_offset_m=centre,
        duration=duration_s,
        name="commission_circle",
    )


@dataclass(frozen=True)
class Options:
    """How to reach the daemon and how long to wait [s]."""

    endpoint: str
    target: tuple[int, int] = (255, 191)
    signing_key: bytes | None = None
    ready_s: float = 90.0
    identify_timeout_s: float = 600.0
    radius_m: float = 1.0
    circle_s: float = 30.0
    bounds: Bounds = Bounds()


@dataclass(frozen=True)
class Outcome:
    """A commissioning that passed: the identified file, the stored file, the figures."""

    identified_path: str
    stored_path: str
    validation: Validation
    duration_s: float


Say = Callable[[str], object]


class Commissioning:
    """The four steps (see the module docstring) against one daemon."""

    def __init__(self, options: Options, say: Say = print) -> None:
        self.o = options
        self.say = say
        # The step under way (one of STEPS), "" before the first.
        self.step = ""

    # The requests to the daemon at the options' endpoint, ids and signing key.

    async def _command(self, action: str, timeout_s: float = 5.0) -> tuple[bool, str]:
        o = self.o
        return await control_command(
            o.endpoint, action, o.target, timeout_s, signing_key=o.signing_key
        )

    async def _status(self) -> DaemonStatus | None:
        o = self.o
        return await read_status(o.endpoint, o.target, 3.0, signing_key=o.signing_key)

    async def _link(self, inbox: asyncio.Queue[MavMessage]) -> MavlinkLink:
        """A link to the daemon that it has heard from (its ground link answers the peers
        it has heard from), its texts of the first 0.3 s read and dropped."""
        link = await _tool_link(self.o.endpoint, inbox, self.o.signing_key)
        try:
            end_s = asyncio.get_running_loop().time() + 0.3
            await _next_texts(link, inbox, self.o.target, end_s, {})
        except BaseException:
            await link.close()
            raise
        return link

    async def run(self) -> Outcome:
        """The four steps; interrupted (Ctrl-C, the page's server stopping) after the
        preflight, the daemon is told to stop, so that nothing it was asked to fly goes on
        without this tool, and the vehicle it started with is put back."""
        started = time.monotonic()
        self.step = "preflight"
        await self.preflight()
        try:
            self.step = "identify"
            identified = await self.identify()
            self.step = "validate"
            validation = await self.validate()
        except asyncio.CancelledError:
            self.say("commission: interrupted: stopping the daemon's flight")
            await self._back("commission")
            raise
        self.step = "store"
        stored = await self.store()
        return Outcome(identified, stored, validation, time.monotonic() - started)

    async def preflight(self) -> None:
        o = self.o
        loop = asyncio.get_running_loop()
        end = loop.time() + o.ready_s
        while True:
            status = await self._status()
            if status is None:
                raise CommissionError(
                    "preflight",
                    f"no daemon heard at {o.endpoint} "
                    f"({signing_hint(o.signing_key)}): is it running?",
                )
            ready = status.values.get("ready", 0.0) == 1.0
            if ready and status.mode == "idle":
                break
            if loop.time() > end:
                why = status.text or f"mode {status.mode}"
                raise CommissionError(
                    "preflight",
                    f"the daemon is not idle with its vehicle set up within {o.ready_s:g} s "
                    f"({why}): see `rov-companion check --connect AUTOPILOT` and the daemon's log",
                )
            await asyncio.sleep(1.0)
        self.say("preflight: the daemon is idle and its vehicle set up (telemetry ready = 1)")
        ok, text = await self._command("vehicle-check")
        if not ok:
            raise CommissionError(
                "preflight",
                f"the daemon cannot commission: {text}: set "
                "identify.output and commission.vehicle_file in its service "
                "file and restart it",
            )
        self.say("preflight: OK")

    async def identify(self) -> str:
        o = self.o
        result = await identify_remote(
            o.endpoint,
            o.target,
            ready_s=o.ready_s,
            timeout_s=o.identify_timeout_s,
            signing_key=o.signing_key,
            say=self.say,
        )
        if not result.accepted:
            raise CommissionError(
                "identify",
                f"{result.text}: nothing was changed; the "
                "daemon flies its vehicle file as before. Give the programme "
                "room and calm water (identify.max_distance_m, its bounds) "
                "and run again",
            )
        path = result.path or result.text.rsplit("wrote ", 1)[-1]
        shares = ", ".join(
            f"{axis} {share * 100:.0f} %" for axis, share in result.validation.items()
        )
        held_out = f" (held-out motion explained: {shares})" if shares else ""
        self.say(f"identify: OK, {path}{held_out}")
        return path

    async def validate(self) -> Validation:
        ok, text = await self._command("vehicle-load")
        if not ok:
            raise CommissionError(
                "validate", f"the daemon did not load the identified file: {text}"
            )
        self.say("validate: identified file loaded")
        try:
            v = await self._fly()
        except CommissionError:
            await self._back()
            raise
        # (Cancelled: `run` stops the flight and goes back.)
        failed = v.failures(self.o.bounds)
        if failed:
            await self._back()
            raise CommissionError(
                "validate",
                "the model did not hold: "
                + "; ".join(failed)
                + ". The daemon flies its previous vehicle file again; "
                "identify in calmer water or check the thrusters",
            )
        self.say("validate: OK")
        return v

    async def _back(self, step: str = "validate") -> None:
        """After a failed or interrupted flight: neutral, and the vehicle file the daemon
        started with (refused while it is still stopping: asked again for up to 10 s)."""
        await self._command("stop")
        text = ""
        for _ in range(20):
            ok, text = await self._command("vehicle-revert")
            if ok:
                self.say(f"{step}: stopped; the daemon flies its previous vehicle file again")
                return
            await asyncio.sleep(0.5)  # stopping: neutral for a moment, then idle
        self.say(f"{step}: stopped; {text}")

    async def _fly(self) -> Validation:
        o = self.o
        inbox: asyncio.Queue[MavMessage] = asyncio.Queue()
        link = await self._link(inbox)
        try:
            # The pose of the daemon's last step: where the programme ended (the vehicle may
            # have drifted since; the settling time of the report covers the pull back).
            status = None
            for _ in range(3):  # a daemon busy a moment (the load builds the MPC) answers later
                status = await self._status()
                if status is not None:
                    break
            if status is None or status.mode != "idle":
                mode = status.mode if status is not None else "silent for 9 s"
                raise CommissionError("validate", f"the daemon is not idle ({mode})")
            v = status.values
            circle = validation_circle(
                v["est_x"], v["est_y"], v["est_yaw"], radius_m=o.radius_m, duration_s=o.circle_s
            )
            await self._upload(circle)
            self.say(
                f"validate: flying a {o.radius_m:g} m circle in {o.circle_s:g} s from "
                f"x {v['est_x']:.2f} m, y {v['est_y']:.2f} m"
            )
            ok, text = await self._command("start", 15.0)
            if not ok:
                raise CommissionError("validate", f"start refused: {text}")
            report = await _await_report(link, inbox, o.target, o.circle_s + 30.0, self.say)
            await self._command("stop")
            return report
        finally:
            await link.close()

    async def _upload(self, circle: Circle) -> None:
        o = self.o
        prepared = upload.prepare(circle, sample_period_s=0.1, limits=FeasibilityLimits())
        settings = upload.UploadSettings(target_system=o.target[0], target_component=o.target[1])
        try:
            await upload.send(
                prepared, parse_endpoint(o.endpoint), settings, signing=tool_signing(o.signing_key)
            )
        except upload.UploadError as exc:
            raise CommissionError("validate", f"the circle's upload failed: {exc}") from None

    async def store(self) -> str:
        inbox: asyncio.Queue[MavMessage] = asyncio.Queue()
        o = self.o
        link = await self._link(inbox)
        try:
            ok, text = await self._command("vehicle-store")
            if not ok:
                raise CommissionError(
                    "store",
                    f"{text}: the model is validated and flown "
                    "until the daemon restarts; fix the path and run again",
                )
            found = await _await_text(link, inbox, o.target, "vehicle stored: ", 3.0)
        finally:
            await link.close()
        path = found.split("wrote ", 1)[-1].split(";", 1)[0] if found else "?"
        self.say(f"store: OK, the daemon flies {path} at every start")
        return path


async def _next_texts(
    link: MavlinkLink,
    inbox: asyncio.Queue[MavMessage],
    target: tuple[int, int],
    end_s: float,
    chunks: dict[int, str],
) -> list[str]:
    """The whole STATUSTEXTs of `target` that arrive before `end_s` (loop time) or within
    0.2 s; a HEARTBEAT goes out each call so the daemon keeps answering this link."""
    loop = asyncio.get_running_loop()
    link.send(
        mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    )
    texts: list[str] = []
    stop = min(end_s, loop.time() + 1.0)
    while loop.time() < stop:
        try:
            msg = await asyncio.wait_for(inbox.get(), max(0.0, stop - loop.time()))
        except TimeoutError:
            break
        if (msg.get_srcSystem(), msg.get_srcComponent()) != target:
            continue
        if msg.get_type() != "STATUSTEXT":
            continue
        key, piece = int(msg.id), str(msg.text)
        chunks[key] = (chunks.get(key, "") if key else "") + piece
        if key and len(piece) >= 50:
            continue  # more chunks follow
        texts.append(chunks.pop(key, piece))
    return texts


async def _await_text(
    link: MavlinkLink,
    inbox: asyncio.Queue[MavMessage],
    target: tuple[int, int],
    prefix: str,
    timeout_s: float,
) -> str:
    """The first whole text starting with `prefix` within `timeout_s` [s], or ""."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    chunks: dict[int, str] = {}
    while loop.time() < end:
        for text in await _next_texts(link, inbox, target, end, chunks):
            if text.startswith(prefix):
                return text
    return ""


async def _await_report(
    link: MavlinkLink,
    inbox: asyncio.Queue[MavMessage],
    target: tuple[int, int],
    timeout_s: float,
    say: Say,
) -> Validation:
    """The validation flight's report; CommissionError when the flight stops on a fault
    first (the daemon's reason) or nothing comes within `timeout_s` [s]."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    chunks: dict[int, str] = {}
    stopped = ""
    while loop.time() < end:
        for text in await _next_texts(link, inbox, target, end, chunks):
            if text.startswith(("mode ", "validate", "control unstable")):
                say(text)
            if text.startswith("mode stopping:") and not text.endswith(" ended"):
                stopped = text.removeprefix("mode stopping: ")
            report = parse_validation(text)
            if report is not None and stopped:
                raise CommissionError(
                    "validate",
                    f"the daemon stopped the flight: {stopped} "
                    f"({text}); the model is not fit to fly",
                )
            if report is not None:
                return report
            if text.startswith("validate: ") and report is None:
                raise CommissionError("validate", f"no figures: {text}")
    raise CommissionError(
        "validate",
        f"no validation report within {timeout_s:g} s"
        + (f" (stopped: {stopped})" if stopped else ""),
    )
