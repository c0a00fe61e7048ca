"""The web page against real processes: the SITL, the daemon, the page's server, Chromium.

    page served alone       /register_service as BlueOS expects, every asset local and served
    no token                a command or upload without the token (or with another) is refused
                            (401) and the daemon goes on tracking; with the token it stops
    in a browser            headless Chromium: upload the paper's circle through the file
                            picker, start, mode tracking and the plot drawing, a bad file's
                            one-line error (the CLI's), hold / continue, stop -> neutral and
                            released on the SITL's outputs; every mode change shown within 1 s
    signing on              the page's link, commands and uploads are signed
    benchmark               tests.web_latency_bench runs and reports

Screenshots go to the test's tmp dir and to out/web/.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rov_companion.lab.sim_mavlink import run_cli, stop_process
from tests.needs import tool
from tests.webstack import REPO_ROOT, WebStack, chromium, free_udp_port, wait_until, web_stack

pytestmark = pytest.mark.integration
CIRCLE = REPO_ROOT / "configs/trajectories/paper_circle.yaml"
OUT = REPO_ROOT / "out" / "web"
MODE_SHOWN_WITHIN_S = 1.0
MULTIPART = "multipart/form-data; boundary=B"


def needs_chromium() -> None:
    """Debian's chromium and chromedriver, or a skip (a failure in CI: tests.needs)."""
    why = "Debian's chromium and chromium-driver are not installed (.ci/run installs them)"
    tool("chromium", why)
    tool("chromedriver", why)


def _serve_alone(tmp_path: Path) -> tuple[subprocess.Popen[str], str]:
    config = tmp_path / "service.yaml"
    config.write_text(
        json.dumps(
            {
                "vehicle": str(REPO_ROOT / "configs/vehicles/paper.yaml"),
                "autopilot": {"endpoint": "udpin:127.0.0.1:0"},
                "ground": {"endpoint": f"udpin:127.0.0.1:{free_udp_port()}"},
                "web": {"listen": "127.0.0.1:0", "token_file": "web.token"},
            }
        )
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "rov_companion", "web", "--config", str(config)],
        stderr=subprocess.PIPE,
        text=True,
    )
    for _ in range(3):
        line = read_line_stderr(proc)
        if '"web_started"' in line:
            return proc, f"http://127.0.0.1:{json.loads(line)['web_port']}/"
    stop_process(proc)
    raise AssertionError("the page's server did not start")


def read_line_stderr(proc: subprocess.Popen[str]) -> str:
    assert proc.stderr is not None
    return proc.stderr.readline()


def _get(url: str) -> tuple[int, str, bytes]:
    with urllib.request.urlopen(url, timeout=10) as r:
        return r.status, r.headers.get("Content-Type", ""), r.read()


def test_register_service_and_local_assets(tmp_path: Path) -> None:
    proc, url = _serve_alone(tmp_path)
    try:
        status, kind, body = _get(url + "register_service")
        assert status == 200 and kind.startswith("application/json")
        reg = json.loads(body)
        assert set(reg) >= {"name", "description", "icon", "company", "version", "webpage", "api"}
        assert reg["icon"].startswith("mdi-") and reg["version"] == "0.1.0"
        assert all(isinstance(reg[k], str) and reg[k] for k in ("name", "description", "company"))
        assert reg["api"] == "/api" and _get(url + reg["api"].lstrip("/"))[0] == 200
        status, _, page = _get(url)
        html = page.decode()
        assets = re.findall(r'(?:src|href)="([^"]+)"', html)
        assert assets and len(assets) >= 3
        for asset in assets:
            # Relative: the page also works under BlueOS's /extension/<name>/; and local.
            assert not re.match(r"^(https?:)?//|^/", asset), asset
            status, _, body = _get(url + asset)
            assert status == 200 and body
            # (An XML namespace is a name, not a place fetched.)
            assert not re.search(rb'(?<!xmlns=")https?://', body), f"{asset} fetches elsewhere"
        state = json.loads(_get(url + "api/state")[2])
        assert state["heard_age_s"] is None and state["mode"] == "unknown"  # no daemon there
    finally:
        stop_process(proc)
        assert proc.stderr is not None
        proc.stderr.close()


def _upload_and_start(stack: WebStack) -> None:
    wait_until(lambda: stack.http("GET", "api/state")[1]["values"].get("ready") == 1.0, 30, "ready")
    up = run_cli("upload", str(CIRCLE), "--connect", stack.ground)
    assert up.returncode == 0, up.stderr
    start = run_cli("start", "--connect", stack.ground)
    assert start.returncode == 0, start.stderr
    stack.daemon.wait_mode("tracking", 10.0)


def _commands_seen(stack: WebStack, command: int) -> int:
    return sum(
        1 for e in stack.daemon.events() if e.get("event") == "command" and e["command"] == command
    )


def test_command_without_token_is_refused_and_changes_nothing(tmp_path: Path) -> None:
    with web_stack(tmp_path / "stack") as stack:
        _upload_and_start(stack)
        form = (  # a valid trajectory file
            b'--B\r\nContent-Disposition: form-data; name="file"; filename="c.yaml"\r\n\r\n'
            b"shape: hold\npose: [1.0, 2.0, 0.0]\nduration_s: 5\n\r\n--B--\r\n"
        )
        refused = [
            stack.http("POST", "api/command/stop"),
            stack.http("POST", "api/command/stop", token=stack.token + "x"),
            stack.http("POST", "api/command/hold", token=""),
            stack.http("POST", "api/upload", body=form, content_type=MULTIPART),
        ]
        for status, answer in refused:
            assert status == 401 and answer == {
                "ok": False,
                "text": "refused: missing or wrong access token",
            }
        time.sleep(1.5)
        # Nothing reached the daemon: no stop or hold command, no upload, still tracking.
        assert _commands_seen(stack, 185) == 0 and _commands_seen(stack, 193) == 0
        events = stack.daemon.events()
        modes = [e["msg"] for e in events if e.get("event") == "mode"]
        assert modes[-1].startswith("mode tracking")
        assert not any(e.get("event") == "trajectory" and "'c'" in e["msg"] for e in events)
        pulses = stack.sitl.truth()["servo1_us"][-5:]
        assert np.all((pulses != 1500) & (pulses != 0)), pulses  # still thrusting
        # The same requests with the token go through.
        status, answer = stack.http(
            "POST", "api/upload", token=stack.token, body=form, content_type=MULTIPART
        )
        assert status == 200 and answer["ok"] and answer["text"].startswith("uploaded 'c': 51")
        status, answer = stack.http("POST", "api/command/stop", token=stack.token)
        assert status == 200 and answer == {"ok": True, "text": "stop: accepted"}
        stack.daemon.wait_mode("idle", 10.0)


def test_with_signing_on_the_page_signs_what_it_sends(tmp_path: Path) -> None:
    key = tmp_path / "signing.key"
    key.write_text("3f" * 32 + "\n")
    key.chmod(0o600)
    with web_stack(tmp_path / "stack", overrides={"signing": {"key_file": str(key)}}) as stack:
        # Telemetry reaches the page: the daemon (require_ground) answers signed peers only.
        wait_until(
            lambda: stack.http("GET", "api/state")[1]["values"].get("ready") == 1.0,
            30,
            "ready, through a signed link",
        )
        assert stack.http("GET", "api/state")[1]["signed"] is True
        # An unsigned tool is refused by the daemon; the page's signed commands are not.
        unsigned = run_cli("start", "--connect", stack.ground, "--timeout", "1.5")
        assert unsigned.returncode == 2 and "no answer" in unsigned.stderr
        form = b'--B\r\nContent-Disposition: form-data; name="file"; filename="circle.yaml"\r\n\r\n'
        body = form + CIRCLE.read_bytes() + b"\r\n--B--\r\n"
        status, answer = stack.http(
            "POST", "api/upload", token=stack.token, body=body, content_type=MULTIPART
        )
        assert status == 200 and answer["ok"], answer
        status, answer = stack.http("POST", "api/command/start", token=stack.token)
        assert (status, answer) == (200, {"ok": True, "text": "start: accepted"})
        stack.daemon.wait_mode("tracking", 10.0)
        refused_before = stack.http("GET", "api/state")[1]["values"]["refused"]
        status, answer = stack.http("POST", "api/command/stop", token=stack.token)
        assert (status, answer) == (200, {"ok": True, "text": "stop: accepted"})
        stack.daemon.wait_mode("idle", 10.0)
        time.sleep(1.2)
        # Only the unsigned tool's frames were refused, none of the page's.
        assert stack.http("GET", "api/state")[1]["values"]["refused"] == refused_before > 0


def _shot(driver: Any, tmp_path: Path, name: str) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    driver.save_screenshot(str(tmp_path / name))
    shutil.copy(tmp_path / name, OUT / name)


def _text(driver: Any, element_id: str) -> str:
    return str(driver.find_element("id", element_id).get_attribute("textContent"))


def _mode_delays(stack: WebStack, driver: Any, since_ts: float) -> list[tuple[str, float]]:
    """Per daemon mode change after `since_ts`: the delay until the page showed it [s]."""
    shown = driver.execute_script("return window.modeChanges")
    delays = []
    for e in stack.daemon.events():
        if e.get("event") != "mode" or e["ts"] < since_ts:
            continue
        mode = e["msg"].split(":")[0].removeprefix("mode ")
        later = [ms / 1000 for m, ms in shown if m == mode and ms / 1000 >= e["ts"] - 0.002]
        delays.append((mode, (min(later) - e["ts"]) if later else float("inf")))
    return delays


def test_page_in_chromium(tmp_path: Path) -> None:
    needs_chromium()
    bad = tmp_path / "too_fast.yaml"
    bad.write_text(
        CIRCLE.read_text()
        .replace("duration_s: 120.0", "duration_s: 12.0")
        .replace("rate_rad_s: 0.05235987755982988", "rate_rad_s: 0.5235987755982988")
    )
    cli = run_cli("upload", str(bad), "--connect", "udpout:127.0.0.1:9", "--dry-run")
    assert cli.returncode == 2
    cli_error = cli.stderr.strip().removeprefix("rov-companion: error: ")
    # The BlueOS extension's telemetry period, as the page is used there.
    with web_stack(tmp_path / "stack", overrides={"telemetry": {"period_s": 0.5}}) as stack:
        driver = chromium(tmp_path / "chromium")
        try:
            driver.get(stack.url)
            token = driver.find_element("id", "token")
            token.send_keys(stack.token)
            driver.execute_script("arguments[0].dispatchEvent(new Event('change'))", token)
            wait_until(lambda: _text(driver, "mode") == "idle", 15, "page shows idle")
            wait_until(lambda: _text(driver, "link").startswith("daemon link ok"), 5, "link")
            wait_until(lambda: "vehicle=ready" in _text(driver, "status"), 30, "vehicle ready")
            since = time.time()
            driver.find_element("id", "file").send_keys(str(CIRCLE))
            driver.find_element("id", "upload").click()
            wait_until(
                lambda: _text(driver, "result").startswith("uploaded 'paper-circle'"),
                15,
                "upload accepted",
            )
            assert "ok" in str(driver.find_element("id", "result").get_attribute("class"))
            driver.find_element("id", "start").click()
            wait_until(lambda: _text(driver, "mode") == "tracking", 5, "page shows tracking")
            draws = int(driver.find_element("id", "path").get_attribute("data-draws"))
            wait_until(
                lambda: (
                    int(driver.find_element("id", "path").get_attribute("data-draws")) >= draws + 3
                    and int(driver.find_element("id", "path").get_attribute("data-points")) >= 3
                ),
                8,
                "path plot drawn from new telemetry",
            )
            wait_until(lambda: _text(driver, "traj") == "paper-circle", 5, "trajectory name")
            time.sleep(4.0)  # a few seconds more of path for the picture
            _shot(driver, tmp_path, "web_tracking.png")
            # A bad file: the CLI's one-line error, nothing sent, still tracking.
            driver.find_element("id", "file").send_keys(str(bad))
            driver.find_element("id", "upload").click()
            wait_until(
                lambda: _text(driver, "result") not in ("...", "start: accepted"),
                10,
                "upload answer",
            )
            assert _text(driver, "result") == cli_error.replace(str(bad), bad.name)
            assert "\n" not in cli_error and cli_error.startswith(str(bad))
            assert "error" in str(driver.find_element("id", "result").get_attribute("class"))
            _shot(driver, tmp_path, "web_bad_file.png")
            assert _text(driver, "mode") == "tracking"
            for button, mode in (("hold", "holding"), ("continue", "tracking")):
                driver.find_element("id", button).click()
                wait_until(lambda m=mode: _text(driver, "mode") == m, 5, f"page shows {mode}")
            time.sleep(1.0)
            driver.find_element("id", "stop").click()
            wait_until(lambda: _text(driver, "mode") == "idle", 10, "page shows idle again")
            time.sleep(0.5)
            _shot(driver, tmp_path, "web_stopped.png")
            delays = _mode_delays(stack, driver, since)
        finally:
            driver.quit()
        truth = stack.sitl.truth()
        servo = np.column_stack([truth[f"servo{n}_us"] for n in range(1, 5)])
    assert [m for m, _ in delays] == ["tracking", "holding", "tracking", "stopping", "idle"]
    worst = max(d for _, d in delays)
    print(f"WEB mode change shown after {', '.join(f'{m} {d:.3f} s' for m, d in delays)}")
    assert worst <= MODE_SHOWN_WITHIN_S
    # On the SITL's outputs: thrust while tracking, then neutral, then released.
    active = np.flatnonzero(np.any((servo != 1500) & (servo != 0), axis=1))
    assert active.size > 20
    tail = servo[active[-1] + 1 :]
    assert np.any(np.all(tail == 1500, axis=1)) and np.all(tail[-1] == 0), tail[-5:]
    assert np.all((tail == 1500) | (tail == 0))


def test_web_latency_benchmark_runs_and_reports(tmp_path: Path) -> None:
    """The benchmark's JSON with one browser, the daemon's loop at the extension's real-time
    priority: the 5 ms target of the steady latency p99 is met (with 5 browsers:
    `python -m tests.web_latency_bench --browsers 5`, printed)."""
    needs_chromium()
    run = subprocess.run(
        [sys.executable, "-m", "tests.web_latency_bench", "--browsers", "1", "--duration", "20",
         "--lockstep", "--out", str(tmp_path)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=180, check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    print(f"\nweb latency benchmark: {run.stdout.strip()}")
    result = json.loads(run.stdout)
    assert result["browsers"] == 1 and result["ended"] == "circle ended"
    assert result["latency_steady"]["n"] >= 140 and result["mode_shown_at_end"] == ["idle"]
    steady = result["latency_steady"]
    assert 0.0 < steady["p50_ms"] <= steady["p99_ms"] <= steady["max_ms"]
    assert result["path_plot_draws_per_browser"][0] > 0
    assert result["realtime_priority"] == 20
    assert result["meets_target"], steady


def test_commission_from_the_page_needs_the_token_and_shows_its_progress(tmp_path: Path) -> None:
    # No commission.vehicle_file: the commissioning fails at its preflight, before the vehicle
    # moves, and the page's state carries the lines it printed and the verdict.
    overrides = {"identify": {"output": str(tmp_path / "identified.yaml")}}
    with web_stack(tmp_path / "stack", lockstep=True, overrides=overrides) as stack:
        status, answer = stack.http("POST", "api/commission", token=stack.token + "x")
        assert status == 401 and not answer["ok"]
        time.sleep(1.0)
        assert _commands_seen(stack, 31011) == 0  # nothing reached the daemon
        assert stack.http("GET", "api/state")[1]["commission"]["lines"] == []
        status, answer = stack.http("POST", "api/commission", token=stack.token)
        assert status == 200 and answer == {
            "ok": True,
            "text": "commission: started (progress below)",
        }

        def done() -> bool:
            c = stack.http("GET", "api/state")[1]["commission"]
            return not c["running"] and c["ok"] is not None

        wait_until(done, 120, "the commissioning's verdict")
        c = stack.http("GET", "api/state")[1]["commission"]
        assert c["ok"] is False
        assert c["lines"][0].startswith("preflight: the daemon is idle")
        assert c["lines"][-1].startswith("commission: FAILED at preflight: the daemon cannot "
                                         "commission")  # fmt: skip
        assert "commission.vehicle_file not set" in c["lines"][-1]
        assert _commands_seen(stack, 31011) == 1
        assert stack.daemon.proc.poll() is None


def test_commission_button_in_chromium_shows_progress_and_verdict(tmp_path: Path) -> None:
    needs_chromium()
    # As the HTTP test above: no commission.vehicle_file, so the run ends at its preflight.
    overrides = {"identify": {"output": str(tmp_path / "identified.yaml")}}
    with web_stack(tmp_path / "stack", lockstep=True, overrides=overrides) as stack:
        driver = chromium(tmp_path / "chromium")
        try:
            driver.get(stack.url)
            token = driver.find_element("id", "token")
            token.send_keys(stack.token)
            driver.execute_script("arguments[0].dispatchEvent(new Event('change'))", token)
            wait_until(lambda: "vehicle=ready" in _text(driver, "status"), 30, "vehicle ready")
            driver.find_element("id", "commission").click()
            driver.switch_to.alert.accept()  # "the vehicle flies ...: clear water?"
            wait_until(
                lambda: "FAILED at preflight" in _text(driver, "commission-progress"),
                60,
                "the commissioning's verdict on the page",
            )
            progress = _text(driver, "commission-progress")
            classes = str(driver.find_element("id", "commission-progress").get_attribute("class"))
            enabled = driver.find_element("id", "commission").is_enabled()
            _shot(driver, tmp_path, "web_commission.png")
        finally:
            driver.quit()
    assert progress.splitlines()[0].startswith("preflight: the daemon is idle")
    assert "commission.vehicle_file not set" in progress
    assert "error" in classes and enabled  # the button is usable again once it ended
