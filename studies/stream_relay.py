"""A radio-like byte stream between the ground side and the vehicle: split, merge, line noise, cuts.

The byte-stream sibling of :mod:`studies.fault_proxy` (which works on UDP datagrams): a serial telemetry
radio or a TCP link delivers bytes, not frames, so what it does to MAVLink is re-chunk it and damage it.

Pure core (:class:`StreamFaultCore`): bytes in with the caller's time, chunks out when due. Seeded, so
one seed gives one byte sequence. Faults (:class:`StreamFaultSpec`):

* ``merge_window_s``: bytes are held this long and released together, so several frames arrive in one read
  (a radio's air packet);
* ``max_chunk_bytes`` and ``chunk_gap_s``: what is released is cut into pieces of 1..max bytes, written
  ``chunk_gap_s`` apart, so frames arrive split over reads;
* ``noise_fraction`` / ``noise_burst_bytes``: with this probability per arriving chunk a burst of 1..N
  random bytes is inserted (line noise between frames, false magics included);
* ``corrupt_fraction``: each byte is replaced by a random one with this probability (noise inside frames:
  the CRC catches it and the frame is lost);
* ``drop_all``: nothing passes (the radio out of range).

Thin loops: :class:`PtyRelay` joins two pseudo-terminal pairs (each process opens a slave as
``serial:/dev/pts/N:57600``; the relay holds the masters), :class:`TcpRelay` listens for the ground side
(``tcp:HOST:PORT``) and connects to the vehicle's ``tcpin`` for each client; :meth:`TcpRelay.cut` drops
both connections and refuses new ones until :meth:`TcpRelay.restore` (the peer went away). Both run in a
thread of the caller (:meth:`serve`); no processes, no asyncio.
"""

from __future__ import annotations

import contextlib
import heapq
import logging
import math
import os
import random
import select
import socket
import threading
import time
import tty
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StreamFaultSpec:
    """What the relay does to one direction of a byte stream. The default passes bytes untouched."""

    drop_all: bool = False
    merge_window_s: float = 0.0
    max_chunk_bytes: int = 0
    """0: released bytes are written in one piece."""
    chunk_gap_s: float = 0.0
    noise_fraction: float = 0.0
    noise_burst_bytes: int = 16
    corrupt_fraction: float = 0.0

    def validate(self) -> None:
        for name in ("noise_fraction", "corrupt_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v!r}")
        for name in ("merge_window_s", "chunk_gap_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 10.0):
                raise ValueError(f"{name} must be in [0, 10] s, got {v!r}")
        if self.max_chunk_bytes < 0 or self.noise_burst_bytes < 1:
            raise ValueError("max_chunk_bytes must be >= 0 and noise_burst_bytes >= 1")


RADIO = StreamFaultSpec(merge_window_s=0.02, max_chunk_bytes=24, chunk_gap_s=0.001, noise_fraction=0.05,
                        noise_burst_bytes=12, corrupt_fraction=0.0005)
"""A SiK-like link on a bad day: 20 ms air packets, reads of up to 24 bytes, a noise burst in one chunk of
20, one byte in 2000 damaged."""


class StreamFaultCore:
    """Seeded byte-stream faults and a release queue for one direction. Pure: the caller gives the time."""

    def __init__(self, spec: StreamFaultSpec = StreamFaultSpec(), seed: int = 0) -> None:
        spec.validate()
        self.spec = spec
        self._rng = random.Random(seed)
        self._held = bytearray()
        self._held_until: float | None = None
        self._queue: list[tuple[float, int, bytes]] = []
        self._seq = 0
        self._last_release = -math.inf
        self.counters: Counter[str] = Counter()

    def set_spec(self, spec: StreamFaultSpec) -> None:
        spec.validate()
        self.spec = spec

    def submit(self, data: bytes, now_s: float) -> None:
        s, rng = self.spec, self._rng
        self.counters["bytes_in"] += len(data)
        if s.drop_all:
            self.counters["bytes_dropped"] += len(data)
            return
        chunk = bytearray(data)
        if s.corrupt_fraction > 0:
            for i in range(len(chunk)):
                if rng.random() < s.corrupt_fraction:
                    chunk[i] = rng.randrange(256)
                    self.counters["bytes_corrupted"] += 1
        if s.noise_fraction > 0 and rng.random() < s.noise_fraction:
            burst = bytes(rng.randrange(256) for _ in range(rng.randint(1, s.noise_burst_bytes)))
            at = rng.randint(0, len(chunk))
            chunk[at:at] = burst
            self.counters["noise_bursts"] += 1
            self.counters["noise_bytes"] += len(burst)
        self._held.extend(chunk)
        if self._held_until is None:
            self._held_until = now_s + s.merge_window_s
        self._release(now_s)

    def _release(self, now_s: float) -> None:
        if self._held_until is None or now_s < self._held_until:
            return
        data, self._held, self._held_until = bytes(self._held), bytearray(), None
        n = self.spec.max_chunk_bytes
        t = max(now_s, self._last_release)
        i = 0
        while i < len(data):
            size = len(data) - i if n <= 0 else self._rng.randint(1, n)
            heapq.heappush(self._queue, (t, self._seq, data[i:i + size]))
            self._seq += 1
            i += size
            t += self.spec.chunk_gap_s
        self._last_release = t

    def due(self, now_s: float) -> list[bytes]:
        self._release(now_s)
        out: list[bytes] = []
        while self._queue and self._queue[0][0] <= now_s:
            out.append(heapq.heappop(self._queue)[2])
        self.counters["chunks_out"] += len(out)
        return out

    def next_due_s(self) -> float | None:
        times = [t for t in (self._held_until, self._queue[0][0] if self._queue else None) if t is not None]
        return min(times) if times else None

    def clear(self) -> None:
        self._held.clear()
        self._held_until = None
        self._queue.clear()


class _Relay:
    """Two byte endpoints (file descriptors) joined through an up and a down :class:`StreamFaultCore`."""

    def __init__(self, up: StreamFaultSpec, down: StreamFaultSpec, seed: int,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.up = StreamFaultCore(up, seed)
        self.down = StreamFaultCore(down, seed + 1_000_003)
        self.clock = clock
        self._lock = threading.Lock()
        self._inject: list[bytes] = []

    def inject_up(self, data: bytes) -> None:
        """Send bytes to the vehicle as they are, past the faults, between two of the ground side's writes
        (a foreign transmitter on the radio's channel)."""
        with self._lock:
            self._inject.append(bytes(data))

    def _endpoints(self) -> tuple[Any, Any]:
        """(ground fd, vehicle fd); either may be None (not connected)."""
        raise NotImplementedError

    def _read(self, fd: Any) -> bytes | None:
        raise NotImplementedError

    def _write(self, fd: Any, data: bytes) -> None:
        raise NotImplementedError

    def _gone(self, which: str) -> None:
        raise NotImplementedError

    def _extra_fds(self) -> list[Any]:
        return []

    def _on_extra(self, readable: list[Any]) -> None:
        pass

    def set_faults(self, up: StreamFaultSpec | None = None, down: StreamFaultSpec | None = None) -> None:
        with self._lock:
            if up is not None:
                self.up.set_spec(up)
            if down is not None:
                self.down.set_spec(down)

    def step(self, timeout_s: float) -> None:
        ground, vehicle = self._endpoints()
        fds = [fd for fd in (ground, vehicle) if fd is not None] + self._extra_fds()
        with self._lock:
            nxt = [t for t in (self.up.next_due_s(), self.down.next_due_s()) if t is not None]
        wait = min([timeout_s, *(t - self.clock() for t in nxt)])
        readable = select.select(fds, [], [], max(0.0, wait))[0] if fds else []
        if not fds:
            time.sleep(max(0.0, wait))
        self._on_extra(readable)
        now = self.clock()
        for fd, core, name in ((ground, self.up, "ground"), (vehicle, self.down, "vehicle")):
            if fd is not None and fd in readable:
                try:
                    data = self._read(fd)
                except OSError:
                    data = None
                if data is None:
                    self._gone(name)
                    continue
                with self._lock:
                    core.submit(data, now)
        ground, vehicle = self._endpoints()
        with self._lock:
            up_due, down_due = self.up.due(now), self.down.due(now)
            if self._inject and self.up.next_due_s() is None:  # at a boundary of the ground side's writes
                up_due.extend(self._inject)
                self._inject.clear()
        for fd, chunks in ((vehicle, up_due), (ground, down_due)):
            if fd is None:
                continue
            for c in chunks:
                try:
                    self._write(fd, c)
                except OSError:
                    break

    def serve(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self.step(0.02)


class PtyRelay(_Relay):
    """Two pseudo-terminal pairs joined through the fault cores: the ground side opens :attr:`ground_device`,
    the vehicle :attr:`vehicle_device` (as ``serial:DEVICE:BAUD``). The relay keeps the slaves open too, so
    a process that closes and reopens its port finds the pair still there."""

    def __init__(self, up: StreamFaultSpec = StreamFaultSpec(), down: StreamFaultSpec = StreamFaultSpec(),
                 seed: int = 0) -> None:
        super().__init__(up, down, seed)
        self._fds: list[int] = []
        self.ground_master, ground_slave = self._pair()
        self.vehicle_master, vehicle_slave = self._pair()
        self.ground_device = os.ttyname(ground_slave)
        self.vehicle_device = os.ttyname(vehicle_slave)

    def _pair(self) -> tuple[int, int]:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line discipline: a serial port's bytes, as pyserial sets it too
        os.set_blocking(master, False)
        self._fds += [master, slave]
        return master, slave

    def _endpoints(self) -> tuple[Any, Any]:
        return self.ground_master, self.vehicle_master

    def _read(self, fd: Any) -> bytes | None:
        try:
            return os.read(fd, 65536)
        except BlockingIOError:
            return b""

    def _write(self, fd: Any, data: bytes) -> None:
        with contextlib.suppress(BlockingIOError):
            os.write(fd, data)

    def _gone(self, which: str) -> None:
        pass  # a pty master reads EIO while no process holds the slave: nothing to do, it comes back

    def close(self) -> None:
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)


class TcpRelay(_Relay):
    """Listens on ``listen`` for the ground side; for each client connects to the vehicle's ``tcpin`` at
    ``vehicle``. :meth:`cut` closes both connections and refuses clients until :meth:`restore`."""

    def __init__(self, listen: tuple[str, int], vehicle: tuple[str, int], up: StreamFaultSpec = StreamFaultSpec(),
                 down: StreamFaultSpec = StreamFaultSpec(), seed: int = 0) -> None:
        super().__init__(up, down, seed)
        self.vehicle = vehicle
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(listen)
        self.listener.listen(4)
        self.ground_sock: socket.socket | None = None
        self.vehicle_sock: socket.socket | None = None
        self.cut_active = False
        self.counters: Counter[str] = Counter()

    @property
    def address(self) -> tuple[str, int]:
        host, port = self.listener.getsockname()[:2]
        return str(host), int(port)

    def cut(self) -> None:
        """The peer goes away: both connections closed, new clients refused."""
        with self._lock:
            self.cut_active = True
        self._close_pair()

    def restore(self) -> None:
        with self._lock:
            self.cut_active = False

    def _close_pair(self) -> None:
        for s in (self.ground_sock, self.vehicle_sock):
            if s is not None:
                with contextlib.suppress(OSError):
                    s.close()
        self.ground_sock = self.vehicle_sock = None
        with self._lock:
            self.up.clear()
            self.down.clear()

    def _endpoints(self) -> tuple[Any, Any]:
        return self.ground_sock, self.vehicle_sock

    def _extra_fds(self) -> list[Any]:
        return [self.listener]

    def _on_extra(self, readable: list[Any]) -> None:
        if self.listener not in readable:
            return
        conn, _ = self.listener.accept()
        if self.cut_active:
            conn.close()
            self.counters["refused"] += 1
            return
        try:
            upstream = socket.create_connection(self.vehicle, timeout=1.0)
        except OSError:
            conn.close()
            self.counters["vehicle_unreachable"] += 1
            return
        self._close_pair()
        for s in (conn, upstream):
            s.setblocking(False)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.ground_sock, self.vehicle_sock = conn, upstream
        self.counters["sessions"] += 1

    def _read(self, fd: Any) -> bytes | None:
        try:
            data = fd.recv(65536)
        except BlockingIOError:
            return b""
        return data if data else None

    def _write(self, fd: Any, data: bytes) -> None:
        fd.sendall(data)

    def _gone(self, which: str) -> None:
        self._close_pair()

    def close(self) -> None:
        self._close_pair()
        self.listener.close()
