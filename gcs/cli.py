"""``blimp gcs``: the ground station (estimator, guidance, controllers, supervisor) on zenoh."""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Any

from blimp.cli_grammar import add_duration_argument
from blimp.zenoh_session import add_zenoh_arguments

DESCRIPTION = """\
Run the ground station: VICON markers (sensor/vicon) -> pose and wind estimate -> guidance toward the
operator's targets (operator/targets) -> the selected controller at a fixed rate -> force commands
(gcs/force_cmd) for the bridge, under a supervisor (arming from the control-lock holder, hold on a stale
estimate, failsafe, e-stop, geofence; operator/command). Publishes gcs/estimate, gcs/reference,
gcs/status (10 Hz and on every transition), gcs/vehicle_cmd (and, with [gcs] foxglove = true, the old
Foxglove JSON topics under foxglove/; Foxglove's own channels come from 'blimp log record' and 'blimp foxglove').

Clocks: 'realtime' paces the loop with a monotonic timer; 'sim' steps when the sensor stamps cross each
control period (for the emulator's lockstep clock)."""

EPILOG = """\
examples:
  blimp gcs --connect tcp/127.0.0.1:7447 --mode client
  blimp gcs --config config/gcs.toml --controller mpc --rate-hz 20
  blimp gcs --clock sim --controllers pid,mpc --stats-out gcs-stats.json"""


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "gcs", help="the ground station loop (estimator, guidance, controllers, supervisor)", description=DESCRIPTION,
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", metavar="FILE", help="TOML file with a [gcs] table (see config/gcs.toml)")
    p.add_argument("--vehicle", metavar="FILE", help="vehicle description TOML (airframe, VICON markers; "
                   "default config/vehicle.toml, see blimp/vehicle.py)")
    p.add_argument("--controller", metavar="NAME", help="controller flown at start (pid, smc, mpc, tvmpc)")
    p.add_argument("--controllers", metavar="A,B", help="controllers to build (comma separated)")
    p.add_argument("--rate-hz", type=float, metavar="HZ", help="control rate, 1..50 Hz (default 10)")
    p.add_argument("--clock", choices=("realtime", "sim"), help="loop clock (default realtime)")
    p.add_argument("--repeatable", action="store_true",
                   help="clock sim: a lockstep run that repeats exactly (each tick waits for the bridge's IMU sample "
                   "ending its period; zero pacing setpoints while disarmed)")
    add_zenoh_arguments(p, unset_defaults=True)
    add_duration_argument(p)
    p.add_argument("--stats-out", metavar="FILE", help="write step times, transitions and arrivals (JSON) at exit")
    p.add_argument("-v", "--verbose", dest="sub_verbose", action="count", default=0, help="more log output")
    return p


def build_config(args: argparse.Namespace) -> Any:
    """The GcsConfig from ``--config`` with the command-line overrides (validated)."""
    from blimp.vehicle import load_vehicle
    from gcs.station import load_config

    over: dict[str, Any] = {"vehicle": load_vehicle(getattr(args, "vehicle", None))}
    if args.controller is not None:
        over["controller"] = args.controller
    if args.controllers is not None:
        over["controllers"] = tuple(n.strip() for n in args.controllers.split(",") if n.strip())
    if args.clock is not None:
        over["clock"] = args.clock
    if args.vehicle_id is not None:
        over["vehicle_id"] = args.vehicle_id
    cfg = load_config(args.config, **over)
    if "controllers" in over and cfg.controller not in cfg.controllers:
        from dataclasses import replace
        cfg = replace(cfg, controller=cfg.controllers[0])
    if args.rate_hz is not None:
        from dataclasses import replace

        from blimp.config import ConfigError
        try:
            cfg = replace(cfg, runner=replace(cfg.runner, rate_hz=args.rate_hz))
            cfg.runner.validate()
        except ValueError as exc:
            raise ConfigError(f"--rate-hz: {exc}") from None
    return cfg


def run(args: argparse.Namespace) -> int:
    from blimp import figure_cache
    from blimp.config import ConfigError
    from gcs.process import ProcessOptions, run_gcs

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    figure_cache.enable(figure_cache.default_dir())  # the airframe's trims solved once per machine, not per start
    try:
        cfg = build_config(args)
    except ConfigError as exc:
        sys.stderr.write(f"blimp gcs: {exc}\n")
        return 2
    opts = ProcessOptions(mode=args.mode, connect=tuple(args.connect or ()), listen=tuple(args.listen or ()),
                          duration_s=args.duration, stats_out=args.stats_out, zenoh_config=args.zenoh_config,
                          repeatable=bool(getattr(args, "repeatable", False)))
    return run_gcs(cfg, opts)
