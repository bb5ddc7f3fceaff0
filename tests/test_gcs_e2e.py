"""End to end: ``blimp gcs`` with real processes over real sockets on 127.0.0.1.

* ``test_flight_through_bridge_and_emulator``: an in-test zenoh router, ``blimp emulator`` (lockstep,
  VICON on zenoh), ``blimp bridge`` (MAVLink 2 over UDP) and ``blimp gcs --clock sim``. The operator
  (this test) takes the control lock, queues three targets (take off to 2 m, then (3, 0, -2) and back
  over home at 1.5 m, (0, 0, -1.5), all at heading 0: along the hull's axis), arms; the controller is
  switched from PID to MPC mid-flight; then "land". Then it
  re-arms and the VICON feed is cut (the emulator publishes its markers under a separate key and
  this test relays them, as a VICON bridge would, until it stops): hold, then failsafe.
* ``test_realtime_watchdog_lock_estop_replay``: ``blimp gcs`` in real time fed by this test (VICON
  frames of a hull at rest, a fake vehicle status): control lock, arming, estop from anyone, stale
  VICON -> hold -> failsafe by the wall-clock watchdog, replay inputs command nothing.

Every process is started by the ``processes`` fixture and stopped by PID; every wait has a deadline.
Figures (arrival times and errors, step times, detection times, force jump at the switch) are logged
and written to ``gcs_e2e_figures.json`` in the test's tmp dir; only behaviour is asserted.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import Processes, blimp_command, free_udp_port, wait_for
from e2e_stack import RecordingRouter

from blimp import wire
from blimp.zenoh_session import REPLAY_ATTACHMENT

pytestmark = pytest.mark.e2e
log = logging.getLogger(__name__)

STARTUP_S = 120.0
"""gcs start (builds and reviews the MPC) and a cold numba cache on a shared 2-core machine."""
VID = "gcse2e"
VICON_SRC = "gcse2e_vicon"
OP = "tester"


class Zenoh(RecordingRouter):
    """An in-test zenoh router: records the vehicle's key space, publishes operator input, relays VICON."""

    def __init__(self) -> None:
        super().__init__(f"blimp/{VID}/gcs/**", VID,
                         (wire.OperatorCommand.TOPIC, wire.OperatorTargets.TOPIC, wire.VehicleStatus.TOPIC))
        self.relay_on = True
        self.relayed = 0
        self.last_relayed_stamp_ns = 0
        self.vicon_pub = self.session.declare_publisher(wire.key(VID, wire.ViconMarkers.TOPIC))
        self.subscribers.append(self.session.declare_subscriber(wire.key(VICON_SRC, wire.ViconMarkers.TOPIC),
                                                                self._relay))

    def _relay(self, sample: Any) -> None:
        if self.relay_on:
            payload = sample.payload.to_bytes()
            self.vicon_pub.put(payload)
            self.relayed += 1
            self.last_relayed_stamp_ns = json.loads(payload)["stamp_ns"]

    def of(self, cls: type) -> list[Any]:
        return [m for _, m in self.timed(cls)]

    def wait(self, cls: type, pred: Callable[[Any], bool], timeout_s: float, what: str, after: float = 0.0) -> Any:
        def find() -> Any:
            with self.lock:
                for t, m in self.received:
                    if t >= after and isinstance(m, cls) and pred(m):
                        return m
            return None
        return wait_for(find, timeout_s, what, poll_s=0.02)

    def command(self, action: str, argument: str = "", operator: str = OP, attachment: bytes | None = None) -> None:
        msg = wire.OperatorCommand(time.time_ns(), operator, action, argument)
        self.pubs[wire.OperatorCommand.TOPIC].put(wire.encode(msg), attachment=attachment)

    def targets(self, points: list[tuple[float, float, float]], yaws: list[float], action: str = "replace") -> None:
        msg = wire.OperatorTargets(time.time_ns(), OP, action, tuple(points), tuple(yaws))
        self.pubs[wire.OperatorTargets.TOPIC].put(wire.encode(msg))


@pytest.fixture
def zen() -> Any:
    z = Zenoh()
    try:
        yield z
    finally:
        z.close()


def start_gcs(processes: Processes, z: Zenoh, stats: Path, *extra: str) -> Any:
    return processes.start([*blimp_command(), "gcs", "--vehicle-id", VID, "--connect", z.endpoint, "--mode", "client",
                            "--stats-out", str(stats), *extra], name="gcs")


def wait_ready(processes: Processes, proc: Any, needle: str, timeout_s: float = STARTUP_S) -> None:
    def ready() -> bool:
        if proc.poll() is not None:
            raise AssertionError(f"process exited with {proc.returncode}:\n{processes.log_text(proc)[-3000:]}")
        return needle in processes.log_text(proc)
    wait_for(ready, timeout_s, needle, poll_s=0.05)


def state_of(z: Zenoh, state: str, timeout_s: float, what: str, after: float = 0.0) -> Any:
    return z.wait(wire.SupervisorStatus, lambda s: s.state == state, timeout_s, what, after)


def arm_until_armed(z: Zenoh, timeout_s: float = 20.0) -> None:
    """Arm, repeated: the gcs refuses while the vehicle still reports armed (its disarm is on the way)."""
    t = time.monotonic()

    def armed() -> bool:
        z.command("arm")
        with contextlib.suppress(AssertionError):
            return bool(state_of(z, "armed", 0.5, "armed", t))
        return False
    wait_for(armed, timeout_s, "armed")


def dist(a: Any, b: Any) -> float:
    return float(np.linalg.norm(np.asarray(a, dtype=float) - np.asarray(b, dtype=float)))


def test_flight_through_bridge_and_emulator(processes: Processes, zen: Zenoh, tmp_path: Path) -> None:
    z = zen
    figures: dict[str, Any] = {}
    udp = free_udp_port()
    stats = tmp_path / "gcs_stats.json"
    t_start = time.monotonic()
    gcs = start_gcs(processes, z, stats, "--clock", "sim", "--controllers", "pid,mpc", "--controller", "pid")
    bridge = processes.start([*blimp_command(), "bridge", "--mavlink", f"udpin:127.0.0.1:{udp}", "--vehicle-id", VID,
                              "--connect", z.endpoint, "--mode", "client"], name="bridge")
    wait_ready(processes, bridge, "bridge ready")
    wait_ready(processes, gcs, "gcs ready")
    emulator = processes.start([*blimp_command(), "emulator", "--mavlink", f"udpout:127.0.0.1:{udp}", "--clock",
                                "lockstep", "--vehicle-id", VICON_SRC, "--connect", z.endpoint,
                                "--mode", "client", "--seed", "3", "--duration", "400"], name="emulator")
    s = z.wait(wire.SupervisorStatus, lambda s: s.link_ok and s.estimator_healthy, STARTUP_S,
               "gcs sees the link up and a healthy VICON estimate")
    assert s.state == "disarmed" and s.controllers == ("pid", "mpc")
    assert s.review[0] == "pass" and not s.review[1].startswith("fail"), s.review

    # an operator without the lock cannot arm
    t0 = time.monotonic()
    z.command("arm", operator="intruder")
    z.wait(wire.SupervisorStatus, lambda s: "does not hold the control lock" in s.reason, 10, "arm refused", t0)
    z.command("take_lock")
    z.wait(wire.SupervisorStatus, lambda s: s.lock_holder == OP, 10, "lock taken")
    # along the hull's axis (north, then back tail first): a sideways leg with a 90° heading change is
    # the hard case at hover for every controller (docs/controllers.md); the MPC once missed (3, 3) in 60 s
    targets = [(0.0, 0.0, -2.0), (3.0, 0.0, -2.0), (0.0, 0.0, -1.5)]
    z.targets(targets, [0.0, 0.0, 0.0])
    z.wait(wire.SupervisorStatus, lambda s: s.active_target_ned_m == targets[0] and len(s.queue_ned_m) == 2, 10,
           "targets queued")
    t_arm = time.monotonic()
    z.command("arm")
    armed = state_of(z, "armed", 20, "armed (vehicle confirmed through the bridge)", t_arm)
    arm_stamp = armed.stamp_ns
    assert z.wait(wire.VehicleCommand, lambda c: c.action == "arm", 1, "arm order").reason.startswith("arm by")

    # fly: the active target advances when each one is reached; switch to MPC when leg 2 starts
    z.wait(wire.SupervisorStatus, lambda s: s.active_target_ned_m == targets[2], 60, "second target reached")
    t_switch = time.monotonic()
    z.command("select_controller", "mpc")
    sw = z.wait(wire.SupervisorStatus, lambda s: s.controller == "mpc", 10, "controller switched", t_switch)
    assert "bumpless" in sw.reason
    z.wait(wire.StateEstimate, lambda e: dist(e.position_ned_m, targets[2]) < 0.3, 60, "at the third target",
           t_switch)
    hit3 = z.wait(wire.StateEstimate, lambda e: dist(e.position_ned_m, targets[2]) < 0.3, 1, "at the third target")
    z.wait(wire.StateEstimate, lambda e: e.stamp_ns > hit3.stamp_ns + 2_000_000_000, 30, "dwell at the third target")
    mpc_status = z.wait(wire.SupervisorStatus, lambda s: s.controller == "mpc" and len(s.predicted_ned_m) > 0, 10,
                        "MPC predictions in the status")
    assert all(math.isfinite(v) for p in mpc_status.predicted_ned_m for v in p)

    # arrivals (from the estimates: first time within 0.3 m of each target)
    est = z.of(wire.StateEstimate)
    arrivals = []
    for tgt in targets:
        hit = next((e for e in est if e.stamp_ns >= arm_stamp and dist(e.position_ned_m, tgt) < 0.3), None)
        assert hit is not None, f"never within 0.3 m of {tgt}"
        arrivals.append({"target_ned_m": tgt, "t_after_arm_s": (hit.stamp_ns - arm_stamp) * 1e-9})
    figures["arrivals"] = arrivals

    # the force never jumps by more than the slew limit (20 N/s at 10 Hz: 2 N per step), also at the switch
    forces = [f for f in z.of(wire.ForceCommand) if f.controller in ("pid", "mpc")]
    steps = [max(abs(a - b) for a, b in zip(f1.force_body_n, f0.force_body_n, strict=True))
             for f0, f1 in itertools.pairwise(forces)]
    i_sw = next(i for i, f in enumerate(forces) if f.controller == "mpc")
    jump = max(abs(a - b) for a, b in zip(forces[i_sw].force_body_n, forces[i_sw - 1].force_body_n, strict=True))
    figures["force_jump_at_switch_n"] = jump
    figures["max_force_step_n"] = max(steps)
    assert max(steps) <= 2.0 + 1e-9, max(steps)

    # land: descend to 0.2 m above home, then disarm
    t_land = time.monotonic()
    z.command("land")
    landed = state_of(z, "landed", 60, "landed", t_land)
    alt = [-e.position_ned_m[2] for e in z.of(wire.StateEstimate) if e.stamp_ns <= landed.stamp_ns][-1]
    figures["landed_altitude_m"] = alt
    assert alt < 0.5
    z.wait(wire.VehicleCommand, lambda c: c.action == "disarm" and c.reason == "landed", 5, "disarm on landing")

    # re-arm on the ground, then cut VICON: hold, then failsafe (zero force, disarm)
    arm_until_armed(z)
    z.relay_on = False
    t_cut = time.monotonic()
    cut_stamp = z.last_relayed_stamp_ns
    hold = state_of(z, "hold", 20, "hold after the VICON cut", t_cut)
    fs = state_of(z, "failsafe", 20, "failsafe after the VICON cut", t_cut)
    assert "stale" in hold.reason and "stale" in fs.reason
    figures["vicon_cut_to_hold_s_sim"] = (hold.stamp_ns - cut_stamp) * 1e-9
    figures["vicon_cut_to_failsafe_s_sim"] = (fs.stamp_ns - cut_stamp) * 1e-9
    z.wait(wire.VehicleCommand, lambda c: c.action == "disarm" and "stale" in c.reason, 5, "disarm on failsafe")

    (tmp_path / "estimates.json").write_text(json.dumps([[e.stamp_ns, *e.position_ned_m, e.healthy]
                                                         for e in z.of(wire.StateEstimate)]))
    for p in (gcs, bridge, emulator):
        assert Processes.stop(p) == 0, processes.log_text(p)[-2000:]
    summary = json.loads(stats.read_text())
    figures["step_time_ms"] = summary["step_time_ms"]
    figures["gcs_arrivals"] = [{k: a[k] for k in ("target_ned_m", "kind", "error_m")} |
                               {"reached_after_activation_s": (a["reached_ns"] - a["activated_ns"]) * 1e-9}
                               for a in summary["arrivals"]]
    figures["wall_s"] = time.monotonic() - t_start
    assert {"pid", "mpc"} <= set(summary["step_time_ms"])
    (tmp_path / "gcs_e2e_figures.json").write_text(json.dumps(figures, indent=1))
    log.warning("gcs e2e figures: %s", json.dumps(figures))
    assert [a["kind"] for a in summary["arrivals"]][-1] == "land"


class FakeVehicle:
    """VICON frames of a hull at rest (100 Hz) and a vehicle status (5 Hz) that follows the arm/disarm orders."""

    def __init__(self, z: Zenoh, position_ned_m: tuple[float, float, float] = (0.0, 0.0, -1.0)) -> None:
        from plant_emulator.sensors import ViconConfig

        vc = ViconConfig()
        self.names = tuple(vc.marker_names)
        self.markers = tuple(tuple(float(p + b) for p, b in zip(position_ned_m, m, strict=True))
                             for m in vc.marker_positions_frd_m)
        self.z = z
        self.vicon_on = True
        self.attachment: bytes | None = None
        self.armed = False
        self.last_frame_wall = 0.0
        self._stop = threading.Event()
        self._frame = 0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5)

    def _run(self) -> None:
        z = self.z
        next_status = 0.0
        seen_cmds = 0
        while not self._stop.wait(0.01):
            now = time.monotonic()
            if self.vicon_on:
                self._frame += 1
                msg = wire.ViconMarkers(time.monotonic_ns(), self._frame, self.names, self.markers)  # type: ignore[arg-type]
                z.vicon_pub.put(wire.encode(msg), attachment=self.attachment)
                self.last_frame_wall = now
            cmds = z.of(wire.VehicleCommand)
            changed = False
            for c in cmds[seen_cmds:]:
                changed = changed or self.armed != (c.action == "arm")
                self.armed = c.action == "arm"
            seen_cmds = len(cmds)
            if now >= next_status or changed:
                next_status = now + 0.2
                st = wire.VehicleStatus(time.monotonic_ns(), True, 0.1, self.armed, 4, False, math.nan, math.nan, "",
                                        0, 0, False)
                z.pubs[wire.VehicleStatus.TOPIC].put(wire.encode(st))


def test_realtime_watchdog_lock_estop_replay(processes: Processes, zen: Zenoh, tmp_path: Path) -> None:
    z = zen
    figures: dict[str, Any] = {}
    gcs = start_gcs(processes, z, tmp_path / "stats.json", "--controllers", "pid")
    wait_ready(processes, gcs, "gcs ready")
    vehicle = FakeVehicle(z)
    vehicle.start()
    try:
        z.wait(wire.SupervisorStatus, lambda s: s.link_ok and s.estimator_healthy, 20, "healthy estimate, link up")
        est = z.wait(wire.StateEstimate, lambda e: e.healthy, 5, "an estimate")
        assert dist(est.position_ned_m, (0.0, 0.0, -1.0)) < 0.01

        # control lock: only the holder arms
        t = time.monotonic()
        z.command("arm")
        z.wait(wire.SupervisorStatus, lambda s: "does not hold the control lock" in s.reason, 5, "arm refused", t)
        assert not z.of(wire.VehicleCommand)
        z.command("take_lock")
        z.wait(wire.SupervisorStatus, lambda s: s.lock_holder == OP, 5, "lock taken")
        z.command("take_lock", operator="other")
        z.wait(wire.SupervisorStatus, lambda s: "held by tester" in s.reason, 5, "second lock refused")
        t = time.monotonic()
        z.command("arm")
        state_of(z, "armed", 10, "armed", t)
        f = z.wait(wire.ForceCommand, lambda f: f.controller == "pid", 5, "force commands from pid", t)
        assert f.ok and all(abs(v) <= 5.0 for v in f.force_body_n)

        # estop from anyone: zero force and disarm at once; arming refused until the holder resets it
        t = time.monotonic()
        z.command("estop", operator="bystander")
        state_of(z, "estop", 5, "estop", t)
        z.wait(wire.ForceCommand, lambda f: f.force_body_n == (0.0, 0.0, 0.0), 5, "zero force", t)
        z.wait(wire.VehicleCommand, lambda c: c.action == "disarm" and "estop" in c.reason, 5, "disarm", t)
        t = time.monotonic()
        z.command("arm")
        z.wait(wire.SupervisorStatus, lambda s: "estop" in s.reason and "refused" in s.reason, 5, "arm refused", t)
        z.command("reset_estop")
        state_of(z, "disarmed", 5, "estop reset", t)

        # stale VICON in real time: hold after 0.3 s, failsafe after 1 s (wall-clock watchdog)
        wait_for(lambda: not vehicle.armed, 5, "fake vehicle disarmed")
        arm_until_armed(z)
        vehicle.vicon_on = False
        time.sleep(0.05)  # let the publisher thread notice
        t_cut = vehicle.last_frame_wall
        hold = state_of(z, "hold", 5, "hold", t_cut)
        fs = state_of(z, "failsafe", 5, "failsafe", t_cut)
        t_hold = next(t for t, s in z.timed(wire.SupervisorStatus) if s is hold)
        t_fs = next(t for t, s in z.timed(wire.SupervisorStatus) if s is fs)
        figures["realtime_vicon_cut_to_hold_s"] = t_hold - t_cut
        figures["realtime_vicon_cut_to_failsafe_s"] = t_fs - t_cut
        assert t_hold - t_cut >= 0.3 and t_fs - t_cut >= 1.0
        assert "stale" in hold.reason and "stale" in fs.reason
        z.wait(wire.VehicleCommand, lambda c: c.action == "disarm" and "stale" in c.reason, 5, "disarm", t_cut)

        # replay input: the gcs commands nothing any more
        vehicle.attachment = REPLAY_ATTACHMENT
        vehicle.vicon_on = True
        t = time.monotonic()
        z.wait(wire.SupervisorStatus, lambda s: s.replay and s.estimator_healthy and s.estimate_age_s < 0.2, 20,
               "replay seen, estimate fresh", t)
        n_force, n_cmd = len(z.of(wire.ForceCommand)), len(z.of(wire.VehicleCommand))
        t = time.monotonic()
        z.command("arm")
        z.wait(wire.SupervisorStatus, lambda s: s.reason.startswith("disarmed -> disarmed: arming"), 5,
               "arming accepted by the supervisor", t)
        time.sleep(0.5)  # the absence of commands: a short fixed window is the only way to observe it
        assert len(z.of(wire.ForceCommand)) == n_force and len(z.of(wire.VehicleCommand)) == n_cmd
        assert Processes.stop(gcs) == 0
    finally:
        vehicle.stop()
    log.warning("gcs realtime figures: %s", json.dumps(figures))
    (tmp_path / "gcs_e2e_figures.json").write_text(json.dumps(figures, indent=1))
