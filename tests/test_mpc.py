"""Linear and time-varying MPC: numbers against references and closed loops on the nonlinear model."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import replace

import numpy as np
import pytest

from blimp.linearize import hover_trim
from blimp.model import AirshipModel
from blimp.params import THESIS_BLIMP, AirshipParams
from blimp.wire import Reference
from controllers.base import estimate_from_state, position_reference, speed_reference
from controllers.mpc import LinearMpc, MpcConfig, OsqpSettings, TimeVaryingMpc, mpc_from_config
from controllers.mpc.design import (
    DesignError,
    check_detectability,
    condense_reference,
    delta_u_system,
    operating_point,
    thesis_prediction_matrices,
)
from studies.bench_controllers import blas_threads

PERTURBED = THESIS_BLIMP.perturbed(mass_kg=1.1, added_mass=0.8, cd_axial_volumetric=1.3)
# a smaller schedule where the test does not need the whole preset
SPEED_CFG = MpcConfig(modes=("speed",), operating_airspeeds_m_s=(0.0, 0.5, 1.0, 1.5))


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread() -> Iterator[None]:
    """Small matrices: OpenBLAS threads only contend on a 2-core machine (construction 4x slower)."""
    with blas_threads(1):
        yield


def closed_loop(ctrl: LinearMpc, reference: Callable[[float], Reference], T: float, *,
                x0: np.ndarray | None = None, f0: np.ndarray | None = None, wind: np.ndarray | None = None,
                plant: AirshipParams = THESIS_BLIMP) -> dict[str, np.ndarray]:
    """Run the controller at 10 Hz on the nonlinear model (10 RK4 substeps, motor lag, saturation)."""
    model = AirshipModel(plant)
    h = hover_trim(model, 1.0)
    x = h.x.copy() if x0 is None else x0.copy()
    f = h.u.copy() if f0 is None else f0.copy()
    w = np.zeros(3) if wind is None else np.asarray(wind, dtype=float)
    ctrl.reset(f)
    xs, fs, its, oks = [], [], [], []
    for k in range(round(T / 0.1)):
        res = ctrl.step(estimate_from_state(x, k * 100_000_000, w), reference(k * 0.1), 0.1)
        tr = model.simulate(x, np.tile(res.force_body_n, (10, 1)), 0.01, motor_force0_n=f,
                            wind_ned_m_s=np.tile(w, (10, 1)))
        x, f = tr.x[-1], tr.force_body_n[-1]
        xs.append(x.copy())
        fs.append(res.force_body_n.copy())
        its.append(res.iterations)
        oks.append(res.ok)
    return {"t": 0.1 * np.arange(1, len(xs) + 1), "x": np.array(xs), "f": np.array(fs), "it": np.array(its),
            "ok": np.array(oks)}


def settling_time(t: np.ndarray, y: np.ndarray, target: float, step: float, band: float = 0.02) -> float:
    outside = np.nonzero(np.abs(y - target) > band * abs(step))[0]
    return float(t[outside[-1] + 1]) if outside.size and outside[-1] + 1 < t.size else (
        math.inf if outside.size else float(t[0]))


# ----------------------------------------------------------------------------------------------
# Configuration


def test_thesis_preset_values_and_validation() -> None:
    cfg = MpcConfig.thesis()
    assert (cfg.sample_time_s, cfg.prediction_horizon, cfg.control_horizon) == (0.1, 80, 10)
    assert cfg.force_limit_n == (5.0, 5.0, 5.0) and cfg.speed_output_max == (5.0, 5.0, 5.0)
    assert cfg.slack_weight == 1e5
    cfg.validate()
    with pytest.raises(ValueError, match="move_weights"):
        MpcConfig(move_weights=(-1.0, 1.0, 1.0)).validate()
    with pytest.raises(ValueError, match="control_horizon"):
        MpcConfig(control_horizon=90).validate()
    with pytest.raises(ValueError, match="min must be < max"):
        MpcConfig(speed_output_min=(6.0, -1.0, -1.0)).validate()


# ----------------------------------------------------------------------------------------------
# Condensing and the unconstrained solution


def test_condensing_kernel_matches_reference_and_simulation() -> None:
    ctrl = LinearMpc(replace(SPEED_CFG, prediction_horizon=30, control_horizon=5, operating_airspeeds_m_s=(1.0,)))
    d = ctrl._design(0, "speed")
    ref = condense_reference(d.A_xi, d.B_xi, d.K, d.Q_xi, d.R, d.Q_N, d.C_xi, d.Q_y, 30, 5)
    assert np.allclose(d.H, ref.H, rtol=1e-10, atol=1e-12)
    assert np.allclose(d.F_e, ref.F_e, rtol=1e-8, atol=1e-10)
    assert np.allclose(d.F_r, ref.F_r, rtol=1e-10, atol=1e-12)
    # the stacked prediction against a direct simulation of ε⁺ = Φ ε + B_ξ c
    rng = np.random.default_rng(1)
    eps0, c = rng.normal(size=d.n_xi), rng.normal(size=15)
    eps = eps0.copy()
    for k in range(1, 31):
        eps = d.Phi @ eps + (d.B_xi @ c[3 * (k - 1):3 * k] if k <= 5 else 0.0)
        pred = d.pieces["SelPow"][k] @ eps0 + d.pieces["SelGam"][k] @ c
        assert np.allclose(pred, d.Sel @ eps, atol=1e-9)


def test_open_loop_mpc_equals_thesis_eq39_when_constraints_inactive() -> None:
    """Thesis formulation (input held after the control horizon, cost on outputs and moves only):
    the QP's moves equal ΔU = (S_uᵀ Γ_yᵀ Γ_y S_u + Γ_uᵀ Γ_u)⁻¹ S_uᵀ Γ_yᵀ Γ_y E_p (eq. (39))."""
    N, M = 40, 6
    cfg = replace(SPEED_CFG, prediction_horizon=N, control_horizon=M, prediction="open_loop", terminal_cost=False,
                  state_weights=(0.0,) * 12, operating_airspeeds_m_s=(0.0,), speed_yaw_schedule_deg=0.0,
                  osqp=OsqpSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=20000, polish=True))
    ctrl = LinearMpc(cfg)
    d = ctrl._design(0, "speed")
    keep = [i for i in d.keep if i < 12]  # the free north does not enter the outputs
    _, Su = thesis_prediction_matrices(d.Ad[np.ix_(keep, keep)], d.Bd[keep], d.C[:, keep], N, M)
    Gy = np.kron(np.eye(N), np.diag(cfg.speed_output_weights))
    Gu = np.kron(np.eye(M), np.diag(cfg.move_weights))
    H39 = Su.T @ Gy.T @ Gy @ Su + Gu.T @ Gu
    assert np.allclose(d.H, H39, rtol=1e-9, atol=1e-12)
    # at rest at the hover trim, a small step of the three references (all constraints inactive)
    r = np.array([0.05, 0.1, 1.1])
    op = ctrl.ops[0]
    x0 = op.x.copy()
    x0[8] = -1.0
    ctrl.reset(op.u)
    res = ctrl.step(estimate_from_state(x0), speed_reference(*r), 0.1)
    assert res.ok
    Ep = np.tile(r - np.array([0.0, 0.0, 1.0]), N)  # E_p = R - S_x Δx - I y(k) with Δx = 0
    dU = np.linalg.solve(H39, Su.T @ Gy.T @ Gy @ Ep)
    c = ctrl.last_qp["c"]  # type: ignore[index]
    assert np.allclose(c, dU, rtol=1e-5, atol=1e-7)
    assert np.allclose(res.force_body_n, op.u + dU[:3], atol=1e-6)


def test_prestabilised_mpc_equals_lqr_without_constraints() -> None:
    """With the LQR terminal cost the unconstrained optimum of the free moves is zero: MPC = LQR."""
    import scipy.linalg

    ctrl = LinearMpc(replace(SPEED_CFG, operating_airspeeds_m_s=(1.0, 6.0), modes=("speed", "position")))
    for key, d in ctrl.designs.items():
        assert d.W.shape[1] == 0, key  # no conserved quantity away from hover
        keep = d.keep
        A, B = d.A_xi[np.ix_(keep, keep)], d.B_xi[keep]
        P = scipy.linalg.solve_discrete_are(A, B, d.Q_xi[np.ix_(keep, keep)], d.R)
        K = np.linalg.solve(d.R + B.T @ P @ B, B.T @ P @ A)
        assert np.allclose(d.K[:, keep], K, rtol=1e-6, atol=1e-8), key
        eps0 = np.random.default_rng(2).normal(size=d.n_xi)
        c = d.unconstrained_moves(eps0, np.zeros(d.ny))
        assert np.max(np.abs(c)) < 1e-8 * max(1.0, float(np.max(np.abs(K @ eps0[keep])))), key


def test_hover_has_one_conserved_lateral_yaw_quantity() -> None:
    """The tail's side force moves and yaws the hull in a fixed ratio: at hover one combination of
    side velocity, yaw rate, lateral position and heading no force can change."""
    model = AirshipModel()
    hover = operating_point(model, 0.0, 0.1)
    A_xi, B_xi = delta_u_system(hover.disc.Ad, hover.disc.Bd)
    from controllers.mpc.design import conserved_directions

    W = conserved_directions(A_xi, B_xi)
    assert W.shape[1] == 1
    w = W[:, 0] / W[5, 0]  # normalise on the yaw rate
    assert abs(w[11] / w[7]) == pytest.approx(8.0, rel=0.05)  # 1 m sideways costs ~0.12 rad of heading
    assert conserved_directions(*delta_u_system(operating_point(model, 1.0, 0.1).disc.Ad,
                                                operating_point(model, 1.0, 0.1).disc.Bd)).shape[1] == 0


def test_output_disturbance_model_is_refused_as_not_detectable() -> None:
    with pytest.raises(DesignError, match="not detectable"):
        LinearMpc(replace(SPEED_CFG, disturbance_model="output"))
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    with pytest.raises(DesignError, match=r"rank .* = 3 < n \+ nd = 4"):
        check_detectability(A, np.zeros((2, 2)), np.eye(2), np.eye(2))
    check_detectability(A, np.array([[0.0], [0.1]]), np.eye(2), np.zeros((2, 1)))  # input disturbance: fine


# ----------------------------------------------------------------------------------------------
# Closed loops on the nonlinear model


def test_forward_flight_1_m_s_steady_state_error_below_1_percent() -> None:
    for ctrl in (LinearMpc(SPEED_CFG), TimeVaryingMpc(SPEED_CFG)):
        run = closed_loop(ctrl, lambda t: speed_reference(1.0, 0.0, 1.0), 50.0)
        u = run["x"][-50:, 0]
        assert abs(u.mean() - 1.0) < 0.01 * 1.0, ctrl.name  # measured: 0.02 % (mpc), 0.002 % (tvmpc)
        assert np.max(np.abs(run["x"][-50:, 7])) < 0.01  # east held
        assert np.max(np.abs(-run["x"][-50:, 8] - 1.0)) < 0.01  # altitude held
        assert run["ok"].all()


def test_y_step_2_m_settles_within_2_percent_without_5_percent_overshoot() -> None:
    ctrl = LinearMpc(replace(MpcConfig.thesis(), modes=("speed",), operating_airspeeds_m_s=(0.0, 0.5, 1.0)))
    run = closed_loop(ctrl, lambda t: speed_reference(0.0, 2.0 if t >= 1.0 else 0.0, 1.0), 45.0)
    east = run["x"][:, 7]
    overshoot = max(0.0, (east.max() - 2.0) / 2.0)
    ts = settling_time(run["t"] - 1.0, east, 2.0, 2.0)
    assert overshoot < 0.05  # measured 0.2 %
    assert ts < 20.0  # measured 10.9 s
    assert np.max(np.abs(run["f"])) <= 5.0 + 1e-9


def test_hard_force_bounds_hold_when_active() -> None:
    """Every closed loop here asserts |F| <= 5 N; with the bound at 2.5 N a 2 m y step and a climb
    saturate the propellers, and the command never leaves the bound."""
    ctrl = LinearMpc(replace(SPEED_CFG, force_limit_n=(2.5, 2.5, 2.5), move_weights=(0.6, 0.6, 0.6),
                             vertical_error_max_m=3.0, horizontal_error_max_m=3.0))
    run = closed_loop(ctrl, lambda t: speed_reference(0.0, 2.0, 3.0), 20.0)
    f = np.abs(run["f"])
    assert f.max() <= 2.5 + 1e-9
    assert np.mean(np.max(f, axis=1) > 2.49) > 0.03  # the bound was active
    assert run["ok"].mean() > 0.9


@pytest.mark.parametrize("wind_m_s", [3.0, 6.0])
def test_station_keeping_in_steady_wind_nose_into_wind(wind_m_s: float) -> None:
    """Wind from several directions: the position mode holds the point with the nose into the wind."""
    ctrl = LinearMpc(replace(MpcConfig.thesis(), operating_airspeeds_m_s=(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)))
    model = AirshipModel()
    op = operating_point(model, wind_m_s, 0.1)
    for from_deg in (0.0, 135.0, -100.0):
        th = math.radians(from_deg)
        wind = -wind_m_s * np.array([math.cos(th), math.sin(th), 0.0])
        x0 = op.x.copy()
        x0[11] = th
        x0[6:9] = (0.3, -0.4, -1.0)  # 0.5 m off the target
        run = closed_loop(ctrl, lambda t: position_reference(0.0, 0.0, 1.0), 30.0, x0=x0, f0=op.u, wind=wind)
        x = run["x"]
        err = np.sqrt(x[:, 6] ** 2 + x[:, 7] ** 2 + (x[:, 8] + 1.0) ** 2)
        rms = float(np.sqrt(np.mean(err**2)))
        assert rms < 0.5, (wind_m_s, from_deg, rms)  # measured 0.13-0.20 m
        assert err[-50:].max() < 0.02
        yaw_err = abs((x[-1, 11] - th + math.pi) % (2 * math.pi) - math.pi)
        assert yaw_err < math.radians(3.0)
        assert np.abs(run["f"]).max() <= 5.0 + 1e-9


def test_offset_free_with_perturbed_model() -> None:
    """Controller model: mass x1.1 (net weight 5.7 N instead of 1.85 N), added mass x0.8, drag x1.3."""
    ctrl = LinearMpc(SPEED_CFG, params=PERTURBED)
    run = closed_loop(ctrl, lambda t: speed_reference(1.0, 0.0, 1.5), 60.0)
    assert ctrl.adaptations >= 1
    assert ctrl.model_params.net_weight_n == pytest.approx(THESIS_BLIMP.net_weight_n, abs=0.05)
    x = run["x"][-30:]
    assert abs(x[:, 0].mean() - 1.0) < 0.005  # measured 0.3 %
    assert np.max(np.abs(x[:, 7])) < 0.01
    assert np.max(np.abs(-x[:, 8] - 1.5)) < 0.01
    # holding a point at hover
    pos = LinearMpc(replace(SPEED_CFG, modes=("position",)), params=PERTURBED)
    run = closed_loop(pos, lambda t: position_reference(0.5, -0.3, 1.2), 40.0)
    err = np.abs(run["x"][-20:, 6:9] - np.array([0.5, -0.3, -1.2]))
    assert err.max() < 0.03  # the lateral channel at hover is slow (a 400 s mode): measured 0.02 m at 40 s


def test_warm_started_osqp_needs_few_iterations_in_steady_flight() -> None:
    ctrl = LinearMpc(SPEED_CFG)
    run = closed_loop(ctrl, lambda t: speed_reference(0.5, 0.0, 1.0), 30.0)
    assert np.median(run["it"][-100:]) <= 10  # measured 5 (one termination check)


def test_bumpless_reset_continues_from_the_applied_force() -> None:
    ctrl = LinearMpc(SPEED_CFG)
    model = AirshipModel()
    h = hover_trim(model, 1.0)
    # running on another reference first, then switched to this controller at a hovering vehicle
    closed_loop(ctrl, lambda t: speed_reference(0.5, 0.0, 1.0), 5.0)
    held = h.u + np.array([0.0, 0.0, 0.0])
    ctrl.reset(held)
    res = ctrl.step(estimate_from_state(h.x), speed_reference(0.0, 0.0, 1.0), 0.1)
    assert res.ok
    assert np.max(np.abs(res.force_body_n - held)) < 0.02
    # a force other than the trim (e.g. an integrator of the previous controller): still continued
    other = h.u + np.array([0.3, 0.0, -0.2])
    ctrl.reset(other)
    res = ctrl.step(estimate_from_state(h.x), speed_reference(0.0, 0.0, 1.0), 0.1)
    assert np.max(np.abs(res.force_body_n - other)) < 0.05


def test_invalid_inputs_give_ok_false() -> None:
    ctrl = LinearMpc(SPEED_CFG)
    h = hover_trim(AirshipModel(), 1.0)
    est = estimate_from_state(h.x)
    bad = replace(est, position_ned_m=(math.nan, 0.0, -1.0))
    r = ctrl.step(bad, speed_reference(0.0, 0.0, 1.0), 0.1)
    assert not r.ok and np.all(r.force_body_n == 0.0)
    assert not ctrl.step(est, position_reference(0.0, 0.0, 1.0), 0.1).ok  # mode not configured
    assert not ctrl.step(est, speed_reference(0.0, 0.0, 1.0), 0.5).ok  # not the MPC's sample time


def test_result_carries_solver_info_and_prediction() -> None:
    ctrl = mpc_from_config(replace(SPEED_CFG, modes=("position",)))
    h = hover_trim(AirshipModel(), 1.0)
    ctrl.reset(h.u)
    r = ctrl.step(estimate_from_state(h.x), position_reference(1.0, 0.5, 1.2), 0.1)
    assert r.ok and r.iterations > 0 and 0.0 < r.solve_time_s < 0.05
    assert r.predicted_ned_m is not None and r.predicted_ned_m.shape == (80, 3)
    assert np.linalg.norm(r.predicted_ned_m[0] - h.x[6:9]) < 0.05
    assert np.linalg.norm(r.predicted_ned_m[-1] - np.array([0.5, 0.25, -1.1])) < 0.5  # heading toward the carrot
    assert r.diagnostics["heading_source"] in ("hold", "toward target", "into disturbance")


def test_time_varying_mpc_relinearises_every_step() -> None:
    ctrl = mpc_from_config(SPEED_CFG, time_varying=True)
    assert isinstance(ctrl, TimeVaryingMpc) and ctrl.name == "tvmpc"
    h = hover_trim(AirshipModel(), 1.0)
    model = AirshipModel()
    x, f = h.x.copy(), h.u.copy()
    ctrl.reset(f)
    hessians = []
    for _ in range(20):
        r = ctrl.step(estimate_from_state(x), speed_reference(1.0, 0.0, 1.0), 0.1)
        assert r.ok
        hessians.append(ctrl._design(ctrl.op_index or 0, "speed").H.copy())
        tr = model.simulate(x, np.tile(r.force_body_n, (10, 1)), 0.01, motor_force0_n=f)
        x, f = tr.x[-1], tr.force_body_n[-1]
    assert np.max(np.abs(hessians[-1] - hessians[-2])) > 1e-9  # a new linearisation each step


@pytest.mark.parametrize(("time_varying", "north_rms_max_m"), [(False, 0.45), (True, 0.4)])
def test_tracks_the_thesis_line_with_the_reference_velocity(time_varying: bool, north_rms_max_m: float) -> None:
    """Fig. 18: position mode along north = t · 1 m/s. The target moves with the reference
    (``Reference.velocity_ned_m_s`` is the feed-forward). Flown by the station, seed 1: north RMS 0.44 m
    (mpc; 0.29 m on the old copy of the station), final < 0.2 m. Fragile on the copy (seeds 1-4 of the
    sensor noise): mpc 0.29 / 0.22 / 17 / 0.26 m, tvmpc 0.25 / 0.28 / 1.25 / - m."""
    from studies.harness import ScenarioResult, metrics, run_scenario
    from studies.scenarios import track

    ctrl = mpc_from_config(MpcConfig(modes=("position",)), time_varying=time_varying)
    res = run_scenario(track(), ctrl, seed=1)
    assert isinstance(res, ScenarioResult)
    m = metrics(res)
    assert m["controller_failures"] == 0
    assert m["outputs"]["north_m"]["rms_error"] < north_rms_max_m
    assert m["outputs"]["east_m"]["rms_error"] < 0.7
    assert m["outputs"]["altitude_m"]["rms_error"] < 0.3
    assert m["position_error_m"]["final"] < 0.2
    # it flew the line at the line's speed (not at the 0.2 m/s of a hover target 0.5 m ahead)
    v_north = res.ground_velocity_ned_m_s[np.flatnonzero(res.t_s > 50.0), 0]
    assert float(np.mean(v_north)) == pytest.approx(1.0, abs=0.05)


def test_finned_airframe_gets_its_preset_and_holds_a_6_m_s_head_wind_on_the_vicon_estimate() -> None:
    """The finned preset (roll damped, along-axis weight 3) holds station in 6 m/s with the nose into it.

    The scenario harness flies the nonlinear finned plant with VICON markers → estimator in the loop, the
    wind ramped from 0 over 20 s. With the thesis weights the same run ends RMS 1.20 m, max 2.9 m.
    """
    from blimp.params import FINNED_BLIMP
    from controllers.registry import build_controller
    from controllers.review import review
    from studies.harness import FamilyResult, family_metrics, run_scenario
    from studies.scenarios import station_wind

    assert MpcConfig.for_airframe(FINNED_BLIMP) == MpcConfig.finned()
    assert MpcConfig.for_airframe(THESIS_BLIMP) == MpcConfig.thesis()
    # the ground station refuses a design whose review fails
    assert [c.name for c in review(MpcConfig.finned(), FINNED_BLIMP).checks if c.status == "fail"] == []
    ahead, aligned = station_wind((6.0,), (0.0,)), station_wind((6.0,), (135.0,), nose_into_wind=True)
    assert aligned.members[0].initial.yaw_deg == 135.0
    fam = replace(ahead, members=ahead.members + aligned.members)
    res = run_scenario(fam, lambda p: build_controller("mpc", p), plant_params=FINNED_BLIMP)
    assert isinstance(res, FamilyResult)
    runs = family_metrics(res)["runs"]
    for m in runs:  # measured: RMS 0.20 / 0.21 m, max 0.6 m
        assert m["held"] and m["rms_position_error_m"] < 0.5 and m["controller_failures"] == 0, m


def test_finned_mpc_turns_into_a_wind_rising_from_behind_and_comes_back_to_its_point() -> None:
    """A tail wind rising to 6 m/s over 60 s, and a side wind over 20 s, from a nose-north start.

    The finned preset turns first (beyond 1 rad of heading error, the position nearly let go) and then
    holds the point with the nose into the wind. With the thesis heading settings (into-wind from 1 m/s,
    0.5 rad per step, no turning design) the same tail wind blew the hull 690 m away (RMS 349 m) and a
    side wind from 135° rising over 20 s 450 m. VICON markers → estimator in the loop.
    """
    from blimp.params import FINNED_BLIMP
    from controllers.registry import build_controller
    from studies.harness import FamilyResult, family_metrics, run_scenario
    from studies.scenarios import ScenarioFamily, get_scenario, station_wind

    rising = get_scenario("station_wind_rising")
    assert isinstance(rising, ScenarioFamily)
    tail = [m for m in rising.members if dict(m.labels)["from_deg"] == 180.0]
    assert len(rising.members) == 8 and tail[0].initial.yaw_deg == 0.0 and tail[0].duration_s == 150.0
    side = station_wind((6.0,), (135.0,))
    fam = replace(rising, members=(*tail, *side.members))
    res = run_scenario(fam, lambda p: build_controller("mpc", p), plant_params=FINNED_BLIMP)
    assert isinstance(res, FamilyResult)
    runs = family_metrics(res)["runs"]
    # measured: tail RMS 1.38 m, max 5.4 m, final 0.00 m; side (20 s ramp) RMS 8.0 m, max 19.0 m
    assert runs[0]["max_position_error_m"] < 8.0 and runs[0]["rms_position_error_m"] < 3.0, runs[0]
    assert runs[1]["max_position_error_m"] < 25.0, runs[1]
    for m, member in zip(runs, res.members, strict=True):
        assert m["recovered"] and m["final_position_error_m"] < 0.3 and m["controller_failures"] == 0, m
        into_wind = math.radians(dict(member.scenario.labels)["from_deg"])
        assert abs(math.remainder(float(member.x[-1, 11]) - into_wind, 2 * math.pi)) < 0.1


def test_a_second_controller_of_the_same_design_copies_the_cached_designs_and_flies_identically() -> None:
    from controllers.mpc.linear import enable_design_cache

    cfg = replace(MpcConfig.thesis(), operating_airspeeds_m_s=(0.0, 0.5, 1.0))

    def ref(t: float) -> Reference:
        return position_reference(1.0, -1.0, 1.5)

    enable_design_cache(0)  # empties it
    enable_design_cache()
    fresh = LinearMpc(cfg)
    cached = LinearMpc(cfg)
    # its own designs and its own OSQP instances: nothing shared with the first controller
    for key, d in cached.designs.items():
        assert d is not fresh.designs[key] and d.solver is not fresh.designs[key].solver
        assert d.op is cached.ops[key[0]] and d.P_dense is not fresh.designs[key].P_dense
    a = closed_loop(fresh, ref, 8.0, wind=np.array([0.4, -0.3, 0.0]))
    b = closed_loop(cached, ref, 8.0, wind=np.array([0.4, -0.3, 0.0]))
    assert np.array_equal(a["f"], b["f"])  # bit for bit
    assert np.abs(a["f"]).max() > 0.1  # it did fly
    # a third, built after both flew, starts from the untouched designs: the same flight again
    c = closed_loop(LinearMpc(cfg), ref, 8.0, wind=np.array([0.4, -0.3, 0.0]))
    assert np.array_equal(a["f"], c["f"])
    assert all(d.cfg is cached.config for d in cached.designs.values())  # its own config, not the first's
    enable_design_cache(0)  # off again (the ground station's default): nothing kept
    from controllers.mpc import linear

    assert not linear._DESIGN_CACHE and not linear._POINT_CACHE
