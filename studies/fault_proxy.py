"""A small UDP fault proxy between the ground side (bridge) and the vehicle: cut, thin, delay, shuffle.

Used by the reliability tests and ``blimp bench faults`` to show what the command link survives.

Pure core (:class:`FaultCore`): datagrams in with the caller's time, datagrams out when due. Each
datagram draws the same four seeded uniforms (drop, duplicate, reorder, jitter) whatever the spec,
so one seed gives one decision sequence, and changing the spec mid-run (an outage, then the link
back) does not reshuffle the rest. Faults:

* ``drop_all``: nothing passes (a cut cable, a radio out of range);
* ``drop_fraction``: each datagram is lost with this probability;
* ``delay_s`` (+ uniform ``jitter_s``): each datagram is held this long;
* ``reorder_fraction``: a datagram is held ``reorder_hold_s`` longer, so later ones overtake it;
* ``duplicate_fraction``: a datagram is sent twice (the copy ``duplicate_gap_s`` after the first).

Thin loop (:class:`FaultProxy`): two UDP sockets on loopback, ``select`` with a deadline, no asyncio,
no threads of its own (run it in one if you need to, and change the faults with :meth:`FaultProxy.set_faults`,
which is thread safe). The layout is PX4 SITL's: the vehicle sends (``udpout``) to the proxy's
vehicle-side port, the proxy sends to the ground side's listening port (``udpin``), and forwards
the ground side's replies to the address the vehicle last sent from (or a fixed ``--vehicle`` address
for a vehicle that listens)::

    blimp emulator --link udpout:127.0.0.1:14541
    python -m studies.fault_proxy --vehicle-side 127.0.0.1:14541 --ground 127.0.0.1:14540 --up-drop 0.3
    blimp bridge --mavlink udpin:127.0.0.1:14540

"up" is ground -> vehicle (commands), "down" is vehicle -> ground (telemetry). SIGUSR1 toggles a full
outage of the up direction (drop everything) on the command line.
"""

from __future__ import annotations

import argparse
import heapq
import logging
import math
import random
import select
import signal
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from types import FrameType
from typing import Any

log = logging.getLogger(__name__)

MAX_DATAGRAM = 65535


@dataclass(frozen=True)
class FaultSpec:
    """What the proxy does to one direction of traffic. The default passes everything untouched."""

    drop_all: bool = False
    """Drop every datagram (link cut)."""
    drop_fraction: float = 0.0
    """Probability that a datagram is lost, 0-1."""
    delay_s: float = 0.0
    """Fixed latency added to every datagram, s."""
    jitter_s: float = 0.0
    """Extra latency, uniform in [0, jitter_s], s (reorders datagrams closer together than this)."""
    reorder_fraction: float = 0.0
    """Probability that a datagram is held ``reorder_hold_s`` longer, so later ones overtake it, 0-1."""
    reorder_hold_s: float = 0.15
    """Extra hold of a reordered datagram, s."""
    duplicate_fraction: float = 0.0
    """Probability that a datagram is delivered twice, 0-1."""
    duplicate_gap_s: float = 0.001
    """Time between a datagram and its duplicate, s."""

    def validate(self) -> None:
        for name in ("drop_fraction", "reorder_fraction", "duplicate_fraction"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be in [0, 1], got {v!r}")
        for name in ("delay_s", "jitter_s", "reorder_hold_s", "duplicate_gap_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0.0 <= v <= 60.0):
                raise ValueError(f"{name} must be in [0, 60] s, got {v!r}")

    @property
    def passthrough(self) -> bool:
        return self == FaultSpec()

    def describe(self) -> str:
        if self.drop_all:
            return "drop all"
        parts = []
        if self.drop_fraction:
            parts.append(f"drop {self.drop_fraction:.0%}")
        if self.delay_s or self.jitter_s:
            parts.append(f"delay {self.delay_s * 1e3:.0f} ms" + (f" +0-{self.jitter_s * 1e3:.0f} ms" if self.jitter_s
                                                                  else ""))
        if self.reorder_fraction:
            parts.append(f"reorder {self.reorder_fraction:.0%} (hold {self.reorder_hold_s * 1e3:.0f} ms)")
        if self.duplicate_fraction:
            parts.append(f"duplicate {self.duplicate_fraction:.0%}")
        return ", ".join(parts) or "pass"


PASS = FaultSpec()
DROP_ALL = FaultSpec(drop_all=True)


@dataclass(frozen=True)
class Decision:
    """What happens to one datagram: dropped, or delivered at each of ``release_s`` (caller's clock)."""

    dropped: bool
    release_s: tuple[float, ...]
    reordered: bool = False


class FaultCore:
    """Seeded fault decisions and a release queue for one direction. Pure: the caller gives the time."""

    def __init__(self, spec: FaultSpec = PASS, seed: int = 0) -> None:
        spec.validate()
        self.spec = spec
        self._rng = random.Random(seed)
        self._queue: list[tuple[float, int, bytes]] = []
        self._seq = 0
        self.counters: Counter[str] = Counter()
        self.last_forward_s: float | None = None
        """When :meth:`due` last released a datagram (caller's clock)."""
        self.max_gap_s = 0.0
        """Longest time between two releases since :meth:`reset_max_gap` (what a receiver's timeout sees)."""

    def set_spec(self, spec: FaultSpec) -> None:
        """Change the faults from now on (datagrams already queued keep their release times)."""
        spec.validate()
        self.spec = spec

    def decide(self, now_s: float) -> Decision:
        """The fate of the next datagram arriving at ``now_s`` (consumes four uniforms, always)."""
        s = self.spec
        u_drop, u_dup, u_reorder, u_jitter = (self._rng.random() for _ in range(4))
        if s.drop_all or u_drop < s.drop_fraction:
            return Decision(True, ())
        reordered = u_reorder < s.reorder_fraction
        t = now_s + s.delay_s + u_jitter * s.jitter_s + (s.reorder_hold_s if reordered else 0.0)
        if u_dup < s.duplicate_fraction:
            return Decision(False, (t, t + s.duplicate_gap_s), reordered)
        return Decision(False, (t,), reordered)

    def submit(self, datagram: bytes, now_s: float) -> Decision:
        """Take one datagram; it comes out of :meth:`due` at its release time(s) unless dropped."""
        d = self.decide(now_s)
        self.counters["received"] += 1
        if d.dropped:
            self.counters["dropped"] += 1
            return d
        if len(d.release_s) > 1:
            self.counters["duplicated"] += 1
        if d.reordered:
            self.counters["reordered"] += 1
        for t in d.release_s:
            heapq.heappush(self._queue, (t, self._seq, datagram))
            self._seq += 1
        return d

    def due(self, now_s: float) -> list[bytes]:
        """Datagrams whose release time has come, in release order."""
        out: list[bytes] = []
        while self._queue and self._queue[0][0] <= now_s:
            out.append(heapq.heappop(self._queue)[2])
        if out:
            self.counters["forwarded"] += len(out)
            if self.last_forward_s is not None:
                self.max_gap_s = max(self.max_gap_s, now_s - self.last_forward_s)
            self.last_forward_s = now_s
        return out

    def reset_max_gap(self) -> None:
        self.max_gap_s = 0.0

    def next_due_s(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    @property
    def queued(self) -> int:
        return len(self._queue)


def parse_host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``udp:``/``udpin:``/``udpout:`` prefixes and ``//`` allowed) -> (host, port)."""
    rest = text
    for prefix in ("udpin:", "udpout:", "udp:"):
        if rest.startswith(prefix):
            rest = rest[len(prefix):]
    rest = rest.removeprefix("//")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise ValueError(f"address {text!r}: expected HOST:PORT")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"address {text!r}: port {port_text!r} is not a number") from None
    if not 0 <= port < 65536:
        raise ValueError(f"address {text!r}: port must be in [0, 65535]")
    return host.strip("[]"), port


class FaultProxy:
    """The socket loop: vehicle-side socket bound at ``vehicle_side``, ground-side socket sending to ``ground``."""

    def __init__(self, vehicle_side: tuple[str, int], ground: tuple[str, int], up: FaultSpec = PASS,
                 down: FaultSpec = PASS, seed: int = 0, vehicle: tuple[str, int] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.up = FaultCore(up, seed)
        self.down = FaultCore(down, seed + 1_000_003)
        self._lock = threading.Lock()
        self.vehicle_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ground_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.vehicle_sock.bind(vehicle_side)
            self.ground_sock.bind((vehicle_side[0], 0))
        except OSError:
            self.close()
            raise
        for s in (self.vehicle_sock, self.ground_sock):
            s.setblocking(False)
        self.ground = ground
        self.vehicle_addr: tuple[str, int] | None = vehicle
        self.send_errors = 0

    @property
    def vehicle_side_address(self) -> tuple[str, int]:
        host, port = self.vehicle_sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def ground_side_address(self) -> tuple[str, int]:
        host, port = self.ground_sock.getsockname()[:2]
        return str(host), int(port)

    def set_faults(self, up: FaultSpec | None = None, down: FaultSpec | None = None) -> None:
        """Change the faults of one or both directions (safe from another thread or a signal handler)."""
        with self._lock:
            if up is not None:
                self.up.set_spec(up)
            if down is not None:
                self.down.set_spec(down)

    def last_forward_s(self, direction: str = "up") -> float | None:
        """When the proxy last delivered a datagram in ``direction`` ("up" or "down"), on its clock."""
        with self._lock:
            return (self.up if direction == "up" else self.down).last_forward_s

    def max_gap_s(self, direction: str = "up", reset: bool = False) -> float:
        """Longest gap between two delivered datagrams in ``direction`` (since the last reset)."""
        with self._lock:
            core = self.up if direction == "up" else self.down
            gap = core.max_gap_s
            if reset:
                core.reset_max_gap()
            return gap

    def counters(self) -> dict[str, dict[str, int]]:
        with self._lock:
            return {"up": dict(self.up.counters), "down": dict(self.down.counters)}

    def _recv(self, sock: socket.socket) -> list[tuple[bytes, Any]]:
        out = []
        while True:
            try:
                out.append(sock.recvfrom(MAX_DATAGRAM))
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:  # ICMP port unreachable from an earlier send
                continue
            except OSError as exc:
                log.debug("recvfrom: %s", exc)
                return out

    def _send(self, sock: socket.socket, datagrams: list[bytes], dest: tuple[str, int] | None) -> None:
        for d in datagrams:
            if dest is None:
                self.send_errors += 1
                continue
            try:
                sock.sendto(d, dest)
            except OSError:
                self.send_errors += 1

    def step(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` (less if a held datagram becomes due), move what arrived and what is due."""
        with self._lock:
            nxt = [t for t in (self.up.next_due_s(), self.down.next_due_s()) if t is not None]
        now = self.clock()
        wait = min([timeout_s, *(t - now for t in nxt)])
        readable, _, _ = select.select([self.vehicle_sock, self.ground_sock], [], [], max(0.0, wait))
        now = self.clock()
        with self._lock:
            if self.vehicle_sock in readable:
                for data, addr in self._recv(self.vehicle_sock):
                    self.vehicle_addr = (str(addr[0]), int(addr[1]))
                    self.down.submit(data, now)
            if self.ground_sock in readable:
                for data, addr in self._recv(self.ground_sock):
                    if (str(addr[0]), int(addr[1])) != self.ground:
                        self.up.counters["foreign_source"] += 1
                        continue
                    self.up.submit(data, now)
            up_due, down_due = self.up.due(now), self.down.due(now)
        self._send(self.vehicle_sock, up_due, self.vehicle_addr)
        self._send(self.ground_sock, down_due, self.ground)

    def serve(self, stop: threading.Event, status_period_s: float = 0.0) -> None:
        """Run until ``stop`` is set; with ``status_period_s`` > 0 log a status line that often."""
        next_status = self.clock() + status_period_s
        while not stop.is_set():
            self.step(0.05)
            if status_period_s > 0 and self.clock() >= next_status:
                next_status = self.clock() + status_period_s
                log.info("fault proxy: %s", self.status_line())

    def status_line(self) -> str:
        c = self.counters()
        with self._lock:
            up, down = self.up.spec.describe(), self.down.spec.describe()
        return (f"up [{up}] " + " ".join(f"{k}={v}" for k, v in sorted(c["up"].items()))
                + f" | down [{down}] " + " ".join(f"{k}={v}" for k, v in sorted(c["down"].items())))

    def close(self) -> None:
        self.vehicle_sock.close()
        self.ground_sock.close()


# ----------------------------------------------------------------------------------------------
# command line: python -m studies.fault_proxy


def _spec_from_args(args: argparse.Namespace, direction: str) -> FaultSpec:
    def get(name: str) -> Any:
        return getattr(args, f"{direction}_{name}")

    return FaultSpec(drop_all=bool(get("drop_all")), drop_fraction=get("drop"), delay_s=get("delay_ms") / 1e3,
                     jitter_s=get("jitter_ms") / 1e3, reorder_fraction=get("reorder"),
                     duplicate_fraction=get("duplicate"))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m studies.fault_proxy", description=__doc__.split("\n\n")[0],
        epilog="example: python -m studies.fault_proxy --vehicle-side 127.0.0.1:14541 --ground 127.0.0.1:14540 "
        "--up-drop 0.3 --up-delay-ms 200 --seed 1   (SIGUSR1 toggles a full up-link outage)")
    p.add_argument("--vehicle-side", required=True, metavar="HOST:PORT",
                   help="where the vehicle sends (its --link udpout:HOST:PORT)")
    p.add_argument("--ground", required=True, metavar="HOST:PORT",
                   help="where the ground side listens (the bridge's --mavlink udpin:HOST:PORT)")
    p.add_argument("--vehicle", metavar="HOST:PORT", help="a vehicle that listens (udpin) at this address")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault decisions (default 0)")
    for d, what in (("up", "ground -> vehicle"), ("down", "vehicle -> ground")):
        g = p.add_argument_group(f"{d} ({what})")
        g.add_argument(f"--{d}-drop-all", action="store_true", help="drop everything")
        g.add_argument(f"--{d}-drop", type=float, default=0.0, metavar="P", help="drop probability 0-1")
        g.add_argument(f"--{d}-delay-ms", type=float, default=0.0, metavar="MS", help="added latency")
        g.add_argument(f"--{d}-jitter-ms", type=float, default=0.0, metavar="MS", help="uniform extra latency")
        g.add_argument(f"--{d}-reorder", type=float, default=0.0, metavar="P", help="probability of a late datagram")
        g.add_argument(f"--{d}-duplicate", type=float, default=0.0, metavar="P", help="duplicate probability")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        up, down = _spec_from_args(args, "up"), _spec_from_args(args, "down")
        up.validate()
        down.validate()
        vehicle_side, ground = parse_host_port(args.vehicle_side), parse_host_port(args.ground)
        vehicle = parse_host_port(args.vehicle) if args.vehicle else None
        proxy = FaultProxy(vehicle_side, ground, up, down, seed=args.seed, vehicle=vehicle)
    except (ValueError, OSError) as exc:
        sys.stderr.write(f"fault proxy: {exc}\n")
        return 2
    stop = threading.Event()
    outage = [False]

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    def on_usr1(signum: int, frame: FrameType | None) -> None:
        outage[0] = not outage[0]
        proxy.set_faults(up=DROP_ALL if outage[0] else up)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGUSR1, on_usr1)
    if args.duration is not None:
        timer = threading.Timer(args.duration, stop.set)
        timer.daemon = True
        timer.start()
    host, port = proxy.vehicle_side_address
    print(f"fault proxy ready: vehicle side {host}:{port} -> ground {ground[0]}:{ground[1]}; "  # noqa: T201
          f"up [{up.describe()}] down [{down.describe()}] seed {args.seed}", flush=True)
    try:
        proxy.serve(stop, status_period_s=1.0)
    finally:
        log.info("fault proxy stopped: %s", proxy.status_line())
        proxy.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
