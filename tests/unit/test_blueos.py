"""The BlueOS packaging as BlueOS reads it: the Dockerfile's LABELs, its CMD, the store's
metadata.json and the register_service answer (values; the HTTP side is in
tests/integration/test_web.py). Facts: shared design notes on BlueOS extensions."""

from __future__ import annotations

import json
import re
import shlex
import tomllib
from pathlib import Path
from typing import Any

import yaml

from rov_companion.daemon.config_files import parse_service_config
from rov_companion.web.server import register_service

REPO = Path(__file__).resolve().parents[2]
DOCKERFILE = REPO / "blueos" / "Dockerfile"
REQUIRED_LABELS = {
    "version", "permissions", "type", "tags", "company", "authors", "readme", "links",
    "requirements",
}  # fmt: skip
TYPES = {"device-integration", "example", "tool", "other"}


def dockerfile_instructions(text: str) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with line continuations joined and comments left out."""
    joined = re.sub(r"\\\n", "", text)
    out = []
    for line in joined.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def labels(text: str) -> dict[str, str]:
    """LABEL key=value pairs, quoted as a shell would (which is how Docker reads them)."""
    found: dict[str, str] = {}
    for word, rest in dockerfile_instructions(text):
        if word == "LABEL":
            for pair in shlex.split(rest):
                key, _, value = pair.partition("=")
                found[key] = value
    return found


def _labels() -> dict[str, str]:
    return labels(DOCKERFILE.read_text())


def _json_label(name: str) -> Any:
    return json.loads(_labels()[name])


def _version() -> str:
    return str(tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"])


def test_dockerfile_has_every_label_blueos_reads() -> None:
    found = _labels()
    assert REQUIRED_LABELS <= set(found)
    assert found["version"] == _version()
    assert re.fullmatch(r"\d+\.\d+\.\d+", found["version"])
    assert found["type"] in TYPES
    assert re.fullmatch(r"core >= \d+\.\d+(\.\d+)?", found["requirements"])
    assert found["readme"].startswith("https://") and "{tag}" in found["readme"]


def test_json_labels_parse_with_the_expected_shape() -> None:
    tags = _json_label("tags")
    assert isinstance(tags, list) and 1 <= len(tags) <= 10
    assert all(re.fullmatch(r"[a-z0-9]+(-[a-z0-9]+)*", t) for t in tags)
    authors = _json_label("authors")
    assert authors and all(set(a) == {"name", "email"} for a in authors)
    assert set(_json_label("company")) == {"about", "name", "email"}
    links = _json_label("links")
    assert set(links) == {"website", "support", "documentation"}
    assert all(v.startswith("https://") for v in links.values())


def test_permissions_bind_the_config_folder_on_the_host_network() -> None:
    host = _json_label("permissions")["HostConfig"]
    # 127.0.0.1 endpoints of BlueOS's mavlink-router are reachable only on the host network.
    assert host["NetworkMode"] == "host"
    (bind,) = host["Binds"]
    source, target = bind.split(":")
    assert source == "/usr/blueos/extensions/rov-companion" and target == "/config"
    assert host["Memory"] >= 256 << 20
    # The extension's service file asks for a real-time control loop, which needs SYS_NICE.
    assert host["CapAdd"] == ["SYS_NICE"]
    defaults = yaml.safe_load((REPO / "blueos/defaults/service.yaml").read_text())
    assert 1 <= defaults["loop"]["realtime_priority"] <= 99


def test_base_image_and_command() -> None:
    instructions = dockerfile_instructions(DOCKERFILE.read_text())
    (base,) = [rest for word, rest in instructions if word == "FROM"]
    assert re.fullmatch(r"python:3\.1[1-9]-slim(-\w+)?", base)
    (cmd,) = [rest for word, rest in instructions if word == "CMD"]
    assert json.loads(cmd) == ["/app/blueos/start.sh"]
    script = (REPO / "blueos" / "start.sh").read_text()
    assert 'config="$config_dir/service.yaml"' in script
    # The daemon, then neutral whatever way it ended (a container has no ExecStopPost).
    run = script.index('rov-companion run --config "$config" &')
    assert run < script.index('rov-companion neutral --config "$config"')
    assert any(
        w == "COPY" and "blueos/defaults/service.yaml" in r and "/app/blueos/defaults/" in r
        for w, r in instructions
    )
    # The vehicle file a BlueROV2 gets by default is the BlueROV2's, not the paper's.
    assert ("COPY", "configs/vehicles/bluerov2.yaml /app/blueos/defaults/vehicle.yaml") in [
        (w, r.strip()) for w, r in instructions
    ]


def test_default_config_serves_the_page_and_persists_in_config() -> None:
    data = yaml.safe_load((REPO / "blueos/defaults/service.yaml").read_text())
    data["vehicle"] = str(REPO / "configs/vehicles/bluerov2.yaml")
    config = parse_service_config(data, Path("/config"))
    assert config.web.listen == "0.0.0.0:9200"
    assert config.resolve(config.web.token_file or "") == Path("/config/web.token")
    assert config.resolve(config.log.csv_path or "").parent == Path("/config/logs")
    assert config.autopilot.endpoint == "udpin:127.0.0.1:14770"
    assert config.ground.endpoint == "udpin:127.0.0.1:14771"
    assert config.telemetry.period_s == 0.5


def test_store_metadata() -> None:
    meta = json.loads((REPO / "blueos" / "metadata.json").read_text())
    assert set(meta) == {"name", "website", "docker", "description"}
    assert re.fullmatch(r"[a-z0-9]+/[a-z0-9-]+", meta["docker"])
    assert meta["website"] == _json_label("links")["website"]
    for logo in ("extension_logo.png", "company_logo.png"):
        assert (REPO / "blueos" / logo).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_register_service_answer() -> None:
    reg = register_service()
    assert set(reg) == {
        "name", "description", "icon", "company", "version", "webpage", "api", "new_page",
    }  # fmt: skip
    assert reg["version"] == _version() == _labels()["version"]
    assert reg["icon"].startswith("mdi-") and reg["new_page"] is False
    assert reg["webpage"] == _json_label("links")["website"]
    assert reg["company"] == _json_label("company")["name"]
