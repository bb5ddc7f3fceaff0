"""The campaign spec: a TOML file describing a distribution of flights, validated field by field.

Every error is a :class:`SpecError` (a ``ValueError``) whose text names the field, e.g.
``campaign spec indoor.toml: wind.speed_m_s: range reversed (2.0 > 1.0)``. A *range* is either a
number (fixed) or ``[low, high]`` with ``low <= high`` (drawn uniformly). docs/campaigns.md lists
every field.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from blimp.config import ConfigError
from blimp.vehicle import FINNED_VEHICLE, THESIS_VEHICLE, VehicleDescription, load_vehicle
from controllers.registry import REGISTRY

ESTIMATORS = ("vicon", "gps", "truth")
"""What a campaign flight's station estimates from: VICON markers, the emulated GNSS + IMU + altimeter through the
station's GPS/IMU estimator (``gps``), or the true state (``truth``)."""
AIRFRAME_NAMES = {"thesis": THESIS_VEHICLE, "finned": FINNED_VEHICLE}
START_MODES = ("air", "ground")


class SpecError(ValueError):
    """A campaign spec that cannot be flown; the text names the file and the field."""


Range = tuple[float, float]


@dataclass(frozen=True)
class MissionSpec:
    """Where the operator's targets lie and what counts as reaching one."""

    targets: tuple[int, int] = (1, 3)
    """How many targets per flight (integers, drawn uniformly in [low, high])."""
    north_m: Range = (-4.0, 4.0)
    east_m: Range = (-4.0, 4.0)
    altitude_m: Range = (0.8, 2.5)
    """The volume the targets lie in (world NED north/east, altitude = -down), m."""
    leg_max_m: float = 6.0
    """Longest leg from the start or one target to the next, m."""
    hold_s: float = 10.0
    """A target counts once the vehicle stayed within ``radius_m`` for this long, s."""
    deadline_s: float = 40.0
    """... having entered the radius (for good) within this long after the target became active, s."""
    radius_m: float = 0.5
    """Success radius, m (also guidance's arrival radius)."""
    points: tuple[tuple[float, float, float], ...] = ()
    """Fixed targets (north, east, altitude m) instead of drawn ones (``targets``, the volume and
    ``leg_max_m`` are then not used)."""
    file: str = ""
    """A mission file (docs/missions.md) whose targets are the fixed ``points`` (relative to the spec file)."""


@dataclass(frozen=True)
class StartSpec:
    """The state a flight starts in."""

    heading_deg: Range = (0.0, 360.0)
    north_m: Range = (0.0, 0.0)
    east_m: Range = (0.0, 0.0)
    altitude_m: float = 1.0
    """Start altitude in the air, m (``mode = "ground"``: 0)."""
    mode: str = "air"
    """"air": hover trim at ``altitude_m``; "ground": at rest on the floor, motors off."""


@dataclass(frozen=True)
class WindSpec:
    """The air: steady wind, gusts and Dryden turbulence."""

    speed_m_s: Range = (0.0, 0.0)
    """Steady wind speed, m/s."""
    from_deg: Range = (0.0, 360.0)
    """Direction the steady wind blows from (meteorological), degrees from north."""
    turbulence_fraction: float = 0.0
    """Dryden σ on each axis as a fraction of the steady speed."""
    turbulence_length_scale_m: float = 10.0
    gusts: tuple[int, int] = (0, 0)
    """How many 1-cosine gusts per flight."""
    gust_speed_m_s: Range = (0.0, 0.0)
    """Peak gust speed (horizontal, random direction), m/s."""
    gust_duration_s: Range = (5.0, 15.0)


@dataclass(frozen=True)
class MismatchSpec:
    """Ranges of :class:`studies.harness.Mismatch` (the controller's model vs the plant)."""

    mass: Range = (1.0, 1.0)
    added_mass: Range = (1.0, 1.0)
    drag: Range = (1.0, 1.0)
    cm_down_m: Range = (0.0, 0.0)


@dataclass(frozen=True)
class CampaignSpec:
    """A campaign: the distribution of flights and who flies them."""

    name: str
    description: str = ""
    airframe: str = "thesis"
    """"thesis", "finned" or a vehicle file (``config/vehicle-finned.toml``; relative to the spec file)."""
    estimator: str = "vicon"
    controllers: tuple[str, ...] = ("pid",)
    flights_per_controller: int = 10
    seed: int = 1
    """Master seed: flight i's parameters come from SeedSequence(seed, spawn_key=(i,))."""
    sensor_seeds: tuple[int, ...] = ()
    """Sensor-noise seeds cycled over the flights (empty: each flight draws its own)."""
    control_rate_hz: float = 10.0
    mission: MissionSpec = field(default_factory=MissionSpec)
    start: StartSpec = field(default_factory=StartSpec)
    wind: WindSpec = field(default_factory=WindSpec)
    mismatch: MismatchSpec = field(default_factory=MismatchSpec)
    source: str = ""
    """The file the spec came from (for messages and resolving a vehicle file)."""

    def vehicle(self) -> VehicleDescription:
        """The airframe flown (plant and, before mismatch, controller model)."""
        return resolve_airframe(self.airframe, self.source)


def resolve_airframe(airframe: str, source: str = "") -> VehicleDescription:
    """A vehicle by preset name or file (relative paths: to ``source``, the spec file or its folder, then
    the cwd)."""
    if airframe in AIRFRAME_NAMES:
        return AIRFRAME_NAMES[airframe]
    path = Path(airframe)
    base = Path(source) if source and Path(source).is_dir() else Path(source).parent
    if not path.is_absolute() and source and (base / path).is_file():
        path = base / path
    try:
        return load_vehicle(path)
    except (ConfigError, OSError) as exc:
        raise SpecError(f"airframe: {exc}") from None


# ----------------------------------------------------------------------------------------------
# parsing


class _Table:
    """One TOML table being read: takes keys, and at the end refuses the keys nobody took."""

    def __init__(self, data: Any, where: str) -> None:
        if not isinstance(data, Mapping):
            raise SpecError(f"{where or 'spec'}: expected a table, got {type(data).__name__}")
        self.data = dict(data)
        self.where = where

    def name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def done(self, known: tuple[str, ...]) -> None:
        for k in self.data:
            if k not in known:
                raise SpecError(f"{self.name(k)}: unknown key; known keys: {', '.join(known)}")

    def number(self, key: str, default: float, *, low: float = -math.inf, high: float = math.inf,
               positive: bool = False) -> float:
        v = self.data.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise SpecError(f"{self.name(key)}: expected a finite number, got {v!r}")
        if positive and not v > 0:
            raise SpecError(f"{self.name(key)}: must be > 0, got {v}")
        if not low <= v <= high:
            raise SpecError(f"{self.name(key)}: must be in [{low:g}, {high:g}], got {v}")
        return float(v)

    def integer(self, key: str, default: int, *, low: int = 0, high: int = 10**9) -> int:
        v = self.data.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise SpecError(f"{self.name(key)}: expected an integer, got {v!r}")
        if not low <= v <= high:
            raise SpecError(f"{self.name(key)}: must be in [{low}, {high}], got {v}")
        return int(v)

    def range(self, key: str, default: Range, *, low: float = -math.inf, high: float = math.inf) -> Range:
        v = self.data.get(key, list(default))
        if isinstance(v, int | float) and not isinstance(v, bool):
            v = [v, v]
        if (not isinstance(v, list) or len(v) != 2
                or any(isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x) for x in v)):
            raise SpecError(f"{self.name(key)}: expected a number or [low, high], got {v!r}")
        lo, hi = float(v[0]), float(v[1])
        if lo > hi:
            raise SpecError(f"{self.name(key)}: range reversed ({lo:g} > {hi:g})")
        if lo < low or hi > high:
            raise SpecError(f"{self.name(key)}: must lie in [{low:g}, {high:g}], got [{lo:g}, {hi:g}]")
        return lo, hi

    def int_range(self, key: str, default: tuple[int, int], *, low: int = 0, high: int = 1000) -> tuple[int, int]:
        lo, hi = self.range(key, (float(default[0]), float(default[1])), low=low, high=high)
        if lo != int(lo) or hi != int(hi):
            raise SpecError(f"{self.name(key)}: expected integers, got [{lo:g}, {hi:g}]")
        return int(lo), int(hi)

    def text(self, key: str, default: str, choices: tuple[str, ...] | None = None) -> str:
        v = self.data.get(key, default)
        if not isinstance(v, str):
            raise SpecError(f"{self.name(key)}: expected a string, got {v!r}")
        if choices is not None and v not in choices:
            raise SpecError(f"{self.name(key)}: expected one of {', '.join(choices)}, got {v!r}")
        return v

    def sub(self, key: str) -> _Table:
        return _Table(self.data.get(key, {}), self.name(key))


def _mission(t: _Table, source: str = "") -> MissionSpec:
    points, file = _points(t), t.text("file", "")
    if file:
        if points:
            raise SpecError(f"{t.name('file')}: give fixed targets as points or as a mission file, not both")
        points = _mission_file_points(file, source, t.name("file"))
    m = MissionSpec(
        targets=t.int_range("targets", MissionSpec.targets, low=1, high=100),
        north_m=t.range("north_m", MissionSpec.north_m), east_m=t.range("east_m", MissionSpec.east_m),
        altitude_m=t.range("altitude_m", MissionSpec.altitude_m, low=0.3, high=150.0),
        leg_max_m=t.number("leg_max_m", MissionSpec.leg_max_m, positive=True),
        hold_s=t.number("hold_s", MissionSpec.hold_s, low=0.0, high=3600.0),
        deadline_s=t.number("deadline_s", MissionSpec.deadline_s, positive=True, high=3600.0),
        radius_m=t.number("radius_m", MissionSpec.radius_m, positive=True, high=100.0), points=points, file=file)
    t.done(("targets", "north_m", "east_m", "altitude_m", "leg_max_m", "hold_s", "deadline_s", "radius_m", "points",
            "file"))
    return m


def _mission_file_points(file: str, source: str, key: str) -> tuple[tuple[float, float, float], ...]:
    """The target positions of a mission file, in order (its headings and other steps are not flown: the campaign's
    operator flies targets with the spec's radius, hold and deadline)."""
    from blimp.mission_file import load_mission
    from studies.harness import LAB_GEOFENCE

    path = Path(file)
    if not path.is_absolute() and source:
        path = Path(source).parent / path
    try:
        mission = load_mission(path, fence=LAB_GEOFENCE)
    except ConfigError as exc:
        raise SpecError(f"{key}: {exc}") from None
    points = tuple((t.north_m, t.east_m, t.altitude_m) for t in mission.targets())
    if not points:
        raise SpecError(f"{key}: mission file {path} has no targets (goto or queue steps)")
    if any(p[2] < 0.3 for p in points):
        raise SpecError(f"{key}: mission file {path}: an altitude is below 0.3 m: {points!r}")
    return points


def _points(t: _Table) -> tuple[tuple[float, float, float], ...]:
    v = t.data.get("points", [])
    ok = isinstance(v, list) and all(
        isinstance(p, list) and len(p) == 3
        and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in p) for p in v)
    if not ok:
        raise SpecError(f"{t.name('points')}: expected a list of [north, east, altitude] triples, got {v!r}")
    if any(p[2] < 0.3 for p in v):
        raise SpecError(f"{t.name('points')}: an altitude is below 0.3 m: {v!r}")
    return tuple((float(p[0]), float(p[1]), float(p[2])) for p in v)


def _start(t: _Table) -> StartSpec:
    s = StartSpec(heading_deg=t.range("heading_deg", StartSpec.heading_deg, low=-360.0, high=720.0),
                  north_m=t.range("north_m", StartSpec.north_m), east_m=t.range("east_m", StartSpec.east_m),
                  altitude_m=t.number("altitude_m", StartSpec.altitude_m, low=0.3, high=150.0),
                  mode=t.text("mode", StartSpec.mode, START_MODES))
    t.done(("heading_deg", "north_m", "east_m", "altitude_m", "mode"))
    return s


def _wind(t: _Table) -> WindSpec:
    w = WindSpec(speed_m_s=t.range("speed_m_s", WindSpec.speed_m_s, low=0.0, high=30.0),
                 from_deg=t.range("from_deg", WindSpec.from_deg, low=-360.0, high=720.0),
                 turbulence_fraction=t.number("turbulence_fraction", 0.0, low=0.0, high=2.0),
                 turbulence_length_scale_m=t.number("turbulence_length_scale_m", 10.0, positive=True),
                 gusts=t.int_range("gusts", WindSpec.gusts, low=0, high=20),
                 gust_speed_m_s=t.range("gust_speed_m_s", WindSpec.gust_speed_m_s, low=0.0, high=30.0),
                 gust_duration_s=t.range("gust_duration_s", WindSpec.gust_duration_s, low=0.1, high=600.0))
    t.done(("speed_m_s", "from_deg", "turbulence_fraction", "turbulence_length_scale_m", "gusts", "gust_speed_m_s",
            "gust_duration_s"))
    return w


def _mismatch(t: _Table) -> MismatchSpec:
    m = MismatchSpec(mass=t.range("mass", (1.0, 1.0), low=0.5, high=1.5),
                     added_mass=t.range("added_mass", (1.0, 1.0), low=0.1, high=5.0),
                     drag=t.range("drag", (1.0, 1.0), low=0.1, high=5.0),
                     cm_down_m=t.range("cm_down_m", (0.0, 0.0), low=-0.5, high=0.5))
    t.done(("mass", "added_mass", "drag", "cm_down_m"))
    return m


def _controllers(t: _Table) -> tuple[str, ...]:
    v = t.data.get("controllers", ["pid"])
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not v or not all(isinstance(c, str) for c in v):
        raise SpecError(f"{t.name('controllers')}: expected a non-empty list of controller names, got {v!r}")
    for c in v:
        if c not in REGISTRY:
            raise SpecError(f"{t.name('controllers')}: unknown controller {c!r}; choose from {', '.join(REGISTRY)}")
    if len(set(v)) != len(v):
        raise SpecError(f"{t.name('controllers')}: a controller is listed twice: {v}")
    return tuple(v)


def _estimator(t: _Table) -> str:
    v = t.text("estimator", "vicon")
    if v not in ESTIMATORS:
        raise SpecError(f"{t.name('estimator')}: expected one of {', '.join(ESTIMATORS)}, got {v!r}")
    return v


def _seeds(t: _Table) -> tuple[int, ...]:
    v = t.data.get("sensor_seeds", [])
    if not isinstance(v, list) or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in v):
        raise SpecError(f"{t.name('sensor_seeds')}: expected a list of integers >= 0, got {v!r}")
    return tuple(v)


def spec_from_mapping(data: Mapping[str, Any], source: str = "") -> CampaignSpec:
    """The spec from a parsed TOML document (a ``[campaign]`` table and its sub-tables)."""
    top = _Table(data, "")
    top.done(("campaign",))
    t = top.sub("campaign")
    name = t.text("name", Path(source).stem if source else "campaign")
    spec = CampaignSpec(
        name=name, description=t.text("description", ""), airframe=t.text("airframe", "thesis"),
        estimator=_estimator(t), controllers=_controllers(t),
        flights_per_controller=t.integer("flights_per_controller", 10, low=1, high=1_000_000),
        seed=t.integer("seed", 1, low=0, high=2**63 - 1), sensor_seeds=_seeds(t),
        control_rate_hz=t.number("control_rate_hz", 10.0, low=1.0, high=100.0),
        mission=_mission(t.sub("mission"), source), start=_start(t.sub("start")), wind=_wind(t.sub("wind")),
        mismatch=_mismatch(t.sub("mismatch")), source=source)
    t.done(("name", "description", "airframe", "estimator", "controllers", "flights_per_controller", "seed",
            "sensor_seeds", "control_rate_hz", "mission", "start", "wind", "mismatch"))
    if 100.0 % spec.control_rate_hz > 1e-9:
        raise SpecError(f"campaign.control_rate_hz: must divide the 100 Hz physics rate, got {spec.control_rate_hz:g}")
    spec.vehicle()  # a bad airframe fails here, naming the field
    return spec


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and validate a campaign spec file; :class:`SpecError` names the file and the field."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as exc:
        raise SpecError(f"campaign spec {p}: cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"campaign spec {p}: not TOML: {exc}") from None
    try:
        return spec_from_mapping(data, str(p))
    except SpecError as exc:
        raise SpecError(f"campaign spec {p}: {exc}") from None
