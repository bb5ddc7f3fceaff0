"""A minimal client of Foxglove's WebSocket protocol (subprotocol ``foxglove.sdk.v1``), as Foxglove's app speaks it.

Text frames ``serverInfo`` and ``advertise`` (channels: id, topic, encoding, schemaName, schema base64 for
binary schemas), ``subscribe`` from the client, then binary message frames: opcode 1, subscription id
(u32 LE), log time (u64 LE, ns), payload. Messages are decoded without the SDK (tests/foxglove_decode.py).
"""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import websockets
from foxglove_decode import decode
from websockets.typing import Subprotocol

SUBPROTOCOL = "foxglove.sdk.v1"


@dataclass
class Session:
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Advertised channels by topic."""
    messages: list[tuple[str, int, dict[str, Any]]] = field(default_factory=list)
    """(topic, log time ns, decoded message) of every message frame received."""
    wall_ns: list[int] = field(default_factory=list)
    """The client's wall clock when each message arrived."""


def _schema_bytes(channel: dict[str, Any]) -> bytes:
    text = channel.get("schema", "")
    return base64.b64decode(text) if channel.get("schemaEncoding") == "protobuf" else text.encode()


async def _watch(url: str, topics: list[str], done: Callable[[Session], bool], timeout_s: float,
                 expect_topics: set[str]) -> Session:
    s = Session()
    deadline = time.monotonic() + timeout_s
    async with websockets.connect(url, subprotocols=[Subprotocol(SUBPROTOCOL)], max_size=None, open_timeout=10) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        s.server_info = json.loads(await asyncio.wait_for(ws.recv(), 10))
        assert s.server_info["op"] == "serverInfo", s.server_info
        while not expect_topics <= set(s.channels):
            frame = await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic()))
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "advertise":
                    s.channels.update({c["topic"]: c for c in msg["channels"]})
        subs = {i + 1: s.channels[t] for i, t in enumerate(topics)}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": c["id"]}
                                                                       for i, c in subs.items()]}))
        while not done(s):
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                frame = await asyncio.wait_for(ws.recv(), left)
            except TimeoutError:
                break
            if isinstance(frame, bytes) and frame[0] == 1:
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                c = subs[sub_id]
                body = decode(c["schemaName"], c["schemaEncoding"], _schema_bytes(c), c["encoding"], frame[13:])
                s.messages.append((c["topic"], log_time, body))
                s.wall_ns.append(time.time_ns())
    return s


def watch(url: str, topics: list[str], done: Callable[[Session], bool], timeout_s: float,
          expect_topics: set[str] | None = None) -> Session:
    """Connect, wait for ``expect_topics`` (default ``topics``) to be advertised, subscribe to ``topics`` and
    collect decoded messages until ``done(session)`` or ``timeout_s``."""
    return asyncio.run(_watch(url, topics, done, timeout_s, set(topics) if expect_topics is None else expect_topics))
