"""The preflight check (gcs.preflight): each item's pass/fail on real numbers; the supervisor refusing to arm
on a failed item and arming after the operator's override (logged); the station's report and round trip."""

from __future__ import annotations

import logging
import math
from dataclasses import replace
from typing import Any

import pytest
from test_station import Flight

from blimp import wire
from blimp.geofence import GeofenceConfig
from blimp.wire import GpsFix, OperatorCommand, PreflightReport, StateEstimate, VehicleCommand, VehicleStatus
from gcs.preflight import PreflightConfig, PreflightInputs, PreflightItem, evaluate, report
from gcs.supervisor import Inputs, Supervisor, SupervisorConfig

CFG = PreflightConfig()
S = 1_000_000_000


def status(**kw: Any) -> VehicleStatus:
    base = VehicleStatus(0, True, 0.4, False, 3, False, 12.4, 96.0, "", 0, 0, True)
    return replace(base, **kw)


def estimate(**kw: Any) -> StateEstimate:
    base = StateEstimate(0, (0.5, -0.2, 0.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.3, 0.4, 0.0), (0.001,) * 3, True,
                         "vicon")
    return replace(base, **kw)


FIX = GpsFix(0, 0, 3, 47.4, 8.5, 488.0, (0.0,) * 3, 1.8, 3.0, 10)


def good(**kw: Any) -> PreflightInputs:
    """Inputs on which every item passes (the emulator's figures: 12.4 V 96 %, eph 1.8 m, 10 satellites)."""
    base = PreflightInputs(status=status(), status_age_s=0.2, estimate=estimate(), estimate_age_s=0.01,
                           estimator_source="vicon", marker_names=("front", "left", "right"),
                           marker_seen_age_s=(0.01, 0.01, 0.3), gps=FIX, gps_age_s=0.1, wind_m_s=0.5,
                           wind_limit_m_s=0.9 * 2.2, controller="pid", review="pass")
    return replace(base, **kw)


def items(inp: PreflightInputs, cfg: PreflightConfig = CFG) -> dict[str, PreflightItem]:
    return {it.name: it for it in evaluate(inp, cfg)}


def test_every_item_passes_on_good_inputs_and_in_wire_order() -> None:
    got = evaluate(good(), replace(CFG, require_signing=True, require_battery=True, min_battery_v=11.1))
    assert [it.name for it in got] == list(wire.PreflightCheck)
    assert {it.name: it.result for it in got} == dict.fromkeys(wire.PreflightCheck, "pass")
    it = items(good())
    assert it["battery"].measured == "12.40 V, 96 %" and it["position_fix"].measured == "3 of 3"
    assert it["geofence"].measured.endswith("(1.00 m inside)")  # down 0.0 of [-10, 1]
    assert "before the first arm" in it["command_path"].reason and it["command_path"].measured == "heard 0.60 s ago"


FAILS = [
    ("link", dict(status=None), "no vehicle status"),
    ("link", dict(status_age_s=2.5), "2.50 s old (> 2 s)"),
    ("link", dict(status=status(link_ok=False, heartbeat_age_s=1.7)), "link down (heartbeat 1.70 s old)"),
    ("estimator", dict(estimate_age_s=0.45), "estimate stale (0.45 s > 0.3 s)"),
    ("estimator", dict(estimate=estimate(healthy=False)), "unhealthy"),
    ("estimator", dict(estimate=None, estimate_age_s=math.nan), "no state estimate"),
    ("position_fix", dict(marker_seen_age_s=(0.01, 1.4, 0.01)), "2 of 3 markers seen in the last 1 s; missing: left"),
    ("position_fix", dict(marker_seen_age_s=(math.nan,) * 3), "0 of 3"),
    ("position_fix", dict(estimator_source="gps_imu", gps=replace(FIX, fix_type=2)), "fix type 2 < 3"),
    ("position_fix", dict(estimator_source="gps_imu", gps=replace(FIX, eph_m=4.2)), "eph 4.2 m > 3 m"),
    ("position_fix", dict(estimator_source="gps_imu", gps=replace(FIX, satellites=5)), "5 satellites < 6"),
    ("position_fix", dict(estimator_source="gps_imu", gps_age_s=1.6), "last fix 1.60 s old > 1 s"),
    ("position_fix", dict(estimator_source="gps_imu", gps=None), "no GPS fix"),
    ("battery", dict(status=status(battery_remaining_pct=32.0)), "battery low: 32 % < 40 %"),
    ("geofence", dict(estimate=estimate(position_ned_m=(21.5, 0.0, 0.0))), "1.50 m outside the geofence"),
    ("geofence", dict(estimate=estimate(position_ned_m=(0.0, 0.0, 1.2))), "0.20 m outside"),
    ("wind", dict(wind_m_s=2.05), "wind 2.05 m/s at or beyond the envelope (1.98 m/s)"),
    ("controller_review", dict(review="fail: unstable at 2 m/s"), "pid: design review fail: unstable at 2 m/s"),
    ("command_path", dict(status=status(heartbeat_age_s=1.9), status_age_s=0.3),
     "vehicle last heard 2.20 s ago (heartbeat 1.90 s in a report 0.30 s old) > 2 s"),
    ("command_path", dict(arm_round_trip_s=0.62), "last arm round trip 620 ms > 500 ms"),
]


@pytest.mark.parametrize(("name", "change", "why"), FAILS, ids=[f"{n}-{i}" for i, (n, _, _) in enumerate(FAILS)])
def test_each_item_fails_on_its_numbers(name: str, change: dict[str, Any], why: str) -> None:
    it = items(good(**change))
    assert it[name].result == "fail", it[name]
    assert why in it[name].reason, it[name].reason
    others = {k for k, v in it.items() if k != name and v.result == "fail"}
    # a missing or old report also fails the command path, a missing estimate the geofence; nothing else fails
    expected = {"command_path"} if change.get("status", 1) is None or "status_age_s" in change else (
        {"geofence"} if change.get("estimate", 1) is None else set())
    assert others == expected - {name}, others


def test_limits_at_the_boundary_and_the_skips() -> None:
    assert items(good(status=status(battery_remaining_pct=40.0)))["battery"].result == "pass"
    assert items(good(estimate_age_s=0.3))["estimator"].result == "pass"
    assert items(good(marker_seen_age_s=(0.01, 1.0, 0.01)))["position_fix"].result == "pass"
    assert items(good(marker_seen_age_s=(0.01, 1.4, 0.01)), replace(CFG, min_markers=2))["position_fix"].result \
        == "pass"
    assert items(good(wind_m_s=1.97))["wind"].result == "pass"
    v = items(good(status=status(battery_voltage_v=10.9)), replace(CFG, min_battery_v=11.1))["battery"]
    assert v.result == "fail" and "10.90 V < 11.1 V" in v.reason
    unsigned = good(status=status(signing=False))
    assert items(unsigned)["signing"].result == "skip"
    assert items(unsigned, replace(CFG, require_signing=True))["signing"].result == "fail"
    no_batt = good(status=status(battery_voltage_v=math.nan, battery_remaining_pct=math.nan))
    assert items(no_batt)["battery"].result == "skip"
    assert items(no_batt, replace(CFG, require_battery=True))["battery"].result == "fail"
    assert items(good(estimator_source="truth"))["position_fix"].result == "skip"
    assert items(good(wind_m_s=math.nan))["wind"].result == "skip"
    assert items(good(review="warn"))["controller_review"].result == "pass"
    rt = items(good(arm_round_trip_s=0.12))["command_path"]
    assert rt.result == "pass" and rt.measured == "heard 0.60 s ago, arm round trip 120 ms"
    with pytest.raises(ValueError, match=r"preflight\.min_battery_pct must be in"):
        replace(CFG, min_battery_pct=140.0).validate()


def test_report_says_which_fail_and_which_are_overridden() -> None:
    its = evaluate(good(status=status(battery_remaining_pct=30.0), wind_m_s=2.5), CFG)
    r = report(5, its, {})
    assert not r.armable and r.summary == "failed: battery, wind" and r.results[4] == "fail"
    r = report(5, its, {"battery": "ann"})
    assert not r.armable and r.summary == "failed: wind (overridden: battery)" and r.overridden_by[4] == "ann"
    r = report(5, its, {"battery": "ann", "wind": "ann"})
    assert r.armable and r.summary == "failed, overridden: battery, wind"
    assert wire.decode(wire.encode(r)) == r
    assert r.overridable == (False, True, False, True, True, False, True, False, True)


# ------------------------------------------------------------------------------------------------
# the supervisor


def _armable_supervisor() -> Supervisor:
    sup = Supervisor(SupervisorConfig())
    sup.update(Inputs(0, 0.01, True, True, False, True, (0.0, 0.0, 0.0)))
    sup.command(OperatorCommand(0, "ann", "take_lock", ""), 0)
    return sup


def test_supervisor_refuses_overrides_it_must_not_take_and_lets_them_lapse() -> None:
    sup = _armable_supervisor()
    sup.set_preflight(evaluate(good(status=status(battery_remaining_pct=30.0)), CFG))
    reply = sup.command(OperatorCommand(1, "ann", "arm", ""), 1)
    assert not reply.accepted and reply.reason == ("arm refused: preflight failed: battery: battery low: 30 % < 40 % "
                                                   "(override: battery)")
    for arg, why in (("link", "link cannot be overridden"), ("nonsense", "no preflight item 'nonsense'"),
                     ("wind", "wind does not fail")):
        r = sup.command(OperatorCommand(2, "ann", "override", arg), 2)
        assert not r.accepted and why in r.reason, r.reason
    assert not sup.command(OperatorCommand(2, "bob", "override", "battery"), 2).accepted  # not the lock holder
    sup.set_preflight(evaluate(good(estimate=estimate(position_ned_m=(25.0, 0.0, 0.0))), CFG))
    r = sup.command(OperatorCommand(2, "ann", "override", "geofence"), 2)
    assert not r.accepted and "geofence cannot be overridden" in r.reason
    sup.set_preflight(evaluate(good(status=status(battery_remaining_pct=30.0)), CFG))
    assert sup.command(OperatorCommand(3 * S, "ann", "override", "battery"), 3 * S).accepted
    late = 3 * S + round(120.5 * S)  # override_valid_s = 120
    sup.update(Inputs(late, 0.01, True, True, False, True, (0.0, 0.0, 0.0)))
    assert "preflight failed: battery" in sup.command(OperatorCommand(late, "ann", "arm", ""), late).reason
    assert sup.command(OperatorCommand(late, "ann", "override", "battery"), late).accepted
    assert sup.command(OperatorCommand(late + S, "ann", "arm", ""), late + S).accepted
    assert sup.overrides == {} and [o.item for o in sup.used_overrides] == ["battery"]  # used up by this arm


# ------------------------------------------------------------------------------------------------
# the station


def test_station_refuses_to_arm_on_a_failed_item_and_arms_after_the_logged_override(
        caplog: pytest.LogCaptureFixture) -> None:
    # the test's vehicle reports no battery: with require_battery the item fails
    sup = SupervisorConfig(preflight=PreflightConfig(require_battery=True))
    f = Flight(("pid",), supervisor=sup)
    f.run(1.0)
    first = f.of(PreflightReport)
    assert first and first[0].names == tuple(wire.PreflightCheck)
    f.command("take_lock")
    out = f.command("arm")
    assert not f.of(VehicleCommand) and f.st.supervisor.state == "disarmed"
    assert f.status().reason == ("arm refused: preflight failed: battery: the vehicle reports no battery "
                                 "(override: battery)")
    pf = [m for t, m in out if t == PreflightReport.TOPIC][-1]
    by = dict(zip(pf.names, pf.results, strict=True))
    assert by["battery"] == "fail" and not pf.armable and pf.summary == "failed: battery"
    assert [k for k, v in by.items() if v == "fail"] == ["battery"]  # the rest passes on the emulated plant
    with caplog.at_level(logging.WARNING, logger="gcs.station"):
        out = f.command("override", "battery")
    pf = [m for t, m in out if t == PreflightReport.TOPIC][-1]
    assert pf.armable and pf.overridden_by[list(pf.names).index("battery")] == "op"
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any(m.startswith("preflight override of battery by op for the next arm: the vehicle reports no battery")
               for m in warned), warned
    assert any("preflight override of battery by op" in t for _, t in f.st.events)
    with caplog.at_level(logging.WARNING, logger="gcs.station"):
        f.command("arm")
    assert [(c.action, c.reason) for c in f.of(VehicleCommand)] == [
        ("arm", "arm by op, preflight overridden: battery by op")]
    assert any("arming with the preflight item battery overridden by op" in r.getMessage() for r in caplog.records)
    f.run(0.3)
    assert f.st.supervisor.state == "armed" and f.st.supervisor.overrides == {}
    # the arm's round trip: the test's vehicle arms at once and reports it with the next period's status
    assert f.st.arm_round_trip_s == pytest.approx(0.1)
    cp = {it.name: it for it in f.st.preflight(f.now())}["command_path"]
    assert cp.result == "pass" and "arm round trip 100 ms" in cp.measured
    assert f.of(PreflightReport)[-1].overridden_by == ("",) * len(wire.PreflightCheck)  # used up


def test_station_preflight_sees_a_marker_gone(monkeypatch: pytest.MonkeyPatch) -> None:
    f = Flight(("pid",), supervisor=SupervisorConfig(geofence=GeofenceConfig()))
    f.run(1.0)
    assert all(it.result in ("pass", "skip") for it in f.st.preflight(f.now()))
    # VICON loses "left" (a marker knocked off): after the 1 s window the item fails, naming it
    orig = f.st.on_sensor

    def without_left(m: Any, rx: int, replay: bool = False) -> None:
        if isinstance(m, wire.ViconMarkers):
            m = replace(m, positions_ned_m=tuple((math.nan,) * 3 if n == "left" else p
                                                 for n, p in zip(m.marker_names, m.positions_ned_m, strict=True)))
        orig(m, rx, replay)

    monkeypatch.setattr(f.st, "on_sensor", without_left)
    f.run(0.5)
    assert {it.name: it for it in f.st.preflight(f.now())}["position_fix"].result == "pass"  # inside the window
    f.run(0.8)
    it = {it.name: it for it in f.st.preflight(f.now())}["position_fix"]
    assert it.result == "fail" and it.reason == "2 of 3 markers seen in the last 1 s; missing: left"
    assert f.of(PreflightReport)[-1].results[3] == "fail"  # published on the change
