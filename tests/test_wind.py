"""Wind model: steady wind, 1-cosine gusts, Dryden turbulence statistics, consistency of wind_acc."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from blimp.config import ConfigError, load
from plant_emulator.wind import GustConfig, WindConfig, WindModel

DT = 0.01


def _times(duration_s: float, dt: float = DT) -> np.ndarray:
    return np.arange(round(duration_s / dt)) * dt


def _autocorrelation(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(np.dot(x[:-lag], x[lag:]) / np.dot(x, x))


def test_steady_wind_is_constant_with_zero_acceleration() -> None:
    model = WindModel(WindConfig(steady_ned_m_s=(1.5, -2.0, 0.25)), DT, seed=3)
    wind, wind_acc = model.sample(_times(10.0))
    assert wind.shape == (1000, 3) and wind_acc.shape == (1000, 3)
    np.testing.assert_array_equal(wind, np.tile([1.5, -2.0, 0.25], (1000, 1)))
    np.testing.assert_array_equal(wind_acc, 0.0)


def test_gust_peak_equals_amplitude_at_mid_window_and_zero_outside() -> None:
    gust = GustConfig(start_s=2.0, duration_s=4.0, amplitude_ned_m_s=(0.0, 3.0, -1.0))
    model = WindModel(WindConfig(steady_ned_m_s=(1.0, 0.0, 0.0), gusts=(gust,)), DT, seed=0)
    t = _times(10.0)
    wind, wind_acc = model.sample(t)
    mid = np.argmin(np.abs(t - 4.0))
    np.testing.assert_allclose(wind[mid], [1.0, 3.0, -1.0], atol=1e-12)
    assert np.abs(wind_acc[mid]).max() < 1e-12  # the peak is a maximum
    outside = (t < 2.0) | (t > 6.0)
    np.testing.assert_allclose(wind[outside], np.tile([1.0, 0.0, 0.0], (int(outside.sum()), 1)), atol=1e-12)
    np.testing.assert_array_equal(wind_acc[outside], 0.0)
    # quarter window: half amplitude, steepest slope = A π / d
    quarter = np.argmin(np.abs(t - 3.0))
    np.testing.assert_allclose(wind[quarter, 1], 1.5, atol=1e-12)
    np.testing.assert_allclose(wind_acc[quarter, 1], 3.0 * math.pi / 4.0, rtol=1e-12)


def test_dryden_statistics_over_a_long_run() -> None:
    # one hour at 100 Hz; T = L / V = 5 s, so about 700 correlation times
    sigma = 1.2
    cfg = WindConfig(steady_ned_m_s=(0.0, 2.0, 0.0), turbulence_sigma_m_s=sigma, turbulence_length_scale_m=10.0,
                     turbulence_airspeed_m_s=2.0, hull_length_m=3.0)
    model = WindModel(cfg, DT, seed=11)
    wind, _ = model.sample(_times(3600.0))
    turb = wind - np.array([0.0, 2.0, 0.0])
    # std of a one-hour mean is about σ √(2T / 3600 s) = 0.06 m/s: allow three of them
    np.testing.assert_allclose(turb.mean(axis=0), 0.0, atol=0.2)
    # the steady wind blows east, so east is the longitudinal axis, north the lateral one
    std_long, std_lat, std_vert = model.turbulence_std_m_s
    measured = turb.std(axis=0)
    np.testing.assert_allclose(measured, [std_lat, std_long, std_vert], rtol=0.1)
    # hull averaging (τ = 1.5 s against T = 5 s) removes the short eddies: 8-16 % of σ
    assert all(0.8 * sigma < s < 0.95 * sigma for s in model.turbulence_std_m_s)
    # the exact value of the longitudinal axis: first order T followed by first order tau
    T, tau = 5.0, 1.5
    assert std_long == pytest.approx(sigma * math.sqrt(T / (T + tau)), rel=2e-3)


def test_dryden_spectral_shape_without_hull_averaging() -> None:
    # with a tiny hull the point turbulence is returned: its autocorrelations are Dryden's,
    # R_u(T) / σ² = e^-1 and R_v(T) / σ² = e^-1 (1 - 1/2)
    cfg = WindConfig(turbulence_sigma_m_s=1.0, turbulence_length_scale_m=5.0, turbulence_airspeed_m_s=1.0,
                     hull_length_m=0.001)
    model = WindModel(cfg, DT, seed=5)
    wind, _ = model.sample(_times(3600.0))
    np.testing.assert_allclose(wind.std(axis=0), 1.0, rtol=0.1)
    lag = round(5.0 / DT)
    assert _autocorrelation(wind[:, 0], lag) == pytest.approx(math.exp(-1.0), abs=0.1)
    assert _autocorrelation(wind[:, 1], lag) == pytest.approx(0.5 * math.exp(-1.0), abs=0.1)
    assert _autocorrelation(wind[:, 2], lag) == pytest.approx(0.5 * math.exp(-1.0), abs=0.1)


def test_wind_acceleration_integrates_to_the_wind() -> None:
    gust = GustConfig(start_s=5.0, duration_s=3.0, amplitude_ned_m_s=(2.0, 0.0, 0.5))
    cfg = WindConfig(steady_ned_m_s=(3.0, 1.0, 0.0), gusts=(gust,), turbulence_sigma_m_s=1.0)
    model = WindModel(cfg, DT, seed=2)
    wind, wind_acc = model.sample(_times(120.0))
    assert np.isfinite(wind_acc).all()
    assert np.abs(wind_acc).max() < 5.0  # finite and physical: no white-noise derivative
    integrated = wind[0] + cumulative_trapezoid(wind_acc, dx=DT, axis=0, initial=0.0)
    np.testing.assert_allclose(integrated, wind, atol=1e-4)
    # step by step: the change over each step is the trapezoidal integral of the derivative
    per_step = np.diff(wind, axis=0) - 0.5 * DT * (wind_acc[1:] + wind_acc[:-1])
    assert np.abs(per_step).max() < 1e-6


def test_turbulence_starts_stationary() -> None:
    # the first sample of many seeds has the stationary spread, not zero
    firsts = np.array([WindModel(WindConfig(turbulence_sigma_m_s=1.0), DT, seed)
                       .sample(np.zeros(1))[0][0] for seed in range(300)])
    expected = WindModel(WindConfig(turbulence_sigma_m_s=1.0), DT, 0).turbulence_std_m_s
    np.testing.assert_allclose(firsts.std(axis=0), expected, rtol=0.15)


def test_same_seed_same_wind_and_different_seed_different_wind() -> None:
    cfg = WindConfig(turbulence_sigma_m_s=0.8)
    t = _times(20.0)
    a = WindModel(cfg, DT, seed=7).sample(t)
    b = WindModel(cfg, DT, seed=7).sample(t)
    c = WindModel(cfg, DT, seed=8).sample(t)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert np.abs(a[0] - c[0]).max() > 0.1


def test_chunking_invariance() -> None:
    gust = GustConfig(start_s=0.3, duration_s=0.5, amplitude_ned_m_s=(1.0, 2.0, 3.0))
    cfg = WindConfig(steady_ned_m_s=(1.0, 1.0, 0.0), gusts=(gust,), turbulence_sigma_m_s=0.5)
    t = _times(2.0)
    whole = WindModel(cfg, DT, seed=4).sample(t)
    model = WindModel(cfg, DT, seed=4)
    parts = [model.sample(t[:50]), model.sample(t[50:51]), model.sample(t[51:177]), model.sample(t[177:])]
    np.testing.assert_allclose(np.concatenate([p[0] for p in parts]), whole[0], rtol=0, atol=0)
    np.testing.assert_allclose(np.concatenate([p[1] for p in parts]), whole[1], rtol=0, atol=0)


def test_sample_steps_is_sample_at_the_step_times() -> None:
    gust = GustConfig(start_s=0.3, duration_s=0.5, amplitude_ned_m_s=(1.0, 2.0, 3.0))
    cfg = WindConfig(steady_ned_m_s=(1.0, 1.0, 0.0), gusts=(gust,), turbulence_sigma_m_s=0.5)
    whole = WindModel(cfg, DT, seed=4).sample(np.arange(5, 205) * DT)
    model = WindModel(cfg, DT, seed=4)
    parts = [model.sample_steps(5, 1), model.sample_steps(6, 10), model.sample(np.arange(16, 30) * DT),
             model.sample_steps(30, 175)]
    np.testing.assert_array_equal(np.concatenate([p[0] for p in parts]), whole[0])
    np.testing.assert_array_equal(np.concatenate([p[1] for p in parts]), whole[1])
    with pytest.raises(ValueError, match="continue the previous call"):
        model.sample_steps(206, 3)


def test_sample_rejects_times_that_do_not_follow_on() -> None:
    model = WindModel(WindConfig(), DT, seed=0)
    with pytest.raises(ValueError, match="equally spaced"):
        model.sample(np.array([0.0, 0.01, 0.03]))
    model.sample(np.array([0.0, 0.01]))
    with pytest.raises(ValueError, match="continue the previous call"):
        model.sample(np.array([0.05]))
    empty_wind, empty_acc = model.sample(np.zeros(0))
    assert empty_wind.shape == (0, 3) and empty_acc.shape == (0, 3)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"turbulence_sigma_m_s": -0.1}, "turbulence_sigma_m_s"),
    ({"turbulence_length_scale_m": 0.0}, "turbulence_length_scale_m"),
    ({"turbulence_airspeed_m_s": -1.0}, "turbulence_airspeed_m_s"),
    ({"hull_length_m": 0.0}, "hull_length_m"),
    ({"steady_ned_m_s": (math.nan, 0.0, 0.0)}, "steady_ned_m_s"),
    ({"gusts": (GustConfig(0.0, 0.0, (1.0, 0.0, 0.0)),)}, r"gusts\[0\].duration_s"),
])
def test_validate_rejects_bad_values_naming_the_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        WindConfig(**kwargs).validate()  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=field):
        WindModel(WindConfig(**kwargs), DT, seed=0)  # type: ignore[arg-type]


def test_config_loader_builds_gusts_and_reports_the_path() -> None:
    cfg = load(WindConfig, {"steady_ned_m_s": [0, 3, 0],
                            "gusts": [{"start_s": 1, "duration_s": 2, "amplitude_ned_m_s": [0, 1, 0]}]})
    assert cfg.gusts == (GustConfig(1.0, 2.0, (0.0, 1.0, 0.0)),)
    with pytest.raises(ConfigError, match="turbulence_sigma_m_s"):
        load(WindConfig, {"turbulence_sigma_m_s": -1.0}, "wind")
