"""Supervisor state machine: arming checks, hold / failsafe on stale data and link loss, estop, geofence, lock."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from blimp.wire import OperatorCommand
from gcs.supervisor import GeofenceConfig, Inputs, Supervisor, SupervisorConfig

MS = 1_000_000
GOOD = Inputs(0, 0.01, True, True, False, True, (0.0, 0.0, -1.0))


def cmd(action: str, operator: str = "op", argument: str = "") -> OperatorCommand:
    return OperatorCommand(0, operator, action, argument)


def armed_supervisor() -> tuple[Supervisor, int]:
    s = Supervisor()
    s.update(GOOD)
    assert s.command(cmd("take_lock"), 0).accepted
    assert s.command(cmd("arm"), 0).accepted
    d = s.update(replace(GOOD, now_ns=100 * MS))
    assert d.vehicle_cmds == [("arm", "arm by op")] and d.force == "controller" and s.state == "disarmed"
    d = s.update(replace(GOOD, now_ns=200 * MS, vehicle_armed=True))
    assert s.state == "armed" and d.armed_now and d.force == "controller"
    return s, 200 * MS


def test_arm_needs_lock_fresh_healthy_estimate_link_and_review() -> None:
    s = Supervisor()
    s.update(GOOD)
    r = s.command(cmd("arm"), 0)
    assert not r.accepted and "does not hold the control lock" in r.reason
    s.command(cmd("take_lock"), 0)
    for bad, why in ((replace(GOOD, estimate_age_s=math.nan), "no state estimate"),
                     (replace(GOOD, estimate_age_s=0.5), "estimate stale"),
                     (replace(GOOD, estimate_healthy=False), "unhealthy"),
                     (replace(GOOD, link_ok=False), "link down"),
                     (replace(GOOD, position_ned_m=(50.0, 0.0, -1.0)), "geofence")):
        s.update(bad)
        r = s.command(cmd("arm"), 0)
        assert not r.accepted and why in r.reason, (why, r.reason)
    s.update(GOOD)
    s.set_review_failure("fail: QP Hessian matrix validity")
    r = s.command(cmd("arm"), 0)
    assert not r.accepted and "design review failed" in r.reason
    s.set_review_failure(None)
    assert s.command(cmd("arm"), 0).accepted


def test_a_fresh_station_takes_over_a_vehicle_armed_in_its_own_failsafe() -> None:
    s = Supervisor()  # restarted: the vehicle kept its arming and sits at zero thrust in its failsafe
    s.update(replace(GOOD, vehicle_armed=True))
    assert s.state == "disarmed"
    s.command(cmd("take_lock"), 0)
    r = s.command(cmd("arm"), 0)
    assert r.accepted and "take over" in r.reason and "taking over" in s.reason
    d = s.update(replace(GOOD, now_ns=100 * MS, vehicle_armed=True))
    assert s.state == "armed" and d.force == "controller"


def test_after_its_own_disarm_the_station_waits_for_the_vehicle_to_disarm_before_arming() -> None:
    s, t = armed_supervisor()
    s.command(cmd("disarm"), t)
    s.update(replace(GOOD, now_ns=t + MS, vehicle_armed=True))  # the disarm has not reached it yet
    r = s.command(cmd("arm"), t + MS)
    assert not r.accepted and "still reports armed (disarm pending)" in r.reason
    s.update(replace(GOOD, now_ns=t + 2 * MS, vehicle_armed=False))
    assert s.command(cmd("arm"), t + 2 * MS).accepted


def test_arm_not_confirmed_times_out() -> None:
    s = Supervisor(SupervisorConfig(arm_timeout_s=1.0))
    s.update(GOOD)
    s.command(cmd("take_lock"), 0)
    s.command(cmd("arm"), 0)
    s.update(replace(GOOD, now_ns=500 * MS))
    assert s.arming
    d = s.update(replace(GOOD, now_ns=1100 * MS))
    assert not s.arming and s.state == "disarmed" and "not confirmed" in s.reason
    assert d.vehicle_cmds[0][0] == "disarm"


def test_stale_estimate_hold_then_recover_then_failsafe() -> None:
    s, t = armed_supervisor()
    d = s.update(replace(GOOD, now_ns=t + 100 * MS, estimate_age_s=0.29, vehicle_armed=True))
    assert s.state == "armed"
    d = s.update(replace(GOOD, now_ns=t + 200 * MS, estimate_age_s=0.31, vehicle_armed=True))
    assert s.state == "hold" and d.force == "trim" and "stale 0.31 s" in s.reason
    d = s.update(replace(GOOD, now_ns=t + 300 * MS, estimate_age_s=0.02, vehicle_armed=True))
    assert s.state == "armed" and "recovered" in s.reason
    s.update(replace(GOOD, now_ns=t + 400 * MS, estimate_age_s=0.5, vehicle_armed=True))
    s.update(replace(GOOD, now_ns=t + 500 * MS, estimate_age_s=0.9, vehicle_armed=True))
    assert s.state == "hold" and len([x for x in s.transitions if x.to_state == "hold"]) == 2  # one per entry
    d = s.update(replace(GOOD, now_ns=t + 600 * MS, estimate_age_s=1.01, vehicle_armed=True))
    assert s.state == "failsafe" and d.force == "zero" and d.vehicle_cmds == [("disarm", s.reason)]
    # the disarm is repeated while the vehicle still reports armed, then zero force stops
    d = s.update(replace(GOOD, now_ns=t + 1700 * MS, estimate_age_s=2.0, vehicle_armed=True))
    assert d.vehicle_cmds and d.vehicle_cmds[0][0] == "disarm"
    d = s.update(replace(GOOD, now_ns=t + 1800 * MS, estimate_age_s=2.0, vehicle_armed=False))
    assert d.force == "none" and not d.vehicle_cmds and s.state == "failsafe"


def test_link_loss_controller_failure_landing_and_vehicle_disarm() -> None:
    s, t = armed_supervisor()
    d = s.update(replace(GOOD, now_ns=t + MS, vehicle_armed=True, controller_ok=False))
    assert s.state == "hold" and d.force == "trim" and "controller failure" in s.reason
    s.update(replace(GOOD, now_ns=t + 2 * MS, vehicle_armed=True))
    assert s.state == "armed"
    d = s.update(replace(GOOD, now_ns=t + 3 * MS, vehicle_armed=True, link_ok=False))
    assert s.state == "failsafe" and s.reason == "vehicle link lost" and d.vehicle_cmds[0][0] == "disarm"

    s, t = armed_supervisor()
    d = s.update(replace(GOOD, now_ns=t + MS, vehicle_armed=True, landed=True))
    assert s.state == "landed" and d.vehicle_cmds == [("disarm", "landed")]

    s, t = armed_supervisor()
    s.update(replace(GOOD, now_ns=t + MS, vehicle_armed=False))
    assert s.state == "disarmed" and "vehicle reports disarmed" in s.reason


def test_estop_from_anyone_needs_reset_by_holder() -> None:
    s, t = armed_supervisor()
    r = s.command(cmd("estop", operator="visitor"), t)
    assert r.accepted and s.state == "estop" and s.take_commands() == [("disarm", "estop by visitor")]
    d = s.update(replace(GOOD, now_ns=t + MS, vehicle_armed=True))
    assert d.force == "zero" and s.state == "estop"
    assert not s.command(cmd("arm"), t).accepted
    assert not s.command(cmd("reset_estop", operator="visitor"), t).accepted
    assert s.command(cmd("reset_estop"), t).accepted and s.state == "disarmed"


def test_geofence_breach_returns_inside() -> None:
    fence = GeofenceConfig(north_m=(-5.0, 5.0), east_m=(-5.0, 5.0), down_m=(-4.0, 1.0), return_margin_m=1.0)
    s = Supervisor(SupervisorConfig(geofence=fence))
    s.update(GOOD)
    s.command(cmd("take_lock"), 0)
    s.command(cmd("arm"), 0)
    s.update(replace(GOOD, now_ns=MS, vehicle_armed=True))
    d = s.update(replace(GOOD, now_ns=2 * MS, vehicle_armed=True, position_ned_m=(6.0, -1.0, -5.0)))
    assert s.state == "hold" and d.force == "controller" and "geofence" in s.reason
    assert d.return_point_ned_m == (4.0, -1.0, -3.0)
    d = s.update(replace(GOOD, now_ns=3 * MS, vehicle_armed=True, position_ned_m=(5.5, -1.0, -3.5)))
    assert d.return_point_ned_m is None and s.state == "hold"  # returning: no new return point
    s.update(replace(GOOD, now_ns=4 * MS, vehicle_armed=True, position_ned_m=(4.5, -1.0, -3.5)))
    assert s.state == "armed"


def test_control_lock() -> None:
    s = Supervisor()
    assert not s.command(cmd("take_lock", operator=""), 0).accepted
    assert s.command(cmd("take_lock", operator="a"), 0).accepted
    assert s.command(cmd("take_lock", operator="a"), 0).accepted  # idempotent
    r = s.command(cmd("take_lock", operator="b"), 0)
    assert not r.accepted and "held by a" in r.reason
    assert not s.command(cmd("release_lock", operator="b"), 0).accepted
    assert not s.command(cmd("select_controller", operator="b", argument="mpc"), 0).accepted
    assert s.command(cmd("select_controller", operator="a", argument="mpc"), 0).accepted
    assert s.may_edit("a") and not s.may_edit("b") and not s.may_edit("")
    assert s.command(cmd("release_lock", operator="a"), 0).accepted and s.lock_holder == ""
    assert not s.command(cmd("fly_away", operator="a"), 0).accepted


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="stale_failsafe_s"):
        Supervisor(SupervisorConfig(stale_hold_s=1.0, stale_failsafe_s=0.5))
    with pytest.raises(ValueError, match="geofence north_m"):
        Supervisor(SupervisorConfig(geofence=GeofenceConfig(north_m=(1.0, -1.0))))
