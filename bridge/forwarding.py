"""Ground stations beside the bridge (QGroundControl, MAVProxy, MAVSDK): what they may send the vehicle. Pure.

``blimp bridge --forward URL`` (repeatable) gives the vehicle's MAVLink to extra endpoints, the way PX4
SITL offers a GCS link on UDP 14550 beside the API/offboard link on 14540, or mavlink-router and MAVProxy's
``--out`` do: every frame the bridge accepted from the vehicle goes out on each endpoint byte for byte (the
vehicle's own signature kept), except those addressed to the bridge itself. What a peer sends is decoded and
checked by the bridge before any of it reaches the vehicle (:meth:`bridge.mavlink_bridge.MavlinkBridge.receive_peer`):

* **Signing**: with a key, a peer's frames must be signed with the vehicle link's key (MAVProxy ``signing key``)
  and are forwarded with their own signature; unsigned or wrongly signed ones are dropped and counted. The
  bridge never signs for a peer, so a forward endpoint does not open a signed link to any local process.
* **Arming and flying stay with the station**: the station (supervisor, control lock) is the only one that
  arms, disarms or commands force, through ``gcs/vehicle_cmd`` and ``gcs/force_cmd``. A peer may *read*
  everything (telemetry, parameters, the mission, the home position, message intervals) and ask for
  messages, but whatever would change what flies is refused by the bridge, answered so the peer does not
  wait (COMMAND_ACK DENIED, MISSION_ACK DENIED) and said in a STATUSTEXT: arming, modes, setpoints, manual
  control, parameter writes, mission uploads, FTP writes, and the rates of the streams the bridge asked for.
  Deny by default: a message type not in :data:`PEER_MESSAGES` is refused. The answers go out in the
  vehicle's name (its system and autopilot component: the bridge is the vehicle's gate on that endpoint),
  because MAVSDK and QGroundControl match a COMMAND_ACK to the command's target and otherwise time out
  (MAVSDK's disarm came back TIMEOUT after seconds of retries); the STATUSTEXT names the bridge.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

M = mavlink2

PEER_MESSAGES = frozenset({
    "HEARTBEAT", "PING", "TIMESYNC", "SYSTEM_TIME", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ",
    "PARAM_EXT_REQUEST_LIST", "PARAM_EXT_REQUEST_READ", "MISSION_REQUEST_LIST", "MISSION_REQUEST",
    "MISSION_REQUEST_INT", "MISSION_ACK", "FILE_TRANSFER_PROTOCOL", "COMMAND_LONG", "COMMAND_INT",
})
"""Message types a peer may send the vehicle (commands and FTP further checked by their content)."""
PEER_COMMANDS = frozenset({
    M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_GET_MESSAGE_INTERVAL,
    M.MAV_CMD_GET_HOME_POSITION, M.MAV_CMD_REQUEST_PROTOCOL_VERSION, M.MAV_CMD_SET_MESSAGE_INTERVAL,
})
"""Commands a peer may send (SET_MESSAGE_INTERVAL only for a stream the bridge did not ask for)."""
MISSION_WRITES = frozenset({"MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_CLEAR_ALL",
                            "MISSION_SET_CURRENT", "MISSION_WRITE_PARTIAL_LIST"})
FTP_READ_OPCODES = frozenset({0, 1, 2, 3, 4, 5, 14, 15})
"""MAVLink FTP opcodes that only read: None, TerminateSession, ResetSessions, ListDirectory, OpenFileRO,
ReadFile, CalcFileCRC32, BurstReadFile."""
FTP_OPCODE_OFFSET = 3
"""Byte of the opcode in an FTP payload (after seq u16 and session u8)."""

REASON_TEXT = {
    "arming": "arm/disarm only by the station",
    "command": "command refused: the station flies",
    "stream_rate": "",
    "param_write": "param writes refused: the station flies",
    "mission_write": "mission upload refused: the station flies",
    "ftp_write": "FTP writes refused: the station flies",
    "flight_control": "setpoints only from the station",
    "other_target": "",
    "not_allowed": "",
}
"""STATUSTEXT (after ``bridge: ``) sent to the peer with a refusal; empty: refused without a word."""
QUIET_REASONS = frozenset({"stream_rate", "other_target", "not_allowed"})
"""Refusals of what ground stations send by themselves on connect: logged at INFO (the others at WARNING)."""


def peer_refusal(msg: Any, protected_streams: Collection[int], vehicle_system: int | None) -> str | None:
    """Why a peer's message must not reach the vehicle (a key of :data:`REASON_TEXT`), or None to forward it.

    ``protected_streams``: message ids whose rate the bridge set (a peer may not change them);
    ``vehicle_system``: the vehicle's system id, None while unknown (a message for another system is refused).
    """
    kind = msg.get_type()
    target = getattr(msg, "target_system", 0)
    if vehicle_system is not None and target not in (0, vehicle_system):
        return "other_target"
    if kind in MISSION_WRITES:
        return "mission_write"
    if kind in ("PARAM_SET", "PARAM_EXT_SET"):
        return "param_write"
    if kind == "REQUEST_DATA_STREAM":  # the old way to set rates (MAVProxy sends it on connect)
        return "stream_rate"
    if kind.startswith("SET_") or kind in ("MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE"):
        return "flight_control"
    if kind not in PEER_MESSAGES:
        return "not_allowed"
    if kind in ("COMMAND_LONG", "COMMAND_INT"):
        if msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            return "arming"
        if msg.command not in PEER_COMMANDS:
            return "command"
        if msg.command == M.MAV_CMD_SET_MESSAGE_INTERVAL and (
                not math.isfinite(msg.param1) or round(msg.param1) in protected_streams):
            return "stream_rate"
    if kind == "FILE_TRANSFER_PROTOCOL" and msg.payload[FTP_OPCODE_OFFSET] not in FTP_READ_OPCODES:
        return "ftp_write"
    return None


def refusal_replies(mav: Any, msg: Any, reason: str) -> list[Any]:
    """The messages that tell the peer its ``msg`` was refused (encoded with the bridge's ``mav``; not packed)."""
    src, comp = msg.get_srcSystem(), msg.get_srcComponent()
    out: list[Any] = []
    kind = msg.get_type()
    if kind in ("COMMAND_LONG", "COMMAND_INT"):
        out.append(mav.command_ack_encode(msg.command, M.MAV_RESULT_DENIED, 0, 0, src, comp))
    elif kind in MISSION_WRITES:
        out.append(mav.mission_ack_encode(src, comp, M.MAV_MISSION_DENIED, getattr(msg, "mission_type", 0)))
    text = REASON_TEXT.get(reason, "")
    if text:
        out.append(mav.statustext_encode(M.MAV_SEVERITY_WARNING, f"bridge: {text}".encode("ascii")[:50]))
    return out


def addressed_to(msg: Any, system_id: int, component_id: int) -> bool:
    """Whether ``msg`` names exactly this system and component as its target (not forwarded to peers)."""
    return (getattr(msg, "target_system", None) == system_id
            and getattr(msg, "target_component", None) == component_id)
