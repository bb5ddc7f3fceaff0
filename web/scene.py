"""The dashboard's pure model: frame conversion, geometry, click rays, and the state the scene shows.

No sockets, no clock, no viser: times are passed in by the caller (monotonic seconds in a live
session, log seconds in a replay), so everything here is unit tested with plain numbers.

Frames. The project's world frame is NED (``blimp.frames``); viser (three.js) draws a z-up world. The
dashboard draws in **NWU** (x = north, y = west, z = up), which is NED rotated by π about the north
axis: ``p_viser = C @ p_ned`` with ``C = diag(1, -1, -1)`` (a proper rotation, det = +1). The body is
drawn in FLU (forward, left, up) = ``C @`` FRD, so a vehicle attitude ``R_world_body`` (NED/FRD) is drawn
as ``C @ R_world_body @ C``, whose quaternion is ``(w, x, -y, -z)`` of the NED quaternion. Altitude is
viser's z. A click ray (viser world) is intersected with the ground plane z = 0 and converted back
with the same ``C`` (its own inverse).
"""

from __future__ import annotations

import collections
import html
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from blimp import wire
from blimp.frames import R_world_body, quat_from_euler
from blimp.geodesy import geodetic_to_ned
from blimp.params import AirshipParams
from blimp.vehicle import THESIS_VEHICLE, VehicleDescription

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]
C_VISER_NED = np.diag([1.0, -1.0, -1.0])
"""``p_viser = C_VISER_NED @ p_ned`` (NED -> NWU, z up); also body FRD -> FLU."""

STALE_AFTER_S = 1.0
"""An estimate older than this greys the blimp (the link or the estimator has stopped)."""


def ned_to_viser(p_ned: Sequence[float] | FloatArray) -> FloatArray:
    """World NED point or vector (m) -> viser's z-up world (north, west, up)."""
    p = np.asarray(p_ned, dtype=float)
    return p * np.array([1.0, -1.0, -1.0])


def viser_to_ned(p_viser: Sequence[float] | FloatArray) -> FloatArray:
    """viser world (north, west, up) -> NED (the conversion is its own inverse)."""
    return ned_to_viser(p_viser)


def wxyz_viser_from_rpy(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) that places an FLU-modelled body in viser's world for NED ZYX Euler angles."""
    w, x, y, z = (float(c) for c in quat_from_euler(roll_rad, pitch_rad, yaw_rad))
    return (w, x, -y, -z)


def ground_click_to_ned(ray_origin: Sequence[float], ray_direction: Sequence[float],
                        altitude_m: float) -> Vec3 | None:
    """Where a click ray (viser world) meets the ground plane, as a NED target at ``altitude_m``.

    None when the ray does not reach the ground (parallel to it or pointing up). ``altitude_m`` must be
    finite (the target's height above home; down = -altitude).
    """
    if not math.isfinite(altitude_m):
        raise ValueError(f"target altitude_m must be finite, got {altitude_m!r}")
    o = np.asarray(ray_origin, dtype=float)
    d = np.asarray(ray_direction, dtype=float)
    if o.shape != (3,) or d.shape != (3,) or not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))):
        raise ValueError(f"click ray must be two finite 3-vectors, got {ray_origin!r}, {ray_direction!r}")
    if d[2] >= -1e-9:
        return None
    t = -o[2] / d[2]
    if t < 0:
        return None
    hit = o + t * d
    return (float(hit[0]), float(-hit[1]), float(-altitude_m))


def latlon_to_ned(lat_deg: float, lon_deg: float, altitude_m: float, home: wire.NedOrigin | None) -> Vec3:
    """A target given as latitude, longitude (degrees, WGS-84) and height above home (m) in the station's NED
    frame, through the station's home (``gcs/home``). Raises ValueError saying what is wrong: no home yet (the
    station is not outdoors or has no fix), a coordinate off the globe, or a point further than 50 km away (a
    typing mistake, not a blimp's flight)."""
    if home is None:
        raise ValueError("no home yet: the ground station publishes it outdoors (gcs/home) once it has one")
    if not (math.isfinite(lat_deg) and -90.0 <= lat_deg <= 90.0):
        raise ValueError(f"latitude must be in [-90, 90] degrees, got {lat_deg!r}")
    if not (math.isfinite(lon_deg) and -180.0 <= lon_deg <= 180.0):
        raise ValueError(f"longitude must be in [-180, 180] degrees, got {lon_deg!r}")
    if not math.isfinite(altitude_m):
        raise ValueError(f"target altitude_m must be finite, got {altitude_m!r}")
    n, e, d = geodetic_to_ned(lat_deg, lon_deg, home.alt_m + altitude_m, home.lat_deg, home.lon_deg, home.alt_m)
    if math.hypot(n, e) > 50_000.0:
        raise ValueError(f"lat {lat_deg} lon {lon_deg} is {math.hypot(n, e) / 1000:.0f} km from home")
    return (n, e, d)


def home_label(home: wire.NedOrigin) -> str:
    """The home marker's text: where the station's NED origin is and where it came from."""
    lock = ", locked (armed)" if home.locked else ""
    return f"home {home.lat_deg:.6f}, {home.lon_deg:.6f}, {home.alt_m:.1f} m MSL ({home.source}{lock})"


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in NED, m (geofence, VICON volume)."""

    min_ned_m: Vec3
    max_ned_m: Vec3

    def __post_init__(self) -> None:
        if any(not (math.isfinite(a) and math.isfinite(b) and a < b) for a, b in zip(self.min_ned_m, self.max_ned_m,
                                                                                      strict=True)):
            raise ValueError(f"box needs finite min < max on every axis, got min {self.min_ned_m} max {self.max_ned_m}")

    def contains(self, p_ned: Sequence[float]) -> bool:
        return all(lo <= v <= hi for lo, v, hi in zip(self.min_ned_m, p_ned, self.max_ned_m, strict=True))

    def edges_viser(self) -> FloatArray:
        """The 12 edges as line segments in viser's world, shape (12, 2, 3)."""
        lo, hi = self.min_ned_m, self.max_ned_m
        corners = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        segs = []
        for i, a in enumerate(corners):
            for b in corners[i + 1:]:
                if sum(1 for u, v in zip(a, b, strict=True) if u != v) == 1:
                    segs.append((ned_to_viser(a), ned_to_viser(b)))
        return np.array(segs)


DEFAULT_GEOFENCE = Box((-6.0, -6.0, -4.0), (6.0, 6.0, 0.0))
"""Default geofence drawn when no other is given, NED m (12 m x 12 m, up to 4 m altitude)."""
DEFAULT_VICON_VOLUME = Box((-5.0, -5.0, -3.5), (5.0, 5.0, 0.0))
"""Default VICON capture volume drawn, NED m."""


# ----------------------------------------------------------------------------------------------
# Geometry of the blimp (body FLU, m), built from the airship parameters


@dataclass(frozen=True)
class Mesh:
    vertices: FloatArray
    faces: NDArray[np.int32]


def ellipsoid_mesh(a_m: float, b_m: float, n_lon: int = 32, n_lat: int = 16) -> Mesh:
    """Prolate ellipsoid (semi-axis ``a_m`` along x, ``b_m`` across), centred at the origin."""
    verts = [(a_m, 0.0, 0.0)]
    for i in range(1, n_lat):
        th = math.pi * i / n_lat
        for j in range(n_lon):
            ph = 2 * math.pi * j / n_lon
            verts.append((a_m * math.cos(th), b_m * math.sin(th) * math.cos(ph), b_m * math.sin(th) * math.sin(ph)))
    verts.append((-a_m, 0.0, 0.0))
    faces = []
    for j in range(n_lon):
        faces.append((0, 1 + (j + 1) % n_lon, 1 + j))
    for i in range(n_lat - 2):
        r0, r1 = 1 + i * n_lon, 1 + (i + 1) * n_lon
        for j in range(n_lon):
            j1 = (j + 1) % n_lon
            faces.append((r0 + j, r0 + j1, r1 + j))
            faces.append((r0 + j1, r1 + j1, r1 + j))
    last = len(verts) - 1
    r0 = 1 + (n_lat - 2) * n_lon
    for j in range(n_lon):
        faces.append((r0 + j, r0 + (j + 1) % n_lon, last))
    return Mesh(np.array(verts, dtype=float), np.array(faces, dtype=np.int32))


def mesh_volume_m3(mesh: Mesh) -> float:
    """Enclosed volume of a closed triangle mesh (divergence theorem), m³."""
    v = mesh.vertices[mesh.faces]
    return float(abs(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum()) / 6.0)


def _flu(v_frd: Sequence[float]) -> Vec3:
    x, y, z = (float(c) for c in C_VISER_NED @ np.asarray(v_frd, dtype=float))
    return (x, y, z)


@dataclass(frozen=True)
class BlimpGeometry:
    """Hull semi-axes and where the gondola, propellers and VICON markers sit, body FLU, m."""

    hull_semi_axes_m: tuple[float, float]
    gondola_flu_m: Vec3
    gondola_size_m: Vec3
    main_prop_flu_m: Vec3
    tail_prop_flu_m: Vec3
    markers_flu_m: tuple[Vec3, ...] = ()

    @classmethod
    def from_vehicle(cls, vehicle: VehicleDescription = THESIS_VEHICLE) -> BlimpGeometry:
        """The drawn blimp of a vehicle description (hull of its model's length and volume)."""
        a, b = vehicle.airship.semi_axes_m
        return cls((a, b), _flu(vehicle.gondola.position_frd_m), vehicle.gondola.size_m,
                   _flu(vehicle.main_prop_frd_m), _flu(vehicle.tail_prop_frd_m),
                   tuple(_flu(p) for p in vehicle.markers.positions_frd_m))

    @classmethod
    def from_params(cls, params: AirshipParams | None = None) -> BlimpGeometry:
        """The thesis vehicle's geometry on another airframe (hull and propellers from ``params``)."""
        return cls.from_vehicle(replace(THESIS_VEHICLE, airship=params) if params is not None else THESIS_VEHICLE)


# ----------------------------------------------------------------------------------------------
# Fading trail


class Trail:
    """The recent positions (NED) with their times; segments fade with age."""

    def __init__(self, duration_s: float = 30.0, min_step_m: float = 0.02, max_points: int = 2000) -> None:
        if not duration_s > 0:
            raise ValueError(f"trail duration_s must be > 0, got {duration_s!r}")
        self.duration_s = duration_s
        self.min_step_m = min_step_m
        self.points: collections.deque[tuple[float, Vec3]] = collections.deque(maxlen=max_points)

    def add(self, t_s: float, p_ned: Vec3) -> None:
        if not all(math.isfinite(v) for v in p_ned):
            return
        if self.points and math.dist(self.points[-1][1], p_ned) < self.min_step_m:
            return
        self.points.append((t_s, p_ned))

    def clear(self) -> None:
        self.points.clear()

    def segments(self, now_s: float, color: Vec3 = (0.1, 0.45, 0.9), background: Vec3 = (1.0, 1.0, 1.0)
                 ) -> tuple[FloatArray, FloatArray]:
        """Line segments in viser's world, shape (N, 2, 3), and colours (N, 2, 3) in 0..1 faded to the background."""
        while self.points and now_s - self.points[0][0] > self.duration_s:
            self.points.popleft()
        pts = list(self.points)
        if len(pts) < 2:
            return np.zeros((0, 2, 3)), np.zeros((0, 2, 3))
        xyz = ned_to_viser(np.array([p for _, p in pts]))
        ages = np.clip((now_s - np.array([t for t, _ in pts])) / self.duration_s, 0.0, 1.0)
        c = np.asarray(color)[None, :] * (1 - ages[:, None]) + np.asarray(background)[None, :] * ages[:, None]
        segs = np.stack([xyz[:-1], xyz[1:]], axis=1)
        cols = np.stack([c[:-1], c[1:]], axis=1)
        return segs, cols


# ----------------------------------------------------------------------------------------------
# Plot buffers


class SeriesBuffer:
    """Time series of fixed-width rows (t, values...) kept for ``window_s`` seconds."""

    def __init__(self, width: int, keep_s: float = 300.0, max_rows: int = 20_000) -> None:
        self.width = width
        self.keep_s = keep_s
        self.rows: collections.deque[tuple[float, ...]] = collections.deque(maxlen=max_rows)

    def add(self, t_s: float, values: Sequence[float]) -> None:
        if len(values) != self.width:
            raise ValueError(f"series row needs {self.width} values, got {len(values)}")
        if self.rows and t_s < self.rows[-1][0]:
            return  # out of order: keep x monotonic for uPlot
        self.rows.append((t_s, *values))
        while self.rows and t_s - self.rows[0][0] > self.keep_s:
            self.rows.popleft()

    def clear(self) -> None:
        self.rows.clear()

    def window(self, now_s: float, window_s: float, max_points: int = 600) -> tuple[FloatArray, ...]:
        """Columns (t relative to now, values...) for the last ``window_s`` s, decimated to ``max_points``."""
        rows = [r for r in self.rows if now_s - r[0] <= window_s]
        if len(rows) > max_points:
            step = math.ceil(len(rows) / max_points)
            rows = rows[::step]
        if not rows:
            return tuple(np.zeros(0) for _ in range(self.width + 1))
        a = np.array(rows, dtype=float)
        a[:, 0] -= now_s
        return tuple(np.ascontiguousarray(a[:, i]) for i in range(self.width + 1))


# ----------------------------------------------------------------------------------------------
# The dashboard state


@dataclass
class Received:
    msg: object
    at_s: float


@dataclass
class DashboardState:
    """Latest messages (with the time they arrived), trail and plot buffers; everything the page shows."""

    trail: Trail = field(default_factory=Trail)
    position: SeriesBuffer = field(default_factory=lambda: SeriesBuffer(6))
    """t, north, east, altitude (estimate), then reference north, east, altitude."""
    force: SeriesBuffer = field(default_factory=lambda: SeriesBuffer(3))
    """t, commanded Fx, Fy, Fz (body FRD, N)."""
    latest: dict[str, Received] = field(default_factory=dict)
    messages: int = 0
    rejected: int = 0

    def clear(self) -> None:
        self.trail.clear()
        self.position.clear()
        self.force.clear()
        self.latest.clear()

    def on_message(self, msg: object, at_s: float) -> None:
        """Take one decoded wire message that arrived at ``at_s`` (seconds on the caller's clock)."""
        topic = getattr(type(msg), "TOPIC", None)
        if topic is None:
            self.rejected += 1
            return
        self.messages += 1
        self.latest[topic] = Received(msg, at_s)
        if isinstance(msg, wire.StateEstimate):
            self.trail.add(at_s, msg.position_ned_m)
            ref = self.get(wire.Reference)
            n, e, d = msg.position_ned_m
            rn, re_, ra = ((ref.north_m, ref.east_m, ref.altitude_m) if isinstance(ref, wire.Reference)
                           else (math.nan,) * 3)
            self.position.add(at_s, (n, e, -d, rn, re_, ra))
        elif isinstance(msg, wire.ForceCommand):
            self.force.add(at_s, msg.force_body_n)

    def get(self, cls: type) -> object | None:
        r = self.latest.get(cls.TOPIC)  # type: ignore[attr-defined]
        return r.msg if r is not None else None

    def age_s(self, cls: type, now_s: float) -> float:
        """Seconds since the last message of this type arrived (inf: never)."""
        r = self.latest.get(cls.TOPIC)  # type: ignore[attr-defined]
        return math.inf if r is None else max(0.0, now_s - r.at_s)

    def estimate_stale(self, now_s: float) -> bool:
        est = self.get(wire.StateEstimate)
        return est is None or self.age_s(wire.StateEstimate, now_s) > STALE_AFTER_S


def force_arrows_viser(est: wire.StateEstimate, cmd: wire.ForceCommand, geometry: BlimpGeometry,
                       scale_m_per_n: float = 0.25) -> FloatArray:
    """Arrows (N, 2, 3) in viser's world for the commanded body force: Fx and Fz at the main propeller,
    Fy at the tail propeller. Zero or NaN components give no arrow."""
    R = R_world_body(*est.attitude_rpy_rad)
    p = np.asarray(est.position_ned_m)
    arrows = []
    main_frd = C_VISER_NED @ np.asarray(geometry.main_prop_flu_m)
    tail_frd = C_VISER_NED @ np.asarray(geometry.tail_prop_flu_m)
    for axis, at in ((0, main_frd), (1, tail_frd), (2, main_frd)):
        f = cmd.force_body_n[axis]
        if not math.isfinite(f) or abs(f) < 1e-3:
            continue
        v = np.zeros(3)
        v[axis] = f * scale_m_per_n
        start = p + R @ at
        arrows.append((ned_to_viser(start), ned_to_viser(start + R @ v)))
    return np.array(arrows).reshape(-1, 2, 3)


def wind_arrow_viser(est: wire.StateEstimate, scale_m_per_m_s: float = 0.5, above_m: float = 1.6) -> FloatArray | None:
    """An arrow (1, 2, 3) above the blimp along the estimated wind (None when not estimated or calm)."""
    w = np.asarray(est.wind_ned_m_s, dtype=float)
    if not np.all(np.isfinite(w)) or np.linalg.norm(w) < 0.05:
        return None
    start = np.asarray(est.position_ned_m) + np.array([0.0, 0.0, -above_m])
    return np.array([[ned_to_viser(start), ned_to_viser(start + w * scale_m_per_m_s)]])


def polyline_segments(points_ned: Iterable[Sequence[float]]) -> FloatArray:
    """Consecutive points (NED) as line segments in viser's world, shape (N-1, 2, 3); NaN points skipped."""
    pts = [ned_to_viser(p) for p in points_ned if all(math.isfinite(v) for v in p)]
    if len(pts) < 2:
        return np.zeros((0, 2, 3))
    a = np.array(pts)
    return np.stack([a[:-1], a[1:]], axis=1)


def fill_gaps(values: FloatArray, fallback: FloatArray) -> FloatArray:
    """NaN entries replaced by the last finite value before them (or the first after); all NaN: ``fallback``.

    uPlot's auto-scaling breaks on NaN (no axis, no line), so plotted series carry no NaN.
    """
    v = np.asarray(values, dtype=float)
    ok = np.isfinite(v)
    if ok.all():
        return v
    if not ok.any():
        return np.asarray(fallback, dtype=float).copy()
    idx = np.where(ok, np.arange(len(v)), 0)
    np.maximum.accumulate(idx, out=idx)
    out = v[idx]
    first = int(np.argmax(ok))
    out[:first] = v[first]
    return out


LINK_REPORT_STALE_S = 3.0
"""A vehicle status (bridge, ~2 Hz) older than this means the bridge or its link is gone."""


def link_down(state: DashboardState, now_s: float) -> tuple[bool, float]:
    """(down, for how long in s): the bridge reports the link down, or its reports stopped. Unknown
    (no report ever) is not "down" here; the status panel says so."""
    vs = state.get(wire.VehicleStatus)
    if not isinstance(vs, wire.VehicleStatus):
        return False, 0.0
    report_age = state.age_s(wire.VehicleStatus, now_s)
    if report_age > LINK_REPORT_STALE_S:
        return True, report_age
    if not vs.link_ok:
        hb = vs.heartbeat_age_s
        return True, (hb if math.isfinite(hb) else report_age)
    return False, 0.0


def fmt_age(age_s: float) -> str:
    if not math.isfinite(age_s):
        return "never"
    if age_s < 10:
        return f"{age_s:.1f} s"
    if age_s < 120:
        return f"{age_s:.0f} s"
    return f"{age_s / 60:.0f} min"


def status_lines(state: DashboardState, now_s: float, replay: bool = False) -> list[tuple[str, str, str]]:
    """The status panel as (label, value, level) rows; level is "ok", "warn" or "bad"."""
    rows: list[tuple[str, str, str]] = []
    vs = state.get(wire.VehicleStatus)
    ss = state.get(wire.SupervisorStatus)
    est = state.get(wire.StateEstimate)
    vs_age = state.age_s(wire.VehicleStatus, now_s)
    if isinstance(vs, wire.VehicleStatus):
        link_ok = vs.link_ok and vs_age < 3.0
        hb = "" if math.isnan(vs.heartbeat_age_s) else f", heartbeat {vs.heartbeat_age_s:.1f} s"
        rows.append(("link", f"{'up' if link_ok else 'DOWN'} (report {fmt_age(vs_age)} ago{hb})",
                     "ok" if link_ok else "bad"))
        rows.append(("armed", "ARMED" if vs.armed else "disarmed", "warn" if vs.armed else "ok"))
        if vs.failsafe:
            rows.append(("vehicle", "FAILSAFE (command loss)", "bad"))
        batt = "n/a" if math.isnan(vs.battery_voltage_v) else f"{vs.battery_voltage_v:.2f} V"
        if not math.isnan(vs.battery_remaining_pct):
            batt += f" {vs.battery_remaining_pct:.0f} %"
        low = not math.isnan(vs.battery_remaining_pct) and vs.battery_remaining_pct < 20
        rows.append(("battery", batt, "bad" if low else "ok"))
    else:
        rows.append(("link", "no vehicle status yet", "bad"))
    if isinstance(ss, wire.SupervisorStatus):
        ss_age = state.age_s(wire.SupervisorStatus, now_s)
        level = {"armed": "ok", "disarmed": "ok", "landed": "ok", "hold": "warn"}.get(ss.state, "bad")
        if ss_age > 2.0:
            level = "bad"
        rows.append(("supervisor", f"{ss.state.upper()}: {ss.reason}" + (f" (gcs silent {fmt_age(ss_age)})"
                                                                        if ss_age > 2.0 else ""), level))
        rows.append(("controller", f"{ss.controller} ({'ok' if ss.controller_ok else 'FAILED'})",
                     "ok" if ss.controller_ok else "bad"))
        rows.append(("solve time", f"{ss.solve_time_ms:.2f} ms, {ss.deadline_misses} deadline misses",
                     "warn" if ss.deadline_misses else "ok"))
        rows.append(("lock", ss.lock_holder or "free", "ok"))
    else:
        rows.append(("supervisor", "no ground-station status yet", "bad"))
    est_age = state.age_s(wire.StateEstimate, now_s)
    if isinstance(est, wire.StateEstimate):
        stale = est_age > STALE_AFTER_S
        health = "healthy" if est.healthy else "UNHEALTHY"
        rows.append(("estimator", f"{health} ({est.source}), age {fmt_age(est_age)}" + (" STALE" if stale else ""),
                     "bad" if stale or not est.healthy else "ok"))
        n, e, d = est.position_ned_m
        rows.append(("position", f"N {n:+.2f} E {e:+.2f} alt {-d:.2f} m", "ok"))
    else:
        rows.append(("estimator", "no estimate yet", "bad"))
    home = state.get(wire.NedOrigin)
    if isinstance(home, wire.NedOrigin):  # outdoors: where the NED origin (and so every target) is
        rows.append(("home", home_label(home).removeprefix("home "), "ok"))
    if replay:
        rows.insert(0, ("mode", "REPLAY (commands disabled)", "warn"))
    return rows


PREFLIGHT_COLOURS = {"pass": "#1b7f3b", "fail": "#c62828", "skip": "#777777", "overridden": "#b36b00"}
PREFLIGHT_STALE_S = 3.0
"""A preflight report older than this is shown as stale (the station publishes one every second)."""


def preflight_rows(report: wire.PreflightReport) -> list[tuple[str, str, str, str, str]]:
    """The preflight as (item, result, measured, limit, reason) rows; a failed item with a standing override
    reads "overridden" with the operator in the reason."""
    rows = []
    for i, name in enumerate(report.names):
        result, reason = report.results[i], report.reasons[i]
        by = report.overridden_by[i] if i < len(report.overridden_by) else ""
        if result == "fail" and by:
            result, reason = "overridden", f"{reason} (overridden by {by})"
        rows.append((name, result, report.measured[i], report.limits[i], reason))
    return rows


def preflight_overridable(report: wire.PreflightReport | None) -> tuple[str, ...]:
    """The items an override button is offered for: failed, overridable, not overridden yet."""
    if report is None:
        return ()
    return tuple(n for i, n in enumerate(report.names) if report.results[i] == "fail" and report.overridable[i]
                 and not report.overridden_by[i])


def preflight_html(report: wire.PreflightReport | None, age_s: float) -> str:
    """The preflight table of the Control tab (one row per item, coloured by result)."""
    if report is None:
        return '<div id="blimp-preflight" style="font-size:0.8em">preflight: no report from the ground station</div>'
    head = html.escape(report.summary) + ("" if age_s <= PREFLIGHT_STALE_S else f" (report {fmt_age(age_s)} old)")
    colour = "#1b7f3b" if report.armable and age_s <= PREFLIGHT_STALE_S else "#c62828"
    cells = "".join(
        f'<tr title="{html.escape(reason)}"><td style="padding:1px 4px">{html.escape(name)}</td>'
        f'<td style="padding:1px 4px;color:{PREFLIGHT_COLOURS.get(result, "#000")};font-weight:600">'
        f'{html.escape(result.upper())}</td><td style="padding:1px 4px">{html.escape(measured)}</td>'
        f'<td style="padding:1px 4px;color:#555">{html.escape(limit)}</td></tr>'
        for name, result, measured, limit, reason in preflight_rows(report))
    why = "".join(f'<div style="color:{PREFLIGHT_COLOURS[result]}">{html.escape(name)}: {html.escape(reason)}</div>'
                  for name, result, _, _, reason in preflight_rows(report) if result in ("fail", "overridden"))
    return (f'<div id="blimp-preflight" style="font-size:0.8em"><div style="color:{colour};font-weight:600">'
            f'preflight: {head}</div><table style="width:100%">{cells}</table>{why}</div>')
