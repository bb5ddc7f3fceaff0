"""Vehicle links: one URL grammar and one small transport layer for the bridge, the emulator and the checks.

Links a real vehicle uses, besides the emulator's UDP:

==========================  =====================================================================
``udpin:HOST:PORT``         UDP, bound at HOST:PORT; sends to whoever sent to it (datagrams)
``udpout:HOST:PORT``        UDP, sends to HOST:PORT (and answers whoever writes back) (datagrams)
``tcp:HOST:PORT``           TCP client (a WiFi board's server, SITL); reconnects when the peer goes (stream)
``tcpin:HOST:PORT``         TCP server; the newest client is the peer, an older one is dropped (stream)
``serial:DEVICE:BAUD``      a serial port (SiK-style telemetry radio on USB, ``/dev/ttyUSB0:57600``);
                            reopened when the device goes away (stream)
==========================  =====================================================================

Datagram links carry whole MAVLink frames per datagram. Stream links (TCP, serial) carry bytes: a read
may end inside a frame or hold several, and a radio adds line noise. :class:`StreamFramer` (pure: bytes in,
whole frames out) cuts a byte stream into frames, so everything above a link sees the same thing on every
transport: a list of whole frames, each decoded by :class:`blimp.vehicle_link.DatagramDecoder` exactly as a
UDP datagram is (CRC, signing, the same counters). Signing and the link-loss rules therefore do not depend
on the transport. Why our own framer rather than pymavlink's ``parse_char``: after a bad CRC pymavlink
drops the whole length the (false) header announced, so a noise byte that looks like a MAVLink 2 magic
followed by a large length swallows up to 280 bytes of good frames behind it; the framer instead steps one
byte past a magic whose frame fails its CRC and looks again, so line noise costs only the frames it hit.

Every link has the same small interface (:class:`Link`): ``wait_readable(timeout_s)``, ``selectables()``
(for a caller's own ``select``), ``receive_all()`` / ``receive_all_stamped()`` (frames, or datagrams, with
their arrival time), ``send(frames)``, ``connected``, ``peers``, ``local_address``, ``counters`` and
``close()``. A stream link that loses its peer keeps running: it counts the loss, reconnects (TCP client,
serial) or waits for the next client (TCP server), and frames sent meanwhile are dropped (counted); the
MAVLink heartbeat timeouts above it decide what the loss means (link-loss and command-loss failsafes).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import select
import socket
import struct
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

log = logging.getLogger(__name__)

DATAGRAM_SCHEMES = ("udpin", "udpout")
STREAM_SCHEMES = ("tcp", "tcpin", "serial")
SCHEMES = DATAGRAM_SCHEMES + STREAM_SCHEMES
URL_FORMS = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or serial:DEVICE:BAUD"
"""The forms of a link URL, as an error message lists them."""
COMMON_BAUD_RATES = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 111100, 115200, 230400, 460800, 500000,
                     921600, 1000000, 1500000, 2000000)
"""Baud rates a serial link accepts (57600 is the SiK radios' default, 115200 a USB autopilot's)."""


@dataclass(frozen=True)
class LinkUrl:
    """A parsed link URL. For ``serial`` the host is the device path and the port the baud rate."""

    mode: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"

    @property
    def stream(self) -> bool:
        """A byte stream (TCP, serial) rather than datagrams (UDP)."""
        return self.mode in STREAM_SCHEMES

    @property
    def device(self) -> str:
        return self.host

    @property
    def baud(self) -> int:
        return self.port


def parse_link_url(url: str) -> LinkUrl:
    """Parse a link URL (:data:`URL_FORMS`; ``//`` after the scheme's colon is allowed); ValueError otherwise.

    Port 0 is allowed where we bind (``udpin``, ``tcpin``: the system picks one).
    """
    scheme, sep, rest = url.partition(":")
    if not sep or scheme not in SCHEMES:
        raise ValueError(f"link URL {url!r}: expected {URL_FORMS}")
    rest = rest.removeprefix("//")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host.strip("[]"):
        raise ValueError(f"link URL {url!r}: expected {URL_FORMS}")
    try:
        port = int(port_text)
    except ValueError:
        what = "baud rate" if scheme == "serial" else "port"
        raise ValueError(f"link URL {url!r}: {what} {port_text!r} is not a number (expected {URL_FORMS})") from None
    if scheme == "serial":
        if port not in COMMON_BAUD_RATES:
            rates = ", ".join(map(str, COMMON_BAUD_RATES))
            raise ValueError(f"link URL {url!r}: baud rate {port} is not one of {rates}")
        return LinkUrl(scheme, host, port)
    if not 0 < port < 65536 and not (scheme in ("udpin", "tcpin") and port == 0):
        raise ValueError(f"link URL {url!r}: port must be in [1, 65535] (expected {URL_FORMS})")
    return LinkUrl(scheme, host.strip("[]"), port)


# ----------------------------------------------------------------------------------------------
# Framing a byte stream (pure)

_V2, _V1 = mavlink2.PROTOCOL_MARKER_V2, mavlink2.PROTOCOL_MARKER_V1
_SIGNED = mavlink2.MAVLINK_IFLAG_SIGNED
_MAGICS = bytes((_V2, _V1))
MAX_FRAME = 12 + 255 + 13
"""The longest MAVLink 2 frame (header, payload, CRC, signature), bytes."""


def _crc_ok(frame: bytes | bytearray, header_len: int, payload_len: int, msg_id: int) -> bool:
    cls = mavlink2.mavlink_map.get(msg_id)
    if cls is None:
        return False
    crc = mavlink2.x25crc(bytes(frame[1:header_len + payload_len]))
    crc.accumulate(struct.pack("B", cls.crc_extra))
    return int(crc.crc) == frame[header_len + payload_len] | (frame[header_len + payload_len + 1] << 8)


class StreamFramer:
    """Bytes of a MAVLink byte stream in, whole frames out; resynchronises after line noise.

    :meth:`feed` takes any chunk (a frame split over reads, several frames in one read, noise between
    them) and returns the frames it completes, bytes exactly as sent (signature included). A candidate
    frame is accepted only when its CRC (with the message's CRC_EXTRA) checks; otherwise the framer steps
    one byte past its magic and searches again. Messages outside the common dialect cannot be checked and
    are skipped as noise. ``counters``: ``frames``, ``noise_bytes`` (bytes that belonged to no frame),
    ``bad_frames`` (a magic whose frame failed its check).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.counters: Counter[str] = Counter()

    def reset(self) -> None:
        """Forget a partial frame (the stream was interrupted: a reconnection starts afresh)."""
        self.counters["noise_bytes"] += len(self._buf)
        self._buf.clear()

    @property
    def pending(self) -> int:
        """Bytes held, waiting for the rest of a frame."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[bytes]:
        buf = self._buf
        buf.extend(data)
        out: list[bytes] = []
        i = 0
        n = len(buf)
        while True:
            j = min((k for k in (buf.find(_V2, i), buf.find(_V1, i)) if k >= 0), default=-1)
            if j < 0:
                self.counters["noise_bytes"] += n - i
                i = n
                break
            self.counters["noise_bytes"] += j - i
            i = j
            if n - i < 3:
                break  # the header's first bytes have not come yet
            payload_len = buf[i + 1]
            if buf[i] == _V2:
                incompat = buf[i + 2]
                if incompat & ~_SIGNED:
                    self._bad(1)
                    i += 1
                    continue
                header_len = 10
                total = 12 + payload_len + (13 if incompat & _SIGNED else 0)
            else:
                header_len = 6
                total = 8 + payload_len
            if n - i < total:
                if self._complete_frame_after(i + 1):
                    self._bad(1)  # a whole good frame inside what this header claims: the header is noise
                    i += 1
                    continue
                break  # the rest of the frame is still on its way
            frame = buf[i:i + total]
            msg_id = (frame[7] | (frame[8] << 8) | (frame[9] << 16)) if header_len == 10 else frame[5]
            if _crc_ok(frame, header_len, payload_len, msg_id):
                out.append(bytes(frame))
                self.counters["frames"] += 1
                i += total
            else:
                self._bad(1)
                i += 1
        del buf[:i]
        return out

    def _complete_frame_after(self, start: int) -> bool:
        """A complete frame with a good CRC starts somewhere after ``start`` in the buffer."""
        buf, n = self._buf, len(self._buf)
        k = start
        while True:
            k = min((x for x in (buf.find(_V2, k), buf.find(_V1, k)) if x >= 0), default=-1)
            if k < 0 or n - k < 8:
                return False
            if buf[k] == _V2:
                header_len, total = 10, 12 + buf[k + 1] + (13 if buf[k + 2] & _SIGNED else 0)
            else:
                header_len, total = 6, 8 + buf[k + 1]
            if n - k >= total and not (buf[k] == _V2 and buf[k + 2] & ~_SIGNED):
                msg_id = (buf[k + 7] | (buf[k + 8] << 8) | (buf[k + 9] << 16)) if header_len == 10 else buf[k + 5]
                if _crc_ok(buf[k:k + total], header_len, buf[k + 1], msg_id):
                    return True
            k += 1

    def _bad(self, skipped: int) -> None:
        self.counters["bad_frames"] += 1
        self.counters["noise_bytes"] += skipped


# ----------------------------------------------------------------------------------------------
# Links (the I/O)

MAX_DATAGRAM = 65535
PEER_TIMEOUT_S = 10.0
"""UDP: a peer that has not sent for this long no longer receives what we send."""
RECONNECT_PERIOD_S = 0.5
"""TCP client / serial: how often a lost peer is tried again."""
SEND_BUFFER_LIMIT = 64 * 1024
"""TCP links: bytes waiting for the transport beyond this are dropped, whole frames at a time (a stale
command is worse than none: the vehicle's command-loss failsafe is the right reaction to a link this slow)."""
SERIAL_BUFFER_S = 0.25
"""Serial links hold at most this much line time in their send buffer (57600 baud, 10 bits a byte: 1440
bytes): a radio asked for more than it carries drops frames (counted ``tx_dropped``) instead of lagging."""
_READ_SIZE = 65536

_SO_TIMESTAMPNS: int | None = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform == "linux" else None)
"""Kernel receive stamps (``struct timespec``, wall clock); Python does not name the Linux option."""
_TIMESPEC = struct.Struct("@ll")
_CMSG_SPACE = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0


def _arrival(ancdata: list[tuple[int, int, bytes]], now: float) -> float:
    """Arrival time of a datagram on the clock that reads ``now``, from its kernel receive stamp."""
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return now - max(0.0, time.time() - (sec + nsec * 1e-9))
    return now


class Link:
    """What every vehicle link offers (see the module docstring). Subclasses fill in the transport."""

    stream = False

    def __init__(self, url: LinkUrl, clock: Callable[[], float] = time.monotonic) -> None:
        self.url = url
        self._clock = clock
        self.counters: Counter[str] = Counter()
        self.peers: dict[Any, float] = {}
        """Who we talk to now and when they were last heard (UDP: recent senders; stream: the peer)."""

    # -- the interface

    def selectables(self) -> list[Any]:
        """File objects to ``select`` on for reading now (may change after a reconnection)."""
        raise NotImplementedError

    def receive_all_stamped(self) -> list[tuple[bytes, float]]:
        """Every whole frame (stream) or datagram (UDP) waiting now, with its arrival time on the link's clock."""
        raise NotImplementedError

    def send(self, frames: Iterable[bytes]) -> None:
        raise NotImplementedError

    @property
    def connected(self) -> bool:
        """A peer to send to (UDP: someone to send to; stream: an open connection or port)."""
        return bool(self.peers)

    @property
    def local_address(self) -> tuple[str, int]:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    # -- shared

    def receive_all(self) -> list[bytes]:
        """Every whole frame or datagram waiting now (never blocks)."""
        return [data for data, _ in self.receive_all_stamped()]

    def wait_readable(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for something to read (a stream link without a peer just waits)."""
        fds = self.selectables()
        if not fds:
            time.sleep(max(0.0, min(timeout_s, RECONNECT_PERIOD_S)))
            return False
        readable, _, _ = select.select(fds, [], [], max(0.0, timeout_s))
        return bool(readable)

    def describe(self) -> str:
        host, port = self.local_address
        return f"{self.url} (local {host}:{port})"

    def status(self) -> str:
        """Counters for a status line (``rx=… tx=…`` and what went wrong)."""
        c = self.counters
        return " ".join(f"{k}={v}" for k, v in sorted(c.items()) if v)


class UdpLink(Link):
    """A UDP socket. ``udpout``: sends to the target and to recent peers; ``udpin``: binds there and sends
    to every peer heard from within :data:`PEER_TIMEOUT_S` (or, with ``reply="last"``, to the last sender)."""

    def __init__(self, url: LinkUrl, clock: Callable[[], float] = time.monotonic, reply: str = "recent") -> None:
        super().__init__(url, clock)
        if url.mode not in DATAGRAM_SCHEMES:
            raise ValueError(f"UdpLink needs a udpin/udpout URL, got {url}")
        if reply not in ("recent", "last"):
            raise ValueError(f"reply must be 'recent' or 'last', got {reply!r}")
        self.reply = reply
        family = socket.AF_INET6 if ":" in url.host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.target: tuple[str, int] | None = None
        try:
            if url.mode == "udpin":
                self.sock.bind((url.host, url.port))
            else:
                self.sock.bind(("::" if family == socket.AF_INET6 else "0.0.0.0", 0))
                resolved = socket.getaddrinfo(url.host, url.port, family, socket.SOCK_DGRAM)[0][4]
                self.target = (str(resolved[0]), int(resolved[1]))
        except OSError:
            self.sock.close()
            raise
        if _SO_TIMESTAMPNS is not None:
            with contextlib.suppress(OSError):
                self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)

    @property
    def send_errors(self) -> int:
        return self.counters["send_errors"]

    @property
    def connected(self) -> bool:
        return self.target is not None or bool(self.peers)

    @property
    def local_address(self) -> tuple[str, int]:
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def fileno(self) -> int:
        return self.sock.fileno()

    def selectables(self) -> list[Any]:
        return [self.sock]

    def receive_all_stamped(self) -> list[tuple[bytes, float]]:
        """Every datagram waiting now with its arrival time on this link's clock, s (never blocks).

        The arrival time is the kernel's receive stamp (``SO_TIMESTAMPNS``, wall clock, mapped onto
        the link's clock) where the platform gives one, else the time it is read. It matters after a
        stall: datagrams that waited in the socket arrived while the process was not running.
        """
        out: list[tuple[bytes, float]] = []
        while True:
            try:
                data, ancdata, _, addr = self.sock.recvmsg(MAX_DATAGRAM, _CMSG_SPACE)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:  # ICMP port unreachable from an earlier send
                continue
            except OSError as exc:
                log.debug("recvmsg: %s", exc)
                return out
            now = self._clock()
            if self.reply == "last":
                self.peers.clear()
            self.peers[addr] = now
            self.counters["rx"] += 1
            out.append((data, min(now, _arrival(ancdata, now))))

    def destinations(self) -> list[Any]:
        now = self._clock()
        for addr in [a for a, t in self.peers.items() if now - t > PEER_TIMEOUT_S and self.reply == "recent"]:
            del self.peers[addr]
        dests: list[Any] = [] if self.target is None else [self.target]
        dests.extend(a for a in self.peers if self.target is None or a[:2] != self.target)
        return dests

    def send(self, frames: Iterable[bytes]) -> None:
        frames = list(frames)
        if not frames:
            return
        for dest in self.destinations():
            for d in frames:
                try:
                    self.sock.sendto(d, dest)
                    self.counters["tx"] += 1
                except (BlockingIOError, ConnectionRefusedError, InterruptedError):
                    self.counters["send_errors"] += 1
                except OSError as exc:
                    self.counters["send_errors"] += 1
                    if exc.errno not in (errno.ENETUNREACH, errno.EHOSTUNREACH):
                        log.debug("sendto %s: %s", dest, exc)

    def close(self) -> None:
        self.sock.close()


class _StreamLink(Link):
    """A byte-stream link: a framer on the way in, a bounded send buffer on the way out, reconnection."""

    stream = True

    def __init__(self, url: LinkUrl, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(url, clock)
        self.framer = StreamFramer()
        self._out = bytearray()
        self._next_attempt = 0.0
        self._closed = False
        self.send_buffer_limit = SEND_BUFFER_LIMIT

    # subclasses: _ensure() (open/accept/reconnect as needed), _read() -> bytes | None (None: peer gone),
    # _write(data) -> int, _drop() (forget the peer), _fds()

    def _ensure(self) -> None:
        raise NotImplementedError

    def _read(self) -> bytes | None:
        raise NotImplementedError

    def _write(self, data: bytes) -> int:
        raise NotImplementedError

    def _drop(self) -> None:
        raise NotImplementedError

    def _fds(self) -> list[Any]:
        raise NotImplementedError

    def _lost(self, why: str) -> None:
        if self.peers:
            log.warning("%s: peer lost (%s)", self.url, why)
            self.counters["disconnects"] += 1
        self._drop()
        self.peers.clear()
        self.framer.reset()
        self._out.clear()
        self._next_attempt = self._clock() + RECONNECT_PERIOD_S

    def selectables(self) -> list[Any]:
        if self._closed:
            return []
        self._ensure()
        return self._fds()

    def receive_all_stamped(self) -> list[tuple[bytes, float]]:
        if self._closed:
            return []
        self._ensure()
        out: list[tuple[bytes, float]] = []
        while self.peers:
            try:
                data = self._read()
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self._lost(f"{type(exc).__name__}: {exc}")
                break
            if data is None:
                self._lost("end of stream")
                break
            if not data:
                break
            now = self._clock()
            for key in self.peers:
                self.peers[key] = now
            self.counters["rx_bytes"] += len(data)
            frames = self.framer.feed(data)
            self.counters["rx"] += len(frames)
            out.extend((f, now) for f in frames)
        self._flush()
        return out

    def send(self, frames: Iterable[bytes]) -> None:
        if self._closed:
            return
        self._ensure()
        for f in frames:
            if not self.peers:
                self.counters["tx_dropped"] += 1
                continue
            if len(self._out) + len(f) > self.send_buffer_limit:
                self.counters["tx_dropped"] += 1
                continue
            self._out.extend(f)
            self.counters["tx"] += 1
        self._flush()

    def _flush(self) -> None:
        while self._out and self.peers:
            try:
                n = self._write(bytes(self._out))
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self._lost(f"{type(exc).__name__}: {exc}")
                return
            if n <= 0:
                return
            del self._out[:n]

    def status(self) -> str:
        c = Counter(self.counters)
        c.update({k: v for k, v in self.framer.counters.items() if k != "frames"})
        return " ".join(f"{k}={v}" for k, v in sorted(c.items()) if v)

    def close(self) -> None:
        self._closed = True
        self._drop()
        self.peers.clear()


class TcpClientLink(_StreamLink):
    """``tcp:HOST:PORT``: connects (non-blocking) and reconnects every :data:`RECONNECT_PERIOD_S` once lost."""

    def __init__(self, url: LinkUrl, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(url, clock)
        self.sock: socket.socket | None = None
        self._connecting = False
        self._ensure()

    def _ensure(self) -> None:
        if self.sock is not None and self._connecting:
            err = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err == 0:
                try:
                    peer = self.sock.getpeername()
                except OSError:  # not connected yet
                    return
                self._connecting = False
                self.peers[peer] = self._clock()
                self.counters["connects"] += 1
                log.info("%s: connected", self.url)
            elif err not in (errno.EINPROGRESS, errno.EALREADY):
                self.counters["connect_failures"] += 1
                self._lost(os.strerror(err))
            return
        if self.sock is None and self._clock() >= self._next_attempt:
            family = socket.AF_INET6 if ":" in self.url.host else socket.AF_INET
            self.sock = socket.socket(family, socket.SOCK_STREAM)
            self.sock.setblocking(False)
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._connecting = True
            try:
                self.sock.connect((self.url.host, self.url.port))
            except (BlockingIOError, InterruptedError):
                pass
            except OSError as exc:
                self.counters["connect_failures"] += 1
                self._lost(str(exc))
                return
            self._ensure()

    def _fds(self) -> list[Any]:
        return [] if self.sock is None or self._connecting else [self.sock]

    def wait_readable(self, timeout_s: float) -> bool:
        if self.sock is not None and self._connecting and not self._closed:  # wait for the connection too
            select.select([], [self.sock], [], max(0.0, min(timeout_s, RECONNECT_PERIOD_S)))
            self._ensure()
            return False
        return super().wait_readable(timeout_s)

    def _read(self) -> bytes | None:
        assert self.sock is not None
        data = self.sock.recv(_READ_SIZE)
        return data if data else None

    def _write(self, data: bytes) -> int:
        assert self.sock is not None
        return self.sock.send(data)

    def _drop(self) -> None:
        if self.sock is not None:
            self.sock.close()
        self.sock = None
        self._connecting = False

    @property
    def local_address(self) -> tuple[str, int]:
        if self.sock is None or self._connecting:
            return ("-", 0)
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)


class TcpServerLink(_StreamLink):
    """``tcpin:HOST:PORT``: listens; the newest client is the peer (a vehicle or station that reconnects
    replaces its dead connection at once)."""

    def __init__(self, url: LinkUrl, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(url, clock)
        family = socket.AF_INET6 if ":" in url.host else socket.AF_INET
        self.listener = socket.socket(family, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.listener.bind((url.host, url.port))
            self.listener.listen(4)
        except OSError:
            self.listener.close()
            raise
        self.listener.setblocking(False)
        self.client: socket.socket | None = None

    def _ensure(self) -> None:
        while True:
            try:
                conn, addr = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.debug("accept: %s", exc)
                return
            if self.client is not None:
                log.warning("%s: new client %s replaces %s", self.url, addr, next(iter(self.peers), None))
                self._lost("replaced by a new client")
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.client = conn
            self.peers[addr] = self._clock()
            self.counters["connects"] += 1
            log.info("%s: client %s connected", self.url, addr)

    def _fds(self) -> list[Any]:
        return [self.listener] + ([self.client] if self.client is not None else [])

    def _read(self) -> bytes | None:
        assert self.client is not None
        data = self.client.recv(_READ_SIZE)
        return data if data else None

    def _write(self, data: bytes) -> int:
        assert self.client is not None
        return self.client.send(data)

    def _drop(self) -> None:
        if self.client is not None:
            self.client.close()
        self.client = None

    def close(self) -> None:
        super().close()
        self.listener.close()

    @property
    def connected(self) -> bool:
        return self.client is not None

    @property
    def local_address(self) -> tuple[str, int]:
        host, port = self.listener.getsockname()[:2]
        return str(host), int(port)


class SerialLink(_StreamLink):
    """``serial:DEVICE:BAUD`` (pyserial, raw 8N1, non-blocking); reopened every :data:`RECONNECT_PERIOD_S`
    after the device fails (a USB radio unplugged and plugged back)."""

    def __init__(self, url: LinkUrl, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(url, clock)
        self.send_buffer_limit = max(512, round(url.baud / 10 * SERIAL_BUFFER_S))
        self.port: Any = None
        self._open(first=True)

    def _open(self, first: bool = False) -> None:
        import serial  # pyserial: only a serial link needs it

        try:
            self.port = serial.Serial(self.url.device, self.url.baud, timeout=0, write_timeout=0,
                                      exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            if first:
                raise OSError(f"cannot open serial port {self.url.device} at {self.url.baud} baud: {exc}") from None
            self.counters["open_failures"] += 1
            self._next_attempt = self._clock() + RECONNECT_PERIOD_S
            self.port = None
            return
        self.peers[self.url.device] = self._clock()
        self.counters["connects"] += 1

    def _ensure(self) -> None:
        if self.port is None and not self._closed and self._clock() >= self._next_attempt:
            self._open()

    def _fds(self) -> list[Any]:
        return [] if self.port is None else [self.port.fileno()]

    def _read(self) -> bytes | None:
        import serial

        try:
            # a tty in raw mode with VMIN = VTIME = 0 (pyserial's timeout=0) reads 0 bytes when there is
            # nothing to read: not an end of stream. A device that goes away raises (EIO, ENXIO).
            return os.read(self.port.fileno(), _READ_SIZE)
        except BlockingIOError:
            return b""
        except serial.SerialException as exc:
            raise OSError(str(exc)) from None

    def _write(self, data: bytes) -> int:
        return os.write(self.port.fileno(), data)

    def _drop(self) -> None:
        if self.port is not None:
            with contextlib.suppress(Exception):
                self.port.close()
        self.port = None

    @property
    def local_address(self) -> tuple[str, int]:
        return self.url.device, self.url.baud


def open_link(url: LinkUrl | str, clock: Callable[[], float] = time.monotonic, udp_reply: str = "recent") -> Link:
    """The link a URL names (OSError when it cannot be opened: a port in use, no such serial device).

    ``udp_reply``: whom a ``udpin`` link answers (:class:`UdpLink`): every recent sender or the last one.
    """
    if isinstance(url, str):
        url = parse_link_url(url)
    if url.mode in DATAGRAM_SCHEMES:
        return UdpLink(url, clock, reply=udp_reply)
    if url.mode == "tcp":
        return TcpClientLink(url, clock)
    if url.mode == "tcpin":
        return TcpServerLink(url, clock)
    return SerialLink(url, clock)
