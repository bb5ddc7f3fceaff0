"""Operator missions of ``blimp demo``: what is sent when, and how a mission fails."""

from __future__ import annotations

import math

import pytest

from blimp import wire
from gcs.missions import MissionRunner

S = 1_000_000_000


def status(state: str, link: bool = True, healthy: bool = True) -> wire.SupervisorStatus:
    return wire.SupervisorStatus(0, state, "", "mpc", ("mpc",), ("warn",), True, 0.1, 0, 0.01, healthy, link, "demo",
                                 (math.nan,) * 3, (), (), False)


def estimate(n: float, e: float, d: float) -> wire.StateEstimate:
    return wire.StateEstimate(0, (n, e, d), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (math.nan,) * 3, (0.01,) * 3, True,
                              "vicon")


def actions(msgs: list[object]) -> list[str]:
    return [m.action for m in msgs]  # type: ignore[attr-defined]


def test_waits_for_the_link_then_arms_asking_again_each_second_until_armed() -> None:
    m = MissionRunner("two_targets")
    assert actions(m.tick(0, status("disarmed", link=False), None)) == ["take_lock"]
    assert m.tick(S, status("disarmed", link=False), None) == []  # no arm before the station sees the link
    assert actions(m.tick(2 * S, status("disarmed"), None)) == ["arm"]
    assert m.tick(2 * S + S // 2, status("disarmed"), None) == []
    assert actions(m.tick(3 * S + S // 10, status("disarmed"), None)) == ["arm"]  # refused once: asked again
    out = m.tick(4 * S, status("armed"), estimate(0.0, 0.0, 0.0))
    assert actions(out) == ["replace"] and out[0].points_ned_m == ((0.0, 0.0, -2.0),)  # type: ignore[attr-defined]
    out = m.tick(10 * S, status("armed"), estimate(0.0, 0.0, -1.9))
    assert actions(out) == ["replace"] and len(out[0].points_ned_m) == 2  # type: ignore[attr-defined]
    assert actions(m.tick(20 * S, status("armed"), estimate(3.0, 0.1, -2.0))) == ["select_controller"]
    assert m.tick(25 * S, status("armed"), estimate(3.0, 0.0, -2.0)) == []  # still on the way back
    assert actions(m.tick(30 * S, status("armed"), estimate(0.1, 0.0, -1.6))) == ["land"]
    assert not m.done
    m.tick(40 * S, status("landed"), estimate(0.1, 0.0, -0.2))
    assert m.done and not m.failed


def test_a_mission_fails_with_the_reason_when_a_condition_times_out() -> None:
    m = MissionRunner("hover")
    m.tick(0, status("disarmed"), None)
    m.tick(S, status("disarmed"), None)
    m.tick(30 * S, status("disarmed"), None)
    assert m.done and "did not reach 'armed'" in m.failed
    with pytest.raises(ValueError, match="unknown mission"):
        MissionRunner("loop_the_loop")
