"""``blimp replay LOG.mcap``: play a recorded flight back into zenoh (see ``bridge.replay``)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from blimp.zenoh_session import add_zenoh_arguments

DESCRIPTION = """\
Publish every message of an MCAP log (as written by 'blimp log record') on the zenoh key it was
recorded from, byte for byte, paced by the recorded log times (1x by default, --speed N, or --max for
as fast as possible). Every sample carries the zenoh attachment b"replay=1": a bridge never forwards
a replayed sample to a real vehicle, and the recorder files replayed samples on replay=1 channels.

On an interactive terminal, type a command and Enter: pause, resume, seek S (seconds from the start),
speed N, max, quit. A progress line is logged every second."""

EPILOG = """\
examples:
  blimp replay flight.mcap --connect tcp/127.0.0.1:7447
  blimp replay flight.mcap --speed 10 --start 30
  blimp replay flight.mcap --max --connect tcp/127.0.0.1:7447"""


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "replay", help="play an MCAP log back into zenoh (recorded bytes, recorded keys, marked as replay)",
        description=DESCRIPTION, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", metavar="LOG.mcap", help="MCAP file to play (a truncated one: 'blimp log salvage' it first)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, metavar="N", help="N times real time (default 1)")
    pace.add_argument("--max", action="store_true", help="as fast as possible")
    p.add_argument("--start", type=float, default=0.0, metavar="S", help="start S seconds after the first message")
    p.add_argument("--loop", action="store_true", help="start again from --start at the end")
    add_zenoh_arguments(p, vehicle_id=False)
    p.add_argument("--wait-subscribers", type=float, default=1.0, metavar="S",
                   help="wait up to S seconds for subscribers on every key before the first message (default 1)")
    rs = p.add_argument_group("re-simulation (offline: publishes nothing)")
    rs.add_argument("--resim", action="store_true",
                    help="run the logged sensor and operator stream through --controller instead of replaying, and "
                    "write the commands it would have sent beside the recorded ones (gcs.resim; run by gcs.resim_cli)")
    rs.add_argument("--controller", default=None, metavar="NAME", help="controller of the re-simulation (pid, smc, "
                    "mpc, tvmpc)")
    rs.add_argument("--out", default=None, metavar="OUT.mcap",
                    help="re-simulated log (default: LOG-resim-NAME.mcap beside LOG)")
    rs.add_argument("--config", default=None, metavar="FILE", help="gcs TOML config of the re-simulated station")
    return p


def run(args: argparse.Namespace) -> int:
    from bridge.replay import LogReadError, run_replay, stdin_controls

    if args.resim:  # the ``blimp`` command hands --resim to gcs.resim_cli before this
        sys.stderr.write("blimp replay: --resim runs the ground station; use 'blimp replay LOG --resim ...'\n")
        return 2

    speed = 0.0 if args.max else args.speed
    if speed < 0 or speed != speed or speed == float("inf"):
        sys.stderr.write(f"blimp replay: --speed must be a finite number > 0, got {args.speed}\n")
        return 2
    if args.max is False and speed == 0:
        sys.stderr.write("blimp replay: --speed 0 is not a speed; use --max for as fast as possible\n")
        return 2
    try:
        stats = run_replay(args.log, speed=speed, mode=args.mode, connect=args.connect, listen=args.listen,
                           start_s=args.start, loop=args.loop, wait_subscribers_s=args.wait_subscribers,
                           controls=stdin_controls(), zenoh_config=args.zenoh_config)
    except LogReadError as exc:
        sys.stderr.write(f"blimp replay: {exc}\n")
        return 2
    sys.stdout.write(f"replayed {stats.sent} messages on {stats.keys} keys in {stats.wall_s:.3f} s "
                     f"({stats.rate_msg_s:.0f} msg/s, {stats.span_s:.3f} s of log)\n")
    return 0 if stats.publish_errors == 0 else 1
