"""What the vehicle can hold in the wind there is, and what the station says when it cannot (pure).

The blimp holds a point in a steady wind only nose into the air, and only up to the speed at which a
trim exists within its force limits (:func:`holdable_wind_m_s`: the first head-wind speed without one,
from the airframe's model; the thesis airframe about 2.2 m/s). The station compares its wind estimate
with that figure and the vehicle's position with where guidance wants it, and raises **advisories**
(:class:`blimp.wire.Advisory` on ``gcs/advisory``, in the status line, the log and on the dashboard):

* ``wind_beyond_envelope``: the estimated wind is at or above ``wind_margin`` × the holdable wind;
  said before and during a flight (whenever the wind estimate says so), so an operator learns it before
  a target is missed, not after;
* ``off_reference``: armed and farther than ``off_reference_m`` from guidance's reference point: the
  vehicle is being blown away (or cannot follow), and the station says so long before it is 5 m off;
* ``off_target``: armed, farther from the active target than ``off_target_m``, and either farther than it
  was when the target became active (plus ``off_target_slack_m``) or moving away from it faster than
  ``off_target_drift_m_s``: it is being carried away from where it was sent. The speed matters for a hull
  that is already drifting when a target is given: its distance at activation is no reference, and the
  distance alone would say so only once it has gone another ``off_target_slack_m``.

An advisory is raised at once and cleared only after its condition has been false for ``clear_after_s``
(no flicker at the threshold). :class:`Envelope` returns a message on its first view (all clear or
not), on every change and every ``repeat_s`` while one is raised.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from blimp.config import require
from blimp.frames import FloatArray
from blimp.linearize import wind_trim
from blimp.model import AirshipModel
from blimp.params import AirshipParams
from blimp.wire import Advisory, AdvisoryCode, Vec3


@dataclass(frozen=True)
class EnvelopeConfig:
    """When the station speaks up."""

    holdable_wind_m_s: float = math.nan
    """The highest steady wind the vehicle holds a point in, m/s (NaN: from the airframe's trims)."""
    wind_margin: float = 0.9
    """``wind_beyond_envelope`` from this fraction of the holdable wind."""
    off_reference_m: float = 3.0
    """``off_reference`` when the vehicle is farther than this from guidance's reference, m."""
    off_target_m: float = 4.5
    """``off_target`` only farther than this from the active target, m..."""
    off_target_slack_m: float = 0.3
    """... and farther than it was when the target became active by this much, m (or:)"""
    off_target_drift_m_s: float = 0.5
    """... moving away from the target faster than this, m/s."""
    clear_after_s: float = 3.0
    """An advisory clears after its condition has been false this long, s."""
    repeat_s: float = 1.0
    """A raised advisory is published again at this period, s."""

    def validate(self) -> None:
        h = self.holdable_wind_m_s
        require(math.isnan(h) or (math.isfinite(h) and h >= 0.0),
                f"holdable_wind_m_s must be >= 0 or NaN (from the airframe), got {h}")
        require(0.0 < self.wind_margin <= 1.0, f"wind_margin must be in (0, 1], got {self.wind_margin}")
        for name in ("off_reference_m", "off_target_m", "off_target_slack_m", "off_target_drift_m_s",
                     "clear_after_s", "repeat_s"):
            v = getattr(self, name)
            require(math.isfinite(v) and v > 0.0, f"{name} must be finite and > 0, got {v}")


@functools.lru_cache(maxsize=64)
def holdable_wind_m_s(params: AirshipParams, *, step_m_s: float = 0.25, up_to_m_s: float = 12.0) -> float:
    """The lowest head-wind speed at which no nose-into-wind trim holds a point within the force limits
    (scanned in ``step_m_s`` steps from still air, then bisected to 0.02 m/s), m/s; ``up_to_m_s`` if
    every speed up to it trims. Above a gap trims may exist again (the thesis airframe's from about
    3 m/s): a vehicle cannot get there through the gap, so the envelope ends at the first one."""
    model = AirshipModel(params)

    def trims(speed: float) -> bool:
        try:
            wind_trim(model, (-speed, 0.0, 0.0))
        except ValueError:
            return False
        return True

    ok = 0.0
    speed = step_m_s
    while speed <= up_to_m_s + 1e-9:
        if not trims(speed):
            bad = speed
            while bad - ok > 0.02:
                mid = 0.5 * (ok + bad)
                ok, bad = (mid, bad) if trims(mid) else (ok, mid)
            return round(ok, 2)
        ok = speed
        speed += step_m_s
    return up_to_m_s


class Envelope:
    """Advisories from the wind estimate and the distance to the reference (see the module docstring)."""

    def __init__(self, config: EnvelopeConfig, params: AirshipParams) -> None:
        config.validate()
        self.config = config
        h = config.holdable_wind_m_s
        self.holdable_wind_m_s = holdable_wind_m_s(params) if math.isnan(h) else h
        self.active: tuple[str, ...] = ()
        self.text = ""
        self.raised = 0
        """Advisories raised so far (rising edges)."""
        self._false_since: dict[str, int] = {}
        self._next_ns: int | None = None
        self.wind_m_s = math.nan
        self.off_reference_m = math.nan
        self._peak_wind_m_s = 0.0
        self._peak_off_m = 0.0
        self._target: tuple[float, float, float] | None = None
        self._start_m = math.nan
        self.off_target_m = math.nan
        self.receding_m_s = math.nan

    def _target_distance(self, position: Vec3 | FloatArray | None, target: Vec3 | None, armed: bool) -> float:
        """Distance to the active target (NaN: none, or not flying); notes where a new target started from."""
        if not armed or position is None or target is None or not all(math.isfinite(v) for v in target):
            self._target = None
            return math.nan
        d = float(np.linalg.norm(np.asarray(position, dtype=float) - np.asarray(target, dtype=float)))
        t = (float(target[0]), float(target[1]), float(target[2]))
        if t != self._target:
            self._target, self._start_m = t, d
        return d

    @staticmethod
    def _receding_m_s(position: Vec3 | FloatArray | None, velocity: Vec3 | FloatArray | None,
                      target: Vec3 | None) -> float:
        """The speed away from the target (negative: towards it; NaN: unknown), m/s."""
        if position is None or velocity is None or target is None:
            return math.nan
        away = np.asarray(position, dtype=float) - np.asarray(target, dtype=float)
        d = float(np.linalg.norm(away))
        return float(np.dot(np.asarray(velocity, dtype=float), away) / d) if d > 0.0 else math.nan

    def update(self, stamp_ns: int, wind_ned_m_s: Vec3 | FloatArray | None, position_ned_m: Vec3 | FloatArray | None,
               reference_ned_m: Vec3 | FloatArray | None, armed: bool, target_ned_m: Vec3 | None = None,
               velocity_ned_m_s: Vec3 | FloatArray | None = None) -> Advisory | None:
        """This tick's view; the advisory message when it changed or is due again, else None."""
        c = self.config
        self.off_target_m = to_target = self._target_distance(position_ned_m, target_ned_m, armed)
        self.receding_m_s = receding = self._receding_m_s(position_ned_m, velocity_ned_m_s, target_ned_m)
        w = np.asarray(wind_ned_m_s if wind_ned_m_s is not None else (math.nan,) * 3, dtype=float)
        self.wind_m_s = float(math.hypot(w[0], w[1]))
        off = math.nan
        if armed and position_ned_m is not None and reference_ned_m is not None:
            delta = np.asarray(position_ned_m, dtype=float) - np.asarray(reference_ned_m, dtype=float)
            off = float(np.linalg.norm(delta))
        self.off_reference_m = off
        now = {AdvisoryCode.WIND_BEYOND_ENVELOPE: math.isfinite(self.wind_m_s)
               and self.wind_m_s >= c.wind_margin * self.holdable_wind_m_s,
               AdvisoryCode.OFF_REFERENCE: math.isfinite(off) and off > c.off_reference_m,
               AdvisoryCode.OFF_TARGET: math.isfinite(to_target)
               and to_target > c.off_target_m
               and (to_target > self._start_m + c.off_target_slack_m or receding > c.off_target_drift_m_s)}
        active = []
        for code, cond in now.items():
            if cond:
                self._false_since.pop(code, None)
                active.append(code)
            elif code in self.active:
                since = self._false_since.setdefault(code, stamp_ns)
                if (stamp_ns - since) * 1e-9 < c.clear_after_s:
                    active.append(code)
        new = tuple(str(a) for a in active)
        # the sentence names the worst of the episode (not a lull's figure while the advisory is held)
        wind_raised = AdvisoryCode.WIND_BEYOND_ENVELOPE in new
        off_raised = AdvisoryCode.OFF_REFERENCE in new
        self._peak_wind_m_s = max(self._peak_wind_m_s, self.wind_m_s) if wind_raised else 0.0
        self._peak_off_m = max(self._peak_off_m, off) if off_raised and math.isfinite(off) else (
            self._peak_off_m if off_raised else 0.0)
        changed = new != self.active
        self.raised += sum(1 for a in new if a not in self.active)
        self.active = new
        self.text = self._sentence()
        # the first view is said too (all clear or not): listeners and the log learn the state from the start
        due = self._next_ns is None or (bool(new) and stamp_ns >= self._next_ns)
        if not (changed or due):
            return None
        self._next_ns = stamp_ns + round(c.repeat_s * 1e9)
        return Advisory(stamp_ns, self.active, self.text, self.wind_m_s, self.holdable_wind_m_s, off)

    def _sentence(self) -> str:
        parts = []
        if AdvisoryCode.WIND_BEYOND_ENVELOPE in self.active:
            parts.append(f"wind {self._peak_wind_m_s:.1f} m/s is at the limit of what this airframe holds "
                         f"({self.holdable_wind_m_s:.1f} m/s nose into the wind): targets may not be held")
        if AdvisoryCode.OFF_REFERENCE in self.active:
            parts.append(f"blown off: {self._peak_off_m:.1f} m from the reference")
        if AdvisoryCode.OFF_TARGET in self.active:
            drift = (f", moving away at {self.receding_m_s:.1f} m/s"
                     if self.receding_m_s > self.config.off_target_drift_m_s else "")
            parts.append(f"carried away from the target: {self.off_target_m:.1f} m off "
                         f"(started {self._start_m:.1f} m away{drift})" if math.isfinite(self.off_target_m)
                         else "was carried away from the target")
        return "; ".join(parts)
