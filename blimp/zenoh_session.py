"""Opening a zenoh session the one way every process of this project does it.

Multicast scouting is always off: peers find each other only through the endpoints given (a router
at ``tcp/HOST:7447``, or the embedded router, a session opened with ``mode="router"``), so tests and
separate vehicles on one LAN never discover each other by accident. ``zenoh`` is imported only when
a session is opened, so importing this module costs nothing.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from typing import Any

MODES = ("peer", "client", "router")

REPLAY_ATTACHMENT = b"replay=1"
"""Zenoh attachment of every sample a replay publishes (``bridge.replay``). A bridge must never forward
a sample carrying it to a real vehicle; the recorder marks such samples' channels ``replay=1``."""


CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}
"""How often a session retries a lost connect endpoint (a restarted router): after 0.1 s, then at most 0.5 s apart."""


def is_replay(attachment: bytes | None) -> bool:
    """True when a sample's attachment marks it as replayed (``replay=1`` among ``;``/``&`` separated items)."""
    if not attachment:
        return False
    if attachment == REPLAY_ATTACHMENT:
        return True
    return REPLAY_ATTACHMENT in attachment.replace(b"&", b";").split(b";")


def session_config(mode: str = "peer", connect: Iterable[str] = (), listen: Iterable[str] = ()) -> Any:
    """A ``zenoh.Config`` for ``mode`` with these connect/listen endpoints and multicast scouting off."""
    import zenoh

    if mode not in MODES:
        raise ValueError(f"zenoh mode {mode!r} is not one of {', '.join(MODES)}")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    connect, listen = list(connect), list(listen)
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        # zenoh's default retry backs off 1 s, 2 s, 4 s: after a router restart a client would wait up to 4 s
        # to reconnect. Retry every 0.1-0.5 s instead, so a restarted router has everyone back within 2 s.
        conf.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    return conf


def open_session(mode: str = "peer", connect: Iterable[str] = (), listen: Iterable[str] = ()) -> Any:
    """Open a ``zenoh.Session`` (see :func:`session_config`); the caller closes it."""
    import zenoh

    return zenoh.open(session_config(mode, connect, listen))
