"""A minimal MAVLink ground side on a UDP socket, built on ``blimp.vehicle_link``.

The stand-in for the bridge's MAVLink side in the fault benchmark (``studies.bench_faults``) and
in the tests that talk to a real ``blimp emulator`` (``tests/test_emulator_e2e.py``,
``tests/test_signing_e2e.py``): binds the port the vehicle sends to (its udpout target), answers the
address the vehicle's datagrams come from, signs when given a key, records every heartbeat state change.
"""

from __future__ import annotations

import select
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as M  # noqa: N812 - MAVLink's own constant names

from blimp import vehicle_link as vl


@dataclass
class Transition:
    """A change of the vehicle's reported state, as the ground side saw it."""

    t_s: float
    system_status: int
    armed: bool


class LinkSender:
    """A minimal ground side on a UDP socket bound at ``port`` (the vehicle's, or the proxy's, udpout target).

    Records every HEARTBEAT state change (:attr:`transitions`) and STATUSTEXT; sends force setpoints and
    commands with :mod:`blimp.vehicle_link`, signed when ``key`` is given.
    """

    def __init__(self, port: int, key: bytes | None = None, system_id: int = 1, link_id: int = 2,
                 clock: Callable[[], float] = time.monotonic, keep_received: bool = False) -> None:
        self.clock = clock
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.mav = M.MAVLink(None, 255, vl.GCS_COMPONENT_ID)
        self.decoder = vl.DatagramDecoder(M.MAVLink(None, 255, vl.GCS_COMPONENT_ID))
        if key is not None:
            t0 = vl.signing_timestamp(time.time_ns())
            vl.setup_signing(self.mav, key, link_id, t0)
            vl.setup_signing(self.decoder.mav, key, link_id, t0)
        self.system_id = system_id
        self.peer: tuple[str, int] | None = None
        self.transitions: list[Transition] = []
        self.statustexts: list[tuple[float, str]] = []
        self.last: dict[str, Any] = {}
        self.setpoints_sent = 0
        self.keep_received = keep_received
        self.received: list[Any] = []
        """Every decoded message, in order (only with ``keep_received``; a long bench keeps :attr:`last`)."""
        self._state: tuple[int, bool] | None = None

    def close(self) -> None:
        self.sock.close()

    @property
    def system_status(self) -> int | None:
        return None if self._state is None else self._state[0]

    @property
    def failsafe(self) -> bool:
        return self.system_status == M.MAV_STATE_CRITICAL

    def pump(self, timeout_s: float) -> list[Any]:
        """Receive for up to ``timeout_s`` (returns after the first batch); record states and texts."""
        out: list[Any] = []
        readable, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
        while readable:
            try:
                data, addr = self.sock.recvfrom(65535)
            except OSError:
                break
            self.peer = (str(addr[0]), int(addr[1]))
            now = self.clock()
            for m in self.decoder.decode(data).messages:
                t = m.get_type()
                self.last[t] = m
                if t == "HEARTBEAT" and m.get_srcComponent() == vl.VEHICLE_COMPONENT_ID:
                    state = (int(m.system_status), bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED))
                    if state != self._state:
                        self._state = state
                        self.transitions.append(Transition(now, *state))
                elif t == "STATUSTEXT":
                    self.statustexts.append((now, str(m.text)))
                out.append(m)
            readable, _, _ = select.select([self.sock], [], [], 0)
        if self.keep_received:
            self.received.extend(out)
        return out

    poll = pump

    def wait(self, predicate: Callable[[Any], bool], timeout_s: float, what: str) -> Any:
        deadline = self.clock() + timeout_s
        while True:
            for m in self.pump(min(0.05, max(0.0, deadline - self.clock()))):
                if predicate(m):
                    return m
            if self.clock() >= deadline:
                raise TimeoutError(f"timed out after {timeout_s} s waiting for {what}")

    def wait_type(self, name: str, timeout_s: float, cond: Callable[[Any], bool] = lambda m: True) -> Any:
        return self.wait(lambda m: m.get_type() == name and cond(m), timeout_s, name)

    def send(self, msg: Any) -> None:
        if self.peer is None:
            raise RuntimeError("no datagram from the vehicle yet")
        self.sock.sendto(vl.pack(self.mav, msg), self.peer)

    def send_raw(self, data: bytes) -> None:
        """Send bytes as they are (a foreign or hostile frame)."""
        if self.peer is None:
            raise RuntimeError("no datagram from the vehicle yet")
        self.sock.sendto(data, self.peer)

    def command(self, cmd: int, *params: float, timeout_s: float = 2.0) -> int:
        p = [*params, *([0.0] * (7 - len(params)))]
        self.send(self.mav.command_long_encode(self.system_id, 1, cmd, 0, *p))
        ack = self.wait_type("COMMAND_ACK", timeout_s, lambda m: m.command == cmd)
        return int(ack.result)

    def arm(self, timeout_s: float = 10.0) -> None:
        self.wait_type("SYS_STATUS", timeout_s, lambda m: bool(m.onboard_control_sensors_health
                                                               & M.MAV_SYS_STATUS_PREARM_CHECK))
        result = self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if result != M.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"arming refused (MAV_RESULT {result})")

    def setpoint(self, force_body_n: Sequence[float] = (0.0, 0.0, -1.0)) -> None:
        ms = round(self.clock() * 1000)
        self.send(vl.encode_force_setpoint(self.mav, ms, self.system_id, 1, force_body_n))
        self.setpoints_sent += 1

    def stream(self, duration_s: float, rate_hz: float = 10.0, force_body_n: Sequence[float] = (0.0, 0.0, -1.0),
               until: Callable[[], bool] | None = None) -> bool:
        """Send setpoints at ``rate_hz`` for ``duration_s`` (or until ``until()``); True if ``until`` fired."""
        period = 1.0 / rate_hz
        end = self.clock() + duration_s
        next_send = self.clock()
        while self.clock() < end:
            now = self.clock()
            if now >= next_send:
                self.setpoint(force_body_n)
                next_send += period
                if next_send < now:  # fell behind (loaded machine): do not burst
                    next_send = now + period
            self.pump(max(0.0, min(next_send, end) - self.clock()))
            if until is not None and until():
                return True
        return False
