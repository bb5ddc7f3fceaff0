"""Guidance: exponential demand programs, speed limits, the target queue, arrival and landing."""

from __future__ import annotations

import itertools
import math

import pytest

from blimp.wire import OperatorTargets
from gcs.guidance import Guidance, GuidanceConfig

S = 1_000_000_000
NAN = math.nan


def targets(points: list[tuple[float, float, float]], action: str = "replace", yaws: list[float] | None = None,
            stamp_ns: int = 0) -> OperatorTargets:
    yaw = tuple(yaws if yaws is not None else [NAN] * len(points))
    return OperatorTargets(stamp_ns, "op", action, tuple(points), yaw)


def unlimited(**kw: float) -> GuidanceConfig:
    return GuidanceConfig(max_speed_m_s=math.inf, max_climb_rate_m_s=math.inf, max_accel_m_s2=math.inf,
                          max_lead_m=math.inf, **kw)  # type: ignore[arg-type]


def test_exponential_demand_program_per_axis() -> None:
    g = Guidance(unlimited(tau_horizontal_s=4.0, tau_vertical_s=2.0))
    g.reset((0.0, 0.0, 0.0), 0)
    g.edit(targets([(1.0, -2.0, -3.0)]))
    ref = None
    for k in range(1, 41):  # 4 s at 10 Hz, position held at home (arrival never happens)
        ref = g.step(k * S // 10, (0.0, 0.0, 0.0))
    assert ref is not None
    a_h, a_v = 1 - math.exp(-1.0), 1 - math.exp(-2.0)
    assert ref.north_m == pytest.approx(1.0 * a_h, rel=1e-9)
    assert ref.east_m == pytest.approx(-2.0 * a_h, rel=1e-9)
    assert ref.altitude_m == pytest.approx(3.0 * a_v, rel=1e-9)  # altitude = -down
    # feed-forward is the program's rate at the new reference: (target - ref) / tau
    assert ref.velocity_ned_m_s[0] == pytest.approx(math.exp(-1.0) / 4.0, rel=1e-9)
    assert ref.velocity_ned_m_s[2] == pytest.approx(-3.0 * math.exp(-2.0) / 2.0, rel=1e-9)
    assert ref.mode == "position" and math.isnan(ref.yaw_rad) and ref.stamp_ns == 4 * S


def test_speed_limited_path_then_exponential() -> None:
    g = Guidance(GuidanceConfig(max_speed_m_s=0.5, max_climb_rate_m_s=0.2, tau_horizontal_s=2.0, tau_vertical_s=2.0,
                                max_accel_m_s2=math.inf, max_lead_m=math.inf))  # (the hull stays home)
    g.reset((0.0, 0.0, 0.0), 0)
    g.edit(targets([(6.0, 8.0, -4.0)]))
    for k in range(1, 41):
        ref = g.step(k * S // 10, (0.0, 0.0, 0.0))
    # 4 s at the limits: 2 m along the straight line (3:4 triangle), 0.8 m up
    assert ref.north_m == pytest.approx(1.2, abs=1e-9)
    assert ref.east_m == pytest.approx(1.6, abs=1e-9)
    assert ref.altitude_m == pytest.approx(0.8, abs=1e-9)
    assert math.hypot(ref.velocity_ned_m_s[0], ref.velocity_ned_m_s[1]) == pytest.approx(0.5)
    assert ref.velocity_ned_m_s[2] == pytest.approx(-0.2)
    for k in range(41, 600):
        ref = g.step(k * S // 10, (0.0, 0.0, 0.0))
    assert (ref.north_m, ref.east_m, ref.altitude_m) == pytest.approx((6.0, 8.0, 4.0), abs=1e-3)
    # speed never exceeded, reference continuous
    assert math.hypot(ref.velocity_ned_m_s[0], ref.velocity_ned_m_s[1]) < 0.01


def test_acceleration_limit_starts_from_rest_and_arrives_without_overshoot() -> None:
    """The default reference accelerates at most max_accel_m_s2 (no velocity step at a target's activation,
    which saturated every controller's forces), cruises at the speed limit, and stops on the target. (The
    hull stays home here, so the reference is not made to wait for it.)"""
    c = GuidanceConfig(max_lead_m=math.inf)
    g = Guidance(c)
    g.reset((0.0, 0.0, -1.0), 0)
    g.edit(targets([(6.0, 0.0, -2.0)]))
    prev = (0.0, 0.0, 0.0)
    north, speeds = [], []
    for k in range(1, 601):
        ref = g.step(k * S // 10, (0.0, 0.0, -1.0))
        v = ref.velocity_ned_m_s
        assert math.hypot(v[0] - prev[0], v[1] - prev[1]) <= c.max_accel_m_s2 * 0.1 + 1e-12
        assert abs(v[2] - prev[2]) <= c.max_accel_m_s2 * 0.1 + 1e-12
        prev = v
        north.append(ref.north_m)
        speeds.append(math.hypot(v[0], v[1]))
    assert speeds[0] == pytest.approx(0.015)  # 0.15 m/s² for 0.1 s, not the 0.5 m/s limit at once
    assert max(speeds) == pytest.approx(c.max_speed_m_s, abs=1e-9)
    assert speeds.index(max(speeds)) >= round(c.max_speed_m_s / c.max_accel_m_s2 / 0.1) - 1
    assert max(north) <= 6.0 + 1e-9 and north[-1] == pytest.approx(6.0, abs=1e-3)  # no overshoot
    assert all(b >= a - 1e-12 for a, b in itertools.pairwise(north))  # monotonic approach


def test_the_reference_waits_for_a_hull_that_lags() -> None:
    """``max_lead_m``: the horizontal speed limit falls from full at half the lead to 0 at the lead, so a hull
    that turns before it moves is not left behind a reference running on at 0.5 m/s; it goes on once the hull
    catches up. The vertical program does not wait."""
    c = GuidanceConfig()
    assert c.max_lead_m == 2.0
    g = Guidance(c)
    g.reset((0.0, 0.0, -1.0), 0)
    g.edit(targets([(8.0, 0.0, -2.0)]))
    lead = []
    for k in range(1, 601):  # the hull does not move for 60 s
        ref = g.step(k * S // 10, (0.0, 0.0, -1.0))
        lead.append(ref.north_m)
    assert max(lead) < c.max_lead_m  # it stopped short of the lead (decelerating at the accel limit)
    assert lead[-1] > 1.0 and abs(lead[-1] - lead[-2]) < 1e-6  # and waits there
    assert ref.altitude_m == pytest.approx(2.0, abs=1e-3)  # the climb went on
    for k in range(601, 1801):  # the hull follows 0.5 m behind: the reference runs on to the target
        ref = g.step(k * S // 10, (max(0.0, ref.north_m - 0.5), 0.0, -2.0))
    assert ref.north_m == pytest.approx(8.0, abs=1e-3)
    # a controller with a carrot of its own (the MPC) gets the reference that does not wait
    free = Guidance(c)
    free.reset((0.0, 0.0, -1.0), 0)
    free.edit(targets([(8.0, 0.0, -2.0)]))
    for k in range(1, 201):
        ref = free.step(k * S // 10, (0.0, 0.0, -1.0), wait=False)
    assert ref.north_m > 5.0


def test_arrival_after_dwell_then_next_then_station_keeping() -> None:
    g = Guidance(GuidanceConfig(arrival_radius_m=0.3, dwell_s=1.0))
    g.reset((0.0, 0.0, 0.0), 0)
    g.edit(targets([(0.0, 0.0, -2.0), (3.0, 0.0, -2.0)], yaws=[0.0, 1.0]))
    assert g.active_target is not None and g.active_target.position_ned_m == (0.0, 0.0, -2.0)
    assert [t.position_ned_m for t in g.queue] == [(3.0, 0.0, -2.0)]
    t = 0
    for _ in range(5):  # inside the radius for 0.5 s, then out: no arrival
        t += S // 10
        g.step(t, (0.0, 0.1, -1.9))
    g.step(t + S // 10, (0.0, 0.0, -1.0))
    assert not g.arrivals
    t += S // 10
    for _ in range(11):  # 1.0 s inside
        t += S // 10
        g.step(t, (0.0, 0.2, -2.0))
    assert len(g.arrivals) == 1
    a = g.arrivals[0]
    assert (a.done_ns - a.reached_ns) == S and a.error_m == pytest.approx(0.2)
    assert g.active_target is not None and g.active_target.position_ned_m == (3.0, 0.0, -2.0)
    assert g.step(t + S // 10, (0.0, 0.2, -2.0)).yaw_rad == 1.0
    for _ in range(12):
        t += S // 10
        g.step(t, (3.0, 0.0, -2.0))
    assert len(g.arrivals) == 2 and not g.queue
    # the last target stays active: station keeping
    assert g.active_target is not None and g.active_target.position_ned_m == (3.0, 0.0, -2.0)
    assert g.active_target.kind == "hold"


def test_queue_edits() -> None:
    g = Guidance()
    g.reset((0.0, 0.0, 0.0), 0)
    g.edit(targets([(1.0, 0.0, -1.0)]))
    g.edit(targets([(2.0, 0.0, -1.0), (3.0, 0.0, -1.0)], action="append"))
    assert g.active_target is not None and g.active_target.position_ned_m == (1.0, 0.0, -1.0)
    assert [t.position_ned_m for t in g.queue] == [(2.0, 0.0, -1.0), (3.0, 0.0, -1.0)]
    g.edit(targets([(5.0, 5.0, -1.0)]))
    assert g.active_target.position_ned_m == (5.0, 5.0, -1.0) and not g.queue
    ref = g.step(S, (0.0, 0.0, 0.0))
    g.edit(targets([], action="clear"))
    # clear: keep station where the reference is now (no jump)
    assert g.active_target is not None and g.active_target.kind == "hold"
    assert g.active_target.position_ned_m == pytest.approx((ref.north_m, ref.east_m, -ref.altitude_m))
    g.edit(targets([(1.0, 1.0, -1.0)], action="append"))  # append to a hold: flies it
    assert g.active_target.position_ned_m == (1.0, 1.0, -1.0)
    with pytest.raises(ValueError, match="not finite"):
        g.edit(targets([(NAN, 0.0, -1.0)]))
    with pytest.raises(ValueError, match="2 points but 1 headings"):
        g.edit(targets([(0.0, 0.0, -1.0), (1.0, 0.0, -1.0)], yaws=[0.0]))
    with pytest.raises(ValueError, match="unknown targets action"):
        g.edit(targets([], action="shuffle"))
    assert g.active_target.position_ned_m == (1.0, 1.0, -1.0)  # unchanged by refused edits
    with pytest.raises(ValueError, match="max_targets"):
        Guidance(GuidanceConfig(max_targets=2)).edit(targets([(0.0, 0.0, -1.0)] * 3))


def test_land_descends_to_height_above_the_ground_then_landed() -> None:
    g = Guidance(GuidanceConfig(dwell_s=0.5, land_height_m=0.2, ground_down_m=-0.5))
    g.reset((1.0, 1.0, -1.5), 0)  # armed in the air (after a failsafe): not the ground
    g.edit(targets([(1.0, 1.0, -2.0)]))
    t = 0
    for _ in range(50):
        t += S // 10
        g.step(t, (1.0, 1.0, -2.0))
    g.land(t)
    assert g.active_target is not None and g.active_target.kind == "land"
    assert g.active_target.position_ned_m[2] == pytest.approx(-0.7)
    assert not g.queue and not g.landed
    for _ in range(10):
        t += S // 10
        g.step(t, (1.0, 1.0, -0.75))
    assert g.landed and g.arrivals[-1].target.kind == "land"


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="tau_horizontal_s"):
        Guidance(GuidanceConfig(tau_horizontal_s=0.0))
    with pytest.raises(ValueError, match="max_speed_m_s"):
        Guidance(GuidanceConfig(max_speed_m_s=-1.0))
    with pytest.raises(ValueError, match="land_height_m"):
        Guidance(GuidanceConfig(land_height_m=-0.1))
