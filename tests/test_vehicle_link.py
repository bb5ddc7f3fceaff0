"""The force-setpoint contract and the datagram decoder (pure, no sockets)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from blimp import vehicle_link as vl


def gcs_and_vehicle() -> tuple[mavlink2.MAVLink, mavlink2.MAVLink]:
    return mavlink2.MAVLink(None, 255, vl.GCS_COMPONENT_ID), mavlink2.MAVLink(None, 1, 1)


def test_type_mask_is_the_documented_one() -> None:
    assert vl.FORCE_SETPOINT_TYPE_MASK == 3647
    assert vl.FORCE_SETPOINT_TYPE_MASK & mavlink2.POSITION_TARGET_TYPEMASK_FORCE_SET
    accel_bits = (mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
                  | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
    assert vl.FORCE_SETPOINT_TYPE_MASK & accel_bits == 0
    assert vl.FORCE_SETPOINT_FRAME == 12


def test_round_trip_through_bytes() -> None:
    gcs, veh = gcs_and_vehicle()
    msg = vl.encode_force_setpoint(gcs, 1234, 1, 1, (1.5, -0.25, -2.0))
    result = vl.DatagramDecoder(veh).decode(vl.pack(gcs, msg))
    assert result.errors == []
    sp = vl.decode_force_setpoint(result.messages[0])
    assert sp.force_body_n == (1.5, -0.25, -2.0)
    assert (sp.time_boot_ms, sp.target_system, sp.target_component) == (1234, 1, 1)
    assert (sp.source_system, sp.source_component) == (255, vl.GCS_COMPONENT_ID)


def test_pack_advances_the_sequence() -> None:
    gcs, veh = gcs_and_vehicle()
    bufs = [vl.pack(gcs, vl.encode_force_setpoint(gcs, 0, 1, 1, (0, 0, 0))) for _ in range(3)]
    seqs = [vl.DatagramDecoder(veh).decode(b).messages[0].get_seq() for b in bufs]
    assert seqs == [0, 1, 2]


@pytest.mark.parametrize("force", [(math.nan, 0, 0), (0, math.inf, 0), (0, 0, -math.inf), (25.0, 0, 0), (1, 2)])
def test_encode_refuses_garbage(force: tuple[float, ...]) -> None:
    gcs, _ = gcs_and_vehicle()
    with pytest.raises(vl.ForceSetpointError):
        vl.encode_force_setpoint(gcs, 0, 1, 1, force)


def _raw_setpoint(frame: int = 12, mask: int = vl.FORCE_SETPOINT_TYPE_MASK,
                  force: tuple[float, float, float] = (1, 2, 3)) -> Any:
    gcs, veh = gcs_and_vehicle()
    msg = gcs.set_position_target_local_ned_encode(5, 1, 1, frame, mask, 0, 0, 0, 0, 0, 0, *force, 0, 0)
    return vl.DatagramDecoder(veh).decode(vl.pack(gcs, msg)).messages[0]


@pytest.mark.parametrize(
    ("kwargs", "kind"),
    [
        ({"frame": mavlink2.MAV_FRAME_LOCAL_NED}, "wrong_frame"),
        ({"mask": 0b110111111000}, "wrong_type_mask"),  # an ordinary acceleration setpoint
        ({"mask": vl.FORCE_SETPOINT_TYPE_MASK | 64}, "wrong_type_mask"),  # ax ignored
        ({"force": (math.nan, 0.0, 0.0)}, "not_finite"),
        ({"force": (0.0, math.inf, 0.0)}, "not_finite"),
        ({"force": (0.0, 0.0, -20.5)}, "out_of_range"),
    ],
)
def test_decode_rejects_with_a_reason(kwargs: dict, kind: str) -> None:
    with pytest.raises(vl.ForceSetpointError) as info:
        vl.decode_force_setpoint(_raw_setpoint(**kwargs))
    assert info.value.kind == kind
    assert info.value.reason


def test_limit_is_configurable() -> None:
    msg = _raw_setpoint(force=(8.0, 0.0, 0.0))
    assert vl.decode_force_setpoint(msg).force_body_n[0] == 8.0
    with pytest.raises(vl.ForceSetpointError, match="out_of_range"):
        vl.decode_force_setpoint(msg, max_abs_force_n=5.0)


def test_decode_rejects_other_messages() -> None:
    gcs, veh = gcs_and_vehicle()
    hb = vl.DatagramDecoder(veh).decode(vl.pack(gcs, gcs.heartbeat_encode(6, 8, 0, 0, 0))).messages[0]
    with pytest.raises(vl.ForceSetpointError, match="wrong_message"):
        vl.decode_force_setpoint(hb)


def test_decoder_classifies_damage() -> None:
    gcs, veh = gcs_and_vehicle()
    dec = vl.DatagramDecoder(veh)
    good = vl.pack(gcs, vl.encode_force_setpoint(gcs, 0, 1, 1, (1, 0, 0)))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(vl.pack(gcs, gcs.heartbeat_encode(6, 8, 0, 0, 0)))
    assert [k for k, _ in dec.decode(bytes(bad_crc)).errors] == ["bad_crc"]
    assert [k for k, _ in dec.decode(good[:-5]).errors] == ["truncated"]
    assert next(k for k, _ in dec.decode(b"\x00hello").errors) == "bad_prefix"
    assert dec.decode(b"").errors == []
    # a message id this dialect does not know (and a CRC we cannot check): unknown_message
    unknown[7:10] = (0xFF, 0xFF, 0x00)
    assert [k for k, _ in dec.decode(bytes(unknown)).errors] == ["unknown_message"]
    # a truncated frame does not poison the next datagram; two frames in one datagram both decode
    assert len(dec.decode(good + good).messages) == 2
    assert dec.decode(good).errors == []


def test_signing_accepts_good_and_rejects_unsigned_forged_and_replayed() -> None:
    key = bytes(range(32))
    t0 = vl.signing_timestamp(1_800_000_000 * 10**9)
    gcs, veh = gcs_and_vehicle()
    vl.setup_signing(veh, key, 0, t0)
    dec = vl.DatagramDecoder(veh)
    msg = vl.encode_force_setpoint(gcs, 0, 1, 1, (1, 0, 0))
    assert [k for k, _ in dec.decode(vl.pack(gcs, msg)).errors] == ["unsigned"]
    forger = mavlink2.MAVLink(None, 255, vl.GCS_COMPONENT_ID)
    vl.setup_signing(forger, bytes(32), 0, t0 + 10**9)  # wrong key, far-future timestamp
    assert [k for k, _ in dec.decode(vl.pack(forger, msg)).errors] == ["bad_signature"]
    vl.setup_signing(gcs, key, 0, t0)
    signed = vl.pack(gcs, msg)
    result = dec.decode(signed)
    assert result.errors == [] and result.messages[0]._signed  # the forgery did not lock us out
    assert [k for k, _ in dec.decode(signed).errors] == ["bad_signature"]  # replay


def test_signing_timestamp_epoch() -> None:
    assert vl.signing_timestamp(vl.SIGNING_EPOCH_UNIX_S * 10**9) == 0
    assert vl.signing_timestamp((vl.SIGNING_EPOCH_UNIX_S + 1) * 10**9) == 100_000


def test_load_signing_key(tmp_path: Path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(32)))
    hexfile = tmp_path / "hex.key"
    hexfile.write_text(bytes(range(32)).hex() + "\n")
    bad = tmp_path / "bad.key"
    bad.write_text("not a key")
    assert vl.load_signing_key(raw) == bytes(range(32))
    assert vl.load_signing_key(hexfile) == bytes(range(32))
    with pytest.raises(ValueError, match="32"):
        vl.load_signing_key(bad)
