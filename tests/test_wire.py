"""The wire contract: round trips, NaN handling, clear rejections, schemas that match the types."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from blimp import wire
from blimp.wire import AltimeterSample, GpsFix, ImuSample, ViconMarkers, WireError, decode, encode

NAN = math.nan
SAMPLES = [
    ViconMarkers(1_000_000, 7, ("front", "left", "right"), ((1.0, 2.0, -3.0), (NAN, NAN, NAN), (0.5, 0.25, -1.0))),
    ImuSample(2_000, (0.01, -0.02, 0.03), (0.1, 0.2, -9.8)),
    GpsFix(5_000, 4_800, 3, 47.397742, 8.545594, 490.0, (0.5, -0.25, 0.0), 1.2, 2.0, 11),
    AltimeterSample(3_000, NAN, 0.2, 7.0),
    wire.MagnetometerSample(4_000, (0.2, -0.01, 0.43)),
    wire.StateEstimate(1, (1.0, 2.0, -3.0), (0.1, 0.0, 0.0), (0.0, -0.29, 1.0), (0.0, 0.0, 0.01),
                       (NAN, NAN, NAN), (0.001, 0.001, 0.002), True, "vicon"),
    wire.Reference(2, "speed", 1.0, NAN, 0.0, 1.0, NAN, (NAN, NAN, NAN)),
    wire.ForceCommand(3, (0.5, -0.1, -1.8), "pid", True),
    wire.VehicleAttitude(4, (0.0, -0.29, 1.0), (0.0, 0.0, 0.01)),
    wire.VehicleStatus(5, True, 0.4, True, 4, False, 12.1, 87.0, "armed", 120, 0, False),
    wire.OperatorTargets(6, "op-1", "replace", ((0.0, 0.0, -2.0), (3.0, 1.0, -2.5)), (NAN, 0.5)),
    wire.OperatorCommand(7, "op-1", "select_controller", "mpc"),
    wire.VehicleCommand(7, "arm", "operator op-1 armed"),
    wire.SupervisorStatus(8, "armed", "operator op-1 armed", "mpc", ("mpc", "pid"), ("pass", "warn"), True, 0.21,
                          0, 0.01, True, True, "op-1", (3.0, 1.0, -2.5), ((0.0, 0.0, -2.0),),
                          ((0.1, 0.0, -2.0), (0.2, 0.0, -2.0)), False),
    wire.SimClock(9, 60.0),
    wire.Advisory(10, ("wind_beyond_envelope", "off_reference"), "wind 2.1 m/s ...", 2.1, 2.2, math.nan),
    wire.HomePosition(11, 47.397742, 8.545594, 488.0),
    wire.NedOrigin(12, 47.397742, 8.545594, 488.0, "vehicle", True),
    wire.PreflightReport(13, ("link", "battery"), ("pass", "fail"), ("up, report 0.10 s old", "10.80 V, 32 %"),
                         ("report <= 2 s old, link up", ">= 40 %"), ("link up", "battery low: 32 % < 40 %"),
                         (False, True), ("", "op-1"), True, "failed, overridden: battery"),
]


def _same(a: object, b: object) -> bool:
    return json.dumps(dataclasses.asdict(a), default=str) == json.dumps(dataclasses.asdict(b), default=str)  # type: ignore[call-overload]


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip_is_exact(msg: object) -> None:
    data = encode(msg)
    back = decode(data)
    assert type(back) is type(msg)
    assert _same(back, msg)
    assert encode(back) == data  # stable bytes: replay can compare byte for byte


def test_nan_travels_as_null() -> None:
    data = encode(SAMPLES[0])
    assert b"null" in data and b"NaN" not in data
    assert math.isnan(decode(data).positions_ned_m[1][0])


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        (b"\xff\xfe", "not JSON"),
        (b"[1,2]", "not a JSON object"),
        (b'{"_type":"Nope","_v":1}', "unknown message type"),
        (b'{"_type":"ImuSample","_v":9,"stamp_ns":1}', "unsupported version 9"),
        (b'{"_type":"ImuSample","_v":1,"stamp_ns":1,"gyro_frd_rad_s":[0,0,0]}', "missing field 'accel_frd_m_s2'"),
        (b'{"_type":"ImuSample","_v":1,"stamp_ns":"x","gyro_frd_rad_s":[0,0,0],"accel_frd_m_s2":[0,0,0]}',
         "ImuSample.stamp_ns: expected an integer"),
        (b'{"_type":"ImuSample","_v":1,"stamp_ns":1,"gyro_frd_rad_s":[0,0],"accel_frd_m_s2":[0,0,0]}',
         "expected 3 items, got 2"),
        (b'{"_type":"ImuSample","_v":1,"stamp_ns":1,"gyro_frd_rad_s":[0,0,0],"accel_frd_m_s2":[0,0,0],"x":1}',
         "unknown fields"),
        (b" " * 1_000_001, "exceeds the 1 MB limit"),
    ],
)
def test_malformed_payloads_are_rejected_with_a_reason(payload: bytes, message: str) -> None:
    with pytest.raises(WireError, match=message):
        decode(payload)


def test_expected_type_is_enforced() -> None:
    with pytest.raises(WireError, match="expected GpsFix, got ImuSample"):
        decode(encode(SAMPLES[1]), expected=GpsFix)


def test_infinite_values_cannot_be_sent() -> None:
    with pytest.raises(WireError, match="infinite"):
        encode(ImuSample(1, (math.inf, 0.0, 0.0), (0.0, 0.0, 0.0)))


@pytest.mark.parametrize("cls", list(wire.MESSAGE_TYPES.values()), ids=lambda c: c.__name__)
def test_schema_agrees_with_the_type(cls: type) -> None:
    schema = wire.json_schema(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    assert list(schema["properties"]) == ["_type", "_v", *names]
    for name in names:
        assert schema["properties"][name]["description"], f"{cls.__name__}.{name} has no unit/frame doc"
    sample = next(m for m in SAMPLES if type(m) is cls)
    body = json.loads(encode(sample))
    assert set(body) == set(schema["required"])


def test_keys_are_per_vehicle() -> None:
    assert wire.key("b1", ViconMarkers.TOPIC) == "blimp/b1/sensor/vicon"
    for bad in ("", "a/b", "a*", "x$"):
        with pytest.raises(ValueError, match="invalid vehicle id"):
            wire.key(bad, "t")
