"""The ``blimp`` command: one subcommand per process or tool, on top of every room and imported by none.

Each room registers its own subcommand (``add_parser(subparsers)`` plus ``run(args) -> int``), so
this module only wires them together and imports nothing heavy until a subcommand runs. A command line
that names its subcommand loads only that room's module: ``blimp router`` must not pay for the lab's
numba, scipy and friends (every process used to import every room to build the parser: 250 MB each).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from pathlib import Path

# subcommand name -> module providing add_parser(subparsers) and run(args)
SUBCOMMANDS = {
    "demo": "stack.demo",
    "web": "web.cli",
    "gcs": "gcs.cli",
    "emulator": "plant_emulator.cli",
    "bridge": "bridge.cli",
    "router": "blimp.router_cli",
    "log": "gcs.log_cli",
    "replay": "bridge.replay_cli",
    "foxglove": "gcs.foxglove_cli",
    "scenario": "studies.scenario_cli",
    "tune": "studies.tune_cli",
    "campaign": "studies.campaign.cli",
    "bench": "studies.bench",
    "link-check": "bridge.link_check",
    "conformance": "bridge.conformance",
    "health": "blimp.health_cli",
    "warm": "stack.warm",
    "hover": "bridge.link_check",  # deprecated name of link-check, registered (hidden) by the same module
}

GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("fly", ("demo", "web", "gcs")),
    ("vehicle links", ("emulator", "bridge", "router")),
    ("logs", ("log", "replay", "foxglove")),
    ("lab", ("scenario", "campaign", "tune", "bench")),
    ("checks", ("link-check", "conformance", "health", "warm")),
)
"""How ``blimp --help`` lists the subcommands; a subcommand in no group is not listed (``hover``)."""

DESCRIPTION = """\
Hardware-in-the-loop ground station and plant emulator for a robotic blimp.

Start here: 'blimp demo' runs the whole stack (router, emulator, bridge, gcs, recorder, web UI) against the
emulator and opens the operator's dashboard on http://127.0.0.1:8080. 'blimp SUBCOMMAND --help' tells the
details of each process."""

GRAMMAR = """\
every process speaks the same options:
  --connect/--listen ENDPOINT, --mode, --zenoh-config FILE   zenoh (a router: 'blimp router', or zenohd)
  --vehicle-id ID      key space blimp/ID/... (default blimp1)
  --mavlink URL        the vehicle's MAVLink 2 link (emulator, bridge, link-check)
  --duration S         stop after S seconds of the process's own clock: wall seconds in real time,
                       simulated seconds on a simulated clock (emulator --clock lockstep, gcs --clock sim)"""


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"blimp {version('blimp-gcs')}"
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "blimp (blimp-gcs, version unknown: not installed)"


def _grouped(helps: dict[str, str]) -> str:
    width = max(len(n) for _, names in GROUPS for n in names) + 2
    lines = ["subcommands:"]
    for title, names in GROUPS:
        lines.append(f"  {title}:")
        lines += [f"    {name:<{width}}{helps.get(name, '')}" for name in names if name in helps]
    return "\n".join(lines)


def _named_command(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names (the first word that is not an option: the global options take no
    value), or None (``blimp``, ``blimp --help``, a misspelt name: the full parser answers those)."""
    for word in argv:
        if word == "--":
            return None
        if not word.startswith("-"):
            return word if word in SUBCOMMANDS else None
    return None


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``blimp`` parser; with ``only`` (a subcommand name) it loads only that subcommand's module."""
    parser = argparse.ArgumentParser(prog="blimp", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    parser.add_argument("--version", action="version", version=_version())
    subparsers = parser.add_subparsers(dest="command", metavar="SUBCOMMAND", title="subcommand")
    loaded: set[str] = set()
    table = SUBCOMMANDS if only is None else {only: SUBCOMMANDS[only]}
    for name, module_name in table.items():
        if module_name in loaded:
            continue
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:  # one broken room must not take the other commands down
            broken = subparsers.add_parser(name, help=f"(unavailable: {exc})")
            broken.set_defaults(broken_import=f"{module_name}: {exc}")
            continue
        module.add_parser(subparsers)
        loaded.add(module_name)
    # the grouped listing replaces argparse's flat one
    helps = {str(a.dest): str(a.help or "") for a in subparsers._choices_actions}
    subparsers._choices_actions.clear()
    subparsers.help = "one of the subcommands below"
    parser.epilog = f"{_grouped(helps)}\n\n{GRAMMAR}"
    return parser


KERNEL_COMMANDS = frozenset({"demo", "emulator", "gcs", "scenario", "campaign", "tune", "bench", "warm"})
"""Subcommands whose processes run the numba-compiled kernels (``@njit(cache=True)``)."""
_KERNEL_SOURCES = ("blimp/model.py", "plant_emulator/sensors.py", "gcs/estimator.py", "controllers/pid.py")


def compiled_kernels_cached() -> bool:
    """Whether numba's on-disk cache holds entries for the kernels' source files (a file check only: no numba
    import). Its index files are ``<stem>.<function>-<line>.pyXY.nbi`` in the source's ``__pycache__``, or
    under ``NUMBA_CACHE_DIR`` when that is set."""
    root = Path(__file__).resolve().parents[1]
    cache_dir = os.environ.get("NUMBA_CACHE_DIR")
    for src in _KERNEL_SOURCES:
        path = root / src
        where = path.parent / "__pycache__" if not cache_dir else Path(cache_dir)
        if not where.is_dir() or not any(where.rglob(f"{path.stem}.*.nbi")):
            return False
    return True


def main(argv: list[str] | None = None) -> int:
    # Small matrices everywhere (12-state models): BLAS threads only add latency on a few cores (the MPC's design
    # at a station's start took 2.5 s with OpenBLAS's threads, 1.0 s without). ./run and the image set it too;
    # here, before any subcommand loads numpy, for 'blimp' run directly and every process it starts.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser(only=_named_command(sys.argv[1:] if argv is None else argv))
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    if getattr(args, "broken_import", None):
        parser.error(f"subcommand {args.command!r} cannot load: {args.broken_import}")
    level = logging.WARNING - 10 * (args.verbose + getattr(args, "sub_verbose", 0) + 1)
    logging.basicConfig(level=max(level, logging.DEBUG), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    module_name = SUBCOMMANDS[args.command]
    if args.command in KERNEL_COMMANDS and not compiled_kernels_cached():
        sys.stderr.write(f"blimp {args.command}: compiling the numba kernels on this first run (a minute or two; "
                         f"later runs load them from the cache; 'blimp warm' does it ahead)\n")
    if args.command == "replay" and getattr(args, "resim", False):
        module_name = "gcs.resim_cli"  # the replay grammar, flown by the ground station offline
    module = importlib.import_module(module_name)
    from blimp.zenoh_session import ZenohConnectError

    try:
        profile_dir = os.environ.get("BLIMP_PROFILE_DIR")
        if profile_dir:  # a cProfile of this process, written when run returns (bench soak --profile)
            import cProfile

            with cProfile.Profile() as prof:
                try:
                    return int(module.run(args) or 0)
                finally:
                    Path(profile_dir).mkdir(parents=True, exist_ok=True)
                    prof.dump_stats(Path(profile_dir) / f"{args.command}-{os.getpid()}.prof")
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except ZenohConnectError as exc:  # no router at --connect: say which endpoint, and how to start one
        sys.stderr.write(f"blimp {args.command}: {exc}\n")
        return 1


if __name__ == "__main__":
    sys.exit(main())
