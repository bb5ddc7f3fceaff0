"""``blimp bridge``: the vehicle link, MAVLink 2 over UDP, TCP or serial ⇄ zenoh (and VICON DataStream → zenoh)."""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Any

from blimp.cli_grammar import add_forward_argument, add_mavlink_argument
from blimp.zenoh_session import add_zenoh_arguments

log = logging.getLogger("bridge")

DESCRIPTION = """\
The only process that owns vehicle links. MAVLink 2 telemetry from the vehicle (firmware or 'blimp emulator')
goes to zenoh, stamped with the vehicle's own time fields:
  HIGHRES_IMU -> blimp/ID/sensor/imu, GPS_RAW_INT -> sensor/gps, DISTANCE_SENSOR -> sensor/altimeter,
  ATTITUDE -> vehicle/attitude, HEARTBEAT/SYS_STATUS/BATTERY_STATUS/STATUSTEXT -> vehicle/status
  (about 2 Hz, and at once when link, armed or failsafe change).
Commands from zenoh go to the vehicle: gcs/force_cmd -> force setpoint (SET_POSITION_TARGET_LOCAL_NED,
MAV_FRAME_BODY_FRD, FORCE_SET; see blimp/vehicle_link.py), only while the link is up; gcs/vehicle_cmd
arm/disarm -> COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM, resent until COMMAND_ACK. Samples marked as
replay, NaN or out-of-range forces are refused and counted. The bridge sends its own HEARTBEAT (MAV_TYPE_GCS)
at 1 Hz and asks for the telemetry rates it needs whenever the link comes up. No vehicle heartbeat for
--link-timeout: link_ok=false, force commands stop; the next heartbeat brings the link back. The same
rules hold on every link (UDP, TCP, serial radio); a TCP or serial peer that goes away is reconnected.
--forward URL (repeatable) gives the vehicle's MAVLink to other ground stations (QGroundControl on
udpout:127.0.0.1:14550, MAVProxy, MAVSDK): they read everything; what would change the flight (arming,
setpoints, modes, parameter/mission/FTP writes, the bridge's stream rates) is refused and answered, and with
--signing-key their frames must be signed with that key (see bridge/forwarding.py)."""

EPILOG = """\
examples:
  blimp bridge --connect tcp/127.0.0.1:7447 --mode client            # vehicle sends to 127.0.0.1:14540
  blimp bridge --mavlink udpout:192.168.1.50:14550 --signing-key blimp.key
  blimp bridge --mavlink serial:/dev/ttyUSB0:57600 --signing-key blimp.key      # SiK telemetry radio
  blimp bridge --mavlink tcp:192.168.4.1:5760                                  # a WiFi board's TCP server
  blimp bridge --no-mavlink --vicon 192.168.1.10:801 --vicon-subject blimp   # VICON markers only
  blimp bridge --forward udpout:127.0.0.1:14550    # QGroundControl watches beside the station"""


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "bridge", help="vehicle link: MAVLink 2 over UDP/TCP/serial <-> zenoh (and VICON -> zenoh)",
        description=DESCRIPTION,
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_mavlink_argument(p, default="udpin:127.0.0.1:14540", legacy=("--link",),
                         help="udpin:HOST:PORT (listen; the vehicle sends to us; default udpin:127.0.0.1:14540), "
                         "udpout:HOST:PORT (send to a vehicle that listens), tcp:HOST:PORT (connect to a vehicle's "
                         "TCP server), tcpin:HOST:PORT (TCP server the vehicle connects to) or serial:DEVICE:BAUD "
                         "(a telemetry radio, e.g. serial:/dev/ttyUSB0:57600)")
    p.add_argument("--no-mavlink", action="store_true", help="no vehicle link (e.g. VICON only)")
    add_forward_argument(p)
    add_zenoh_arguments(p)
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key file (32 raw bytes or 64 hex digits, "
                   "as the emulator's): sign everything sent, reject unsigned or wrongly signed frames")
    p.add_argument("--link-timeout", type=float, default=1.5, metavar="S",
                   help="no vehicle heartbeat for S seconds: link lost (default 1.5)")
    p.add_argument("--system-id", type=int, default=255, metavar="N", help="our MAVLink system id (default 255)")
    p.add_argument("--target-system", type=int, default=0, metavar="N",
                   help="vehicle system id (default 0: the first vehicle heard)")
    p.add_argument("--max-force", type=float, default=None, metavar="N",
                   help="refuse force commands above N newtons on an axis (default 20, the vehicle's garbage limit)")
    p.add_argument("--stream", action="append", default=None, metavar="NAME=HZ",
                   help="telemetry rate to request when the link comes up (repeatable; replaces the defaults "
                   "HIGHRES_IMU=100 ATTITUDE=50 GPS_RAW_INT=10 DISTANCE_SENSOR=20)")
    p.add_argument("--no-stream-requests", action="store_true", help="do not ask the vehicle for stream rates")
    p.add_argument("--status-period", type=float, default=1.0, metavar="S", help="status log line period (default 1)")
    p.add_argument("--vicon", metavar="HOST", help="also publish VICON DataStream markers from HOST[:801] on "
                   "blimp/ID/sensor/vicon (needs the optional package: pip install pyvicon-datastream)")
    p.add_argument("--vicon-subject", metavar="NAME", help="VICON subject to publish (default: the first one)")
    p.add_argument("--vicon-x-heading", type=float, default=0.0, metavar="DEG",
                   help="heading of the VICON x axis, degrees clockwise from north (default 0: x points north)")
    p.add_argument("-v", "--verbose", dest="sub_verbose", action="count", default=0,
                   help="more log output (-vv: debug)")
    return p


def _stream_rates(specs: list[str] | None, none: bool) -> dict[str, float] | None:
    if none:
        return {}
    if specs is None:
        return None
    rates: dict[str, float] = {}
    for spec in specs:
        name, sep, hz = spec.partition("=")
        try:
            rates[name.strip().upper()] = float(hz)
        except ValueError:
            raise ValueError(f"--stream {spec!r}: expected NAME=HZ, e.g. HIGHRES_IMU=100") from None
        if not sep:
            raise ValueError(f"--stream {spec!r}: expected NAME=HZ, e.g. HIGHRES_IMU=100")
    return rates


def build_settings(args: argparse.Namespace, wall_unix_ns: int) -> Any:
    """BridgeSettings from the command line (validated; ValueError names the bad option)."""
    import dataclasses

    from blimp import vehicle_link as vl
    from bridge.mavlink_bridge import BridgeSettings

    changes: dict[str, Any] = {"system_id": args.system_id, "target_system": args.target_system,
                               "link_timeout_s": args.link_timeout}
    if args.max_force is not None:
        changes["max_abs_force_n"] = args.max_force
    rates = _stream_rates(args.stream, args.no_stream_requests)
    if rates is not None:
        changes["stream_rates_hz"] = rates
    if args.signing_key is not None:
        changes["signing_key"] = vl.load_signing_key(args.signing_key)
        changes["signing_timestamp0"] = vl.signing_timestamp(wall_unix_ns)
    settings = dataclasses.replace(BridgeSettings(), **changes)
    settings.validate()
    return settings


def check_forward(forward: list[str], link_url: str | None) -> None:
    """ValueError naming the ``--forward`` URL that is malformed, given twice, or the vehicle link ``link_url``."""
    from blimp.links import parse_link_url

    seen: set[tuple[str, int]] = set()
    vehicle = parse_link_url(link_url) if link_url is not None else None
    for url in forward:
        try:
            f = parse_link_url(url)
            if f.stream:
                raise ValueError(url)
        except ValueError:
            raise ValueError(f"--forward {url!r}: expected udpout:HOST:PORT (send to a ground station that listens, "
                             f"e.g. udpout:127.0.0.1:14550) or udpin:HOST:PORT (wait for one to send)") from None
        if (f.host, f.port) in seen:
            raise ValueError(f"--forward {url}: {f.host}:{f.port} is given twice")
        if vehicle is not None and (f.host, f.port) == (vehicle.host, vehicle.port):
            raise ValueError(f"--forward {url} is the vehicle link itself (--mavlink {link_url})")
        seen.add((f.host, f.port))


def run(args: argparse.Namespace) -> int:
    import time

    from blimp import wire
    from bridge.process import parse_link_url, run_bridge

    if logging.getLogger().getEffectiveLevel() > logging.DEBUG:
        logging.getLogger("pymavlink").setLevel(logging.WARNING)  # its signing code logs every new stream at INFO
    vicon = None
    if args.vicon:
        from bridge.vicon import ViconUnavailableError, load_datastream

        try:
            load_datastream()
        except ViconUnavailableError as exc:
            sys.stderr.write(f"blimp bridge: {exc}\n")
            return 2
        vicon = {"host": args.vicon, "subject": args.vicon_subject, "x_heading_deg": args.vicon_x_heading}
    try:
        wire.key(args.vehicle_id, "check")
        settings = build_settings(args, time.time_ns())
        link_url = None if args.no_mavlink else args.mavlink
        if link_url is not None:
            parse_link_url(link_url)
        if args.forward and link_url is None:
            raise ValueError("--forward needs a vehicle link to forward (it was turned off with --no-mavlink)")
        check_forward(args.forward, link_url)
    except (OSError, ValueError) as exc:
        sys.stderr.write(f"blimp bridge: bad configuration: {exc}\n")
        return 2
    try:
        return run_bridge(settings, link_url, args.vehicle_id, args.mode, args.connect, args.listen, vicon,
                          args.status_period, zenoh_config=args.zenoh_config, forward=args.forward)
    except Exception as exc:  # port in use, zenoh cannot open its session
        log.error("cannot start: %s: %s", type(exc).__name__, exc)
        return 1
