"""End to end over the links a real vehicle uses: a real ``blimp emulator`` and a real ``blimp bridge``

* on a serial link: two pseudo-terminal pairs joined by a radio-like relay (frames split over reads, merged
  in one read, noise bursts, damaged bytes; :mod:`studies.stream_relay`), MAVLink 2 signing on: telemetry,
  arming, force commands, the command-loss failsafe, and an unsigned command injected into the radio
  stream that the vehicle refuses;
* on TCP: the emulator as a TCP server (``tcpin``, a WiFi board), the bridge as a TCP client, a relay
  between them that cuts both connections: the bridge declares the link lost, the vehicle enters its
  command-loss failsafe, and when the peer is back the bridge reconnects and the failsafe ends.

Every process is started by the ``processes`` fixture and stopped by PID; every wait has a deadline.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import Processes, blimp_command, free_tcp_port, wait_for
from e2e_stack import RecordingRouter
from pymavlink.dialects.v20 import common as M  # noqa: N812 - MAVLink's own constant names read best

from blimp import vehicle_link as vl
from blimp import wire
from studies.stream_relay import RADIO, PtyRelay, StreamFaultSpec, TcpRelay

pytestmark = pytest.mark.e2e
log = logging.getLogger(__name__)

STARTUP_S = 30.0
VID = "streams"
KEY = bytes(range(100, 132))


class Zenoh(RecordingRouter):
    def __init__(self) -> None:
        super().__init__(f"blimp/{VID}/**", VID, (wire.ForceCommand.TOPIC, wire.VehicleCommand.TOPIC))

    def wait(self, cls: type, pred: Callable[[Any], bool], timeout_s: float, what: str,
             since: float = 0.0) -> tuple[float, Any]:
        def found() -> tuple[float, Any] | None:
            return next(((t, m) for t, m in self.timed(cls, since) if pred(m)), None)

        result = wait_for(found, timeout_s, what)
        assert result is not None
        return result

    def publish(self, msg: Any) -> None:
        self.pubs[msg.TOPIC].put(wire.encode(msg))


@pytest.fixture
def zenoh_router() -> Iterator[Zenoh]:
    z = Zenoh()
    try:
        yield z
    finally:
        z.close()


class ForceStream:
    """Publishes a force command at 10 Hz on zenoh from a thread while ``on`` is set."""

    def __init__(self, z: Zenoh, force: tuple[float, float, float]) -> None:
        self.z, self.force = z, force
        self.on = threading.Event()
        self.stop = threading.Event()
        self.last_s = 0.0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.wait(0.1):
            if self.on.is_set():
                self.z.publish(wire.ForceCommand(time.monotonic_ns(), self.force, "e2e", True))
                self.last_s = time.monotonic()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)


def _start(processes: Processes, z: Zenoh, emulator_link: str, bridge_link: str, *emulator_extra: str,
           bridge_extra: tuple[str, ...] = ()) -> tuple[Any, Any]:
    emulator = processes.start([*blimp_command(), "emulator", "--mavlink", emulator_link, "--no-zenoh",
                                "--duration", "120", *emulator_extra], name="emulator")
    bridge = processes.start([*blimp_command(), "bridge", "--mavlink", bridge_link, "--connect", z.endpoint,
                              "--mode", "client", "--vehicle-id", VID, *bridge_extra], name="bridge")
    processes.ready(emulator, "emulator: system", "the emulator's start line", STARTUP_S)
    processes.ready(bridge, "bridge ready:", "the bridge's readiness line", STARTUP_S)
    return emulator, bridge


def _imu_rate_by_stamps(z: Zenoh, since: float) -> tuple[int, float]:
    imus = [m for _, m in z.timed(wire.ImuSample, since)]
    if len(imus) < 2:
        return len(imus), 0.0
    span = (imus[-1].stamp_ns - imus[0].stamp_ns) * 1e-9
    return len(imus), (len(imus) - 1) / span if span > 0 else 0.0


def test_signed_serial_link_through_a_noisy_radio(processes: Processes, zenoh_router: Zenoh, tmp_path: Path) -> None:
    z = zenoh_router
    key_file = tmp_path / "link.key"
    key_file.write_text(KEY.hex())
    # 1 s of command loss before the failsafe (default 0.5 s): this test is about the radio's noise, and the
    # 10 Hz force stream comes from a thread of this (busy) test process
    config = tmp_path / "emulator.toml"
    config.write_text("[emulator]\ncommand_timeout_s = 1.0\n")
    relay = PtyRelay(RADIO, RADIO, seed=5)
    stop = threading.Event()
    thread = threading.Thread(target=relay.serve, args=(stop,), daemon=True)
    thread.start()
    forces = ForceStream(z, (0.5, 0.0, -3.0))
    try:
        emulator, bridge = _start(processes, z, f"serial:{relay.vehicle_device}:57600",
                                  f"serial:{relay.ground_device}:57600", "--signing-key", str(key_file),
                                  "--config", str(config),
                                  # a lossy radio: the link timeout must span two 1 Hz heartbeats, so that one
                                  # heartbeat lost to noise is not a link loss (docs/vehicle-contract.md)
                                  bridge_extra=("--signing-key", str(key_file), "--link-timeout", "2.5"))
        z.wait(wire.VehicleStatus, lambda s: s.link_ok, STARTUP_S, "link_ok over the radio")
        t0 = time.monotonic() + 0.5
        wait_for(lambda: _imu_rate_by_stamps(z, t0)[0] >= 100, 10.0, "100 IMU samples over the radio")
        n, hz = _imu_rate_by_stamps(z, t0)
        log.info("IMU over the noisy radio: %d samples, %.1f Hz by the vehicle's stamps", n, hz)
        assert hz > 50.0  # 100 Hz requested; the radio's noise costs a few percent

        t_arm = time.monotonic()
        z.publish(wire.VehicleCommand(0, "arm", "e2e"))
        z.wait(wire.VehicleStatus, lambda s: s.armed, 10.0, "armed over the radio", since=t_arm)
        forces.on.set()
        t_fly = time.monotonic()
        time.sleep(2.0)
        flight = [m for _, m in z.timed(wire.VehicleStatus, t_fly)]
        bad = [(s.armed, s.failsafe, s.link_ok, s.heartbeat_age_s) for s in flight
               if not (s.armed and not s.failsafe and s.link_ok)]
        assert flight and not bad, bad  # the noise costs frames, not the link: no failsafe, no link loss

        # an unsigned forced disarm, injected into the radio's up stream, is refused by the vehicle
        mav = M.MAVLink(None, 255, vl.GCS_COMPONENT_ID)
        forged = vl.pack(mav, mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196,
                                                       0, 0, 0, 0, 0))
        t_forged = time.monotonic()
        relay.inject_up(forged * 3)
        wait_for(lambda: "rejected unsigned" in processes.log_text(emulator), 5.0, "the vehicle refusing it")
        z.wait(wire.VehicleStatus, lambda s: True, 3.0, "a status after the refusal", since=t_forged)
        assert z.timed(wire.VehicleStatus)[-1][1].armed

        forces.on.clear()
        t_stop = forces.last_s
        t_fs, fs = z.wait(wire.VehicleStatus, lambda s: s.failsafe, 5.0, "command-loss failsafe", since=t_stop)
        log.info("failsafe on zenoh %.0f ms after the last force command (vehicle timeout 1 s)",
                 (t_fs - t_stop) * 1e3)
        assert fs.armed and fs.system_status == M.MAV_STATE_CRITICAL
    finally:
        forces.close()
        stop.set()
        thread.join(2.0)
    Processes.stop(bridge)
    Processes.stop(emulator)
    relay.close()
    emu_log, bridge_log = processes.log_text(emulator), processes.log_text(bridge)
    assert "rejected unsigned" in emu_log  # the forged frame reached the vehicle whole and was refused
    link_counts = dict(re.findall(r"(bad_frames|noise_bytes)=(\d+)", bridge_log.split("link[")[-1]))
    log.info("bridge link counters at the end: %s; relay down %s", link_counts, dict(relay.down.counters))
    assert int(link_counts.get("noise_bytes", 0)) > 0  # the bridge saw the noise and resynchronised
    assert "unsigned=" not in bridge_log  # everything the vehicle sent was signed
    # noise in a signature's 13 bytes (outside the CRC) makes a frame fail its signature: no more than the
    # bytes the radio damaged
    bad_sig = max([0, *map(int, re.findall(r"bad_signature=(\d+)", bridge_log))])
    assert bad_sig <= relay.down.counters["bytes_corrupted"] + relay.down.counters["noise_bursts"]


def test_tcp_link_reconnects_after_the_peer_goes_away(processes: Processes, zenoh_router: Zenoh) -> None:
    z = zenoh_router
    vehicle_port = free_tcp_port()
    split = StreamFaultSpec(merge_window_s=0.01, max_chunk_bytes=40, chunk_gap_s=0.0005)
    relay = TcpRelay(("127.0.0.1", 0), ("127.0.0.1", vehicle_port), split, split, seed=2)
    stop = threading.Event()
    thread = threading.Thread(target=relay.serve, args=(stop,), daemon=True)
    thread.start()
    forces = ForceStream(z, (0.5, 0.0, -3.0))
    try:
        emulator, bridge = _start(processes, z, f"tcpin:127.0.0.1:{vehicle_port}",
                                  f"tcp:127.0.0.1:{relay.address[1]}")
        z.wait(wire.VehicleStatus, lambda s: s.link_ok, STARTUP_S, "link_ok over TCP")
        t_arm = time.monotonic()
        z.publish(wire.VehicleCommand(0, "arm", "e2e"))
        z.wait(wire.VehicleStatus, lambda s: s.armed, 10.0, "armed over TCP", since=t_arm)
        forces.on.set()
        time.sleep(1.0)

        t_cut = time.monotonic()
        relay.cut()  # the peer goes away: both TCP connections closed, new ones refused
        t_lost, lost = z.wait(wire.VehicleStatus, lambda s: not s.link_ok, 5.0, "link lost", since=t_cut)
        log.info("TCP peer gone: link lost on zenoh after %.0f ms (link timeout 1.5 s)", (t_lost - t_cut) * 1e3)
        assert lost.heartbeat_age_s >= 1.5
        t_back = time.monotonic()
        relay.restore()
        _, back = z.wait(wire.VehicleStatus, lambda s: s.link_ok, 10.0, "link back over TCP", since=t_back)
        assert back.armed and back.failsafe  # the vehicle lost its commands meanwhile: failsafe
        t_ok, _ = z.wait(wire.VehicleStatus, lambda s: s.link_ok and s.armed and not s.failsafe, 5.0,
                         "failsafe cleared by the resumed force stream", since=t_back)
        log.info("TCP back: link up and failsafe cleared %.0f ms after the peer returned", (t_ok - t_back) * 1e3)
    finally:
        forces.close()
        stop.set()
        thread.join(2.0)
        relay.close()
    Processes.stop(bridge)
    Processes.stop(emulator)
    emu_log, bridge_log = processes.log_text(emulator), processes.log_text(bridge)
    assert "failsafe: no force setpoint" in emu_log and "failsafe cleared" in emu_log
    assert re.search(r"disconnects=\d", bridge_log) and "vehicle link back" in bridge_log
    assert relay.counters["sessions"] >= 2
