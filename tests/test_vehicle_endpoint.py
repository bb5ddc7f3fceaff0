"""The sans-I/O vehicle: bytes in, bytes out, simulated time passed in by the test."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M  # noqa: N812 - MAVLink's own constant names read best

from blimp import vehicle_link as vl
from blimp.wire import AltimeterSample, GpsFix, ImuSample
from plant_emulator.vehicle import PARAMS, Vehicle, VehicleSettings

MS = 1_000_000
S = 1_000_000_000
KEY = bytes(range(32))
T0_SIGN = vl.signing_timestamp(1_800_000_000 * S)


class Gcs:
    """A test ground station: encodes with its own MAVLink object and decodes the vehicle's replies."""

    def __init__(self, vehicle: Vehicle, key: bytes | None = None, system_id: int = 255) -> None:
        self.vehicle = vehicle
        self.mav = M.MAVLink(None, system_id, vl.GCS_COMPONENT_ID)
        self.decoder = vl.DatagramDecoder(M.MAVLink(None, system_id, vl.GCS_COMPONENT_ID))
        if key is not None:
            vl.setup_signing(self.mav, key, 1, T0_SIGN)
            vl.setup_signing(self.decoder.mav, key, 1, T0_SIGN)
        self.now_ns = 0

    def decode(self, datagrams: Iterable[bytes]) -> list[Any]:
        out = []
        for d in datagrams:
            r = self.decoder.decode(d)
            assert r.errors == [], r.errors
            out.extend(r.messages)
        return out

    def send(self, msg: Any) -> list[Any]:
        return self.decode(self.vehicle.receive(vl.pack(self.mav, msg), self.now_ns))

    def send_raw(self, data: bytes) -> list[Any]:
        return self.decode(self.vehicle.receive(data, self.now_ns))

    def command(self, cmd: int, *params: float, target: int = 1) -> list[Any]:
        p = [*params, *([0.0] * (7 - len(params)))]
        return self.send(self.mav.command_long_encode(target, 1, cmd, 0, *p))

    def ack(self, replies: list[Any], cmd: int) -> int:
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK" and m.command == cmd]
        assert len(acks) == 1, replies
        return int(acks[0].result)

    def setpoint(self, force: tuple[float, float, float] = (1.0, 0.0, -2.0)) -> list[Any]:
        return self.send(vl.encode_force_setpoint(self.mav, self.now_ns // MS, 1, 1, force))

    def poll(self) -> list[Any]:
        return self.decode(self.vehicle.poll(self.now_ns))

    def run(self, duration_ns: int, step_ns: int = 10 * MS, feed: bool = True) -> list[Any]:
        """Advance time in physics-sized steps, feeding an IMU sample per step, collecting telemetry."""
        out = []
        end = self.now_ns + duration_ns
        while self.now_ns < end:
            self.now_ns += step_ns
            if feed:
                feed_plant(self.vehicle, self.now_ns)
            out.extend(self.poll())
        return out


def imu(now_ns: int) -> ImuSample:
    return ImuSample(now_ns, (0.01, 0.02, 0.03), (0.1, 0.2, -9.8))


def feed_plant(vehicle: Vehicle, now_ns: int, state: Any = None, ground: bool = True, msgs: Any = None) -> None:
    vehicle.update_plant(now_ns, np.zeros(12) if state is None else state, np.zeros(3), np.zeros(3), ground,
                         [imu(now_ns)] if msgs is None else msgs)


def types(msgs: list[Any], name: str) -> list[Any]:
    return [m for m in msgs if m.get_type() == name]


@pytest.fixture
def vehicle() -> Vehicle:
    return Vehicle(VehicleSettings())


@pytest.fixture
def gcs(vehicle: Vehicle) -> Gcs:
    return Gcs(vehicle)


def armed(gcs: Gcs) -> Gcs:
    gcs.run(100 * MS)
    assert gcs.ack(gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1), M.MAV_CMD_COMPONENT_ARM_DISARM) == 0
    return gcs


# ------------------------------------------------------------------------------------------------


def test_heartbeat_at_1hz_as_an_airship_from_component_1(gcs: Gcs) -> None:
    hbs = types(gcs.poll() + gcs.run(3 * S), "HEARTBEAT")
    assert len(hbs) == 4  # t = 0, 1, 2, 3 s
    hb = hbs[0]
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_AIRSHIP, M.MAV_AUTOPILOT_GENERIC)
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.system_status == M.MAV_STATE_STANDBY
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == vl.CUSTOM_MODE_FORCE


def test_default_stream_rates(gcs: Gcs) -> None:
    msgs = gcs.run(2 * S)
    counts = {name: len(types(msgs, name)) / 2.0 for name in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
                                                                "GLOBAL_POSITION_INT", "HIGHRES_IMU", "SYS_STATUS",
                                                                "EXTENDED_SYS_STATE", "SYSTEM_TIME")}
    assert counts == pytest.approx({"ATTITUDE": 50, "ATTITUDE_QUATERNION": 50, "LOCAL_POSITION_NED": 30,
                                    "GLOBAL_POSITION_INT": 10, "HIGHRES_IMU": 50, "SYS_STATUS": 1,
                                    "EXTENDED_SYS_STATE": 1, "SYSTEM_TIME": 1}, abs=1)


def test_param_request_list_sends_every_param(gcs: Gcs) -> None:
    values = gcs.send(gcs.mav.param_request_list_encode(1, 1))
    assert len(values) == len(PARAMS)
    assert {v.param_id for v in values} == {p.name for p in PARAMS}
    assert sorted(v.param_index for v in values) == list(range(len(PARAMS)))
    assert all(v.param_count == len(PARAMS) and v.param_type == M.MAV_PARAM_TYPE_REAL32 for v in values)
    by_name = {v.param_id: v.param_value for v in values}
    assert by_name["FS_CMD_TMO"] == pytest.approx(0.5)
    assert by_name["BLMP_MASS"] == pytest.approx(3.964)
    assert by_name["BLMP_FMAX_Y"] == pytest.approx(5.0)


def test_param_read_by_name_and_index(gcs: Gcs) -> None:
    (v,) = gcs.send(gcs.mav.param_request_read_encode(1, 1, b"BLMP_VOLUME", -1))
    assert v.param_id == "BLMP_VOLUME" and v.param_value == pytest.approx(3.553)
    (w,) = gcs.send(gcs.mav.param_request_read_encode(1, 1, b"", v.param_index))
    assert w.param_id == "BLMP_VOLUME"
    assert gcs.send(gcs.mav.param_request_read_encode(1, 1, b"NO_SUCH", -1)) == []
    assert gcs.vehicle.counters["param_unknown"] == 1


def test_param_set_changes_and_echoes(gcs: Gcs, vehicle: Vehicle) -> None:
    (echo,) = gcs.send(gcs.mav.param_set_encode(1, 1, b"FS_CMD_TMO", 1.25, M.MAV_PARAM_TYPE_REAL32))
    assert (echo.param_id, echo.param_value) == ("FS_CMD_TMO", 1.25)
    assert vehicle.params["FS_CMD_TMO"] == 1.25 and vehicle.command_timeout_ns == 1_250_000_000


def test_param_set_of_a_model_param_rebuilds_the_airship(gcs: Gcs, vehicle: Vehicle) -> None:
    rev = vehicle.model_revision
    (echo,) = gcs.send(gcs.mav.param_set_encode(1, 1, b"BLMP_FMAX_X", 3.0, M.MAV_PARAM_TYPE_REAL32))
    assert echo.param_value == 3.0
    assert vehicle.airship.force_limit_n == (3.0, 5.0, 5.0)
    assert vehicle.model_revision == rev + 1


def test_param_set_out_of_range_is_rejected_and_echoes_the_old_value(gcs: Gcs, vehicle: Vehicle) -> None:
    replies = gcs.send(gcs.mav.param_set_encode(1, 1, b"FS_CMD_TMO", 99.0, M.MAV_PARAM_TYPE_REAL32))
    (echo,) = types(replies, "PARAM_VALUE")
    assert echo.param_value == pytest.approx(0.5)
    assert types(replies, "STATUSTEXT")
    (echo,) = types(gcs.send(gcs.mav.param_set_encode(1, 1, b"BLMP_MASS", math.nan, 9)), "PARAM_VALUE")
    assert echo.param_value == pytest.approx(3.964)
    assert vehicle.counters["param_set_rejected"] == 2
    assert gcs.send(gcs.mav.param_set_encode(1, 1, b"NOPE", 1.0, 9)) == []


def test_arming_needs_the_imu_unless_forced(vehicle: Vehicle, gcs: Gcs) -> None:
    replies = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert gcs.ack(replies, M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_DENIED
    assert "IMU" in types(replies, "STATUSTEXT")[0].text
    (status,) = types(gcs.decode(vehicle.emit(M.MAVLINK_MSG_ID_SYS_STATUS, 0)), "SYS_STATUS")
    assert not status.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    replies = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
    assert gcs.ack(replies, M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_ACCEPTED
    assert vehicle.armed


def test_arm_ack_and_heartbeat_armed_bit(gcs: Gcs, vehicle: Vehicle) -> None:
    msgs = gcs.run(1100 * MS)
    (status,) = types(msgs, "SYS_STATUS")[-1:]
    assert status.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK  # armable
    replies = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert gcs.ack(replies, M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_ACCEPTED
    (hb,) = types(replies, "HEARTBEAT")
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == M.MAV_STATE_ACTIVE
    gcs.setpoint()
    hb = types(gcs.run(1 * S), "HEARTBEAT")[-1]
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    # disarm on the ground: accepted; heartbeat bit clears
    replies = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert gcs.ack(replies, M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_ACCEPTED
    assert not types(replies, "HEARTBEAT")[0].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert not vehicle.armed


def test_disarm_in_the_air_needs_force(gcs: Gcs, vehicle: Vehicle) -> None:
    armed(gcs)
    gcs.now_ns += 10 * MS
    feed_plant(vehicle, gcs.now_ns, ground=False)
    assert gcs.ack(gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0), 400) == M.MAV_RESULT_DENIED
    assert vehicle.armed
    assert gcs.ack(gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196), 400) == M.MAV_RESULT_ACCEPTED
    assert not vehicle.armed


def test_command_int_arms_too_and_nan_params_are_fine(gcs: Gcs, vehicle: Vehicle) -> None:
    gcs.run(100 * MS)
    replies = gcs.send(gcs.mav.command_int_encode(1, 1, 0, 400, 0, 0, 1.0, math.nan, math.nan, math.nan, 0, 0,
                                                  math.nan))
    assert gcs.ack(replies, 400) == M.MAV_RESULT_ACCEPTED and vehicle.armed


def test_setpoint_ignored_when_disarmed(gcs: Gcs, vehicle: Vehicle) -> None:
    gcs.run(100 * MS)
    gcs.setpoint((2.0, 0.0, 0.0))
    assert vehicle.force_command_body_n(gcs.now_ns) == (0.0, 0.0, 0.0)
    assert vehicle.counters["setpoint_disarmed"] == 1
    assert not vehicle.failsafe


def test_setpoint_for_another_system_is_ignored(gcs: Gcs, vehicle: Vehicle) -> None:
    armed(gcs)
    gcs.send(vl.encode_force_setpoint(gcs.mav, 0, 2, 1, (3.0, 0.0, 0.0)))
    assert vehicle.force_command_body_n(gcs.now_ns) == (0.0, 0.0, 0.0)
    assert vehicle.counters["setpoint_wrong_target"] == 1


def test_failsafe_after_timeout_and_recovery_on_a_fresh_stream(gcs: Gcs, vehicle: Vehicle) -> None:
    armed(gcs)
    for _ in range(10):
        gcs.run(100 * MS)
        gcs.setpoint((1.0, 0.0, -2.0))
    assert vehicle.force_command_body_n(gcs.now_ns) == (1.0, 0.0, -2.0)
    last_setpoint_ns = gcs.now_ns
    # silence: still fine at exactly the timeout, failsafe just after it
    msgs = gcs.run(500 * MS)
    assert not vehicle.failsafe
    msgs = gcs.run(20 * MS)
    assert vehicle.failsafe
    assert vehicle.force_command_body_n(gcs.now_ns) == (0.0, 0.0, 0.0)
    assert 500 * MS < gcs.now_ns - last_setpoint_ns <= 520 * MS
    (hb,) = types(msgs, "HEARTBEAT")
    assert hb.system_status == M.MAV_STATE_CRITICAL and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    (text,) = types(msgs, "STATUSTEXT")
    assert text.severity == M.MAV_SEVERITY_CRITICAL and "Failsafe" in text.text
    status = types(gcs.run(1 * S), "SYS_STATUS")[-1]
    assert not status.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    assert status.errors_count1 == 1
    # sparse setpoints (gaps longer than the timeout) do not end it
    for _ in range(6):
        gcs.setpoint()
        gcs.run(600 * MS)
    assert vehicle.failsafe
    # a fresh stream does: 4 are not enough, the 5th is
    for _ in range(4):
        gcs.setpoint((0.5, 0.0, 0.0))
        gcs.run(100 * MS)
    assert vehicle.failsafe and vehicle.force_command_body_n(gcs.now_ns) == (0.0, 0.0, 0.0)
    replies = gcs.setpoint((0.5, 0.0, 0.0))
    assert not vehicle.failsafe
    assert vehicle.force_command_body_n(gcs.now_ns) == (0.5, 0.0, 0.0)
    assert types(replies, "HEARTBEAT")[0].system_status == M.MAV_STATE_ACTIVE
    assert vehicle.counters["failsafe_entries"] == 1


def test_failsafe_fires_when_no_setpoint_ever_arrives_after_arming(gcs: Gcs, vehicle: Vehicle) -> None:
    armed(gcs)
    gcs.run(490 * MS)
    assert not vehicle.failsafe
    gcs.run(30 * MS)
    assert vehicle.failsafe


def test_nan_and_out_of_range_setpoints_are_rejected_and_counted(gcs: Gcs, vehicle: Vehicle,
                                                                 caplog: pytest.LogCaptureFixture) -> None:
    armed(gcs)
    gcs.setpoint((1.0, 0.0, 0.0))
    nan_sp = gcs.mav.set_position_target_local_ned_encode(0, 1, 1, 12, vl.FORCE_SETPOINT_TYPE_MASK, 0, 0, 0, 0, 0, 0,
                                                          math.nan, 0, 0, 0, 0)
    big_sp = gcs.mav.set_position_target_local_ned_encode(0, 1, 1, 12, vl.FORCE_SETPOINT_TYPE_MASK, 0, 0, 0, 0, 0, 0,
                                                          0, 50.0, 0, 0, 0)
    frame_sp = gcs.mav.set_position_target_local_ned_encode(0, 1, 1, 1, vl.FORCE_SETPOINT_TYPE_MASK, 0, 0, 0, 0, 0, 0,
                                                            0, 1.0, 0, 0, 0)
    with caplog.at_level(logging.WARNING, logger="plant_emulator.vehicle"):
        for m in (nan_sp, nan_sp, big_sp, frame_sp):
            gcs.send(m)
    assert vehicle.counters["setpoint_not_finite"] == 2
    assert vehicle.counters["setpoint_out_of_range"] == 1
    assert vehicle.counters["setpoint_wrong_frame"] == 1
    assert vehicle.force_command_body_n(gcs.now_ns) == (1.0, 0.0, 0.0)  # the last valid one still holds
    assert len([r for r in caplog.records if "not_finite" in r.getMessage()]) == 1  # logged once per kind
    # rejected setpoints do not feed the command stream: the failsafe still fires
    for _ in range(8):
        gcs.run(100 * MS)
        gcs.send(nan_sp)
    assert vehicle.failsafe


def test_garbage_datagrams_are_counted_and_the_vehicle_keeps_flying(gcs: Gcs, vehicle: Vehicle) -> None:
    armed(gcs)
    good = vl.pack(gcs.mav, vl.encode_force_setpoint(gcs.mav, 0, 1, 1, (1.0, 0.0, 0.0)))
    bad_crc = bytearray(good)
    bad_crc[12] ^= 0x55
    rng = np.random.default_rng(1)
    for data in (b"", b"\xfd", good[:10], bytes(bad_crc), b"GET / HTTP/1.1\r\n\r\n",
                 *(rng.bytes(int(n)) for n in rng.integers(1, 300, 50)), b"\xfd\xff" + bytes(300)):
        gcs.send_raw(data)
    assert vehicle.counters["bad_crc"] >= 1
    assert vehicle.counters["truncated"] >= 2
    assert vehicle.counters["bad_prefix"] >= 1
    gcs.send_raw(good)
    assert vehicle.force_command_body_n(gcs.now_ns) == (1.0, 0.0, 0.0)
    assert types(gcs.run(1 * S), "HEARTBEAT")


def test_unknown_and_unhandled_messages_are_counted(gcs: Gcs, vehicle: Vehicle) -> None:
    unknown = bytearray(vl.pack(gcs.mav, gcs.mav.heartbeat_encode(6, 8, 0, 0, 0)))
    unknown[7:10] = (0x10, 0x27, 0x00)  # message id 10000
    gcs.send_raw(bytes(unknown))
    gcs.send(gcs.mav.manual_control_encode(1, 0, 0, 500, 0, 0))
    assert vehicle.counters["unknown_message"] == 1
    assert vehicle.counters["unhandled:MANUAL_CONTROL"] == 1


def test_signing_rejects_unsigned_and_forged_accepts_signed() -> None:
    vehicle = Vehicle(VehicleSettings(signing_key=KEY, signing_timestamp0=T0_SIGN))
    plain, forger, signed = Gcs(vehicle), Gcs(vehicle, key=bytes(32)), Gcs(vehicle, key=KEY)
    feed_plant(vehicle, 10 * MS)
    for g in (plain, forger, signed):
        g.now_ns = 20 * MS
    plain.decoder = signed.decoder  # to read the vehicle's (signed) replies
    forger.decoder = signed.decoder
    assert plain.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == []
    assert forger.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == []
    assert not vehicle.armed
    assert vehicle.counters["unsigned"] == 1 and vehicle.counters["bad_signature"] == 1
    replies = signed.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert signed.ack(replies, 400) == M.MAV_RESULT_ACCEPTED and vehicle.armed
    assert all(m._signed for m in replies)  # our replies carry a valid signature
    # an unsigned force setpoint is rejected too
    plain.setpoint((2.0, 0.0, 0.0))
    assert vehicle.counters["unsigned"] == 2
    signed.setpoint((1.0, 0.0, 0.0))
    assert vehicle.force_command_body_n(20 * MS) == (1.0, 0.0, 0.0)


def test_set_message_interval_changes_a_rate(gcs: Gcs) -> None:
    replies = gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 100_000)  # 10 Hz
    assert gcs.ack(replies, M.MAV_CMD_SET_MESSAGE_INTERVAL) == M.MAV_RESULT_ACCEPTED
    assert len(types(gcs.run(2 * S), "ATTITUDE")) == pytest.approx(20, abs=1)
    gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1)  # off
    assert types(gcs.run(1 * S), "ATTITUDE") == []
    gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0)  # default
    assert len(types(gcs.run(1 * S), "ATTITUDE")) == pytest.approx(50, abs=1)
    (iv,) = types(gcs.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE), "MESSAGE_INTERVAL")
    assert iv.interval_us == 20_000
    replies = gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_MISSION_ITEM, 100_000)
    assert gcs.ack(replies, M.MAV_CMD_SET_MESSAGE_INTERVAL) == M.MAV_RESULT_DENIED


@pytest.mark.parametrize("msg_id", [65536, 70000, -1, 2.0**40, 1.5])
def test_message_interval_of_an_id_outside_uint16_is_denied(gcs: Gcs, vehicle: Vehicle, msg_id: float) -> None:
    """MESSAGE_INTERVAL.message_id is a uint16: such an id was ACKed ACCEPTED, then failed to pack."""
    replies = gcs.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, msg_id)
    assert gcs.ack(replies, M.MAV_CMD_GET_MESSAGE_INTERVAL) == M.MAV_RESULT_DENIED
    assert types(replies, "MESSAGE_INTERVAL") == []
    replies = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_MESSAGE_INTERVAL, msg_id)
    assert gcs.ack(replies, M.MAV_CMD_REQUEST_MESSAGE) == M.MAV_RESULT_DENIED
    assert types(replies, "MESSAGE_INTERVAL") == []
    assert vehicle.counters["handler_error"] == 0
    # the edges of the range are answered
    for edge, interval_us in ((0, 1_000_000), (65535, 0)):
        replies = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_MESSAGE_INTERVAL, edge)
        assert gcs.ack(replies, M.MAV_CMD_REQUEST_MESSAGE) == M.MAV_RESULT_ACCEPTED
        (iv,) = types(replies, "MESSAGE_INTERVAL")
        assert (iv.message_id, iv.interval_us) == (edge, interval_us)


def test_request_message_answers_autopilot_version_and_home(gcs: Gcs) -> None:
    replies = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert gcs.ack(replies, M.MAV_CMD_REQUEST_MESSAGE) == M.MAV_RESULT_ACCEPTED
    (ver,) = types(replies, "AUTOPILOT_VERSION")
    # exactly what it does: MAVLink 2, float parameters, COMMAND_INT, the MISSION_INT protocol (an empty
    # mission); no FTP (declined), no SET_POSITION_TARGET_LOCAL_NED (only the force contract rides on it)
    assert ver.capabilities == (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                                | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
    replies = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    (home,) = types(replies, "HOME_POSITION")
    assert home.latitude == round(47.397742e7) and home.altitude == 488_000
    replies = gcs.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert gcs.ack(replies, 520) == M.MAV_RESULT_ACCEPTED and types(replies, "AUTOPILOT_VERSION")
    assert gcs.ack(gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 12345), 512) == M.MAV_RESULT_DENIED
    assert gcs.ack(gcs.command(M.MAV_CMD_NAV_TAKEOFF), M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_UNSUPPORTED
    assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, 148, target=7) == []  # not for us: no ACK


def test_sensor_telemetry_carries_the_samples(gcs: Gcs, vehicle: Vehicle) -> None:
    state = np.zeros(12)
    state[6:9] = (10.0, -5.0, -3.0)
    state[11] = math.radians(90.0)
    gps = GpsFix(200 * MS, 0, 3, 47.4, 8.5, 491.0, (1.0, 2.0, 0.0), 1.5, 2.5, 9)
    alt = AltimeterSample(200 * MS, 3.05, 0.2, 7.0)
    alt_far = AltimeterSample(300 * MS, math.nan, 0.2, 7.0)
    gcs.now_ns = 200 * MS
    feed_plant(vehicle, gcs.now_ns, state=state, ground=False, msgs=[imu(gcs.now_ns), gps, alt])
    msgs = gcs.poll()
    (raw,) = types(msgs, "GPS_RAW_INT")
    assert (raw.lat, raw.lon, raw.alt, raw.fix_type, raw.satellites_visible) == (474_000_000, 85_000_000, 491_000, 3, 9)
    assert raw.h_acc == 1500 and raw.vel == round(math.hypot(1, 2) * 100)
    (dist,) = types(msgs, "DISTANCE_SENSOR")
    assert dist.current_distance == 305 and dist.orientation == M.MAV_SENSOR_ROTATION_PITCH_270
    (hr,) = types(msgs, "HIGHRES_IMU")
    assert hr.zacc == pytest.approx(-9.8) and hr.xgyro == pytest.approx(0.01)
    (lp,) = types(msgs, "LOCAL_POSITION_NED")
    assert (lp.x, lp.y, lp.z) == (10.0, -5.0, -3.0)
    (gp,) = types(msgs, "GLOBAL_POSITION_INT")
    assert gp.relative_alt == 3000 and gp.alt == 491_000 and gp.hdg == 9000 and gp.lat > round(47.397742e7)
    (ext,) = types(msgs, "EXTENDED_SYS_STATE")
    assert ext.landed_state == M.MAV_LANDED_STATE_IN_AIR
    # the same sample is not sent twice; an out-of-range echo is max + 1 cm, "invalid"
    gcs.now_ns = 300 * MS
    feed_plant(vehicle, gcs.now_ns, state=state, ground=False, msgs=[alt_far])
    msgs = gcs.poll()
    assert types(msgs, "GPS_RAW_INT") == []
    (dist,) = types(msgs, "DISTANCE_SENSOR")
    assert dist.current_distance == 701 and dist.signal_quality == 1


def test_timesync_and_ping_are_answered(gcs: Gcs) -> None:
    gcs.now_ns = 123 * MS
    (ts,) = gcs.send(gcs.mav.timesync_encode(0, 777))
    assert (ts.tc1, ts.ts1) == (123 * MS, 777)
    (ping,) = gcs.send(gcs.mav.ping_encode(5, 9, 0, 0))
    assert (ping.seq, ping.target_system) == (9, 255)


# ------------------------------------------------------------------------------------------------
# The I/O loop in-process (a real socket on 127.0.0.1 nobody answers; no subprocess)


def _emulator(**changes: Any) -> Any:
    import dataclasses

    from plant_emulator.config import EmulatorConfig
    from plant_emulator.process import Emulator, UdpLink

    cfg = dataclasses.replace(EmulatorConfig(link_url="udpin:127.0.0.1:0", zenoh_enabled=False, status_period_s=0),
                              **changes)
    return Emulator(cfg, UdpLink(cfg.link))


def _run_for_wall_s(emu: Any, before: Callable[[], None] = lambda: None) -> float:
    """Run the emulator to its duration (after ``before``); the wall seconds it took."""
    import time

    try:
        before()
        t = time.monotonic()
        assert emu.run() == 0
        return time.monotonic() - t
    finally:
        emu.link.close()


def test_lockstep_without_a_gcs_does_not_hang_and_the_failsafe_fires_in_sim_time() -> None:
    emu = _emulator(clock="lockstep", lockstep_wall_timeout_s=0.01, duration_s=1.5)

    def arm() -> None:
        Gcs(emu.vehicle).command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
        assert emu.vehicle.armed

    wall = _run_for_wall_s(emu, arm)
    assert emu.sim.t_s == pytest.approx(1.5)
    assert emu.counters["lockstep_timeouts"] == 15
    assert emu.vehicle.failsafe and emu.vehicle.counters["failsafe_entries"] == 1
    assert wall < 1.0


def test_lockstep_with_a_silent_gcs_keeps_about_real_time_pace() -> None:
    # short control periods: after each wall timeout the emulator runs the periods that fit in it (5 here),
    # so heartbeats keep coming about once a wall second and the bridge does not declare the link lost
    emu = _emulator(clock="lockstep", control_period_s=0.02, lockstep_wall_timeout_s=0.1, duration_s=2.0)
    wall = _run_for_wall_s(emu)
    assert emu.sim.t_s == pytest.approx(2.0)
    # 100 periods of 0.02 s: one per timeout for the first 4 timeouts (a GCS slow for a moment), then 5 per
    # 0.1 s timeout (a silent GCS): real-time pace
    assert emu.counters["lockstep_timeouts"] == 4 + 20  # 4 periods, then 96 in 20 timeouts (the last one partial)
    assert 1.5 < wall < 4.0  # (one period per timeout was 10 s here)


def test_lockstep_a_late_answer_to_a_period_run_on_a_timeout_does_not_start_the_next_one() -> None:
    # issue 15: counted, each late answer started the next period early, and the emulator stayed that many
    # periods ahead of the station (every command applied a period later) for the rest of the run
    emu = _emulator(clock="lockstep", control_period_s=0.02)
    try:
        gcs = Gcs(emu.vehicle)
        gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
        emu._run_period(answered=True)  # period 0 (0-20 ms), answered
        emu._run_period(answered=False)  # period 1 (20-40 ms), run on a timeout
        assert emu.sim.t_ns == 40 * MS
        gcs.now_ns = 20 * MS  # the station's answer to period 1, late
        gcs.setpoint((1.0, 0.0, -2.0))
        assert not emu._new_answer()
        assert emu.vehicle.force_command_body_n(emu.sim.t_ns) == pytest.approx((1.0, 0.0, -2.0))  # still held
        gcs.now_ns = 40 * MS  # its answer to period 2 starts it
        gcs.setpoint((2.0, 0.0, -2.0))
        assert emu._new_answer()
        emu._run_period(answered=True)  # period 2 (40-60 ms)
        gcs.now_ns = 40 * MS  # a station a period behind (answering period 3 with period 2's stamp) still paces
        gcs.setpoint()
        assert emu._new_answer()
        gcs.now_ns = 0  # and so does an unstamped one
        gcs.setpoint()
        assert emu._new_answer()
        assert not emu._new_answer()  # (each one once)
    finally:
        emu.link.close()


def test_a_model_parameter_set_over_mavlink_rebuilds_the_plant() -> None:
    emu = _emulator(clock="lockstep")
    try:
        gcs = Gcs(emu.vehicle)
        (echo,) = gcs.send(gcs.mav.param_set_encode(1, 1, b"BLMP_MASS", 5.0, M.MAV_PARAM_TYPE_REAL32))
        assert echo.param_value == 5.0
        emu._advance(10, period_marker=True)
        assert emu.sim.model.params.mass_kg == 5.0
    finally:
        emu.link.close()


def test_realtime_runs_paced_to_the_wall_clock() -> None:
    import time

    emu = _emulator(duration_s=0.5)
    try:
        t = time.monotonic()
        emu.run()
        wall = time.monotonic() - t
    finally:
        emu.link.close()
    assert emu.sim.t_s == pytest.approx(0.5)
    assert 0.45 < wall < 0.8


def test_highres_imu_carries_a_new_magnetometer_reading_once(gcs: Gcs, vehicle: Vehicle) -> None:
    from blimp.wire import MagnetometerSample

    gcs.now_ns = 200 * MS
    feed_plant(vehicle, gcs.now_ns, msgs=[imu(gcs.now_ns), MagnetometerSample(200 * MS, (0.25, 0.01, 0.42))])
    (hr,) = types(gcs.poll(), "HIGHRES_IMU")
    assert hr.fields_updated == 0b111111111  # accel, gyro and mag new
    assert (hr.xmag, hr.ymag, hr.zmag) == pytest.approx((0.25, 0.01, 0.42), abs=1e-6)
    gcs.now_ns = 300 * MS  # a new IMU sample, the same magnetometer reading: not sent again
    feed_plant(vehicle, gcs.now_ns, msgs=[imu(gcs.now_ns)])
    (hr,) = types(gcs.poll(), "HIGHRES_IMU")
    assert hr.fields_updated == 0b111111 and (hr.xmag, hr.ymag, hr.zmag) == (0.0, 0.0, 0.0)


# ------------------------------------------------------------------------------------------------
# What ground stations ask on connect (plant_emulator.ground_protocols)


def _ftp_request(gcs: Gcs, opcode: int, seq: int = 7, session: int = 3, data: bytes = b"",
                 target: int = 1) -> list[Any]:
    from plant_emulator import ground_protocols as gp

    payload = gp.FTP_HEADER.pack(seq, session, opcode, len(data), 0, 0, 0, 0) + data
    return gcs.send(gcs.mav.file_transfer_protocol_encode(0, target, 1, list(payload.ljust(251, b"\x00"))))


def test_ftp_is_declined_at_once_with_a_nak(gcs: Gcs, vehicle: Vehicle) -> None:
    from plant_emulator import ground_protocols as gp

    # MAVProxy's and QGroundControl's first request: open @PARAM/param.pck -> NAK FileNotFound, addressed to it
    (reply,) = types(_ftp_request(gcs, gp.OP_OPEN_FILE_RO, data=b"@PARAM/param.pck?withdefaults=1"),
                     "FILE_TRANSFER_PROTOCOL")
    assert (reply.target_system, reply.target_component) == (255, vl.GCS_COMPONENT_ID)
    assert gp.ftp_parse(reply.payload) == (8, 3, gp.OP_NAK, 1, gp.OP_OPEN_FILE_RO, bytes([gp.ERR_FILE_NOT_FOUND]))
    (reply,) = types(_ftp_request(gcs, gp.OP_LIST_DIRECTORY, seq=65535, data=b"/"), "FILE_TRANSFER_PROTOCOL")
    assert gp.ftp_parse(reply.payload) == (0, 3, gp.OP_NAK, 1, gp.OP_LIST_DIRECTORY, bytes([gp.ERR_FILE_NOT_FOUND]))
    (reply,) = types(_ftp_request(gcs, gp.OP_BURST_READ_FILE), "FILE_TRANSFER_PROTOCOL")
    assert gp.ftp_parse(reply.payload)[2:] == (gp.OP_NAK, 1, gp.OP_BURST_READ_FILE, bytes([gp.ERR_UNKNOWN_COMMAND]))
    (reply,) = types(_ftp_request(gcs, gp.OP_TERMINATE_SESSION), "FILE_TRANSFER_PROTOCOL")
    assert gp.ftp_parse(reply.payload)[2:] == (gp.OP_ACK, 0, gp.OP_TERMINATE_SESSION, b"")
    # replies (a peer's ACK/NAK) and requests for another system are not answered
    assert types(_ftp_request(gcs, gp.OP_NAK), "FILE_TRANSFER_PROTOCOL") == []
    assert types(_ftp_request(gcs, gp.OP_OPEN_FILE_RO, target=9), "FILE_TRANSFER_PROTOCOL") == []
    assert vehicle.counters["ftp_declined"] == 4 and vehicle.counters["handler_error"] == 0


def test_mission_download_is_empty_and_uploads_are_refused_with_a_reason(gcs: Gcs, vehicle: Vehicle) -> None:
    from plant_emulator import ground_protocols as gp

    for mission_type in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY):
        (count,) = types(gcs.send(gcs.mav.mission_request_list_encode(1, 1, mission_type)), "MISSION_COUNT")
        assert (count.count, count.mission_type, count.target_system, count.target_component) == \
            (0, mission_type, 255, vl.GCS_COMPONENT_ID)
    (ack,) = types(gcs.send(gcs.mav.mission_request_int_encode(1, 1, 0)), "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_INVALID_SEQUENCE
    replies = gcs.send(gcs.mav.mission_count_encode(1, 1, 3, M.MAV_MISSION_TYPE_MISSION))
    (ack,) = types(replies, "MISSION_ACK")
    assert (ack.type, ack.target_system) == (M.MAV_MISSION_UNSUPPORTED, 255)
    (text,) = types(replies, "STATUSTEXT")
    assert text.text == gp.MISSION_REFUSED_TEXT and len(gp.MISSION_REFUSED_TEXT) <= 50
    assert text.severity == M.MAV_SEVERITY_WARNING
    # an empty upload and a clear leave what is there (nothing): accepted
    (ack,) = types(gcs.send(gcs.mav.mission_count_encode(1, 1, 0, M.MAV_MISSION_TYPE_MISSION)), "MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ACCEPTED
    (ack,) = types(gcs.send(gcs.mav.mission_clear_all_encode(1, 1, M.MAV_MISSION_TYPE_ALL)), "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_ALL)
    assert types(gcs.send(gcs.mav.mission_request_list_encode(2, 1)), "MISSION_COUNT") == []  # not for us


def test_sys_status_claims_no_fence_breach_and_get_home_position_is_answered(gcs: Gcs) -> None:
    (st,) = types(gcs.run(1100 * MS), "SYS_STATUS")[-1:]
    fence = M.MAV_SYS_STATUS_GEOFENCE
    # no fence onboard: not present, not enabled, and not breached (MAVProxy said "fence breach" on a clear bit)
    assert (st.onboard_control_sensors_present & fence, st.onboard_control_sensors_enabled & fence) == (0, 0)
    assert st.onboard_control_sensors_health & fence == fence
    gyro_accel = M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    assert st.onboard_control_sensors_health & gyro_accel == gyro_accel  # the IMU is fed
    mag = M.MAV_SYS_STATUS_SENSOR_3D_MAG  # emulated, not fed here: present and unhealthy
    assert st.onboard_control_sensors_present & mag == mag and st.onboard_control_sensors_health & mag == 0
    replies = gcs.command(M.MAV_CMD_GET_HOME_POSITION)
    assert gcs.ack(replies, M.MAV_CMD_GET_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
    (home,) = types(replies, "HOME_POSITION")
    assert home.longitude == round(8.545594e7)


def test_sys_status_reports_present_only_the_sensors_the_emulator_has() -> None:
    import dataclasses

    from plant_emulator.config import EmulatorConfig
    from plant_emulator.process import vehicle_settings

    cfg = EmulatorConfig()
    sensors = dataclasses.replace(cfg.plant.sensors, gps=dataclasses.replace(cfg.plant.sensors.gps, enabled=False))
    no_gps = dataclasses.replace(cfg, plant=dataclasses.replace(cfg.plant, sensors=sensors))
    settings = vehicle_settings(no_gps, None, 0)
    assert settings.sensors == {"imu", "altimeter", "mag"}
    gcs = Gcs(Vehicle(settings))
    (st,) = types(gcs.run(1100 * MS), "SYS_STATUS")[-1:]
    gps, laser = M.MAV_SYS_STATUS_SENSOR_GPS, M.MAV_SYS_STATUS_SENSOR_LASER_POSITION
    assert st.onboard_control_sensors_present & gps == 0 and st.onboard_control_sensors_enabled & gps == 0
    assert st.onboard_control_sensors_present & laser == laser  # the altimeter is there (not fed here: unhealthy)
    assert st.onboard_control_sensors_health & laser == 0
    assert vehicle_settings(cfg, None, 0).sensors == {"imu", "gps", "altimeter", "mag"}
    with pytest.raises(ValueError, match="unknown sensors \\['lidar'\\]"):
        Vehicle(VehicleSettings(sensors=frozenset({"imu", "lidar"})))
