"""The realtime emulator loop after a CPU stall: datagrams that waited in the socket count from their arrival.

Pure level: the :class:`plant_emulator.process.Emulator` loop runs on an injected clock with a scripted
link (no socket, no sleeping), so a stall is a jump of the clock while setpoints queue up. Plus one
in-process run on a real loopback socket whose stall is a real sleep (the kernel's receive stamps).
"""

from __future__ import annotations

import dataclasses
import socket
import threading
import time
from typing import Any, cast

import pytest
from pymavlink.dialects.v20 import common as M  # noqa: N812 - MAVLink's own constant names read best

from blimp import vehicle_link as vl
from plant_emulator.config import EmulatorConfig
from plant_emulator.process import Emulator, UdpLink

ARM_FORCE = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: arm without the pre-arm checks (no IMU yet)


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class ScriptedLink:
    """Datagrams arriving at scripted times; one stall: the clock jumps while the loop waits."""

    local_address = ("127.0.0.1", 0)

    def __init__(self, clock: FakeClock, arrivals: list[tuple[float, bytes]], stall_at_s: float,
                 stall_s: float) -> None:
        self.clock = clock
        self.arrivals = sorted(arrivals, key=lambda a: a[0])
        self.stall_at_s = stall_at_s
        self.stall_s = stall_s
        self.stalled = False
        self.sent = 0
        self.peers: dict[Any, float] = {}

    def wait_readable(self, timeout_s: float) -> bool:
        deadline = self.clock.t + max(0.0, timeout_s)
        horizon = deadline if self.stalled else min(deadline, self.stall_at_s)
        if self.arrivals and self.arrivals[0][0] <= horizon:
            self.clock.t = max(self.clock.t, self.arrivals[0][0] + 1e-7)  # woken just after the arrival
            return True
        if not self.stalled and self.stall_at_s <= deadline:  # the process is not scheduled for stall_s
            self.stalled = True
            self.clock.t = self.stall_at_s + self.stall_s
            return False
        self.clock.t = deadline + 1e-7  # a real wait always overshoots a little
        return False

    def receive_all_stamped(self) -> list[tuple[bytes, float]]:
        out = []
        while self.arrivals and self.arrivals[0][0] <= self.clock.t:
            t, data = self.arrivals.pop(0)
            out.append((data, t))
        return out

    def receive_all(self) -> list[bytes]:
        return [d for d, _ in self.receive_all_stamped()]

    def send(self, datagrams: Any) -> None:
        self.sent += len(list(datagrams))

    def close(self) -> None:
        pass


def _setpoints(times_s: list[float], force: tuple[float, float, float] = (0.5, 0.0, -1.0)) -> list[tuple[float, bytes]]:
    mav = M.MAVLink(None, 255, vl.GCS_COMPONENT_ID)
    return [(t, vl.pack(mav, vl.encode_force_setpoint(mav, round(t * 1000), 1, 1, force))) for t in times_s]


def _arm(emu: Emulator) -> None:
    mav = M.MAVLink(None, 255, vl.GCS_COMPONENT_ID)
    emu.vehicle.receive(vl.pack(mav, mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1,
                                                             ARM_FORCE, 0, 0, 0, 0, 0)), emu.sim.t_ns)
    assert emu.vehicle.armed


def _fly(arrivals: list[tuple[float, bytes]], stall_at_s: float, stall_s: float, duration_s: float = 3.0) -> Emulator:
    clock = FakeClock()
    link = ScriptedLink(clock, arrivals, stall_at_s, stall_s)
    cfg = EmulatorConfig(link_url="udpin:127.0.0.1:0", zenoh_enabled=False, status_period_s=0, duration_s=duration_s)
    emu = Emulator(cfg, cast(UdpLink, link), clock=clock)
    _arm(emu)
    advance = emu._advance
    emu.first_four_newton_step = None  # type: ignore[attr-defined]

    def logged_advance(n_steps: int, period_marker: bool = False) -> None:  # which force flies from which step
        if emu.first_four_newton_step is None and emu.vehicle.force_command_body_n(emu.sim.t_ns)[0] == 4.0:  # type: ignore[attr-defined]
            emu.first_four_newton_step = emu.sim.step_index  # type: ignore[attr-defined]
        advance(n_steps, period_marker)

    emu._advance = logged_advance  # type: ignore[method-assign]
    assert emu.run() == 0
    assert emu.sim.t_s == pytest.approx(duration_s)
    assert link.stalled
    return emu


SETPOINT_TIMES_S = [0.05 + 0.1 * k for k in range(30)]  # 10 Hz, a clean link


def test_a_stall_with_setpoints_queued_does_not_fail_safe() -> None:
    # the last setpoint before the stall is at 1.45 s; the stall lasts 1.52..1.97 s (45 missed physics
    # steps, inside the 0.5 s catch-up window): run before reading the socket, the catch-up reached
    # 1.97 s, 0.52 s after the last setpoint it had seen, and the failsafe (FS_CMD_TMO 0.5 s) fired
    emu = _fly(_setpoints(SETPOINT_TIMES_S), stall_at_s=1.52, stall_s=0.45)
    assert emu.counters["realtime_overruns"] == 0  # caught up, not dropped
    assert emu.vehicle.counters["failsafe_entries"] == 0
    assert not emu.vehicle.failsafe
    assert emu.vehicle.counters["setpoints_accepted"] == len(SETPOINT_TIMES_S)
    assert emu.vehicle.force_command_body_n(emu.sim.t_ns) == pytest.approx((0.5, 0.0, -1.0))


def test_a_setpoint_sent_during_the_stall_applies_from_its_arrival() -> None:
    # the force changes at 1.75 s, during the stall (1.52..1.97 s): the catch-up flies the old force until then
    before = _setpoints([t for t in SETPOINT_TIMES_S if t < 1.7], (0.0, 0.0, 0.0))
    after = _setpoints([t for t in SETPOINT_TIMES_S if t > 1.7], (4.0, 0.0, 0.0))
    emu = _fly(before + after, stall_at_s=1.52, stall_s=0.45, duration_s=2.0)
    assert emu.vehicle.counters["failsafe_entries"] == 0
    x = emu.sim.state
    assert x is not None
    # the first physics step under 4 N starts at the arrival (1.75 s, step 175): 0.25 s of it by 2.0 s
    assert emu.vehicle.force_command_body_n(emu.sim.t_ns) == pytest.approx((4.0, 0.0, 0.0))
    assert emu.first_four_newton_step == 175  # type: ignore[attr-defined]


def test_a_real_command_loss_still_fails_safe_through_a_stall() -> None:
    # the ground station stops at 1.45 s: nothing waits in the socket, so the catch-up fails safe
    emu = _fly(_setpoints([t for t in SETPOINT_TIMES_S if t < 1.5]), stall_at_s=1.52, stall_s=0.45)
    assert emu.vehicle.counters["failsafe_entries"] == 1
    assert emu.vehicle.failsafe


class StallingClock:
    """``time.monotonic`` that, once, sleeps ``stall_s`` of real time when it passes ``at_s`` (the stall)."""

    def __init__(self, at_s: float, stall_s: float) -> None:
        self.t0 = time.monotonic()
        self.at_s = at_s
        self.stall_s = stall_s
        self.stalled = threading.Event()

    def __call__(self) -> float:
        now = time.monotonic()
        if not self.stalled.is_set() and now - self.t0 >= self.at_s:
            self.stalled.set()
            time.sleep(self.stall_s)
            now = time.monotonic()
        return now


def test_a_stall_on_a_real_socket_with_setpoints_queued_does_not_fail_safe() -> None:
    """The kernel's receive stamps place the setpoints that waited in the socket during the stall.

    A 0.3 s command timeout and a 0.4 s stall (inside the 0.5 s catch-up window, so the missed steps
    are run): handled after the catch-up, the 20 Hz setpoints looked 0.4 s old and the vehicle failed safe.
    """
    clock = StallingClock(at_s=0.6, stall_s=0.4)
    cfg = dataclasses.replace(EmulatorConfig(link_url="udpin:127.0.0.1:0", zenoh_enabled=False, status_period_s=0),
                              duration_s=1.6, command_timeout_s=0.3)
    link = UdpLink(cfg.link)  # time.monotonic, as the emulator's clock reads it (the stall is in the loop)
    emu = Emulator(cfg, link, clock=clock)
    _arm(emu)
    stop = threading.Event()
    sent = []

    def gcs() -> None:  # a clean 20 Hz link
        mav = M.MAVLink(None, 255, vl.GCS_COMPONENT_ID)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            while not stop.is_set():
                sock.sendto(vl.pack(mav, vl.encode_force_setpoint(mav, 0, 1, 1, (0.5, 0.0, -1.0))), link.local_address)
                sent.append(time.monotonic())
                stop.wait(0.05)
        finally:
            sock.close()

    sender = threading.Thread(target=gcs, daemon=True)
    sender.start()
    try:
        assert emu.run() == 0
    finally:
        stop.set()
        sender.join(timeout=5.0)
        link.close()
    assert clock.stalled.is_set()
    assert emu.counters["realtime_overruns"] == 0
    assert emu.vehicle.counters["failsafe_entries"] == 0, emu.vehicle.counters
    assert emu.vehicle.counters["setpoints_accepted"] >= 20
