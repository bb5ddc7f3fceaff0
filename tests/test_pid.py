"""PID controller: closed loop on the nonlinear model, anti-windup, derivative kick, bumpless reset."""

from __future__ import annotations

import dataclasses
import math
import tomllib

import numpy as np
import pytest

from blimp.config import ConfigError, load
from blimp.linearize import hover_trim, trim
from blimp.model import AirshipModel
from blimp.params import THESIS_BLIMP
from blimp.wire import Reference, StateEstimate
from controllers.base import ControlResult, estimate_from_state, position_reference, speed_reference
from controllers.pid import LoopGains, PidConfig, PidController, SteeringConfig
from studies.pso import SCENARIOS, Scenario, pid_config_toml, simulate_controller, step_metrics

LIMIT = 5.0 + 1e-12


@pytest.fixture(scope="module")
def model() -> AirshipModel:
    return AirshipModel()


@pytest.fixture(scope="module")
def hover(model: AirshipModel):
    return hover_trim(model, altitude_m=1.0)


def test_feed_forward_is_the_hover_trim_force(hover) -> None:
    # at the trim state with the reference on it, every loop term is zero: the output is the trim force
    res = PidController().step(estimate_from_state(hover.x), position_reference(0.0, 0.0, 1.0), 0.1)
    assert res.ok
    np.testing.assert_allclose(res.force_body_n, hover.u, atol=1e-9)
    assert np.linalg.norm(res.force_body_n) == pytest.approx(THESIS_BLIMP.net_weight_n, rel=1e-9)


@pytest.mark.parametrize("mode", ["speed", "position"])
def test_climbs_to_and_holds_hover_at_1_m(mode: str) -> None:
    sc = Scenario("climb", mode=mode, duration_s=60.0, start_altitude_m=0.5, steps=((0.0, 0.0, 0.0, 1.0),))
    run = simulate_controller(PidController(), sc)
    tail = run.t_s >= 45.0
    alt_err = np.abs(-run.x[tail, 8] - 1.0)
    assert alt_err.max() < 0.02  # steady-state altitude error under 2 cm against the 1.85 N net weight
    assert np.abs(run.force_cmd_body_n).max() <= LIMIT


def test_forward_flight_at_1_m_s_speed_error_below_1_percent() -> None:
    sc = SCENARIOS["forward_1m_s"]  # starts with a 0.1 rad heading error: the yaw-unstable hull must be steered
    run = simulate_controller(PidController(), sc)
    tail = run.t_s >= 50.0
    assert np.abs(run.x[tail, 0] - 1.0).max() < 0.01
    assert np.abs(run.x[tail, 7]).max() < 0.1  # east held
    assert np.abs(-run.x[tail, 8] - 1.0).max() < 0.02
    assert np.abs(run.force_cmd_body_n).max() <= LIMIT


def test_y_step_of_2_m_settles_without_overshoot_within_force_limits() -> None:
    sc = SCENARIOS["y_step_2m"]
    run = simulate_controller(PidController(), sc)
    m = step_metrics(run.t_s, run.x[:, 7], 5.0, 0.0, 2.0, band=0.02)
    assert m.overshoot_fraction < 0.05
    assert m.settling_time_s < 20.0  # measured 14.7 s with the tuned defaults
    assert m.steady_state_error < 0.01
    assert np.abs(run.force_cmd_body_n).max() <= LIMIT
    assert np.abs(run.force_cmd_body_n[:, 1]).max() == pytest.approx(5.0)  # the tail force does saturate


def test_anti_windup_prevents_overshoot_after_long_saturation() -> None:
    sc = Scenario("climb_5m", duration_s=60.0, steps=((0.0, 0.0, 0.0, 1.0), (2.0, 0.0, 0.0, 6.0)))
    no_aw = dataclasses.replace(PidConfig(), conditional_integration=False, tracking_time_s=math.inf,
                                integrator_limit_n=1e3)
    runs = {name: simulate_controller(PidController(cfg), sc) for name, cfg in (("aw", PidConfig()), ("none", no_aw))}
    metrics = {name: step_metrics(r.t_s, -r.x[:, 8], 2.0, 1.0, 6.0) for name, r in runs.items()}
    saturated_s = 0.1 * np.sum(np.abs(runs["aw"].force_cmd_body_n).max(axis=1) >= 5.0 - 1e-9)
    assert saturated_s >= 2.0
    assert metrics["aw"].overshoot_fraction < 0.02
    assert metrics["none"].overshoot_fraction > 0.05  # the same loop without anti-windup overshoots


def test_no_derivative_kick_on_a_setpoint_step(hover) -> None:
    est = estimate_from_state(hover.x)
    pid = PidController()
    before = pid.step(est, position_reference(0.0, 0.0, 1.0), 0.1)
    after = pid.step(est, position_reference(0.0, 0.2, 1.0), 0.1)  # same measurement, east set-point +0.2 m
    for loop in ("lateral", "along", "altitude", "heading"):
        assert after.diagnostics[loop]["d"] == before.diagnostics[loop]["d"]
    # the output moves by the proportional term only (the integrator had zero error before the step)
    kp = PidConfig().lateral.kp
    assert after.force_body_n[1] - before.force_body_n[1] == pytest.approx(kp * 0.2, abs=1e-9)
    assert after.diagnostics["lateral"]["p"] == pytest.approx(kp * 0.2, abs=1e-12)


def _perturbed_states(x0: np.ndarray, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        x = x0.copy()
        x[0:3] += rng.normal(0, 0.2, 3)
        x[3:6] += rng.normal(0, 0.05, 3)
        x[6:9] += rng.normal(0, 1.0, 3)
        x[9:12] += rng.normal(0, 0.1, 3)
        out.append(x)
    return out


@pytest.mark.parametrize("u_ref", [0.0, 0.35, 1.0])
def test_bumpless_reset_first_output_equals_given_force(hover, u_ref: float) -> None:
    rng = np.random.default_rng(7)
    refs = [speed_reference(u_ref, 0.5, 1.2), position_reference(1.0, -2.0, 1.5),
            position_reference(6.0, 4.0, 1.0), position_reference(0.5, 0.5, 1.0, yaw_rad=0.7)]
    wind = [None, np.array([-2.0, 1.0, 0.0])]
    for x in _perturbed_states(hover.x, 4, seed=int(10 * u_ref)):
        for ref in refs:
            for w in wind:
                est = estimate_from_state(x, wind_ned_m_s=w)
                f = rng.uniform(-4.5, 4.5, 3)
                pid = PidController()
                pid.step(est, ref, 0.1)  # some history to forget
                pid.reset(f)
                res = pid.step(est, ref, 0.1)
                assert res.ok
                np.testing.assert_allclose(res.force_body_n, f, atol=1e-9, rtol=0)


def test_bumpless_reset_rejects_forces_beyond_the_limit() -> None:
    with pytest.raises(ValueError, match="limit"):
        PidController().reset(np.array([0.0, 6.0, 0.0]))


def test_invalid_inputs_give_ok_false_and_no_force(hover) -> None:
    pid = PidController()
    good = estimate_from_state(hover.x)
    ref = position_reference(0.0, 0.0, 1.0)
    nan_pos = dataclasses.replace(good, position_ned_m=(math.nan, 0.0, -1.0))
    unhealthy = dataclasses.replace(good, healthy=False)
    bad_ref = position_reference(math.nan, 0.0, 1.0)
    odd_mode = dataclasses.replace(ref, mode="orbit")
    cases: list[tuple[StateEstimate, Reference, float]] = [
        (nan_pos, ref, 0.1), (unhealthy, ref, 0.1), (good, bad_ref, 0.1), (good, odd_mode, 0.1), (good, ref, 0.0)]
    for est, r, dt in cases:
        res = pid.step(est, r, dt)
        assert not res.ok
        np.testing.assert_array_equal(res.force_body_n, np.zeros(3))
    # an invalid step leaves no trace: the next good step is the same as from a fresh controller
    fresh = PidController().step(good, ref, 0.1).force_body_n
    np.testing.assert_array_equal(pid.step(good, ref, 0.1).force_body_n, fresh)


def test_diagnostics_report_per_loop_terms_and_integrators(hover) -> None:
    pid = PidController()
    x = hover.x.copy()
    x[7] = -0.5
    res = pid.step(estimate_from_state(x), position_reference(0.0, 0.0, 1.0), 0.1)
    res = pid.step(estimate_from_state(x), position_reference(0.0, 0.0, 1.0), 0.1)
    lat = res.diagnostics["lateral"]
    assert set(lat) == {"error", "p", "i", "d", "integrator"}
    assert lat["error"] == pytest.approx(0.5)
    assert lat["p"] == pytest.approx(PidConfig().lateral.kp * 0.5)
    assert lat["integrator"] == pytest.approx(2 * 0.1 * PidConfig().lateral.ki * 0.5)
    assert res.diagnostics["heading_mode"] == "hold"


def test_heading_management_modes(model: AirshipModel) -> None:
    h = hover_trim(model)
    est = estimate_from_state(h.x)
    far = PidController().step(est, position_reference(0.0, 10.0, 1.0), 0.1).diagnostics
    assert far["heading_mode"] == "target" and far["yaw_setpoint_rad"] == pytest.approx(math.pi / 2)
    windy = PidController().step(estimate_from_state(h.x, wind_ned_m_s=np.array([0.0, -3.0, 0.0])),
                                 position_reference(0.0, 0.0, 1.0), 0.1).diagnostics
    # wind from the east: the tail into it by default (nose west), the nose into it on request
    assert windy["heading_mode"] == "wind" and windy["yaw_setpoint_rad"] == pytest.approx(-math.pi / 2)
    nose_first = dataclasses.replace(PidConfig(), steering=dataclasses.replace(SteeringConfig(), tail_into_wind=False))
    windy = PidController(nose_first).step(estimate_from_state(h.x, wind_ned_m_s=np.array([0.0, -3.0, 0.0])),
                                           position_reference(0.0, 0.0, 1.0), 0.1).diagnostics
    assert windy["yaw_setpoint_rad"] == pytest.approx(math.pi / 2)
    moving = PidController().step(est, Reference(0, "position", math.nan, 0.0, 1.0, 1.0, math.nan, (1.0, 0.0, 0.0)),
                                  0.1).diagnostics
    assert moving["heading_mode"] == "track"  # along the reference's velocity, turned toward the path
    assert moving["yaw_setpoint_rad"] == pytest.approx(math.atan(1.0 / SteeringConfig().lookahead_m))
    ref_yaw = PidController().step(est, position_reference(0.0, 0.0, 1.0, yaw_rad=1.0), 0.1).diagnostics
    assert ref_yaw["heading_mode"] == "reference" and ref_yaw["yaw_setpoint_rad"] == pytest.approx(1.0)
    t = trim(model, {"u_m_s": 1.0, "east_m": 0.0, "altitude_m": 1.0})
    cruise = PidController().step(estimate_from_state(t.x), speed_reference(1.0, 2.0, 1.0), 0.1).diagnostics
    assert cruise["heading_mode"] == "track" and cruise["cruise_blend"] == 1.0
    assert cruise["yaw_setpoint_rad"] == pytest.approx(math.atan(2.0 / SteeringConfig().lookahead_m))


def test_config_validation_and_toml_round_trip() -> None:
    with pytest.raises(ValueError, match=r"lateral\.kp"):
        dataclasses.replace(PidConfig(), lateral=LoopGains(kp=-1.0)).validate()
    with pytest.raises(ConfigError, match="near_radius_m"):
        load(PidConfig, {"steering": {"near_radius_m": 5.0, "far_radius_m": 2.0}})
    with pytest.raises(ConfigError, match="unknown key"):
        load(PidConfig, {"lateral": {"kp": 1.0, "kq": 2.0}})
    cfg = dataclasses.replace(PidConfig(), lateral=LoopGains(1.25, 0.5, 3.0), tracking_time_s=math.inf)
    assert load(PidConfig, tomllib.loads(pid_config_toml(cfg, ["header"]))) == cfg


@pytest.mark.parametrize("name", ["y_step_0_5m", "y_step_1m"])
def test_smaller_y_steps_do_not_overshoot_either(name: str) -> None:
    sc = SCENARIOS[name]
    run = simulate_controller(PidController(), sc)
    to = sc.steps[1][2]
    m = step_metrics(run.t_s, run.x[:, 7], 5.0, 0.0, to)
    assert m.overshoot_fraction < 0.05 and m.settling_time_s < 25.0  # measured 2.4 % / 13.9 s, 0 % / 22.1 s


def test_holds_station_tail_into_a_1_5_m_s_wind_after_a_step() -> None:
    # measured: within 0.20 m of the target after 40 s (RMS 0.11 m), altitude within 0.25 m (a slow
    # oscillation: the in-wind gains trade precision for not losing the vehicle in side winds)
    results: list[ControlResult] = []
    run = simulate_controller(PidController(), SCENARIOS["wind_1_5m_s_step"], results=results)
    tail = run.t_s >= 40.0
    assert np.hypot(run.x[tail, 6] - 1.0, run.x[tail, 7] - 1.0).max() < 0.3
    assert np.abs(-run.x[tail, 8] - 1.5).max() < 0.3
    assert run.x[-1, 11] == pytest.approx(-math.pi / 2, abs=0.05)  # the wind blows from the east: tail east
    assert {r.diagnostics["heading_mode"] for r in results} == {"wind"}


@pytest.mark.parametrize("name", ["wind_side_2m_s", "wind_tail_2m_s", "wind_head_2m_s"])
def test_turns_into_a_2_m_s_wind_ramped_up_from_a_hover_and_holds_station(name: str) -> None:
    # the first-pass gains lost the vehicle from the side and from behind. Measured (side / tail / head):
    # within 0.36 / 0.23 / 0.53 m after 50 s, 0.05 / 0.23 / 0.22 m at 60 s, the tail into the wind. With a
    # full turn into any wind above 0.2 m/s (before pid.WIND_FULL_FACTOR) it was 0.30 / 0.24 / 0.33 m
    # after 40 s, but a spurious still-air wind estimate then spun the hull in the station loop. With the
    # heading error bounded at 30° (the turn at a bounded rate): 0.39 / 0.23 / 0.32 m after 50 s, 0.05 / 0.23 /
    # 0.31 m at 60 s (the half turn for the head wind is slower).
    sc = SCENARIOS[name]
    run = simulate_controller(PidController(), sc)
    tail = run.t_s >= 50.0
    assert np.hypot(run.x[tail, 6], run.x[tail, 7]).max() < 0.6
    assert np.hypot(run.x[-1, 6], run.x[-1, 7]) < 0.35
    tail_yaw = math.atan2(sc.wind_ned_m_s[1], sc.wind_ned_m_s[0])  # the nose points downwind
    assert abs(math.remainder(run.x[-1, 11] - tail_yaw, 2 * math.pi)) < 0.1
    assert np.abs(run.force_cmd_body_n).max() <= 5.0 + 1e-12


@pytest.mark.parametrize("name,max_rms_m,max_final_m", [("forward", 0.1, 0.1), ("track", 0.3, 0.2),
                                                          ("targets3d", 2.0, 0.6)])
def test_flies_the_harness_scenarios_with_the_vicon_estimate(name: str, max_rms_m: float, max_final_m: float) -> None:
    # flown by the ground station, seed 1: see docs/controllers.md for the figures (RMS / final)
    from studies.harness import ScenarioResult, metrics, run_named

    r = run_named(name, "pid")
    assert isinstance(r, ScenarioResult)
    m = metrics(r)
    assert m["controller_failures"] == 0
    assert m["position_error_m"]["rms"] < max_rms_m and m["position_error_m"]["final"] < max_final_m
    assert max(m["forces"]["peak_command_n"]) <= 5.0 + 1e-12
    if name == "forward":
        assert m["outputs"]["u_m_s"]["steady_state_error_percent"] < 1.0  # measured 0.38 %
