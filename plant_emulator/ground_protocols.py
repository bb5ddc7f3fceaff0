"""What stock ground stations (QGroundControl, MAVProxy, MAVSDK) ask a vehicle on connect, answered honestly.

Pure: payloads in, payloads out. :class:`plant_emulator.vehicle.Vehicle` wraps them in MAVLink messages.

* **MAVLink FTP** (``FILE_TRANSFER_PROTOCOL``): the vehicle has no file system, so every request that
  names a file or directory is refused at once with a NAK ``FileNotFound`` and every other operation
  with ``UnknownCommand``; only ``TerminateSession`` and ``ResetSessions`` are ACKed (there is nothing to
  end). MAVProxy and QGroundControl try ``@PARAM/param.pck`` first and, on the NAK, fall back to
  ``PARAM_REQUEST_LIST`` within a second; unanswered, each retried for about 10 s and then printed
  ``FTP: request timed out``. The vehicle also does not advertise ``MAV_PROTOCOL_CAPABILITY_FTP``.
* **Missions**: the vehicle stores none (the ground station flies it by force setpoints), so a download
  is an empty mission (``MISSION_COUNT`` 0) and an upload of one or more items is refused with
  ``MISSION_ACK MAV_MISSION_UNSUPPORTED`` and a STATUSTEXT saying why (:data:`MISSION_REFUSED_TEXT`).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

from pymavlink.dialects.v20 import common as mavlink2

M = mavlink2

# MAVLink FTP (https://mavlink.io/en/services/ftp.html): header is seq u16, session u8, opcode u8, size u8,
# req_opcode u8, burst_complete u8, padding u8, offset u32; then up to 239 bytes of data
FTP_HEADER = struct.Struct("<HBBBBBBI")
FTP_PAYLOAD_LEN = 251
OP_NONE, OP_TERMINATE_SESSION, OP_RESET_SESSIONS = 0, 1, 2
OP_LIST_DIRECTORY, OP_OPEN_FILE_RO, OP_READ_FILE, OP_CREATE_FILE, OP_WRITE_FILE = 3, 4, 5, 6, 7
OP_REMOVE_FILE, OP_CREATE_DIRECTORY, OP_REMOVE_DIRECTORY, OP_OPEN_FILE_WO = 8, 9, 10, 11
OP_TRUNCATE_FILE, OP_RENAME, OP_CALC_FILE_CRC32, OP_BURST_READ_FILE = 12, 13, 14, 15
OP_ACK, OP_NAK = 128, 129
ERR_UNKNOWN_COMMAND, ERR_FILE_NOT_FOUND = 7, 10
_NAMES_A_PATH = frozenset({OP_LIST_DIRECTORY, OP_OPEN_FILE_RO, OP_CREATE_FILE, OP_REMOVE_FILE, OP_CREATE_DIRECTORY,
                           OP_REMOVE_DIRECTORY, OP_OPEN_FILE_WO, OP_TRUNCATE_FILE, OP_RENAME, OP_CALC_FILE_CRC32})
"""Operations whose request carries a path: there is no such file (the vehicle has no file system)."""

MISSION_REFUSED_TEXT = "Mission upload refused: no mission storage"
"""STATUSTEXT sent with the refusal of a mission upload (at most 50 characters)."""


def ftp_reply(request: Sequence[int]) -> list[int] | None:
    """The reply payload (251 bytes) to an FTP request payload; None for a reply-type opcode (ACK/NAK: ignore)."""
    seq, session, opcode, _size, _req, _burst, _pad, _offset = FTP_HEADER.unpack(bytes(request[:FTP_HEADER.size]))
    if opcode in (OP_ACK, OP_NAK):
        return None
    if opcode in (OP_TERMINATE_SESSION, OP_RESET_SESSIONS):
        reply_opcode, data = OP_ACK, b""
    else:
        reply_opcode = OP_NAK
        data = bytes([ERR_FILE_NOT_FOUND if opcode in _NAMES_A_PATH else ERR_UNKNOWN_COMMAND])
    header = FTP_HEADER.pack((seq + 1) % 65536, session, reply_opcode, len(data), opcode, 0, 0, 0)
    return list((header + data).ljust(FTP_PAYLOAD_LEN, b"\x00"))


def ftp_parse(payload: Sequence[int]) -> tuple[int, int, int, int, int, bytes]:
    """``(seq, session, opcode, size, req_opcode, data)`` of an FTP payload (for tests and logs)."""
    seq, session, opcode, size, req_opcode, _burst, _pad, _offset = FTP_HEADER.unpack(bytes(payload[:FTP_HEADER.size]))
    return seq, session, opcode, size, req_opcode, bytes(payload[FTP_HEADER.size:FTP_HEADER.size + size])


def mission_upload_result(count: int) -> int:
    """MISSION_ACK type for an upload of ``count`` items: an empty mission is what the vehicle has (ACCEPTED);
    anything else is UNSUPPORTED (no mission storage)."""
    return int(M.MAV_MISSION_ACCEPTED if count == 0 else M.MAV_MISSION_UNSUPPORTED)
