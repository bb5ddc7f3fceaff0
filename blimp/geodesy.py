"""WGS-84 geodetic coordinates ⇄ the local NED frame about home, through ``pymap3d`` (exact, no flat earth).

The world frame of the project is NED with its origin at *home* (on the ground). Outdoors a position
arrives as latitude, longitude and altitude; :func:`geodetic_to_ned` and :func:`ned_to_geodetic` convert
exactly on the WGS-84 ellipsoid (``pymap3d.geodetic2ned`` / ``ned2geodetic``: geodetic → ECEF, the
difference rotated into the tangent frame at home; NED "down" follows the ellipsoid normal at home, so a
point 10 km away on the ground lies 7.8 m below the tangent plane).

**Heights.** ``alt_m`` and ``home_alt_m`` are used as heights above the ellipsoid. The project passes
heights above mean sea level (MSL) for both: GPS_RAW_INT ``alt`` and HOME_POSITION ``altitude`` are MSL,
and so are the emulator's home and fixes. No geoid model is available here (no EGM96/EGM2008 grid is
shipped), so MSL is not turned into ellipsoidal height; using MSL for home *and* the point cancels the
geoid undulation N except for (a) its variation between home and the point (centimetres over kilometres)
and (b) a scale error of N / R in horizontal distances (N ≈ 47 m at Zurich: 7 mm per km). Both are far
below a GNSS fix's noise. A vehicle that reports ellipsoidal heights (GPS_RAW_INT ``alt_ellipsoid``) must
then report home ellipsoidally too; the two kinds must never be mixed (that is a 30-50 m error in down).

The old spherical approximation (equatorial radius for both directions, no curvature in down) was off by
up to 1.9 m horizontally at 1 km from home and 21 m at 10 km, and by 0.08 m and 7.8 m in down
(``tests/test_geodesy.py``).
"""

from __future__ import annotations

import math

import pymap3d

WGS84 = pymap3d.Ellipsoid.from_name("wgs84")
"""The ellipsoid of every conversion here (GNSS coordinates are WGS-84)."""


def _check_home(home_lat_deg: float, home_lon_deg: float, home_alt_m: float) -> None:
    if not (math.isfinite(home_lat_deg) and -90.0 <= home_lat_deg <= 90.0):
        raise ValueError(f"home latitude must be in [-90, 90] degrees, got {home_lat_deg}")
    if not (math.isfinite(home_lon_deg) and -180.0 <= home_lon_deg <= 180.0):
        raise ValueError(f"home longitude must be in [-180, 180] degrees, got {home_lon_deg}")
    if not math.isfinite(home_alt_m):
        raise ValueError(f"home altitude must be finite, got {home_alt_m}")


def geodetic_to_ned(
    lat_deg: float, lon_deg: float, alt_m: float, home_lat_deg: float, home_lon_deg: float, home_alt_m: float
) -> tuple[float, float, float]:
    """The point (degrees, degrees, m) in NED about home, m (WGS-84; heights as the module docstring says)."""
    _check_home(home_lat_deg, home_lon_deg, home_alt_m)
    n, e, d = pymap3d.geodetic2ned(lat_deg, lon_deg, alt_m, home_lat_deg, home_lon_deg, home_alt_m, ell=WGS84)
    return float(n), float(e), float(d)


def ned_to_geodetic(
    north_m: float, east_m: float, down_m: float, home_lat_deg: float, home_lon_deg: float, home_alt_m: float
) -> tuple[float, float, float]:
    """Latitude, longitude (degrees) and altitude (m) of the NED point about home (inverse of
    :func:`geodetic_to_ned`; round trip within 1 mm at 10 km)."""
    _check_home(home_lat_deg, home_lon_deg, home_alt_m)
    lat, lon, alt = pymap3d.ned2geodetic(north_m, east_m, down_m, home_lat_deg, home_lon_deg, home_alt_m, ell=WGS84)
    return float(lat), float(lon), float(alt)
