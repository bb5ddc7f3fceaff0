"""VICON estimator: exact rigid fit, accuracy on an emulated flight, occlusions, rejection, health."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from blimp.frames import R_body_world, R_world_body, euler_from_R_world_body
from blimp.linearize import hover_trim
from blimp.model import AirshipModel
from blimp.wire import ImuSample, ViconMarkers
from bridge.link_check import hover_force_body_n
from gcs.estimator import ViconEstimator, ViconEstimatorConfig, fit_pose
from plant_emulator.sensors import AltimeterConfig, GpsConfig, ImuConfig, SensorsConfig, ViconConfig
from plant_emulator.sim import PlantConfig, PlantSimulator
from plant_emulator.wind import WindConfig

CFG = ViconEstimatorConfig()
BODY = np.asarray(CFG.marker_positions_frd_m)
NAMES = CFG.marker_names
WIND = (0.5, 0.3, 0.0)


def frame(stamp_ns: int, position_ned_m, rpy, noise_m: float = 0.0, rng=None, occluded=()) -> ViconMarkers:
    """Markers of a body at a pose (optionally noisy / occluded)."""
    R = R_world_body(*rpy)
    pts = np.asarray(position_ned_m) + BODY @ R.T
    if noise_m:
        pts = pts + noise_m * rng.standard_normal(pts.shape)
    rows = [tuple(p) for p in pts.tolist()]
    for j in occluded:
        rows[j] = (math.nan, math.nan, math.nan)
    return ViconMarkers(stamp_ns, stamp_ns // 10_000_000, NAMES, tuple(rows))


def angle_between(rpy_a, rpy_b) -> float:
    Ra, Rb = R_world_body(*rpy_a), R_world_body(*rpy_b)
    return float(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1.0) / 2.0, -1.0, 1.0)))


# ----------------------------------------------------------------------------------------------
# An emulated flight: the scripted-hover PD law on the true state, wandering between targets in a
# steady wind, with the emulator's VICON (1 mm noise), IMU and no random occlusions.


@dataclasses.dataclass
class Flight:
    messages: list  # VICON and IMU messages in stamp order
    truth: dict  # stamp_ns -> (x (12), ground velocity NED (3))


@pytest.fixture(scope="module")
def flight() -> Flight:
    sensors = SensorsConfig(vicon=ViconConfig(occlusion_start_probability=0.0), imu=ImuConfig(),
                            gps=GpsConfig(enabled=False), altimeter=AltimeterConfig(enabled=False))
    sim = PlantSimulator(PlantConfig(seed=3, initial_altitude_m=2.0, sensors=sensors,
                                     wind=WindConfig(steady_ned_m_s=WIND)))
    trim = hover_trim(AirshipModel(), 2.0)
    sim.state, sim.motor_force_body_n, sim.ground_contact = trim.x.copy(), trim.u.copy(), False
    msgs, truth = [], {}
    for k in range(600):  # 60 s at 10 Hz
        t = 0.1 * k
        x = sim.state
        v_ground = R_world_body(*x[9:12]) @ x[0:3] + np.asarray(WIND)
        target = np.array([3 * math.sin(0.05 * t), 2 * math.sin(0.08 * t), -2 - 0.5 * math.sin(0.1 * t)])
        force = hover_force_body_n(x[6:9], v_ground, float(x[9]), float(x[10]), float(x[11]), target, 1.848)
        chunk = sim.advance(force, 10)
        for i in range(10):
            xi = chunk.x[i]
            truth[round(chunk.t_s[i] * 1e9)] = (xi, R_world_body(*xi[9:12]) @ xi[0:3] + chunk.wind_ned_m_s[i])
        msgs += chunk.messages
    return Flight(msgs, truth)


def fly(flight: Flight, estimator: ViconEstimator, *, imu: bool = False, occlude=(), t0=0.0, t1=0.0):
    """Feed the flight (optionally occluding markers in [t0, t1)); rows of (t, estimate, x, v_ground)."""
    rows = []
    for m in flight.messages:
        if isinstance(m, ImuSample):
            if imu:
                estimator.update_imu(m)
            continue
        if not isinstance(m, ViconMarkers):
            continue
        if occlude and t0 <= m.stamp_ns * 1e-9 < t1:
            pos = list(m.positions_ned_m)
            for j in occlude:
                pos[j] = (math.nan, math.nan, math.nan)
            m = dataclasses.replace(m, positions_ned_m=tuple(pos))
        est = estimator.update(m)
        if est is not None and m.stamp_ns in flight.truth:
            x, vg = flight.truth[m.stamp_ns]
            rows.append((m.stamp_ns * 1e-9, est, x, vg))
    return rows


# ----------------------------------------------------------------------------------------------
# Rigid fit and noise-free exactness


def test_fit_pose_is_exact_for_noise_free_markers_and_handles_the_centroid_offset() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        rpy = rng.uniform([-math.pi, -1.4, -math.pi], [math.pi, 1.4, math.pi])
        p = rng.uniform(-10, 10, 3)
        world = p + BODY @ R_world_body(*rpy).T
        fit = fit_pose(BODY, world)
        np.testing.assert_allclose(fit.position_ned_m, p, atol=1e-12)
        np.testing.assert_allclose(fit.R_world_body, R_world_body(*rpy), atol=1e-12)
        assert abs(np.linalg.det(fit.R_world_body) - 1.0) < 1e-12  # a rotation, never a reflection
        assert fit.rms_residual_m < 1e-12
    # the body origin (centre of volume) is not the marker centroid: the fit still returns the CV
    assert np.linalg.norm(BODY.mean(axis=0)) > 0.4


def test_noise_free_markers_give_the_exact_pose_from_the_first_frame_and_when_moving() -> None:
    est = ViconEstimator()
    first = est.update(frame(0, (1.0, -2.0, -1.5), (0.05, -0.29, 2.0)))
    assert first is not None
    np.testing.assert_allclose(first.position_ned_m, (1.0, -2.0, -1.5), atol=1e-12)
    assert angle_between(first.attitude_rpy_rad, (0.05, -0.29, 2.0)) < 1e-9
    # constant velocity and constant body rate (the filter's own model): converges to exact
    est = ViconEstimator()
    v = np.array([0.8, -0.3, 0.1])
    w_body = np.array([0.02, -0.05, 0.2])
    R0 = R_world_body(0.05, -0.29, 0.3)
    for k in range(400):
        t = 0.01 * k
        ang = w_body * t
        theta = float(np.linalg.norm(ang))
        R = R0
        if theta > 0.0:
            K = np.array([[0, -ang[2], ang[1]], [ang[2], 0, -ang[0]], [-ang[1], ang[0], 0]]) / theta
            R = R0 @ (np.eye(3) + math.sin(theta) * K + (1 - math.cos(theta)) * (K @ K))
        e = est.update(frame(round(t * 1e9), np.array([1.0, 2.0, -1.0]) + v * t, euler_from_R_world_body(R)))
    assert e is not None and e.healthy
    np.testing.assert_allclose(e.position_ned_m, np.array([1.0, 2.0, -1.0]) + v * 3.99, atol=1e-6)
    np.testing.assert_allclose(e.velocity_ned_m_s, v, atol=1e-5)
    np.testing.assert_allclose(e.rates_frd_rad_s, w_body, atol=1e-5)
    assert all(math.isnan(c) for c in e.wind_ned_m_s)  # wind is not observable from markers
    assert e.source == "vicon"


# ----------------------------------------------------------------------------------------------
# Accuracy on an emulated flight


def test_flight_accuracy_with_the_emulators_millimetre_noise(flight: Flight) -> None:
    rows = [r for r in fly(flight, ViconEstimator()) if r[0] > 1.0]
    pos = np.array([np.subtract(e.position_ned_m, x[6:9]) for _, e, x, _ in rows])
    vel = np.array([np.subtract(e.velocity_ned_m_s, vg) for _, e, _, vg in rows])  # ground velocity, with wind
    rate = np.array([np.subtract(e.rates_frd_rad_s, x[3:6]) for _, e, x, _ in rows])
    att = np.array([angle_between(e.attitude_rpy_rad, x[9:12]) for _, e, x, _ in rows])
    pos_rms = np.sqrt(np.mean(pos**2, axis=0))
    vel_rms = np.sqrt(np.mean(vel**2, axis=0))
    assert pos_rms.max() < 0.002, pos_rms
    assert vel_rms.max() < 0.02, vel_rms
    assert np.sqrt(np.mean(rate**2, axis=0)).max() < 0.02
    assert np.sqrt(np.mean(att**2)) < 0.002
    assert all(e.healthy for _, e, _, _ in rows)
    # the reported σ is of the size of the error
    std = np.array([e.position_std_m for _, e, _, _ in rows]).mean(axis=0)
    assert np.all(std > 0.3 * pos_rms) and np.all(std < 3.0 * pos_rms)


@pytest.mark.parametrize("marker", [0, 1, 2])
def test_one_marker_occluded_for_2_s_degrades_gracefully(flight: Flight, marker: int) -> None:
    # with the gyro (the emulator's IMU) the rotation about the two markers' line is held
    rows = [r for r in fly(flight, ViconEstimator(), imu=True, occlude=(marker,), t0=45.0, t1=47.0)
            if 45.0 <= r[0] < 47.5]
    err = np.array([np.linalg.norm(np.subtract(e.position_ned_m, x[6:9])) for _, e, x, _ in rows])
    assert all(e.healthy for _, e, _, _ in rows)
    assert err.max() < 0.01, err.max()
    # markers only: that rotation is extrapolated at constant rate; still healthy, the covariance
    # grows with it and covers the error
    est = ViconEstimator()
    rows = [r for r in fly(flight, est, occlude=(marker,), t0=45.0, t1=47.0) if 45.0 <= r[0] < 47.5]
    err = np.array([np.linalg.norm(np.subtract(e.position_ned_m, x[6:9])) for _, e, x, _ in rows])
    std = np.array([np.linalg.norm(e.position_std_m) for _, e, _, _ in rows])
    assert all(e.healthy for _, e, _, _ in rows)
    assert err.max() < 0.03, err.max()
    assert np.all(err <= 3.0 * std + 0.002)
    before = np.linalg.norm(rows[0][1].position_std_m)
    assert std.max() > 5 * before  # larger covariance reported while degraded
    assert est.stats.updates_two_markers == 200


def test_all_markers_occluded_turns_unhealthy_after_the_timeout_and_recovers(flight: Flight) -> None:
    est = ViconEstimator(ViconEstimatorConfig(coast_timeout_s=0.5))
    rows = fly(flight, est, occlude=(0, 1, 2), t0=30.0, t1=32.0)
    during = [(t, e) for t, e, _, _ in rows if 30.0 <= t < 32.0]
    assert all(e.healthy for t, e in during if t < 30.0 + 0.49)
    assert not any(e.healthy for t, e in during if t > 30.0 + 0.51)
    stds = [max(e.position_std_m) for _, e in during]
    assert stds[-1] > 10 * stds[0]  # coasting: covariance grows
    after = [(t, e, x) for t, e, x, _ in rows if t >= 32.0]
    assert all(e.healthy for t, e, _ in after if t > 32.1)  # re-acquired by the rigid fit
    err = [np.linalg.norm(np.subtract(e.position_ned_m, x[6:9])) for t, e, x in after if t > 32.1]
    assert max(err) < 0.005
    assert est.stats.all_occluded == 200 and est.stats.initialisations == 2


# ----------------------------------------------------------------------------------------------
# Rejection and gating


def test_out_of_order_duplicate_and_malformed_frames_are_rejected_and_counted() -> None:
    est = ViconEstimator()
    assert est.update(frame(10_000_000, (0, 0, -1), (0, 0, 0))) is not None
    assert est.update(frame(20_000_000, (0, 0, -1), (0, 0, 0))) is not None
    assert est.update(frame(15_000_000, (5, 5, -1), (0, 0, 0))) is None  # out of order
    assert est.update(frame(20_000_000, (5, 5, -1), (0, 0, 0))) is None  # duplicate stamp
    bad_names = dataclasses.replace(frame(30_000_000, (0, 0, -1), (0, 0, 0)), marker_names=("a", "b", "c"))
    assert est.update(bad_names) is None
    inf = frame(40_000_000, (0, 0, -1), (0, 0, 0))
    inf = dataclasses.replace(inf, positions_ned_m=((math.inf, 0.0, 0.0), *inf.positions_ned_m[1:]))
    assert est.update(inf) is None
    assert est.stats.rejected_stamp == 2 and est.stats.rejected_malformed == 2
    # an all-NaN frame is an occlusion, not an error: coasts
    e = est.update(frame(50_000_000, (0, 0, -1), (0, 0, 0), occluded=(0, 1, 2)))
    assert e is not None and est.stats.all_occluded == 1 and est.stats.coasted == 1
    # markers in another order or with extra markers are matched by name
    f = frame(60_000_000, (0, 0, -1), (0, 0, 0))
    shuffled = ViconMarkers(f.stamp_ns, f.frame_number, ("extra", *NAMES[::-1]),
                            ((9.0, 9.0, 9.0), *f.positions_ned_m[::-1]))
    e = est.update(shuffled)
    assert e is not None and np.allclose(e.position_ned_m, (0, 0, -1), atol=1e-6)
    # a marker with one NaN component is occluded (as if all three were NaN): a two-marker update, no outlier
    f = frame(70_000_000, (0, 0, -1), (0, 0, 0))
    half = dataclasses.replace(f, positions_ned_m=((0.0, math.nan, 0.0), *f.positions_ned_m[1:]))
    full, two = est.stats.updates_full, est.stats.updates_two_markers
    e = est.update(half)
    assert e is not None and est.stats.updates_two_markers == two + 1 and est.stats.updates_full == full
    assert est.stats.markers_rigid_outliers == 0 and est.stats.rejected_malformed == 2
    # not three numbers a marker: malformed
    two_numbers: Any = (0.0, 0.0)  # deliberately not a Vec3
    short = dataclasses.replace(f, stamp_ns=80_000_000, positions_ned_m=(two_numbers, *f.positions_ned_m[1:]))
    assert est.update(short) is None and est.stats.rejected_malformed == 3


def test_a_marker_jump_of_many_sigma_is_rejected() -> None:
    rng = np.random.default_rng(1)
    est = ViconEstimator()
    for k in range(100):
        e = est.update(frame(k * 10_000_000, (1.0, 1.0, -2.0), (0.0, -0.29, 0.5), 0.001, rng))
    f = frame(100 * 10_000_000, (1.0, 1.0, -2.0), (0.0, -0.29, 0.5), 0.001, rng)
    jumped = list(f.positions_ned_m)
    jumped[1] = tuple(np.add(jumped[1], (0.05, -0.03, 0.02)))  # 6 cm: ~60 σ
    e = est.update(dataclasses.replace(f, positions_ned_m=tuple(jumped)))
    assert e is not None and e.healthy
    assert np.linalg.norm(np.subtract(e.position_ned_m, (1.0, 1.0, -2.0))) < 0.002
    assert est.stats.markers_rigid_outliers == 1
    # a marker that stays consistent with the rigid body but all markers disagree with the
    # prediction (the body really moved): re-acquired after reacquire_frames frames
    for k in range(101, 101 + CFG.reacquire_frames + 1):
        e = est.update(frame(k * 10_000_000, (1.5, 1.0, -2.0), (0.0, -0.29, 0.5), 0.001, rng))
    assert e is not None and np.linalg.norm(np.subtract(e.position_ned_m, (1.5, 1.0, -2.0))) < 0.005


def test_estimate_at_extrapolates_without_changing_the_filter_and_predict_advances() -> None:
    est = ViconEstimator()
    for k in range(50):
        est.update(frame(k * 10_000_000, (0.01 * k, 0.0, -1.0), (0.0, 0.0, 0.0)))
    t_last = 49 * 10_000_000
    ahead = est.estimate_at(t_last + 100_000_000)
    assert ahead is not None and abs(ahead.position_ned_m[0] - (0.49 + 0.1)) < 1e-3  # 1 m/s × 0.1 s
    again = est.estimate_at(t_last + 100_000_000)
    assert again == ahead  # pure
    with pytest.raises(ValueError):
        est.estimate_at(t_last - 1)
    p = est.predict(t_last + 2_000_000_000)  # 2 s without a frame: coasting beyond the timeout
    assert p is not None and not p.healthy
    assert ViconEstimator().estimate_at(0) is None  # not initialised


def test_config_is_validated_with_clear_messages() -> None:
    with pytest.raises(ValueError, match="marker_names"):
        ViconEstimator(ViconEstimatorConfig(marker_names=("a", "b")))
    with pytest.raises(ValueError, match="non-collinear"):
        ViconEstimator(ViconEstimatorConfig(marker_positions_frd_m=((0, 0, 0), (1, 0, 0), (2, 0, 0))))
    with pytest.raises(ValueError, match="gate_sigma"):
        ViconEstimator(ViconEstimatorConfig(gate_sigma=0.0))
    cfg = ViconEstimatorConfig.from_vicon(ViconConfig(noise_m=0.002))
    assert cfg.marker_noise_m == 0.002 and cfg.marker_names == ViconConfig().marker_names


def test_body_rates_are_body_frame_and_attitude_matches_truth_convention() -> None:
    est = ViconEstimator()
    rpy = (0.1, -0.29, 1.0)
    e = est.update(frame(0, (0, 0, -1), rpy))
    assert e is not None
    np.testing.assert_allclose(R_body_world(*e.attitude_rpy_rad), R_body_world(*rpy), atol=1e-12)
