"""One flight's parameters, drawn from (master seed, flight index): the mission, start, wind, mismatch, seeds.

:func:`sample_plan` is the only place randomness enters a campaign. Flight ``i``'s generator is
``numpy.random.default_rng(SeedSequence(seed, spawn_key=(i,)))``, so its draw depends on nothing
else: not the engine, the worker count, the order flights run in, nor the controller. Every controller
flies the same flight ``i`` (same targets, air and model error: a paired comparison). A
:class:`FlightPlan` holds every drawn number, so it re-flies the flight exactly from ``results.json``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from blimp.wire import Vec3
from plant_emulator.wind import GustConfig
from studies.campaign.spec import AIRFRAME_NAMES, CampaignSpec, MissionSpec, Range


@dataclass(frozen=True)
class FlightPlan:
    """Everything one flight needs (JSON-ready through :meth:`to_dict` / :meth:`from_dict`)."""

    campaign: str
    controller: str
    index: int
    """Flight index within the controller's flights (0-based)."""
    master_seed: int
    airframe: str
    airframe_source: str
    estimator: str
    control_rate_hz: float
    sensor_seed: int
    """The plant's seed (VICON noise, occlusions, turbulence)."""
    start_ned_m: Vec3
    start_heading_deg: float
    start_mode: str
    targets_ned_m: tuple[Vec3, ...]
    radius_m: float
    hold_s: float
    deadline_s: float
    wind_speed_m_s: float
    wind_from_deg: float
    turbulence_sigma_m_s: float
    turbulence_length_scale_m: float
    gusts: tuple[GustConfig, ...]
    mismatch: dict[str, float]
    """:class:`studies.harness.Mismatch` fields."""
    settings: dict[str, Any] | None = None
    """The controller's settings table over its preset (``[gcs.pid]``-like; None: the preset)."""
    tag: str = ""
    """Told apart in the key (a tuning particle's flights: the same draws, other gains)."""

    @property
    def key(self) -> str:
        """Unique name of the flight in its campaign (``pid-0007``)."""
        return f"{self.controller}-{self.index:04d}" + (f"-{self.tag}" if self.tag else "")

    @property
    def wind_relative_deg(self) -> float:
        """Direction the wind blows from relative to the start heading, degrees in [0, 360)."""
        return (self.wind_from_deg - self.start_heading_deg) % 360.0

    @property
    def max_duration_s(self) -> float:
        """Longest the flight can last: arming plus every target's deadline and hold."""
        return 5.0 + len(self.targets_ned_m) * (self.deadline_s + self.hold_s)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> FlightPlan:
        """The plan back from :meth:`to_dict` (lists become tuples)."""
        t3 = lambda v: (float(v[0]), float(v[1]), float(v[2]))  # noqa: E731
        return FlightPlan(**{
            **d, "start_ned_m": t3(d["start_ned_m"]), "targets_ned_m": tuple(t3(p) for p in d["targets_ned_m"]),
            "gusts": tuple(GustConfig(g["start_s"], g["duration_s"], t3(g["amplitude_ned_m_s"])) for g in d["gusts"]),
            "mismatch": dict(d["mismatch"]), "settings": d.get("settings"), "tag": d.get("tag", "")})


def flight_rng(master_seed: int, index: int) -> np.random.Generator:
    """The generator of flight ``index`` (see the module docstring)."""
    return np.random.default_rng(np.random.SeedSequence(master_seed, spawn_key=(index,)))


def _uniform(rng: np.random.Generator, r: Range) -> float:
    return float(r[0]) if r[0] == r[1] else float(rng.uniform(r[0], r[1]))


def _targets(rng: np.random.Generator, m: MissionSpec, start: np.ndarray, n: int) -> list[Vec3]:
    """``n`` targets in the mission's volume, each within ``leg_max_m`` of the one before (rejection
    sampling in the volume clipped to the leg's bounding box)."""
    lo = np.array([m.north_m[0], m.east_m[0], -m.altitude_m[1]])
    hi = np.array([m.north_m[1], m.east_m[1], -m.altitude_m[0]])
    out: list[Vec3] = []
    prev = np.clip(start, lo, hi)
    for _ in range(n):
        a, b = np.maximum(lo, prev - m.leg_max_m), np.minimum(hi, prev + m.leg_max_m)
        for _ in range(1000):
            p = rng.uniform(a, b)
            if np.linalg.norm(p - prev) <= m.leg_max_m:
                break
        else:
            p = prev.copy()
        out.append((float(p[0]), float(p[1]), float(p[2])))
        prev = p
    return out


def _gusts(rng: np.random.Generator, spec: CampaignSpec, duration_s: float) -> tuple[GustConfig, ...]:
    w = spec.wind
    n = int(rng.integers(w.gusts[0], w.gusts[1] + 1))
    out = []
    for _ in range(n):
        length = _uniform(rng, w.gust_duration_s)
        start = float(rng.uniform(0.0, max(1.0, duration_s - length)))
        speed, heading = _uniform(rng, w.gust_speed_m_s), float(rng.uniform(0.0, 2.0 * math.pi))
        out.append(GustConfig(start, length, (speed * math.cos(heading), speed * math.sin(heading), 0.0)))
    return tuple(out)


def sample_plan(spec: CampaignSpec, controller: str, index: int) -> FlightPlan:
    """Flight ``index`` of ``spec`` flown by ``controller`` (identical draws for every controller)."""
    rng = flight_rng(spec.seed, index)
    s, m, w, mm = spec.start, spec.mission, spec.wind, spec.mismatch
    # a fixed draw order: a field added later goes at the end, so older campaigns keep their flights
    heading = _uniform(rng, s.heading_deg) % 360.0
    altitude = s.altitude_m if s.mode == "air" else 0.0
    start = np.array([_uniform(rng, s.north_m), _uniform(rng, s.east_m), -altitude])
    n = int(rng.integers(m.targets[0], m.targets[1] + 1))
    targets = _targets(rng, m, start, n)
    if m.points:  # fixed targets (drawn all the same, so the other draws do not depend on it)
        targets = [(p[0], p[1], -p[2]) for p in m.points]
    speed, from_deg = _uniform(rng, w.speed_m_s), _uniform(rng, w.from_deg) % 360.0
    mismatch = {"mass": _uniform(rng, mm.mass), "added_mass": _uniform(rng, mm.added_mass),
                "drag": _uniform(rng, mm.drag), "cm_down_m": _uniform(rng, mm.cm_down_m)}
    drawn_seed = int(rng.integers(0, 2**31 - 1))
    seed = spec.sensor_seeds[index % len(spec.sensor_seeds)] if spec.sensor_seeds else drawn_seed
    plan = FlightPlan(
        campaign=spec.name, controller=controller, index=index, master_seed=spec.seed, airframe=spec.airframe,
        airframe_source=_airframe_source(spec), estimator=spec.estimator, control_rate_hz=spec.control_rate_hz,
        sensor_seed=seed, start_ned_m=(float(start[0]), float(start[1]), float(start[2])),
        start_heading_deg=heading, start_mode=s.mode, targets_ned_m=tuple(targets), radius_m=m.radius_m,
        hold_s=m.hold_s, deadline_s=m.deadline_s, wind_speed_m_s=speed, wind_from_deg=from_deg,
        turbulence_sigma_m_s=w.turbulence_fraction * speed, turbulence_length_scale_m=w.turbulence_length_scale_m,
        gusts=(), mismatch=mismatch)
    return _with_gusts(plan, _gusts(rng, spec, plan.max_duration_s))


def _airframe_source(spec: CampaignSpec) -> str:
    """Where a vehicle file named by the spec is looked up ("" for a preset: the plan then does not depend on
    where the spec file lies)."""
    return "" if spec.airframe in AIRFRAME_NAMES else str(Path(spec.source).parent)


def _with_gusts(plan: FlightPlan, gusts: tuple[GustConfig, ...]) -> FlightPlan:
    return replace(plan, gusts=gusts)


def all_plans(spec: CampaignSpec) -> list[FlightPlan]:
    """Every flight of the campaign, controller by controller."""
    return [sample_plan(spec, c, i) for c in spec.controllers for i in range(spec.flights_per_controller)]
