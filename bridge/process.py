"""The bridge process: the thin UDP + zenoh loop around :class:`bridge.mavlink_bridge.MavlinkBridge`.

One UDP socket (``udpin:HOST:PORT``: bound there, answers whoever sent last, the PX4-SITL layout where the
vehicle sends to us; ``udpout:HOST:PORT``: sends to the vehicle, which listens), one zenoh session with a
publisher per telemetry topic and subscribers on ``gcs/force_cmd`` and ``gcs/vehicle_cmd``. Zenoh callbacks
(zenoh's threads) only queue the sample and wake the loop through a socket pair; everything else runs on
the loop's thread: ``select`` on the UDP socket and the wake-up socket with a 20 ms deadline, then the
core's ``receive`` / ``handle_sample`` / ``poll``, whose output is sent and published. Optionally a
:class:`bridge.vicon.ViconSource` thread publishes VICON markers. Each ``--forward`` endpoint (other ground
stations beside the bridge, :mod:`bridge.forwarding`) is one more UDP socket of the same kind in the same
``select``: it gets the vehicle's frames, and what it sends goes through the core's ``receive_peer``.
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
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from types import FrameType
from typing import Any

from blimp import wire
from blimp.zenoh_session import open_session
from bridge.mavlink_bridge import BridgeSettings, MavlinkBridge, Output

log = logging.getLogger(__name__)

MAX_DATAGRAM = 65535
LOOP_PERIOD_S = 0.02
INBOX_LIMIT = 1024
"""Zenoh samples waiting for the loop; a flood beyond this drops the oldest (stale commands)."""
TELEMETRY_TOPICS = (wire.ImuSample.TOPIC, wire.GpsFix.TOPIC, wire.AltimeterSample.TOPIC, wire.VehicleAttitude.TOPIC,
                    wire.VehicleStatus.TOPIC, wire.ViconMarkers.TOPIC)
COMMAND_TOPICS = (wire.ForceCommand.TOPIC, wire.VehicleCommand.TOPIC)


@dataclass(frozen=True)
class LinkUrl:
    mode: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


def parse_link_url(url: str) -> LinkUrl:
    """``udpin:HOST:PORT`` or ``udpout:HOST:PORT`` (also with ``//`` after the colon); ValueError otherwise."""
    scheme, sep, rest = url.partition(":")
    rest = rest.removeprefix("//")
    host, _, port = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or scheme not in ("udpin", "udpout") or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"MAVLink link must look like udpin:HOST:PORT (we listen, the vehicle sends to us) or "
                         f"udpout:HOST:PORT (we send to the vehicle), got {url!r}")
    return LinkUrl(scheme, host, int(port))


class UdpLink:
    """The bridge's UDP socket. udpin: replies go to the last sender; udpout: everything goes to the target."""

    def __init__(self, url: LinkUrl) -> None:
        self.url = url
        family = socket.AF_INET6 if ":" in url.host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.peer: Any = None
        if url.mode == "udpin":
            self.sock.bind((url.host, url.port))
        else:
            self.sock.bind(("::" if family == socket.AF_INET6 else "0.0.0.0", 0))
            self.peer = socket.getaddrinfo(url.host, url.port, family, socket.SOCK_DGRAM)[0][4]
        self.send_errors = 0
        self.rx_datagrams = 0
        self.tx_datagrams = 0

    @property
    def local_address(self) -> tuple[str, int]:
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def receive_all(self) -> list[bytes]:
        out: list[bytes] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:  # ICMP port unreachable from an earlier send (udpout, vehicle down)
                continue
            except OSError as exc:
                log.debug("recvfrom: %s", exc)
                return out
            if self.url.mode == "udpin":
                self.peer = addr
            self.rx_datagrams += 1
            out.append(data)

    def send(self, datagrams: Iterable[bytes]) -> None:
        if self.peer is None:
            return  # udpin before the vehicle's first datagram: nobody to talk to yet
        for d in datagrams:
            try:
                self.sock.sendto(d, self.peer)
                self.tx_datagrams += 1
            except OSError as exc:  # refused / unreachable: the vehicle is down; the link timeout says so
                self.send_errors += 1
                if self.send_errors == 1:
                    log.debug("sendto %s: %s", self.peer, exc)

    def close(self) -> None:
        self.sock.close()


class BridgeProcess:
    """Wires the core, the UDP link and zenoh together; :meth:`run` is the loop."""

    def __init__(self, settings: BridgeSettings, link: UdpLink | None, session: Any, vehicle_id: str,
                 status_period_s: float = 1.0, forward: list[UdpLink] | None = None) -> None:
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
            for topic in COMMAND_TOPICS:
                self._subscribers.append(session.declare_subscriber(
                    wire.key(vehicle_id, topic), lambda sample, topic=topic: self._on_sample(topic, sample)))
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
        socks: list[Any] = [self._wake_r] + ([self.link.sock] if self.link is not None else [])
        socks += [f.sock for f in self.forward]
        while not self._stop:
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
        if self.link is not None:
            if self.forward:
                extra += " forward " + " ".join(f"{f.url} rx={f.rx_datagrams} tx={f.tx_datagrams}"
                                                for f in self.forward)
            log.info("%s udp_rx=%d udp_tx=%d%s", self.core.status_line(self.now_ns()), self.link.rx_datagrams,
                     self.link.tx_datagrams, extra)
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
    """Open the sockets, zenoh and VICON; run until SIGINT/SIGTERM; close everything (exit code)."""
    url = parse_link_url(link_url) if link_url is not None else None
    forward_urls = [parse_link_url(f) for f in forward or []]
    link = UdpLink(url) if url is not None else None
    forward_links: list[UdpLink] = []
    session = None
    source = None
    proc = None
    try:
        forward_links.extend(UdpLink(f) for f in forward_urls)
        session = open_session(mode, connect, listen, zenoh_config)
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
            where = "off" if link is None else f"{url} (local {link.local_address[0]}:{link.local_address[1]})"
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
