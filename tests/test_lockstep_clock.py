"""The ground station's simulated clock, sans-I/O (``GcsProcess`` driven without zenoh): what makes a
lockstep run repeat (issue 15, determinism; the end-to-end check is test_lockstep_determinism_e2e.py).

* an operator message stamped in simulated time ahead of the clock applies just before that tick;
* with ``repeatable``: a station that commands no force sends a zero pacing ``ForceCommand`` (controller
  "") every tick; while IMU samples flow, a tick waits for the IMU sample that ends its period, and VICON
  frames that arrive meanwhile wait behind it (they must not reach the estimator before the tick).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from blimp import wire
from blimp.wire import ForceCommand, ImuSample, OperatorCommand, StateEstimate, SupervisorStatus, ViconMarkers
from controllers.registry import build_controller
from gcs.process import GcsProcess, ProcessOptions
from gcs.station import GcsConfig, make_station
from plant_emulator.sim import PlantConfig, PlantSimulator

T = 100_000_000  # control period at the default 10 Hz, ns


def _process(repeatable: bool = True) -> tuple[GcsProcess, PlantSimulator]:
    cfg = GcsConfig(controllers=("pid",), clock="sim", sim_watchdog_s=60.0)  # no wall takeover
    proc = GcsProcess(cfg, ProcessOptions(repeatable=repeatable),
                      make_station(cfg, controllers={"pid": build_controller("pid")}))
    return proc, PlantSimulator(PlantConfig(seed=4, initial_altitude_m=1.0))


def _messages(sim: PlantSimulator, n_periods: int) -> list[Any]:
    """VICON frames as the emulator publishes them (a period's frames from its start); IMU samples as the
    bridge forwards the vehicle's HIGHRES_IMU: stamped at the start of their physics step, as the plant
    stamps them, so the period's last one is a sample interval before its end."""
    out: list[Any] = []
    for _ in range(n_periods):
        for m in sim.advance(np.zeros(3), 10).messages:
            if isinstance(m, ViconMarkers | ImuSample):
                out.append(m)
    return out


def _put(proc: GcsProcess, msgs: list[Any]) -> None:
    for m in msgs:
        proc.inbox.items.append((m.TOPIC, wire.encode(m), False, 0))
    proc._drain()


def test_an_operator_message_stamped_ahead_applies_at_its_simulated_instant() -> None:
    proc, sim = _process()
    _put(proc, [OperatorCommand(3 * T, "op", "take_lock", "")])
    assert proc.station.supervisor.lock_holder == ""
    _put(proc, [m for m in _messages(sim, 2) if isinstance(m, ViconMarkers)])
    assert proc.station.supervisor.lock_holder == ""  # ticks at 1 T and 2 T: not yet
    _put(proc, [m for m in _messages(sim, 1) if isinstance(m, ViconMarkers)])
    assert proc.station.supervisor.lock_holder == "op"
    replies = [m for t, m in proc.unpublished if t == SupervisorStatus.TOPIC and m.reason.startswith("control lock")]
    assert {m.stamp_ns for m in replies} == {3 * T}
    # a UNIX-time stamp (an operator's clock) applies at once, as before
    _put(proc, [OperatorCommand(1_797_000_000_000_000_000, "op", "release_lock", "")])
    assert proc.station.supervisor.lock_holder == ""


def test_a_disarmed_station_paces_the_lockstep_with_zero_setpoints() -> None:
    proc, sim = _process()
    _put(proc, [m for m in _messages(sim, 4) if isinstance(m, ViconMarkers)])
    forces = [m for t, m in proc.unpublished if t == ForceCommand.TOPIC]
    assert [m.stamp_ns for m in forces] == [T, 2 * T, 3 * T, 4 * T]
    assert all(m.force_body_n == (0.0, 0.0, 0.0) and m.controller == "" and m.ok for m in forces)


def test_a_tick_waits_for_the_period_ending_imu_sample_and_later_frames_wait_behind_it() -> None:
    proc, sim = _process()
    _put(proc, _messages(sim, 2))  # both streams flowing: the IMU is live
    ticks = proc.station.stats.ticks
    period3, period4 = _messages(sim, 1), _messages(sim, 1)
    imu3 = [m for m in period3 if not isinstance(m, ViconMarkers)]
    vicon = [m for m in period3 + period4 if isinstance(m, ViconMarkers)]
    _put(proc, vicon + imu3[:-1])  # VICON of two periods arrives before the bridge's last IMU sample of period 3
    assert proc.station.stats.ticks == ticks  # tick 3 T waits
    assert proc._held  # and the frames after its crossing wait behind it
    _put(proc, imu3[-1:])
    assert proc.station.stats.ticks == ticks + 1
    est = [m for t, m in proc.unpublished if t == StateEstimate.TOPIC][-1]
    assert est.stamp_ns <= 3 * T  # the tick at 3 T saw no frame of period 4
    assert not proc._held or proc._tick_due()


def test_a_replayed_stream_gets_no_pacing_setpoints() -> None:
    proc, sim = _process()
    for m in _messages(sim, 3):
        if isinstance(m, ViconMarkers):
            proc.inbox.items.append((m.TOPIC, wire.encode(m), True, 0))
    proc._drain()
    assert proc.station.stats.ticks == 3 and not [m for t, m in proc.unpublished if t == ForceCommand.TOPIC]


def test_without_repeatable_the_clock_neither_waits_nor_paces() -> None:
    proc, sim = _process(repeatable=False)
    msgs = _messages(sim, 3)
    _put(proc, [m for m in msgs if isinstance(m, ViconMarkers)])  # no IMU at all: nothing to wait for
    assert proc.station.stats.ticks == 3 and not [m for t, m in proc.unpublished if t == ForceCommand.TOPIC]
