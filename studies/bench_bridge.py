"""Bridge benchmark: latency through a real ``blimp bridge`` process, against a bare relay peer in the same run.

``python -m studies.bench_bridge [--samples N] [--out FILE]`` starts an in-process zenoh router, the bridge as a
subprocess (``udpin`` on a free loopback port; started and stopped through :mod:`stack.launcher`) and plays the
vehicle itself on a raw UDP socket (pymavlink, heartbeats). It measures:

* **command path**: ForceCommand published on zenoh → SET_POSITION_TARGET_LOCAL_NED datagram at the vehicle;
* **telemetry path**: HIGHRES_IMU datagram sent by the vehicle → ImuSample on zenoh;
* **link loss / recovery**: heartbeats stop → VehicleStatus ``link_ok=false`` on zenoh (timeout 1.5 s by
  default); one heartbeat → ``link_ok=true``;

and the same command path through the **peer**: a bare relay subprocess (zenoh subscriber whose callback
sends the payload to UDP, no decoding, no MAVLink), the floor that zenoh + Python + UDP impose. Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import select
import socket
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from blimp import vehicle_link as vl
from blimp import wire
from stack.launcher import Launcher, blimp_argv, free_port

STARTUP_S = 60.0

RELAY = """\
import socket, sys, threading, zenoh
from blimp.zenoh_session import open_session
s = open_session("client", [sys.argv[1]])
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
dest = ("127.0.0.1", int(sys.argv[3]))
sub = s.declare_subscriber(sys.argv[2], lambda smp: sock.sendto(smp.payload.to_bytes(), dest))
print("relay ready", flush=True)
threading.Event().wait()
"""


def _wait(cond: Callable[[], Any], timeout_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(0.002)
    raise TimeoutError(f"timed out after {timeout_s} s waiting for {what}")


def _summary(latencies_s: list[float]) -> dict[str, float]:
    xs = sorted(latencies_s)
    if not xs:
        return {"n": 0}
    return {"n": len(xs), "median_ms": statistics.median(xs) * 1e3, "p90_ms": xs[int(0.9 * (len(xs) - 1))] * 1e3,
            "p99_ms": xs[int(0.99 * (len(xs) - 1))] * 1e3, "max_ms": xs[-1] * 1e3}


class _Vehicle:
    """The vehicle side: a UDP socket that speaks MAVLink to the bridge's udpin port."""

    def __init__(self, bridge_port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.dest = ("127.0.0.1", bridge_port)
        self.mav = mavlink2.MAVLink(None, 1, 1)
        self.dec = vl.DatagramDecoder(mavlink2.MAVLink(None, 1, 1))

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(vl.MAV_TYPE_AIRSHIP, vl.MAV_AUTOPILOT, 0, 0, mavlink2.MAV_STATE_STANDBY, 3))

    def send(self, msg: Any) -> None:
        self.sock.sendto(vl.pack(self.mav, msg), self.dest)

    def receive_raw(self, timeout_s: float) -> list[tuple[float, bytes]]:
        out = []
        readable, _, _ = select.select([self.sock], [], [], timeout_s)
        while readable:
            data, _ = self.sock.recvfrom(65535)
            out.append((time.monotonic(), data))
            readable, _, _ = select.select([self.sock], [], [], 0)
        return out


def _command_path(publish: Callable[[bytes], None], receive: Callable[[float], list[tuple[float, Any]]],
                  n: int, match: Callable[[Any], bool], beat: Callable[[], None]) -> list[float]:
    latencies = []
    next_beat = time.monotonic()
    for i in range(n):
        if time.monotonic() >= next_beat:
            beat()
            next_beat += 0.5
        payload = wire.encode(wire.ForceCommand(i, (0.001 * (i % 1000), 0.0, -1.0), "bench", True))
        t0 = time.monotonic()
        publish(payload)
        deadline = t0 + 1.0
        got = None
        while got is None and time.monotonic() < deadline:
            got = next((t for t, m in receive(0.05) if match(m)), None)
        if got is not None:
            latencies.append(got - t0)
        time.sleep(0.003)
    return latencies


def run_bench(samples: int = 500) -> dict[str, Any]:
    """Run every measurement; return the figures (see the module docstring)."""
    from blimp.zenoh_session import open_session

    zport, uport = free_port("tcp"), free_port("udp")
    endpoint = f"tcp/127.0.0.1:{zport}"
    router = open_session("router", listen=[endpoint])
    vid = "bench"
    statuses: list[tuple[float, wire.VehicleStatus]] = []
    imus: dict[int, float] = {}
    lock = threading.Lock()

    def on_sample(sample: Any) -> None:
        t = time.monotonic()
        try:
            msg = wire.decode(sample.payload.to_bytes())
        except wire.WireError:
            return
        with lock:
            if isinstance(msg, wire.VehicleStatus):
                statuses.append((t, msg))
            elif isinstance(msg, wire.ImuSample):
                imus[msg.stamp_ns] = t

    sub = router.declare_subscriber(f"blimp/{vid}/**", on_sample)
    force_pub = router.declare_publisher(wire.key(vid, wire.ForceCommand.TOPIC))
    relay_key = f"bench/{vid}/relay"
    relay_pub = router.declare_publisher(relay_key)
    vehicle = _Vehicle(uport)
    results: dict[str, Any] = {}
    tmp = tempfile.TemporaryDirectory(prefix="bench-bridge-")
    launcher = Launcher(tmp.name, stop_grace_s=5.0)
    try:
        launcher.start("bridge", [*blimp_argv(), "bridge", "--mavlink", f"udpin:127.0.0.1:{uport}", "--connect",
                                  endpoint, "--mode", "client", "--vehicle-id", vid, "--no-stream-requests"],
                       ready="bridge ready", timeout_s=STARTUP_S)

        def latest_status() -> wire.VehicleStatus | None:
            with lock:
                return statuses[-1][1] if statuses else None

        vehicle.heartbeat()
        _wait(lambda: (s := latest_status()) is not None and s.link_ok, 10.0, "link_ok")

        def receive_setpoints(timeout_s: float) -> list[tuple[float, Any]]:
            return [(t, m) for t, d in vehicle.receive_raw(timeout_s) for m in vehicle.dec.decode(d).messages]

        cmd = _command_path(force_pub.put, receive_setpoints, samples,
                            lambda m: m.get_type() == "SET_POSITION_TARGET_LOCAL_NED", vehicle.heartbeat)
        results["command_zenoh_to_mavlink"] = _summary(cmd)

        # telemetry path: HIGHRES_IMU -> ImuSample
        sent: dict[int, float] = {}
        next_beat = time.monotonic()
        for i in range(samples):
            if time.monotonic() >= next_beat:
                vehicle.heartbeat()
                next_beat += 0.5
            stamp_us = 1_000_000 + i * 10_000
            sent[stamp_us * 1000] = time.monotonic()
            vehicle.send(vehicle.mav.highres_imu_encode(stamp_us, 0, 0, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 20, 63))
            time.sleep(0.004)
        time.sleep(0.2)
        with lock:
            tel = [imus[k] - t for k, t in sent.items() if k in imus]
        results["telemetry_mavlink_to_zenoh"] = _summary(tel)

        # link loss and recovery
        vehicle.heartbeat()
        t_last_hb = time.monotonic()
        time.sleep(0.05)
        _wait(lambda: (s := latest_status()) is not None and not s.link_ok, 5.0, "link_ok false")
        with lock:
            t_lost = next(t for t, s in statuses if t > t_last_hb and not s.link_ok)
        t_hb = time.monotonic()
        vehicle.heartbeat()
        _wait(lambda: (s := latest_status()) is not None and s.link_ok, 5.0, "link_ok true")
        with lock:
            t_back = next(t for t, s in statuses if t > t_hb and s.link_ok)
        results["link_loss_detect_s"] = t_lost - t_last_hb
        results["link_timeout_s"] = 1.5
        results["link_recover_ms"] = (t_back - t_hb) * 1e3

        # the peer: a bare zenoh -> UDP relay
        launcher.start("relay", [sys.executable, "-c", RELAY, endpoint, relay_key, str(vehicle.port)],
                       ready="relay ready", timeout_s=STARTUP_S)
        time.sleep(0.3)

        def receive_relayed(timeout_s: float) -> list[tuple[float, Any]]:
            return [(t, d) for t, d in vehicle.receive_raw(timeout_s)]

        peer = _command_path(relay_pub.put, receive_relayed, samples, lambda d: d.startswith(b'{"_type"'),
                             lambda: None)
        results["peer_relay_zenoh_to_udp"] = _summary(peer)
        if cmd and peer:
            results["bridge_overhead_median_ms"] = (statistics.median(cmd) - statistics.median(peer)) * 1e3
    finally:
        launcher.stop_all()
        tmp.cleanup()
        vehicle.sock.close()
        sub.undeclare()
        router.close()
    results["machine"] = {"python": platform.python_version(), "cpus": os.cpu_count(), "samples": samples}
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m studies.bench_bridge", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--samples", type=int, default=500, help="samples per path (default 500)")
    parser.add_argument("--out", metavar="FILE", help="also write the JSON here")
    args = parser.parse_args(argv)
    if args.samples < 10:
        parser.error("--samples must be at least 10")
    results = run_bench(args.samples)
    text = json.dumps(results, indent=2, allow_nan=False, default=lambda v: None if math.isnan(v) else v)
    sys.stdout.write(text + "\n")
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
