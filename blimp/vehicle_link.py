"""The MAVLink 2 contract between this ground station and its vehicle (firmware or emulator).

Force setpoint
--------------
The ground station closes the position loop itself and commands *forces*: body-FRD ``Fx, Fy, Fz``
in newtons. No stock MAVLink message carries that in a way an autopilot honours:
``SET_ACTUATOR_CONTROL_TARGET`` / ``ACTUATOR_OUTPUT`` are normalised actuator values (mixer
dependent, no units), ``SET_ATTITUDE_TARGET`` is thrust plus attitude, and
``SET_POSITION_TARGET_LOCAL_NED``'s ``POSITION_TARGET_TYPEMASK_FORCE_SET`` bit (which turns the
acceleration fields into forces) is accepted by no autopilot (PX4 and ArduPilot ignore or reject it).
So the force command is a *contract between this GCS and this vehicle*, carried in that stock
message so that every MAVLink tool (pymavlink, MAVProxy, Wireshark, MCAP logs) can decode it:

* message ``SET_POSITION_TARGET_LOCAL_NED`` (id 84), ``target_system`` = the vehicle,
* ``coordinate_frame = MAV_FRAME_BODY_FRD`` (12),
* ``type_mask`` = ignore x, y, z, vx, vy, vz, yaw and yaw rate, plus ``FORCE_SET`` (512); the three
  acceleration-ignore bits are *clear*: ``FORCE_SETPOINT_TYPE_MASK`` = 3647,
* ``afx, afy, afz`` = force on the hull, body FRD, N (finite, ``|F| <= max_abs_force_n`` per axis;
  the vehicle's actuators saturate at their own, smaller limit),
* every other field zero. A vehicle that receives anything else in this message rejects it.

The vehicle applies a setpoint only while armed and enters a failsafe (zero thrust) when setpoints
stop for longer than its command timeout. Setpoints are signed with MAVLink 2 signing when a key is
configured on both ends.

Everything here is pure: ``pymavlink.dialects.v20.common`` only (never ``pymavlink.mavutil``, whose
import sets the dialect and the environment), bytes in and messages out, no sockets or clocks.
"""

from __future__ import annotations

import hashlib
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

log = logging.getLogger(__name__)

MAV_TYPE_AIRSHIP = mavlink2.MAV_TYPE_AIRSHIP
"""The vehicle's HEARTBEAT type."""
MAV_AUTOPILOT = mavlink2.MAV_AUTOPILOT_GENERIC
"""The vehicle's HEARTBEAT autopilot (no PX4/ArduPilot mode semantics)."""
VEHICLE_COMPONENT_ID = mavlink2.MAV_COMP_ID_AUTOPILOT1
"""Component id of the vehicle's autopilot (MAVSDK discovers autopilots only on component 1)."""
GCS_COMPONENT_ID = mavlink2.MAV_COMP_ID_MISSIONPLANNER
"""Component id the ground station uses (190)."""
CUSTOM_MODE_FORCE = 1
"""HEARTBEAT ``custom_mode`` of the only flight mode: external force control by the GCS."""

FORCE_SETPOINT_MSG_ID = mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
FORCE_SETPOINT_FRAME = mavlink2.MAV_FRAME_BODY_FRD
FORCE_SETPOINT_TYPE_MASK = (
    mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_FORCE_SET
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
"""Type mask of a force setpoint (3647): everything ignored but afx/afy/afz, which carry force."""
DEFAULT_MAX_ABS_FORCE_N = 20.0
"""Setpoints with a larger force on any axis are garbage, not commands (actuators saturate at 5 N)."""

SIGNING_EPOCH_UNIX_S = 1420070400
"""MAVLink 2 signing timestamps count 10 µs units since 2015-01-01 00:00:00 UTC."""


class ForceSetpointError(ValueError):
    """A message that is not a valid force setpoint. ``kind`` is a short counter key, ``reason`` text."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(f"{kind}: {reason}")
        self.kind = kind
        self.reason = reason


@dataclass(frozen=True)
class ForceSetpoint:
    """A decoded force command."""

    time_boot_ms: int
    """Sender's time stamp, ms since its boot."""
    target_system: int
    """System the command is for."""
    target_component: int
    """Component the command is for (0: any)."""
    force_body_n: tuple[float, float, float]
    """Commanded force on the hull, body FRD, N."""
    source_system: int
    """System id of the sender."""
    source_component: int
    """Component id of the sender."""


def _check_force(force_body_n: Sequence[float], max_abs_force_n: float) -> tuple[float, float, float]:
    if len(force_body_n) != 3:
        raise ForceSetpointError("wrong_shape", f"expected 3 force components, got {len(force_body_n)}")
    f = (float(force_body_n[0]), float(force_body_n[1]), float(force_body_n[2]))
    if not all(math.isfinite(c) for c in f):
        raise ForceSetpointError("not_finite", f"force {f} has NaN or infinite components")
    if max(abs(c) for c in f) > max_abs_force_n:
        raise ForceSetpointError("out_of_range", f"force {f} exceeds ±{max_abs_force_n} N on an axis")
    return f


def encode_force_setpoint(
    mav: mavlink2.MAVLink,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    force_body_n: Sequence[float],
    max_abs_force_n: float = DEFAULT_MAX_ABS_FORCE_N,
) -> mavlink2.MAVLink_set_position_target_local_ned_message:
    """Build the force-setpoint message (pack it with :func:`pack`); refuse NaN or out-of-range force."""
    fx, fy, fz = _check_force(force_body_n, max_abs_force_n)
    return mav.set_position_target_local_ned_encode(
        int(time_boot_ms) & 0xFFFFFFFF, target_system, target_component, FORCE_SETPOINT_FRAME,
        FORCE_SETPOINT_TYPE_MASK, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, fx, fy, fz, 0.0, 0.0,
    )


def decode_force_setpoint(msg: Any, max_abs_force_n: float = DEFAULT_MAX_ABS_FORCE_N) -> ForceSetpoint:
    """Check a received ``SET_POSITION_TARGET_LOCAL_NED`` against the contract; raise :class:`ForceSetpointError`."""
    if msg.get_msgId() != FORCE_SETPOINT_MSG_ID:
        raise ForceSetpointError("wrong_message", f"{msg.get_type()} is not SET_POSITION_TARGET_LOCAL_NED")
    if msg.coordinate_frame != FORCE_SETPOINT_FRAME:
        raise ForceSetpointError(
            "wrong_frame",
            f"coordinate_frame {msg.coordinate_frame} is not MAV_FRAME_BODY_FRD ({FORCE_SETPOINT_FRAME})")
    if msg.type_mask != FORCE_SETPOINT_TYPE_MASK:
        raise ForceSetpointError(
            "wrong_type_mask", f"type_mask {msg.type_mask} is not the force-setpoint mask {FORCE_SETPOINT_TYPE_MASK}")
    force = _check_force((msg.afx, msg.afy, msg.afz), max_abs_force_n)
    return ForceSetpoint(int(msg.time_boot_ms), int(msg.target_system), int(msg.target_component), force,
                         int(msg.get_srcSystem()), int(msg.get_srcComponent()))


# ----------------------------------------------------------------------------------------------
# Packing, parsing and signing (shared by the vehicle and the bridge)


def pack(mav: mavlink2.MAVLink, msg: Any) -> bytes:
    """Serialise ``msg`` with ``mav``'s ids, sequence number and signing; advance the sequence."""
    buf: bytes = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    mav.total_packets_sent += 1
    mav.total_bytes_sent += len(buf)
    return buf


def signing_timestamp(unix_ns: int) -> int:
    """MAVLink 2 signing timestamp (10 µs units since 2015-01-01) for a UNIX time in ns."""
    return max(0, (unix_ns - SIGNING_EPOCH_UNIX_S * 1_000_000_000) // 10_000)


PASSPHRASE_PREFIX = "passphrase:"


def signing_key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key of a passphrase: SHA-256 of its ASCII bytes, as MAVProxy's ``signing setup`` /
    ``signing key PASSPHRASE`` derive it (so both ends can be configured with the same words)."""
    if not passphrase:
        raise ValueError("signing passphrase must not be empty")
    try:
        raw = passphrase.encode("ascii")
    except UnicodeEncodeError:
        raise ValueError("signing passphrase must be ASCII (MAVProxy derives the key from its ASCII bytes)") from None
    return hashlib.sha256(raw).digest()


def load_signing_key(path: str | Path) -> bytes:
    """Read a 32-byte MAVLink 2 signing key: 32 raw bytes, 64 hex digits (whitespace ignored), or a line
    ``passphrase:WORDS`` (key = SHA-256 of WORDS, as MAVProxy derives it)."""
    data = Path(path).read_bytes()
    if data.lstrip().startswith(PASSPHRASE_PREFIX.encode()):  # before the raw check: a 32-byte passphrase line
        try:
            return signing_key_from_passphrase(data.decode("ascii").strip()[len(PASSPHRASE_PREFIX):].strip())
        except (UnicodeDecodeError, ValueError) as exc:
            raise ValueError(f"signing key file {path}: {exc}") from None
    if len(data) == 32:
        return data
    try:
        key = bytes.fromhex(data.decode("ascii").strip())
    except (UnicodeDecodeError, ValueError):
        raise ValueError(f"signing key file {path}: expected 32 raw bytes or 64 hex digits") from None
    if len(key) != 32:
        raise ValueError(f"signing key file {path}: expected 32 bytes, got {len(key)}")
    return key


def setup_signing(mav: mavlink2.MAVLink, key: bytes, link_id: int, initial_timestamp: int,
                  sign_outgoing: bool = True) -> None:
    """Enable MAVLink 2 signing on ``mav``: outgoing messages signed, unsigned incoming rejected."""
    if len(key) != 32:
        raise ValueError(f"signing key must be 32 bytes, got {len(key)}")
    if not 0 <= link_id <= 255:
        raise ValueError(f"signing link id must be in [0, 255], got {link_id}")
    mav.signing.secret_key = bytes(key)
    mav.signing.link_id = link_id
    mav.signing.timestamp = max(mav.signing.timestamp, initial_timestamp)
    mav.signing.sign_outgoing = sign_outgoing
    mav.signing.allow_unsigned_callback = None


@dataclass
class DecodeResult:
    """Messages and rejections from one datagram."""

    messages: list[Any] = field(default_factory=list)
    """Decoded messages (CRC and, when signing is on, signature checked)."""
    errors: list[tuple[str, str]] = field(default_factory=list)
    """``(kind, detail)`` for each rejected piece: ``bad_prefix``, ``bad_crc``, ``bad_signature``,
    ``unsigned``, ``bad_length``, ``truncated``, ``unknown_message``, ``bad_data``."""


class DatagramDecoder:
    """Decode whole datagrams (UDP: each datagram holds whole MAVLink frames) without raising.

    A frame cut off at the end of a datagram is reported as ``truncated`` and dropped, so it cannot
    corrupt the next datagram. With signing on, unsigned frames are ``unsigned`` and frames whose
    signature or timestamp is wrong are ``bad_signature``.
    """

    def __init__(self, mav: mavlink2.MAVLink) -> None:
        self.mav = mav
        mav.robust_parsing = True
        mav.check_signature = self._check_signature
        self.previous_key: bytes | None = None
        """During a key rotation: the old key, still accepted on incoming frames (never used to sign)."""
        self.accepted_with_previous_key = 0

    def rotate_key(self, new_key: bytes, keep_previous: bool = True) -> None:
        """Sign and verify with ``new_key`` from now on (``self.mav`` must have signing set up).

        With ``keep_previous`` frames signed with the old key are still accepted (and counted in
        :attr:`accepted_with_previous_key`) until :meth:`retire_previous_key`, so the two ends of a link
        can be re-keyed one after the other without a gap. Replay timestamps carry over.
        """
        if len(new_key) != 32:
            raise ValueError(f"signing key must be 32 bytes, got {len(new_key)}")
        old = self.mav.signing.secret_key
        if old is None:
            raise ValueError("signing is not set up on this link (setup_signing first)")
        self.mav.signing.secret_key = bytes(new_key)
        self.previous_key = bytes(old) if keep_previous and old != new_key else None

    def retire_previous_key(self) -> None:
        """End a rotation: frames signed with the old key are rejected from now on."""
        self.previous_key = None

    def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """pymavlink's check, but the signature is verified *before* the replay timestamp is stored.

        pymavlink records a frame's timestamp even when its signature is wrong, so one forged frame
        with a far-future timestamp would lock the real sender out; here it changes nothing.
        """
        key = self.mav.signing.secret_key
        assert key is not None
        signed, signature = bytes(msgbuf[:-6]), bytes(msgbuf[-6:])
        if hashlib.sha256(key + signed).digest()[:6] == signature:
            return bool(mavlink2.MAVLink.check_signature(self.mav, msgbuf, src_system, src_component))
        old = self.previous_key
        if old is None or hashlib.sha256(old + signed).digest()[:6] != signature:
            return False
        self.mav.signing.secret_key = old  # pymavlink's timestamp checks recompute with the signing key
        try:
            ok = bool(mavlink2.MAVLink.check_signature(self.mav, msgbuf, src_system, src_component))
        finally:
            self.mav.signing.secret_key = key
        self.accepted_with_previous_key += ok
        return ok

    def _reset(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        self.mav.have_prefix_error = False

    def decode(self, datagram: bytes) -> DecodeResult:
        result = DecodeResult()
        self._reset()
        try:
            msgs = self.mav.parse_buffer(datagram) or []
        except Exception as exc:  # pymavlink raises a zoo of exceptions on hostile input
            result.errors.append(("bad_data", f"{type(exc).__name__}: {exc}"))
            msgs = []
        for m in msgs:
            if isinstance(m, mavlink2.MAVLink_bad_data):
                result.errors.append((_classify(m), str(m.reason)))
            elif isinstance(m, mavlink2.MAVLink_unknown):
                result.errors.append(("unknown_message", m.get_type()))
            else:
                result.messages.append(m)
        if self.mav.buf_len() > 0:
            result.errors.append(("truncated", f"{self.mav.buf_len()} bytes of an incomplete frame"))
        self._reset()
        return result


def _classify(bad: Any) -> str:
    r = str(bad.reason).lower()
    if "signature" in r:
        # pymavlink says "Invalid signature" for both; the frame's incompat flags tell them apart
        data = bytes(bad.data)
        signed = (len(data) > 2 and data[0] == mavlink2.PROTOCOL_MARKER_V2
                  and bool(data[2] & mavlink2.MAVLINK_IFLAG_SIGNED))
        return "bad_signature" if signed else "unsigned"
    if "crc" in r:
        return "bad_crc"
    if "prefix" in r:
        return "bad_prefix"
    if "length" in r:
        return "bad_length"
    return "bad_data"
