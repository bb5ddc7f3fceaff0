"""``blimp web``: the operator's dashboard (viser) for one vehicle (see ``--help``)."""

from __future__ import annotations

import argparse
import ipaddress
import logging
import signal
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from blimp.cli_grammar import add_duration_argument
from blimp.zenoh_session import add_zenoh_arguments

log = logging.getLogger("web")

DESCRIPTION = """\
Serve the operator's dashboard: the blimp in 3-D at its estimated pose with trail, targets, reference,
MPC prediction, commanded forces, wind, geofence and VICON volume; status; live plots; click-to-target,
queue editing, controller choice, arm/disarm, e-stop, a control lock between browsers; and in-process
replay of MCAP logs. It subscribes to blimp/<id>/gcs/{estimate,status,reference,force_cmd} and
vehicle/status, and publishes only operator/targets and operator/command.

viser has no authentication: the dashboard binds to 127.0.0.1 unless --allow-remote is given (then it
warns). Put it behind an authenticating reverse proxy to reach it from elsewhere (docs/web.md)."""

EPILOG = """\
examples:
  blimp web --connect tcp/127.0.0.1:7447 --mode client
  blimp web --log-dir logs/ --replay logs/flight.mcap      # replay only, publishes nothing
  blimp web --host 0.0.0.0 --allow-remote                  # behind a reverse proxy only"""


def _box(text: str) -> Any:
    from web.scene import Box

    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 6 comma-separated numbers, got {text!r}") from None
    if len(v) != 6:
        raise argparse.ArgumentTypeError(f"expected 6 comma-separated numbers (N,E,D min then max), got {text!r}")
    try:
        return Box((v[0], v[1], v[2]), (v[3], v[4], v[5]))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "web", help="operator dashboard in the browser (viser)", description=DESCRIPTION, epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_zenoh_arguments(p)
    p.add_argument("--host", default="127.0.0.1", help="HTTP bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="HTTP port (default 8080)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow a bind address other than loopback (viser has no authentication: use a proxy)")
    p.add_argument("--log-dir", metavar="DIR", help="folder of MCAP logs offered in the Replay tab")
    p.add_argument("--mission-dir", metavar="DIR", help="folder the Targets tab saves the queue to as a mission "
                   "file and loads mission files from (docs/missions.md)")
    p.add_argument("--replay", metavar="FILE", help="start in replay of this MCAP log")
    p.add_argument("--no-zenoh", action="store_true", help="open no zenoh session (replay only)")
    p.add_argument("--gcs-config", metavar="FILE", help="draw the geofence of this gcs TOML file "
                   "([gcs.supervisor.geofence]; default: the gcs defaults)")
    p.add_argument("--geofence", type=_box, metavar="N0,E0,D0,N1,E1,D1", help="geofence box drawn, NED m "
                   "(overrides --gcs-config)")
    p.add_argument("--vehicle", metavar="FILE", help="vehicle description TOML drawn (hull, force limit; default "
                   "config/vehicle.toml, see blimp/vehicle.py)")
    p.add_argument("--vicon-volume", type=_box, metavar="N0,E0,D0,N1,E1,D1", help="VICON capture volume, NED m")
    p.add_argument("--scene-rate", type=float, default=30.0, metavar="HZ", help="scene updates per second (30)")
    add_duration_argument(p)
    return p


def gcs_geofence(path: str | None) -> Any:
    """The supervisor's geofence (from a gcs TOML file, or its defaults) as a drawn box."""
    import tomllib

    from blimp.config import load
    from blimp.geofence import GeofenceConfig
    from web.scene import Box

    fence = GeofenceConfig()
    if path is not None:
        data = tomllib.loads(Path(path).read_text())
        table = data.get("gcs", {}).get("supervisor", {}).get("geofence")
        if table is not None:
            fence = load(GeofenceConfig, table, "gcs.supervisor.geofence")
    return Box((fence.north_m[0], fence.east_m[0], fence.down_m[0]), (fence.north_m[1], fence.east_m[1], 0.0))


def check_bind(host: str, allow_remote: bool) -> bool:
    """True if ``host`` is a loopback address; raise ValueError for another one without ``allow_remote``."""
    try:
        loop = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loop = host == "localhost"
    if not loop and not allow_remote:
        raise ValueError(f"--host {host} is not a loopback address; viser has no authentication, so binding "
                         "elsewhere needs --allow-remote (and an authenticating reverse proxy, see docs/web.md)")
    return loop


def run(args: argparse.Namespace) -> int:
    try:
        loopback = check_bind(args.host, args.allow_remote)
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    if not loopback:
        log.warning("serving the dashboard on %s:%d WITHOUT authentication: anyone who reaches it can command "
                    "the vehicle; put it behind an authenticating reverse proxy (docs/web.md)", args.host, args.port)
    if not args.scene_rate > 0:
        log.error("--scene-rate must be > 0, got %r", args.scene_rate)
        return 2
    import viser

    from blimp import wire
    from blimp.zenoh_session import open_session
    from web.app import Dashboard, DashboardConfig, ZenohLink
    from web.scene import DEFAULT_VICON_VOLUME

    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_signal)
    try:
        geofence = args.geofence or gcs_geofence(args.gcs_config)
    except (OSError, ValueError) as exc:
        log.error("cannot read the geofence of --gcs-config %s: %s", args.gcs_config, exc)
        return 2
    from blimp.config import ConfigError
    from blimp.vehicle import load_vehicle

    try:
        vehicle = load_vehicle(getattr(args, "vehicle", None))
    except ConfigError as exc:
        log.error("bad --vehicle: %s", exc)
        return 2
    config = DashboardConfig(vehicle_id=args.vehicle_id, geofence=geofence, vehicle=vehicle,
                             vicon_volume=args.vicon_volume or DEFAULT_VICON_VOLUME,
                             log_dir=Path(args.log_dir) if args.log_dir else None, scene_rate_hz=args.scene_rate,
                             mission_dir=Path(args.mission_dir) if args.mission_dir else None)
    session = None
    if not args.no_zenoh:
        session = open_session(args.mode, args.connect, args.listen, args.zenoh_config)
    server = viser.ViserServer(host=args.host, port=args.port, label=f"blimp {args.vehicle_id}", verbose=False)
    link: ZenohLink | None = None
    dash = Dashboard(server, config, publish=None)
    try:
        if session is not None:
            link = ZenohLink(session, args.vehicle_id, dash.on_message)
            dash._publish = link.publish
        if args.replay:
            dash.open_replay(args.replay)
        server.gui.configure_theme(control_width="large", show_share_button=False, brand_color=(230, 81, 0)
                                   if args.replay else None)
        dash.start()
        print(f"web ready: http://{args.host}:{server.get_port()}", flush=True)  # noqa: T201 - readiness line
        t0 = time.monotonic()
        last_frames, last_changed, last_t, last_cost = 0, 0, t0, 0.0
        while not stop.wait(1.0):
            now = time.monotonic()
            rate = (dash.frames - last_frames) / (now - last_t)
            changed = (dash.changed_frames - last_changed) / (now - last_t)
            cost_ms = 1e3 * (dash.frame_time_s - last_cost) / max(1, dash.frames - last_frames)
            last_frames, last_changed, last_t, last_cost = dash.frames, dash.changed_frames, now, dash.frame_time_s
            state, shown_now = dash.shown_state()
            est_age = state.age_s(wire.StateEstimate, shown_now)
            log.info("web: %d browsers, scene %.1f Hz (%.1f Hz sent, %.2f ms/frame), messages %d, estimate age %s, "
                     "%s, published %s",
                     len(dash.panels), rate, changed, cost_ms, dash.live.messages,
                     f"{est_age:.1f} s" if est_age < 1e9 else "never",
                     "REPLAY" if dash.replay is not None else "live", dash.published or "nothing")
            if args.duration is not None and now - t0 >= args.duration:
                break
    finally:
        dash.stop()
        server.stop()
        if session is not None:
            session.close()
    log.info("web stopped")
    return 0
