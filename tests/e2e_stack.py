"""A whole stack of real processes for the restart and fleet tests, and the operator's view of it.

:class:`Stack` starts ``blimp router``, and per vehicle ``blimp emulator``, ``blimp bridge``,
``blimp gcs`` (and optionally ``blimp log record``), every one through the ``processes`` fixture
(stopped by PID). :class:`Operator` is one zenoh client session that watches a vehicle's key space
(latest message per type with its wall arrival time, supervisor transitions) and publishes the
operator topics, as the web UI would (:class:`stack.operator.OperatorClient`). The ``processes`` fixture starts
every process through :class:`stack.launcher.Launcher`.
"""

from __future__ import annotations

import json
import math
import re
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from conftest import Processes, blimp_command, free_tcp_port, free_udp_port, wait_for

from blimp import wire
from stack.operator import OperatorClient

READY_S = 120.0
OPERATOR = "restart-test"


class RecordingRouter:
    """An in-test zenoh router on a free loopback port that records every wire message under ``key_expr``
    (with its monotonic arrival time) and publishes on the vehicle topics given."""

    def __init__(self, key_expr: str, vehicle_id: str, publish_topics: tuple[str, ...] = ()) -> None:
        import zenoh

        self.port = free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        conf = zenoh.Config()
        conf.insert_json5("mode", '"router"')
        conf.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.vehicle_id = vehicle_id
        self.lock = threading.Lock()
        self.received: list[tuple[float, Any]] = []
        self.subscribers = [self.session.declare_subscriber(key_expr, self._on_sample)]
        self.pubs = {t: self.session.declare_publisher(wire.key(vehicle_id, t)) for t in publish_topics}

    def _on_sample(self, sample: Any) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes())
        except wire.WireError:
            return
        with self.lock:
            self.received.append((time.monotonic(), msg))

    def timed(self, cls: type, since: float = 0.0) -> list[tuple[float, Any]]:
        """(arrival time, message) of every ``cls`` message received at or after ``since``."""
        with self.lock:
            return [(t, m) for t, m in self.received if isinstance(m, cls) and t >= since]

    def close(self) -> None:
        for s in self.subscribers:
            s.undeclare()
        self.session.close()


def ready(processes: Processes, proc: Any, text: str, what: str, timeout_s: float = READY_S) -> None:
    processes.ready(proc, text, what, timeout_s)


def log_times(text: str, needle: str) -> list[float]:
    """Wall times (epoch s) of the log lines (``%(asctime)s`` format) that contain ``needle``."""
    out = []
    for line in text.splitlines():
        if needle in line:
            m = re.match(r"(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d),(\d{3})", line)
            if m:
                out.append(datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S").timestamp() + int(m.group(2)) / 1000)
    return out


class Operator(OperatorClient):
    """The operator client of :mod:`stack.operator` on ``blimp/<vehicle>/**``, with the supervisor transitions and
    failsafe times it saw, and the waits of a patient operator."""

    def __init__(self, endpoint: str, vehicle: str) -> None:
        self.states: list[tuple[float, str, str]] = []
        self.failsafe_at: list[float] = []
        super().__init__(endpoint, vehicle, OPERATOR)

    def on_message(self, msg: Any, arrived: float) -> None:
        if isinstance(msg, wire.SupervisorStatus) and (not self.states or self.states[-1][1] != msg.state):
            self.states.append((arrived, msg.state, msg.reason))
        elif isinstance(msg, wire.VehicleStatus) and msg.failsafe:
            self.failsafe_at.append(arrived)

    def state(self) -> str:
        st = self.get(wire.SupervisorStatus)
        return "" if st is None else str(st.state)

    def position(self) -> tuple[float, float, float] | None:
        est = self.get(wire.StateEstimate)
        return None if est is None else tuple(est.position_ned_m)

    def distance_to(self, point: tuple[float, float, float]) -> float:
        p = self.position()
        return math.inf if p is None else math.dist(p, point)

    def wait_link_and_estimate(self, timeout_s: float = 30.0, since: float = 0.0) -> None:
        """Wait for the bridge's link up and the gcs's healthy estimate, in messages that arrived after ``since``."""
        def ok() -> bool:
            if min(self.arrived(c) for c in (wire.SupervisorStatus, wire.VehicleStatus, wire.StateEstimate)) <= since:
                return False
            st, vs, est = self.get(wire.SupervisorStatus), self.get(wire.VehicleStatus), self.get(wire.StateEstimate)
            return bool(st and vs and est and vs.link_ok and est.healthy and st.link_ok and st.estimator_healthy)
        wait_for(ok, timeout_s, f"{self.vehicle}: link up and a healthy estimate at the gcs")

    def take_lock(self, timeout_s: float = 10.0) -> None:
        """Ask for the lock until a gcs status that arrived after the request names us (a fresh gcs forgets it)."""
        def held() -> bool:
            st = self.get(wire.SupervisorStatus)
            if st is not None and st.lock_holder == OPERATOR and self.arrived(wire.SupervisorStatus) > t_asked:
                return True
            self.command("take_lock")
            return False
        t_asked = time.time()
        wait_for(held, timeout_s, f"{self.vehicle}: the control lock", poll_s=0.3)

    def arm_until_armed(self, timeout_s: float = 20.0) -> None:
        """Ask to arm once a second (a patient operator). A fresh gcs takes over a vehicle still armed in its
        own failsafe with that same "arm"; after the station's own disarm it refuses until the vehicle disarmed."""
        deadline = time.monotonic() + timeout_s
        while True:
            vs = self.get(wire.VehicleStatus)
            if self.state() == "armed" and vs is not None and vs.armed and not vs.failsafe:
                return
            assert time.monotonic() < deadline, (f"{self.vehicle}: not armed after {timeout_s} s: "
                                                 f"{self.states[-4:]} vehicle {vs}")
            self.command("arm")
            time.sleep(1.0)

    def fly_to(self, point: tuple[float, float, float], radius_m: float, timeout_s: float) -> float:
        """Wait until the estimate is within ``radius_m`` of ``point``; return the wall time taken."""
        t0 = time.monotonic()
        wait_for(lambda: self.distance_to(point) < radius_m, timeout_s,
                 f"{self.vehicle}: within {radius_m} m of {point} (distance {self.distance_to(point):.2f} m, "
                 f"state {self.state()})", poll_s=0.05)
        return time.monotonic() - t0


@dataclass
class Vehicle:
    """The processes of one vehicle (emulator, bridge, gcs, optional recorder)."""

    vehicle_id: str
    udp_port: int
    seed: int
    emulator: Any = None
    bridge: Any = None
    gcs: Any = None
    recorder: Any = None
    log_path: Path | None = None
    extra_gcs: list[str] = field(default_factory=list)


class Stack:
    """``blimp router`` plus the processes of each vehicle, all started through ``processes``."""

    def __init__(self, processes: Processes, endpoint: str) -> None:
        self.processes = processes
        self.endpoint = endpoint
        self.router: Any = None

    def start_router(self) -> Any:
        self.router = self.processes.start([*blimp_command(), "router", "--listen", self.endpoint], name="router")
        ready(self.processes, self.router, "router listening", "router")
        return self.router

    def zc(self, v: Vehicle) -> list[str]:
        return ["--connect", self.endpoint, "--mode", "client", "--vehicle-id", v.vehicle_id]

    def vehicle(self, vehicle_id: str, seed: int = 7, controller: str = "pid", log_path: Path | None = None) -> Vehicle:
        v = Vehicle(vehicle_id, free_udp_port(), seed, log_path=log_path, extra_gcs=["--controller", controller])
        if log_path is not None:
            self.start_recorder(v, wait=False)
        v.emulator = self.processes.start(
            [*blimp_command(), "emulator", "--link", f"udpout:127.0.0.1:{v.udp_port}", "--vehicle-id", vehicle_id,
             "--zenoh-connect", self.endpoint, "--zenoh-mode", "client", "--seed", str(seed)],
            name=f"emulator-{vehicle_id}")
        self.start_bridge(v, wait=False)
        self.start_gcs(v, wait=False)
        for proc, text, what in ((v.bridge, "bridge ready", "bridge"), (v.gcs, "gcs ready", "gcs"),
                                 (v.recorder, "recording", "recorder")):
            if proc is not None:
                ready(self.processes, proc, text, f"{what} {vehicle_id}")
        return v

    def start_bridge(self, v: Vehicle, wait: bool = True) -> Any:
        v.bridge = self.processes.start([*blimp_command(), "bridge", "--mavlink", f"udpin:127.0.0.1:{v.udp_port}",
                                         *self.zc(v)], name=f"bridge-{v.vehicle_id}")
        if wait:
            ready(self.processes, v.bridge, "bridge ready", f"bridge {v.vehicle_id}")
        return v.bridge

    def start_gcs(self, v: Vehicle, wait: bool = True) -> Any:
        v.gcs = self.processes.start([*blimp_command(), "gcs", *v.extra_gcs, *self.zc(v)], name=f"gcs-{v.vehicle_id}")
        if wait:
            ready(self.processes, v.gcs, "gcs ready", f"gcs {v.vehicle_id}")
        return v.gcs

    def start_recorder(self, v: Vehicle, wait: bool = True) -> Any:
        assert v.log_path is not None
        v.recorder = self.processes.start([*blimp_command(), "log", "record", "--vehicle-id", v.vehicle_id, "--out",
                                           str(v.log_path), "--connect", self.endpoint, "--mode", "client"],
                                          name=f"recorder-{v.vehicle_id}")
        if wait:
            ready(self.processes, v.recorder, "recording", f"recorder {v.vehicle_id}")
        return v.recorder
