"""Physics of the airship model: trims, stability, energy, wind, signs, linearisation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.signal

from blimp.frames import R_world_body
from blimp.linearize import discretize, hover_trim, linearize, trim
from blimp.model import IPITCH, AirshipModel
from blimp.params import FINNED_BLIMP, THESIS_BLIMP, AirshipParams

DT = 0.01


@pytest.fixture(scope="module")
def model() -> AirshipModel:
    return AirshipModel()


def ideal_fluid(params: AirshipParams = THESIS_BLIMP) -> AirshipParams:
    """No drag, no damping, full potential-flow (Munk) moment."""
    return dataclasses.replace(params, cd_axial_volumetric=0.0, cd_crossflow=0.0, damping_linear_n_s_m=0.0,
                               damping_linear_roll_n_m_s=0.0, damping_linear_pitch_yaw_n_m_s=0.0,
                               munk_efficiency=1.0)


def test_net_weight_is_thesis_value() -> None:
    # thesis FG: M g - (rho_air - rho_h) g V
    assert THESIS_BLIMP.net_weight_n == pytest.approx(3.964 * 9.8 - (1.225 - 0.1624) * 9.8 * 3.553, rel=1e-12)
    assert THESIS_BLIMP.net_weight_n == pytest.approx(1.848, abs=1e-3)


def test_hover_trim_force_equals_net_weight(model: AirshipModel) -> None:
    h = hover_trim(model, altitude_m=1.0)
    assert h.ok and h.residual < 1e-10
    assert np.linalg.norm(h.u) == pytest.approx(THESIS_BLIMP.net_weight_n, rel=1e-9)
    f_world = R_world_body(*h.x[9:12]) @ h.u
    assert f_world[2] == pytest.approx(-THESIS_BLIMP.net_weight_n, rel=1e-9)  # upward in NED
    assert abs(f_world[0]) < 1e-9 and abs(f_world[1]) < 1e-9
    # the 5 cm forward centre of mass hangs the hull nose-down
    assert -20.0 < np.degrees(h.x[IPITCH]) < -12.0
    np.testing.assert_allclose(h.x[:6], 0.0, atol=1e-12)


def test_forward_flight_trim_at_thesis_point(model: AirshipModel) -> None:
    t = trim(model, {"u_m_s": 1.0, "east_m": 0.0, "altitude_m": 1.0})
    assert t.ok and t.residual < 1e-10
    assert t.x_dot[8] == pytest.approx(0.0, abs=1e-10)  # level: no climb
    assert np.all(np.abs(t.u) <= 5.0)


def test_pendulum_swings_back_and_decays(model: AirshipModel) -> None:
    h = hover_trim(model, altitude_m=5.0)
    x0 = h.x.copy()
    x0[IPITCH] += np.radians(10.0)
    n = int(120 / DT)
    tr = model.simulate(x0, np.tile(h.u, (n, 1)), DT, actuators=False)
    dev = np.degrees(tr.x[:, IPITCH] - h.x[IPITCH])
    # swings back through trim within the first half period (about 5 s)
    crossing = np.argmax(dev < 0.0)
    assert 0 < crossing * DT < 8.0
    assert dev.min() < -3.0  # overshoots to the other side: a pendulum, not an overdamped return
    first = np.abs(dev[: int(20 / DT)]).max()
    last = np.abs(dev[-int(20 / DT):]).max()
    assert last < 0.8 * first  # the swing decays


@pytest.mark.parametrize("couplings", [True, False])
def test_energy_conserved_without_drag(couplings: bool) -> None:
    # also without the added-mass couplings in the Kirchhoff momenta (FINNED_BLIMP): those terms do no work
    m = AirshipModel(dataclasses.replace(ideal_fluid(), kirchhoff_couplings=couplings))
    x0 = np.zeros(12)
    x0[[0, 1, 2, 3, 4, 5, 8, 9, 10, 11]] = [0.6, 0.2, -0.1, 0.1, 0.08, 0.05, -3.0, 0.1, 0.2, 0.3]
    errors = []
    # the coupling-free hull turns faster here (less rotational inertia through the couplings): a finer step
    for dt in ((0.02, 0.01) if couplings else (0.01, 0.005)):
        n = round(30.0 / dt)
        tr = m.simulate(x0, np.zeros((n, 3)), dt, actuators=False)
        e = np.array([m.energy_j(x) for x in tr.x[:: max(1, n // 300)]])
        errors.append(np.abs(e - m.energy_j(x0)).max())
    scale = abs(m.energy_j(x0)) + 1.0
    assert errors[1] / scale < 1e-6
    # fourth-order integrator: halving the step cuts the drift by about 16
    assert errors[0] / errors[1] > 8.0


def test_drag_dissipates_energy(model: AirshipModel) -> None:
    x0 = np.zeros(12)
    x0[[0, 1, 4, 5, 8]] = [1.0, 0.3, 0.1, 0.1, -3.0]
    n = round(20.0 / DT)
    h = hover_trim(model, altitude_m=3.0)  # hold the net weight so only drag does work
    x0[9:12] = h.x[9:12]
    tr = model.simulate(x0, np.tile(h.u, (n, 1)), DT, actuators=False)
    e = np.array([model.energy_j(x) for x in tr.x[:: round(1 / DT)]])
    assert e[-1] < e[0] - 0.5 * 0.5 * 4.9  # most of the forward kinetic energy is gone


def test_steady_wind_carries_hull_downwind() -> None:
    # neutrally buoyant, so that with zero thrust the hull neither sinks nor glides
    p = THESIS_BLIMP
    model = AirshipModel(dataclasses.replace(p, mass_kg=p.displaced_air_kg - p.gas_mass_kg))
    wind = np.array([0.0, 2.0, 0.0])  # 2 m/s toward east
    n = round(120.0 / DT)
    x0 = np.zeros(12)
    x0[8] = -50.0
    x0[0:3] = -wind  # at rest relative to the ground: the air streams past at -wind (yaw 0: body = NED)
    tr = model.simulate(x0, np.zeros((n, 3)), DT, wind_ned_m_s=np.tile(wind, (n, 1)), actuators=False)
    v_ground = tr.x_dot[:, 6:9]
    assert v_ground[0, 1] < 0.05  # starts at rest relative to the ground
    assert v_ground[round(10 / DT), 1] > 0.8
    assert 1.9 < v_ground[-1, 1] <= 2.0  # ends drifting at (nearly) wind speed, no faster
    assert np.all(np.diff(v_ground[:: round(5 / DT), 1]) > -0.01)  # approaches without overshoot
    assert abs(v_ground[-1, 2]) < 0.05


SIGN_CASES = [
    # force, index into x_dot, expected sign, meaning
    ((1.0, 0.0, 0.0), 0, +1, "forward force accelerates forward"),
    ((1.0, 0.0, 0.0), 4, +1, "forward force below the hull pitches the nose up"),
    ((0.0, 1.0, 0.0), 1, +1, "side force accelerates to the right"),
    ((0.0, 1.0, 0.0), 5, -1, "tail side force to the right yaws the nose left"),
    ((0.0, 0.0, -1.0), 2, -1, "upward force accelerates upward"),
]


@pytest.mark.parametrize(("force", "index", "sign", "meaning"), SIGN_CASES, ids=[c[3] for c in SIGN_CASES])
def test_force_and_moment_signs(model: AirshipModel, force: tuple[float, float, float], index: int, sign: int,
                                meaning: str) -> None:
    h = hover_trim(model)
    base = model.f(h.x, h.u)
    delta = model.f(h.x, h.u + np.asarray(force)) - base
    assert np.sign(delta[index]) == sign, meaning


def test_gravity_buoyancy_and_pendulum_moment_signs(model: AirshipModel) -> None:
    x = np.zeros(12)
    assert model.f(x, np.zeros(3))[2] > 0  # heavier than air: sinks
    light = AirshipModel(dataclasses.replace(THESIS_BLIMP, mass_kg=3.0))
    assert light.f(x, np.zeros(3))[2] < 0  # lighter than air: rises
    h = hover_trim(model)
    nose_up = h.x.copy()
    nose_up[IPITCH] += 0.1
    assert model.f(nose_up, h.u)[4] < 0  # restoring pitch moment
    rolled = h.x.copy()
    rolled[9] += 0.1
    assert model.f(rolled, h.u)[3] < 0  # restoring roll moment


def test_munk_moment_is_destabilising() -> None:
    m = AirshipModel(ideal_fluid())
    x = np.zeros(12)
    x[0], x[2] = 1.0, 0.1  # flying forward with the flow from below (positive angle of attack)
    xd = m.f(x, np.zeros(3)) - m.f(np.r_[0.0, x[1:]], np.zeros(3))
    assert xd[4] > 0  # nose pushed further up


def test_propulsion_jacobian_matches_mass_matrix(model: AirshipModel) -> None:
    h = hover_trim(model)
    lin = linearize(model, h.x, h.u)
    p = THESIS_BLIMP
    a, b = np.asarray(p.main_prop_arm_frd_m), np.asarray(p.tail_prop_arm_frd_m)
    generalised = np.zeros((6, 3))
    generalised[:3] = np.eye(3)
    generalised[3:, 0] = np.cross(a, [1.0, 0.0, 0.0])
    generalised[3:, 1] = np.cross(b, [0.0, 1.0, 0.0])
    generalised[3:, 2] = np.cross(a, [0.0, 0.0, 1.0])
    expected = np.linalg.solve(p.mass_matrix(), generalised)
    np.testing.assert_allclose(lin.B[:6], expected, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(lin.B[6:], 0.0, atol=1e-9)
    assert np.abs(lin.f0).max() < 1e-10  # linearised at an equilibrium


def test_zoh_matches_scipy_and_thesis_eq25(model: AirshipModel) -> None:
    t = trim(model, {"u_m_s": 1.0, "east_m": 0.0, "altitude_m": 1.0})
    lin = linearize(model, t.x, t.u)
    # velocities and rates only: a non-singular A, where thesis eq. (25) applies literally
    A, B = lin.A[:6, :6], lin.B[:6]
    sub = dataclasses.replace(lin, A=A, B=B, f0=np.zeros(6))
    d = discretize(sub, 0.1)
    Ad, Bd, *_ = scipy.signal.cont2discrete((A, B, np.eye(6), np.zeros((6, 3))), 0.1, method="zoh")
    np.testing.assert_allclose(d.Ad, Ad, atol=1e-12)
    np.testing.assert_allclose(d.Bd, Bd, atol=1e-12)
    np.testing.assert_allclose(d.Bd, np.linalg.solve(A, (d.Ad - np.eye(6)) @ B), atol=1e-9)  # eq. (25)


@pytest.mark.parametrize("axis", [0, 1, 2], ids=["Fx->u", "Fy->east", "Fz->altitude"])
def test_linear_and_nonlinear_agree_near_trim(model: AirshipModel, axis: int) -> None:
    """Thesis Fig. 5: the linearisation predicts the nonlinear response to a small input step.

    Like the thesis, linearised about hover (u ≈ 0, py = 0, pz = 1 m), one input at a time (with
    several at once, the bilinear u·yaw term moves east position at second order).
    """
    t = hover_trim(model, altitude_m=1.0)
    d = discretize(linearize(model, t.x, t.u), DT)
    du = np.zeros(3)
    du[axis] = 0.05 if axis != 2 else -0.05
    n = round(20.0 / DT)
    tr = model.simulate(t.x, np.tile(t.u + du, (n, 1)), DT, actuators=False)
    dx = np.zeros(12)
    y_lin = np.empty((n, 3))
    for k in range(n):
        dx = d.Ad @ dx + d.Bd @ du
        y_lin[k] = d.C @ dx
    y_nl = (tr.x - t.x) @ d.C.T
    scale = np.abs(y_nl).max(axis=0)
    assert scale[axis] > 0.02
    err = np.abs(y_lin - y_nl).max(axis=0)
    assert err[axis] < 0.05 * scale[axis], err  # the driven output within 5 %
    assert np.all(err < 0.05), err  # the others within 5 cm (or 5 cm/s) over 20 s


def test_batch_matches_single(model: AirshipModel) -> None:
    rng = np.random.default_rng(3)
    b, n = 4, 500
    x0 = np.zeros((b, 12))
    x0[:, 8] = -5.0
    cmd = rng.uniform(-3, 3, size=(b, n, 3))
    xf, ff = model.simulate_batch(x0, cmd, DT)
    for i in range(b):
        tr = model.simulate(x0[i], cmd[i], DT)
        np.testing.assert_allclose(xf[i], tr.x[-1], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ff[i], tr.force_body_n[-1], rtol=1e-12, atol=1e-12)


def test_actuator_limits_lag_and_rate(model: AirshipModel) -> None:
    p = dataclasses.replace(THESIS_BLIMP, force_rate_limit_n_s=10.0, motor_time_constant_s=0.2)
    m = AirshipModel(p)
    n = 300
    tr = m.simulate(np.zeros(12), np.tile([20.0, -20.0, np.nan], (n, 1)), DT)
    f = tr.force_body_n
    assert np.all(np.abs(f[:, :2]) <= 5.0 + 1e-12)  # saturated at ±5 N
    assert np.all(np.abs(np.diff(f[:, 0])) <= 10.0 * DT + 1e-12)  # slew limit
    assert f[-1, 0] == pytest.approx(5.0, abs=1e-3) and f[-1, 1] == pytest.approx(-5.0, abs=1e-3)
    assert np.all(f[:, 2] == 0.0)  # NaN means "not commanded": no force
    lag = AirshipModel(dataclasses.replace(THESIS_BLIMP, motor_time_constant_s=0.2))
    f1 = lag.simulate(np.zeros(12), np.tile([1.0, 0.0, 0.0], (n, 1)), DT).force_body_n[:, 0]
    assert f1[round(0.2 / DT) - 1] == pytest.approx(1 - np.exp(-1), abs=1e-9)  # first-order lag, tau 0.2 s


def test_params_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="volume_m3"):
        AirshipModel(dataclasses.replace(THESIS_BLIMP, volume_m3=-1.0))
    with pytest.raises(ValueError, match="cd_crossflow"):
        AirshipModel(dataclasses.replace(THESIS_BLIMP, cd_crossflow=float("nan")))
    with pytest.raises(ValueError, match="unknown airship parameter"):
        THESIS_BLIMP.perturbed(masss_kg=1.1)
    heavier = THESIS_BLIMP.perturbed(mass_kg=1.1, added_mass=0.9)
    assert heavier.mass_kg == pytest.approx(3.964 * 1.1)
    assert heavier.added_A1[1][1] == pytest.approx(-4.9684579 * 0.9)


def test_the_default_model_is_the_thesis_one_and_the_variant_differs_only_where_asked() -> None:
    np.testing.assert_array_equal(THESIS_BLIMP.kirchhoff_matrix(), THESIS_BLIMP.mass_matrix())
    k, mm = FINNED_BLIMP.kirchhoff_matrix(), FINNED_BLIMP.mass_matrix()
    np.testing.assert_array_equal(k[:3, :3], mm[:3, :3])
    np.testing.assert_array_equal(k[3:, 3:], mm[3:, 3:])
    assert np.abs(k[:3, 3:] - mm[:3, 3:]).max() > 5.0  # the ~11 kg m coupling blocks are gone
    x = np.zeros(12)
    x[0], x[1], x[5] = 2.0, 0.1, 0.05
    f = np.array([0.3, 0.2, -1.8])
    plain = dataclasses.replace(FINNED_BLIMP, fin_area_m2=0.0, kirchhoff_couplings=True)
    np.testing.assert_array_equal(AirshipModel(plain).f(x, f), AirshipModel().f(x, f))  # same code path


def test_fins_turn_the_nose_into_the_relative_wind_and_damp_yaw() -> None:
    fins = AirshipModel(dataclasses.replace(THESIS_BLIMP, fin_area_m2=0.7))
    bare = AirshipModel()
    x = np.zeros(12)
    x[0], x[1] = 3.0, 0.3  # forward at 3 m/s, sliding to starboard (the relative wind from the right)
    assert fins.f(x, np.zeros(3))[5] > bare.f(x, np.zeros(3))[5]  # yaw acceleration toward the wind
    x = np.zeros(12)
    x[0], x[5] = 3.0, 0.2  # turning right
    assert fins.f(x, np.zeros(3))[5] < bare.f(x, np.zeros(3))[5]  # more yaw damping


@pytest.mark.parametrize("wind_m_s", [1.0, 2.0, 2.6, 4.0, 6.0, 7.0])
def test_finned_variant_trims_head_winds_within_the_force_limit_and_is_not_unstable(wind_m_s: float) -> None:
    # measured: trims to 7 m/s head wind within ±5 N (pitch -15..+4°), largest open-loop growth rate
    # <= 0.03/s; the thesis model has no trim within ±5 N at 2.6-2.8 m/s and grows at 0.27-2/s
    free = ("u_m_s", "v_m_s", "w_m_s", "roll_rad", "pitch_rad")
    held = {"north_m": 0.0, "east_m": 0.0, "altitude_m": 1.0}
    finned = AirshipModel(FINNED_BLIMP)
    wind = np.array([-wind_m_s, 0.0, 0.0])  # from the north
    tr = trim(finned, held, free_states=free, wind_ned_m_s=wind)
    assert np.abs(finned.f(tr.x, tr.u, wind)[[0, 1, 2, 3, 4, 5, 6, 7, 8]]).max() < 1e-6
    assert np.abs(tr.u).max() <= 5.0
    assert np.linalg.eigvals(linearize(finned, tr.x, tr.u, wind).A).real.max() < 0.03
    thesis = AirshipModel()
    tt = trim(thesis, held, free_states=free, wind_ned_m_s=wind)
    assert np.linalg.eigvals(linearize(thesis, tt.x, tt.u, wind).A).real.max() > 0.25
