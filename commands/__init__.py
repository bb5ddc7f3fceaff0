"""The ``blimp`` command: one subcommand per process or tool, on top of every room and imported by none.

Each room registers its own subcommand (``add_parser(subparsers)`` plus ``run(args) -> int``), so
this module only wires them together and imports nothing heavy until a subcommand runs.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

# subcommand name -> module providing add_parser(subparsers) and run(args)
SUBCOMMANDS = {
    "emulator": "plant_emulator.cli",
    "hover": "gcs.scripted_hover",
    "demo": "stack.demo",
    "bench": "studies.bench",
    "scenario": "studies.scenario_cli",
    "tune": "studies.tune_cli",
    "log": "gcs.log_cli",
    "replay": "bridge.replay_cli",
    "bridge": "bridge.cli",
    "gcs": "gcs.cli",
    "web": "web.cli",
    "router": "blimp.router_cli",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="blimp",
        description="Hardware-in-the-loop ground station and plant emulator for a robotic blimp. "
        "Run 'blimp SUBCOMMAND --help' for the details of each process.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    subparsers = parser.add_subparsers(dest="command", metavar="SUBCOMMAND")
    for name, module_name in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:  # one broken room must not take the other commands down
            broken = subparsers.add_parser(name, help=f"(unavailable: {exc})")
            broken.set_defaults(broken_import=f"{module_name}: {exc}")
            continue
        module.add_parser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    if getattr(args, "broken_import", None):
        parser.error(f"subcommand {args.command!r} cannot load: {args.broken_import}")
    level = logging.WARNING - 10 * (args.verbose + getattr(args, "sub_verbose", 0) + 1)
    logging.basicConfig(level=max(level, logging.DEBUG), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    module_name = SUBCOMMANDS[args.command]
    if args.command == "replay" and getattr(args, "resim", False):
        module_name = "gcs.resim_cli"  # the replay grammar, flown by the ground station offline
    module = importlib.import_module(module_name)
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
