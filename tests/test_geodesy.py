"""blimp.geodesy against published reference values, its round trip, and the old approximation's error."""

from __future__ import annotations

import logging
import math

import numpy as np
import pymap3d
import pytest

from blimp.frames import geodetic_to_ned as frames_geodetic_to_ned
from blimp.geodesy import WGS84, geodetic_to_ned, ned_to_geodetic

HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's home, the emulator's default

A_M = 6378137.0
E2 = 6.69437999014e-3  # WGS-84 first eccentricity squared (NIMA TR8350.2)


def _ecef(lat_deg: float, lon_deg: float, h_m: float) -> np.ndarray:
    """Textbook geodetic → ECEF (NIMA TR8350.2 eq. 4-14), written out here, independent of pymap3d."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    n = A_M / math.sqrt(1 - E2 * math.sin(lat) ** 2)
    return np.array([(n + h_m) * math.cos(lat) * math.cos(lon), (n + h_m) * math.cos(lat) * math.sin(lon),
                     (n * (1 - E2) + h_m) * math.sin(lat)])


def _ned_textbook(lat: float, lon: float, h: float, lat0: float, lon0: float, h0: float) -> np.ndarray:
    """ECEF difference rotated into NED at home (the textbook rotation, e.g. Groves eq. 2.150)."""
    p, q = math.radians(lat0), math.radians(lon0)
    R = np.array([[-math.sin(p) * math.cos(q), -math.sin(p) * math.sin(q), math.cos(p)],
                  [-math.sin(q), math.cos(q), 0.0],
                  [-math.cos(p) * math.cos(q), -math.cos(p) * math.sin(q), -math.sin(p)]])
    return R @ (_ecef(lat, lon, h) - _ecef(lat0, lon0, h0))


def test_wgs84_ecef_reference_points() -> None:
    # openpilot's published geodetic/ECEF pairs (common/transformations tests) and pymap3d's documented
    # example (42, -82, 200 m): the ellipsoid and the ECEF step the conversion is built on
    pairs = [((37.7610403, -122.4778699, 115.0), (-2711076.55270557, -4259167.14692758, 3884579.87669935)),
             ((27.4840915, -68.5867592, 2380.0), (2068042.69652729, -5273435.40316622, 2927004.89190746)),
             ((32.4916858, -113.652821, -6.0), (-2160412.60461669, -4932588.89873832, 3406542.29652851)),
             ((42.0, -82.0, 200.0), (660675.2518247, -4700948.68316, 4245737.66222))]
    for lla, xyz in pairs:
        np.testing.assert_allclose(pymap3d.geodetic2ecef(*lla, ell=WGS84), xyz, atol=1e-3)
        np.testing.assert_allclose(_ecef(*lla), xyz, atol=1e-3)


def test_published_ned_example_44_km() -> None:
    # the lla_to_ned case of the kinematics_library tests (radians in, NED m out): 45 km and 3.6 km of height
    lat, lon = math.degrees(-0.707), math.degrees(0.496)
    lat0, lon0 = math.degrees(-0.7), math.degrees(0.5)
    ned = geodetic_to_ned(lat, lon, 2400.0, lat0, lon0, 6000.0)
    np.testing.assert_allclose(ned, (-44576.5574572138, -19432.24609638221, 3785.6580070712043), atol=1e-3)
    back = ned_to_geodetic(*ned, lat0, lon0, 6000.0)
    np.testing.assert_allclose(back[:2], (lat, lon), atol=1e-10)  # 1e-10 degree: 11 µm
    assert back[2] == pytest.approx(2400.0, abs=1e-3)


@pytest.mark.parametrize("lat,lon,h", [(47.41, 8.56, 520.0), (47.30, 8.40, 400.0), (47.397742, 8.6, 488.0)])
def test_ned_matches_the_textbook_rotation_about_home(lat: float, lon: float, h: float) -> None:
    np.testing.assert_allclose(geodetic_to_ned(lat, lon, h, *HOME), _ned_textbook(lat, lon, h, *HOME), atol=1e-3)


def test_small_offsets_match_the_radii_of_curvature() -> None:
    # 1e-5 degree north / east at home: the meridian radius M and the prime vertical N (textbook formulas)
    lat = math.radians(HOME[0])
    w = math.sqrt(1 - E2 * math.sin(lat) ** 2)
    m_radius, n_radius = A_M * (1 - E2) / w**3, A_M / w
    d = 1e-5
    north, east, _ = geodetic_to_ned(HOME[0] + d, HOME[1], HOME[2], *HOME)
    assert north == pytest.approx(math.radians(d) * (m_radius + HOME[2]), rel=1e-6)
    _, east, _ = geodetic_to_ned(HOME[0], HOME[1] + d, HOME[2], *HOME)
    assert east == pytest.approx(math.radians(d) * (n_radius + HOME[2]) * math.cos(lat), rel=1e-6)


def test_round_trip_within_a_millimetre_over_ten_km() -> None:
    rng = np.random.default_rng(14)
    worst = 0.0
    for n, e, dn in rng.uniform([-10_000, -10_000, -300], [10_000, 10_000, 50], size=(200, 3)):
        back = geodetic_to_ned(*ned_to_geodetic(n, e, dn, *HOME), *HOME)
        worst = max(worst, float(np.max(np.abs(np.subtract(back, (n, e, dn))))))
    assert worst < 1e-3
    # near the pole and the antimeridian too
    for home in ((89.5, 179.9, 0.0), (-60.0, -179.95, 2000.0)):
        back = geodetic_to_ned(*ned_to_geodetic(8000.0, 9000.0, -100.0, *home), *home)
        np.testing.assert_allclose(back, (8000.0, 9000.0, -100.0), atol=1e-3)


def _spherical_ned_to_geodetic(n: float, e: float, d: float) -> tuple[float, float, float]:
    """The approximation blimp.frames used before (equatorial radius both ways, no curvature in down)."""
    r = 6378137.0
    return (HOME[0] + math.degrees(n / r), HOME[1] + math.degrees(e / (r * math.cos(math.radians(HOME[0])))),
            HOME[2] - d)


def test_the_old_spherical_approximation_was_metres_off() -> None:
    errors = {}
    for dist in (1000.0, 10_000.0):
        worst = 0.0
        for bearing in np.radians([0.0, 45.0, 90.0, 180.0, 270.0]):
            n, e = dist * math.cos(bearing), dist * math.sin(bearing)
            true = geodetic_to_ned(*_spherical_ned_to_geodetic(n, e, 0.0), *HOME)
            worst = max(worst, math.hypot(true[0] - n, true[1] - e))
        errors[dist] = worst
    logging.getLogger(__name__).info("old spherical approximation, horizontal error: %.2f m at 1 km, %.1f m at "
                                     "10 km", errors[1000.0], errors[10_000.0])
    assert 1.5 < errors[1000.0] < 2.5 and 15.0 < errors[10_000.0] < 25.0


def test_heights_and_bad_home() -> None:
    # down is along the ellipsoid normal at home: the ground 10 km away is below the tangent plane
    _, _, down = geodetic_to_ned(*ned_to_geodetic(10_000.0, 0.0, 0.0, *HOME)[:2], HOME[2], *HOME)
    assert down == pytest.approx(7.8, abs=0.1)
    assert frames_geodetic_to_ned is geodetic_to_ned  # the frames module's name is this function
    with pytest.raises(ValueError, match="home latitude"):
        geodetic_to_ned(47.0, 8.0, 0.0, 95.0, 8.0, 0.0)
    with pytest.raises(ValueError, match="home altitude"):
        ned_to_geodetic(0.0, 0.0, 0.0, 47.0, 8.0, math.nan)
