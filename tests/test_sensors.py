"""Sensor models: rates, noise statistics, latency, geometry, occlusions, ranges, determinism."""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import TypeVar

import numpy as np
import pytest

from blimp.config import ConfigError, load
from blimp.frames import R_world_body, geodetic_to_ned
from blimp.model import AirshipModel
from blimp.wire import AltimeterSample, GpsFix, ImuSample, ViconMarkers, encode
from plant_emulator.kernel_support import normal_stream
from plant_emulator.sensors import (
    Altimeter,
    AltimeterConfig,
    GpsConfig,
    GpsSensor,
    HomeConfig,
    ImuConfig,
    ImuSensor,
    MagnetometerConfig,
    SensorsConfig,
    SensorSuite,
    ViconConfig,
    ViconSensor,
    step_stamp_ns,
)
from plant_emulator.sim import PlantConfig, PlantSimulator
from plant_emulator.wind import GustConfig, WindConfig

DT = 0.01
HOME = HomeConfig()

QUIET = SensorsConfig(
    vicon=ViconConfig(noise_m=0.0, occlusion_start_probability=0.0),
    imu=ImuConfig(gyro_noise_rad_s=0.0, gyro_bias_rad_s=0.0, gyro_bias_walk_rad_s2_sqrt_hz=0.0,
                  accel_noise_m_s2=0.0, accel_bias_m_s2=0.0, accel_bias_walk_m_s3_sqrt_hz=0.0),
    gps=GpsConfig(horizontal_noise_m=0.0, horizontal_correlated_sigma_m=0.0, vertical_noise_m=0.0,
                  velocity_noise_m_s=0.0, dropout_probability=0.0),
    altimeter=AltimeterConfig(noise_m=0.0, dropout_probability=0.0),
)
"""All sensors without noise, bias or dropouts: readings equal the truth."""


def synthetic_truth(n: int, k0: int = 0) -> tuple[np.ndarray, ...]:
    """A smooth flight (circle, climbing and tilting) sampled at steps k0..k0+n-1."""
    k = np.arange(k0, k0 + n, dtype=np.int64)
    t = k * DT
    x = np.zeros((n, 12))
    x_dot = np.zeros((n, 12))
    x[:, 0] = 0.5
    x[:, 3:6] = np.column_stack([0.05 * np.cos(0.5 * t), -0.015 * np.sin(0.3 * t), np.full(n, 0.1)])
    x[:, 6] = 5.0 * np.cos(0.1 * t)
    x[:, 7] = 5.0 * np.sin(0.1 * t)
    x[:, 8] = -3.0 - 0.5 * np.sin(0.2 * t)
    x[:, 9] = 0.1 * np.sin(0.5 * t)
    x[:, 10] = 0.05 * np.cos(0.3 * t)
    x[:, 11] = 0.1 * t
    x_dot[:, 6] = -0.5 * np.sin(0.1 * t)
    x_dot[:, 7] = 0.5 * np.cos(0.1 * t)
    x_dot[:, 8] = -0.1 * np.cos(0.2 * t)
    sf = np.tile([0.1, 0.0, -9.81], (n, 1))
    wind = np.zeros((n, 3))
    return k, x, x_dot, sf, wind


T = TypeVar("T")


def of_type(messages: list, cls: type[T]) -> list[T]:
    return [m for m in messages if isinstance(m, cls)]


def encoded(messages: list) -> list[bytes]:
    """Wire bytes (NaN-safe comparison: NaN encodes as null)."""
    return [encode(m) for m in messages]


# ----------------------------------------------------------------------------------------------
# rates and ordering


def test_rates_over_sixty_seconds() -> None:
    cfg = dataclasses.replace(SensorsConfig(), gps=GpsConfig(dropout_probability=0.0))
    suite = SensorSuite(cfg, HOME, DT, seed=1)
    msgs = suite.sample(*synthetic_truth(6000))
    assert len(of_type(msgs, ViconMarkers)) == 6000
    assert len(of_type(msgs, ImuSample)) == 6000
    assert len(of_type(msgs, AltimeterSample)) == 600
    # 300 fixes are measured in [0, 60 s); the last (valid at 59.8 s) is output at 60.0 s, in the next chunk
    fixes = of_type(msgs, GpsFix)
    assert len(fixes) == 299
    later = of_type(suite.sample(*synthetic_truth(1, k0=6000)), GpsFix)
    assert [f.valid_at_ns for f in later] == [59_800_000_000]
    valid = [f.valid_at_ns for f in fixes + later]
    assert valid == [round(i * 0.2 * 1e9) for i in range(300)]
    stamps = [m.stamp_ns for m in msgs]
    assert stamps == sorted(stamps)
    assert [m.frame_number for m in of_type(msgs, ViconMarkers)] == list(range(6000))


def test_gps_dropouts_remove_fixes_at_the_configured_rate() -> None:
    cfg = SensorsConfig(gps=GpsConfig(rate_hz=10.0, dropout_probability=0.1))
    suite = SensorSuite(cfg, HOME, DT, seed=2)
    fixes = of_type(suite.sample(*synthetic_truth(60_000)), GpsFix)  # 6000 fixes measured
    lost = 6000 - len(fixes) - 2  # the last two are still in the latency buffer (if not dropped)
    assert lost == pytest.approx(600, abs=75)  # binomial std 23
    assert all(f.fix_type == 3 and f.satellites == 10 for f in fixes)


def test_sensor_rate_must_divide_the_physics_rate() -> None:
    cfg = SensorsConfig(altimeter=AltimeterConfig(rate_hz=30.0))
    with pytest.raises(ValueError, match=r"altimeter\.rate_hz"):
        SensorSuite(cfg, HOME, DT, seed=0)
    # a disabled sensor is not checked
    SensorSuite(SensorsConfig(altimeter=AltimeterConfig(enabled=False, rate_hz=30.0)), HOME, DT, seed=0)
    imu = SensorSuite(SensorsConfig(imu=ImuConfig(rate_hz=200.0)), HOME, 1 / 400, seed=0).imu
    assert imu is not None and imu.decimation == 2


def test_stamps_are_rounded_step_times() -> None:
    np.testing.assert_array_equal(step_stamp_ns([0, 1, 3, 100_000], 0.01),
                                  [0, 10_000_000, 30_000_000, 1_000_000_000_000])
    assert int(step_stamp_ns([7], 1 / 300)[0]) == round(7 * (1 / 300) * 1e9)


# ----------------------------------------------------------------------------------------------
# IMU


def test_imu_without_errors_reads_the_truth_of_a_simulated_flight() -> None:
    model = AirshipModel()
    x0 = np.zeros(12)
    x0[8] = -3.0
    cmd = np.tile([1.0, 0.5, -1.5], (500, 1))
    traj = model.simulate(x0, cmd, DT)
    imu = ImuSensor(QUIET.imu, DT, np.random.SeedSequence(0))
    k = np.arange(500, dtype=np.int64)
    msgs = of_type(imu.sample(k, traj.x, traj.x_dot, traj.specific_force_body_m_s2, np.zeros((500, 3))), ImuSample)
    np.testing.assert_array_equal([m.gyro_frd_rad_s for m in msgs], traj.x[:, 3:6])
    np.testing.assert_array_equal([m.accel_frd_m_s2 for m in msgs], traj.specific_force_body_m_s2)
    # the blimp is about 1.85 N heavy: it starts sinking, so the z specific force is a little above -g
    assert -9.81 < msgs[0].accel_frd_m_s2[2] < -9.0


def test_imu_noise_bias_and_random_walk_statistics() -> None:
    cfg = ImuConfig(gyro_noise_rad_s=0.01, gyro_bias_rad_s=0.0, gyro_bias_walk_rad_s2_sqrt_hz=0.0,
                    accel_noise_m_s2=0.05, accel_bias_m_s2=0.0, accel_bias_walk_m_s3_sqrt_hz=0.0)
    _, x, _, sf, _ = synthetic_truth(20_000)
    gyro, accel = ImuSensor(cfg, DT, np.random.SeedSequence(3)).measure(x, sf)
    np.testing.assert_allclose((gyro - x[:, 3:6]).std(axis=0), 0.01, rtol=0.1)
    np.testing.assert_allclose((accel - sf).std(axis=0), 0.05, rtol=0.1)
    np.testing.assert_allclose((gyro - x[:, 3:6]).mean(axis=0), 0.0, atol=0.001)

    # turn-on bias: drawn per seed with the configured spread
    biased = ImuConfig(gyro_bias_rad_s=0.02, accel_bias_m_s2=0.1)
    sensors = [ImuSensor(biased, DT, np.random.SeedSequence(s)) for s in range(400)]
    np.testing.assert_allclose(np.std([s.gyro_bias_rad_s for s in sensors]), 0.02, rtol=0.1)
    np.testing.assert_allclose(np.std([s.accel_bias_m_s2 for s in sensors]), 0.1, rtol=0.1)

    # random walk: increments of std walk·√dt per sample, so the bias spreads as walk·√t
    walk = ImuConfig(gyro_noise_rad_s=0.0, gyro_bias_rad_s=0.0, gyro_bias_walk_rad_s2_sqrt_hz=0.001,
                     accel_noise_m_s2=0.0, accel_bias_m_s2=0.0, accel_bias_walk_m_s3_sqrt_hz=0.02)
    gyro, accel = ImuSensor(walk, DT, np.random.SeedSequence(4)).measure(x, sf)
    np.testing.assert_allclose(np.diff(gyro - x[:, 3:6], axis=0).std(axis=0), 0.001 * math.sqrt(DT), rtol=0.1)
    np.testing.assert_allclose(np.diff(accel - sf, axis=0).std(axis=0), 0.02 * math.sqrt(DT), rtol=0.1)


def test_imu_rate_must_be_100_to_200_hz() -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        ImuConfig(rate_hz=50.0).validate()
    with pytest.raises(ValueError, match="rate_hz"):
        ImuConfig(rate_hz=250.0).validate()


# ----------------------------------------------------------------------------------------------
# VICON


def test_vicon_markers_without_noise_are_the_rotated_body_points() -> None:
    cfg = QUIET.vicon
    k, x, x_dot, sf, wind = synthetic_truth(3000)
    msgs = of_type(ViconSensor(cfg, DT, np.random.SeedSequence(0)).sample(k, x, x_dot, sf, wind), ViconMarkers)
    p_body = np.asarray(cfg.marker_positions_frd_m)
    assert msgs[0].marker_names == ("front", "left", "right")
    for m, xi in zip(msgs[::37], x[::37], strict=True):
        expected = (R_world_body(xi[9], xi[10], xi[11]) @ p_body.T).T + xi[6:9]
        np.testing.assert_allclose(m.positions_ned_m, expected, atol=1e-12)
    pos = np.array([m.positions_ned_m for m in msgs])
    for i, j in itertools.combinations(range(3), 2):
        np.testing.assert_allclose(np.linalg.norm(pos[:, i] - pos[:, j], axis=1),
                                   np.linalg.norm(p_body[i] - p_body[j]), atol=1e-12)


def test_vicon_noise_statistics() -> None:
    cfg = ViconConfig(noise_m=0.002, occlusion_start_probability=0.0)
    k, x, _, _, _ = synthetic_truth(10_000)
    noisy, _ = ViconSensor(cfg, DT, np.random.SeedSequence(1)).measure(k, x)
    clean, _ = ViconSensor(QUIET.vicon, DT, np.random.SeedSequence(1)).measure(k, x)
    err = (noisy - clean).reshape(-1, 3)
    np.testing.assert_allclose(err.std(axis=0), 0.002, rtol=0.1)
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=1e-4)


def test_vicon_occlusions_happen_at_the_configured_rate_and_give_nan() -> None:
    p, mean_s = 0.002, 0.2
    cfg = ViconConfig(occlusion_start_probability=p, occlusion_mean_duration_s=mean_s)
    n = 60_000  # ten minutes
    k, x, x_dot, sf, wind = synthetic_truth(n)
    pos, frames = ViconSensor(cfg, DT, np.random.SeedSequence(5)).measure(k, x)
    np.testing.assert_array_equal(frames, k)
    nan = np.isnan(pos)
    assert (nan.all(axis=2) == nan.any(axis=2)).all()  # a marker is lost whole, never one axis
    occluded = nan[:, :, 0]
    mean_frames = mean_s * cfg.rate_hz
    expected_fraction = p * mean_frames / (1 + p * mean_frames)
    assert occluded.mean() == pytest.approx(expected_fraction, rel=0.25)
    starts = occluded[1:] & ~occluded[:-1]
    visible_frames = (~occluded[:-1]).sum()
    assert starts.sum() == pytest.approx(p * visible_frames, rel=0.2)  # about 350 events
    assert occluded.sum() / starts.sum() == pytest.approx(mean_frames, rel=0.2)
    assert np.isfinite(pos[~occluded]).all()
    # in the messages, occluded markers are NaN triples
    msgs = of_type(ViconSensor(cfg, DT, np.random.SeedSequence(5)).sample(k[:6000], x[:6000], x_dot[:6000],
                                                                         sf[:6000], wind[:6000]), ViconMarkers)
    lost = [(i, j) for i, m in enumerate(msgs) for j, q in enumerate(m.positions_ned_m) if math.isnan(q[0])]
    assert lost and all(all(math.isnan(c) for c in msgs[i].positions_ned_m[j]) for i, j in lost)
    assert len(lost) == occluded[:6000].sum()


# ----------------------------------------------------------------------------------------------
# GPS


def test_gps_latency_and_fix_reflects_the_position_at_valid_at() -> None:
    model = AirshipModel()
    x0 = np.zeros(12)
    x0[8] = -3.0
    traj = model.simulate(x0, np.tile([4.0, 2.0, -2.5], (1000, 1)), DT)
    k = np.arange(1000, dtype=np.int64)
    gps = GpsSensor(QUIET.gps, HOME, DT, np.random.SeedSequence(0))
    fixes = of_type(gps.sample(k, traj.x, traj.x_dot, traj.specific_force_body_m_s2, np.zeros((1000, 3))), GpsFix)
    assert len(fixes) == 49  # 50 measured in 10 s, the last one still in the receiver
    for fix in fixes:
        assert isinstance(fix, GpsFix)
        assert fix.stamp_ns - fix.valid_at_ns == 200_000_000
        i = round(fix.valid_at_ns / (DT * 1e9))
        ned = geodetic_to_ned(fix.lat_deg, fix.lon_deg, fix.alt_m, HOME.lat_deg, HOME.lon_deg, HOME.alt_m)
        np.testing.assert_allclose(ned, traj.x[i, 6:9], atol=1e-6)
        np.testing.assert_allclose(fix.vel_ned_m_s, traj.x_dot[i, 6:9], atol=1e-12)
    assert np.linalg.norm(traj.x[-1, 6:8]) > 1.0  # it did move, so the check above means something


def test_gps_noise_statistics() -> None:
    cfg = GpsConfig(horizontal_noise_m=1.0, horizontal_correlated_sigma_m=0.0, vertical_noise_m=2.0,
                    velocity_noise_m_s=0.1)
    n = 5000
    x = np.zeros((n, 12))
    x_dot = np.zeros((n, 12))
    pos, vel, kept = GpsSensor(cfg, HOME, DT, np.random.SeedSequence(1)).measure(x, x_dot)
    np.testing.assert_allclose(pos.std(axis=0), [1.0, 1.0, 2.0], rtol=0.1)
    np.testing.assert_allclose(vel.std(axis=0), 0.1, rtol=0.1)
    assert 1 - kept.mean() == pytest.approx(0.01, abs=0.005)


def test_gps_gauss_markov_error_is_stationary_and_correlated() -> None:
    cfg = GpsConfig(horizontal_noise_m=0.0, horizontal_correlated_sigma_m=1.5, vertical_noise_m=0.0,
                    vertical_correlated_sigma_m=3.0, correlation_time_s=60.0)
    n = 180_000  # ten hours of 5 Hz fixes, 600 correlation times
    pos, _, _ = GpsSensor(cfg, HOME, DT, np.random.SeedSequence(2)).measure(np.zeros((n, 12)), np.zeros((n, 12)))
    np.testing.assert_allclose(pos.std(axis=0), [1.5, 1.5, 3.0], rtol=0.1)
    lag = 300  # 60 s
    for axis in range(3):
        e = pos[:, axis] - pos[:, axis].mean()
        assert np.dot(e[:-lag], e[lag:]) / np.dot(e, e) == pytest.approx(math.exp(-1.0), abs=0.1)
    # stationary from the first fix: the spread over seeds of the first error is the configured sigma
    firsts = [GpsSensor(cfg, HOME, DT, np.random.SeedSequence(s)).measure(np.zeros((1, 12)), np.zeros((1, 12)))[0][0]
              for s in range(300)]
    np.testing.assert_allclose(np.std(firsts, axis=0), [1.5, 1.5, 3.0], rtol=0.15)


def test_gps_reports_accuracy_from_its_configuration() -> None:
    suite = SensorSuite(SensorsConfig(), HOME, DT, seed=0)
    fix = of_type(suite.sample(*synthetic_truth(100)), GpsFix)[0]
    assert fix.eph_m == pytest.approx(math.hypot(1.0, 1.5))
    assert fix.epv_m == pytest.approx(2.0)


# ----------------------------------------------------------------------------------------------
# altimeter


def _level_states(down_m: np.ndarray, roll_rad: float = 0.0, pitch_rad: float = 0.0) -> np.ndarray:
    x = np.zeros((down_m.shape[0], 12))
    x[:, 8] = down_m
    x[:, 9] = roll_rad
    x[:, 10] = pitch_rad
    return x


def test_altimeter_range_geometry_limits_and_tilt() -> None:
    alt = Altimeter(QUIET.altimeter, DT, np.random.SeedSequence(0))
    downs = np.array([-3.0, -0.1, -0.2, -7.0, -7.5, 0.0, 1.0])
    r = alt.measure(_level_states(downs))
    np.testing.assert_allclose(r[[0, 2, 3]], [3.0, 0.2, 7.0], atol=1e-12)
    assert np.isnan(r[4])  # beyond the maximum: no echo
    # nearer than the minimum (on the ground): "too close", a reading below the minimum range
    np.testing.assert_allclose(r[[1, 5, 6]], 0.1, atol=1e-12)
    # tilted: the beam is longer by 1 / (cos roll cos pitch) until about 30 degrees
    tilted = alt.measure(_level_states(np.full(1, -3.0), math.radians(20.0), math.radians(10.0)))
    assert tilted[0] == pytest.approx(3.0 / (math.cos(math.radians(20.0)) * math.cos(math.radians(10.0))))
    assert np.isnan(alt.measure(_level_states(np.full(1, -3.0), math.radians(35.0)))).all()
    assert np.isnan(alt.measure(_level_states(np.full(1, -3.0), 0.0, math.radians(-32.0)))).all()


def test_altimeter_noise_and_dropouts() -> None:
    cfg = AltimeterConfig(noise_m=0.01, dropout_probability=0.05)
    r = Altimeter(cfg, DT, np.random.SeedSequence(1)).measure(_level_states(np.full(10_000, -3.0)))
    good = r[np.isfinite(r)]
    assert np.isnan(r).mean() == pytest.approx(0.05, abs=0.01)
    assert good.std() == pytest.approx(0.01, rel=0.1)
    assert good.mean() == pytest.approx(3.0, abs=0.001)
    msgs = of_type(Altimeter(cfg, DT, np.random.SeedSequence(1)).sample(
        np.arange(100, dtype=np.int64), _level_states(np.full(100, -3.0)), np.zeros((100, 12)),
        np.zeros((100, 3)), np.zeros((100, 3))), AltimeterSample)
    assert len(msgs) == 10
    assert all(m.min_distance_m == 0.2 and m.max_distance_m == 7.0 for m in msgs)


# ----------------------------------------------------------------------------------------------
# determinism and chunking


def test_same_seed_same_messages_different_seed_different() -> None:
    truth = synthetic_truth(1000)
    a = encoded(SensorSuite(SensorsConfig(), HOME, DT, seed=9).sample(*truth))
    b = encoded(SensorSuite(SensorsConfig(), HOME, DT, seed=9).sample(*truth))
    c = encoded(SensorSuite(SensorsConfig(), HOME, DT, seed=10).sample(*truth))
    assert a == b
    assert len(a) == len(c) and a != c


def test_enabling_one_sensor_does_not_change_another() -> None:
    truth = synthetic_truth(1000)
    full = SensorSuite(SensorsConfig(), HOME, DT, seed=3).sample(*truth)
    no_gps_no_vicon = SensorsConfig(gps=GpsConfig(enabled=False), vicon=ViconConfig(enabled=False))
    some = SensorSuite(no_gps_no_vicon, HOME, DT, seed=3).sample(*truth)
    assert not of_type(some, GpsFix) and not of_type(some, ViconMarkers)
    assert encoded(of_type(some, ImuSample)) == encoded(of_type(full, ImuSample))
    assert encoded(of_type(some, AltimeterSample)) == encoded(of_type(full, AltimeterSample))


def test_chunking_invariance() -> None:
    cfg = SensorsConfig(vicon=ViconConfig(occlusion_start_probability=0.02),
                        gps=GpsConfig(dropout_probability=0.2, latency_s=0.37),
                        altimeter=AltimeterConfig(dropout_probability=0.2))
    k, x, x_dot, sf, wind = synthetic_truth(3000, k0=1)
    whole = encoded(SensorSuite(cfg, HOME, DT, seed=6).sample(k, x, x_dot, sf, wind))
    suite = SensorSuite(cfg, HOME, DT, seed=6)
    parts: list = []
    for lo, hi in [(0, 50), (50, 51), (51, 58), (58, 1333), (1333, 3000)]:
        parts += suite.sample(k[lo:hi], x[lo:hi], x_dot[lo:hi], sf[lo:hi], wind[lo:hi])
    assert encoded(parts) == whole
    # and the simple split of the brief
    suite = SensorSuite(cfg, HOME, DT, seed=6)
    split = suite.sample(k[:50], x[:50], x_dot[:50], sf[:50], wind[:50])
    split += suite.sample(k[50:], x[50:], x_dot[50:], sf[50:], wind[50:])
    assert encoded(split) == whole


def test_plant_output_is_the_same_however_time_is_chunked() -> None:
    # the whole plant (wind, model, sensors) in the air, bit for bit: one-step, control-period,
    # odd and long chunks
    gust = GustConfig(start_s=0.5, duration_s=1.0, amplitude_ned_m_s=(0.5, -0.3, 0.2))
    cfg = PlantConfig(initial_altitude_m=3.0, seed=5, sensors=SensorsConfig(
        vicon=ViconConfig(occlusion_start_probability=0.02), gps=GpsConfig(dropout_probability=0.2, latency_s=0.37)),
        wind=WindConfig(steady_ned_m_s=(1.0, 0.5, 0.0), gusts=(gust,), turbulence_sigma_m_s=0.3))
    runs = []
    for chunks in ([300], [1] * 300, [10] * 30, [7, 1, 13, 200, 79]):
        sim = PlantSimulator(cfg)
        out = [sim.advance([0.3, 0.1, -0.2], n) for n in chunks]
        runs.append((np.concatenate([c.x for c in out]), np.concatenate([c.wind_ned_m_s for c in out]),
                     encoded([m for c in out for m in c.messages])))
    for x, wind, msgs in runs[1:]:
        np.testing.assert_array_equal(x, runs[0][0])
        np.testing.assert_array_equal(wind, runs[0][1])
        assert msgs == runs[0][2]


def test_random_values_do_not_depend_on_the_block_size() -> None:
    reference = np.random.default_rng(3).standard_normal(1000)
    for block in (1, 7, 4096):
        stream = normal_stream(np.random.default_rng(3), block=block)
        values = [stream.take(n) for n in (1, 10, 0, 333, 656)]
        values.append(stream.reserve(0)[stream.pos:stream.pos])  # reserving nothing draws nothing
        np.testing.assert_array_equal(np.concatenate(values), reference)


def test_chunks_must_be_consecutive_steps() -> None:
    suite = SensorSuite(SensorsConfig(), HOME, DT, seed=0)
    k, x, x_dot, sf, wind = synthetic_truth(20)
    with pytest.raises(ValueError, match="consecutive"):
        suite.sample(k[::2], x[::2], x_dot[::2], sf[::2], wind[::2])
    suite = SensorSuite(SensorsConfig(), HOME, DT, seed=0)
    suite.sample(k[:10], x[:10], x_dot[:10], sf[:10], wind[:10])
    with pytest.raises(ValueError, match="continue the previous chunk"):
        suite.sample(k[11:], x[11:], x_dot[11:], sf[11:], wind[11:])
    with pytest.raises(ValueError, match="x must have shape"):
        SensorSuite(SensorsConfig(), HOME, DT, seed=0).sample(k, x[:, :9], x_dot, sf, wind)
    assert SensorSuite(SensorsConfig(), HOME, DT, seed=0).sample(k[:0], x[:0], x_dot[:0], sf[:0], wind[:0]) == []


# ----------------------------------------------------------------------------------------------
# configuration


@pytest.mark.parametrize(("config", "field"), [
    (ViconConfig(rate_hz=-100.0), "rate_hz"),
    (ViconConfig(noise_m=-0.001), "noise_m"),
    (ViconConfig(marker_names=("a", "b")), "marker_names"),
    (ViconConfig(marker_names=("a", "a", "b")), "marker_names"),
    (ViconConfig(marker_positions_frd_m=((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (2.0, 0.0, 0.0))), "non-collinear"),
    (ViconConfig(occlusion_start_probability=1.5), "occlusion_start_probability"),
    (ViconConfig(occlusion_mean_duration_s=0.0), "occlusion_mean_duration_s"),
    (ImuConfig(gyro_noise_rad_s=-1.0), "gyro_noise_rad_s"),
    (ImuConfig(accel_bias_walk_m_s3_sqrt_hz=math.inf), "accel_bias_walk_m_s3_sqrt_hz"),
    (GpsConfig(rate_hz=0.0), "rate_hz"),
    (GpsConfig(latency_s=-0.1), "latency_s"),
    (GpsConfig(correlation_time_s=0.0), "correlation_time_s"),
    (GpsConfig(dropout_probability=-0.1), "dropout_probability"),
    (GpsConfig(satellites=-1), "satellites"),
    (AltimeterConfig(max_range_m=0.1), "max_range_m"),
    (AltimeterConfig(min_range_m=-1.0), "min_range_m"),
    (AltimeterConfig(max_tilt_deg=95.0), "max_tilt_deg"),
    (HomeConfig(lat_deg=91.0), "lat_deg"),
])
def test_validate_rejects_bad_values_naming_the_field(config: object, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        config.validate()  # type: ignore[attr-defined]


def test_suite_and_loader_report_the_sensor_and_field() -> None:
    with pytest.raises(ValueError, match=r"gps\.rate_hz must be > 0"):
        SensorSuite(SensorsConfig(gps=GpsConfig(rate_hz=-5.0)), HOME, DT, seed=0)
    with pytest.raises(ConfigError, match=r"sensors\.gps.*rate_hz"):
        load(SensorsConfig, {"gps": {"rate_hz": -5.0}}, "sensors")
    cfg = load(SensorsConfig, {"vicon": {"marker_names": ["a", "b", "c"],
                                         "marker_positions_frd_m": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}})
    assert cfg.vicon.marker_positions_frd_m == ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


# ----------------------------------------------------------------------------------------------
# magnetometer


def test_magnetometer_reads_the_earth_field_in_the_body_plus_its_hard_iron() -> None:
    from blimp.frames import R_world_body
    from blimp.wire import MagnetometerSample

    cfg = SensorsConfig(mag=MagnetometerConfig(noise_gauss=0.0))
    k, x, x_dot, sf, wind = synthetic_truth(400)
    mags = of_type(SensorSuite(cfg, HOME, DT, seed=1).sample(k, x, x_dot, sf, wind), MagnetometerSample)
    assert len(mags) == 200  # 50 Hz over 4 s at the 100 Hz physics
    m = MagnetometerConfig()
    b = m.field_ned_gauss
    assert np.linalg.norm(b) == pytest.approx(0.48) and math.degrees(math.atan2(b[1], b[0])) == pytest.approx(3.0)
    for msg in mags[::37]:
        row = x[round(msg.stamp_ns * 1e-9 / DT)]
        want = R_world_body(row[9], row[10], row[11]).T @ b + np.asarray(m.hard_iron_frd_gauss)
        np.testing.assert_allclose(msg.field_frd_gauss, want, atol=1e-12)
    noisy = of_type(SensorSuite(SensorsConfig(), HOME, DT, seed=1).sample(k, x, x_dot, sf, wind), MagnetometerSample)
    resid = np.array([a.field_frd_gauss for a in noisy]) - np.array([a.field_frd_gauss for a in mags])
    assert np.std(resid) == pytest.approx(0.003, rel=0.15)
    with pytest.raises(ValueError, match=r"mag\.inclination_deg"):
        SensorsConfig(mag=MagnetometerConfig(inclination_deg=95.0)).validate()


def test_adding_the_magnetometer_left_the_other_sensors_draws_as_they_were() -> None:
    truth = synthetic_truth(1000)
    with_mag = SensorSuite(SensorsConfig(), HOME, DT, seed=4).sample(*truth)
    without = SensorSuite(SensorsConfig(mag=MagnetometerConfig(enabled=False)), HOME, DT, seed=4).sample(*truth)
    assert encoded([m for m in with_mag if type(m).__name__ != "MagnetometerSample"]) == encoded(without)
