"""The README's main job: ``blimp demo`` starts the whole stack as processes and flies a mission, and Foxglove
watches it live (``--foxglove``) and in its log."""

from __future__ import annotations

import math
import re
import subprocess
from pathlib import Path

import pytest
from conftest import Processes, blimp_command, free_tcp_port, wait_for
from foxglove_client import Session, watch
from foxglove_decode import decode, stamp_ns
from mcap.reader import SeekingReader

from blimp import wire
from blimp.flightlog import load_log
from blimp.vehicle import THESIS_VEHICLE
from gcs.foxglove_view import SUFFIXES
from gcs.missions import LEGS_NED_M


@pytest.mark.e2e
def test_headless_demo_flies_two_targets_and_lands(processes: Processes, tmp_path: Path) -> None:
    """The demo with ``--foxglove PORT`` too: while it flies, a WebSocket client speaking Foxglove's protocol sees
    every channel advertised and a pose that moves; afterwards the flight log has Foxglove's channels."""
    port = free_tcp_port()
    proc = processes.start([*blimp_command(), "demo", "--headless", "--scenario", "two_targets", "--foxglove",
                            str(port), "--log-dir", str(tmp_path)], name="demo")
    _watch_foxglove_live(processes, proc, port)
    assert proc.wait(timeout=240) == 0, processes.log_text(proc)[-4000:]
    out = processes.log_text(proc)
    for name in ("router", "emulator", "bridge", "gcs", "recorder", "foxglove"):
        assert re.search(rf"^{name}\s+pid\s+\d+\s+log ", out, re.M), name
    assert "web" not in re.findall(r"^(\w+)\s+pid", out, re.M)  # headless
    lines = [ln for ln in out.splitlines() if ln.startswith("t=")]
    assert len(lines) >= 20 and any("ARMED" in ln for ln in lines)  # live telemetry, once a second
    assert "mission 'two_targets' complete" in out
    assert "-> landed: " in out.split("supervisor transitions:")[1]
    final = re.search(r"final estimate: N ([-\d.]+) E ([-\d.]+) alt ([-\d.]+) m", out)
    assert final and float(final.group(3)) < 0.6
    north, east, _ = LEGS_NED_M[-1]  # landed below the last target
    assert abs(float(final.group(1)) - north) < 1.0 and abs(float(final.group(2)) - east) < 1.0
    for name in ("emulator", "bridge", "gcs", "recorder", "foxglove"):
        log = (tmp_path / f"{name}.log").read_text()
        assert "Traceback" not in log, (name, log[-2000:])
    with (tmp_path / "flight.mcap").open("rb") as f:  # closed and indexed by a clean stop
        summary = SeekingReader(f).get_summary()
    assert summary is not None and summary.statistics is not None and summary.statistics.message_count > 1000
    fox = (tmp_path / "foxglove.log").read_text()
    assert "closed channel" not in fox and "errors=0" in fox, fox[-2000:]  # every message reached its channel
    _foxglove_log_checks(tmp_path / "flight.mcap", "blimp1")


def _watch_foxglove_live(processes: Processes, proc: subprocess.Popen[bytes], port: int) -> None:
    """Connect to the demo's Foxglove endpoint once it is up: serverInfo, every channel advertised, subscribe,
    binary message data decoded (without the SDK) to a pose that moves 1 m, stamped with the arrival time."""
    wait_for(lambda: re.search(r"^foxglove\s+pid\s+\d+", processes.log_text(proc), re.M) or proc.poll() is not None,
             180.0, "the demo's foxglove endpoint")
    assert proc.poll() is None, processes.log_text(proc)[-3000:]
    topic = "/blimp1/pose"

    def moved(s: Session) -> bool:
        ps = [b["pose"]["position"] for t, _, b in s.messages if t == topic]
        return len(ps) > 1 and math.dist([ps[0][k] for k in "xyz"], [ps[-1][k] for k in "xyz"]) > 1.0

    session = watch(f"ws://127.0.0.1:{port}", [topic, "/blimp1/log"], moved, timeout_s=150.0,
                    expect_topics={f"/blimp1/{s}" for s in SUFFIXES})
    assert session.server_info["op"] == "serverInfo"
    assert session.channels[topic]["schemaName"] == "foxglove.PoseInFrame"
    assert session.channels["/blimp1/scene/vehicle"]["schemaName"] == "foxglove.SceneUpdate"
    assert session.channels["/blimp1/gps"]["schemaName"] == "foxglove.LocationFix"
    assert session.channels["/blimp1/plot/force"]["encoding"] == "json"
    assert moved(session), f"the pose did not move 1 m: {session.messages[-3:]}"
    poses = [(log_time, body, wall) for (t, log_time, body), wall in zip(session.messages, session.wall_ns,
                                                                         strict=True) if t == topic]
    for log_time, body, wall in poses:  # stamped with the endpoint's arrival time: a moment before we got it
        assert stamp_ns(body["timestamp"]) == log_time and 0 <= wall - log_time < 5 * 10**9


def _foxglove_log_checks(path: Path, vehicle: str) -> None:
    """The demo's log opened by mcap's reader: every channel's schema resolves; Foxglove's channels decode (without
    the SDK) to the flight: the pose is the recorded estimate, stamps are the log time (not 1970)."""
    with path.open("rb") as f:
        reader = SeekingReader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        t0, t1 = summary.statistics.message_start_time, summary.statistics.message_end_time
        assert t0 > 1_600_000_000 * 10**9  # the log clock is the UNIX epoch
        for ch in summary.channels.values():
            sch = summary.schemas.get(ch.schema_id)
            assert sch is not None and sch.data, ch.topic
        views = {ch.topic for ch in summary.channels.values() if ch.metadata.get("view") == "foxglove"}
        assert views == {f"/{vehicle}/{s}" for s in SUFFIXES}
        estimates: dict[int, wire.StateEstimate] = {}
        got: dict[str, list[tuple[int, dict]]] = {}
        for schema, ch, m in reader.iter_messages(log_time_order=True):
            if ch.topic == wire.key(vehicle, wire.StateEstimate.TOPIC):
                estimates[m.log_time] = wire.decode(m.data)
            elif ch.topic in views:
                assert schema is not None
                got.setdefault(ch.topic, []).append(
                    (m.log_time, decode(schema.name, schema.encoding, schema.data, ch.message_encoding, m.data)))
    poses = got[f"/{vehicle}/pose"]
    assert len(poses) > 100 and len(poses) == len(estimates)
    for log_time, pose in poses:  # the pose is the estimate recorded at the same log time, stamped with it
        assert stamp_ns(pose["timestamp"]) == log_time and t0 <= log_time <= t1
        p = pose["pose"]["position"]
        assert (p["x"], p["y"], p["z"]) == estimates[log_time].position_ned_m
    top = max(-e.position_ned_m[2] for e in estimates.values())
    assert top > 1.5  # flew the mission (2 m up)
    hull = {e["id"]: e for e in got[f"/{vehicle}/scene/vehicle"][0][1]["entities"]}["hull"]["spheres"][0]["size"]
    assert (hull["x"], hull["y"]) == (THESIS_VEHICLE.hull_length_m, THESIS_VEHICLE.hull_diameter_m)
    fixes = got[f"/{vehicle}/gps"]
    assert fixes and all(abs(f["latitude"] - 47.397742) < 1e-3 and abs(f["longitude"] - 8.545594) < 1e-3
                         for _, f in fixes)
    logs = [d["message"] for _, d in got[f"/{vehicle}/log"]]
    assert any("-> armed" in m for m in logs) and any("-> landed" in m for m in logs), logs
    assert any(len(e.get("lines", [{}])[0].get("points", [])) >= 2 for _, d in got[f"/{vehicle}/scene/plan"]
               for e in d["entities"] if e["id"] == "prediction" and e.get("lines"))  # the MPC's predicted path
    assert all(not k.startswith("/") for k in load_log(path).keys)  # replay reads the wire channels only
