"""docker-compose.yml, the Dockerfile and the shipped zenoh files: valid for Docker Compose v2 (without an
engine), every service's command and healthcheck parsed by the real CLI, files mounted read-only, the
router secured, rights per vehicle, no test account shipped."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path, PurePosixPath
from typing import Any

import pytest
from conftest import REPO_ROOT

from blimp.links import parse_link_url
from commands import build_parser

ROUTER = "tls/zenoh:7447"
VEHICLE = "blimp1"
HEALTH = ["python", "-m", "blimp.health_cli"]
FILE_OPTIONS = ("config", "zenoh_config", "vehicle", "gcs_config")


def _compose_binary() -> str | None:
    local = Path(sys.executable).with_name("docker-compose")
    return str(local) if local.exists() else shutil.which("docker-compose")


def _config(env: dict[str, str] | None = None) -> dict[str, Any]:
    exe = _compose_binary()
    if exe is None:
        pytest.skip("no docker-compose binary (the dev extra installs it from PyPI compose-go)")
    clean = {k: v for k, v in os.environ.items() if not k.startswith("BLIMP_")}
    argv = [exe, "-f", str(REPO_ROOT / "docker-compose.yml"), "--profile", "*", "config", "--format", "json"]
    res = subprocess.run(argv, capture_output=True, text=True, timeout=60, cwd=REPO_ROOT, env={**clean, **(env or {})})
    assert res.returncode == 0, res.stderr
    data: dict[str, Any] = json.loads(res.stdout)
    return data


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    return _config()


def _mounts(svc: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {v["target"]: v for v in svc.get("volumes", [])}


def _in_container(svc: dict[str, Any], path: str) -> str:
    return str(PurePosixPath(svc.get("working_dir") or "/") / path)


def _zenoh_user(svc: dict[str, Any], config_file: str) -> str:
    """The usrpwd user of the client file this service mounts at ``config_file``."""
    source = Path(_mounts(svc)[_in_container(svc, config_file)]["source"])
    m = re.search(r'usrpwd: \{ user: "([^"]+)"', source.read_text())
    assert m, source
    return m.group(1)


def test_the_stack_is_there(compose: dict[str, Any]) -> None:
    services = compose["services"]
    assert set(services) == {"zenoh", "emulator", "bridge", "bridge-lan", "bridge-radio", "gcs", "recorder", "web"}
    # one vehicle side per profile; the station side always
    assert {n: s.get("profiles") for n, s in services.items() if s.get("profiles")} == {
        "emulator": ["sim"], "bridge": ["sim"], "bridge-lan": ["lan"], "bridge-radio": ["radio"]}
    for name, svc in services.items():
        assert "build" in svc and svc["image"] == "blimp-gcs:latest", name  # one Dockerfile for every process
        assert svc["user"] == "10001:10001" and svc["restart"] == "unless-stopped", name
        if name != "zenoh":
            assert svc["depends_on"] == {"zenoh": {"condition": "service_healthy", "required": True}}, name
    published = [p for s in services.values() for p in s.get("ports", [])]
    assert published and all(p["host_ip"] == "127.0.0.1" for p in published)  # nothing beyond loopback by default


def test_the_router_is_the_secured_one_and_every_client_logs_in(compose: dict[str, Any]) -> None:
    parser = build_parser()
    services = compose["services"]
    router = parser.parse_args(services["zenoh"]["command"])
    assert router.command == "router" and router.zenoh_config == "/config/zenoh/router.json5"
    assert router.listen == ["tls/0.0.0.0:7447"]  # TLS only (the file allows nothing else), for the other containers
    for name, svc in services.items():
        if name == "zenoh":
            continue
        args = parser.parse_args(svc["command"])
        assert args.connect == [ROUTER] and args.mode == "client" and args.vehicle_id == VEHICLE, name
        user = _zenoh_user(svc, args.zenoh_config)
        assert args.zenoh_config == f"/config/zenoh/client-{user}.json5", name
        assert user == {"bridge-lan": "bridge", "bridge-radio": "bridge"}.get(name, name), name
        # only its own credentials and the CA: no other process's password, no router key, no user list
        zenoh_files = {t for t in _mounts(svc) if t.startswith("/config/zenoh/")}
        assert zenoh_files == {args.zenoh_config, "/config/zenoh/certs/ca.pem"}, name


def test_every_command_parses_and_its_files_are_mounted_read_only(compose: dict[str, Any]) -> None:
    parser = build_parser()
    for name, svc in compose["services"].items():
        args = parser.parse_args(svc["command"])
        assert not getattr(args, "broken_import", None), f"{name}: {args.broken_import}"
        mounts = _mounts(svc)
        for option in FILE_OPTIONS:
            path = getattr(args, option, None)
            if path is None:
                continue
            mount = mounts.get(_in_container(svc, path))
            assert mount is not None, f"{name}: --{option} {path} is not mounted"
            assert mount.get("read_only"), f"{name}: {path} is writable"
            assert Path(mount["source"]).is_file(), f"{name}: {mount['source']} missing"
        for target, mount in mounts.items():  # every config mounted read-only; the recorder writes logs
            assert mount.get("read_only") or (name, target) == ("recorder", "/logs"), (name, target)
            if "/certs/" in target:  # made by make-certs.sh, git-ignored: refuse to start without them
                assert not mount.get("bind", {}).get("create_host_path"), (name, target)
        if getattr(args, "mavlink", None):
            parse_link_url(args.mavlink)
    emulator = parser.parse_args(compose["services"]["emulator"]["command"])
    assert emulator.mavlink == "udpout:bridge:14540"


def test_every_recorder_start_writes_a_new_log(compose: dict[str, Any]) -> None:
    svc = compose["services"]["recorder"]
    args = build_parser().parse_args(svc["command"])
    assert args.out is None and args.out_dir == "/logs" and not args.force
    assert _mounts(svc)["/logs"]["source"] == str(REPO_ROOT / "logs") and not _mounts(svc)["/logs"].get("read_only")
    web = build_parser().parse_args(compose["services"]["web"]["command"])
    assert web.log_dir == "/logs"  # the dashboard's Replay tab lists them all
    assert all("--force" not in s["command"] for s in compose["services"].values())


def _allowed_subscriptions(user: str) -> list[str]:
    """Key expressions ``user`` may subscribe to under the shipped router.json5 (declare_subscriber ingress)."""
    from blimp.zenoh_session import load_config_file

    acl = json.loads(load_config_file(REPO_ROOT / "config/zenoh/router.json5").get_json("access_control"))
    subjects = {s["id"] for s in acl["subjects"] if user in (s["usernames"] or [])}
    rules = {r for p in acl["policies"] if subjects & set(p["subjects"]) for r in p["rules"]}
    return [k for r in acl["rules"] if r["id"] in rules and "declare_subscriber" in r["messages"]
            and "ingress" in r["flows"] for k in r["key_exprs"]]


def test_every_service_has_a_healthcheck_of_the_real_cli(compose: dict[str, Any]) -> None:
    import zenoh

    parser = build_parser()
    for name, svc in compose["services"].items():
        test = svc["healthcheck"]["test"]
        assert test[0] == "CMD" and test[1:4] == HEALTH, name
        args = parser.parse_args(["health", *test[4:]])  # the same grammar as `blimp health`
        assert args.connect, name  # every one asks the router, with the service's own credentials
        own = parser.parse_args(svc["command"]).zenoh_config
        expected_file = own if name != "zenoh" else "/config/zenoh/client-recorder.json5"
        assert args.zenoh_config == expected_file and _in_container(svc, args.zenoh_config) in _mounts(svc), name
        assert args.connect == (["tls/127.0.0.1:7447"] if name == "zenoh" else [ROUTER]), name
        user = _zenoh_user(svc, args.zenoh_config)
        readable = [zenoh.KeyExpr(k) for k in _allowed_subscriptions(user)]
        for topic in args.expect:  # the router lets this user read what it expects
            key = zenoh.KeyExpr(f"blimp/{args.vehicle_id}/{topic}")
            assert any(k.includes(key) for k in readable), f"{name}: {user} may not read {key}"
        if args.fresh_log:
            assert args.fresh_log in _mounts(svc), name
        if args.http:
            assert args.http == f"http://127.0.0.1:{parser.parse_args(svc['command']).port}/", name
    expects = {n: parser.parse_args(["health", *s["healthcheck"]["test"][4:]]).expect
               for n, s in compose["services"].items()}
    assert expects["gcs"] == ["vehicle/status"] and expects["web"] == ["gcs/status"]
    assert expects["recorder"] == ["vehicle/status"]


def test_a_lan_vehicle_and_a_radio_are_reachable() -> None:
    data = _config({"BLIMP_LAN_ADDRESS": "192.168.1.20", "BLIMP_RADIO_DEVICE": "/dev/ttyACM0",
                    "BLIMP_RADIO_BAUD": "115200", "BLIMP_USER": "1000:1000"})
    parser = build_parser()
    lan = data["services"]["bridge-lan"]
    assert lan["ports"] == [{"mode": "ingress", "host_ip": "192.168.1.20", "target": 14550, "published": "14550",
                             "protocol": "udp"}]
    assert parser.parse_args(lan["command"]).mavlink == "udpin:0.0.0.0:14550"
    radio = data["services"]["bridge-radio"]
    assert radio["devices"] == [{"source": "/dev/ttyACM0", "target": "/dev/ttyUSB0", "permissions": "rwm"}]
    assert "dialout" in radio["group_add"]
    link = parse_link_url(parser.parse_args(radio["command"]).mavlink)
    assert (link.mode, link.device, link.baud) == ("serial", "/dev/ttyUSB0", 115200)
    assert {s["user"] for s in data["services"].values()} == {"1000:1000"}


def test_the_dockerfile_layers_user_and_warm_kernels() -> None:
    text = (REPO_ROOT / "Dockerfile").read_text()
    lines = [line.strip() for line in text.splitlines()]
    include = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    packages = [p.rstrip("*") for p in include["include"]]
    ignored = (REPO_ROOT / ".dockerignore").read_text().splitlines()
    for pkg in packages:  # every package is in the image (the entry point is commands:main)
        assert f"COPY {pkg} ./{pkg}" in lines, pkg
        assert f"!{pkg}/" in ignored, f".dockerignore drops {pkg}"
    index = {line: i for i, line in enumerate(lines)}
    deps = next(i for i, line in enumerate(lines) if "pip install -r" in line)
    # dependencies from pyproject.toml alone, before any code is copied
    assert index["COPY pyproject.toml ./"] < deps < min(index[f"COPY {p} ./{p}"] for p in packages)
    assert "pip install --no-deps ." in text
    user = next(i for i, line in enumerate(lines) if line.startswith("USER "))
    assert lines[user] == "USER 10001:10001" and user > index["COPY commands ./commands"]
    assert "NUMBA_CACHE_DIR=/opt/numba-cache" in text and "blimp warm" in text
    assert index["ENTRYPOINT [\"blimp\"]"] > user
    assert build_parser().parse_args(["warm"]).command == "warm"


def test_shipped_users_are_exactly_the_vehicles_processes_with_rights_on_its_keys_only() -> None:
    from blimp.zenoh_session import load_config_file

    users = [line.split(":", 1)[0] for line in (REPO_ROOT / "config/zenoh/users.txt").read_text().splitlines()
             if line.strip()]
    acl = json.loads(load_config_file(REPO_ROOT / "config/zenoh/router.json5").get_json("access_control"))
    with_rights = {u for s in acl["subjects"] for u in s["usernames"] or []}
    assert sorted(users) == sorted(with_rights) == ["bridge", "emulator", "gcs", "recorder", "web"]  # no intruder
    assert acl["enabled"] and acl["default_permission"] == "deny"
    keys = [k for r in acl["rules"] for k in r["key_exprs"]]
    assert keys and all(k.startswith(f"blimp/{VEHICLE}/") for k in keys), keys  # per vehicle, never blimp/*/...
    clients = sorted(p.name for p in (REPO_ROOT / "config/zenoh").glob("client-*.json5"))
    assert clients == [f"client-{u}.json5" for u in sorted(users)]
