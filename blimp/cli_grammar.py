"""The options every ``blimp`` subcommand spells the same way, with one help text each.

* ``--duration S``: :data:`DURATION_HELP` (:func:`add_duration_argument`).
* ``--mavlink URL``: the vehicle's MAVLink 2 link, on the emulator, the bridge and the link check
  (:func:`add_mavlink_argument`; ``--link`` stays a hidden alias).
* ``--forward URL`` (repeatable): the vehicle's MAVLink also to another ground station (QGroundControl,
  MAVProxy, MAVSDK), on the bridge and the demo (:func:`add_forward_argument`, :data:`FORWARD_HELP`).
* ``--vehicle-id``, ``--connect``, ``--listen``, ``--mode``, ``--zenoh-config``: the zenoh options,
  :func:`blimp.zenoh_session.add_zenoh_arguments`.
"""

from __future__ import annotations

import argparse
import math

DEFAULT_VEHICLE_ID = "blimp1"
"""The zenoh key space ``blimp/<vehicle id>/...`` of every process unless ``--vehicle-id`` says otherwise."""

DURATION_HELP = ("stop after S seconds of this process's own clock: wall-clock seconds in real time, simulated "
                 "seconds on a simulated clock (emulator --clock lockstep; gcs --clock sim, counted from its first "
                 "sensor sample)")
"""What ``--duration`` means, everywhere it is taken."""


def add_duration_argument(parser: argparse.ArgumentParser, *, until: str = "until Ctrl-C or SIGTERM",
                          default: float | None = None) -> None:
    """``--duration S`` (:data:`DURATION_HELP`); ``until`` says what the process does without it."""
    parser.add_argument("--duration", type=float, metavar="S", default=default,
                        help=f"{DURATION_HELP} (default: {until})")


def add_mavlink_argument(parser: argparse.ArgumentParser, *, default: str | None, help: str,
                         legacy: tuple[str, ...] = ()) -> None:
    """``--mavlink URL``, the vehicle link, under one name wherever a process opens one.

    ``legacy``: older spellings (``--link``) accepted with the same meaning and hidden from the help.
    """
    parser.add_argument("--mavlink", metavar="URL", default=default, help=help)
    for name in legacy:
        parser.add_argument(name, dest="mavlink", metavar="URL", default=argparse.SUPPRESS, help=argparse.SUPPRESS)


FORWARD_HELP = ("also give the vehicle's MAVLink to another ground station at URL (repeatable): udpout:HOST:PORT sends "
                "to one that listens (QGroundControl autoconnects to udpout:127.0.0.1:14550, as with PX4 SITL; "
                "MAVProxy --master=udpin:127.0.0.1:PORT), udpin:HOST:PORT waits for one to send first. It reads "
                "everything; arming, setpoints, parameter and mission writes stay with the station (refused), and "
                "with --signing-key its frames must be signed with that key")
"""What ``--forward`` means, everywhere it is taken."""


def add_forward_argument(parser: argparse.ArgumentParser) -> None:
    """``--forward URL``, repeatable (:data:`FORWARD_HELP`); the URLs land in ``args.forward`` (a list, empty)."""
    parser.add_argument("--forward", action="append", default=[], metavar="URL", help=FORWARD_HELP)


def inf_if_none(duration_s: float | None) -> float:
    """``--duration`` as a number of seconds (infinite when not given)."""
    return math.inf if duration_s is None else duration_s
