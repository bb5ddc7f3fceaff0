"""The live Foxglove WebSocket endpoint for one vehicle (during a flight and a replay).

A small zenoh client on ``blimp/<vehicle_id>/**``: each wire sample goes through
:class:`gcs.foxglove_view.FoxgloveView` (the same translator the recorder writes into the flight log) and
what it makes is logged on Foxglove SDK channels served by ``foxglove.start_server`` (Foxglove's
WebSocket protocol, subprotocol ``foxglove.sdk.v1``). It publishes nothing on zenoh. Because ``blimp
replay`` publishes a log back onto the same keys, the same endpoint shows a replay (replayed samples are
drawn like live ones). Every channel is advertised at start, so a client sees the whole list before the
first sample arrives. The zenoh callback only queues samples; one thread translates and logs.

Binds to 127.0.0.1 by default (the endpoint has no authentication, like the dashboard); another host
needs ``--allow-remote``. A port already in use is a one-line error (exit 2).

Open it in Foxglove: "Open connection" -> "Foxglove WebSocket" -> ``ws://127.0.0.1:8765``, then import the
layout ``config/foxglove/blimp_layout.json`` (docs/foxglove.md).
"""

from __future__ import annotations

import collections
import logging
import signal
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from blimp import wire
from blimp.config import ConfigError, load, read_table
from blimp.geofence import GeofenceConfig
from blimp.vehicle import load_vehicle
from blimp.zenoh_session import open_session
from gcs.foxglove_view import FoxgloveView, ViewChannel, ViewMessage

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765
"""Foxglove's default WebSocket port."""


class PortInUseError(RuntimeError):
    """The endpoint's port is taken; the text names it and what to do."""


# ----------------------------------------------------------------------------------------------
# the view from files (shared with ``blimp log record``)


def gcs_geofence(path: str | Path | None) -> GeofenceConfig:
    """``[gcs.supervisor.geofence]`` of a gcs TOML file (its defaults when absent or no file)."""
    if path is None:
        return GeofenceConfig()
    data, _ = read_table(path, "gcs", "gcs config")
    table = data.get("supervisor", {}).get("geofence")
    if table is None:
        return GeofenceConfig()
    fence = load(GeofenceConfig, table, "gcs.supervisor.geofence")
    try:
        fence.validate()
    except ValueError as exc:
        raise ConfigError(f"gcs config {path}: gcs.supervisor.geofence: {exc}") from None
    return fence


def make_view(vehicle_id: str, vehicle_file: str | None = None, gcs_config: str | None = None) -> FoxgloveView:
    """The view of ``vehicle_id`` drawn from the vehicle description (``--vehicle``; default the repository's)
    with the geofence of ``--gcs-config`` (default the ground station's defaults)."""
    return FoxgloveView(vehicle_id, load_vehicle(vehicle_file), geofence=gcs_geofence(gcs_config))


# ----------------------------------------------------------------------------------------------
# the endpoint


@dataclass
class Endpoint:
    """A running Foxglove WebSocket server, its SDK context and one SDK channel per view channel (by topic).
    Keep it referenced while serving: channels of a context that is garbage-collected are closed."""

    server: Any
    context: Any
    channels: dict[str, Any]

    @property
    def port(self) -> int:
        return int(self.server.port)

    def log(self, m: ViewMessage) -> None:
        self.channels[m.channel.topic].log(m.data, log_time=m.log_time_ns)

    def stop(self) -> None:
        self.server.stop()
        for ch in self.channels.values():
            ch.close()


def start_endpoint(channels: Iterable[ViewChannel], host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                   name: str = "blimp") -> Endpoint:
    """A Foxglove WebSocket server (own SDK context) and one SDK channel per view channel, advertised at once.
    Raises :class:`PortInUseError` when ``host:port`` is taken."""
    import foxglove

    ctx = foxglove.Context()
    try:
        server = foxglove.start_server(name=name, host=host, port=port, context=ctx)
    except RuntimeError as exc:
        if "in use" in str(exc).lower():
            raise PortInUseError(f"port {port} on {host} is already in use (another 'blimp foxglove' or Foxglove "
                                 f"bridge?); choose another with --port") from None
        raise
    sdk: dict[str, Any] = {}
    for c in channels:
        schema = foxglove.Schema(name=c.schema_name, encoding=c.schema_encoding, data=c.schema_data)
        sdk[c.topic] = foxglove.Channel(c.topic, schema=schema, message_encoding=c.message_encoding, context=ctx)
    return Endpoint(server, ctx, sdk)


@dataclass
class EndpointStats:
    samples: int = 0
    """Zenoh samples received."""
    messages: int = 0
    """Foxglove messages logged."""
    errors: int = 0
    """Samples the view failed on (logged once, then counted)."""


def run_endpoint(view: FoxgloveView, *, host: str = "127.0.0.1", port: int = DEFAULT_PORT, mode: str = "peer",
                 connect: Iterable[str] = (), listen: Iterable[str] = (), zenoh_config: str | None = None,
                 duration_s: float | None = None, stop: threading.Event | None = None,
                 status_period_s: float = 5.0) -> EndpointStats:
    """Serve ``view`` of ``blimp/<vehicle>/**`` on ``ws://host:port`` until the duration, SIGINT/SIGTERM or
    ``stop``. Stamps are the arrival time (wall clock, ns since the UNIX epoch), as the recorder's log time."""
    stop = stop or threading.Event()
    queue: collections.deque[tuple[str, bytes, int]] = collections.deque()
    stats = EndpointStats()

    def on_sample(sample: Any) -> None:
        key = str(sample.key_expr)
        if view.wants(key):
            queue.append((key, sample.payload.to_bytes(), time.time_ns()))
        stats.samples += 1

    endpoint = start_endpoint(view.channels.values(), host, port)  # a taken port raises before any handler
    old: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        def on_signal(signum: int, frame: FrameType | None) -> None:
            stop.set()

        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    session = None
    try:
        session = open_session(mode, connect, listen, zenoh_config)
        sub = session.declare_subscriber(wire.key(view.vehicle_id, "**"), on_sample)
        log.info("foxglove endpoint ready: ws://%s:%d (subprotocol foxglove.sdk.v1), %d channels of %s",
                 host, endpoint.port, len(endpoint.channels), wire.key(view.vehicle_id, "**"))
        t0 = time.monotonic()
        next_status = t0 + status_period_s
        while not stop.is_set() and (duration_s is None or time.monotonic() - t0 < duration_s):
            while queue:
                key, payload, t_ns = queue.popleft()
                try:
                    out: list[ViewMessage] = view.feed_payload(key, payload, t_ns)
                except Exception:
                    stats.errors += 1
                    if stats.errors == 1:
                        log.exception("Foxglove view failed on a sample of %s (further failures only counted)", key)
                    continue
                for m in out:
                    endpoint.log(m)
                stats.messages += len(out)
            now = time.monotonic()
            if status_period_s > 0 and now >= next_status:
                next_status = now + status_period_s
                log.info("foxglove: samples=%d messages=%d", stats.samples, stats.messages)
            stop.wait(0.005)
        sub.undeclare()
    finally:
        if session is not None:
            session.close()
        endpoint.stop()
        for s, h in old.items():
            signal.signal(s, h)
    log.info("foxglove endpoint stopped: samples=%d messages=%d errors=%d", stats.samples, stats.messages,
             stats.errors)
    return stats
