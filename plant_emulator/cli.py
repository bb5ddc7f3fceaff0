"""``blimp emulator``: the thesis blimp as a live MAVLink 2 vehicle (see ``--help``)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from typing import Any

from blimp.cli_grammar import add_duration_argument, add_mavlink_argument
from blimp.zenoh_session import add_zenoh_arguments

log = logging.getLogger("plant_emulator")

DESCRIPTION = """\
Run the emulated blimp as a MAVLink 2 vehicle, the way its firmware would appear on the network:
HEARTBEAT as MAV_TYPE_AIRSHIP from component 1, SYS_STATUS, attitude, local and global position,
HIGHRES_IMU, GPS_RAW_INT, DISTANCE_SENSOR, parameters (BLMP_* model, FS_* failsafe), COMMAND_ACK,
arming, and body-frame force setpoints in (SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_BODY_FRD, FORCE_SET
mask; see blimp/vehicle_link.py). Without a fresh setpoint for FS_CMD_TMO (0.5 s) while armed it enters
failsafe: zero thrust, status CRITICAL. The VICON markers are published on zenoh as
blimp/<vehicle-id>/sensor/vicon.

Default layout (PX4 SITL): the vehicle sends to udpout:127.0.0.1:14540, where a ground station or
MAVSDK listens (udpin://127.0.0.1:14540). With --mavlink udpin:HOST:PORT the vehicle listens instead and
answers whoever sends to it.

Clocks: 'realtime' paces the physics to the wall clock (for operators); 'lockstep' advances one control
period (0.1 s) per force setpoint, so hardware-in-the-loop tests are deterministic and faster than real
time (a silent GCS is waited for at most lockstep_wall_timeout_s, then time moves on)."""

EPILOG = """\
examples:
  blimp emulator                                   # real time, sends to 127.0.0.1:14540
  blimp emulator --mavlink udpout:127.0.0.1:14550  # to QGroundControl alone (it listens on 14550)
  blimp emulator --mavlink udpin:127.0.0.1:14560   # listen; MAVProxy --master=udpout:127.0.0.1:14560
  blimp emulator --mavlink tcpin:127.0.0.1:5760    # a TCP server, as a WiFi board is
  blimp emulator --mavlink serial:/dev/pts/7:57600 # a serial port (a pty pair or a radio)
  (beside the station: blimp bridge --forward udpout:127.0.0.1:14550, or blimp demo --forward ...)
  blimp emulator --clock lockstep --duration 60 --seed 3 --no-zenoh   # 60 simulated seconds
  blimp emulator --config emulator.toml --connect tcp/127.0.0.1:7447 --mode client

Options given on the command line override the --config file; --link, --zenoh-connect, --zenoh-listen
and --zenoh-mode are still accepted for --mavlink, --connect, --listen and --mode."""


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "emulator", help="the blimp as a MAVLink 2 vehicle (plant emulator)", description=DESCRIPTION,
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", metavar="FILE", help="TOML file with the emulator config (an [emulator] table "
                   "or top-level keys of plant_emulator.config.EmulatorConfig)")
    p.add_argument("--vehicle", metavar="FILE", help="vehicle description TOML (airframe, VICON markers; "
                   "default config/vehicle.toml, see blimp/vehicle.py)")
    add_mavlink_argument(p, default=None, legacy=("--link",),
                         help="udpout:HOST:PORT (send to a ground station that listens; default "
                         "udpout:127.0.0.1:14540), udpin:HOST:PORT (listen, answer whoever sends), tcpin:HOST:PORT "
                         "(a TCP server, as a WiFi board is), tcp:HOST:PORT (connect to a TCP server) or "
                         "serial:DEVICE:BAUD (a serial port, as a telemetry radio is)")
    p.add_argument("--clock", choices=("realtime", "lockstep"), help="physics clock (default realtime)")
    p.add_argument("--seed", type=int, help="seed of wind and sensor noise")
    add_duration_argument(p, until="until Ctrl-C or SIGTERM, or the config's duration_s")
    p.add_argument("--system-id", type=int, metavar="N", help="MAVLink system id (default 1)")
    add_zenoh_arguments(p, unset_defaults=True, modes=("peer", "client", "router"), mode_default=None,
                        legacy_aliases=True)
    p.add_argument("--no-zenoh", action="store_true", help="do not open a zenoh session")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key file (32 raw bytes or 64 hex "
                   "digits): sign everything sent, reject unsigned or wrongly signed messages")
    p.add_argument("--lockstep-timeout", type=float, metavar="S",
                   help="lockstep: wall seconds to wait for a setpoint before advancing anyway")
    p.add_argument("-v", "--verbose", dest="sub_verbose", action="count", default=0,
                   help="more log output (-vv: debug)")
    return p


def build_config(args: argparse.Namespace) -> Any:
    """The EmulatorConfig from ``--config`` with the command-line overrides applied (validated)."""
    import tomllib
    from pathlib import Path

    from blimp.config import ConfigError
    from blimp.vehicle import load_vehicle
    from plant_emulator.config import emulator_config

    data: dict[str, Any] = {}
    section = ""
    if args.config:
        path = Path(args.config)
        try:
            doc = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"config file {path} does not exist") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {path} is not valid TOML: {exc}") from None
        section = "emulator" if isinstance(doc.get("emulator"), dict) else ""
        data = doc["emulator"] if section else doc
    vehicle = load_vehicle(getattr(args, "vehicle", None))  # getattr: hand-built Namespaces in tests lack it
    cfg = emulator_config(data, vehicle, section)  # errors name the key as written in the file (emulator.plant...)
    changes: dict[str, Any] = {}
    if args.mavlink is not None:
        changes["link_url"] = args.mavlink
    if args.clock is not None:
        changes["clock"] = args.clock
    if args.duration is not None:
        changes["duration_s"] = args.duration
    if args.system_id is not None:
        changes["system_id"] = args.system_id
    if args.vehicle_id is not None:
        changes["vehicle_id"] = args.vehicle_id
    if args.connect is not None:
        changes["zenoh_connect"] = tuple(args.connect)
    if args.listen is not None:
        changes["zenoh_listen"] = tuple(args.listen)
    if args.mode is not None:
        changes["zenoh_mode"] = args.mode
    if getattr(args, "zenoh_config", None) is not None:  # getattr: hand-built Namespaces in tests lack it
        changes["zenoh_config_file"] = args.zenoh_config
    if args.no_zenoh:
        changes["zenoh_enabled"] = False
    if args.signing_key is not None:
        changes["signing_key_file"] = args.signing_key
    if args.lockstep_timeout is not None:
        changes["lockstep_wall_timeout_s"] = args.lockstep_timeout
    if args.seed is not None:
        changes["plant"] = dataclasses.replace(cfg.plant, seed=args.seed)
    cfg = dataclasses.replace(cfg, **changes)
    try:
        cfg.validate()
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return cfg


def run(args: argparse.Namespace) -> int:
    from blimp.config import ConfigError
    from plant_emulator.process import run_emulator

    if logging.getLogger().getEffectiveLevel() > logging.DEBUG:
        logging.getLogger("pymavlink").setLevel(logging.WARNING)  # its signing code logs every new stream at INFO
    try:
        cfg = build_config(args)
    except (ConfigError, ValueError) as exc:
        log.error("bad configuration: %s", exc)
        return 2
    try:
        return run_emulator(cfg)
    except (OSError, ValueError) as exc:  # socket in use, unreadable or malformed signing key
        log.error("cannot start: %s", exc)
        return 1


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m plant_emulator.cli``), same options as ``blimp emulator``."""
    parser = argparse.ArgumentParser(prog="blimp")
    parser.add_argument("-v", "--verbose", action="count", default=0)
    sub = parser.add_subparsers(dest="command", required=True)
    add_parser(sub)
    args = parser.parse_args(["emulator", *(sys.argv[1:] if argv is None else argv)])
    level = logging.INFO - 10 * (args.verbose + args.sub_verbose)
    logging.basicConfig(level=max(level, logging.DEBUG), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return run(args)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
