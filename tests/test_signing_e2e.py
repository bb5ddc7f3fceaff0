"""MAVLink 2 signing end to end: a real ``blimp emulator --signing-key``, our own sender
(``studies.udp_ground.LinkSender`` on ``blimp.vehicle_link``) with the right key, intruders that
send unsigned and wrongly signed setpoints and arm/disarm commands, and MAVProxy with a wrong (and the
right) passphrase.

The vehicle's rejection counters are read from its own status line (``unsigned=N bad_signature=M``)
and its SYS_STATUS ``errors_comm``. MAVProxy pulls in opencv and friends, so it lives in its own venv
(``python3 -m venv /tmp/mavproxy-venv && /tmp/mavproxy-venv/bin/pip install MAVProxy``, or
``BLIMP_MAVPROXY=/path/to/mavproxy.py``); without it those tests are skipped.
"""

from __future__ import annotations

import hashlib
import os
import re
import socket
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import Processes, blimp_command, free_udp_port, wait_for
from pymavlink.dialects.v20 import common as M  # noqa: N812

from blimp import vehicle_link as vl
from plant_emulator.vehicle import FORCE_DISARM_MAGIC
from studies.udp_ground import LinkSender

KEY = bytes(range(200, 232))
WRONG_KEY = bytes(range(1, 33))
STARTUP_S = 30.0
MAVPROXY = Path(os.environ.get("BLIMP_MAVPROXY", "/tmp/mavproxy-venv/bin/mavproxy.py"))
needs_mavproxy = pytest.mark.skipif(
    not MAVPROXY.exists(),
    reason=f"MAVProxy not installed at {MAVPROXY} (keep it in its own venv: python3 -m venv /tmp/mavproxy-venv && "
           "/tmp/mavproxy-venv/bin/pip install MAVProxy; or set BLIMP_MAVPROXY)")


# ------------------------------------------------------------------------------------------------
# keys: files, passphrases, rotation (pure)


def test_passphrase_key_is_the_sha256_mavproxy_uses(tmp_path: Path) -> None:
    assert vl.signing_key_from_passphrase("right") == hashlib.sha256(b"right").digest()
    with pytest.raises(ValueError, match="must not be empty"):
        vl.signing_key_from_passphrase("")
    with pytest.raises(ValueError, match="ASCII"):
        vl.signing_key_from_passphrase("schlüssel")
    f = tmp_path / "k"
    f.write_text("passphrase: correct horse battery staple\n")
    assert vl.load_signing_key(f) == hashlib.sha256(b"correct horse battery staple").digest()
    f.write_text(KEY.hex() + "\n")
    assert vl.load_signing_key(f) == KEY
    f.write_bytes(KEY)
    assert vl.load_signing_key(f) == KEY
    f.write_text("passphrase:correct horse battery")  # exactly 32 bytes: still a passphrase, not a raw key
    assert vl.load_signing_key(f) == hashlib.sha256(b"correct horse battery").digest()
    f.write_text("passphrase:")
    with pytest.raises(ValueError, match="must not be empty"):
        vl.load_signing_key(f)
    f.write_text("nothex")
    with pytest.raises(ValueError, match="32 raw bytes or 64 hex digits"):
        vl.load_signing_key(f)


def _signed_frame(key: bytes, link_id: int = 1, t0: int | None = None) -> bytes:
    mav = M.MAVLink(None, 255, 190)
    vl.setup_signing(mav, key, link_id, t0 if t0 is not None else vl.signing_timestamp(time.time_ns()))
    return vl.pack(mav, mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0))


def test_key_rotation_accepts_the_old_key_until_retired() -> None:
    mav = M.MAVLink(None, 1, 1)
    vl.setup_signing(mav, KEY, 0, 0)
    dec = vl.DatagramDecoder(mav)
    new_key = vl.signing_key_from_passphrase("next key")
    t = vl.signing_timestamp(time.time_ns())
    assert len(dec.decode(_signed_frame(KEY, t0=t)).messages) == 1
    dec.rotate_key(new_key)
    assert mav.signing.secret_key == new_key  # what the vehicle signs with from now on
    assert len(dec.decode(_signed_frame(new_key, t0=t + 10)).messages) == 1
    assert len(dec.decode(_signed_frame(KEY, t0=t + 20)).messages) == 1  # the peer has not rotated yet
    assert dec.accepted_with_previous_key == 1
    assert dec.decode(_signed_frame(WRONG_KEY, t0=t + 30)).errors[0][0] == "bad_signature"
    dec.retire_previous_key()
    assert dec.decode(_signed_frame(KEY, t0=t + 40)).errors[0][0] == "bad_signature"
    assert len(dec.decode(_signed_frame(new_key, t0=t + 50)).messages) == 1
    # an old-key frame replayed with an old timestamp is still refused during a rotation
    dec.rotate_key(vl.signing_key_from_passphrase("third"))
    assert dec.decode(_signed_frame(new_key, t0=t + 1)).errors[0][0] == "bad_signature"
    with pytest.raises(ValueError, match="32 bytes"):
        dec.rotate_key(b"short")


# ------------------------------------------------------------------------------------------------
# the real emulator


def _start(processes: Processes, port: int, key_file: Path, name: str = "emulator") -> Any:
    return processes.start([*blimp_command(), "emulator", "--mavlink", f"udpout:127.0.0.1:{port}", "--no-zenoh",
                            "--signing-key", str(key_file), "--duration", "300"], name=name)


def _status_counts(text: str) -> dict[str, int]:
    """The counters of the emulator's last status line."""
    lines = [ln for ln in text.splitlines() if " t=" in ln and " rx=" in ln]
    if not lines:
        return {}
    return {k: int(v) for k, v in re.findall(r" ([a-z_:0-9]+)=(\d+)", lines[-1])}


class Intruder:
    """Sends from its own socket to the vehicle: unsigned, or signed with a wrong key."""

    def __init__(self, vehicle: tuple[str, int], key: bytes | None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle = vehicle
        self.mav = M.MAVLink(None, 255, vl.GCS_COMPONENT_ID)
        if key is not None:
            vl.setup_signing(self.mav, key, 7, vl.signing_timestamp(time.time_ns()) + 10**8)
        self.sent = 0

    def send(self, msg: Any) -> None:
        self.sock.sendto(vl.pack(self.mav, msg), self.vehicle)
        self.sent += 1

    def setpoint(self) -> None:
        self.send(vl.encode_force_setpoint(self.mav, 0, 1, 1, (5.0, 0.0, 0.0)))

    def disarm(self) -> None:
        self.send(self.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, FORCE_DISARM_MAGIC,
                                               0, 0, 0, 0, 0))

    def close(self) -> None:
        self.sock.close()


@pytest.mark.e2e
def test_only_the_right_key_commands_the_vehicle(processes: Processes, tmp_path: Path) -> None:
    key_file = tmp_path / "signing.key"
    key_file.write_text(KEY.hex())
    port = free_udp_port()
    sender = LinkSender(port, key=KEY)
    intruders: list[Intruder] = []
    try:
        proc = _start(processes, port, key_file)
        hb = sender.wait_type("HEARTBEAT", STARTUP_S)
        assert hb._signed  # the vehicle signs what it sends
        sender.arm()
        assert sender.stream(1.5, until=lambda: sender.failsafe) is False  # signed setpoints keep it flying
        assert sender.system_status == M.MAV_STATE_ACTIVE
        assert sender.peer is not None
        unsigned, forged = Intruder(sender.peer, None), Intruder(sender.peer, WRONG_KEY)
        intruders += [unsigned, forged]
        # intruders try to disarm it while the signed stream goes on: nothing happens
        for _ in range(3):
            unsigned.disarm()
            forged.disarm()
        sender.stream(0.5)
        assert sender.transitions[-1].armed and sender.system_status == M.MAV_STATE_ACTIVE
        # the signed stream stops; intruders keep sending setpoints at 10 Hz: the vehicle fails safe anyway
        t_stop = time.monotonic()
        while not sender.failsafe and time.monotonic() < t_stop + 3.0:
            unsigned.setpoint()
            forged.setpoint()
            sender.pump(0.1)
        assert sender.failsafe, "setpoints from the intruders kept the vehicle out of failsafe"
        assert time.monotonic() - t_stop <= 0.5 + 1.0
        assert any("Failsafe" in text for _, text in sender.statustexts)
        # every intruder frame was rejected and counted by kind
        want = {"unsigned": unsigned.sent, "bad_signature": forged.sent}

        def counted() -> dict[str, int]:
            c = _status_counts(processes.log_text(proc))
            return c if all(c.get(k) == n for k, n in want.items()) else {}

        counts = wait_for(counted, 5.0, f"the status line to count {want}")
        assert counts["unsigned"] >= 13 and counts["bad_signature"] >= 13
        status = sender.wait_type("SYS_STATUS", 3.0, lambda m: m.errors_comm >= sum(want.values()))
        assert status.errors_comm >= sum(want.values())
        # and the right key still commands it: a fresh signed stream ends the failsafe
        assert sender.stream(3.0, until=lambda: not sender.failsafe)
    finally:
        for i in intruders:
            i.close()
        sender.close()


@pytest.mark.e2e
def test_passphrase_key_file(processes: Processes, tmp_path: Path) -> None:
    key_file = tmp_path / "pass.key"
    key_file.write_text("passphrase:correct horse battery staple\n")
    port = free_udp_port()
    sender = LinkSender(port, key=vl.signing_key_from_passphrase("correct horse battery staple"))
    try:
        _start(processes, port, key_file)
        assert sender.wait_type("HEARTBEAT", STARTUP_S)._signed
        sender.arm()  # raises unless ACCEPTED
    finally:
        sender.close()


# ------------------------------------------------------------------------------------------------
# MAVProxy


def _mavproxy(processes: Processes, port: int, passphrase: str, tmp_path: Path, name: str) -> Any:
    state = tmp_path / f"state-{name}"
    state.mkdir()
    return processes.start(
        [str(MAVPROXY), f"--master=udpin:127.0.0.1:{port}", "--non-interactive", "--mav20",
         f"--state-basedir={state}",
         f"--cmd=signing key {passphrase}; set allow_unsigned 0; repeat add 1 arm throttle"],
        name=name, env={"HOME": str(tmp_path), "MAVLINK20": "1"}, cwd=tmp_path)


@needs_mavproxy
@pytest.mark.e2e
def test_mavproxy_with_a_wrong_passphrase_is_rejected_and_the_right_one_arms(processes: Processes,
                                                                            tmp_path: Path) -> None:
    key_file = tmp_path / "pass.key"
    key_file.write_text("passphrase:right")
    # a wrong passphrase: every frame MAVProxy sends (its heartbeat, the arm commands) is a bad signature
    port = free_udp_port()
    emu = _start(processes, port, key_file, name="emulator-wrong")
    mpx = _mavproxy(processes, port, "wrong", tmp_path, "mavproxy-wrong")

    def rejected() -> dict[str, int]:
        c = _status_counts(processes.log_text(emu))
        return c if c.get("bad_signature", 0) >= 5 else {}

    counts = wait_for(rejected, 60.0, "5 bad signatures from MAVProxy")
    assert counts.get("rx", 0) == 0  # nothing got through
    time.sleep(1.0)  # MAVProxy repeats 'arm throttle' every second
    text = processes.log_text(emu)
    assert "ARMED" not in text and " armed" not in text.lower().replace("disarmed", "")
    Processes.stop(mpx)
    Processes.stop(emu)
    # the right passphrase: MAVProxy's signed arm command is accepted
    port = free_udp_port()
    emu = _start(processes, port, key_file, name="emulator-right")
    mpx = _mavproxy(processes, port, "right", tmp_path, "mavproxy-right")
    wait_for(lambda: "ARMED" in processes.log_text(emu), 60.0, "MAVProxy to arm the vehicle with the right key")
    assert _status_counts(processes.log_text(emu)).get("bad_signature", 0) == 0
    Processes.stop(mpx)
