"""Two lockstep runs of the whole stack, same mission and seed: the same force commands, the same payloads.

Real processes over real sockets (router, recorder, bridge, gcs ``--clock sim --repeatable``, emulator
``--clock lockstep``; ``studies.lockstep_check.fly``): 4 simulated seconds at 50 Hz, armed at 2 s (an
operator ``arm`` stamped in simulated time), the start of a climb to 1.5 m. Compared from the recorded MCAP logs:

* every force command (200 each: zero pacing setpoints while disarmed, then the PID's) identical;
* every VICON frame identical;
* from the arming on, every payload of the station's topics and of the vehicle's sensors identical
  (wall-clock fields masked: ``solve_time_ms``, ``deadline_misses``). Before it, the start-up second
  still differs by chance (docs/architecture.md, "Lockstep determinism"); the GPS stamps (the bridge
  extrapolates the vehicle's clock with its wall clock) and ``vehicle/status`` (ages, counts) are left out.

It used to differ inside the full suite (CPU load), from the arming on (issue 15): the lockstep emulator
counted a late setpoint (the answer to a period it had run on a start-up timeout) as the answer to the next
period and ran that many periods ahead of the station; and zenoh-python's per-subscriber callback threads
reorder topics: the vehicle's armed report reached the station after the IMU sample ending its period (the
arm order could likewise pass its tick's setpoint at the bridge) (docs/architecture.md, "Lockstep determinism").
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from studies import lockstep_check as lc

pytestmark = pytest.mark.e2e

SIM_S = 4.0
ARM_S = 2.0
COMPARED_AFTER_ARMING = ("forces", "topic:gcs/estimate", "topic:gcs/reference", "topic:gcs/status",
                         "topic:gcs/force_cmd", "topic:gcs/advisory", "topic:sensor/vicon", "topic:sensor/imu",
                         "topic:sensor/altimeter", "topic:vehicle/attitude")


def test_two_lockstep_runs_give_the_same_commands_and_payloads(tmp_path: Path) -> None:
    logs = [lc.fly(tmp_path / f"run{i}", sim_seconds=SIM_S, arm_at_s=ARM_S) for i in range(2)]
    whole = [lc.recorded(log, until_s=SIM_S) for log in logs]
    armed = [lc.recorded(log, until_s=SIM_S, from_s=ARM_S + 0.1) for log in logs]
    forces = whole[0]["forces"]
    assert len(forces) == round(SIM_S * 50)
    flown = [f for f in forces if f[2] == "pid" and math.hypot(*f[1]) > 0.1]
    assert len(flown) > 40, "the vehicle was not flown"
    assert whole[0]["forces"] == whole[1]["forces"], lc.compare(whole[0], whole[1])
    assert whole[0]["topic:sensor/vicon"] == whole[1]["topic:sensor/vicon"]
    a = {k: armed[0].get(k, []) for k in COMPARED_AFTER_ARMING}
    b = {k: armed[1].get(k, []) for k in COMPARED_AFTER_ARMING}
    assert all(a[k] for k in ("topic:gcs/estimate", "topic:gcs/status", "topic:sensor/imu")), \
        {k: len(v) for k, v in a.items()}
    assert lc.compare(a, b) == []
