"""The sans-I/O bridge core against the real sans-I/O vehicle (plant_emulator.vehicle.Vehicle), simulated time."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as M  # noqa: N812 - MAVLink's own constant names read best

from blimp import vehicle_link as vl
from blimp import wire
from blimp.zenoh_session import REPLAY_ATTACHMENT
from bridge.mavlink_bridge import FORCE_DISARM_MAGIC, BridgeSettings, MavlinkBridge, Output
from plant_emulator.vehicle import Vehicle, VehicleSettings

MS = 1_000_000
S = 1_000_000_000
KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
T0_SIGN = vl.signing_timestamp(1_800_000_000 * S)
VEHICLE_BOOT_NS = 7 * S
"""The vehicle boots 7 s after the bridge starts: its clock is the bridge's minus this."""


class Rig:
    """A bridge and a vehicle wired back to back, with one simulated clock and a plant at rest (or given)."""

    def __init__(self, bridge: MavlinkBridge | None = None, vehicle: Vehicle | None = None) -> None:
        self.bridge = bridge or MavlinkBridge(BridgeSettings())
        self.vehicle = vehicle or Vehicle(VehicleSettings())
        self.now_ns = VEHICLE_BOOT_NS
        self.boot_ns = VEHICLE_BOOT_NS
        self.published: list[Any] = []
        self.to_vehicle: list[bytes] = []
        self.deliver_to_vehicle = True
        self.deliver_to_bridge = True
        self.state = np.zeros(12)
        self.state[10] = 0.05  # pitched 0.05 rad nose up
        self.imu_accel = (0.1, -0.2, -9.81)

    @property
    def vehicle_ns(self) -> int:
        return self.now_ns - self.boot_ns

    def _take(self, out: Output) -> None:
        self.published.extend(out.messages)
        self.to_vehicle.extend(out.datagrams)
        if self.deliver_to_vehicle:
            for d in out.datagrams:
                self._from_vehicle(self.vehicle.receive(d, self.vehicle_ns))

    def _from_vehicle(self, datagrams: list[bytes]) -> None:
        if not self.deliver_to_bridge:
            return
        for d in datagrams:
            self._take(self.bridge.receive(d, self.now_ns))

    def step(self, dt_ns: int = 10 * MS, sensors: list[Any] | None = None) -> None:
        self.now_ns += dt_ns
        t = self.vehicle_ns
        msgs = sensors if sensors is not None else [wire.ImuSample(t, (0.01, -0.02, 0.03), self.imu_accel)]
        self.vehicle.update_plant(t, self.state, np.zeros(3), np.zeros(3), True, msgs)
        self._from_vehicle(self.vehicle.poll(t))
        self._take(self.bridge.poll(self.now_ns))

    def run(self, duration_ns: int, dt_ns: int = 10 * MS) -> None:
        end = self.now_ns + duration_ns
        while self.now_ns < end:
            self.step(dt_ns)

    def sample(self, msg: Any, attachment: bytes | None = None) -> None:
        self._take(self.bridge.handle_sample(msg.TOPIC, wire.encode(msg), attachment, self.now_ns))

    def of(self, cls: type) -> list[Any]:
        return [m for m in self.published if isinstance(m, cls)]

    def last_status(self) -> wire.VehicleStatus:
        return self.of(wire.VehicleStatus)[-1]


def vehicle_msgs(datagrams: list[bytes], key: bytes | None = None) -> list[Any]:
    mav = M.MAVLink(None, 1, 1)
    if key is not None:
        vl.setup_signing(mav, key, 0, 0)
    dec = vl.DatagramDecoder(mav)
    return [m for d in datagrams for m in dec.decode(d).messages]


def force(fx: float = 1.0, fy: float = 0.0, fz: float = -2.0, ok: bool = True) -> wire.ForceCommand:
    return wire.ForceCommand(0, (fx, fy, fz), "test", ok)


def arm_cmd(action: str = "arm") -> wire.VehicleCommand:
    return wire.VehicleCommand(0, action, "unit test")


@pytest.fixture
def rig() -> Rig:
    r = Rig()
    r.run(200 * MS)
    return r


def armed_rig() -> Rig:
    r = Rig()
    r.run(200 * MS)
    r.sample(arm_cmd())
    r.run(50 * MS)
    assert r.vehicle.armed
    return r


# ------------------------------------------------------------------------------------------------
# the ground station's own heartbeat and the link state machine


def test_gcs_heartbeat_at_1hz_before_and_after_the_vehicle_appears() -> None:
    bridge = MavlinkBridge()
    sent = []
    for k in range(0, 301):  # 3 s at 100 Hz, no vehicle at all
        sent.extend(bridge.poll(k * 10 * MS).datagrams)
    hbs = [m for m in vehicle_msgs(sent) if m.get_type() == "HEARTBEAT"]
    assert len(hbs) == 4  # t = 0, 1, 2, 3 s
    assert all(m.type == M.MAV_TYPE_GCS and m.autopilot == M.MAV_AUTOPILOT_INVALID for m in hbs)
    # its own address, not QGroundControl's default 255/190 (a QGroundControl beside it must not share it)
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in hbs} == {(255, M.MAV_COMP_ID_UDP_BRIDGE)}
    assert not bridge.link_ok and math.isnan(bridge.status(0).heartbeat_age_s)


def test_link_comes_up_on_the_vehicle_heartbeat_and_requests_streams(rig: Rig) -> None:
    b = rig.bridge
    assert b.link_ok and b.vehicle_system == 1
    assert b.counters["link_ups"] == 1
    # the stream requests were acknowledged and applied by the vehicle
    assert rig.vehicle.interval_ns(M.MAVLINK_MSG_ID_HIGHRES_IMU) == 10 * MS
    assert rig.vehicle.interval_ns(M.MAVLINK_MSG_ID_ATTITUDE) == 20 * MS
    assert b.counters["ack_accepted"] == 5  # four stream rates and the HOME_POSITION request
    status = rig.of(wire.VehicleStatus)[0]  # published at once when the link came up
    assert status.link_ok and not status.armed and not status.failsafe
    assert status.system_status == M.MAV_STATE_STANDBY and not status.signing


def test_link_loss_is_detected_at_the_timeout_and_recovers_on_the_next_heartbeat(rig: Rig) -> None:
    b = rig.bridge
    rig.run(S)
    last_hb = b._last_hb_ns
    assert last_hb is not None
    rig.deliver_to_bridge = False  # the vehicle goes silent
    rig.published.clear()
    while b.link_ok:
        rig.step()
    lost_after_ns = rig.now_ns - last_hb
    assert 1.5 * S < lost_after_ns <= 1.5 * S + 10 * MS  # the next poll after the 1.5 s timeout
    st_lost = rig.last_status()
    assert not st_lost.link_ok and st_lost.heartbeat_age_s == pytest.approx(1.5, abs=0.011)
    # force commands are refused while the link is down; the bridge keeps sending its heartbeat
    rig.to_vehicle.clear()
    rig.sample(force())
    assert b.refusals["force:link_down"] == 1
    rig.run(1100 * MS)
    assert [m.get_type() for m in vehicle_msgs(rig.to_vehicle)].count("HEARTBEAT") == 1
    # the vehicle comes back: link up again, streams requested again
    rig.deliver_to_bridge = True
    rig.published.clear()
    while not b.link_ok:
        rig.step()
    assert b.counters["link_recoveries"] == 1 and b.counters["link_losses"] == 1
    assert rig.of(wire.VehicleStatus)[0].link_ok
    rig.run(100 * MS)
    assert b.counters["ack_accepted"] == 10  # streams and home, asked again when the link came back
    rig.sample(force())
    assert b.commands_sent == 1


def test_vehicle_reboot_restarts_the_vehicle_clock() -> None:
    r = Rig()
    r.run(3 * S)
    assert r.bridge.vehicle_clock_ns(r.now_ns) == pytest.approx(3 * S, abs=20 * MS)
    r.vehicle = Vehicle(VehicleSettings())  # rebooted: its clock starts again at 0
    r.boot_ns = r.now_ns
    r.published.clear()
    r.run(500 * MS)
    imu = r.of(wire.ImuSample)[-1]
    assert imu.stamp_ns == pytest.approx(0.5 * S, abs=20 * MS)
    assert r.bridge.counters["vehicle_reboots"] == 1
    assert r.bridge.vehicle_clock_ns(r.now_ns) == pytest.approx(0.5 * S, abs=20 * MS)


# ------------------------------------------------------------------------------------------------
# telemetry: a round trip through the real vehicle, units and frames


def test_imu_round_trip_keeps_units_frame_and_the_vehicle_stamp(rig: Rig) -> None:
    rig.published.clear()
    rig.run(S)
    imus = rig.of(wire.ImuSample)
    assert 95 <= len(imus) <= 101  # 100 Hz after the bridge's stream request (default 50 Hz)
    last = imus[-1]
    assert last.stamp_ns == rig.vehicle_ns  # the vehicle's own time, not the bridge's
    assert last.accel_frd_m_s2 == pytest.approx((0.1, -0.2, -9.81), abs=1e-5)  # float32
    assert last.gyro_frd_rad_s == pytest.approx((0.01, -0.02, 0.03), abs=1e-7)
    stamps = [m.stamp_ns for m in imus]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)


def test_attitude_round_trip(rig: Rig) -> None:
    rig.state[9:12] = (0.1, 0.05, -2.0)
    rig.state[3:6] = (0.01, 0.02, -0.03)
    rig.published.clear()
    rig.run(200 * MS)
    att = rig.of(wire.VehicleAttitude)
    assert 9 <= len(att) <= 11  # 50 Hz
    a = att[-1]
    assert a.attitude_rpy_rad == pytest.approx((0.1, 0.05, -2.0), abs=1e-6)
    assert a.rates_frd_rad_s == pytest.approx((0.01, 0.02, -0.03), abs=1e-6)
    assert a.stamp_ns == (rig.vehicle_ns // MS) * MS


def test_gps_round_trip_degrees_metres_and_ned_velocity(rig: Rig) -> None:
    t = rig.vehicle_ns
    fix = wire.GpsFix(stamp_ns=t + 10 * MS, valid_at_ns=t + 10 * MS - 200 * MS, fix_type=3, lat_deg=47.3977421,
                      lon_deg=8.5455941, alt_m=489.25, vel_ned_m_s=(1.0, -1.0, 0.2), eph_m=1.5, epv_m=2.5,
                      satellites=11)
    rig.published.clear()
    rig.step(sensors=[fix, wire.ImuSample(t + 10 * MS, (0, 0, 0), (0, 0, -9.8))])
    rig.run(100 * MS)
    (got,) = rig.of(wire.GpsFix)
    assert got.valid_at_ns == fix.valid_at_ns
    assert got.stamp_ns >= fix.stamp_ns and got.stamp_ns - fix.stamp_ns <= 20 * MS  # vehicle clock on arrival
    assert got.lat_deg == pytest.approx(fix.lat_deg, abs=1e-7) and got.lon_deg == pytest.approx(fix.lon_deg, abs=1e-7)
    assert got.alt_m == pytest.approx(489.25, abs=1e-3)
    vn, ve, vd = got.vel_ned_m_s
    assert (vn, ve) == pytest.approx((1.0, -1.0), abs=0.01) and math.isnan(vd)  # no vertical speed in GPS_RAW_INT
    assert (got.eph_m, got.epv_m, got.fix_type, got.satellites) == (1.5, 2.5, 3, 11)


def test_gps_without_a_fix_is_nan() -> None:
    mav = M.MAVLink(None, 1, 1)
    from bridge.mavlink_bridge import gps_fix_from_mavlink

    msg = mav.gps_raw_int_encode(5_000_000, 1, 0, 0, 0, 65535, 65535, 65535, 65535, 255)
    g = gps_fix_from_mavlink(msg, 6 * S)
    assert math.isnan(g.lat_deg) and math.isnan(g.lon_deg) and math.isnan(g.alt_m)
    assert all(math.isnan(v) for v in g.vel_ned_m_s) and math.isnan(g.eph_m) and math.isnan(g.epv_m)
    assert (g.fix_type, g.satellites, g.valid_at_ns, g.stamp_ns) == (1, 0, 5 * S, 6 * S)
    wire.decode(wire.encode(g), wire.GpsFix)  # NaN travels as null


def test_altimeter_round_trip_out_of_range_is_nan_and_too_close_is_kept(rig: Rig) -> None:
    t = rig.vehicle_ns + 10 * MS
    rig.published.clear()
    rig.step(sensors=[wire.AltimeterSample(t, 2.37, 0.2, 7.0), wire.ImuSample(t, (0, 0, 0), (0, 0, -9.8))])
    rig.run(60 * MS)
    t2 = rig.vehicle_ns + 10 * MS
    rig.step(sensors=[wire.AltimeterSample(t2, math.nan, 0.2, 7.0), wire.ImuSample(t2, (0, 0, 0), (0, 0, -9.8))])
    rig.run(60 * MS)
    t3 = rig.vehicle_ns + 10 * MS  # on the ground: "too close", below the minimum range, kept as such
    rig.step(sensors=[wire.AltimeterSample(t3, 0.1, 0.2, 7.0), wire.ImuSample(t3, (0, 0, 0), (0, 0, -9.8))])
    rig.run(60 * MS)
    a, b, c = rig.of(wire.AltimeterSample)
    assert (a.stamp_ns, a.distance_m, a.min_distance_m, a.max_distance_m) == (t, pytest.approx(2.37), 0.2, 7.0)
    assert b.stamp_ns == t2 and math.isnan(b.distance_m)
    assert c.stamp_ns == t3 and c.distance_m == pytest.approx(0.19) and c.distance_m < c.min_distance_m


def test_status_carries_battery_and_statustext(rig: Rig) -> None:
    rig.run(S)
    s = rig.last_status()
    assert s.battery_voltage_v == pytest.approx(rig.vehicle.battery.voltage_v, abs=0.002)
    assert s.battery_remaining_pct == pytest.approx(100.0, abs=1.0)
    assert rig.bridge.status(rig.now_ns).stamp_ns == rig.vehicle_ns  # the vehicle's clock
    statuses = rig.of(wire.VehicleStatus)
    periodic = [s for s in statuses if s.link_ok]
    assert 2 <= len(periodic) <= 4  # ~2 Hz over 1.2 s


# ------------------------------------------------------------------------------------------------
# commands


def test_arm_reaches_the_vehicle_and_the_ack_is_reported(rig: Rig) -> None:
    rig.published.clear()
    rig.sample(arm_cmd())
    assert rig.vehicle.armed
    assert rig.bridge.last_ack == "arm: ACCEPTED"
    assert rig.last_status().armed  # published at once, from the vehicle's heartbeat after arming
    assert rig.last_status().last_statustext == "Armed"
    rig.published.clear()
    rig.sample(arm_cmd("disarm"))
    assert not rig.vehicle.armed and rig.bridge.last_ack == "disarm: ACCEPTED"
    assert not rig.last_status().armed
    sent = [m for m in vehicle_msgs(rig.to_vehicle) if m.get_type() == "COMMAND_LONG"]
    assert (sent[-1].command, sent[-1].param1, sent[-1].param2) == (400, 0.0, FORCE_DISARM_MAGIC)


def test_arm_is_retried_until_acknowledged_then_given_up(rig: Rig) -> None:
    rig.deliver_to_vehicle = False  # the first sends are lost
    rig.to_vehicle.clear()
    rig.sample(arm_cmd())
    rig.run(350 * MS)
    longs = [m for m in vehicle_msgs(rig.to_vehicle) if m.get_type() == "COMMAND_LONG"]
    assert [m.confirmation for m in longs] == [0, 1]  # resent after 0.3 s, confirmation counts up
    rig.deliver_to_vehicle = True
    rig.run(400 * MS)
    assert rig.vehicle.armed and rig.bridge.last_ack == "arm: ACCEPTED"
    # now a vehicle that never answers: 5 tries, then "no ack"
    rig.deliver_to_vehicle = False
    rig.to_vehicle.clear()
    rig.sample(arm_cmd("disarm"))
    rig.run(2 * S)
    longs = [m for m in vehicle_msgs(rig.to_vehicle) if m.get_type() == "COMMAND_LONG"]
    assert len(longs) == 5 and rig.bridge.last_ack == "disarm: no ack"
    assert rig.bridge.counters["commands_unacknowledged"] == 1


def test_arm_denied_is_reported() -> None:
    r = Rig()
    r.run(200 * MS)
    r.vehicle.battery.used_mah = r.vehicle.battery.capacity_mah  # flat battery: pre-arm check fails
    r.sample(arm_cmd())
    assert not r.vehicle.armed and r.bridge.last_ack == "arm: DENIED"
    assert r.bridge.last_statustext.startswith("Arming denied")


def test_force_command_reaches_the_vehicle_in_its_frame() -> None:
    r = armed_rig()
    r.sample(force(1.5, -0.5, -2.0))
    assert r.vehicle.force_command_body_n(r.vehicle_ns) == pytest.approx((1.5, -0.5, -2.0), abs=1e-6)
    assert r.bridge.commands_sent == 1 and r.vehicle.counters["setpoints_accepted"] == 1
    sp = [m for m in vehicle_msgs(r.to_vehicle) if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"][-1]
    assert (sp.coordinate_frame, sp.type_mask) == (vl.FORCE_SETPOINT_FRAME, vl.FORCE_SETPOINT_TYPE_MASK)
    assert sp.time_boot_ms == pytest.approx(r.vehicle_ns // MS, abs=20)  # the vehicle's clock


def test_a_force_command_stamped_on_the_vehicle_clock_keeps_its_stamp() -> None:
    # a sim-clock station stamps its tick in simulated time: a lockstep emulator tells a late answer by it
    r = armed_rig()
    tick = r.vehicle_ns - 40 * MS
    r.sample(wire.ForceCommand(tick, (1.0, 0.0, -2.0), "test", True))
    r.sample(wire.ForceCommand(10**15, (1.0, 0.0, -2.0), "test", True))  # a wall-clock station's stamp
    a, b = [m for m in vehicle_msgs(r.to_vehicle) if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"][-2:]
    assert a.time_boot_ms == tick // MS
    assert b.time_boot_ms == pytest.approx(r.vehicle_ns // MS, abs=20)  # the vehicle's clock


def test_force_commands_at_10hz_keep_the_vehicle_out_of_failsafe_and_their_loss_shows_as_failsafe() -> None:
    r = armed_rig()
    for _ in range(20):
        r.run(100 * MS)
        r.sample(force())
    t_stop = r.now_ns  # the last setpoint
    assert not r.vehicle.failsafe and not r.last_status().failsafe
    r.published.clear()
    while not r.bridge.failsafe:
        r.step()
    assert 0.5 * S <= r.now_ns - t_stop <= 0.52 * S  # the vehicle's 0.5 s timeout, seen at once
    st_fs = r.last_status()
    assert st_fs.failsafe and st_fs.armed and st_fs.system_status == M.MAV_STATE_CRITICAL
    assert st_fs.last_statustext.startswith("Failsafe")


def test_refused_force_commands_are_counted_by_reason() -> None:
    r = armed_rig()
    r.to_vehicle.clear()
    r.sample(force(), attachment=REPLAY_ATTACHMENT)
    r.sample(force(), attachment=b"source=log;replay=1")
    r.sample(force(math.nan, 0.0, 0.0))
    r.sample(force(25.0, 0.0, 0.0))
    r.sample(force(ok=False))
    r._take(r.bridge.handle_sample(wire.ForceCommand.TOPIC, b"{not json", None, r.now_ns))
    r.sample(arm_cmd("disarm"), attachment=REPLAY_ATTACHMENT)
    r.sample(wire.VehicleCommand(0, "launch", "?"))
    assert dict(r.bridge.refusals) == {"force:replay": 2, "force:not_finite": 1, "force:out_of_range": 1,
                                       "force:not_ok": 1, "force:bad_payload": 1, "vehicle_cmd:replay": 1,
                                       "vehicle_cmd:bad_action": 1}
    assert r.bridge.replay_refused == 2 and r.bridge.commands_sent == 0
    assert vehicle_msgs(r.to_vehicle) == [] and r.vehicle.armed  # nothing reached the vehicle
    r.run(600 * MS)
    assert r.last_status().replay_refused == 2
    assert "force:replay=2" in r.bridge.status_line(r.now_ns)


def test_arm_is_refused_while_the_link_is_down() -> None:
    bridge = MavlinkBridge()
    out = bridge.handle_sample(wire.VehicleCommand.TOPIC, wire.encode(arm_cmd()), None, 0)
    assert out.datagrams == [] and bridge.refusals["arm:link_down"] == 1


# ------------------------------------------------------------------------------------------------
# signing and hostile input


def signed_rig(bridge_key: bytes | None, vehicle_key: bytes | None) -> Rig:
    bridge = MavlinkBridge(BridgeSettings(signing_key=bridge_key, signing_timestamp0=T0_SIGN))
    vehicle = Vehicle(VehicleSettings(signing_key=vehicle_key, signing_timestamp0=T0_SIGN))
    r = Rig(bridge, vehicle)
    r.run(300 * MS)
    return r


def test_signing_with_the_same_key_works() -> None:
    r = signed_rig(KEY, KEY)
    assert r.bridge.link_ok and r.bridge.rejected_datagrams() == 0
    assert all(m._signed for m in vehicle_msgs(r.to_vehicle, KEY))
    r.sample(arm_cmd())
    assert r.vehicle.armed and r.last_status().signing


def test_signing_rejects_unsigned_and_wrongly_signed_vehicles() -> None:
    unsigned = signed_rig(KEY, None)
    assert not unsigned.bridge.link_ok and unsigned.bridge.counters["unsigned"] > 10
    wrong = signed_rig(KEY, OTHER_KEY)
    assert not wrong.bridge.link_ok and wrong.bridge.counters["bad_signature"] > 10
    assert wrong.vehicle.counters["bad_signature"] >= 1  # and the vehicle rejects the bridge's heartbeat
    wrong.sample(arm_cmd())
    assert not wrong.vehicle.armed and wrong.bridge.refusals["arm:link_down"] == 1
    assert "bad_signature=" in wrong.bridge.status_line(wrong.now_ns)


def test_garbage_datagrams_are_counted_not_raised(rig: Rig) -> None:
    for junk in (b"", b"\x00" * 20, b"\xfd\x09garbage", bytes(range(256)), b"\xfe" * 300):
        rig.bridge.receive(junk, rig.now_ns)
    assert rig.bridge.rejected_datagrams() >= 3
    rig.run(100 * MS)
    assert rig.bridge.link_ok


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=400))
def test_any_datagram_is_survived(data: bytes) -> None:
    bridge = MavlinkBridge()
    out = bridge.receive(data, 0)
    assert out.datagrams == []
    assert bridge.counters["rx_datagrams"] == 1


def test_messages_from_other_systems_are_ignored(rig: Rig) -> None:
    other = M.MAVLink(None, 42, 1)
    for _ in range(3):
        rig.bridge.receive(vl.pack(other, other.highres_imu_encode(1, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 20, 63)),
                           rig.now_ns)
    assert rig.bridge.counters["other_system"] == 3 and rig.bridge.vehicle_system == 1


def test_bad_settings_are_named() -> None:
    with pytest.raises(ValueError, match="link_timeout_s"):
        BridgeSettings(link_timeout_s=0.0).validate()
    with pytest.raises(ValueError, match="NOT_A_MESSAGE"):
        BridgeSettings(stream_rates_hz={"NOT_A_MESSAGE": 10.0}).validate()
    with pytest.raises(ValueError, match="signing key"):
        BridgeSettings(signing_key=b"short").validate()


# ------------------------------------------------------------------------------------------------
# link URLs, the command line


def test_link_urls() -> None:
    from bridge.process import parse_link_url

    assert str(parse_link_url("udpin:127.0.0.1:14540")) == "udpin:127.0.0.1:14540"
    assert parse_link_url("udpout://10.0.0.5:14550").host == "10.0.0.5"
    assert str(parse_link_url("tcp:127.0.0.1:5760")) == "tcp:127.0.0.1:5760"
    assert parse_link_url("serial:/dev/ttyUSB0:57600").baud == 57600
    for bad in ("ftp:127.0.0.1:5760", "udpin:127.0.0.1", "udpin::14540", "udpout:host:99999"):
        with pytest.raises(ValueError, match="udpin:HOST:PORT"):
            parse_link_url(bad)
    with pytest.raises(ValueError, match="baud rate 1234 is not one of"):
        parse_link_url("serial:/dev/ttyUSB0:1234")


def test_bridge_command_without_the_vicon_package_exits_2_and_says_what_to_install(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import sys

    from commands import main

    monkeypatch.setitem(sys.modules, "pyvicon_datastream", None)  # import fails as if not installed
    assert main(["bridge", "--vicon", "192.0.2.1"]) == 2
    assert "pip install pyvicon-datastream" in capsys.readouterr().err


def test_bridge_command_rejects_bad_options(capsys: pytest.CaptureFixture[str]) -> None:
    from commands import main

    assert main(["bridge", "--stream", "HIGHRES_IMU"]) == 2
    assert main(["bridge", "--link-timeout", "-1"]) == 2
    assert main(["bridge", "--vehicle-id", "a/b"]) == 2
    err = capsys.readouterr().err
    assert "NAME=HZ" in err and "link_timeout_s" in err and "invalid vehicle id" in err


# ------------------------------------------------------------------------------------------------
# VICON: z-up millimetres -> NED metres


def test_vicon_conversion_z_up_mm_to_ned_m() -> None:
    from bridge.vicon import vicon_mm_to_ned_m

    assert vicon_mm_to_ned_m((1000.0, 0.0, 0.0)) == pytest.approx((1.0, 0.0, 0.0))  # x: north
    assert vicon_mm_to_ned_m((0.0, 1000.0, 0.0)) == pytest.approx((0.0, -1.0, 0.0))  # y (left): west
    assert vicon_mm_to_ned_m((0.0, 0.0, 2500.0)) == pytest.approx((0.0, 0.0, -2.5))  # up: -down
    # a lab whose VICON x axis points east (heading 90 deg)
    assert vicon_mm_to_ned_m((1000.0, 0.0, 0.0), math.pi / 2) == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)
    assert vicon_mm_to_ned_m((0.0, 1000.0, 0.0), math.pi / 2) == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    for occluded in (None, (math.nan, 0.0, 0.0), (1.0, 2.0)):
        assert all(math.isnan(c) for c in vicon_mm_to_ned_m(occluded))


@settings(max_examples=100, deadline=None)
@given(st.tuples(*[st.floats(-1e5, 1e5)] * 3), st.floats(-math.pi, math.pi))
def test_vicon_conversion_keeps_distances_and_altitude(p: tuple[float, float, float], heading: float) -> None:
    from bridge.vicon import vicon_mm_to_ned_m

    n, e, d = vicon_mm_to_ned_m(p, heading)
    assert math.hypot(n, e) == pytest.approx(math.hypot(p[0], p[1]) / 1000, abs=1e-9)
    assert -d == pytest.approx(p[2] / 1000)  # altitude_m = -down_m = z_up / 1000


class FakeVicon:
    """Stands in for pyvicon_datastream: the module (Result, StreamMode, PyViconDatastream) and its client."""

    class Result:
        Success = "Success"
        NoFrame = "NoFrame"

    class StreamMode:
        ClientPull = "ClientPull"

    def __init__(self, frames: list[dict[str, Any]]) -> None:
        self.frames = frames
        self.connected: list[str] = []

    def PyViconDatastream(self) -> Any:
        fake = self

        class Client:
            i = -1

            def connect(self, host: str) -> str:
                fake.connected.append(host)
                return "Success"

            def enable_marker_data(self) -> str:
                return "Success"

            def set_stream_mode(self, mode: str) -> str:
                return "Success"

            def get_frame(self) -> str:
                if self.i + 1 >= len(fake.frames):
                    return "NoFrame"
                self.i += 1
                return "Success"

            def frame(self) -> dict[str, Any]:
                return fake.frames[self.i]

            def get_frame_number(self) -> int:
                return int(self.frame()["n"])

            def get_latency_total(self) -> float:
                return 0.004

            def get_subject_count(self) -> int:
                return 1

            def get_subject_name(self, index: int) -> str:
                return "blimp"

            def get_marker_count(self, subject: str) -> int:
                return len(self.frame()["markers"])

            def get_marker_name(self, subject: str, index: int) -> str:
                return str(list(self.frame()["markers"])[index])

            def get_marker_global_translation(self, subject: str, marker: str) -> Any:
                p = self.frame()["markers"][marker]
                return None if p is None else np.array(p)

            def disconnect(self) -> str:
                return "Success"

        return Client()


def test_vicon_source_publishes_frames_in_ned_metres_with_occlusion_as_nan() -> None:
    import time

    from bridge.vicon import ViconSource

    frames = [{"n": 100, "markers": {"front": (1500.0, 0.0, 1000.0), "left": (0.0, 400.0, 900.0),
                                     "right": (0.0, -400.0, 900.0)}},
              {"n": 101, "markers": {"front": (1510.0, 0.0, 1000.0), "left": None, "right": (0.0, -400.0, 900.0)}}]
    fake = FakeVicon(frames)
    got: list[wire.ViconMarkers] = []
    src = ViconSource("vicon.lab:801", got.append, lambda: 5 * S, datastream=fake)
    src.start()
    deadline = time.monotonic() + 5.0
    while len(got) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    src.stop()
    assert fake.connected == ["vicon.lab:801"]
    a, b = got
    assert (a.frame_number, b.frame_number) == (100, 101)
    assert a.stamp_ns == 5 * S - 4 * MS  # the clock minus the SDK's latency
    assert a.marker_names == ("front", "left", "right")
    assert a.positions_ned_m[0] == pytest.approx((1.5, 0.0, -1.0))
    assert a.positions_ned_m[1] == pytest.approx((0.0, -0.4, -0.9))
    assert all(math.isnan(c) for c in b.positions_ned_m[1])
    wire.decode(wire.encode(b), wire.ViconMarkers)  # NaN travels as null


def test_the_magnetometer_rides_in_highres_imu_and_is_published_only_when_its_bits_say_new(rig: Rig) -> None:
    vehicle = M.MAVLink(None, rig.bridge.vehicle_system, 1)
    rig.published.clear()
    mag_bits = 0b111111111  # accel, gyro, mag
    for k, bits in enumerate((mag_bits, 0b111111, mag_bits)):
        msg = vehicle.highres_imu_encode(1_000_000 + 10_000 * k, 0, 0, -9.8, 0, 0, 0, 0.21, -0.03, 0.43, 0, 0, 0, 20,
                                         bits)
        rig.published += rig.bridge.receive(vl.pack(vehicle, msg), rig.now_ns).messages
    mags = rig.of(wire.MagnetometerSample)
    assert [m.stamp_ns for m in mags] == [1_000_000_000, 1_020_000_000]  # the IMU's stamp; not the one without
    assert mags[0].field_frd_gauss == pytest.approx((0.21, -0.03, 0.43), abs=1e-6)  # gauss, float32
    assert len(rig.of(wire.ImuSample)) == 3 and rig.bridge.counters["mag"] == 2


def test_the_process_has_a_publisher_for_every_message_the_core_publishes() -> None:
    """Every sensor of the wire contract (a new one once went unpublished: 4,000 'zenoh publish failed')."""
    import typing

    from bridge.process import TELEMETRY_TOPICS

    for cls in (*typing.get_args(wire.SensorMessage), wire.VehicleAttitude, wire.VehicleStatus, wire.HomePosition):
        assert cls.TOPIC in TELEMETRY_TOPICS, cls.__name__
    assert wire.MagnetometerSample.TOPIC in TELEMETRY_TOPICS


def test_the_vehicle_home_is_asked_for_at_link_up_and_published() -> None:
    r = Rig(vehicle=Vehicle(VehicleSettings(home_lat_deg=-33.8567844, home_lon_deg=151.2152967, home_alt_m=12.5)))
    r.run(200 * MS)
    asked = [m for m in vehicle_msgs(r.to_vehicle) if m.get_type() == "COMMAND_LONG"
             and m.command == M.MAV_CMD_REQUEST_MESSAGE and int(m.param1) == M.MAVLINK_MSG_ID_HOME_POSITION]
    assert len(asked) == 1
    (home,) = r.of(wire.HomePosition)
    assert (home.lat_deg, home.lon_deg, home.alt_m) == pytest.approx((-33.8567844, 151.2152967, 12.5), abs=1e-7)
    assert home.stamp_ns > 0 and r.bridge.home == home
    r.run(6 * S)  # it came: not asked again
    assert len(r.of(wire.HomePosition)) == 1 and r.bridge.counters["home"] == 1


def test_a_lost_home_position_is_asked_for_again() -> None:
    bridge = MavlinkBridge(BridgeSettings(home_request_s=1.0))
    r2 = Rig(bridge=bridge)
    r2.run(200 * MS)
    bridge.home = None  # as if the HOME_POSITION had been lost on the way
    before = len(r2.of(wire.HomePosition))
    r2.run(1200 * MS)
    assert len(r2.of(wire.HomePosition)) == before + 1


def test_home_from_mavlink_refuses_a_vehicle_without_one() -> None:
    from bridge.mavlink_bridge import home_from_mavlink

    mav = M.MAVLink(None, 1, 1)
    empty = mav.home_position_encode(0, 0, 0, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0)
    assert home_from_mavlink(empty, 5) is None
    ok = mav.home_position_encode(473977420, 85455940, 488000, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0)
    home = home_from_mavlink(ok, 5)
    assert home is not None and home.stamp_ns == 5 and home.alt_m == pytest.approx(488.0)
