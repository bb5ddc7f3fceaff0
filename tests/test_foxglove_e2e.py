"""End to end: ``blimp foxglove`` shows a ``blimp replay`` (real processes, a real zenoh router on loopback).

The replayed log carries Foxglove's own channels beside the wire (as ``blimp log record`` writes it); the
replay publishes the wire channels only, the endpoint turns them into Foxglove messages again, stamped with
their arrival time (now), not with the log's. A client speaking Foxglove's WebSocket protocol watches.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from conftest import Processes, blimp_command, free_tcp_port
from foxglove_client import Session, watch
from foxglove_decode import stamp_ns

from blimp import wire
from blimp.zenoh_session import open_session
from gcs.foxglove_view import SUFFIXES, FoxgloveView
from gcs.recorder import McapRecorder

pytestmark = pytest.mark.e2e
VEHICLE = "rp"
T_LOG = 1_766_000_000_000_000_000  # when the log was "recorded": December 2025


def _log(path: Path) -> None:
    """4 s at 20 Hz: the estimate goes 2 m north at 1 m altitude."""
    with path.open("wb") as f, McapRecorder(f, view=FoxgloveView(VEHICLE)) as rec:
        for i in range(80):
            est = wire.StateEstimate(stamp_ns=i * 50_000_000, position_ned_m=(0.025 * i, 0.0, -1.0),
                                     velocity_ned_m_s=(0.5, 0.0, 0.0), attitude_rpy_rad=(0.0, 0.0, 0.0),
                                     rates_frd_rad_s=(0.0, 0.0, 0.0), wind_ned_m_s=(0.0, 0.0, 0.0),
                                     position_std_m=(0.01, 0.01, 0.01), healthy=True, source="vicon")
            rec.write(wire.key(VEHICLE, wire.StateEstimate.TOPIC), wire.encode(est), T_LOG + i * 50_000_000)


def test_blimp_foxglove_shows_a_replay_stamped_now(processes: Processes, tmp_path: Path) -> None:
    log = tmp_path / "flight.mcap"
    _log(log)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = open_session("router", listen=[endpoint])
    try:
        port = free_tcp_port()
        fox = processes.start([*blimp_command(), "foxglove", "--vehicle-id", VEHICLE, "--port", str(port),
                               "--connect", endpoint, "--mode", "client"], name="foxglove")
        processes.ready(fox, "foxglove endpoint ready", "blimp foxglove", 60.0)
        taken = processes.start([*blimp_command(), "foxglove", "--vehicle-id", VEHICLE, "--port", str(port),
                                 "--connect", endpoint, "--mode", "client"], name="foxglove-2")
        assert taken.wait(60) == 2  # the port is taken: one line, exit 2
        assert f"port {port} on 127.0.0.1 is already in use" in processes.log_text(taken)
        replay = processes.start([*blimp_command(), "replay", str(log), "--loop", "--connect", endpoint, "--mode",
                                  "client"], name="replay")

        def moved(s: Session) -> bool:
            xs = [b["pose"]["position"]["x"] for t, _, b in s.messages if t == f"/{VEHICLE}/pose"]
            return len(xs) > 10 and max(xs) - min(xs) > 1.0

        t0 = time.time_ns()
        s = watch(f"ws://127.0.0.1:{port}", [f"/{VEHICLE}/pose"], moved, timeout_s=60.0,
                  expect_topics={f"/{VEHICLE}/{x}" for x in SUFFIXES})
        assert moved(s), s.messages[-3:]
        for _, log_time, body in s.messages:  # stamped on arrival, in the log clock of now, not the log's
            assert stamp_ns(body["timestamp"]) == log_time and log_time >= t0 - 10**9 > T_LOG
        assert Processes.stop(replay) == 0, processes.log_text(replay)[-2000:]
        assert Processes.stop(fox) == 0, processes.log_text(fox)[-2000:]
        assert "foxglove endpoint stopped" in processes.log_text(fox)
    finally:
        router.close()
