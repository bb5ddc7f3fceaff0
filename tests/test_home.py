"""Home outdoors: where the ground station's NED origin comes from (the vehicle, the first fix, the config),
the estimator's reset when it changes before arming, and the refusal while armed."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from blimp.config import ConfigError
from blimp.geodesy import geodetic_to_ned, ned_to_geodetic
from blimp.wire import GpsFix, ImuSample
from gcs.gps_estimator import GpsImuConfig, GpsImuEstimator
from gcs.station import load_config

HOME = (47.397742, 8.545594, 488.0)
MS = 1_000_000


def _fix(t_ns: int, n: float = 0.0, e: float = 0.0, d: float = 0.0, eph: float = 1.0,
         home: tuple[float, float, float] = HOME) -> GpsFix:
    lat, lon, alt = ned_to_geodetic(n, e, d, *home)
    return GpsFix(t_ns, t_ns, 3, lat, lon, alt, (0.0, 0.0, 0.0), eph, 1.5, 10)


def _still(est: GpsImuEstimator, t0_ns: int, t1_ns: int) -> None:
    for t in range(t0_ns, t1_ns, 10 * MS):
        est.update_imu(ImuSample(t, (0.0, 0.0, 0.0), (0.0, 0.0, -9.80665)))


@pytest.mark.parametrize("text,expected", [('"vehicle"', "vehicle"), ('"first_fix"', "first_fix"),
                                           ("[47.5, 8.25, 512.5]", (47.5, 8.25, 512.5))])
def test_the_home_setting(tmp_path: Path, text: str, expected: object) -> None:
    p = tmp_path / "gcs.toml"
    p.write_text(f"[gcs]\nestimator_source = \"gps_imu\"\n[gcs.gps]\nhome = {text}\n")
    assert load_config(str(p)).gps.home == expected


@pytest.mark.parametrize("text,message", [('"moon"', "home must be one of vehicle, first_fix"),
                                          ("[47.5, 8.25]", "gcs.gps.home: expected str or tuple"),
                                          ("[95.0, 8.25, 0.0]", "home latitude must be in"),
                                          ("3", "gcs.gps.home: expected str or tuple")])
def test_a_bad_home_setting_is_refused_naming_it(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "gcs.toml"
    p.write_text(f"[gcs.gps]\nhome = {text}\n")
    with pytest.raises(ConfigError, match=message):
        load_config(str(p))


def test_pinned_home_is_the_origin_from_the_start() -> None:
    est = GpsImuEstimator(GpsImuConfig(home=HOME, bias_calibration_s=0.0))
    assert est.home == HOME and est.home_source == "config"
    _still(est, 0, 100 * MS)
    assert est.update_gps(_fix(100 * MS, 30.0, -40.0, -2.0))
    e = est.estimate_at(100 * MS)
    assert e is not None and e.position_ned_m == pytest.approx((30.0, -40.0, -2.0), abs=1e-3)


def test_first_fix_is_the_origin_and_a_poor_fix_is_not() -> None:
    est = GpsImuEstimator(GpsImuConfig(home="first_fix", bias_calibration_s=0.0))
    _still(est, 0, 300 * MS)
    assert not est.update_gps(_fix(100 * MS, 5.0, 5.0, 0.0, eph=20.0))  # σ 20 m: no home from it
    assert est.home is None
    assert est.update_gps(_fix(200 * MS, 5.0, 5.0, -1.0))
    assert est.home_source == "first_fix"
    assert est.home is not None
    assert geodetic_to_ned(*est.home, *HOME) == pytest.approx((5.0, 5.0, -1.0), abs=1e-3)
    e = est.estimate_at(200 * MS)
    assert e is not None and e.position_ned_m == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)


def test_vehicle_home_waits_then_falls_back_to_the_first_fix_and_a_later_home_resets_the_filter() -> None:
    est = GpsImuEstimator(GpsImuConfig(bias_calibration_s=0.0, home_wait_s=2.0))
    assert est.config.home == "vehicle" and est.home is None
    _still(est, 0, 4000 * MS)
    for t in range(0, 2000 * MS, 200 * MS):  # the vehicle's home has not come: fixes wait
        assert not est.update_gps(_fix(t, 1.0, 2.0, 0.0))
    assert est.estimate_at(1900 * MS) is None
    assert est.update_gps(_fix(2000 * MS, 1.0, 2.0, 0.0))  # 2 s after the first good fix: that fix is home
    assert est.home_source == "first_fix"
    e = est.estimate_at(2000 * MS)
    assert e is not None and e.position_ned_m == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    rpy, bias = est.rpy.copy(), est.gyro_bias.copy()
    # the vehicle's home arrives (still disarmed): the origin moves, the position filter starts again
    assert est.set_home(*HOME, source="vehicle") and est.home_changes == 1
    assert est.estimate_at(2000 * MS) is None and (est.rpy == rpy).all() and (est.gyro_bias == bias).all()
    assert est.update_gps(_fix(2200 * MS, 1.0, 2.0, 0.0))
    e = est.estimate_at(2200 * MS)
    assert e is not None and e.position_ned_m == pytest.approx((1.0, 2.0, 0.0), abs=1e-3)
    # the same home again (within 1 cm) changes nothing
    lat, lon, alt = ned_to_geodetic(0.004, 0.0, 0.0, *HOME)
    assert not est.set_home(lat, lon, alt, source="vehicle") and est.estimate_at(2200 * MS) is not None
    with pytest.raises(ValueError, match="not a point on the globe"):
        est.set_home(math.nan, 8.0, 0.0, source="vehicle")
