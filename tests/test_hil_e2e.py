"""The issue's HIL flight, with every process real: router, emulator, fault proxy, bridge, gcs, recorder.

Take off to a hover, fly to two targets, switch controller in flight, survive a command-link cut
(failsafe seen in telemetry and in the log), land; then the MCAP log holds every topic with its
schema, and replaying it reproduces the recorded messages byte for byte.
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest
from conftest import Processes, blimp_command, free_tcp_port, free_udp_port, wait_for
from mcap.reader import SeekingReader

from blimp import wire
from blimp.zenoh_session import REPLAY_ATTACHMENT, open_session
from gcs.missions import LEG_YAWS_RAD, LEGS_NED_M
from studies.fault_proxy import FaultProxy, FaultSpec

pytestmark = pytest.mark.e2e
VEHICLE = "hil"
OPERATOR = "hil-test"
READY_S = 120.0


class Watch:
    """The test's view of the flight: latest messages per type, every supervisor transition, every force."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.latest: dict[type, Any] = {}
        self.states: list[tuple[str, str]] = []
        self.forces: list[wire.ForceCommand] = []
        self.vehicle_failsafe_seen = False
        self.link_lost_seen = False

    def on_sample(self, sample: Any) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes())
        except wire.WireError:
            return
        with self.lock:
            self.latest[type(msg)] = msg
            if isinstance(msg, wire.SupervisorStatus) and (not self.states or self.states[-1][0] != msg.state):
                self.states.append((msg.state, msg.reason))
            elif isinstance(msg, wire.ForceCommand):
                self.forces.append(msg)
            elif isinstance(msg, wire.VehicleStatus):
                self.vehicle_failsafe_seen |= msg.failsafe
                self.link_lost_seen |= not msg.link_ok

    def get(self, cls: type) -> Any:
        with self.lock:
            return self.latest.get(cls)

    def state(self) -> str:
        st = self.get(wire.SupervisorStatus)
        return "" if st is None else str(st.state)

    def distance_to(self, point: tuple[float, float, float]) -> float:
        est = self.get(wire.StateEstimate)
        return math.inf if est is None else math.dist(est.position_ned_m, point)


def _ready(processes: Processes, proc: Any, text: str, what: str) -> None:
    processes.ready(proc, text, what, READY_S)


def _recorded(path: Path) -> tuple[Any, list[tuple[str, bytes]]]:
    with path.open("rb") as f:
        reader = SeekingReader(f)
        summary = reader.get_summary()
        msgs = [(ch.topic, m.data) for _, ch, m in reader.iter_messages(log_time_order=True)
                if ch.metadata.get("replay") != "1" and "view" not in ch.metadata]  # the wire, not Foxglove's view
    return summary, msgs


def test_hil_flight_two_targets_switch_link_cut_land_then_replay(processes: Processes, tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    zc = ["--connect", endpoint, "--mode", "client", "--vehicle-id", VEHICLE]
    vehicle_side, ground_side = free_udp_port(), free_udp_port()
    log_path = tmp_path / "flight.mcap"

    router = processes.start([*blimp_command(), "router", "--listen", endpoint], name="router")
    _ready(processes, router, "router listening", "router")
    emulator = processes.start([*blimp_command(), "emulator", "--mavlink", f"udpout:127.0.0.1:{vehicle_side}",
                                "--vehicle-id", VEHICLE, "--connect", endpoint, "--mode", "client",
                                "--seed", "7"], name="emulator")
    proxy = FaultProxy(("127.0.0.1", vehicle_side), ("127.0.0.1", ground_side))
    stop_proxy = threading.Event()
    proxy_thread = threading.Thread(target=proxy.serve, args=(stop_proxy,), daemon=True)
    proxy_thread.start()
    bridge = processes.start([*blimp_command(), "bridge", "--mavlink", f"udpin:127.0.0.1:{ground_side}", *zc],
                             name="bridge")
    gcs = processes.start([*blimp_command(), "gcs", "--controller", "mpc", *zc], name="gcs")
    recorder = processes.start([*blimp_command(), "log", "record", "--vehicle-id", VEHICLE, "--out", str(log_path),
                                "--connect", endpoint, "--mode", "client"], name="recorder")
    for proc, text, what in ((bridge, "bridge ready", "bridge"), (gcs, "gcs ready", "gcs"),
                             (recorder, "recording", "recorder")):
        _ready(processes, proc, text, what)

    session = open_session("client", connect=[endpoint])
    watch = Watch()
    sub = session.declare_subscriber(wire.key(VEHICLE, "**"), watch.on_sample)
    cmd_pub = session.declare_publisher(wire.key(VEHICLE, wire.OperatorCommand.TOPIC))
    tgt_pub = session.declare_publisher(wire.key(VEHICLE, wire.OperatorTargets.TOPIC))

    def command(action: str, argument: str = "") -> None:
        cmd_pub.put(wire.encode(wire.OperatorCommand(time.time_ns(), OPERATOR, action, argument)))

    def targets(*points: tuple[float, float, float], yaws: tuple[float, ...] = ()) -> None:
        tgt_pub.put(wire.encode(wire.OperatorTargets(time.time_ns(), OPERATOR, "replace", points,
                                                     yaws or tuple(math.nan for _ in points))))

    def fly_to(point: tuple[float, float, float], radius_m: float, timeout_s: float) -> None:
        wait_for(lambda: watch.distance_to(point) < radius_m, timeout_s,
                 f"arrival within {radius_m} m of {point} (distance {watch.distance_to(point):.2f} m, "
                 f"state {watch.state()})", poll_s=0.05)

    def arm_until_armed(timeout_s: float) -> None:
        """Arm as an operator would: ask, and ask again if the station refused (it says why in gcs/status)."""
        deadline = time.monotonic() + timeout_s
        while not (watch.state() == "armed" and watch.get(wire.VehicleStatus).armed):
            assert time.monotonic() < deadline, f"not armed after {timeout_s} s: {watch.states[-3:]}"
            command("arm")
            time.sleep(1.0)  # one arm request per second, like a patient operator

    try:
        # telemetry flows: the bridge sees the vehicle, the gcs estimates from VICON
        wait_for(lambda: (watch.get(wire.VehicleStatus) is not None and watch.get(wire.VehicleStatus).link_ok
                          and watch.get(wire.StateEstimate) is not None and watch.get(wire.StateEstimate).healthy),
                 30.0, "vehicle link up and a healthy estimate")
        command("take_lock")
        wait_for(lambda: watch.get(wire.SupervisorStatus) is not None
                 and watch.get(wire.SupervisorStatus).lock_holder == OPERATOR, 10.0, "the control lock")
        wait_for(lambda: (watch.get(wire.SupervisorStatus).link_ok
                          and watch.get(wire.SupervisorStatus).estimator_healthy),
                 10.0, "the ground station to see the link and a healthy estimate")
        arm_until_armed(15.0)

        # take off with the MPC, then two targets; switch MPC -> PID on the way
        hover = (0.0, 0.0, -2.0)
        targets(hover)
        fly_to(hover, 0.3, 60.0)
        first, second = LEGS_NED_M  # north, then back tail first (along the hull's axis)
        targets(first, second, yaws=LEG_YAWS_RAD)  # a heading per leg, as an operator sets it
        fly_to(first, 0.6, 60.0)
        with watch.lock:
            n_before = len(watch.forces)
        command("select_controller", "pid")
        wait_for(lambda: watch.get(wire.SupervisorStatus).controller == "pid", 5.0, "the switch to pid")
        wait_for(lambda: len(watch.forces) > n_before + 10, 5.0, "commands after the switch")
        with watch.lock:
            around = watch.forces[max(0, n_before - 5):n_before + 10]
        assert {f.controller for f in around} == {"pid", "mpc"}
        jumps = [(f1.controller != f0.controller,
                  max(abs(a - b) for a, b in zip(f0.force_body_n, f1.force_body_n, strict=True)))
                 for f0, f1 in itertools.pairwise(around)]
        at_switch = [j for switched, j in jumps if switched]
        assert at_switch and at_switch[0] < 1.0, jumps  # bumpless: the new law continues from the old force
        assert max(j for _, j in jumps) <= 2.0 + 1e-6, jumps  # never beyond the 20 N/s slew limit at 10 Hz
        fly_to(second, 0.6, 60.0)

        # cut the command link both ways: the vehicle fails safe, the bridge and gcs see it
        proxy.set_faults(up=FaultSpec(drop_all=True), down=FaultSpec(drop_all=True))
        t_cut = time.monotonic()
        wait_for(lambda: watch.link_lost_seen, 5.0, "the bridge to report the link lost")
        t_lost = time.monotonic() - t_cut
        wait_for(lambda: watch.state() in ("failsafe", "hold"), 5.0, "the supervisor to hold or fail safe")
        proxy.set_faults(up=FaultSpec(), down=FaultSpec())
        wait_for(lambda: watch.get(wire.VehicleStatus).link_ok, 10.0, "the link back")
        assert t_lost < 3.0

        # recover (re-arm if the supervisor disarmed), then land
        if watch.state() != "armed":
            wait_for(lambda: watch.state() in ("disarmed", "failsafe") and not watch.get(wire.VehicleStatus).armed,
                     15.0, "the supervisor's disarm to reach the vehicle")
            arm_until_armed(20.0)
        command("land")
        wait_for(lambda: watch.state() == "landed" and not watch.get(wire.VehicleStatus).armed, 90.0,
                 "landed and the vehicle disarmed", poll_s=0.1)
        est = watch.get(wire.StateEstimate)
        assert -est.position_ned_m[2] < 0.6, est.position_ned_m
    finally:
        sub.undeclare()
        session.close()
        stop_proxy.set()

    for proc in (gcs, bridge, emulator):
        assert Processes.stop(proc) == 0, processes.log_text(proc)[-3000:]
    assert Processes.stop(recorder) == 0, processes.log_text(recorder)[-3000:]
    proxy_thread.join(timeout=5)
    proxy.close()

    # the log: every topic, each with its schema; the failsafe is in it
    summary, recorded = _recorded(log_path)
    topics = {t for t, _ in recorded}
    for cls in (wire.ViconMarkers, wire.ImuSample, wire.GpsFix, wire.AltimeterSample, wire.VehicleAttitude,
                wire.VehicleStatus, wire.StateEstimate, wire.Reference, wire.ForceCommand, wire.VehicleCommand,
                wire.SupervisorStatus, wire.OperatorCommand, wire.OperatorTargets):
        assert wire.key(VEHICLE, cls.TOPIC) in topics, cls.__name__
    schema_names = {s.name for s in summary.schemas.values()}
    # every wire type but the lockstep clock and NedOrigin (the GPS/IMU estimate's geodetic home: outdoors only)
    assert set(wire.MESSAGE_TYPES) - {"SimClock", "NedOrigin"} <= schema_names
    statuses = [wire.decode(d) for t, d in recorded if t == wire.key(VEHICLE, wire.SupervisorStatus.TOPIC)]
    assert any(s.state in ("failsafe", "hold") for s in statuses)
    vehicle = [wire.decode(d) for t, d in recorded if t == wire.key(VEHICLE, wire.VehicleStatus.TOPIC)]
    assert any(not v.link_ok for v in vehicle)

    # replay into the (now quiet) router: the same bytes on the same keys, in order
    got: dict[str, list[bytes]] = defaultdict(list)
    atts: set[bytes | None] = set()
    lock = threading.Lock()

    def on_replayed(sample: Any) -> None:
        att = sample.attachment
        with lock:
            got[str(sample.key_expr)].append(sample.payload.to_bytes())
            atts.add(None if att is None else att.to_bytes())

    session = open_session("client", connect=[endpoint])
    try:
        sub = session.declare_subscriber(wire.key(VEHICLE, "**"), on_replayed)
        replay = processes.start([*blimp_command(), "replay", str(log_path), "--max", "--connect", endpoint,
                                  "--mode", "client"], name="replay")
        assert replay.wait(timeout=120) == 0, processes.log_text(replay)[-3000:]
        wait_for(lambda: sum(len(v) for v in got.values()) >= len(recorded), 10.0, "every replayed sample")
        want: dict[str, list[bytes]] = defaultdict(list)
        for t, d in recorded:
            want[t].append(d)
        with lock:
            assert dict(got) == dict(want)  # byte for byte, per key in order
            assert atts == {REPLAY_ATTACHMENT}
        sub.undeclare()
    finally:
        session.close()
