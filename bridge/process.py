"""The bridge process: the thin link + zenoh loop around :class:`bridge.mavlink_bridge.MavlinkBridge`.

One vehicle link (:mod:`blimp.links`; ``udpin:HOST:PORT``: bound there, answers whoever sent last, the
PX4-SITL layout where the vehicle sends to us; ``udpout:HOST:PORT``: sends to the vehicle, which listens;
``tcp:HOST:PORT`` / ``tcpin:HOST:PORT``: a TCP client / server, ``serial:DEVICE:BAUD``: a telemetry radio,
both framed into whole MAVLink frames and reconnected when the peer goes), one zenoh session with a
publisher per telemetry topic and subscribers on ``gcs/force_cmd`` and ``gcs/vehicle_cmd``. Zenoh callbacks
(zenoh's threads) only queue the sample and wake the loop through a socket pair; everything else runs on
the loop's thread: ``select`` on the link and the wake-up socket with a 20 ms deadline, then the
core's ``receive`` / ``handle_sample`` / ``poll``, whose output is sent and published. Optionally a
:class:`bridge.vicon.ViconSource` thread publishes VICON markers. Each ``--forward`` endpoint (other ground
stations beside the bridge, :mod:`bridge.forwarding`) is one more link in the same ``select``: it gets the
vehicle's frames, and what it sends goes through the core's ``receive_peer``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import select
import signal
import socket
import sys
import threading
import time
import typing
from collections import deque
from types import FrameType
from typing import Any

from blimp import wire
from blimp.links import Link, open_link, parse_link_url
from blimp.zenoh_session import in_order, open_session
from bridge.mavlink_bridge import BridgeSettings, MavlinkBridge, Output

log = logging.getLogger(__name__)

LOOP_PERIOD_S = 0.02
INBOX_LIMIT = 1024
"""Zenoh samples waiting for the loop; a flood beyond this drops the oldest (stale commands)."""
TELEMETRY_TOPICS = (*(t.TOPIC for t in typing.get_args(wire.SensorMessage)), wire.VehicleAttitude.TOPIC,
                    wire.VehicleStatus.TOPIC, wire.HomePosition.TOPIC)
"""Every topic the core publishes (a message on another topic would fail in :meth:`BridgeProcess.publish`):
every sensor of the wire contract (VICON markers too: ``--vicon``), attitude, status, home."""
COMMAND_TOPICS = (wire.ForceCommand.TOPIC, wire.VehicleCommand.TOPIC)


class BridgeProcess:
    """Wires the core, the UDP link and zenoh together; :meth:`run` is the loop."""

    def __init__(self, settings: BridgeSettings, link: Link | None, session: Any, vehicle_id: str,
                 status_period_s: float = 1.0, forward: list[Link] | None = None) -> None:
        self.forward = list(forward or [])
        self.core = MavlinkBridge(dataclasses.replace(settings, forward_peers=len(self.forward)))
        self.link = link
        self.session = session
        self.vehicle_id = vehicle_id
        self.status_period_s = status_period_s
        self._t0_ns = time.monotonic_ns()
        self._stop = False
        self._inbox: deque[tuple[str, bytes, bytes | None]] = deque(maxlen=INBOX_LIMIT)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._publishers = {t: session.declare_publisher(wire.key(vehicle_id, t)) for t in TELEMETRY_TOPICS}
        self._subscribers = []
        if link is not None:
            for topic in COMMAND_TOPICS:  # an arm order and a force setpoint in the station's order (in_order)
                self._subscribers.append(session.declare_subscriber(
                    wire.key(vehicle_id, topic), in_order(lambda sample, topic=topic: self._on_sample(topic, sample))))
        self.zenoh_errors = 0
        self.samples_in = 0
        self.vicon: Any = None
        """The :class:`bridge.vicon.ViconSource` publishing through this process, if any (for the status line)."""
        self._publish_lock = threading.Lock()

    def now_ns(self) -> int:
        """The bridge's clock: monotonic ns since the process started."""
        return time.monotonic_ns() - self._t0_ns

    def stamp_clock_ns(self) -> int:
        """The clock for stamps of sources without their own (VICON): the vehicle's when known."""
        now = self.now_ns()
        vclock = self.core.vehicle_clock_ns(now)
        return now if vclock is None else vclock

    def stop(self) -> None:
        """Ask the loop to end (safe from a signal handler)."""
        self._stop = True
        with contextlib.suppress(OSError):
            self._wake_w.send(b"\x00")

    def _on_sample(self, topic: str, sample: Any) -> None:  # zenoh's thread
        attachment = sample.attachment
        self._inbox.append((topic, sample.payload.to_bytes(), None if attachment is None else attachment.to_bytes()))
        with contextlib.suppress(OSError):
            self._wake_w.send(b"\x00")

    def publish(self, msg: Any) -> None:
        try:
            with self._publish_lock:
                self._publishers[msg.TOPIC].put(wire.encode(msg))
        except Exception as exc:  # zenoh trouble must not stop the vehicle link
            self.zenoh_errors += 1
            if self.zenoh_errors == 1:
                log.warning("zenoh publish failed: %s (further ones are only counted)", exc)

    def _apply(self, out: Output) -> None:
        if out.datagrams and self.link is not None:
            self.link.send(out.datagrams)
        if out.forward:
            for f in self.forward:
                f.send(out.forward)
        for peer, datagram in out.to_peers:
            self.forward[peer].send((datagram,))
        for m in out.messages:
            self.publish(m)

    def run(self) -> int:
        next_status = time.monotonic() + self.status_period_s
        while not self._stop:
            socks: list[Any] = [self._wake_r] + (self.link.selectables() if self.link is not None else [])
            for f in self.forward:
                socks += f.selectables()
            readable, _, _ = select.select(socks, [], [], LOOP_PERIOD_S)
            if self._wake_r in readable:
                with contextlib.suppress(BlockingIOError):
                    while self._wake_r.recv(4096):
                        pass
            if self.link is not None:
                for datagram in self.link.receive_all():
                    self._apply(self.core.receive(datagram, self.now_ns()))
            for peer, f in enumerate(self.forward):
                for datagram in f.receive_all():
                    self._apply(self.core.receive_peer(peer, datagram, self.now_ns()))
            while self._inbox:
                topic, payload, attachment = self._inbox.popleft()
                self.samples_in += 1
                self._apply(self.core.handle_sample(topic, payload, attachment, self.now_ns()))
            if self.link is not None:
                self._apply(self.core.poll(self.now_ns()))
            if time.monotonic() >= next_status:
                next_status += self.status_period_s
                self._status_line()
        self._status_line()
        return 0

    def _status_line(self) -> None:
        extra = f" zenoh_errors={self.zenoh_errors}" if self.zenoh_errors else ""
        if self.vicon is not None:
            extra += f" vicon_frames={self.vicon.frames}" + (f" vicon_errors={self.vicon.errors}"
                                                             if self.vicon.errors else "")
        if self.forward:
            extra += " forward " + " ".join(f"{f.url}[{f.status()}]" for f in self.forward)
        if self.link is not None:
            log.info("%s link[%s]%s", self.core.status_line(self.now_ns()), self.link.status(), extra)
        else:
            log.info("mavlink off%s", extra)

    def close(self) -> None:
        for s in self._subscribers:
            with contextlib.suppress(Exception):
                s.undeclare()
        for p in self._publishers.values():
            with contextlib.suppress(Exception):
                p.undeclare()
        self._wake_r.close()
        self._wake_w.close()


def run_bridge(settings: BridgeSettings, link_url: str | None, vehicle_id: str, mode: str, connect: list[str],
               listen: list[str], vicon: dict[str, Any] | None = None, status_period_s: float = 1.0,
               zenoh_config: str | None = None, forward: list[str] | None = None) -> int:
    """Open the links, zenoh and VICON; run until SIGINT/SIGTERM; close everything (exit code)."""
    url = parse_link_url(link_url) if link_url is not None else None
    forward_urls = [parse_link_url(f) for f in forward or []]
    link = open_link(url, udp_reply="last") if url is not None else None
    forward_links: list[Link] = []
    session = None
    source = None
    proc = None
    try:
        session = open_session(mode, connect, listen, zenoh_config)
        forward_links.extend(open_link(f, udp_reply="last") for f in forward_urls)
        proc = BridgeProcess(settings, link, session, vehicle_id, status_period_s, forward_links)

        def on_signal(signum: int, frame: FrameType | None) -> None:
            log.info("signal %d: stopping", signum)
            assert proc is not None
            proc.stop()

        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            if vicon is not None:
                from bridge.vicon import ViconSource

                source = ViconSource(vicon["host"], proc.publish, proc.stamp_clock_ns, vicon.get("subject"),
                                     math.radians(vicon.get("x_heading_deg", 0.0)), vicon.get("datastream"))
                proc.vicon = source
                source.start()
            where = "off" if link is None else link.describe()
            sys.stdout.write(f"bridge ready: mavlink {where} zenoh {mode} {','.join(connect) or '-'} vehicle-id "
                             f"{vehicle_id} signing {'on' if settings.signing_key else 'off'}"
                             f"{' vicon ' + vicon['host'] if vicon else ''}"
                             f"{' forward ' + ','.join(map(str, forward_urls)) if forward_urls else ''}\n")
            sys.stdout.flush()
            return proc.run()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
    finally:
        if source is not None:
            source.stop()
        if proc is not None:
            proc.close()
        if session is not None:
            session.close()
        if link is not None:
            link.close()
        for f in forward_links:
            f.close()
        log.info("bridge stopped")
