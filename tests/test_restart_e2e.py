"""Restarts and crashes mid-flight, with real processes (issue 6): the figures are printed and asserted loosely.

* ``test_router_restart_mid_flight``: ``blimp router`` is SIGKILLed during a hover and started again on
  the same endpoint. Every client session (emulator, bridge, gcs, recorder, this test) reconnects by
  itself (``blimp.zenoh_session.CONNECT_RETRY``), the ground station has the vehicle again (resumed or
  failed safe) within about 2 s of the router being back, the operator flies on, and no process crashed.
* ``test_sigkill_recorder_gcs_bridge_during_hover``: during a hover the recorder, then the gcs, then the
  bridge are SIGKILLed. The recorder's log is salvaged (``blimp log salvage``) with about 1 s lost at
  most; without the gcs or the bridge the vehicle's own command-loss failsafe fires (zero thrust
  0.5 s after the last setpoint, seen in vehicle/status and in the emulator's log); a restarted gcs,
  and a restarted bridge, pick the vehicle up again: the operator re-arms and it hovers.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import Processes, blimp_command, free_tcp_port, wait_for
from e2e_stack import Operator, Stack, Vehicle, log_times, ready
from mcap.reader import SeekingReader

from blimp import wire

pytestmark = pytest.mark.e2e
HOVER = (0.0, 0.0, -1.5)
STOP_S = 15.0
"""SIGTERM to exit, s: once at load average 12 a gcs logged "gcs stopped" and was still alive 5 s later."""
RE_HOVER_M = 0.75
"""After a crash and a re-arm "it hovers" means back within this distance of the hover point (m)."""


def _report(name: str, figures: dict[str, Any], tmp_path: Path) -> None:
    print(f"\n{name}: " + json.dumps(figures, indent=1))  # noqa: T201 - the figures of the run
    (tmp_path / f"{name}.json").write_text(json.dumps(figures, indent=1))


REARMS: list[str] = []


def _hover(op: Operator, timeout_s: float = 60.0, radius_m: float = 0.4) -> float:
    """Take the lock, arm, fly to HOVER; re-arm if the station failed safe on the way (counted in REARMS).

    On this shared 2-core machine a starved emulator sometimes misses its heartbeat for longer than the
    bridge's 1.5 s link timeout: the supervisor then fails safe (correctly) and the operator re-arms.
    """
    t0 = time.monotonic()
    op.take_lock()
    op.targets(HOVER)
    op.arm_until_armed(25.0)
    op.targets(HOVER)
    while op.distance_to(HOVER) >= radius_m:
        if time.monotonic() - t0 >= timeout_s:  # say what the station and the vehicle were doing
            st, vs = op.get(wire.SupervisorStatus), op.get(wire.VehicleStatus)
            raise AssertionError(f"not at the hover after {timeout_s:.0f} s: {op.distance_to(HOVER):.2f} m away at "
                                 f"{op.position()}; states {op.states[-4:]}; supervisor {st}; vehicle {vs}")
        if op.state() in ("failsafe", "disarmed"):
            REARMS.append(op.get(wire.SupervisorStatus).reason)
            op.arm_until_armed(25.0)
            op.targets(HOVER)
        time.sleep(0.05)
    return time.monotonic() - t0


def _sigkill(proc: Any) -> float:
    t = time.time()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(5)
    return t


def _stack_with_vehicle(processes: Processes, vehicle_id: str, tmp_path: Path) -> tuple[Stack, Vehicle, Operator]:
    """A router, one vehicle's processes (recording to ``tmp_path/ID.mcap``) and an operator session."""
    stack = Stack(processes, f"tcp/127.0.0.1:{free_tcp_port()}")
    stack.start_router()
    v = stack.vehicle(vehicle_id, log_path=tmp_path / f"{vehicle_id}.mcap")
    return stack, v, Operator(stack.endpoint, vehicle_id)


def test_router_restart_mid_flight(processes: Processes, tmp_path: Path) -> None:
    stack, v, op = _stack_with_vehicle(processes, "rr", tmp_path)
    figures: dict[str, Any] = {}
    try:
        op.wait_link_and_estimate()
        figures["takeoff_s"] = _hover(op)

        t_kill = _sigkill(stack.router)
        wait_for(lambda: time.time() - max(op.arrived(wire.ViconMarkers), op.arrived(wire.SupervisorStatus)) > 0.3,
                 5.0, "the flow to stop without the router")
        router = processes.start([*blimp_command(), "router", "--listen", stack.endpoint], name="router-again")
        ready(processes, router, "router listening", "the restarted router")
        t_back = time.time()
        figures["router_down_s"] = t_back - t_kill
        sources = {"emulator (sensor/vicon)": wire.ViconMarkers, "bridge (vehicle/status)": wire.VehicleStatus,
                   "gcs (gcs/status)": wire.SupervisorStatus, "gcs (gcs/estimate)": wire.StateEstimate}
        wait_for(lambda: all(op.arrived(c) > t_back for c in sources.values()), 15.0,
                 "every process's messages again after the router restart")
        figures["reconnect_after_router_back_s"] = {k: op.arrived(c) - t_back for k, c in sources.items()}
        # resumed (armed, forces flowing) or failed safe: the gcs decides within ~2 s of the router being back
        wait_for(lambda: op.arrived(wire.SupervisorStatus) > t_back + 0.2, 10.0, "a settled supervisor status")
        state_after = op.state()
        figures["gcs_state_after_restart"] = state_after
        figures["gcs_states_during_restart"] = [(round(t - t_kill, 2), s, r) for t, s, r in op.states if t > t_kill]
        assert state_after in ("armed", "hold", "failsafe", "disarmed"), state_after
        if state_after == "armed":
            wait_for(lambda: op.arrived(wire.ForceCommand) > t_back, 5.0, "force commands again")
            figures["forces_after_router_back_s"] = op.arrived(wire.ForceCommand) - t_back
        t0 = time.monotonic()
        if op.state() != "armed":
            op.wait_link_and_estimate(since=t_back)
            op.arm_until_armed(25.0)
        op.targets(HOVER)
        op.fly_to(HOVER, RE_HOVER_M, 60.0)
        figures["hover_again_s"] = time.monotonic() - t0
        for name, proc in (("emulator", v.emulator), ("bridge", v.bridge), ("gcs", v.gcs), ("recorder", v.recorder)):
            assert proc.poll() is None, f"{name} crashed:\n{processes.log_text(proc)[-3000:]}"
    finally:
        op.close()
    for proc in (v.gcs, v.bridge, v.emulator, v.recorder):
        assert Processes.stop(proc, STOP_S) == 0, processes.log_text(proc)[-3000:]
    # the recorder wrote on after the restart
    assert v.log_path is not None
    with v.log_path.open("rb") as f:
        times = [m.log_time * 1e-9 for _, _, m in SeekingReader(f).iter_messages(log_time_order=True)]
    after = [t for t in times if t > t_back]
    assert after, "the recorder got nothing after the router restart"
    figures["reconnect_after_router_back_s"]["recorder (log)"] = after[0] - t_back
    gap = max((b - a for a, b in itertools.pairwise(times) if a >= t_kill - 1.0), default=0.0)
    figures["recorder_gap_s"] = gap
    _report("router_restart", figures, tmp_path)
    # the 2 s, plus a margin for this shared 2-core machine (the figure printed is the measurement)
    assert max(figures["reconnect_after_router_back_s"].values()) < 4.0, figures


def test_sigkill_recorder_gcs_bridge_during_hover(processes: Processes, tmp_path: Path) -> None:
    from gcs.log_cli import salvage

    stack, v, op = _stack_with_vehicle(processes, "kk", tmp_path)
    figures: dict[str, Any] = {}
    try:
        op.wait_link_and_estimate()
        figures["takeoff_s"] = _hover(op)

        # the recorder: SIGKILL between two flushes, then salvage
        wait_for(lambda: "flushes=2" in processes.log_text(v.recorder) or "flushes=3" in
                 processes.log_text(v.recorder), 15.0, "two recorder flushes")
        time.sleep(0.5)  # between two flushes (1 s apart)
        _sigkill(v.recorder)
        last_seen = op.any_at  # the latest sample anyone on the router had before the kill
        assert v.log_path is not None
        res = salvage(v.log_path, tmp_path / "kk.salvaged.mcap")
        assert res.end_ns is not None and res.messages > 100 and not res.input_complete
        figures["recorder_sigkill"] = {"salvaged_messages": res.messages,
                                       "seconds_lost": last_seen - res.end_ns * 1e-9}
        assert figures["recorder_sigkill"]["seconds_lost"] <= 1.5, figures
        cli = processes.start([*blimp_command(), "log", "salvage", str(v.log_path), str(tmp_path / "kk.cli.mcap")],
                              name="salvage")
        assert cli.wait(60) == 0, processes.log_text(cli)
        assert v.emulator.poll() is None and v.gcs.poll() is None and op.state() == "armed"

        # the gcs: the vehicle's own failsafe fires; a new gcs picks it up, the operator re-arms, it hovers
        t_kill = _sigkill(v.gcs)
        wait_for(lambda: any(t > t_kill for t in op.failsafe_at), 10.0, "vehicle/status failsafe without the gcs")
        fs_emulator = [t for t in log_times(processes.log_text(v.emulator), "failsafe: no force setpoint")
                       if t > t_kill - 0.01]
        gcs_kill = {"vehicle_status_failsafe_after_s": min(t for t in op.failsafe_at if t > t_kill) - t_kill,
                    "emulator_failsafe_after_s": fs_emulator[0] - t_kill if fs_emulator else None}
        t_restart = time.time()
        stack.start_gcs(v)
        op.wait_link_and_estimate(since=t_restart)
        gcs_kill["new_gcs_sees_vehicle_after_start_s"] = time.time() - t_restart
        t0 = time.monotonic()
        _hover(op, 90.0, RE_HOVER_M)  # from wherever it came down, with a fresh PID (no integral yet)
        gcs_kill["rearm_and_hover_s"] = time.monotonic() - t0
        figures["gcs_sigkill"] = gcs_kill

        # the bridge: the vehicle fails safe (emulator log), the gcs sees the link lost; a new bridge, re-arm, hover
        t_kill = _sigkill(v.bridge)
        wait_for(lambda: any(t > t_kill for t in log_times(processes.log_text(v.emulator),
                                                          "failsafe: no force setpoint")), 10.0,
                 "the emulator's failsafe without the bridge")
        fs_emulator = [t for t in log_times(processes.log_text(v.emulator), "failsafe: no force setpoint")
                       if t > t_kill]
        wait_for(lambda: op.state() in ("failsafe", "hold", "disarmed"), 10.0, "the gcs to notice the link lost")
        bridge_kill: dict[str, Any] = {"emulator_failsafe_after_s": fs_emulator[0] - t_kill,
                                       "gcs_state": op.state(), "gcs_reason": op.get(wire.SupervisorStatus).reason}
        t_restart = time.time()
        stack.start_bridge(v)
        wait_for(lambda: op.arrived(wire.VehicleStatus) > t_restart and op.get(wire.VehicleStatus).link_ok, 20.0,
                 "the vehicle link through the new bridge")
        op.wait_link_and_estimate(since=t_restart)
        bridge_kill["link_back_after_start_s"] = time.time() - t_restart
        t0 = time.monotonic()
        _hover(op, 90.0, RE_HOVER_M)
        bridge_kill["rearm_and_hover_s"] = time.monotonic() - t0
        figures["bridge_sigkill"] = bridge_kill
        assert v.emulator.poll() is None and v.gcs.poll() is None and v.bridge.poll() is None
    finally:
        op.close()
    for proc in (v.gcs, v.bridge, v.emulator):
        assert Processes.stop(proc, STOP_S) == 0, processes.log_text(proc)[-3000:]
    figures["rearms_after_spurious_failsafe"] = list(REARMS)
    _report("sigkill", figures, tmp_path)
    for k in ("gcs_sigkill", "bridge_sigkill"):
        fs = figures[k]["emulator_failsafe_after_s"]
        assert fs is not None and 0.3 < fs < 3.0, figures  # FS_CMD_TMO 0.5 s after the last setpoint, plus a margin
