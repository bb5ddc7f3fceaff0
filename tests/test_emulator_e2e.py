"""End to end: the ``blimp emulator`` process over real UDP (and zenoh) on 127.0.0.1.

Clients: the real MAVSDK Python client, a raw-socket pymavlink client that speaks the force-setpoint
contract of ``blimp.vehicle_link``, and a zenoh router session. Every process is killed by PID at
teardown (``processes`` fixture); every wait has a deadline.
"""

from __future__ import annotations

import asyncio
import functools
import json
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pytest
from conftest import Processes, blimp_command, free_tcp_port, free_udp_port, wait_for
from pymavlink.dialects.v20 import common as M  # noqa: N812 - MAVLink's own constant names read best

from blimp import vehicle_link as vl
from blimp import wire
from studies.udp_ground import LinkSender

pytestmark = pytest.mark.e2e
log = logging.getLogger(__name__)

STARTUP_S = 20.0
"""First heartbeat deadline (a cold numba cache compiles the model on first start)."""


class MavClient(LinkSender):
    """A minimal GCS on a raw UDP socket (``studies.udp_ground``): listens on ``port`` (the emulator's
    udpout target) and keeps every message it decodes in ``received``."""

    def __init__(self, port: int, key: bytes | None = None) -> None:
        super().__init__(port, key, keep_received=True)

    def setpoint(self, force_body_n: Sequence[float] = (0.0, 0.0, -1.0)) -> None:
        self.send(vl.encode_force_setpoint(self.mav, 0, self.system_id, 1, force_body_n))


def start_emulator(processes: Processes, port: int, *extra: str, name: str = "emulator") -> Any:
    return processes.start([*blimp_command(), "emulator", "--mavlink", f"udpout:127.0.0.1:{port}", *extra], name=name)


def armable(m: Any) -> bool:
    return bool(m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)


# ------------------------------------------------------------------------------------------------
# (a) the real MAVSDK client


def test_mavsdk_discovers_reads_sets_a_param_and_arms(processes: Processes, udp_port: int) -> None:
    import mavsdk
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    mavsdk_log: list[str] = []

    def silence(level: Any, msg: str, file: Any, line: int) -> bool:
        mavsdk_log.append(str(msg))
        return True  # keep MAVSDK's own logging off stdout

    mavsdk.log_subscribe(silence)
    results: dict[str, Any] = {}

    async def first(gen: Any, cond: Callable[[Any], bool] = lambda v: True, timeout_s: float = 10.0) -> Any:
        async def inner() -> Any:
            async for v in gen:
                if cond(v):
                    return v
            return None

        try:
            return await asyncio.wait_for(inner(), timeout_s)
        finally:
            await gen.aclose()

    async def scenario() -> None:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpin://127.0.0.1:{udp_port}")
            start_emulator(processes, udp_port, "--no-zenoh", "--duration", "120")
            t = time.monotonic()
            system = await m.first_autopilot(timeout_s=STARTUP_S)
            assert system is not None, "MAVSDK found no autopilot"
            results["discovery_s"] = time.monotonic() - t
            tel, act, par = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)
            results["position"] = await first(tel.subscribe_position())
            results["ned"] = await first(tel.subscribe_position_velocity_ned())
            results["euler"] = await first(tel.subscribe_attitude_euler())
            results["quaternion"] = await first(tel.subscribe_attitude_quaternion())
            results["health"] = await first(tel.subscribe_health(), lambda h: h.is_armable)
            await par.set_param_float("FS_CMD_TMO", 0.8)
            results["param"] = await par.get_param_float("FS_CMD_TMO")
            results["all_params"] = await par.get_all_params()
            t = time.monotonic()
            await act.arm()
            results["arm_s"] = time.monotonic() - t
            results["armed"] = await first(tel.subscribe_armed(), lambda a: a)

    asyncio.run(scenario())
    pos, ned, euler, q = results["position"], results["ned"], results["euler"], results["quaternion"]
    assert pos.latitude_deg == pytest.approx(47.397742, abs=1e-6)
    assert pos.longitude_deg == pytest.approx(8.545594, abs=1e-6)
    assert pos.relative_altitude_m == pytest.approx(0.0, abs=0.05)  # resting on the ground at home
    assert ned.position.down_m == pytest.approx(0.0, abs=0.05)
    assert abs(euler.roll_deg) < 1.0 and abs(euler.pitch_deg) < 1.0 and abs(euler.yaw_deg) < 1.0
    assert q.w == pytest.approx(1.0, abs=1e-3)
    assert results["health"].is_armable
    assert results["param"] == pytest.approx(0.8, abs=1e-6)
    names = {p.name for p in results["all_params"].float_params}
    assert {"FS_CMD_TMO", "BLMP_MASS", "BLMP_FMAX_X"} <= names
    assert results["armed"] is True
    log.info(f"MAVSDK: discovery {results['discovery_s']:.2f} s, arm {results['arm_s'] * 1000:.1f} ms")


# ------------------------------------------------------------------------------------------------
# (b) + (c): constant force moves it; command loss -> failsafe; a fresh stream recovers


def test_force_command_moves_it_and_command_loss_fails_safe(processes: Processes, udp_port: int,
                                                           tmp_path: Path) -> None:
    cfg = tmp_path / "emulator.toml"
    cfg.write_text("[emulator.plant]\ninitial_altitude_m = 10.0\n")
    client = MavClient(udp_port)
    try:
        proc = start_emulator(processes, udp_port, "--no-zenoh", "--config", str(cfg), "--duration", "300")
        hb = client.wait_type("HEARTBEAT", STARTUP_S)
        assert (hb.type, hb.get_srcComponent(), hb.system_status) == (M.MAV_TYPE_AIRSHIP, 1, M.MAV_STATE_STANDBY)
        client.wait_type("SYS_STATUS", 3.0, armable)
        assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        start = client.wait_type("LOCAL_POSITION_NED", 1.0)

        # (b) 3 N forward, the net weight (1.85 N) upward, yaw 0: north grows, east stays put
        force = (3.0, 0.0, -1.85)
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end:
            client.setpoint(force)
            client.poll(0.05)
        end = [m for m in client.received if m.get_type() == "LOCAL_POSITION_NED"][-1]
        moved_n, moved_e = end.x - start.x, end.y - start.y
        log.info(f"3 s of {force} N: moved north {moved_n:.2f} m, east {moved_e:.3f} m, vx {end.vx:.2f} m/s")
        assert moved_n > 0.8, (start, end)
        assert abs(moved_e) < 0.2 * moved_n
        assert end.vx > 0.2
        hb = [m for m in client.received if m.get_type() == "HEARTBEAT"][-1]
        assert hb.system_status == M.MAV_STATE_ACTIVE and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        busy = [m for m in client.received if m.get_type() == "SYS_STATUS"][-1]
        assert busy.current_battery > 40  # motors draw current

        # (c) stop sending: within timeout + margin the heartbeat says CRITICAL and the thrust is zero
        client.received.clear()
        t_stop = time.monotonic()
        hb = client.wait_type("HEARTBEAT", 0.5 + 0.5, lambda m: m.system_status == M.MAV_STATE_CRITICAL)
        failsafe_after_s = time.monotonic() - t_stop
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # still armed, but thrust off
        assert any(m.get_type() == "STATUSTEXT" and "Failsafe" in m.text for m in client.received)
        idle = client.wait_type("SYS_STATUS", 2.5, lambda m: m.current_battery == 40)  # idle draw only
        assert not idle.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        log.info(f"failsafe {failsafe_after_s * 1000:.0f} ms after the last setpoint (timeout 500 ms)")
        assert 0.4 <= failsafe_after_s <= 0.8

        # a fresh stream ends it
        t_resume = time.monotonic()
        sent = 0
        recovered = None
        while recovered is None and time.monotonic() < t_resume + 2.0:
            client.setpoint(force)
            sent += 1
            for m in client.poll(0.05):
                if m.get_type() == "HEARTBEAT" and m.system_status == M.MAV_STATE_ACTIVE:
                    recovered = m
        assert recovered is not None, "no recovery from failsafe"
        log.info(f"recovered after {sent} setpoints, {(time.monotonic() - t_resume) * 1000:.0f} ms")
        assert sent >= 5
        client.wait_type("SYS_STATUS", 2.5, lambda m: m.current_battery > 40)
        assert Processes.stop(proc) == 0  # clean shutdown on SIGTERM
        assert "emulator stopped" in processes.log_text(proc)
    finally:
        client.close()


# ------------------------------------------------------------------------------------------------
# signing and hostile input over the real socket


def test_signing_and_garbage_over_udp(processes: Processes, udp_port: int, tmp_path: Path) -> None:
    key = bytes(range(100, 132))
    key_file = tmp_path / "signing.key"
    key_file.write_text(key.hex())
    signed = MavClient(udp_port, key=key)
    try:
        start_emulator(processes, udp_port, "--no-zenoh", "--signing-key", str(key_file), "--duration", "120")
        hb = signed.wait_type("HEARTBEAT", STARTUP_S)
        assert hb._signed  # the vehicle signs what it sends
        signed.wait_type("SYS_STATUS", 3.0, armable)
        # an unsigned client: same socket, no key -> no ACK
        plain_mav = M.MAVLink(None, 255, vl.GCS_COMPONENT_ID)
        signed.send_raw(vl.pack(plain_mav, plain_mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)))
        with pytest.raises(TimeoutError, match="timed out"):
            signed.wait_type("COMMAND_ACK", 0.5)
        for junk in (b"\x00" * 20, b"\xfd\x09garbage", bytes(range(256))):
            signed.send_raw(junk)
        assert signed.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        status = signed.wait_type("SYS_STATUS", 2.5, lambda m: m.errors_comm >= 3)
        assert status.errors_comm >= 3  # unsigned + junk counted
        signed.wait_type("HEARTBEAT", 2.0, lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    finally:
        signed.close()


# ------------------------------------------------------------------------------------------------
# (d) lockstep: faster than real time and deterministic

RECORDED = {"LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "HIGHRES_IMU",
            "GPS_RAW_INT", "DISTANCE_SENSOR", "HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "COMMAND_ACK"}


def ends_period(m: Any, end_ms: int) -> bool:
    """The lockstep end-of-period marker: LOCAL_POSITION_NED stamped with the period's end."""
    return bool(m.time_boot_ms == end_ms)


def lockstep_flight(processes: Processes, seed: int, periods: int = 50) -> tuple[list[str], float, Any]:
    """Fly a scripted lockstep flight; return the telemetry (as JSON lines), the wall time and the last position."""
    port = free_udp_port()
    client = MavClient(port)
    try:
        start_emulator(processes, port, "--no-zenoh", "--clock", "lockstep", "--seed", str(seed),
                       "--duration", str(periods / 10), "--lockstep-timeout", "5", name=f"lockstep-{seed}")
        telemetry: list[str] = []
        t_start = 0.0
        last = None
        for k in range(periods + 1):
            marker = client.wait_type("LOCAL_POSITION_NED", STARTUP_S if k == 0 else 10.0,
                                      functools.partial(ends_period, end_ms=k * 100))
            if k == 0:
                t_start = time.monotonic()
            last = marker
            telemetry.extend(json.dumps(m.to_dict(), sort_keys=True) for m in client.received
                             if m.get_type() in RECORDED)
            client.received.clear()
            if k == periods:
                break
            if k == 2:
                client.send(client.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            force = (0.0, 0.0, 0.0) if k < 3 else ((2.0, 0.0, -3.0) if k < 30 else (0.0, 1.0, -2.5))
            client.setpoint(force)
        return telemetry, time.monotonic() - t_start, last
    finally:
        client.close()


def test_lockstep_is_faster_than_real_time_and_deterministic(processes: Processes) -> None:
    periods = 50  # 5 s of simulated flight
    a, wall_a, last_a = lockstep_flight(processes, seed=7, periods=periods)
    b, wall_b, _ = lockstep_flight(processes, seed=7, periods=periods)
    c, _, _ = lockstep_flight(processes, seed=8, periods=periods)
    sim_s = periods / 10
    log.info(f"lockstep: {sim_s:.0f} s simulated in {wall_a:.2f} s / {wall_b:.2f} s wall "
          f"({sim_s / wall_a:.1f}x / {sim_s / wall_b:.1f}x real time), {len(a)} telemetry messages")
    assert wall_a < sim_s and wall_b < sim_s
    assert len(a) > 150 * sim_s
    assert a == b  # same seed, same script: identical telemetry
    assert a != c  # another seed: other sensor noise
    assert any('"COMMAND_ACK"' in line and '"result": 0' in line for line in a)  # it did arm
    assert last_a.x > 0.3 and last_a.z < -0.3  # and it flew (forward and up)


# ------------------------------------------------------------------------------------------------
# (e) VICON markers on zenoh


def test_vicon_markers_arrive_on_zenoh(processes: Processes) -> None:
    import zenoh

    port, zport = free_udp_port(), free_tcp_port()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{zport}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    samples: list[tuple[float, bytes, str]] = []
    lock = threading.Lock()

    def on_sample(sample: Any) -> None:
        with lock:
            samples.append((time.monotonic(), sample.payload.to_bytes(), str(sample.key_expr)))

    session = zenoh.open(conf)
    try:
        key = wire.key("e2e", wire.ViconMarkers.TOPIC)
        sub = session.declare_subscriber(key, on_sample)
        start_emulator(processes, port, "--vehicle-id", "e2e", "--connect", f"tcp/127.0.0.1:{zport}",
                       "--mode", "client", "--duration", "120")
        wait_for(lambda: len(samples) >= 250, STARTUP_S + 5, "250 VICON samples on zenoh")
        sub.undeclare()
    finally:
        session.close()
    with lock:
        got = list(samples)
    msgs = [wire.decode(p, wire.ViconMarkers) for _, p, _ in got]
    assert all(k == key for _, _, k in got)
    frames = [m.frame_number for m in msgs]
    assert frames == sorted(frames) and len(set(frames)) == len(frames)
    assert msgs[0].marker_names == ("front", "left", "right")
    span_s = got[-1][0] - got[50][0]
    rate_hz = (len(got) - 51) / span_s
    stamp_rate_hz = (len(msgs) - 51) / ((msgs[-1].stamp_ns - msgs[50].stamp_ns) * 1e-9)
    log.info(f"VICON on zenoh: {rate_hz:.0f} Hz wall, {stamp_rate_hz:.0f} Hz by stamp")
    assert 70 < rate_hz < 130 and stamp_rate_hz == pytest.approx(100.0, rel=0.05)
    visible = [p for m in msgs for p in m.positions_ned_m if not any(math.isnan(c) for c in p)]
    assert len(visible) > 0.9 * 3 * len(msgs)
    # resting on the ground at home: every marker within a hull's size of the origin, above the floor
    assert all(abs(n) < 2.0 and abs(e) < 1.0 and -3.0 < d < 0.5 for n, e, d in visible)


# ------------------------------------------------------------------------------------------------
# the other layout: the vehicle listens (udpin) and answers whoever sends


def test_udpin_layout_answers_the_sender(processes: Processes) -> None:
    port = free_udp_port()
    processes.start([*blimp_command(), "emulator", "--mavlink", f"udpin:127.0.0.1:{port}", "--no-zenoh",
                     "--duration", "60"], name="udpin")
    client = MavClient(0)
    client.peer = ("127.0.0.1", port)
    try:
        def poke() -> Any:
            client.send(client.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            return [m for m in client.poll(0.2) if m.get_type() == "HEARTBEAT"]

        (hb, *_) = wait_for(poke, STARTUP_S, "a heartbeat back from the udpin vehicle", poll_s=0.0)
        assert hb.type == M.MAV_TYPE_AIRSHIP and client.peer == ("127.0.0.1", port)
        client.send(client.mav.param_request_read_encode(1, 1, b"FS_CMD_TMO", -1))
        value = client.wait_type("PARAM_VALUE", 2.0)
        assert value.param_id == "FS_CMD_TMO" and value.param_value == pytest.approx(0.5)
    finally:
        client.close()
