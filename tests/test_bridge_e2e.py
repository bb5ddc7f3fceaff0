"""End to end: ``blimp bridge`` between a real ``blimp emulator`` (UDP MAVLink 2) and zenoh (an in-test router).

Every process is started by the ``processes`` fixture and stopped by PID; every wait has a deadline. Figures
(rates, latencies, detection times) are logged, not asserted as speeds.
"""

from __future__ import annotations

import json
import logging
import math
import os
import select
import signal
import socket
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from conftest import Processes, blimp_command, free_udp_port, wait_for
from e2e_stack import RecordingRouter
from pymavlink.dialects.v20 import common as M  # noqa: N812 - MAVLink's own constant names read best

from blimp import vehicle_link as vl
from blimp import wire
from blimp.zenoh_session import REPLAY_ATTACHMENT

pytestmark = pytest.mark.e2e
log = logging.getLogger(__name__)

STARTUP_S = 20.0
VID = "e2e"
HOME = (47.397742, 8.545594, 488.0)


class Zenoh(RecordingRouter):
    """An in-test zenoh router that records every message of the vehicle's key space and publishes commands."""

    def __init__(self, vehicle_id: str = VID) -> None:
        super().__init__(f"blimp/{vehicle_id}/**", vehicle_id, (wire.ForceCommand.TOPIC, wire.VehicleCommand.TOPIC))

    of = RecordingRouter.timed

    def wait(self, cls: type, pred: Callable[[Any], bool], timeout_s: float, what: str,
             since: float = 0.0) -> tuple[float, Any]:
        def found() -> tuple[float, Any] | None:
            return next(((t, m) for t, m in self.of(cls, since) if pred(m)), None)

        result = wait_for(found, timeout_s, what)
        assert result is not None
        return result

    def publish(self, msg: Any, attachment: bytes | None = None) -> None:
        if attachment is None:
            self.pubs[msg.TOPIC].put(wire.encode(msg))
        else:
            self.pubs[msg.TOPIC].put(wire.encode(msg), attachment=attachment)


@pytest.fixture
def zenoh_router() -> Any:
    z = Zenoh()
    try:
        yield z
    finally:
        z.close()


def start_bridge(processes: Processes, z: Zenoh, udp_port: int, *extra: str, name: str = "bridge") -> Any:
    proc = processes.start([*blimp_command(), "bridge", "--mavlink", f"udpin:127.0.0.1:{udp_port}",
                            "--connect", z.endpoint, "--mode", "client", "--vehicle-id", z.vehicle_id, *extra],
                           name=name)
    wait_for(lambda: "bridge ready:" in processes.log_text(proc) or proc.poll() is not None, STARTUP_S,
             "the bridge's readiness line")
    assert proc.poll() is None, processes.log_text(proc)
    return proc


def start_emulator(processes: Processes, z: Zenoh, udp_port: int, *extra: str, name: str = "emulator") -> Any:
    return processes.start([*blimp_command(), "emulator", "--mavlink", f"udpout:127.0.0.1:{udp_port}",
                            "--connect", z.endpoint, "--mode", "client", "--vehicle-id", z.vehicle_id,
                            "--duration", "300", *extra], name=name)


def centroid(m: wire.ViconMarkers) -> tuple[float, float, float]:
    visible = [p for p in m.positions_ned_m if not any(math.isnan(c) for c in p)]
    return tuple(sum(p[i] for p in visible) / len(visible) for i in range(3))  # type: ignore[return-value]


def rate_hz(samples: list[tuple[float, Any]]) -> float:
    if len(samples) < 2:
        return 0.0
    return (len(samples) - 1) / (samples[-1][0] - samples[0][0])


def force_cmd(f: tuple[float, float, float], ok: bool = True) -> wire.ForceCommand:
    return wire.ForceCommand(time.monotonic_ns(), f, "e2e", ok)


# ------------------------------------------------------------------------------------------------


def test_telemetry_arm_fly_failsafe_link_loss_and_replay_refusal(processes: Processes, zenoh_router: Zenoh) -> None:
    z = zenoh_router
    port = free_udp_port()
    bridge = start_bridge(processes, z, port)
    emulator = start_emulator(processes, z, port)

    # telemetry arrives with sane values
    z.wait(wire.VehicleStatus, lambda s: s.link_ok, STARTUP_S, "link_ok from the bridge")
    t0 = time.monotonic() + 0.5  # after the stream requests took effect
    wait_for(lambda: len(z.of(wire.GpsFix, t0)) >= 5, 5.0, "5 GPS fixes")
    t1 = time.monotonic()
    window = {cls: z.of(cls, t0) for cls in (wire.ImuSample, wire.GpsFix, wire.AltimeterSample,
                                              wire.VehicleAttitude, wire.VehicleStatus, wire.ViconMarkers)}
    window = {cls: [(t, m) for t, m in v if t <= t1] for cls, v in window.items()}
    rates = {cls.__name__: rate_hz(v) for cls, v in window.items() if cls is not wire.VehicleStatus}
    log.info("rates on zenoh at rest (wall): " + ", ".join(f"{k} {v:.1f} Hz" for k, v in rates.items()))
    assert all(len(v) >= 3 for cls, v in window.items() if cls is not wire.VehicleStatus)  # every topic flows
    imus = [m for _, m in window[wire.ImuSample]]
    az = statistics.fmean(m.accel_frd_m_s2[2] for m in imus)
    log.info(f"IMU at rest: mean accel FRD = ({statistics.fmean(m.accel_frd_m_s2[0] for m in imus):.3f}, "
             f"{statistics.fmean(m.accel_frd_m_s2[1] for m in imus):.3f}, {az:.3f}) m/s² over {len(imus)} samples")
    assert -10.3 < az < -9.3  # specific force: about -g on body z
    imu_stamps = [m.stamp_ns for m in imus]
    assert imu_stamps == sorted(imu_stamps)
    stamp_span_s = (imu_stamps[-1] - imu_stamps[0]) * 1e-9
    assert (len(imu_stamps) - 1) / stamp_span_s == pytest.approx(100.0, rel=0.05)  # the vehicle's time stamps
    att = window[wire.VehicleAttitude][-1][1]
    assert all(abs(a) < 0.05 for a in att.attitude_rpy_rad[:2])  # initial state: level, on the ground
    gps = window[wire.GpsFix][-1][1]
    assert gps.fix_type == 3 and gps.valid_at_ns < gps.stamp_ns
    assert gps.lat_deg == pytest.approx(HOME[0], abs=5e-5) and gps.lon_deg == pytest.approx(HOME[1], abs=5e-5)
    assert gps.alt_m == pytest.approx(HOME[2], abs=10.0)
    alt = window[wire.AltimeterSample][-1][1]
    # on the ground: "too close" (DISTANCE_SENSOR min - 1 cm, valid), not "no reading"
    assert (alt.min_distance_m, alt.max_distance_m) == (0.2, 7.0) and alt.distance_m == pytest.approx(0.19)
    # VICON (the emulator's) and the IMU (via the bridge) share one time base: the vehicle's simulated time
    vicon = window[wire.ViconMarkers][-1][1]
    assert abs(vicon.stamp_ns - imus[-1].stamp_ns) < 300_000_000
    status = window[wire.VehicleStatus][-1][1]
    assert status.link_ok and not status.armed and not status.failsafe and status.battery_voltage_v > 11.0

    # arm over zenoh
    t_arm = time.monotonic()
    z.publish(wire.VehicleCommand(0, "arm", "e2e"))
    t_armed, _ = z.wait(wire.VehicleStatus, lambda s: s.armed, 5.0, "armed", since=t_arm)
    log.info(f"arm round trip (zenoh -> bridge -> vehicle -> heartbeat -> zenoh): {(t_armed - t_arm) * 1e3:.1f} ms")

    # force commands at 10 Hz move it: forward and up
    start = centroid(z.of(wire.ViconMarkers)[-1][1])
    t_fly = time.monotonic()
    sent = 0
    t_last_cmd = t_fly
    while time.monotonic() < t_fly + 4.0:
        z.publish(force_cmd((2.0, 0.0, -3.5)))
        t_last_cmd = time.monotonic()
        sent += 1
        time.sleep(0.1)
    end = centroid(z.of(wire.ViconMarkers)[-1][1])
    flight_t = z.of(wire.VehicleStatus, t_fly + 0.3)
    flight = [m for _, m in flight_t]
    log.info(f"VehicleStatus during the flight: {rate_hz(flight_t):.2f} Hz")
    assert flight and all(s.armed and not s.failsafe for s in flight)  # failsafe-free armed flight
    moved_n, moved_up = end[0] - start[0], start[2] - end[2]
    log.info(f"{sent} force commands in 4 s: moved north {moved_n:.2f} m, up {moved_up:.2f} m (VICON)")
    assert moved_up > 0.3 and moved_n > 0.1
    assert any(not math.isnan(a.distance_m) and a.distance_m > 0.3 for _, a in z.of(wire.AltimeterSample, t_fly))
    # every one was forwarded
    z.wait(wire.VehicleStatus, lambda s: s.commands_sent == sent, 2.0, f"commands_sent == {sent}")

    # stop: the vehicle's command-loss failsafe shows on zenoh
    t_fs, fs = z.wait(wire.VehicleStatus, lambda s: s.failsafe, 3.0, "failsafe", since=t_last_cmd)
    log.info(f"failsafe on zenoh {(t_fs - t_last_cmd) * 1e3:.0f} ms after the last force command "
             "(vehicle timeout 500 ms)")
    assert fs.armed and fs.system_status == M.MAV_STATE_CRITICAL

    # a replayed force command is refused and counted
    z.publish(force_cmd((0.0, 0.0, -2.0)), attachment=REPLAY_ATTACHMENT)
    z.wait(wire.VehicleStatus, lambda s: s.replay_refused == 1, 3.0, "replay_refused == 1")
    assert z.of(wire.VehicleStatus)[-1][1].failsafe  # the refused command did not reach the vehicle

    # kill the vehicle: link lost within the timeout, force commands refused
    os.kill(emulator.pid, signal.SIGKILL)
    emulator.wait(5.0)
    t_kill = time.monotonic()
    t_lost, lost = z.wait(wire.VehicleStatus, lambda s: not s.link_ok, 5.0, "link_ok false", since=t_kill)
    log.info(f"link loss on zenoh {(t_lost - t_kill) * 1e3:.0f} ms after the emulator was killed (timeout 1.5 s), "
             f"heartbeat age {lost.heartbeat_age_s:.2f} s")
    assert lost.heartbeat_age_s >= 1.5
    commands_before = lost.commands_sent
    for _ in range(3):
        z.publish(force_cmd((1.0, 0.0, 0.0)))
    # restart it on the same port: the link comes back
    t_restart = time.monotonic()
    start_emulator(processes, z, port, name="emulator-restarted")
    t_back, back = z.wait(wire.VehicleStatus, lambda s: s.link_ok, STARTUP_S, "link back", since=t_restart)
    first_vicon = z.wait(wire.ViconMarkers, lambda m: True, STARTUP_S, "VICON from the new emulator",
                         since=t_restart)[0]
    log.info(f"link back {(t_back - t_restart) * 1e3:.0f} ms after the restart (first VICON frame of the new "
             f"emulator after {(first_vicon - t_restart) * 1e3:.0f} ms: process start-up)")
    assert back.commands_sent == commands_before and not back.armed  # nothing was sent while down; fresh vehicle
    imu_new = z.wait(wire.ImuSample, lambda m: True, 5.0, "IMU after restart", since=t_back)[1]
    assert imu_new.stamp_ns < 10_000_000_000  # the new vehicle's clock restarted at 0

    assert Processes.stop(bridge) == 0
    text = processes.log_text(bridge)
    assert "vehicle link lost" in text and "vehicle link back" in text and "force:replay=1" in text
    assert "force:link_down=3" in text


def test_force_command_latency_and_hostile_datagrams_with_a_raw_vehicle(processes: Processes,
                                                                        zenoh_router: Zenoh) -> None:
    """The test is the vehicle (raw pymavlink on a UDP socket): heartbeats in, setpoints out, timed."""
    z = zenoh_router
    port = free_udp_port()
    bridge = start_bridge(processes, z, port, "--no-stream-requests")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    mav = M.MAVLink(None, 1, 1)
    dec = vl.DatagramDecoder(M.MAVLink(None, 1, 1))

    def heartbeat() -> None:
        sock.sendto(vl.pack(mav, mav.heartbeat_encode(vl.MAV_TYPE_AIRSHIP, vl.MAV_AUTOPILOT, 0, 0,
                                                       M.MAV_STATE_STANDBY, 3)), ("127.0.0.1", port))

    def receive(timeout_s: float) -> list[tuple[float, Any]]:
        out: list[tuple[float, Any]] = []
        readable, _, _ = select.select([sock], [], [], timeout_s)
        while readable:
            data, _ = sock.recvfrom(65535)
            t = time.monotonic()
            out.extend((t, m) for m in dec.decode(data).messages)
            readable, _, _ = select.select([sock], [], [], 0)
        return out

    try:
        heartbeat()
        z.wait(wire.VehicleStatus, lambda s: s.link_ok, 5.0, "link_ok")
        for junk in (b"\x00" * 20, b"\xfd\x09garbage", bytes(range(256))):
            sock.sendto(junk, ("127.0.0.1", port))
        latencies = []
        got: list[tuple[float, Any]] = []
        next_hb = time.monotonic() + 0.5
        for i in range(50):
            if time.monotonic() >= next_hb:
                heartbeat()
                next_hb += 0.5
            t_pub = time.monotonic()
            z.publish(force_cmd((0.1 * (i % 10), 0.0, -1.0)))
            deadline = t_pub + 1.0
            while time.monotonic() < deadline:
                got = [x for x in receive(0.05) if x[1].get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
                if got:
                    break
            assert got, f"setpoint {i} did not arrive"
            latencies.append(got[0][0] - t_pub)
            assert got[0][1].afx == pytest.approx(0.1 * (i % 10), abs=1e-6)
            time.sleep(0.02)
        latencies.sort()
        log.info(f"force command zenoh publish -> MAVLink datagram at the vehicle: median "
                 f"{statistics.median(latencies) * 1e3:.2f} ms, p90 {latencies[int(0.9 * len(latencies))] * 1e3:.2f} "
                 f"ms, max {latencies[-1] * 1e3:.2f} ms over {len(latencies)}")
        # the bridge's own 1 Hz heartbeat (among whatever else it sends: its HOME_POSITION request, setpoints)
        hb: list[Any] = []
        hb_deadline = time.monotonic() + 2.5
        while not hb and time.monotonic() < hb_deadline:
            hb = [m for _, m in receive(0.2) if m.get_type() == "HEARTBEAT"]
        assert hb and hb[0].type == M.MAV_TYPE_GCS and hb[0].get_srcSystem() == 255
    finally:
        sock.close()
    assert Processes.stop(bridge) == 0
    text = processes.log_text(bridge)
    assert "rejected datagram" in text and "bridge stopped" in text


def test_signing_same_key_arms_a_different_key_cannot(processes: Processes, zenoh_router: Zenoh,
                                                      tmp_path: Path) -> None:
    z = zenoh_router
    port = free_udp_port()
    key_file, wrong_file = tmp_path / "blimp.key", tmp_path / "wrong.key"
    key_file.write_text(bytes(range(100, 132)).hex())
    wrong_file.write_bytes(bytes(range(32)))  # raw 32-byte format
    emulator = start_emulator(processes, z, port, "--signing-key", str(key_file))
    wrong = start_bridge(processes, z, port, "--signing-key", str(wrong_file), name="bridge-wrong-key")
    wait_for(lambda: z.of(wire.ViconMarkers), STARTUP_S, "the emulator up (VICON on zenoh)")
    t = time.monotonic()
    wait_for(lambda: "bad_signature=" in processes.log_text(wrong), 5.0, "bad signatures counted by the bridge")
    for _ in range(3):
        z.publish(wire.VehicleCommand(0, "arm", "wrong key"))
        time.sleep(0.3)
    assert all(not s.link_ok and not s.armed and s.signing for _, s in z.of(wire.VehicleStatus, t))
    assert Processes.stop(wrong) == 0
    wait_for(lambda: "bad_signature=" in processes.log_text(emulator), 5.0,
             "the emulator counting the wrong key's heartbeats")
    assert "ARMED" not in processes.log_text(emulator)

    right = start_bridge(processes, z, port, "--signing-key", str(key_file), name="bridge-right-key")
    t = time.monotonic()
    z.wait(wire.VehicleStatus, lambda s: s.link_ok and s.signing, 5.0, "signed link up", since=t)
    z.publish(wire.VehicleCommand(0, "arm", "right key"))
    z.wait(wire.VehicleStatus, lambda s: s.armed, 5.0, "armed with the right key", since=t)
    assert Processes.stop(right) == 0
    text = processes.log_text(right)
    assert "arm: COMMAND_ACK ACCEPTED" in text and "unsigned" not in text and "bad_signature" not in text


def test_udpout_layout_the_bridge_heartbeat_lets_a_listening_vehicle_find_it_again(processes: Processes,
                                                                                   zenoh_router: Zenoh) -> None:
    """The vehicle listens (emulator --mavlink udpin) and answers whoever sends: only the bridge's heartbeat
    makes it talk, after a restart too."""
    z = zenoh_router
    port = free_udp_port()
    vehicle_link = ["--mavlink", f"udpin:127.0.0.1:{port}"]
    emulator = start_emulator(processes, z, port, *vehicle_link)
    bridge = processes.start([*blimp_command(), "bridge", "--mavlink", f"udpout:127.0.0.1:{port}", "--connect",
                              z.endpoint, "--mode", "client", "--vehicle-id", z.vehicle_id], name="bridge-udpout")
    z.wait(wire.VehicleStatus, lambda s: s.link_ok, STARTUP_S, "link_ok (udpout)")
    z.publish(wire.VehicleCommand(0, "arm", "udpout"))
    z.wait(wire.VehicleStatus, lambda s: s.armed, 5.0, "armed (udpout)")
    emulator.send_signal(signal.SIGKILL)
    emulator.wait(5.0)
    t_kill = time.monotonic()
    t_lost, _ = z.wait(wire.VehicleStatus, lambda s: not s.link_ok, 5.0, "link lost (udpout)", since=t_kill)
    start_emulator(processes, z, port, *vehicle_link, name="emulator-restarted")
    _, back = z.wait(wire.VehicleStatus, lambda s: s.link_ok, STARTUP_S, "link back (udpout)", since=t_lost)
    assert not back.armed  # a fresh vehicle
    assert Processes.stop(bridge) == 0


FAKE_VICON = '''\
"""A stand-in for the pyvicon_datastream wrapper: one subject, three markers, 100 frames/s, z-up mm."""
import enum
import time


class Result(enum.Enum):
    Success = 2
    ClientConnectionFailed = 6
    NoFrame = 10


class StreamMode(enum.Enum):
    ClientPull = 0


class PyViconDatastream:
    def __init__(self):
        self.n = 0
        self.t = time.monotonic()

    def connect(self, ip):
        return Result.Success if ip == "vicon.test:801" else Result.ClientConnectionFailed

    def enable_marker_data(self):
        return Result.Success

    def set_stream_mode(self, mode):
        return Result.Success

    def get_frame(self):
        time.sleep(max(0.0, self.t + 0.01 - time.monotonic()))
        self.t += 0.01
        self.n += 1
        return Result.Success

    def get_frame_number(self):
        return 5000 + self.n

    def get_latency_total(self):
        return 0.003

    def get_subject_count(self):
        return 1

    def get_subject_name(self, index):
        return "blimp"

    def get_marker_count(self, name):
        return 3

    def get_marker_name(self, name, index):
        return ("front", "left", "right")[index]

    def get_marker_global_translation(self, subject, marker):
        if marker == "left" and self.n % 10 == 0:
            return None  # occluded every tenth frame
        return {"front": [1500.0, 0.0, 2000.0], "left": [0.0, 400.0, 1900.0], "right": [0.0, -400.0, 1900.0]}[marker]

    def disconnect(self):
        return Result.Success
'''


def test_vicon_only_bridge_publishes_markers_in_ned_metres(processes: Processes, zenoh_router: Zenoh,
                                                            tmp_path: Path) -> None:
    """``blimp bridge --no-mavlink --vicon HOST`` as a real process, with a fake DataStream wrapper module."""
    z = zenoh_router
    pkg = tmp_path / "fake" / "pyvicon_datastream"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(FAKE_VICON)
    env = {"PYTHONPATH": os.pathsep.join([str(tmp_path / "fake"), os.environ.get("PYTHONPATH", "")])}
    proc = processes.start([*blimp_command(), "bridge", "--no-mavlink", "--vicon", "vicon.test:801", "--connect",
                            z.endpoint, "--mode", "client", "--vehicle-id", z.vehicle_id], name="bridge-vicon", env=env)
    wait_for(lambda: len(z.of(wire.ViconMarkers)) >= 60, STARTUP_S, "60 VICON frames on zenoh")
    msgs = [m for _, m in z.of(wire.ViconMarkers)]
    assert [m.frame_number for m in msgs] == list(range(msgs[0].frame_number, msgs[0].frame_number + len(msgs)))
    m = next(m for m in msgs if not math.isnan(m.positions_ned_m[1][0]))
    assert m.marker_names == ("front", "left", "right")
    assert m.positions_ned_m[0] == pytest.approx((1.5, 0.0, -2.0))  # z-up mm -> NED m
    assert m.positions_ned_m[1] == pytest.approx((0.0, -0.4, -1.9))  # VICON y (left) -> west
    assert any(math.isnan(m.positions_ned_m[1][0]) for m in msgs)  # occluded frames travel as NaN
    log.info(f"VICON-only bridge: {rate_hz(z.of(wire.ViconMarkers)):.0f} frames/s on zenoh")
    assert Processes.stop(proc) == 0
    text = processes.log_text(proc)
    assert "vicon_frames=" in text and "VICON connected to vicon.test:801" in text


def test_bridge_bench_smoke() -> None:
    """``python -m studies.bench_bridge`` runs end to end and reports every figure (speeds not asserted)."""
    from studies.bench_bridge import run_bench

    r = run_bench(samples=20)
    assert r["command_zenoh_to_mavlink"]["n"] == 20 and r["telemetry_mavlink_to_zenoh"]["n"] == 20
    assert r["peer_relay_zenoh_to_udp"]["n"] == 20
    assert r["link_loss_detect_s"] >= 1.5 and r["link_recover_ms"] > 0
    log.info(f"bridge bench (20 samples): {json.dumps(r)}")
