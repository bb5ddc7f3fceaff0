"""``blimp router``: an embedded zenoh router for machines without ``zenohd``.

A zenoh session opened in router mode routes for every client and peer that connects to its
listen endpoints, which is all a single-vehicle lab (or a CI run) needs. Point processes at it with
``--connect tcp/127.0.0.1:7447``; with ``zenohd`` installed, run that instead and change nothing else.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from types import FrameType

from blimp.zenoh_session import CONFIG_FILE_HELP

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("router", help="embedded zenoh router (stands in for zenohd)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"zenoh endpoint to listen on (repeatable; default {DEFAULT_LISTEN})")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to join (repeatable)")
    p.add_argument("--zenoh-config", metavar="FILE", help=CONFIG_FILE_HELP + "; without --listen, its listen/endpoints")


def run(args: argparse.Namespace) -> int:
    from blimp.zenoh_session import configured_listen, open_session

    listen = args.listen or [DEFAULT_LISTEN]
    if args.zenoh_config and not args.listen:
        try:  # the file's own endpoints; never zenoh's default (every interface)
            listen = configured_listen(args.zenoh_config)
        except ValueError as exc:
            log.error("%s", exc)
            return 2
        if not listen:
            log.error("zenoh config %s sets no listen/endpoints list: pass --listen", args.zenoh_config)
            return 2
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_signal)
    try:
        session = open_session("router", connect=args.connect, listen=listen, config_file=args.zenoh_config)
    except ValueError as exc:  # unreadable config file, wrong mode in it
        log.error("%s", exc)
        return 2
    try:
        print(f"zenoh router listening on {', '.join(listen)}", flush=True)  # noqa: T201 - readiness line
        stop.wait()
    finally:
        session.close()
    log.info("router stopped")
    return 0
