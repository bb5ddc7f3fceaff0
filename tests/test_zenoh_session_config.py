"""blimp.zenoh_session.session_config with and without a --zenoh-config file (no sessions opened)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
from conftest import REPO_ROOT

from blimp import router_cli
from blimp.zenoh_session import configured_listen, session_config


def _get(conf: object, key: str) -> object:
    return json.loads(conf.get_json(key))  # type: ignore[attr-defined]


def test_without_a_file_the_config_is_zenoh_defaults_plus_our_keys() -> None:
    import zenoh

    conf = session_config("client", ["tcp/127.0.0.1:7447"])
    default = zenoh.Config()
    assert _get(conf, "mode") == "client"
    assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    for key in ("listen/endpoints", "transport/auth/usrpwd/user", "access_control/enabled",
                "transport/link/tls/root_ca_certificate"):
        assert _get(conf, key) == _get(default, key), key


def test_a_file_is_the_base_and_the_command_line_wins() -> None:
    conf = session_config("client", ["tls/127.0.0.1:9"], config_file=REPO_ROOT / "config/zenoh/client-gcs.json5")
    assert _get(conf, "transport/auth/usrpwd/user") == "gcs"
    assert _get(conf, "transport/link/tls/root_ca_certificate") == "config/zenoh/certs/ca.pem"
    assert _get(conf, "transport/link/protocols") == ["tls"]
    assert _get(conf, "connect/endpoints") == ["tls/127.0.0.1:9"]
    assert _get(conf, "scouting/multicast/enabled") is False


def test_router_file_parses_with_its_acl() -> None:
    conf = session_config("router", config_file=REPO_ROOT / "config/zenoh/router.json5")
    assert _get(conf, "access_control/default_permission") == "deny"
    assert configured_listen(REPO_ROOT / "config/zenoh/router.json5") == ["tls/127.0.0.1:7447"]


def test_bad_files_are_refused_naming_the_file(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"sets mode 'client' but this process runs in zenoh mode 'peer'"):
        session_config("peer", config_file=REPO_ROOT / "config/zenoh/client-web.json5")
    with pytest.raises(ValueError, match=r"nope\.json5: no such file"):
        session_config("client", config_file=tmp_path / "nope.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text('{ transport: { auth: { usrpwd: { usr: "x" } } } }')
    with pytest.raises(ValueError, match=r"bad\.json5: .*unknown field `usr`"):
        session_config("client", config_file=bad)


def test_router_refuses_a_file_without_listen_endpoints() -> None:
    args = argparse.Namespace(listen=None, connect=[], zenoh_config=str(REPO_ROOT / "config/zenoh/client-gcs.json5"))
    assert router_cli.run(args) == 2
