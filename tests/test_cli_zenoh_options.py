"""Every process that opens a zenoh session takes the same options (``blimp.zenoh_session.add_zenoh_arguments``)."""

from __future__ import annotations

import pytest

from commands import build_parser

ENDPOINTS = ["--connect", "tcp/127.0.0.1:7447", "--connect", "tcp/127.0.0.2:7447", "--listen", "tcp/127.0.0.1:0",
             "--mode", "client", "--zenoh-config", "config/zenoh/client-gcs.json5"]


@pytest.mark.parametrize("argv", [
    ["bridge", "--mavlink", "udpin:127.0.0.1:14550", "--vehicle-id", "b7"],
    ["gcs", "--vehicle-id", "b7"],
    ["web", "--vehicle-id", "b7"],
    ["log", "record", "--vehicle-id", "b7", "--out", "x.mcap"],
    ["replay", "x.mcap"],
    ["emulator", "--vehicle-id", "b7"],
])
def test_the_same_zenoh_options_everywhere(argv: list[str]) -> None:
    args = build_parser().parse_args([*argv, *ENDPOINTS])
    assert args.connect == ["tcp/127.0.0.1:7447", "tcp/127.0.0.2:7447"] and args.listen == ["tcp/127.0.0.1:0"]
    assert args.mode == "client" and args.zenoh_config == "config/zenoh/client-gcs.json5"
    if argv[0] != "replay":
        assert args.vehicle_id == "b7"


def test_defaults_and_the_config_file_case() -> None:
    p = build_parser()
    bridge = p.parse_args(["bridge", "--mavlink", "udpin:127.0.0.1:14550"])
    assert (bridge.vehicle_id, bridge.connect, bridge.listen, bridge.mode, bridge.zenoh_config) == \
        ("blimp1", [], [], "peer", None)
    gcs = p.parse_args(["gcs"])  # unset: the --config file's values apply
    assert (gcs.vehicle_id, gcs.connect, gcs.listen) == (None, None, None)
    assert p.parse_args(["log", "record", "--out", "x.mcap"]).vehicle_id == "blimp1"  # blimp1 everywhere
    assert p.parse_args(["web"]).vehicle_id == "blimp1" and p.parse_args(["demo"]).vehicle_id == "blimp1"


def test_the_emulator_takes_the_shared_names_and_its_old_ones() -> None:
    """--mavlink/--connect/--listen/--mode on the emulator as on the bridge; --link and --zenoh-* still work."""
    from plant_emulator.cli import build_config

    p = build_parser()
    new = p.parse_args(["emulator", "--mavlink", "udpin:127.0.0.1:14551", "--connect", "tcp/127.0.0.1:7447",
                        "--listen", "tcp/127.0.0.1:0", "--mode", "client", "--no-zenoh"])
    old = p.parse_args(["emulator", "--link", "udpin:127.0.0.1:14551", "--zenoh-connect", "tcp/127.0.0.1:7447",
                        "--zenoh-listen", "tcp/127.0.0.1:0", "--zenoh-mode", "client", "--no-zenoh"])
    assert build_config(new) == build_config(old)
    cfg = build_config(new)
    assert (cfg.link_url, cfg.zenoh_connect, cfg.zenoh_listen, cfg.zenoh_mode) == \
        ("udpin:127.0.0.1:14551", ("tcp/127.0.0.1:7447",), ("tcp/127.0.0.1:0",), "client")
    assert p.parse_args(["emulator", "--mode", "router"]).mode == "router"
    defaults = build_config(p.parse_args(["emulator"]))  # unset options leave the config file's values
    assert (defaults.vehicle_id, defaults.zenoh_mode, defaults.link_url) == ("blimp1", "peer", "udpout:127.0.0.1:14540")
    assert p.parse_args(["bridge", "--link", "udpout:127.0.0.1:14550"]).mavlink == "udpout:127.0.0.1:14550"
    assert p.parse_args(["demo", "--zenoh", "tcp/127.0.0.1:7447"]).zenoh == "tcp/127.0.0.1:7447"  # now --connect
    assert p.parse_args(["demo", "--connect", "tcp/127.0.0.1:7447"]).zenoh == "tcp/127.0.0.1:7447"
