"""A fleet on one router (issue 6, "load held"): three emulated blimps b1, b2, b3, each with its own
UDP port, ``blimp emulator``, ``blimp bridge`` and ``blimp gcs`` (10 processes with ``blimp router``).

All three take off and reach different targets; then b1 alone is sent elsewhere: its reference and
the hull move, while b2's and b3's targets and references do not change (their guidance never heard
b1's operator). Figures (take-off times, b1's move, the others' drift from their hover) are printed;
how close each hull gets is not asserted: ten processes on a shared 2-core machine (load average
10-16 while this was written) starve the PID loops; the guidance (references, targets) is exact.
"""

from __future__ import annotations

import functools
import json
import math
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import Processes, free_tcp_port, wait_for
from e2e_stack import Operator, Stack

from blimp import wire

pytestmark = pytest.mark.e2e
HOVERS = {"b1": (0.0, 0.0, -1.2), "b2": (0.0, 0.0, -1.6), "b3": (0.0, 0.0, -2.0)}
"""Different heights above the take-off point (a sideways target made PID chatter into the floor under load)."""
B1_MOVE = (0.0, 0.0, -1.8)
AIRBORNE_M = 0.5
"""A vehicle has taken off when its estimated altitude is above this, m."""


def test_three_blimps_one_router_separate_key_spaces(processes: Processes, tmp_path: Path) -> None:
    stack = Stack(processes, f"tcp/127.0.0.1:{free_tcp_port()}")
    stack.start_router()
    t_start = time.monotonic()
    vehicles = {vid: stack.vehicle(vid, seed=seed) for seed, vid in enumerate(HOVERS, start=11)}
    ops = {vid: Operator(stack.endpoint, vid) for vid in HOVERS}
    figures: dict[str, Any] = {"stack_up_s": time.monotonic() - t_start}
    try:
        for vid, op in ops.items():
            op.wait_link_and_estimate(timeout_s=45.0)
            op.take_lock()
            op.targets(HOVERS[vid])
        for op in ops.values():
            op.arm_until_armed(25.0)
        t0 = time.monotonic()
        for op in ops.values():
            op.targets(HOVERS[op.vehicle])
        airborne: dict[str, float] = {}
        closest = {vid: math.inf for vid in ops}

        def all_airborne() -> bool:
            for vid, op in ops.items():
                p = op.position()
                if p is not None:
                    closest[vid] = min(closest[vid], op.distance_to(HOVERS[vid]))
                    if vid not in airborne and -p[2] > AIRBORNE_M:
                        airborne[vid] = time.monotonic() - t0
                if op.state() in ("failsafe", "disarmed"):  # a starved emulator's missed heartbeat: re-arm
                    op.arm_until_armed(25.0)
                    op.targets(HOVERS[vid])
            return len(airborne) == len(ops) and time.monotonic() - t0 > 20.0
        wait_for(all_airborne, 90.0, "all three airborne", poll_s=0.05)
        figures["airborne_after_s"] = airborne
        figures["closest_to_own_target_m"] = closest

        # every vehicle's own messages only: each gcs flies to its own target, its reference heads there
        def ref_alt(vid: str) -> float:
            return float(ops[vid].get(wire.Reference).altitude_m)
        for vid, op in ops.items():
            st = op.get(wire.SupervisorStatus)
            assert math.dist(st.active_target_ned_m, HOVERS[vid]) < 1e-6, (vid, st.active_target_ned_m)
            at_height = functools.partial(lambda v: abs(ref_alt(v) + HOVERS[v][2]) < 0.05, vid)
            wait_for(at_height, 20.0, f"{vid}'s reference at its height")

        # b1 alone is sent elsewhere; b2 and b3 keep their targets and references, and fly on
        t_cmd = time.time()
        ops["b1"].targets(B1_MOVE)
        t1 = time.monotonic()
        drift = {"b2": 0.0, "b3": 0.0}
        ref_change = {"b2": 0.0, "b3": 0.0}

        def watch_others() -> bool:
            for vid in drift:
                drift[vid] = max(drift[vid], ops[vid].distance_to(HOVERS[vid]))
                ref_change[vid] = max(ref_change[vid], abs(ref_alt(vid) + HOVERS[vid][2]))
            return abs(ref_alt("b1") + B1_MOVE[2]) < 0.05
        wait_for(watch_others, 30.0, "b1's reference at its new height", poll_s=0.05)
        figures["b1_reference_moved_s"] = time.monotonic() - t1
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end:  # the others' references a while longer
            watch_others()
            time.sleep(0.05)
        figures["b1_distance_to_new_target_m"] = ops["b1"].distance_to(B1_MOVE)
        figures["others_max_distance_from_hover_m"] = drift
        figures["others_max_reference_change_m"] = ref_change
        for vid in ("b2", "b3"):
            st = ops[vid].get(wire.SupervisorStatus)
            assert ops[vid].arrived(wire.Reference) > t_cmd  # still publishing
            assert math.dist(st.active_target_ned_m, HOVERS[vid]) < 1e-6, (vid, st.active_target_ned_m)
            assert ref_change[vid] < 0.05, (vid, ref_change)  # b1's command did not reach b2's or b3's guidance
        # what each gcs heard from its own operator (b1's heard one more: the move)
        replaces = {vid: processes.log_text(v.gcs).count("targets replace by") for vid, v in vehicles.items()}
        figures["target_commands_seen"] = replaces
        for vid, v in vehicles.items():
            for name, proc in (("emulator", v.emulator), ("bridge", v.bridge), ("gcs", v.gcs)):
                assert proc.poll() is None, f"{vid} {name} crashed:\n{processes.log_text(proc)[-2000:]}"
    finally:
        for op in ops.values():
            op.close()
    for v in vehicles.values():
        for proc in (v.gcs, v.bridge, v.emulator):
            assert Processes.stop(proc) == 0, processes.log_text(proc)[-2000:]
    figures["wall_s"] = time.monotonic() - t_start
    print("\nfleet: " + json.dumps(figures, indent=1))  # noqa: T201 - the figures of the run
    (tmp_path / "fleet.json").write_text(json.dumps(figures, indent=1))
