"""The web page's parts without sockets: what it shows from the daemon's messages (real pymavlink
frames, decoded again), the names in its upload errors, its token file and its way to the daemon."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from rov_companion.ground.protocol import ACTUATION_SOURCES, LAG_SOURCES, TELEMETRY_NAMES, Mode
from rov_companion.ground.upload import FileOptions, prepare_file
from rov_companion.mavlink.link import MavlinkCodec, MavMessage
from rov_companion.mavlink.mission import status_texts
from rov_companion.trajectory.validate import TrajectoryError
from rov_companion.web.monitor import HISTORY_ROUNDS, DaemonView

DAEMON = (255, 191)


def framed(msg: MavMessage, source: tuple[int, int] = DAEMON) -> MavMessage:
    data = MavlinkCodec(*source).encode(msg)
    (decoded,) = MavlinkCodec(1, 1).decode(data, datagram=True)
    return decoded


def heartbeat(mode: Mode) -> MavMessage:
    return mav.MAVLink_heartbeat_message(18, 8, 1, int(mode), 3, 3)


def telemetry_round(view: DaemonView, uptime_ms: int, now_s: float, **values: float) -> None:
    for name in TELEMETRY_NAMES:
        msg = mav.MAVLink_named_value_float_message(uptime_ms, name.encode(), values.get(name, 0.0))
        view.handle(framed(msg), now_s)


def test_mode_from_heartbeat_and_at_once_from_the_mode_text() -> None:
    view = DaemonView(DAEMON)
    assert view.mode == "unknown" and view.snapshot(0.0)["heard_age_s"] is None
    view.handle(framed(heartbeat(Mode.IDLE)), 1.0)
    assert (view.mode, view.mode_since_s) == ("idle", 1.0)
    (text,) = status_texts("mode tracking: armed; following circle (120 s)", 7)
    view.handle(framed(text), 1.3)
    assert (view.mode, view.mode_since_s) == ("tracking", 1.3)
    view.handle(framed(heartbeat(Mode.TRACKING)), 2.0)
    assert view.mode_since_s == 1.3
    assert view.snapshot(2.5)["heard_age_s"] == pytest.approx(0.5)


def test_long_texts_are_joined_and_the_status_summary_kept_apart() -> None:
    view = DaemonView(DAEMON)
    long = "mode stopping: stale state: position 612 ms, attitude 40 ms old (lost link)"
    chunks = status_texts(long, 9)
    assert len(chunks) == 2
    for m in chunks:
        m.severity = mav.MAV_SEVERITY_WARNING
        view.handle(framed(m), 3.0)
    assert view.mode == "stopping"
    assert view.snapshot(3.0)["messages"] == [{"t_s": 3.0, "severity": "warning", "text": long}]
    assert view.want_status
    for m in status_texts("mode=idle traj=circle t=0.0/120s vehicle=ready armed=no", 10):
        view.handle(framed(m), 3.1)
    assert view.status.startswith("mode=idle traj=circle") and view.messages_total == 1


def test_others_than_the_daemon_are_ignored() -> None:
    view = DaemonView(DAEMON)
    view.handle(framed(heartbeat(Mode.TRACKING), source=(255, 190)), 1.0)
    view.handle(framed(heartbeat(Mode.TRACKING), source=(1, 1)), 1.0)
    assert view.mode == "unknown" and view.version == 0 and view.last_heard_s is None


def test_telemetry_rounds_for_the_plots_and_incremental_snapshots() -> None:
    view = DaemonView(DAEMON)
    telemetry_round(view, 1000, 1.0, err_x=0.5, ref_x=1.0)
    telemetry_round(view, 2000, 2.0, err_x=0.25, ref_x=2.0)
    first = view.snapshot(2.0)
    assert [r["err_x"] for r in first["rounds"]] == [0.5, 0.25]
    assert [r["t_s"] for r in first["rounds"]] == [1.0, 2.0]
    assert set(first["rounds"][0]) == {*TELEMETRY_NAMES, "t_s"}
    assert first["values"]["ref_x"] == 2.0
    # A round cut short (lost messages) closes when the next one begins.
    view.handle(framed(mav.MAVLink_named_value_float_message(3000, b"err_x", 0.125)), 3.0)
    telemetry_round(view, 4000, 4.0, err_x=0.0625)
    later = view.snapshot(4.0, first["rounds_total"], first["messages_total"])
    assert [r["err_x"] for r in later["rounds"]] == [0.125, 0.0625]
    assert later["rounds"][0] == {"err_x": 0.125, "t_s": 3.0}
    assert later["rounds_total"] == 4 and later["messages"] == []


def test_history_is_bounded() -> None:
    view = DaemonView(DAEMON)
    for k in range(HISTORY_ROUNDS + 5):
        last = TELEMETRY_NAMES[-1].encode()
        view.handle(framed(mav.MAVLink_named_value_float_message(k, last, 0.0)), k)
    snap = view.snapshot(0.0)
    assert len(snap["rounds"]) == HISTORY_ROUNDS and snap["rounds_total"] == HISTORY_ROUNDS + 5
    assert snap["rounds"][0]["t_s"] == 5.0


def test_a_file_received_under_another_name_is_named_by_that_name(tmp_path: Path) -> None:
    path = tmp_path / "upload-123" / "fast.yaml"
    path.parent.mkdir()
    path.write_text("shape: circle\nradius_m: 5.0\nrate_rad_s: 0.5\nduration_s: 12.0\n")
    with pytest.raises(TrajectoryError) as info:
        prepare_file(path, FileOptions(), shown_as="fast.yaml")
    assert str(info.value) == "fast.yaml: t=0.00 s: speed 2.502 m/s above 1 m/s"
    with pytest.raises(TrajectoryError) as info:
        prepare_file(path, FileOptions())
    assert str(info.value) == f"{path}: t=0.00 s: speed 2.502 m/s above 1 m/s"
    (tmp_path / "broken.yaml").write_text("shape: [circle\n")
    with pytest.raises(TrajectoryError) as info:
        prepare_file(tmp_path / "broken.yaml", FileOptions(), shown_as="b.yaml")
    assert str(info.value).startswith("b.yaml:") and "\n" not in str(info.value)


def test_token_file_is_made_private_once_and_read_back(tmp_path: Path) -> None:
    from rov_companion.daemon.strict_yaml import ConfigError
    from rov_companion.web.process import read_token

    path = tmp_path / "sub" / "web.token"
    token, created = read_token(path)
    assert created and len(token) >= 24 and (path.stat().st_mode & 0o777) == 0o600
    assert read_token(path) == (token, False)
    path.write_text("short\n")
    with pytest.raises(ConfigError, match=r"web\.token_file"):
        read_token(path)


def test_the_page_reaches_the_daemon_where_a_tool_beside_it_would() -> None:
    from dataclasses import replace

    from rov_companion.daemon.config import GroundConfig
    from rov_companion.daemon.config_files import load_service_config
    from rov_companion.web.process import daemon_endpoint

    config = load_service_config(Path(__file__).resolve().parents[2] / "configs/service.yaml")
    assert daemon_endpoint(config) == "udpout:127.0.0.1:14771"
    anywhere = replace(config, ground=GroundConfig(endpoint="udpin:0.0.0.0:14771"))
    assert daemon_endpoint(anywhere) == "udpout:127.0.0.1:14771"
    tether = replace(config, ground=GroundConfig(endpoint="udpin:192.168.2.2:14771"))
    assert daemon_endpoint(tether) == "udpout:192.168.2.2:14771"


def test_the_page_prepares_files_with_the_upload_tools_defaults() -> None:
    from rov_companion.cli import build_parser

    parser, _ = build_parser()
    args = parser.parse_args(["upload", "f.yaml", "--connect", "udpout:127.0.0.1:14771"])
    cli = FileOptions(args.speed, args.origin, args.sample_period, args.max_speed)
    assert cli == FileOptions()


def test_manual_and_identifying_mode_texts_show_at_once() -> None:
    view = DaemonView(DAEMON)
    view.handle(framed(heartbeat(Mode.TRACKING)), 1.0)
    (text,) = status_texts("mode manual: pilot took over from tracking", 8)
    view.handle(framed(text), 1.2)
    assert (view.mode, view.mode_since_s) == ("manual", 1.2)
    view.handle(framed(heartbeat(Mode.MANUAL)), 2.0)
    assert view.mode == "manual" and view.mode_since_s == 1.2


def test_the_pages_health_table_names_telemetry_the_daemon_sends() -> None:
    """Every row of app.js's HEALTH is a telemetry name, and its margin source codes are the
    protocol's (`ACTUATION_SOURCES`, `LAG_SOURCES`) in their order: the page and the daemon
    cannot drift apart."""
    js = (Path(__file__).resolve().parents[2] / "rov_companion/web/static/app.js").read_text()
    table = js[js.index("const HEALTH = [") : js.index("];", js.index("const HEALTH = ["))]
    rows = re.findall(r'^\s*\["(\w+)",', table, flags=re.M)
    assert {"margin_ms", "loop_dly", "mrg_act", "act_src", "mrg_lag", "lag_src"} <= set(rows)
    assert set(rows) <= set(TELEMETRY_NAMES), set(rows) - set(TELEMETRY_NAMES)

    def names(const: str) -> list[str]:
        body = js[js.index(f"const {const} = [") : js.index("];", js.index(f"const {const} = ["))]
        return re.findall(r'"([^"]+)"', body)

    act, lag = names("ACT_SOURCES"), names("LAG_SOURCES")
    assert len(act) == len(ACTUATION_SOURCES) and len(lag) == len(LAG_SOURCES)
    assert act[1] == "measured" and lag[3] == "identified" and lag[0] == "not known"
