"""Opening a zenoh session the one way every process of this project does it.

Multicast scouting is always off: peers find each other only through the endpoints given (a router
at ``tcp/HOST:7447``, or the embedded router, a session opened with ``mode="router"``), so tests and
separate vehicles on one LAN never discover each other by accident. ``zenoh`` is imported only when
a session is opened, so importing this module costs nothing.

Security (TLS, user/password, access control; docs/security.md): every process takes
``--zenoh-config FILE``, a zenoh JSON5 configuration file that is the base of its session config; the
mode, endpoints and scouting set here from the command line are written on top of it. Without a file
the config is exactly what it was before (zenoh defaults plus those keys).
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

MODES = ("peer", "client", "router")

CONFIG_FILE_HELP = ("zenoh JSON5 config file merged under the mode and endpoint options: TLS, user/password, "
                    "access control (see config/zenoh/ and docs/security.md)")



def add_zenoh_arguments(parser: argparse.ArgumentParser, *, vehicle_id: bool = True,
                        vehicle_id_default: str | None = "blimp1", vehicle_id_help: str | None = None,
                        unset_defaults: bool = False, mode: bool = True, modes: tuple[str, ...] = ("peer", "client"),
                        mode_default: str | None = "peer", legacy_aliases: bool = False) -> None:
    """The zenoh options every process shares: ``--vehicle-id``, ``--connect``, ``--listen``, ``--mode``,
    ``--zenoh-config``; one spelling, one help text.

    ``vehicle_id_default`` None with ``vehicle_id`` True: ``--vehicle-id`` is required unless
    ``unset_defaults``. ``unset_defaults``: ``--vehicle-id``, ``--connect`` and ``--listen`` default to None so
    a config file's values apply when they are not given (``blimp gcs --config``). ``modes``/``mode_default``:
    the ``--mode`` choices and default (None: the config file's). ``legacy_aliases``: also accept the old
    ``--zenoh-connect``, ``--zenoh-listen`` and ``--zenoh-mode`` spellings (hidden from the help).
    """
    if vehicle_id:
        required = vehicle_id_default is None and not unset_defaults
        default = None if unset_defaults else vehicle_id_default
        text = vehicle_id_help or "zenoh key space blimp/ID/... (default blimp1)"
        parser.add_argument("--vehicle-id", default=default, required=required, metavar="ID", help=text)
    lists: dict[str, Any] = {"default": None} if unset_defaults else {"default": []}
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", **lists,
                        help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447, a router started by "
                        "'blimp router' (repeatable)")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT", **lists,
                        help="zenoh endpoint to listen on (repeatable)")
    if mode:
        parser.add_argument("--mode", choices=modes, default=mode_default,
                            help=f"zenoh session mode (default {mode_default or 'peer'})")
    if legacy_aliases:
        hidden: dict[str, Any] = {"default": argparse.SUPPRESS, "help": argparse.SUPPRESS}
        parser.add_argument("--zenoh-connect", dest="connect", action="append", metavar="ENDPOINT", **hidden)
        parser.add_argument("--zenoh-listen", dest="listen", action="append", metavar="ENDPOINT", **hidden)
        if mode:
            parser.add_argument("--zenoh-mode", dest="mode", choices=modes, **hidden)
    parser.add_argument("--zenoh-config", metavar="FILE", help=CONFIG_FILE_HELP)


REPLAY_ATTACHMENT = b"replay=1"
"""Zenoh attachment of every sample a replay publishes (``bridge.replay``). A bridge must never forward
a sample carrying it to a real vehicle; the recorder marks such samples' channels ``replay=1``."""


CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}
"""How often a session retries a lost connect endpoint (a restarted router): after 0.1 s, then at most 0.5 s apart."""


def in_order(callback: Any) -> Any:
    """``callback`` as a subscriber handler run on zenoh's receiving thread, so that the samples of all the
    subscribers it is given to reach it in the order they arrived.

    zenoh-python runs a plain callable in a thread of its own per subscriber (``indirect=True``): samples one
    session published in order on two topics then reach their two callbacks in either order (522 swaps in
    20000 alternating puts here). The ground station's tick relies on the bridge's order (its vehicle status
    before the IMU sample that ends the period) and the bridge on the station's (an arm order before that
    tick's force setpoint); a swap moved the arming by a period at random (issue 15). Only for a callback
    that just queues the sample: it holds up zenoh's receiving thread while it runs.
    """
    import zenoh

    return zenoh.handlers.Callback(callback, indirect=False)


def is_replay(attachment: bytes | None) -> bool:
    """True when a sample's attachment marks it as replayed (``replay=1`` among ``;``/``&`` separated items)."""
    if not attachment:
        return False
    if attachment == REPLAY_ATTACHMENT:
        return True
    return REPLAY_ATTACHMENT in attachment.replace(b"&", b";").split(b";")


def session_config(mode: str = "peer", connect: Iterable[str] = (), listen: Iterable[str] = (),
                   config_file: str | os.PathLike[str] | None = None) -> Any:
    """A ``zenoh.Config`` for ``mode`` with these connect/listen endpoints and multicast scouting off.

    ``config_file``: a zenoh JSON5 config (TLS certificates, ``transport/auth/usrpwd`` credentials,
    ``access_control``...) loaded first; ``mode``, scouting and the endpoints given here override it.
    Endpoints not given here are left as the file sets them. A file whose ``mode`` differs from ``mode``
    is refused (ValueError): a secure deployment runs its processes as clients of the router, and a
    process silently run as a peer could connect to other peers around the router's access control.
    """
    import zenoh

    if mode not in MODES:
        raise ValueError(f"zenoh mode {mode!r} is not one of {', '.join(MODES)}")
    if config_file is None:
        conf = zenoh.Config()
    else:
        conf = load_config_file(config_file)
        file_mode = json.loads(conf.get_json("mode"))
        if file_mode is not None and file_mode != mode:
            raise ValueError(f"zenoh config {config_file}: sets mode {file_mode!r} but this process runs in zenoh mode "
                             f"{mode!r}; pass the matching mode option (e.g. --mode {file_mode})")
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    connect, listen = list(connect), list(listen)
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    return conf


def load_config_file(path: str | os.PathLike[str]) -> Any:
    """A ``zenoh.Config`` read from a JSON5 (``.json5``/``.json``) or YAML file; ValueError naming the file."""
    import zenoh

    file = Path(path)
    if not file.is_file():
        raise ValueError(f"zenoh config {file}: no such file")
    try:
        return zenoh.Config.from_file(str(file))
    except Exception as exc:  # zenoh.ZError: syntax, unknown key, wrong type
        raise ValueError(f"zenoh config {file}: {exc}") from None


def configured_listen(path: str | os.PathLike[str]) -> list[str]:
    """The ``listen/endpoints`` list a config file sets ([] when it sets none or a per-mode table)."""
    endpoints = json.loads(load_config_file(path).get_json("listen/endpoints"))
    return [str(e) for e in endpoints] if isinstance(endpoints, list) else []


class ZenohConnectError(ConnectionError):
    """A zenoh session that could not reach any of its connect endpoints (no router there)."""


START_ROUTER_HINT = ("start one with 'blimp router' (listens on tcp/127.0.0.1:7447; --listen ENDPOINT for another), "
                     "or run the whole stack with 'blimp demo'")


def open_session(mode: str = "peer", connect: Iterable[str] = (), listen: Iterable[str] = (),
                 config_file: str | os.PathLike[str] | None = None) -> Any:
    """Open a ``zenoh.Session`` (see :func:`session_config`); the caller closes it.

    Raises :class:`ZenohConnectError` naming the endpoints tried, and how to start a router, when zenoh
    cannot connect (a client whose router is not running; a peer keeps retrying instead).
    """
    import zenoh

    connect = list(connect)
    conf = session_config(mode, connect, listen, config_file)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        if "connect" not in str(exc).lower():  # e.g. a listen endpoint in use: zenoh's own message says it
            raise
        tried = ", ".join(connect) if connect else f"the connect endpoints of {config_file or 'the zenoh defaults'}"
        detail = str(exc).split(" at ")[0].strip()
        raise ZenohConnectError(f"cannot open a zenoh session in {mode} mode: no zenoh router answered at {tried} "
                                f"({detail}); {START_ROUTER_HINT}") from None
