"""Ground stations beside the bridge (``--forward``), sans-I/O: the bridge core between the real sans-I/O vehicle
and a peer (a MAVProxy-like GCS, system 255 component 230, as MAVProxy is), simulated time."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M  # noqa: N812 - MAVLink's own constant names read best

from blimp import vehicle_link as vl
from blimp import wire
from bridge import forwarding
from bridge.mavlink_bridge import BridgeSettings, MavlinkBridge, Output
from plant_emulator import ground_protocols as gp
from plant_emulator.vehicle import Vehicle, VehicleSettings

MS = 1_000_000
S = 1_000_000_000
KEY = bytes(range(32))
T0_SIGN = vl.signing_timestamp(1_800_000_000 * S)
PEER = (255, 230)


class Rig:
    """Vehicle <-> bridge (one forward endpoint) <-> peer, wired back to back on one simulated clock."""

    def __init__(self, key: bytes | None = None, peer_key: bytes | None = None, peer: tuple[int, int] = PEER) -> None:
        sign = {"signing_key": key, "signing_timestamp0": T0_SIGN} if key else {}
        self.bridge = MavlinkBridge(BridgeSettings(forward_peers=1, **sign))  # type: ignore[arg-type]
        self.vehicle = Vehicle(VehicleSettings(signing_key=key, signing_timestamp0=T0_SIGN))
        self.peer_mav = M.MAVLink(None, *peer)
        self.peer_decoder = vl.DatagramDecoder(M.MAVLink(None, *peer))
        if peer_key is not None:
            vl.setup_signing(self.peer_mav, peer_key, 3, T0_SIGN + 100)
        self.now_ns = 0
        self.to_peer: list[Any] = []
        self.peer_replies: list[Any] = []
        self.to_vehicle: list[bytes] = []

    def _take(self, out: Output) -> None:
        for d in out.datagrams:
            self.to_vehicle.append(d)
            for v in self.vehicle.receive(d, self.now_ns):
                self._take(self.bridge.receive(v, self.now_ns))
        for d in out.forward:
            self.to_peer.extend(self.peer_decoder.decode(d).messages)
        for peer, d in out.to_peers:
            assert peer == 0
            self.peer_replies.extend(self.peer_decoder.decode(d).messages)

    def run(self, duration_ns: int, dt_ns: int = 10 * MS) -> None:
        end = self.now_ns + duration_ns
        while self.now_ns < end:
            self.now_ns += dt_ns
            self.vehicle.update_plant(self.now_ns, np.zeros(12), np.zeros(3), np.zeros(3), True,
                                      [wire.ImuSample(self.now_ns, (0.0, 0.0, 0.0), (0.0, 0.0, -9.81))])
            for v in self.vehicle.poll(self.now_ns):
                self._take(self.bridge.receive(v, self.now_ns))
            self._take(self.bridge.poll(self.now_ns))

    def peer_send(self, msg: Any) -> list[bytes]:
        """The peer sends ``msg``; returns what the bridge passed on to the vehicle."""
        before = len(self.to_vehicle)
        self._take(self.bridge.receive_peer(0, vl.pack(self.peer_mav, msg), self.now_ns))
        return self.to_vehicle[before:]


def types(msgs: list[Any], name: str) -> list[Any]:
    return [m for m in msgs if m.get_type() == name]


@pytest.fixture
def rig() -> Rig:
    r = Rig()
    r.run(2 * S)
    assert r.bridge.link_ok
    return r


def test_the_vehicles_frames_reach_the_peer_byte_for_byte_but_not_those_addressed_to_the_bridge(rig: Rig) -> None:
    hb = types(rig.to_peer, "HEARTBEAT")
    assert len(hb) == 3 and all(m.get_srcSystem() == 1 and m.type == M.MAV_TYPE_AIRSHIP for m in hb)
    assert len(types(rig.to_peer, "HIGHRES_IMU")) > 150  # the bridge's 100 Hz request applies to the peer too
    # the vehicle's answers to the bridge's own stream requests (COMMAND_ACK to 255/240) stay with the bridge
    assert types(rig.to_peer, "COMMAND_ACK") == []
    assert rig.bridge.counters["ack_accepted"] == 5  # the four stream rates and the HOME_POSITION request
    # frames are the vehicle's bytes: a re-encode would change nothing here, but a signature must survive
    frame = rig.vehicle.poll(rig.now_ns + 1 * S)
    out = rig.bridge.receive(frame[0], rig.now_ns + 1 * S)
    assert out.forward == [frame[0]]


def test_a_peer_reads_parameters_the_mission_and_ftp_is_declined_through_the_bridge(rig: Rig) -> None:
    passed = rig.peer_send(rig.peer_mav.param_request_list_encode(1, 1))
    assert len(passed) == 1 and rig.vehicle.counters["rx_messages"] > 0
    values = types(rig.to_peer, "PARAM_VALUE")
    assert len(values) == 15 and {v.param_index for v in values} == set(range(15))
    rig.peer_send(rig.peer_mav.mission_request_list_encode(1, 1))
    (count,) = types(rig.to_peer, "MISSION_COUNT")
    assert (count.count, count.target_system, count.target_component) == (0, *PEER)
    payload = gp.FTP_HEADER.pack(0, 9, gp.OP_OPEN_FILE_RO, 16, 0, 0, 0, 0) + b"@PARAM/param.pck"
    rig.peer_send(rig.peer_mav.file_transfer_protocol_encode(0, 1, 1, list(payload.ljust(251, b"\x00"))))
    (ftp,) = types(rig.to_peer, "FILE_TRANSFER_PROTOCOL")
    assert gp.ftp_parse(ftp.payload)[2:] == (gp.OP_NAK, 1, gp.OP_OPEN_FILE_RO, bytes([gp.ERR_FILE_NOT_FOUND]))
    # a reply addressed to the peer (which shares the bridge's system id 255) is not taken as the bridge's
    rig.peer_send(rig.peer_mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                   M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
    (ack,) = types(rig.to_peer, "COMMAND_ACK")
    assert (ack.result, ack.target_system, ack.target_component) == (M.MAV_RESULT_ACCEPTED, *PEER)
    assert types(rig.to_peer, "AUTOPILOT_VERSION") and rig.bridge.counters["acks_unexpected"] == 0
    assert not rig.bridge.refusals


@pytest.mark.parametrize(("what", "reason", "reply"), [
    ("arm", "arming", "COMMAND_ACK"),
    ("disarm", "arming", "COMMAND_ACK"),
    ("takeoff", "command", "COMMAND_ACK"),
    ("imu_rate", "stream_rate", "COMMAND_ACK"),
    ("setpoint", "flight_control", None),
    ("set_mode", "flight_control", None),
    ("manual", "flight_control", None),
    ("param_set", "param_write", None),
    ("mission_upload", "mission_write", "MISSION_ACK"),
    ("ftp_write", "ftp_write", None),
    ("data_stream", "stream_rate", None),
    ("other_system", "other_target", None),
])
def test_a_peer_cannot_change_what_flies(rig: Rig, what: str, reason: str, reply: str | None) -> None:
    mav = rig.peer_mav
    ftp = gp.FTP_HEADER.pack(0, 1, gp.OP_WRITE_FILE, 0, 0, 0, 0, 0)
    msg = {
        "arm": mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0),
        "disarm": mav.command_int_encode(1, 1, 0, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 21196, 0, 0, 0, 0, 0),
        "takeoff": mav.command_long_encode(1, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 2),
        "imu_rate": mav.command_long_encode(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                            M.MAVLINK_MSG_ID_HIGHRES_IMU, 1e6, 0, 0, 0, 0, 0),
        "setpoint": vl.encode_force_setpoint(mav, 0, 1, 1, (0.0, 0.0, -3.0)),
        "set_mode": mav.set_mode_encode(1, 1, 0),
        "manual": mav.manual_control_encode(1, 0, 0, 1000, 0, 0),
        "param_set": mav.param_set_encode(1, 1, b"FS_CMD_TMO", 5.0, M.MAV_PARAM_TYPE_REAL32),
        "mission_upload": mav.mission_count_encode(1, 1, 4),
        "ftp_write": mav.file_transfer_protocol_encode(0, 1, 1, list(ftp.ljust(251, b"\x00"))),
        "data_stream": mav.request_data_stream_encode(1, 1, 0, 4, 1),
        "other_system": mav.param_request_list_encode(7, 1),
    }[what]
    rx_before = rig.vehicle.counters["rx_messages"]
    assert rig.peer_send(msg) == []  # nothing reached the vehicle
    assert rig.vehicle.counters["rx_messages"] == rx_before
    assert rig.bridge.refusals == {f"peer:{reason}": 1}
    replies = rig.peer_replies
    # answered in the vehicle's name (MAVSDK and QGroundControl match an ack to the command's target)
    assert all((m.get_srcSystem(), m.get_srcComponent()) == (1, 1) for m in replies)
    if reply == "COMMAND_ACK":
        (ack,) = types(replies, "COMMAND_ACK")
        assert (ack.command, ack.result, ack.target_system, ack.target_component) == \
            (msg.command, M.MAV_RESULT_DENIED, *PEER)
    elif reply == "MISSION_ACK":
        (ack,) = types(replies, "MISSION_ACK")
        assert ack.type == M.MAV_MISSION_DENIED
    texts = [t.text for t in types(replies, "STATUSTEXT")]
    assert texts == ([f"bridge: {forwarding.REASON_TEXT[reason]}"] if forwarding.REASON_TEXT[reason] else [])


def test_the_station_still_arms_and_a_peer_may_set_a_rate_the_bridge_does_not_use(rig: Rig) -> None:
    passed = rig.peer_send(rig.peer_mav.command_long_encode(
        1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 200_000, 0, 0, 0, 0, 0))
    assert len(passed) == 1
    assert rig.vehicle.interval_ns(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT) == 200 * MS
    arm = wire.VehicleCommand(stamp_ns=rig.now_ns, action="arm", reason="test")
    rig._take(rig.bridge.vehicle_command(arm, rig.now_ns))
    rig.run(100 * MS)
    assert rig.vehicle.armed and rig.bridge.armed
    assert any(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED for m in types(rig.to_peer, "HEARTBEAT"))  # peer sees it


def test_with_signing_a_peer_must_sign_with_the_links_key_and_its_signature_is_kept() -> None:
    for peer_key, refused in ((None, "peer:unsigned"), (bytes(32), "peer:bad_signature"), (KEY, None)):
        rig = Rig(key=KEY, peer_key=peer_key)
        rig.run(2 * S)
        assert rig.bridge.link_ok
        passed = rig.peer_send(rig.peer_mav.param_request_list_encode(1, 1))
        if refused is not None:
            assert passed == [] and rig.bridge.refusals == {refused: 1}
            assert rig.vehicle.counters["bad_signature"] + rig.vehicle.counters["unsigned"] == 0  # never reached it
            continue
        # forwarded with the peer's own signature (link id 3), which the vehicle checked and answered
        assert len(passed) == 1 and passed[0][2] & M.MAVLINK_IFLAG_SIGNED and passed[0][-13] == 3
        assert len(types(rig.to_peer, "PARAM_VALUE")) == 15
        assert all(m.get_msgbuf()[2] & M.MAVLINK_IFLAG_SIGNED for m in rig.to_peer)  # the vehicle's signatures
        # the bridge's answers to a refused command are signed too, with its key (a peer with the key checks them)
        rig.peer_send(rig.peer_mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        checker = vl.DatagramDecoder(M.MAVLink(None, *PEER))
        vl.setup_signing(checker.mav, KEY, 9, T0_SIGN)
        (ack,) = types(rig.peer_replies, "COMMAND_ACK")
        result = checker.decode(bytes(ack.get_msgbuf()))
        assert result.errors == [] and result.messages[0].result == M.MAV_RESULT_DENIED


def test_garbage_from_a_peer_is_counted_and_refused() -> None:
    bridge = MavlinkBridge(BridgeSettings(forward_peers=1))
    out = bridge.receive_peer(0, b"\xfd\x09garbage", 0)
    assert out.datagrams == [] and sum(bridge.refusals.values()) >= 1
    with pytest.raises(ValueError, match="forward_peers"):
        BridgeSettings(forward_peers=-1).validate()


# ------------------------------------------------------------------------------------------------
# The option: one grammar on the bridge and the demo, bad URLs named


def _subparser(name: str) -> Any:
    import argparse

    import commands

    action = next(a for a in commands.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices[name]


@pytest.mark.parametrize("name", ["bridge", "demo"])
def test_forward_means_one_thing_on_the_bridge_and_the_demo(name: str) -> None:
    from blimp.cli_grammar import FORWARD_HELP

    parser = _subparser(name)
    (action,) = [a for a in parser._actions if "--forward" in a.option_strings]
    assert action.help == FORWARD_HELP and "14550" in FORWARD_HELP
    args = parser.parse_args(["--forward", "udpout:127.0.0.1:14550", "--forward", "udpin:127.0.0.1:14551"])
    assert args.forward == ["udpout:127.0.0.1:14550", "udpin:127.0.0.1:14551"]
    assert parser.parse_args([]).forward == []


@pytest.mark.parametrize(("forward", "error"), [
    (["udp:127.0.0.1:14550"], "--forward 'udp:127.0.0.1:14550': expected udpout:HOST:PORT"),
    (["udpout:127.0.0.1:99999"], "--forward 'udpout:127.0.0.1:99999': expected"),
    (["udpout:127.0.0.1:14550", "udpin:127.0.0.1:14550"], "127.0.0.1:14550 is given twice"),
    (["udpout:127.0.0.1:14540"], "is the vehicle link itself (--mavlink udpin:127.0.0.1:14540)"),
])
def test_a_bad_forward_url_is_named(forward: list[str], error: str) -> None:
    from bridge.cli import check_forward

    with pytest.raises(ValueError, match=error.replace("(", r"\(").replace(")", r"\)")):
        check_forward(forward, "udpin:127.0.0.1:14540")


def test_the_demo_hands_its_forward_urls_to_the_bridge(tmp_path: Any) -> None:
    from stack.demo import stack
    from stack.launcher import Launcher

    args = _subparser("demo").parse_args(["--headless", "--forward", "udpout:127.0.0.1:14550",
                                          "--forward", "udpout:127.0.0.1:14560"])
    children = stack(args, "tcp/127.0.0.1:7447", tmp_path, ["blimp"], Launcher(tmp_path))
    (bridge,) = [c for c in children if c.name == "bridge"]
    argv = list(bridge.argv)
    assert argv[argv.index("--forward") + 1] == "udpout:127.0.0.1:14550"
    assert argv.count("--forward") == 2 and argv[-1] == "udpout:127.0.0.1:14560"
    assert all("--forward" not in c.argv for c in children if c.name != "bridge")


def test_qgroundcontrol_with_its_default_ids_gets_its_own_acks() -> None:
    """QGroundControl is system 255, component 190 unless told otherwise: the bridge is 255/240, so the
    vehicle's answer to QGroundControl's request reaches QGroundControl and is not taken as the bridge's."""
    r = Rig(peer=(255, M.MAV_COMP_ID_MISSIONPLANNER))
    r.run(2 * S)
    assert r.bridge.link_ok and r.bridge.settings.component_id == M.MAV_COMP_ID_UDP_BRIDGE
    accepted = r.bridge.counters["ack_accepted"]
    r.peer_send(r.peer_mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                               M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
    r.run(200 * MS)
    acks = [m for m in r.to_peer if m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_REQUEST_MESSAGE
            and m.target_component == M.MAV_COMP_ID_MISSIONPLANNER]
    assert len(acks) == 1 and acks[0].result == M.MAV_RESULT_ACCEPTED
    assert types(r.to_peer, "AUTOPILOT_VERSION")
    assert r.bridge.counters["ack_accepted"] == accepted  # not the bridge's
