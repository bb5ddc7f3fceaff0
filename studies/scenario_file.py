"""Scenario files: a mission flown in given air, from a given start, by a given airframe and estimator.

``blimp scenario FILE.toml`` flies one in lockstep through the harness (the real ``Station``, the harness as
the operator walking the mission's steps over the same operator messages the demo and the dashboard send).
The format (docs/missions.md)::

    [scenario]
    name = "two_targets_gusty"
    description = "..."
    mission = "../missions/two_targets.toml"   # a mission file (relative to this file), or a [scenario.mission] table
    duration_s = 240.0                         # the longest the flight may last; the mission's end ends it
    controller = "mpc"                         # flown at start (``--controller`` overrides; default pid)
    airframe = "thesis"                        # "thesis", "finned" or a vehicle file (relative to this file)
    estimator = "vicon"                        # "vicon", "truth" or "gps_imu" (the emulated GNSS, IMU, altimeter)

    [scenario.start]
    north_m = 0.0
    east_m = 0.0
    altitude_m = 1.0                           # mode "air" only
    heading_deg = 0.0
    mode = "ground"                            # "ground": at rest on the floor, motors off; "air": hover trim

    [scenario.wind]                            # the emulator's [emulator.plant.wind] table, key for key
    steady_ned_m_s = [0.5, 0.0, 0.0]
    turbulence_sigma_m_s = 0.1
    [[scenario.wind.gusts]]
    start_s = 40.0
    duration_s = 10.0
    amplitude_ned_m_s = [1.0, 0.5, 0.0]

Every error is a :class:`blimp.config.ConfigError` of one line naming the file and the key. Targets are checked
against the geofence the harness flies (``studies.harness.LAB_GEOFENCE``). The thesis's test programs
(``studies.scenarios``: timed reference steps, a line track, the wind sweeps) are scripted references, not
operator missions, and stay code.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from blimp.config import ConfigError, load
from blimp.mission_file import Mission, load_mission, mission_from_mapping, read_document
from blimp.vehicle import FINNED_VEHICLE, THESIS_VEHICLE, VehicleDescription, load_vehicle
from controllers.registry import REGISTRY, build_controller
from gcs.missions import MissionRunner, compile_mission
from gcs.station import GcsConfig, Station
from plant_emulator.wind import WindConfig

SCENARIOS_DIR = Path(__file__).resolve().parents[1] / "config" / "scenarios"
"""The shipped scenario files."""
ESTIMATORS = ("vicon", "truth", "gps_imu")
AIRFRAMES = {"thesis": THESIS_VEHICLE, "finned": FINNED_VEHICLE}
START_MODES = ("ground", "air")
_KEYS = ("name", "description", "mission", "duration_s", "controller", "airframe", "estimator", "start", "wind")
_START_KEYS = ("north_m", "east_m", "altitude_m", "heading_deg", "mode")


@dataclass(frozen=True)
class StartState:
    north_m: float = 0.0
    east_m: float = 0.0
    altitude_m: float = 1.0
    """Altitude in the air (mode "air"), m; on the ground it is 0."""
    heading_deg: float = 0.0
    mode: str = "ground"


@dataclass(frozen=True)
class ScenarioFile:
    """A parsed scenario file."""

    name: str
    mission: Mission
    duration_s: float
    description: str = ""
    controller: str = "pid"
    airframe: str = "thesis"
    vehicle: VehicleDescription = THESIS_VEHICLE
    estimator: str = "vicon"
    start: StartState = field(default_factory=StartState)
    wind: WindConfig = field(default_factory=WindConfig)
    source: str = ""


def _text(data: Mapping[str, Any], key: str, default: str, where: str, choices: tuple[str, ...] = ()) -> str:
    v = data.get(key, default)
    if not isinstance(v, str):
        raise ConfigError(f"{where}.{key}: expected a string, got {v!r}")
    if choices and v not in choices:
        raise ConfigError(f"{where}.{key}: expected one of {', '.join(choices)}, got {v!r}")
    return v


def _number(data: Mapping[str, Any], key: str, default: float, where: str, low: float = -math.inf,
            high: float = math.inf) -> float:
    v = data.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ConfigError(f"{where}.{key}: expected a finite number, got {v!r}")
    if not low <= v <= high:
        raise ConfigError(f"{where}.{key}: must be in [{low:g}, {high:g}], got {v}")
    return float(v)


def _relative(name: str, base: Path) -> Path:
    p = Path(name)
    return p if p.is_absolute() or not (base / p).exists() else base / p


def scenario_from_mapping(data: Mapping[str, Any], source: str = "") -> ScenarioFile:
    """The scenario of a parsed ``[scenario]`` table (``source``: the file, for relative paths and the name)."""
    from studies.harness import LAB_GEOFENCE

    w = "scenario"
    if not isinstance(data, Mapping):
        raise ConfigError(f"{w}: expected a table, got {data!r}")
    for k in data:
        if k not in _KEYS:
            raise ConfigError(f"{w}.{k}: unknown key; known keys: {', '.join(_KEYS)}")
    base = Path(source).parent if source else Path()
    controllers = tuple(REGISTRY)
    if "mission" not in data:
        raise ConfigError(f"{w}.mission: missing: a mission file or a [scenario.mission] table")
    m = data["mission"]
    if isinstance(m, str):
        try:
            mission = load_mission(_relative(m, base), fence=LAB_GEOFENCE, controllers=controllers)
        except ConfigError as exc:
            raise ConfigError(f"{w}.mission: {exc}") from None
    elif isinstance(m, Mapping):
        mission = mission_from_mapping(m, f"{w}.mission", name=Path(source).stem, fence=LAB_GEOFENCE,
                                       controllers=controllers)
    else:
        raise ConfigError(f"{w}.mission: expected a mission file name or a table, got {m!r}")
    controller = _text(data, "controller", "pid", w, controllers)
    airframe = _text(data, "airframe", "thesis", w)
    if airframe in AIRFRAMES:
        vehicle = AIRFRAMES[airframe]
    else:
        try:
            vehicle = load_vehicle(_relative(airframe, base))
        except ConfigError as exc:
            raise ConfigError(f"{w}.airframe: {exc}") from None
    s = data.get("start", {})
    if not isinstance(s, Mapping):
        raise ConfigError(f"{w}.start: expected a table, got {s!r}")
    for k in s:
        if k not in _START_KEYS:
            raise ConfigError(f"{w}.start.{k}: unknown key; known keys: {', '.join(_START_KEYS)}")
    ws = f"{w}.start"
    start = StartState(north_m=_number(s, "north_m", 0.0, ws), east_m=_number(s, "east_m", 0.0, ws),
                       altitude_m=_number(s, "altitude_m", 1.0, ws, 0.3, 150.0),
                       heading_deg=_number(s, "heading_deg", 0.0, ws, -360.0, 360.0),
                       mode=_text(s, "mode", "ground", ws, START_MODES))
    wind_table = data.get("wind", {})
    if not isinstance(wind_table, dict):
        raise ConfigError(f"{w}.wind: expected a table, got {wind_table!r}")
    wind = load(WindConfig, wind_table, f"{w}.wind")
    return ScenarioFile(
        name=_text(data, "name", Path(source).stem if source else "scenario", w), mission=mission,
        duration_s=_number(data, "duration_s", 300.0, w, 1.0, 86400.0), description=_text(data, "description", "", w),
        controller=controller, airframe=airframe, vehicle=vehicle,
        estimator=_text(data, "estimator", "vicon", w, ESTIMATORS), start=start, wind=wind, source=source)


def load_scenario_file(path: str | Path) -> ScenarioFile:
    """Read and validate a scenario file (a ``[scenario]`` table); errors name the file and the key."""
    p = Path(path)
    doc = read_document(p, "scenario")
    try:
        extra = sorted(set(doc) - {"scenario"})
        if extra or "scenario" not in doc:
            raise ConfigError(f"expected one [scenario] table, got top-level key(s) {', '.join(extra) or 'none'}")
        return scenario_from_mapping(doc["scenario"], str(p))
    except ConfigError as exc:
        raise ConfigError(f"scenario file {p}: {exc}") from None


def shipped_scenarios() -> dict[str, Path]:
    """The shipped scenario files by name (``config/scenarios/*.toml``)."""
    return {p.stem: p for p in sorted(SCENARIOS_DIR.glob("*.toml"))} if SCENARIOS_DIR.is_dir() else {}


# ----------------------------------------------------------------------------------------------
# flying one


@dataclass
class MissionOperator:
    """The harness as the operator of a mission (:class:`studies.harness.Operator`): the mission's steps walked
    by :class:`gcs.missions.MissionRunner` on the station's own status and estimate, as the demo walks them."""

    runner: MissionRunner

    def act(self, t_s: float, stamp_ns: int, station: Station, x: Any) -> tuple[list[Any], bool]:
        msgs = self.runner.tick(stamp_ns, station.status(stamp_ns), station.last_estimate)
        return msgs, self.runner.done


@dataclass
class FlownScenario:
    scenario: ScenarioFile
    controller: str
    result: Any
    """The harness's :class:`studies.harness.ScenarioResult`."""
    runner: MissionRunner

    @property
    def ok(self) -> bool:
        return self.runner.index >= len(self.runner.steps) and not self.runner.failed

    @property
    def verdict(self) -> str:
        if self.ok:
            return "complete"
        if self.runner.failed:
            return f"failed: {self.runner.failed}"
        r = self.runner
        return f"not finished in {self.scenario.duration_s:g} s (at step {r.index + 1}/{len(r.steps)})"


def harness_scenario(sf: ScenarioFile) -> Any:
    """The harness's :class:`studies.scenarios.Scenario` of a file: start, air, duration (its reference, the start
    point, is flown only until the mission's first targets arrive)."""
    from studies.scenarios import InitialState, Scenario, StepProgram

    s = sf.start
    air = s.mode == "air"
    initial = InitialState(north_m=s.north_m, east_m=s.east_m, altitude_m=s.altitude_m if air else 0.0,
                           yaw_deg=s.heading_deg, trimmed=air)
    hold = StepProgram("position", (("north_m", s.north_m), ("east_m", s.east_m),
                                    ("altitude_m", s.altitude_m if air else 1.0)))
    return Scenario(sf.name, sf.description or f"scenario file {sf.source}", sf.duration_s, hold, sf.wind, initial)


def fly_scenario_file(sf: ScenarioFile, controller: str | None = None, *, seed: int = 1,
                      settings: Mapping[str, Any] | None = None, control_rate_hz: float = 10.0) -> FlownScenario:
    """Fly ``sf`` with ``controller`` (default: the file's) in lockstep; deterministic for a seed."""
    from studies.harness import HARNESS_OPERATOR, _run_one

    name = controller or sf.controller
    build_controller(name, sf.vehicle.airship, settings)  # an unknown controller or bad settings fail here
    runner = MissionRunner(sf.mission.name, HARNESS_OPERATOR, compile_mission(sf.mission))

    def factory(params: Any) -> Any:
        return build_controller(name, params, settings)

    def configure(cfg: GcsConfig) -> GcsConfig:
        return replace(cfg, vehicle=sf.vehicle)

    res = _run_one(harness_scenario(sf), factory, seed=seed, estimator=sf.estimator, plant_params=sf.vehicle.airship,
                   mismatch=None, control_rate_hz=control_rate_hz, physics_rate_hz=100.0, vicon=None,
                   estimator_config=None, use_imu=False, wind_sensor=False, controller_name=name,
                   operator=MissionOperator(runner), configure=configure)
    return FlownScenario(sf, name, res, runner)
