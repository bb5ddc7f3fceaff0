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
    with pytest.raises(SystemExit):
        p.parse_args(["log", "record", "--out", "x.mcap"])  # the recorder needs to know whose key space
