"""The wind observer recovers a steady wind from VICON-estimated motion and the applied force."""

from __future__ import annotations

import numpy as np
import pytest

from blimp.wire import ViconMarkers
from bridge.link_check import hover_force_body_n
from gcs.estimator import ViconEstimator, ViconEstimatorConfig
from gcs.wind_estimator import WindEstimator, WindEstimatorConfig
from plant_emulator.sensors import SensorsConfig
from plant_emulator.sim import PlantConfig, PlantSimulator
from plant_emulator.wind import WindConfig


def fly(wind_ned: tuple[float, float, float], seconds: float = 90.0) -> tuple[WindEstimator, list[np.ndarray]]:
    cfg = PlantConfig(initial_altitude_m=3.0, seed=4, wind=WindConfig(steady_ned_m_s=wind_ned))
    sim = PlantSimulator(cfg)
    vicon = ViconEstimator(ViconEstimatorConfig.from_vicon(SensorsConfig().vicon))
    wind_est = WindEstimator()
    force = np.array([0.0, 0.0, -sim.model.params.net_weight_n])
    history = []
    target = np.array([0.0, 0.0, -3.0])
    for _ in range(round(seconds * 10)):
        chunk = sim.advance(force, 10)
        est = None
        for m in chunk.messages:
            if isinstance(m, ViconMarkers):
                est = vicon.update(m) or est
        if est is None:
            continue
        est = wind_est.update(est, chunk.force_body_n[-1])
        history.append(np.array(est.wind_ned_m_s))
        force = hover_force_body_n(np.array(est.position_ned_m), np.array(est.velocity_ned_m_s),
                                   *est.attitude_rpy_rad, target, sim.model.params.net_weight_n)
    return wind_est, history


@pytest.mark.parametrize("wind", [(1.5, 0.0, 0.0), (0.0, -1.0, 0.0), (1.0, 1.0, 0.0)])
def test_steady_wind_is_recovered(wind: tuple[float, float, float]) -> None:
    est, history = fly(wind)
    last = np.array(history[-100:])  # the last 10 s
    np.testing.assert_allclose(last.mean(axis=0)[:2], wind[:2], atol=0.3)
    assert np.all(last.std(axis=0)[:2] < 0.15)
    assert np.all(est.std_m_s < 0.5)


def test_still_air_stays_near_zero() -> None:
    _, history = fly((0.0, 0.0, 0.0), seconds=40.0)
    assert np.abs(np.array(history[-100:])).max() < 0.5


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="accel_noise_m_s2"):
        WindEstimator(config=WindEstimatorConfig(accel_noise_m_s2=0.0))


def test_motor_lag_mean_and_floor_freeze() -> None:
    from dataclasses import replace

    from blimp.params import THESIS_BLIMP
    from blimp.wire import StateEstimate

    w = WindEstimator(replace(THESIS_BLIMP, motor_time_constant_s=0.1), WindEstimatorConfig(velocity_lag_s=0.0))
    # a 1 N step through a 0.1 s lag, averaged over 0.1 s: 1 - (1 - e^-1) = e^-1 short of 1
    mean = w._motor_mean(np.array([1.0, 0.0, 0.0]), 0.1)
    assert mean[0] == pytest.approx(1.0 - (1.0 - np.exp(-1.0)), rel=1e-9)
    assert w._motor_force_n[0] == pytest.approx(1.0 - np.exp(-1.0), rel=1e-9)
    # the velocity-lag stage (default 0.1 s) lags that mean once more, as the VICON estimate's velocity
    # lags the hull's: over the first period it passes on (1 - e^-1) of the first stage's mean e^-1 ...
    w2 = WindEstimator(replace(THESIS_BLIMP, motor_time_constant_s=0.1))
    assert w2.config.velocity_lag_s == 0.1
    first = w2._motor_mean(np.array([1.0, 0.0, 0.0]), 0.1)
    assert first[0] == pytest.approx(np.exp(-1.0) * np.exp(-1.0), rel=1e-9)
    # ... and a held command comes through in full
    for _ in range(100):
        held = w2._motor_mean(np.array([1.0, 0.0, 0.0]), 0.1)
    assert held[0] == pytest.approx(1.0, abs=1e-9)
    # on the floor nothing is learnt, however the hull is pushed (the floor's reaction is not modelled)
    est = StateEstimate(0, (0.0, 0.0, 0.0), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (np.nan,) * 3, (0.01,) * 3, True,
                        "vicon")
    for k in range(50):
        moved = replace(est, stamp_ns=k * 100_000_000, velocity_ned_m_s=(0.3 * (k % 2), 0.0, 0.0))
        out = w.update(moved, np.array([0.0, 5.0, -5.0]), frozen=True)
    assert out.wind_ned_m_s == (0.0, 0.0, 0.0) and w.updates == 0 and w.frozen_updates == 50
