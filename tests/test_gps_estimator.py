"""Outdoor estimator (GPS + IMU + altimeter) against the emulated plant's true state."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from blimp.wire import AltimeterSample, GpsFix, ImuSample, MagnetometerSample
from controllers.base import estimate_from_state, position_reference
from controllers.registry import build_controller
from gcs.gps_estimator import GpsImuConfig, GpsImuEstimator
from plant_emulator.sim import PlantConfig, PlantSimulator

log = logging.getLogger(__name__)
HOME = (47.397742, 8.545594, 488.0)
"""The emulator's home (plant_emulator.sensors.HomeConfig), pinned as the NED origin."""


def _feed(est: GpsImuEstimator, m: object, magnetometer: bool = True) -> None:
    """One emulator message to the estimator's update for its sensor (VICON and the rest: ignored; the
    magnetometer too with ``magnetometer=False``)."""
    if isinstance(m, ImuSample):
        est.update_imu(m)
    elif isinstance(m, GpsFix):
        est.update_gps(m)
    elif isinstance(m, AltimeterSample):
        est.update_altimeter(m)
    elif isinstance(m, MagnetometerSample) and magnetometer:
        est.update_magnetometer(m)


def test_tracks_a_flight_from_gps_imu_and_altimeter() -> None:
    sim = PlantSimulator(PlantConfig(seed=5))
    pid = build_controller("pid")
    est = GpsImuEstimator(GpsImuConfig(home=HOME))
    force = np.zeros(3)
    errs: list[tuple[float, float, float, float]] = []
    for k in range(600):  # 60 s: 2 s on the ground, then up to 2 m and 4 m north
        chunk = sim.advance(force, 10)
        for m in chunk.messages:
            _feed(est, m, magnetometer=False)
        x = sim.state
        t_s = (k + 1) * 0.1
        if t_s > 2.0:
            ref = position_reference(4.0 if t_s > 20 else 0.0, 0.0, 2.0)
            force = pid.step(estimate_from_state(x), ref, 0.1).force_body_n  # flown on truth
        e = est.estimate_at(sim.t_ns)
        if e is not None and t_s > 10.0:
            assert e.healthy and e.source == "gps_imu"
            errs.append((math.dist(e.position_ned_m[:2], x[6:8]), abs(e.position_ned_m[2] - x[8]),
                         max(abs(e.attitude_rpy_rad[0] - x[9]), abs(e.attitude_rpy_rad[1] - x[10])),
                         abs(math.remainder(e.attitude_rpy_rad[2] - x[11], math.tau))))
    a = np.array(errs)
    log.info("p95 horizontal %.2f m, height %.3f m, tilt %.2f deg, yaw max %.2f deg",
             np.percentile(a[:, 0], 95), np.percentile(a[:, 1], 95), math.degrees(np.percentile(a[:, 2], 95)),
             math.degrees(a[:, 3].max()))
    assert len(a) > 400
    # GPS: 1 m white + 1.5 m correlated horizontal error; the altimeter makes height good
    assert np.percentile(a[:, 0], 95) < 4.0
    assert np.percentile(a[:, 1], 95) < 0.15
    assert np.percentile(a[:, 2], 95) < math.radians(2.0) and a[:, 2].max() < math.radians(5.0)  # tilt
    assert a[:, 3].max() < math.radians(5.0)  # gyro-only yaw after the bias calibration, over 50 s


def test_health_and_rejection() -> None:
    est = GpsImuEstimator(GpsImuConfig(bias_calibration_s=0.0, gps_timeout_s=1.0, home=HOME))
    assert est.estimate_at(0) is None
    assert not est.update_gps(GpsFix(0, 0, 2, 47.4, 8.5, 488.0, (0.0, 0.0, 0.0), 1.0, 2.0, 8))  # 2-D fix
    for k in range(1, 20):
        est.update_imu(ImuSample(k * 10_000_000, (0.0, 0.0, 0.0), (0.0, 0.0, -9.80665)))
    assert est.update_gps(GpsFix(190_000_000, 0, 3, 47.397742, 8.545594, 490.0, (0.0, 0.0, 0.0), 1.0, 2.0, 8))
    e = est.estimate_at(190_000_000)
    assert e is not None and e.healthy and e.position_ned_m == pytest.approx((0.0, 0.0, -2.0), abs=1e-6)
    late = est.estimate_at(1_300_000_000)
    assert late is not None and not late.healthy  # GPS and IMU silent
    assert not est.update_imu(ImuSample(10_000_000, (0.0, 0.0, 0.0), (0.0, 0.0, -9.8)))  # out of order
    with pytest.raises(ValueError, match="gps_timeout_s"):
        GpsImuEstimator(GpsImuConfig(gps_timeout_s=0.0))


def test_a_gps_jump_is_refused_and_a_gap_is_flagged_then_recovered() -> None:
    """Issue 6's sensor faults: a 30 m GPS jump is refused (not followed), a 6 s GPS outage turns the
    estimate unhealthy (the supervisor then holds / fails safe) and it recovers when fixes return."""
    import dataclasses

    sim = PlantSimulator(PlantConfig(seed=6))
    pid = build_controller("pid")
    est = GpsImuEstimator(GpsImuConfig(home=HOME))
    force = np.zeros(3)
    rows: list[tuple[float, float, bool, float]] = []  # t, north error, healthy, north sigma
    for k in range(450):
        chunk = sim.advance(force, 10)
        t_s = (k + 1) * 0.1
        for m in chunk.messages:
            if isinstance(m, ImuSample):
                est.update_imu(m)
            elif isinstance(m, GpsFix):
                t_fix = m.valid_at_ns * 1e-9
                if 28.0 <= t_fix < 34.0:
                    continue  # outage
                if abs(t_fix - 20.0) < 0.1:
                    m = dataclasses.replace(m, lat_deg=m.lat_deg + math.degrees(30.0 / 6378137.0))  # jump north
                est.update_gps(m)
            elif isinstance(m, AltimeterSample):
                est.update_altimeter(m)
        if t_s > 2.0:
            force = pid.step(estimate_from_state(sim.state), position_reference(0.0, 0.0, 2.0), 0.1).force_body_n
        e = est.estimate_at(sim.t_ns)
        if e is not None and t_s > 10.0:
            rows.append((t_s, e.position_ned_m[0] - sim.state[6], e.healthy, e.position_std_m[0]))
    assert est.gps_refused >= 1 and "GPS innovation" in est.last_refusal
    assert max(abs(r[1]) for r in rows if 20.0 <= r[0] <= 22.0) < 4.0  # not pulled 30 m north
    gap = [r for r in rows if 31.0 <= r[0] <= 34.0]
    assert gap and not any(r[2] for r in gap)  # stale GPS flagged
    assert gap[-1][3] > gap[0][3]  # and the reported uncertainty grows while coasting
    after = [r for r in rows if r[0] >= 36.0]
    assert after and all(r[2] for r in after) and max(abs(r[1]) for r in after) < 4.0


def _fly_heading(yaw_deg: float, config: GpsImuConfig, seconds: float = 40.0, seed: int = 7) -> np.ndarray:
    """Sit 2 s on the ground at ``yaw_deg``, then hover and turn 90° on the PID (flown on truth); the yaw
    error of the estimate (rad) every 0.1 s after the first 3 s."""
    sim = PlantSimulator(PlantConfig(seed=seed, initial_yaw_deg=yaw_deg))
    pid = build_controller("pid")
    est = GpsImuEstimator(config)
    force = np.zeros(3)
    errs = []
    for k in range(round(seconds * 10)):
        for m in sim.advance(force, 10).messages:
            _feed(est, m)
        t_s = (k + 1) * 0.1
        x = sim.state
        if t_s > 2.0:
            turn = math.radians(yaw_deg + (90.0 if t_s > 15.0 else 0.0))
            force = pid.step(estimate_from_state(x), position_reference(0.0, 0.0, 2.0, yaw_rad=turn), 0.1).force_body_n
        e = est.estimate_at(sim.t_ns)
        if e is not None and t_s > 3.0:
            errs.append(abs(math.remainder(e.attitude_rpy_rad[2] - x[11], math.tau)))
    return np.array(errs)


def test_the_magnetometer_gives_the_yaw_from_any_start_heading() -> None:
    """Outdoors the hull starts at whatever heading it was walked out at: the magnetometer (declination and
    the calibrated hard-iron offset taken off) sets the yaw and keeps it through a 90° turn; without it the
    yaw starts at 0 and stays wrong by the start heading."""
    for yaw_deg in (122.6, -75.0):
        err = _fly_heading(yaw_deg, GpsImuConfig(home=HOME))
        assert len(err) > 300
        assert np.degrees(err.max()) < 3.0, (yaw_deg, np.degrees(err.max()))  # measured 0.6-0.7°
        assert np.degrees(np.percentile(err, 50)) < 1.0  # measured 0.3-0.4°
    blind = _fly_heading(122.6, GpsImuConfig(use_magnetometer=False, home=HOME), seconds=10.0)
    assert np.degrees(np.median(blind)) > 100.0  # the gyro alone: wrong by the start heading
    # the hard-iron offset left in (no compass calibration): off by about 10°, and so the calibration matters
    raw = _fly_heading(122.6, GpsImuConfig(mag_hard_iron_frd_gauss=(0.0, 0.0, 0.0), home=HOME), seconds=15.0)
    assert 4.0 < np.degrees(np.median(raw)) < 20.0


def test_a_disturbed_or_vertical_field_is_refused_and_a_level_reading_gives_declination() -> None:
    est = GpsImuEstimator(GpsImuConfig(bias_calibration_s=0.0, home=HOME))
    est.rpy[:] = 0.0
    strength = 0.48
    level = (strength * math.cos(math.radians(63.5)), 0.0, strength * math.sin(math.radians(63.5)))
    off = np.asarray(GpsImuConfig().mag_hard_iron_frd_gauss)
    # magnetic north on the nose, declination 3° east: true yaw 3°
    assert est.update_magnetometer(MagnetometerSample(1, tuple((np.asarray(level) + off).tolist())))
    assert math.degrees(est.rpy[2]) == pytest.approx(3.0, abs=1e-6)
    # a reading twice as strong (a steel beam, a motor at full current) is refused and counted
    assert not est.update_magnetometer(MagnetometerSample(2, tuple((2 * np.asarray(level) + off).tolist())))
    assert est.mag_refused == 1 and est.mag_used == 1
    # a field with (almost) no horizontal part gives no heading
    assert est.magnetic_heading((0.0 + off[0], 0.0 + off[1], strength + off[2])) is None
    with pytest.raises(ValueError, match="declination_deg"):
        GpsImuConfig(declination_deg=400.0).validate()


def test_on_the_ground_the_estimate_stays_on_the_ground_and_the_biases_are_learnt() -> None:
    """Outdoors the hull rests on the field before lift-off. The GPS's height alone (2 m white noise) put the
    estimate 1-2 m underground, which breached the geofence at arming; the altimeter's "too close" readings
    (nearer than its 0.2 m minimum range) hold it on the ground. In flight the one error-state filter learns the
    IMU's biases (the emulator's truth), and its tilt, corrected through the GPS velocity and the magnetometer's
    whole field, is better than the accelerometer-levelling it replaced (p95 1.4° there)."""
    sim = PlantSimulator(PlantConfig(seed=11, initial_yaw_deg=40.0))
    pid = build_controller("pid")
    est = GpsImuEstimator(GpsImuConfig(home=HOME))
    force = np.zeros(3)
    ground, tilt = [], []
    for k in range(450):  # 15 s on the ground, then 30 s up to 2 m
        for m in sim.advance(force, 10).messages:
            _feed(est, m)
        t_s, x = (k + 1) * 0.1, sim.state
        if t_s > 15.0:
            force = pid.step(estimate_from_state(x), position_reference(0.0, 0.0, 2.0, yaw_rad=math.radians(40.0)),
                             0.1).force_body_n
        e = est.estimate_at(sim.t_ns)
        if e is not None and 2.0 < t_s <= 15.0:
            ground.append(e.position_ned_m[2] - x[8])
        if e is not None and t_s > 20.0:
            tilt.append(max(abs(e.attitude_rpy_rad[0] - x[9]), abs(e.attitude_rpy_rad[1] - x[10])))
    assert len(ground) > 120 and est.ground_constraints > 100
    assert max(abs(g) for g in ground) < 0.2, max(ground, key=abs)  # measured 0.09 m (GPS alone: 0.6-2 m)
    assert np.percentile(np.degrees(tilt), 95) < 1.0  # measured 0.4°
    imu = sim.sensors.imu
    assert imu is not None
    assert np.abs(est.gyro_bias - imu.gyro_bias_rad_s).max() < 0.001  # rad/s, of biases up to 0.005
    assert abs(est.accel_bias[2] - imu.accel_bias_m_s2[2]) < 0.03  # the vertical one: GPS and altimeter see it


def test_a_lost_attitude_is_re_levelled_and_persistently_refused_fixes_reset_the_position() -> None:
    """A jolt the gyro did not follow (the emulator's floor levels a landing hull at once; a real one saturates the
    gyro): with the attitude 150° out, the accelerometer at rest disagreed for good and the filter ran off to
    kilometres. It re-levels within ``reset_after_s`` and takes the yaw from the next magnetometer reading. And
    fixes refused by the gate for ``gps_reset_s`` (the estimate was wrong, not the GPS) restart the position."""
    import dataclasses

    sim = PlantSimulator(PlantConfig(seed=12, initial_yaw_deg=-70.0))
    est = GpsImuEstimator(GpsImuConfig(home=HOME))
    shift = math.degrees(40.0 / 6378137.0)
    rows: list[tuple[float, float, float, float]] = []  # t, tilt error, yaw error, north error
    for k in range(400):  # 40 s at rest on the ground
        t_s = (k + 1) * 0.1
        for m in sim.advance(np.zeros(3), 10).messages:
            if isinstance(m, GpsFix) and m.valid_at_ns * 1e-9 >= 25.0:  # from 25 s every fix 40 m north of the last
                m = dataclasses.replace(m, lat_deg=m.lat_deg + shift)
            _feed(est, m)
        if abs(t_s - 10.0) < 1e-9:  # the jolt: the filter's attitude rolled 150° away from the truth
            est.R = est.R @ np.array([[1.0, 0.0, 0.0], [0.0, math.cos(2.618), -math.sin(2.618)],
                                      [0.0, math.sin(2.618), math.cos(2.618)]])
        x, e = sim.state, est.estimate_at(sim.t_ns)
        if e is not None:
            rows.append((t_s, max(abs(math.remainder(e.attitude_rpy_rad[i] - x[9 + i], math.tau)) for i in (0, 1)),
                         abs(math.remainder(e.attitude_rpy_rad[2] - x[11], math.tau)), e.position_ned_m[0] - x[6]))
    a = np.array(rows)
    after_jolt = a[(a[:, 0] > 12.5) & (a[:, 0] < 25.0)]
    assert est.resets[:1] == ["tilt"]
    assert math.degrees(after_jolt[:, 1].max()) < 2.0  # level again 2.5 s after the jolt
    assert math.degrees(after_jolt[:, 2].max()) < 5.0  # the yaw from the magnetometer again
    assert np.abs(after_jolt[:, 3]).max() < 4.0  # and the position never ran off
    assert "gps" in est.resets
    followed = a[a[:, 0] > 32.0]  # 25 s + the 5 s of refusals + margin: on the new fixes
    assert np.abs(followed[:, 3] - 40.0).max() < 4.0
