"""``blimp foxglove``: a vehicle's topics served live to Foxglove (``gcs.foxglove_live``), and its layout.

  blimp foxglove --connect tcp/127.0.0.1:7447 --mode client          # ws://127.0.0.1:8765
  blimp foxglove --write-layout my_layout.json --vehicle-id blimp2    # the shipped layout, another vehicle

During a flight it shows the live stack; during ``blimp replay LOG.mcap`` the replayed flight (the replay
publishes onto the same keys). In Foxglove: "Open connection" -> "Foxglove WebSocket" ->
``ws://127.0.0.1:8765``, then "Import layout" config/foxglove/blimp_layout.json (docs/foxglove.md).
Loopback only unless ``--allow-remote``; a port in use is a one-line error (exit 2).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from blimp.cli_grammar import add_duration_argument
from blimp.zenoh_session import add_zenoh_arguments

DEFAULT_PORT = 8765
"""Foxglove's default WebSocket port."""


def add_view_arguments(p: argparse.ArgumentParser) -> None:
    """``--vehicle FILE`` and ``--gcs-config FILE``: what the Foxglove scene draws."""
    p.add_argument("--vehicle", metavar="FILE", default=None,
                   help="vehicle description drawn in the Foxglove scene (default config/vehicle.toml)")
    p.add_argument("--gcs-config", metavar="FILE", default=None,
                   help="draw the geofence of this gcs TOML file (default: the gcs defaults)")


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "foxglove", help="serve a vehicle's topics live to Foxglove (WebSocket, during a flight or a replay)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_zenoh_arguments(p, vehicle_id_help="vehicle whose key space blimp/ID/** is shown (default blimp1)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, loopback only)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"WebSocket port (default {DEFAULT_PORT})")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow a --host other than loopback (the endpoint has no authentication)")
    add_view_arguments(p)
    p.add_argument("--write-layout", metavar="FILE", default=None,
                   help="write the Foxglove layout for --vehicle-id to FILE and exit")
    add_duration_argument(p)
    return p


def is_loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def run(args: argparse.Namespace) -> int:
    from blimp.config import ConfigError
    from gcs.foxglove_layout import layout_json

    if args.write_layout:
        Path(args.write_layout).write_text(layout_json(args.vehicle_id))
        print(f"wrote the Foxglove layout for {args.vehicle_id} to {args.write_layout}")  # noqa: T201
        return 0
    if not is_loopback(args.host) and not args.allow_remote:
        print(f"blimp foxglove: --host {args.host} is not loopback; the endpoint has no authentication "  # noqa: T201
              "(pass --allow-remote to serve it anyway)", file=sys.stderr)
        return 2
    if not 0 <= args.port <= 65535:
        print(f"blimp foxglove: --port {args.port} is not a TCP port (0-65535)", file=sys.stderr)  # noqa: T201
        return 2
    from gcs.foxglove_live import PortInUseError, make_view, run_endpoint

    try:
        view = make_view(args.vehicle_id, args.vehicle, args.gcs_config)
        run_endpoint(view, host=args.host, port=args.port, mode=args.mode, connect=args.connect, listen=args.listen,
                     zenoh_config=args.zenoh_config, duration_s=args.duration)
    except (PortInUseError, ConfigError) as exc:
        print(f"blimp foxglove: {exc}", file=sys.stderr)  # noqa: T201
        return 2
    return 0
