"""The web page's HTTP server (aiohttp), a process beside the daemon.

It reaches the daemon only as a ground tool does, on the daemon's ground link: what it shows
comes from the daemon's telemetry (`monitor.DaemonLink`); start, hold, continue and stop go
through `rov_companion.ground.protocol.control_command` and uploads through
`rov_companion.ground.upload`,
the code of `rov-companion start` / `upload`, signed with the daemon's key when there is one.
So the daemon applies its own checks and refusals, and its control loop never waits for the
page: a slow or hung browser costs this process, not the daemon's.

Routes (relative to the page, so that it also works behind BlueOS's /extension/<name>/):

    GET  /                   the page (static/index.html; every asset served from here)
    GET  /register_service   what BlueOS lists in its sidebar (JSON)
    GET  /api                the routes, as JSON
    GET  /api/state          the daemon's state, with the plot history (JSON)
    GET  /api/events         the same as server-sent events: once a second and on each change
    POST /api/command/NAME   start | hold | hold-here | continue | stop  (token required)
    POST /api/restore        ArduSub's motor functions back, reboot (token required;
                             `rov_companion.ground.restore`, on the autopilot endpoint)
    POST /api/commission     `rov-companion commission` from here (token required;
                             `rov_companion.ground.commission`): answered at once, its
                             progress is the state's "commission" (lines, running, verdict)
    POST /api/upload         multipart field "file": a trajectory  (token required)

Commands and uploads need ``Authorization: Bearer TOKEN``; without it, or with another one,
the answer is 401 and nothing is sent to the daemon. Answers to both are JSON
``{"ok": bool, "text": one line}``.
"""

from __future__ import annotations

import asyncio
import hmac
import importlib.metadata
import json
import tempfile
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from aiohttp import BodyPartReader, web

from rov_companion.ground import upload
from rov_companion.ground.commission import CommissionError, Commissioning, Options
from rov_companion.ground.protocol import CONTROL_COMMANDS, control_command, tool_signing
from rov_companion.ground.restore import RestoreError, restore
from rov_companion.mavlink.link import parse_endpoint
from rov_companion.mavlink.session_record import read_record
from rov_companion.trajectory.validate import TrajectoryError
from rov_companion.web.monitor import DaemonLink

STATIC_DIR = Path(__file__).parent / "static"
MAX_UPLOAD_BYTES = 8 << 20
# A round of telemetry arrives as a burst of messages: one event per burst, not per message.
COALESCE_S = 0.02
EVENT_EVERY_S = 1.0
COMMAND_TIMEOUT_S = 5.0
PROJECT_URL = "https://github.com/rov-companion/rov-companion"
ROUTES = {
    "GET /": "the page",
    "GET /register_service": "BlueOS extension registration",
    "GET /api/state": "the daemon's state and plot history (JSON)",
    "GET /api/events": "the same, as server-sent events",
    "POST /api/command/{start|hold|continue|stop}": "a command (Authorization: Bearer TOKEN)",
    "POST /api/upload": "a trajectory file, multipart field 'file' (Authorization: Bearer TOKEN)",
    "POST /api/commission": "preflight, identification, validation, store (Authorization: "
    "Bearer TOKEN); progress in the state's 'commission'",
}


def package_version() -> str:
    return importlib.metadata.version("rov-companion")


def register_service() -> dict[str, Any]:
    """The JSON BlueOS reads from GET /register_service."""
    return {
        "name": "ROV Companion",
        "description": "DOBMPC trajectory tracking for the BlueROV2: watch and command the "
        "companion daemon",
        "icon": "mdi-ship-wheel",
        "company": "rov-companion",
        "version": package_version(),
        "webpage": PROJECT_URL,
        "api": "/api",
        "new_page": False,
    }


class WebPage:
    """The application: routes, token check, the daemon link and the event stream."""

    def __init__(
        self,
        daemon_endpoint: str,
        daemon: tuple[int, int],
        token: str,
        signing_key: bytes | None,
        clock: Callable[[], float] = time.time,
        restore_from: tuple[str, Path] | None = None,
    ) -> None:
        self.endpoint = daemon_endpoint
        # The autopilot endpoint and the set-up's record, for api/restore.
        self._restore_from = restore_from
        self.daemon = daemon
        self._token = token.encode()
        self._key = signing_key
        self._clock = clock
        self._changed = asyncio.Event()
        self.link = DaemonLink(daemon_endpoint, daemon, signing_key, self._notify, clock)
        self._busy = asyncio.Lock()
        # The commissioning started from the page: its printed lines, and its verdict.
        self._commission: dict[str, Any] = {"running": False, "lines": [], "ok": None}
        self._commission_task: asyncio.Task[None] | None = None

    def _notify(self) -> None:
        self._changed.set()
        self._changed = asyncio.Event()

    def app(self) -> web.Application:
        app = web.Application(client_max_size=MAX_UPLOAD_BYTES + 65536)
        app.router.add_get("/", self._index)
        app.router.add_static("/static/", STATIC_DIR)
        app.router.add_get("/register_service", self._register)
        app.router.add_get("/api", self._api)
        app.router.add_get("/api/state", self._state)
        app.router.add_get("/api/events", self._events)
        app.router.add_post("/api/command/{action}", self._command)
        app.router.add_post("/api/upload", self._upload)
        app.router.add_post("/api/restore", self._restore)
        app.router.add_post("/api/commission", self._start_commission)
        app.cleanup_ctx.append(self._link_task)
        return app

    async def _link_task(self, app: web.Application) -> Any:
        task = asyncio.create_task(self.link.run())
        yield
        for running in (task, self._commission_task):
            if running is None:
                continue
            running.cancel()
            try:
                await running
            except asyncio.CancelledError:
                pass

    # -- reading -------------------------------------------------------------------------

    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache"})

    async def _register(self, request: web.Request) -> web.Response:
        return web.json_response(register_service())

    async def _api(self, request: web.Request) -> web.Response:
        return web.json_response(ROUTES)

    async def _state(self, request: web.Request) -> web.Response:
        return web.json_response(self._snapshot())

    def _snapshot(self, rounds_from: int = 0, messages_from: int = 0) -> dict[str, Any]:
        snap = self.link.view.snapshot(self._clock(), rounds_from, messages_from)
        snap["daemon"] = {"endpoint": self.endpoint, "ids": list(self.daemon)}
        snap["signed"] = self._key is not None
        snap["commission"] = dict(self._commission, lines=list(self._commission["lines"]))
        return snap

    async def _events(self, request: web.Request) -> web.StreamResponse:
        response = web.StreamResponse(
            # X-Accel-Buffering: a proxy in front (BlueOS's nginx) passes each event on at once.
            headers={
                "Content-Type": "text/event-stream",
                "Cache-Control": "no-cache",
                "X-Accel-Buffering": "no",
            }
        )
        await response.prepare(request)
        rounds_from = messages_from = 0
        seen = -1
        try:
            while True:
                changed = self._changed
                if self.link.view.version == seen:
                    try:
                        await asyncio.wait_for(changed.wait(), EVENT_EVERY_S)
                        await asyncio.sleep(COALESCE_S)
                    except TimeoutError:
                        pass
                seen = self.link.view.version
                snap = self._snapshot(rounds_from, messages_from)
                rounds_from, messages_from = snap["rounds_total"], snap["messages_total"]
                await response.write(f"data: {json.dumps(snap)}\n\n".encode())
        except ConnectionResetError:
            pass  # the browser went away
        return response

    # -- commanding ------------------------------------------------------------------------

    def _authorized(self, request: web.Request) -> bool:
        given = request.headers.get("Authorization", "")
        scheme, _, token = given.partition(" ")
        return scheme == "Bearer" and hmac.compare_digest(token.strip().encode(), self._token)

    async def _guarded(
        self, request: web.Request, work: Callable[[], Awaitable[tuple[bool, str]]]
    ) -> web.Response:
        if not self._authorized(request):
            return web.json_response(
                {"ok": False, "text": "refused: missing or wrong access token"}, status=401
            )
        if self._busy.locked():
            return web.json_response(
                {"ok": False, "text": "busy: another command is under way"}, status=409
            )
        async with self._busy:
            ok, text = await work()
        return web.json_response({"ok": ok, "text": text})

    async def _command(self, request: web.Request) -> web.Response:
        action = request.match_info["action"]
        if action not in CONTROL_COMMANDS:
            return web.json_response(
                {"ok": False, "text": f"unknown command {action!r}"}, status=404
            )

        async def work() -> tuple[bool, str]:
            return await control_command(
                self.endpoint, action, self.daemon, COMMAND_TIMEOUT_S, signing_key=self._key
            )

        return await self._guarded(request, work)

    async def _start_commission(self, request: web.Request) -> web.Response:
        """Start the commissioning (not under the command lock: stop stays possible while
        it flies); its progress comes with the state."""

        async def work() -> tuple[bool, str]:
            if self._commission["running"]:
                return False, "commission: already under way"
            self._commission = {"running": True, "lines": [], "ok": None}
            self._commission_task = asyncio.create_task(self._commissioning())
            return True, "commission: started (progress below)"

        return await self._guarded(request, work)

    async def _commissioning(self) -> None:
        state = self._commission

        def say(text: str) -> None:
            state["lines"].append(text)
            self._notify()

        options = Options(self.endpoint, self.daemon, self._key)
        try:
            outcome = await Commissioning(options, say).run()
            say(f"commission: passed; the daemon flies {outcome.stored_path} at every start")
            state["ok"] = True
        except CommissionError as exc:
            say(f"commission: FAILED at {exc.step}: {exc}")
            state["ok"] = False
        except (OSError, ValueError) as exc:
            say(f"commission: FAILED: {exc}")
            state["ok"] = False
        finally:
            state["running"] = False
            self._notify()

    async def _restore(self, request: web.Request) -> web.Response:
        async def work() -> tuple[bool, str]:
            if self._restore_from is None:
                return False, "restore: no record (setup.record_file is null)"
            endpoint, path = self._restore_from
            try:
                lines = await restore(endpoint, read_record(path))
            except (RestoreError, OSError, ValueError) as exc:
                return False, f"restore refused: {exc}"
            return True, "; ".join(lines)

        return await self._guarded(request, work)

    async def _upload(self, request: web.Request) -> web.Response:
        async def work() -> tuple[bool, str]:
            try:
                name, data = await _read_file_field(request)
            except ValueError as exc:
                return False, f"upload: {exc}"
            with tempfile.TemporaryDirectory(prefix="rov-web-") as tmp:
                path = Path(tmp) / name
                path.write_bytes(data)
                try:
                    prepared = await asyncio.to_thread(
                        upload.prepare_file, path, upload.FileOptions(), shown_as=name
                    )
                except TrajectoryError as exc:
                    return False, str(exc)
            return await self._send(prepared)

        return await self._guarded(request, work)

    async def _send(self, prepared: upload.PreparedUpload) -> tuple[bool, str]:
        settings = upload.UploadSettings(
            target_system=self.daemon[0], target_component=self.daemon[1]
        )
        try:
            report = await upload.send(
                prepared,
                parse_endpoint(self.endpoint),
                settings,
                signing=tool_signing(self._key),
            )
        except upload.UploadError as exc:
            return False, f"upload: {exc}"
        return True, (
            f"uploaded {upload.summary(prepared)} in {report.elapsed_s:.2f} s "
            f"({report.retransmissions} retransmissions)"
        )


async def _read_file_field(request: web.Request) -> tuple[str, bytes]:
    """The multipart field 'file': its base name and bytes (ValueError if absent or too big)."""
    if not request.content_type.startswith("multipart/"):
        raise ValueError("expected a multipart form with a 'file' field")
    reader = await request.multipart()
    while True:
        part = await reader.next()
        if part is None:
            raise ValueError("no 'file' field in the form")
        if isinstance(part, BodyPartReader) and part.name == "file":
            break
    name = Path(part.filename or "").name
    if not name or name.startswith("."):
        raise ValueError("the file has no name")
    data = bytearray()
    while chunk := await part.read_chunk():
        data.extend(chunk)
        if len(data) > MAX_UPLOAD_BYTES:
            raise ValueError(f"{name}: larger than {MAX_UPLOAD_BYTES >> 20} MiB")
    return name, bytes(data)
