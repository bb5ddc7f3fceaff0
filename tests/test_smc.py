"""Sliding-mode controller: surfaces converge, the boundary layer removes chattering, it holds in wind."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from blimp.linearize import hover_trim, trim
from blimp.model import AirshipModel
from blimp.params import THESIS_BLIMP
from controllers.base import ControlResult, estimate_from_state, position_reference, speed_reference
from controllers.smc import SmcConfig, SmcController
from studies.pso import SCENARIOS, Plant, Scenario, simulate_controller, step_metrics

LIMIT = 5.0 + 1e-12
# station keeping in a steady 3 m/s wind from the east, starting at the trim that holds the origin,
# then a 1 m step north-east and 0.5 m up
WIND_STEP = Scenario("wind_3m_s_step", wind_ned_m_s=(0.0, -3.0, 0.0), start_in_wind_trim=True,
                     steps=((0.0, 0.0, 0.0, 1.0), (5.0, 1.0, 1.0, 1.5)))


@pytest.fixture(scope="module")
def model() -> AirshipModel:
    return AirshipModel()


def _sign_changes(force: np.ndarray) -> np.ndarray:
    """Reversals of the force's direction of change, per axis (a chattering count)."""
    return (np.diff(np.sign(np.diff(force, axis=0)), axis=0) != 0).sum(axis=0)


def test_thesis_presets() -> None:
    t = SmcConfig.thesis()
    assert (t.surface, t.c_speed, t.lambda_position_1_s, t.zeta_speed_1_s, t.zeta_position_1_s) == \
        ("thesis", 0.6, 0.15, 8.0, 150.0)
    assert SmcConfig.thesis_wind().c_speed == 4.0
    with pytest.raises(ValueError, match="surface"):
        SmcConfig(surface="terminal").validate()


@pytest.mark.parametrize("config", [SmcConfig.thesis(), SmcConfig()], ids=["thesis", "lqr"])
def test_equivalent_control_is_the_trim_force_at_the_trim(model: AirshipModel, config: SmcConfig) -> None:
    h = hover_trim(model, altitude_m=1.0)
    res = SmcController(config).step(estimate_from_state(h.x), position_reference(0.0, 0.0, 1.0), 0.1)
    assert res.ok
    np.testing.assert_allclose(res.diagnostics["surfaces"], 0.0, atol=1e-9)
    np.testing.assert_allclose(res.diagnostics["equivalent_force_body_n"], h.u, atol=1e-8)
    np.testing.assert_allclose(res.force_body_n, h.u, atol=1e-8)


def test_lqr_surface_converges_and_holds_station_in_3_m_s_wind() -> None:
    results: list[ControlResult] = []
    run = simulate_controller(SmcController(), WIND_STEP, results=results)
    s = np.abs(np.array([r.diagnostics["surfaces"] for r in results]))
    after = run.t_s[:-1] >= 5.0
    assert s[after].max() > 0.5
    assert s[-100:].max() < 1e-3 * s[after].max()  # |s| shrinks by more than 1000×
    tail = run.t_s >= 40.0
    err = np.hypot(run.x[tail, 6] - 1.0, run.x[tail, 7] - 1.0)
    assert np.sqrt(np.mean(err**2)) < 0.05
    assert np.abs(-run.x[tail, 8] - 1.5).max() < 0.03  # the altitude integral settles slowly: 3.6 mm at 60 s
    assert abs(-run.x[-1, 8] - 1.5) < 0.01
    assert run.x[-1, 11] == pytest.approx(math.pi / 2, abs=0.05)  # nose into the wind (east)
    assert np.abs(run.force_cmd_body_n).max() <= LIMIT
    assert {r.diagnostics["heading_mode"] for r in results} == {"wind"}


def test_boundary_layer_reduces_chattering() -> None:
    counts = {}
    for layer in (0.0, 0.05):
        cfg = dataclasses.replace(SmcConfig(), boundary_layer_lqr=layer)
        run = simulate_controller(SmcController(cfg), WIND_STEP)
        counts[layer] = _sign_changes(run.force_cmd_body_n[-300:])  # the last 30 s, on the surface
    assert counts[0.0].min() > 80  # K·sign(s) reverses the force on most periods
    assert counts[0.05].sum() * 5 < counts[0.0].sum()


def test_thesis_surfaces_boundary_layer_reduces_chattering() -> None:
    sc = Scenario("y_half_m", steps=((0.0, 0.0, 0.0, 1.0), (5.0, 0.0, 0.5, 1.0)))
    hard = dataclasses.replace(SmcConfig.thesis(), boundary_layer_position=0.0, boundary_layer_heading=0.0,
                               boundary_layer_speed=0.0)
    res_soft: list[ControlResult] = []
    soft = simulate_controller(SmcController(SmcConfig.thesis()), sc, results=res_soft)
    sharp = simulate_controller(SmcController(hard), sc)
    assert _sign_changes(soft.force_cmd_body_n[-300:]).sum() * 3 < _sign_changes(sharp.force_cmd_body_n[-300:]).sum()
    s = np.abs(np.array([r.diagnostics["surfaces"] for r in res_soft]))
    assert s[-100:, 1].max() < 0.01 * s[:, 1].max()  # the lateral surface converges
    assert soft.x[-1, 7] == pytest.approx(0.5, abs=0.01)


def test_thesis_surfaces_fly_forward_at_1_m_s() -> None:
    run = simulate_controller(SmcController(SmcConfig.thesis()), SCENARIOS["forward_1m_s"])
    tail = run.t_s >= 50.0
    assert np.abs(run.x[tail, 0] - 1.0).max() < 0.01
    assert np.abs(run.x[tail, 7]).max() < 0.1
    assert np.abs(run.force_cmd_body_n).max() <= LIMIT


def test_lqr_surface_y_step_and_forward_flight() -> None:
    run = simulate_controller(SmcController(), SCENARIOS["y_step_2m"])
    m = step_metrics(run.t_s, run.x[:, 7], 5.0, 0.0, 2.0)
    assert m.overshoot_fraction < 0.05 and m.settling_time_s < 30.0
    fwd = simulate_controller(SmcController(), SCENARIOS["forward_1m_s"])
    assert np.abs(fwd.x[fwd.t_s >= 50.0, 0] - 1.0).max() < 0.01


def test_bumpless_reset(model: AirshipModel) -> None:
    t = trim(model, {"u_m_s": 1.0, "east_m": 0.0, "altitude_m": 1.0})
    x = t.x.copy()
    x[7] += 0.3
    est = estimate_from_state(x)
    for config in (SmcConfig(), SmcConfig.thesis()):
        for ref in (speed_reference(1.0, 0.0, 1.0), position_reference(3.0, 1.0, 1.2)):
            c = SmcController(config)
            c.step(est, ref, 0.1)
            f = np.array([1.5, -2.0, -1.0])
            c.reset(f)
            first = c.step(est, ref, 0.1)
            np.testing.assert_allclose(first.force_body_n, f, atol=1e-9, rtol=0)
            later = [c.step(est, ref, 0.1) for _ in range(30)]
            offsets = [np.linalg.norm(r.diagnostics["bumpless_offset_n"]) for r in later]
            assert offsets[-1] < 0.06 * offsets[0]  # the transfer offset decays (1 s time constant)


def test_bumpless_offset_is_rebased_when_the_heading_mode_changes(model: AirshipModel) -> None:
    """Found in the indoor campaign: the station arms holding the present heading (the reference's yaw set),
    and the operator's first target (yaw free) arrives a step later. The reset's offset, taken against the
    heading hold's law, was 12 N on the tail axis against the hold's law, and the tail force jumped by 4.6 N
    and saturated for the rest of the bumpless window, swinging the roll pendulum. The output now stays
    continuous across the mode change."""
    h = hover_trim(model)
    x = h.x.copy()
    x[8], x[11], x[1] = -1.0, math.radians(138.0), 0.11  # drifting sideways at 0.11 m/s
    c = SmcController(SmcConfig.tuned())
    c.reset(h.u)
    first = c.step(estimate_from_state(x, stamp_ns=0), position_reference(0.0, 0.0, 1.0, yaw_rad=x[11]), 0.1)
    assert first.diagnostics["heading_mode"] == "reference"
    np.testing.assert_allclose(first.force_body_n, h.u, atol=1e-9, rtol=0)
    second = c.step(estimate_from_state(x, stamp_ns=100_000_000), position_reference(0.0, 0.0, 1.0), 0.1)
    assert second.diagnostics["heading_mode"] == "hold"
    np.testing.assert_allclose(second.force_body_n, first.force_body_n, atol=1e-9, rtol=0)


def test_invalid_inputs_give_ok_false(model: AirshipModel) -> None:
    h = hover_trim(model)
    good = estimate_from_state(h.x)
    ref = position_reference(0.0, 0.0, 1.0)
    c = SmcController()
    for est, r, dt in ((dataclasses.replace(good, position_ned_m=(0.0, math.nan, -1.0)), ref, 0.1),
                       (dataclasses.replace(good, healthy=False), ref, 0.1),
                       (good, speed_reference(math.nan, 0.0, 1.0), 0.1), (good, ref, -0.1)):
        res = c.step(est, r, dt)
        assert not res.ok
        np.testing.assert_array_equal(res.force_body_n, np.zeros(3))


def test_unholdable_crosswind_is_flown_on_a_fallback_design_not_refused(model: AirshipModel) -> None:
    # a reference heading side-on to a 4 m/s wind: no trim exists within ±5 N (side-on limit ≈ 2.15 m/s);
    # valid input still gets a force (ok=True), on the nearest design that exists, and says so
    h = hover_trim(model)
    est = estimate_from_state(h.x, wind_ned_m_s=np.array([0.0, -4.0, 0.0]))
    res = SmcController().step(est, position_reference(0.0, 0.0, 1.0, yaw_rad=0.0), 0.1)
    assert res.ok and res.status == "ok (design fallback)"
    assert "no trim" in res.diagnostics["design_fallback"]
    assert np.abs(res.force_body_n).max() <= LIMIT


@pytest.mark.parametrize("preset", ["lqr", "thesis", "tuned"])
def test_ok_on_every_valid_input(model: AirshipModel, preset: str) -> None:
    # noisy wind estimates from any direction up to 9 m/s, odd attitudes, both reference modes: the
    # first pass refused a third of a VICON-fed run ("no trim"); ok=False is for invalid input only
    rng = np.random.default_rng(5)
    config = {"lqr": SmcConfig(), "thesis": SmcConfig.thesis(), "tuned": SmcConfig.tuned()}[preset]
    c = SmcController(config)
    h = hover_trim(model)
    n_ok = 0
    for i in range(40):
        x = h.x.copy()
        x[0:6] += rng.normal(0.0, 0.3, 6)
        x[9:12] += rng.normal(0.0, [0.2, 0.2, 2.0])
        wind = np.array([*rng.uniform(-9.0, 9.0, 2) * (i % 4) / 3.0, 0.0])
        north, east = (float(v) for v in rng.uniform(-5.0, 5.0, 2))
        ref = position_reference(north, east, 1.0) if i % 2 else speed_reference(
            float(rng.uniform(0.0, 1.5)), float(rng.uniform(-3.0, 3.0)), 1.0)
        res = c.step(estimate_from_state(x, wind_ned_m_s=wind), ref, 0.1)
        assert np.all(np.isfinite(res.force_body_n)) and np.abs(res.force_body_n).max() <= LIMIT
        n_ok += res.ok
    assert n_ok == 40


def test_integral_action_removes_the_steady_error_of_a_heavier_hull() -> None:
    plant = Plant(THESIS_BLIMP.perturbed(mass_kg=1.05))  # 5 % more structure: twice the net weight
    sc = Scenario("hover_heavy", duration_s=60.0, steps=((0.0, 0.0, 0.0, 1.0),))
    with_i = simulate_controller(SmcController(), sc, plant)
    without = simulate_controller(SmcController(dataclasses.replace(SmcConfig(), lqr_integral_weights=(0.0, 0.0, 0.0))),
                                  sc, plant)
    assert abs(-with_i.x[-1, 8] - 1.0) < 0.01
    assert abs(-without.x[-1, 8] - 1.0) > 0.1  # the model-based surface alone leaves the extra weight


@pytest.mark.parametrize("controller", ["smc", "smc_lqr"])
def test_harness_run_with_the_vicon_estimate_is_ok_on_every_step(controller: str) -> None:
    # the y steps in gusts up to 6 m/s with the VICON estimate and its noisy wind observer: the first
    # pass returned ok=False on most of these steps ("no trim" for the estimated wind)
    from studies.harness import ScenarioResult, metrics, run_named

    r = run_named("ystep_wind", controller)
    assert isinstance(r, ScenarioResult)
    m = metrics(r)
    assert m["controller_failures"] == 0  # (ticks without a healthy estimate are not the controller's)
    assert float(np.nanmean(r.ok)) == 1.0
    assert max(m["forces"]["peak_command_n"]) <= LIMIT
