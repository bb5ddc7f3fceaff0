"""The preflight check the supervisor runs before it arms: one item per thing that must be right, pure.

:func:`evaluate` takes a snapshot of the station (:class:`PreflightInputs`, built by
``gcs.station.Station.preflight``) and returns one :class:`PreflightItem` per
:class:`blimp.wire.PreflightCheck`, each "pass", "fail" or "skip" with what was measured, the limit
and a one-line reason:

==================  ============================================================================
link                the bridge's report is fresh (``link_timeout_s``) and says the link is up
signing             MAVLink 2 signing on (fails only with ``require_signing``; else skipped)
estimator           the estimate is fresh (``stale_hold_s``) and healthy
position_fix        VICON: every marker of the vehicle seen in the last ``marker_window_s``;
                    GPS/IMU: a 3-D fix, ``eph`` and satellites within limits, fresh
battery             remaining % and voltage at or above the limits (skipped if not reported,
                    unless ``require_battery``)
geofence            the estimated position inside the geofence
wind                the wind estimate below ``wind_margin`` x the holdable wind (``gcs.envelope``)
controller_review   the active controller's design review did not fail
command_path        the last arm's command round trip within ``max_command_round_trip_s``, and
                    the vehicle heard within ``max_vehicle_silence_s`` (see below)
==================  ============================================================================

The supervisor (``gcs.supervisor``) refuses to arm while an item fails, unless the lock holder sent an
``override`` command naming it (logged as a WARNING and a station event, shown on the dashboard); an
override stands for the next arm only, and for at most ``override_valid_s``. Link, estimator, geofence
and the controller review cannot be overridden: the supervisor refuses to arm without them anyway.

The command round trip. Before the first arm the station has no command to time: the bridge forwards
no setpoint and acknowledges nothing to the station while disarmed (``VehicleStatus`` carries no ack
time). So before the first arm the item measures what it can, how long ago the vehicle was last heard
as the station knows it (the heartbeat age in the bridge's last report plus that report's age), and says
so; from the first arm on it also holds the measured arm round trip (the arm order published to the
vehicle reporting armed, on the station clock) to its deadline.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from blimp.config import require
from blimp.geofence import GeofenceConfig
from blimp.wire import GpsFix, PreflightCheck, PreflightReport, PreflightResult, StateEstimate, VehicleStatus

C = PreflightCheck
PASS, FAIL, SKIP = PreflightResult.PASS, PreflightResult.FAIL, PreflightResult.SKIP
HARD = frozenset({C.LINK, C.ESTIMATOR, C.GEOFENCE, C.CONTROLLER_REVIEW})
"""Items an override cannot lift: the supervisor does not arm without them."""


@dataclass(frozen=True)
class PreflightConfig:
    """Limits of the preflight check (``[gcs.supervisor.preflight]``). The defaults pass the emulator;
    docs/real-blimp.md has the values for a real vehicle."""

    require_signing: bool = False
    """Fail ``signing`` when the link is not signed (on for a real vehicle)."""
    min_markers: int = 0
    """Markers that must have been seen in the last ``marker_window_s`` (0: all of the vehicle's)."""
    marker_window_s: float = 1.0
    """A marker counts as visible when seen in a frame this recent, s (rides out a brief occlusion)."""
    gps_min_fix_type: int = 3
    """Lowest GPS fix type (MAVLink GPS_FIX_TYPE: 2 2-D, 3 3-D, 4 DGPS, 5-6 RTK)."""
    gps_max_eph_m: float = 3.0
    """Largest horizontal accuracy (1 sigma), m."""
    gps_min_satellites: int = 6
    gps_max_age_s: float = 1.0
    """The last fix must be this recent (station clock), s."""
    require_battery: bool = False
    """Fail ``battery`` when the vehicle reports neither voltage nor charge (else: skipped)."""
    min_battery_pct: float = 40.0
    """Lowest remaining charge to take off with, percent."""
    min_battery_v: float = math.nan
    """Lowest battery voltage, V (NaN: not checked; 3S LiPo: 11.1)."""
    max_vehicle_silence_s: float = 2.0
    """The vehicle last heard at most this long ago (the heartbeat age in the bridge's report plus the
    report's age): a 1 Hz heartbeat and a 2 Hz report come to 1.5 s at worst, s."""
    max_command_round_trip_s: float = 0.5
    """Deadline of the arm round trip (arm order out, armed vehicle status in), s: the vehicle's command-loss
    timeout (``FS_CMD_TMO``, 0.5 s): a command path slower than that trips the vehicle's failsafe."""
    override_valid_s: float = 120.0
    """An operator's override lapses after this long if no arm used it, s."""

    def validate(self) -> None:
        for name in ("marker_window_s", "gps_max_eph_m", "gps_max_age_s", "max_vehicle_silence_s",
                     "max_command_round_trip_s", "override_valid_s"):
            v = getattr(self, name)
            require(math.isfinite(v) and v > 0, f"preflight.{name} must be finite and > 0, got {v}")
        require(self.min_markers >= 0, f"preflight.min_markers must be >= 0, got {self.min_markers}")
        require(0 <= self.gps_min_fix_type <= 8, f"preflight.gps_min_fix_type must be in [0, 8], got "
                f"{self.gps_min_fix_type}")
        require(self.gps_min_satellites >= 0, f"preflight.gps_min_satellites must be >= 0, got "
                f"{self.gps_min_satellites}")
        require(math.isfinite(self.min_battery_pct) and 0 <= self.min_battery_pct <= 100,
                f"preflight.min_battery_pct must be in [0, 100], got {self.min_battery_pct}")
        v = self.min_battery_v
        require(math.isnan(v) or (math.isfinite(v) and v > 0), f"preflight.min_battery_v must be > 0 or nan, got {v}")


@dataclass(frozen=True)
class PreflightItem:
    name: str
    """A :class:`blimp.wire.PreflightCheck` value."""
    result: str
    """"pass", "fail" or "skip"."""
    measured: str
    limit: str
    reason: str

    @property
    def overridable(self) -> bool:
        return self.name not in HARD

    @property
    def failed(self) -> bool:
        return self.result == FAIL

    def line(self) -> str:
        """"battery: 32 % < 40 %" style, for refusals and logs."""
        return f"{self.name}: {self.reason}"


@dataclass(frozen=True)
class PreflightInputs:
    """What the check looks at (the station's state at one moment, station clock)."""

    status: VehicleStatus | None
    """The bridge's last vehicle report (None: none yet)."""
    status_age_s: float
    """Seconds since that report arrived (NaN: none)."""
    estimate: StateEstimate | None
    """The last tick's estimate (None: none yet)."""
    estimate_age_s: float
    """Seconds since the last healthy estimate (NaN: none)."""
    estimator_source: str
    """"vicon", "gps_imu" (the configured source) or the estimate's own ("truth" in simulation)."""
    marker_names: tuple[str, ...] = ()
    """The vehicle's markers."""
    marker_seen_age_s: tuple[float, ...] = ()
    """Seconds since each marker was last seen (NaN: never), same order."""
    gps: GpsFix | None = None
    """The last GPS fix (None: none)."""
    gps_age_s: float = math.nan
    """Seconds since it arrived."""
    geofence: GeofenceConfig = GeofenceConfig()
    link_timeout_s: float = 2.0
    stale_hold_s: float = 0.3
    wind_m_s: float = math.nan
    """Horizontal wind estimate, m/s (NaN: none)."""
    wind_limit_m_s: float = math.nan
    """Wind at which the envelope's advisory is raised (margin x holdable), m/s."""
    wind_held: bool = False
    """The wind filter is held (the hull on the floor): the figure is the last airborne one or the prior."""
    controller: str = ""
    review: str = "pass"
    """The active controller's design-review verdict: "pass", "warn" or "fail: why"."""
    arm_round_trip_s: float = math.nan
    """The last arm's measured round trip, s (NaN: no arm confirmed yet)."""


def _age(s: float) -> str:
    return "never" if not math.isfinite(s) else f"{s:.2f} s"


def _link(i: PreflightInputs) -> PreflightItem:
    s, age, lim = i.status, i.status_age_s, i.link_timeout_s
    limit = f"report <= {lim:g} s old, link up"
    if s is None:
        return PreflightItem(C.LINK, FAIL, "no report", limit, "no vehicle status from the bridge yet")
    measured = f"{'up' if s.link_ok else 'DOWN'}, report {_age(age)} old"
    if not (age <= lim):
        return PreflightItem(C.LINK, FAIL, measured, limit, f"the bridge's report is {_age(age)} old (> {lim:g} s)")
    if not s.link_ok:
        return PreflightItem(C.LINK, FAIL, measured, limit, "the bridge reports the vehicle link down "
                             f"(heartbeat {_age(s.heartbeat_age_s)} old)")
    return PreflightItem(C.LINK, PASS, measured, limit, "link up")


def _signing(i: PreflightInputs, c: PreflightConfig) -> PreflightItem:
    s = i.status
    limit = "signed" if c.require_signing else "signed (not required)"
    if s is None:
        return PreflightItem(C.SIGNING, FAIL if c.require_signing else SKIP, "no report", limit,
                             "no vehicle status from the bridge yet")
    if s.signing:
        return PreflightItem(C.SIGNING, PASS, "signed", limit, "MAVLink 2 signing on")
    if c.require_signing:
        return PreflightItem(C.SIGNING, FAIL, "unsigned", limit, "the vehicle link is not signed "
                             "(bridge --signing-key) and require_signing is set")
    return PreflightItem(C.SIGNING, SKIP, "unsigned", limit, "unsigned link allowed (require_signing = false)")


def _estimator(i: PreflightInputs) -> PreflightItem:
    e, age, lim = i.estimate, i.estimate_age_s, i.stale_hold_s
    limit = f"healthy, <= {lim:g} s old"
    if e is None or not math.isfinite(age):
        return PreflightItem(C.ESTIMATOR, FAIL, "none", limit, "no state estimate yet")
    measured = f"{'healthy' if e.healthy else 'UNHEALTHY'} ({e.source}), {age:.2f} s old"
    if age > lim + 1e-9:
        return PreflightItem(C.ESTIMATOR, FAIL, measured, limit, f"estimate stale ({age:.2f} s > {lim:g} s)")
    if not e.healthy:
        return PreflightItem(C.ESTIMATOR, FAIL, measured, limit, "the estimator reports unhealthy")
    return PreflightItem(C.ESTIMATOR, PASS, measured, limit, f"healthy {e.source} estimate")


def _markers(i: PreflightInputs, c: PreflightConfig) -> PreflightItem:
    names, ages, w = i.marker_names, i.marker_seen_age_s, c.marker_window_s
    need = c.min_markers or len(names)
    limit = f">= {need} of {len(names)} seen in {w:g} s"
    seen = [n for n, a in zip(names, ages, strict=True) if a <= w]
    missing = [n for n in names if n not in seen]
    measured = f"{len(seen)} of {len(names)}"
    if len(seen) >= need and need > 0:
        return PreflightItem(C.POSITION_FIX, PASS, measured, limit, f"markers seen: {', '.join(seen)}")
    return PreflightItem(C.POSITION_FIX, FAIL, measured, limit, f"{len(seen)} of {len(names)} markers seen in the "
                         f"last {w:g} s; missing: {', '.join(missing) or 'none'}")


def _gps(i: PreflightInputs, c: PreflightConfig) -> PreflightItem:
    g, age = i.gps, i.gps_age_s
    limit = (f"fix >= {c.gps_min_fix_type}, eph <= {c.gps_max_eph_m:g} m, >= {c.gps_min_satellites} sats, "
             f"<= {c.gps_max_age_s:g} s old")
    if g is None:
        return PreflightItem(C.POSITION_FIX, FAIL, "no fix", limit, "no GPS fix received yet")
    measured = f"fix {g.fix_type}, eph {g.eph_m:.1f} m, {g.satellites} sats, {_age(age)} old"
    why = []
    if g.fix_type < c.gps_min_fix_type:
        why.append(f"fix type {g.fix_type} < {c.gps_min_fix_type}")
    if not g.eph_m <= c.gps_max_eph_m:
        why.append(f"eph {g.eph_m:.1f} m > {c.gps_max_eph_m:g} m")
    if g.satellites < c.gps_min_satellites:
        why.append(f"{g.satellites} satellites < {c.gps_min_satellites}")
    if not age <= c.gps_max_age_s:
        why.append(f"last fix {_age(age)} old > {c.gps_max_age_s:g} s")
    if why:
        return PreflightItem(C.POSITION_FIX, FAIL, measured, limit, "GPS: " + "; ".join(why))
    return PreflightItem(C.POSITION_FIX, PASS, measured, limit, "GPS fix good")


def _position_fix(i: PreflightInputs, c: PreflightConfig) -> PreflightItem:
    if i.estimator_source == "vicon":
        return _markers(i, c)
    if i.estimator_source == "gps_imu":
        return _gps(i, c)
    return PreflightItem(C.POSITION_FIX, SKIP, "-", "-", f"estimate source {i.estimator_source!r}: no markers "
                         "or GPS to check")


def _battery(i: PreflightInputs, c: PreflightConfig) -> PreflightItem:
    s = i.status
    v_lim = "" if math.isnan(c.min_battery_v) else f", >= {c.min_battery_v:g} V"
    limit = f">= {c.min_battery_pct:g} %{v_lim}"
    v, pct = (s.battery_voltage_v, s.battery_remaining_pct) if s is not None else (math.nan, math.nan)
    if math.isnan(v) and math.isnan(pct):
        return PreflightItem(C.BATTERY, FAIL if c.require_battery else SKIP, "not reported", limit,
                             "the vehicle reports no battery" + ("" if c.require_battery
                                                                 else " (require_battery = false)"))
    measured = ", ".join(x for x in ("" if math.isnan(v) else f"{v:.2f} V",
                                     "" if math.isnan(pct) else f"{pct:.0f} %") if x)
    why = []
    if not math.isnan(pct) and pct < c.min_battery_pct:
        why.append(f"{pct:.0f} % < {c.min_battery_pct:g} %")
    if not math.isnan(c.min_battery_v) and not math.isnan(v) and v < c.min_battery_v:
        why.append(f"{v:.2f} V < {c.min_battery_v:g} V")
    if why:
        return PreflightItem(C.BATTERY, FAIL, measured, limit, "battery low: " + "; ".join(why))
    return PreflightItem(C.BATTERY, PASS, measured, limit, "battery good")


def _geofence(i: PreflightInputs) -> PreflightItem:
    f = i.geofence
    limit = (f"inside N [{f.north_m[0]:g}, {f.north_m[1]:g}] E [{f.east_m[0]:g}, {f.east_m[1]:g}] "
             f"D [{f.down_m[0]:g}, {f.down_m[1]:g}] m")
    e = i.estimate
    if e is None or not all(math.isfinite(v) for v in e.position_ned_m):
        return PreflightItem(C.GEOFENCE, FAIL, "no position", limit, "no estimated position yet")
    p = e.position_ned_m
    margin = min(min(v - lo, hi - v) for v, (lo, hi) in zip(p, (f.north_m, f.east_m, f.down_m), strict=True))
    measured = f"N {p[0]:+.2f} E {p[1]:+.2f} D {p[2]:+.2f} m ({margin:.2f} m inside)"
    if not f.contains(p):
        return PreflightItem(C.GEOFENCE, FAIL, f"N {p[0]:+.2f} E {p[1]:+.2f} D {p[2]:+.2f} m", limit,
                             f"the vehicle is {-margin:.2f} m outside the geofence")
    return PreflightItem(C.GEOFENCE, PASS, measured, limit, "inside the geofence")


def _wind(i: PreflightInputs) -> PreflightItem:
    w, lim = i.wind_m_s, i.wind_limit_m_s
    limit = f"< {lim:.2f} m/s" if math.isfinite(lim) else "-"
    held = " (held on the floor: the last airborne estimate, or the filter's prior)" if i.wind_held else ""
    if not math.isfinite(w):
        return PreflightItem(C.WIND, SKIP, "none", limit, "no wind estimate")
    measured = f"{w:.2f} m/s"
    if math.isfinite(lim) and w >= lim:
        return PreflightItem(C.WIND, FAIL, measured, limit, f"wind {w:.2f} m/s at or beyond the envelope "
                             f"({lim:.2f} m/s): targets may not be held{held}")
    return PreflightItem(C.WIND, PASS, measured, limit, f"inside the envelope{held}")


def _review(i: PreflightInputs) -> PreflightItem:
    v = i.review
    measured = v if len(v) <= 60 else v[:57] + "..."
    if v.startswith("fail"):
        return PreflightItem(C.CONTROLLER_REVIEW, FAIL, measured, "not fail", f"{i.controller}: design review {v}")
    return PreflightItem(C.CONTROLLER_REVIEW, PASS, measured, "not fail", f"{i.controller}: design review {v}")


def _command_path(i: PreflightInputs, c: PreflightConfig) -> PreflightItem:
    s = i.status
    rt = i.arm_round_trip_s
    limit = (f"vehicle heard <= {c.max_vehicle_silence_s:g} s ago; arm round trip <= "
             f"{c.max_command_round_trip_s * 1e3:.0f} ms")
    if s is None or not math.isfinite(s.heartbeat_age_s) or not math.isfinite(i.status_age_s):
        return PreflightItem(C.COMMAND_PATH, FAIL, "never heard", limit, "no vehicle heartbeat reported yet")
    silence = s.heartbeat_age_s + i.status_age_s
    measured = f"heard {silence:.2f} s ago" + (f", arm round trip {rt * 1e3:.0f} ms" if math.isfinite(rt) else "")
    why = []
    if silence > c.max_vehicle_silence_s:
        why.append(f"vehicle last heard {silence:.2f} s ago (heartbeat {s.heartbeat_age_s:.2f} s in a report "
                   f"{i.status_age_s:.2f} s old) > {c.max_vehicle_silence_s:g} s")
    if math.isfinite(rt) and rt > c.max_command_round_trip_s:
        why.append(f"last arm round trip {rt * 1e3:.0f} ms > {c.max_command_round_trip_s * 1e3:.0f} ms")
    if why:
        return PreflightItem(C.COMMAND_PATH, FAIL, measured, limit, "; ".join(why))
    if math.isfinite(rt):
        return PreflightItem(C.COMMAND_PATH, PASS, measured, limit, "arm round trip measured at the last arm")
    return PreflightItem(C.COMMAND_PATH, PASS, measured, limit, "no round trip before the first arm (nothing is "
                         "acknowledged to the station while disarmed): vehicle heartbeat plus report age instead")


def evaluate(inputs: PreflightInputs, config: PreflightConfig) -> tuple[PreflightItem, ...]:
    """Every item, in :class:`blimp.wire.PreflightCheck` order."""
    i, c = inputs, config
    return (_link(i), _signing(i, c), _estimator(i), _position_fix(i, c), _battery(i, c), _geofence(i), _wind(i),
            _review(i), _command_path(i, c))


def failed(items: Sequence[PreflightItem]) -> list[PreflightItem]:
    return [it for it in items if it.failed]


def report(stamp_ns: int, items: Sequence[PreflightItem], overrides: dict[str, str]) -> PreflightReport:
    """The wire message of ``items``; ``overrides``: item name -> the operator whose override stands."""
    blocking = [it.name for it in items if it.failed and it.name not in overrides]
    bad = [it.name for it in items if it.failed]
    if not bad:
        summary = "all items pass"
    elif not blocking:
        summary = f"failed, overridden: {', '.join(bad)}"
    else:
        summary = f"failed: {', '.join(blocking)}" + (
            f" (overridden: {', '.join(n for n in bad if n not in blocking)})" if len(bad) > len(blocking) else "")
    return PreflightReport(stamp_ns, tuple(it.name for it in items), tuple(str(it.result) for it in items),
                           tuple(it.measured for it in items), tuple(it.limit for it in items),
                           tuple(it.reason for it in items), tuple(it.overridable for it in items),
                           tuple(overrides.get(it.name, "") for it in items), not blocking, summary)
