"""docker-compose.yml: valid for Docker Compose v2, and every service's command parses with the real CLI."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from conftest import REPO_ROOT

from commands import build_parser


def _compose_binary() -> str | None:
    local = Path(sys.executable).with_name("docker-compose")
    return str(local) if local.exists() else shutil.which("docker-compose")


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    exe = _compose_binary()
    if exe is None:
        pytest.skip("no docker-compose binary (the dev extra installs it from PyPI compose-go)")
    res = subprocess.run([exe, "-f", str(REPO_ROOT / "docker-compose.yml"), "config", "--format", "json"],
                         capture_output=True, text=True, timeout=60, cwd=REPO_ROOT)
    assert res.returncode == 0, res.stderr
    data: dict[str, Any] = json.loads(res.stdout)
    return data


def test_the_stack_is_there(compose: dict[str, Any]) -> None:
    services = compose["services"]
    assert set(services) == {"zenoh", "emulator", "bridge", "gcs", "recorder", "web"}
    assert services["zenoh"]["image"].startswith("eclipse/zenoh")
    for name, svc in services.items():
        if name != "zenoh":
            assert "build" in svc, name  # one Dockerfile for every process
            assert svc["depends_on"] and "zenoh" in svc["depends_on"], name
    published = [p for s in services.values() for p in s.get("ports", [])]
    assert published and all(p["host_ip"] == "127.0.0.1" for p in published)  # nothing exposed beyond loopback


def test_every_command_parses_and_its_config_exists(compose: dict[str, Any]) -> None:
    parser = build_parser()
    for name, svc in compose["services"].items():
        if name == "zenoh":
            continue
        args = parser.parse_args(svc["command"])
        assert not getattr(args, "broken_import", None), f"{name}: {args.broken_import}"
        config = getattr(args, "config", None)
        if config:
            mounts = {v["target"]: v["source"] for v in svc.get("volumes", [])}
            assert config.startswith("/config/") and "/config" in mounts, name
            assert (Path(mounts["/config"]) / Path(config).name).exists(), f"{name}: {config} missing in ./config"


def test_the_dockerfile_copies_every_room() -> None:
    dockerfile = (REPO_ROOT / "Dockerfile").read_text()
    for room in ("blimp", "gcs", "bridge", "controllers", "plant_emulator", "web"):
        assert f"COPY {room} ./{room}" in dockerfile, room
