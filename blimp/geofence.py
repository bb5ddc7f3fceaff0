"""The flying volume: a box in world NED that the supervisor keeps the vehicle in and the dashboard draws.

In the kernel because two rooms read it from one ``[gcs.supervisor.geofence]`` table: the ground station's
supervisor (breach -> return) and the web UI (the drawn box), which does not import the ground station.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from blimp.config import require
from blimp.frames import FloatArray
from blimp.wire import Vec3


@dataclass(frozen=True)
class GeofenceConfig:
    """A box in world NED the vehicle must stay in."""

    north_m: tuple[float, float] = (-20.0, 20.0)
    """Allowed north range [min, max], m."""
    east_m: tuple[float, float] = (-20.0, 20.0)
    """Allowed east range [min, max], m."""
    down_m: tuple[float, float] = (-10.0, 1.0)
    """Allowed down range [min, max], m (down = -altitude; the ground is at 0)."""
    return_margin_m: float = 1.0
    """On a breach the vehicle returns to the nearest point this far inside the box, m."""

    def validate(self) -> None:
        for name in ("north_m", "east_m", "down_m"):
            lo, hi = getattr(self, name)
            require(math.isfinite(lo) and math.isfinite(hi) and lo < hi,
                    f"geofence {name} must be [min, max] with min < max, got {[lo, hi]}")
            require(hi - lo > 2 * self.return_margin_m,
                    f"geofence {name} range {hi - lo} m is not wider than twice return_margin_m")
        require(math.isfinite(self.return_margin_m) and self.return_margin_m >= 0,
                f"return_margin_m must be >= 0, got {self.return_margin_m}")

    def contains(self, p: Vec3 | FloatArray) -> bool:
        return all(lo <= float(v) <= hi for v, (lo, hi) in zip(p, (self.north_m, self.east_m, self.down_m),
                                                                  strict=True))

    def return_point(self, p: Vec3 | FloatArray) -> Vec3:
        m = self.return_margin_m
        n, e, d = (min(max(float(v), lo + m), hi - m) for v, (lo, hi) in
                   zip(p, (self.north_m, self.east_m, self.down_m), strict=True))
        return (n, e, d)


__all__ = ["GeofenceConfig"]
