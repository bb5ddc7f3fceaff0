"""The vehicle conformance kit (``blimp conformance``): the emulator passes every clause, signed, as a real
process over loopback UDP; a deliberately broken emulator (heartbeats at 3 Hz, no command-loss failsafe)
fails exactly those clauses. The kit's figures agree with the emulator's defaults."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import pytest
from conftest import Processes, blimp_command, free_udp_port, wait_for

from bridge.conformance import CONTRACT, run_conformance
from plant_emulator.vehicle import DEFAULT_RATES_HZ, PARAM_BY_NAME, VehicleSettings

log = logging.getLogger(__name__)
STARTUP_S = 30.0

CLAUSES = ["heartbeat.identity", "telemetry.highres_imu", "telemetry.attitude", "telemetry.position_target_local_ned",
           "command.unsupported", "params.list", "params.set", "heartbeat.rate", "telemetry.sys_status",
           "arming.follows_prearm", "setpoint.applied", "failsafe.command_loss", "failsafe.recovery",
           "arming.disarm", "signing.enforced"]


def test_the_kit_figures_are_the_emulators_defaults() -> None:
    assert DEFAULT_RATES_HZ["HEARTBEAT"] == CONTRACT.heartbeat_hz
    assert DEFAULT_RATES_HZ["SYS_STATUS"] >= CONTRACT.sys_status_min_hz
    s = VehicleSettings()
    defaults = {"FS_CMD_TMO": s.command_timeout_s, "FS_RECOVER_N": s.recover_setpoints,
                "FS_FORCE_MAX": s.max_abs_force_n}
    for name, lo, hi in CONTRACT.required_params:
        p = PARAM_BY_NAME[name]
        assert (p.min_value, p.max_value) == (lo, hi)
        assert lo <= defaults[name] <= hi
    assert max(abs(f) for f in CONTRACT.test_force_n) <= 0.3 and CONTRACT.test_force_n[2] > 0  # small, pressing down


BROKEN = """\
import sys
import plant_emulator.vehicle as v
v.Vehicle._enter_failsafe = lambda self, now_ns, last_ns: None  # the deliberate bug: no command-loss failsafe
from commands import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.e2e
def test_the_emulator_passes_every_clause_and_a_broken_vehicle_fails_exactly_its_own(processes: Processes,
                                                                                      tmp_path: Path) -> None:
    """Both at once (the two runs overlap, to keep the wall time down): the emulator, signed, checked by the
    ``blimp conformance`` command (exit code and JSON); a broken emulator checked by :func:`run_conformance`."""
    key = tmp_path / "k.key"
    key.write_text(bytes(range(7, 39)).hex())
    good_port, broken_port = free_udp_port(), free_udp_port()
    processes.start([*blimp_command(), "emulator", "--mavlink", f"udpout:127.0.0.1:{good_port}", "--no-zenoh",
                     "--signing-key", str(key), "--duration", "120"], name="emulator")
    report_file = tmp_path / "report.json"
    kit = processes.start([*blimp_command(), "conformance", f"udpin:127.0.0.1:{good_port}", "--signing-key",
                           str(key), "--json", str(report_file), "--wait", str(STARTUP_S)], name="conformance")
    script = tmp_path / "broken_vehicle.py"
    script.write_text(BROKEN)
    config = tmp_path / "broken.toml"
    config.write_text("[emulator.telemetry]\nheartbeat_hz = 3.0\n")  # the other bug: heartbeats at 3 Hz
    processes.start([sys.executable, str(script), "emulator", "--config", str(config), "--mavlink",
                     f"udpin:127.0.0.1:{broken_port}", "--no-zenoh", "--duration", "120"], name="broken-vehicle")

    lines: list[str] = []
    broken = run_conformance(f"udpout:127.0.0.1:{broken_port}", wait_s=STARTUP_S, print_fn=lines.append)
    log.info("conformance against the broken vehicle:\n%s", "\n".join(lines))
    by_name = {c.clause: c for c in broken.clauses}
    assert list(by_name) == CLAUSES
    assert broken.failed == ["heartbeat.rate", "failsafe.command_loss"]
    assert by_name["heartbeat.rate"].measured.startswith(("2.", "3.", "4."))
    assert by_name["failsafe.command_loss"].measured == "no failsafe"
    assert by_name["failsafe.recovery"].status == "skip"
    assert by_name["signing.enforced"].status == "skip"
    assert all(c.status == "pass" for name, c in by_name.items()
               if name not in ("heartbeat.rate", "failsafe.command_loss", "failsafe.recovery", "signing.enforced"))

    wait_for(lambda: kit.poll() is not None, STARTUP_S + 40.0, "the conformance run to finish")
    out = processes.log_text(kit)
    log.info("conformance against the emulator:\n%s", out)
    assert kit.returncode == 0, out
    report = json.loads(report_file.read_text())
    assert report["passed"] and report["failed"] == [] and report["signing"]
    assert [c["clause"] for c in report["clauses"]] == CLAUSES
    assert all(c["status"] == "pass" for c in report["clauses"]), report["clauses"]
    assert "PASS: 15 passed, 0 failed, 0 skipped" in out
    log.info("kit runs: emulator %.1f s, broken vehicle %.1f s", report["duration_s"], broken.duration_s)


def test_conformance_command_line_errors(capsys: pytest.CaptureFixture[str]) -> None:
    from commands import main

    assert main(["conformance", "ftp:127.0.0.1:1"]) == 2
    assert "link URL 'ftp:127.0.0.1:1': expected" in capsys.readouterr().err
    assert main(["conformance", f"udpin:127.0.0.1:{free_udp_port()}", "--wait", "0.3"]) == 3
    assert "no vehicle heartbeat on udpin:127.0.0.1:" in capsys.readouterr().err


def test_the_vehicle_echoes_the_force_it_applies_and_zero_when_it_does_not() -> None:
    """POSITION_TARGET_LOCAL_NED (the contract's setpoint echo), on the sans-I/O vehicle."""
    from pymavlink.dialects.v20 import common as M  # noqa: N812

    from blimp import vehicle_link as vl
    from plant_emulator.vehicle import FORCE_DISARM_MAGIC, Vehicle

    v = Vehicle()
    gcs = M.MAVLink(None, 255, vl.GCS_COMPONENT_ID)
    rx = vl.DatagramDecoder(M.MAVLink(None, 255, vl.GCS_COMPONENT_ID))

    def echo(now_ns: int) -> tuple[float, float, float]:
        (frame,) = v.emit(M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, now_ns)
        (m,) = rx.decode(frame).messages
        assert (m.coordinate_frame, m.type_mask) == (vl.FORCE_SETPOINT_FRAME, vl.FORCE_SETPOINT_TYPE_MASK)
        return (m.afx, m.afy, m.afz)

    def send(msg: object, now_ns: int) -> None:
        v.receive(vl.pack(gcs, msg), now_ns)

    send(vl.encode_force_setpoint(gcs, 0, 1, 1, (1.0, 0.0, -2.0)), 0)
    assert echo(1_000_000) == (0.0, 0.0, 0.0)  # disarmed: not applied
    send(gcs.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, FORCE_DISARM_MAGIC, 0, 0, 0, 0, 0),
         2_000_000)
    send(vl.encode_force_setpoint(gcs, 3, 1, 1, (1.0, 0.0, -2.0)), 3_000_000)
    assert echo(4_000_000) == (1.0, 0.0, -2.0)
    assert v.poll(600_000_000) and v.failsafe  # 0.5 s without a setpoint
    assert echo(600_000_000) == (0.0, 0.0, 0.0)
