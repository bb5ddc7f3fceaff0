"""Closed-loop test scenarios as small declarative values: duration, reference program, wind, start.

A :class:`Scenario` says what to fly and in which air; :mod:`studies.harness` flies it. The
reference program is a pure function of time returning a :class:`blimp.wire.Reference` (it also
lists its steps, so the metrics know where to measure settling time and overshoot). A
:class:`ScenarioFamily` is a set of member scenarios run one after the other (station keeping in
steady wind from 8 directions at several speeds).

Registry (:func:`get_scenario`, :func:`scenario_names`):

============== ==============================================================================
name           what (thesis figure)
============== ==============================================================================
hover          station keeping at 1 m altitude in still air, 30 s (smoke test)
forward        speed mode u = 1 m/s, py = 0, pz = 1 m, 200 s (Figs. 8-9)
ystep          y-position steps of 1, 2 and 4 m at 1 m altitude, u = 0, 200 s (Figs. 10-11, 14-15)
ystep_wind     the same with 1-cosine gusts of 2-6 m/s and light turbulence (Figs. 12, 16-17)
track          position mode, straight line north = t · 1 m/s, 100 s (Fig. 18; Fig. 19 is ``forward``)
station_wind   station keeping in steady wind from 8 directions × several speeds (family)
targets3d      a sequence of four 3-D position targets, 165 s
============== ==============================================================================

Frames: world NED, references in the wire contract's units (``altitude_m = -down_m``). Wind
directions in names are meteorological ("from"): wind from 0° blows toward the south.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Protocol

from blimp.config import require
from blimp.wire import Reference
from plant_emulator.wind import GustConfig, WindConfig

SPEED_OUTPUTS = ("u_m_s", "east_m", "altitude_m")
"""Outputs tracked in speed mode (the thesis's [u, py, pz])."""
POSITION_OUTPUTS = ("north_m", "east_m", "altitude_m")
"""Outputs tracked in position mode."""
OUTPUTS_OF_MODE = {"speed": SPEED_OUTPUTS, "position": POSITION_OUTPUTS}
REFERENCE_FIELDS = ("u_m_s", "north_m", "east_m", "altitude_m", "yaw_rad")
"""Scalar reference fields, in the column order the harness records them."""

_NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class StepEvent:
    """At ``time_s`` the reference of ``output`` jumps to ``value``."""

    time_s: float
    """Time of the step, s."""
    output: str
    """Reference field that steps (``u_m_s``, ``north_m``, ``east_m``, ``altitude_m``)."""
    value: float
    """New value, output units."""


class ReferenceProgram(Protocol):
    """A reference as a function of time, with the steps it contains."""

    @property
    def mode(self) -> str: ...

    def __call__(self, t_s: float) -> Reference: ...

    @property
    def steps(self) -> tuple[StepEvent, ...]: ...


def _reference(mode: str, t_s: float, values: dict[str, float],
               velocity_ned_m_s: tuple[float, float, float] = _NAN3) -> Reference:
    nan = math.nan
    return Reference(round(t_s * 1e9), mode, values.get("u_m_s", nan), values.get("north_m", nan),
                     values.get("east_m", nan), values.get("altitude_m", nan), values.get("yaw_rad", nan),
                     velocity_ned_m_s)


@dataclass(frozen=True)
class StepProgram:
    """Piecewise-constant reference: ``initial`` values, then ``step_events`` (raw steps, as in the thesis)."""

    mode: str
    """``"speed"`` or ``"position"``."""
    initial: tuple[tuple[str, float], ...]
    """(field, value) pairs in force before the first step; unlisted fields are NaN (not commanded)."""
    step_events: tuple[StepEvent, ...] = ()
    """Steps, in time order."""

    def __post_init__(self) -> None:
        require(self.mode in OUTPUTS_OF_MODE, f"mode must be 'speed' or 'position', got {self.mode!r}")
        names = {k for k, _ in self.initial} | {s.output for s in self.step_events}
        unknown = names - set(REFERENCE_FIELDS)
        require(not unknown, f"unknown reference fields {sorted(unknown)}; choose from {REFERENCE_FIELDS}")
        times = [s.time_s for s in self.step_events]
        require(times == sorted(times), "step_events must be in time order")

    @property
    def steps(self) -> tuple[StepEvent, ...]:
        return self.step_events

    def __call__(self, t_s: float) -> Reference:
        values = dict(self.initial)
        for s in self.step_events:
            if t_s < s.time_s:
                break
            values[s.output] = s.value
        return _reference(self.mode, t_s, values)


@dataclass(frozen=True)
class LineTrack:
    """Position mode along a straight line: ``north = speed · (t − start)`` (thesis Fig. 18)."""

    speed_m_s: float = 1.0
    """Speed of the reference point along north, m/s."""
    east_m: float = 0.0
    altitude_m: float = 1.0
    start_s: float = 0.0
    """Time the reference point starts moving (it waits at north 0 before), s."""
    yaw_rad: float = math.nan
    """Heading reference (NaN: the controller chooses)."""
    mode: str = "position"

    @property
    def steps(self) -> tuple[StepEvent, ...]:
        return ()

    def __call__(self, t_s: float) -> Reference:
        moving = t_s >= self.start_s
        north = self.speed_m_s * (t_s - self.start_s) if moving else 0.0
        vel = (self.speed_m_s if moving else 0.0, 0.0, 0.0)
        return _reference("position", t_s, {"north_m": north, "east_m": self.east_m, "altitude_m": self.altitude_m,
                                            "yaw_rad": self.yaw_rad}, vel)


@dataclass(frozen=True)
class InitialState:
    """Where and how the flight starts."""

    north_m: float = 0.0
    east_m: float = 0.0
    altitude_m: float = 1.0
    """Altitude of the centre of volume, m."""
    yaw_deg: float = 0.0
    """Heading, degrees from north."""
    trimmed: bool = True
    """True: in hover trim (attitude and motor force of the plant's hover trim); False: level, at rest,
    motors off (on the ground when ``altitude_m`` is 0)."""


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run: what to track, for how long, in which wind, from where."""

    name: str
    description: str
    duration_s: float
    reference: ReferenceProgram
    wind: WindConfig = field(default_factory=WindConfig)
    initial: InitialState = field(default_factory=InitialState)
    hold_radius_m: float = math.nan
    """Station keeping: the run "held" if the position error stays within this radius (NaN: not judged)."""
    hold_from_s: float = 0.0
    """Judge holding from this time on, s (e.g. after a wind ramp)."""
    settle_band: float = 0.02
    """Settling band as a fraction of the step size."""
    steady_window_s: float = 20.0
    """Steady-state error: mean error over this last part of each step window (or of the run), s."""
    figure: str = ""
    """Thesis figures this scenario reproduces."""
    labels: tuple[tuple[str, float], ...] = ()
    """Parameters of a family member (e.g. wind direction and speed)."""

    def __post_init__(self) -> None:
        require(math.isfinite(self.duration_s) and self.duration_s > 0.0,
                f"duration_s must be > 0, got {self.duration_s}")
        self.wind.validate()

    @property
    def outputs(self) -> tuple[str, ...]:
        """The outputs tracked (from the reference mode)."""
        return OUTPUTS_OF_MODE[self.reference.mode]


@dataclass(frozen=True)
class ScenarioFamily:
    """Several member scenarios reported together (e.g. the station-keeping wind sweep)."""

    name: str
    description: str
    members: tuple[Scenario, ...]
    figure: str = ""


# ----------------------------------------------------------------------------------------------
# Wind helpers


def ramped_steady_wind(steady_ned_m_s: tuple[float, float, float], ramp_s: float,
                       turbulence_sigma_m_s: float = 0.0) -> WindConfig:
    """Steady wind that rises smoothly from 0 to ``steady_ned_m_s`` over ``ramp_s`` (then holds).

    Built from the emulator's own pieces: the steady wind plus a 1-cosine gust of the opposite
    amplitude centred on t = 0 (so only its second half, the rise, is inside the run).
    """
    require(ramp_s > 0.0, f"ramp_s must be > 0, got {ramp_s}")
    speed = math.hypot(*steady_ned_m_s)
    gust = GustConfig(start_s=-ramp_s, duration_s=2.0 * ramp_s,
                      amplitude_ned_m_s=(-steady_ned_m_s[0], -steady_ned_m_s[1], -steady_ned_m_s[2]))
    return WindConfig(steady_ned_m_s=steady_ned_m_s, gusts=(gust,) if speed > 0.0 else (),
                      turbulence_sigma_m_s=turbulence_sigma_m_s, turbulence_airspeed_m_s=max(1.0, speed))


def wind_from(from_deg: float, speed_m_s: float) -> tuple[float, float, float]:
    """NED wind velocity of a wind blowing *from* ``from_deg`` (meteorological convention)."""
    a = math.radians(from_deg)
    return (-speed_m_s * math.cos(a), -speed_m_s * math.sin(a), 0.0)


# ----------------------------------------------------------------------------------------------
# The scenarios


def hover() -> Scenario:
    return Scenario("hover", "Station keeping at (0, 0, 1 m) in still air.", 30.0,
                    StepProgram("position", (("north_m", 0.0), ("east_m", 0.0), ("altitude_m", 1.0))),
                    hold_radius_m=0.5)


def forward() -> Scenario:
    return Scenario(
        "forward", "Thesis forward flight: u = 1 m/s, py = 0, pz = 1 m for 200 s from a hover.", 200.0,
        StepProgram("speed", (("u_m_s", 0.0), ("east_m", 0.0), ("altitude_m", 1.0)),
                    (StepEvent(0.0, "u_m_s", 1.0),)),
        steady_window_s=50.0, figure="8, 9, 19")


_YSTEPS = (StepEvent(10.0, "east_m", 1.0), StepEvent(70.0, "east_m", 3.0), StepEvent(130.0, "east_m", 7.0))


def ystep() -> Scenario:
    return Scenario(
        "ystep", "Thesis y-position steps of 1, 2 and 4 m at 1 m altitude, u = 0 (speed mode).", 200.0,
        StepProgram("speed", (("u_m_s", 0.0), ("east_m", 0.0), ("altitude_m", 1.0)), _YSTEPS),
        figure="10, 11, 14, 15")


def ystep_wind() -> Scenario:
    gusts = (
        GustConfig(20.0, 10.0, wind_from(0.0, 2.0)),
        GustConfig(45.0, 12.0, wind_from(270.0, 3.0)),
        GustConfig(95.0, 15.0, wind_from(45.0, 6.0)),
        GustConfig(150.0, 15.0, wind_from(180.0, 6.0)),
    )
    wind = WindConfig(gusts=gusts, turbulence_sigma_m_s=0.3, turbulence_length_scale_m=10.0,
                      turbulence_airspeed_m_s=1.0)
    return Scenario(
        "ystep_wind", "The y steps with 1-cosine gusts of 2, 3 and 6 m/s from N, W, NE, S plus light turbulence.",
        200.0, StepProgram("speed", (("u_m_s", 0.0), ("east_m", 0.0), ("altitude_m", 1.0)), _YSTEPS), wind=wind,
        figure="12, 16, 17")


def track() -> Scenario:
    return Scenario("track", "Position mode along the straight line north = t · 1 m/s at 1 m altitude for 100 s.",
                    100.0, LineTrack(1.0, 0.0, 1.0), figure="18")


def targets3d() -> Scenario:
    steps = []
    for t, (n, e, a) in ((5.0, (5.0, 0.0, 2.0)), (45.0, (5.0, 5.0, 1.5)), (85.0, (0.0, 5.0, 2.5)),
                         (125.0, (0.0, 0.0, 1.0))):
        steps += [StepEvent(t, "north_m", n), StepEvent(t, "east_m", e), StepEvent(t, "altitude_m", a)]
    return Scenario("targets3d", "Four 3-D position targets in turn, 40 s each.", 165.0,
                    StepProgram("position", (("north_m", 0.0), ("east_m", 0.0), ("altitude_m", 1.0)), tuple(steps)))


STATION_WIND_DIRECTIONS_DEG = (0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0)
STATION_WIND_SPEEDS_M_S = (2.0, 4.0, 6.0, 8.0)


def station_wind(speeds_m_s: Sequence[float] = STATION_WIND_SPEEDS_M_S,
                 directions_deg: Sequence[float] = STATION_WIND_DIRECTIONS_DEG,
                 duration_s: float = 90.0, ramp_s: float = 20.0, hold_radius_m: float = 1.0,
                 nose_into_wind: bool = False) -> ScenarioFamily:
    """Station keeping at (0, 0, 1 m), heading free, in steady wind ramped up over ``ramp_s``.

    The hull starts nose north (the wind then rises from the side or behind, and the controller must
    turn into it), or with ``nose_into_wind`` already heading into the wind to come, as an operator
    launches in a steady wind (``station_wind_aligned``).
    """
    family = "station_wind_aligned" if nose_into_wind else "station_wind"
    members = []
    for d in directions_deg:
        for s in speeds_m_s:
            members.append(Scenario(
                f"{family}/from{d:03.0f}_{s:g}mps", f"Station keeping in {s:g} m/s wind from {d:g}°.",
                duration_s, StepProgram("position", (("north_m", 0.0), ("east_m", 0.0), ("altitude_m", 1.0))),
                wind=ramped_steady_wind(wind_from(d, s), ramp_s), hold_radius_m=hold_radius_m,
                initial=InitialState(yaw_deg=float(d) if nose_into_wind else 0.0),
                labels=(("from_deg", float(d)), ("speed_m_s", float(s)))))
    what = ", nose into the wind from the start" if nose_into_wind else ""
    return ScenarioFamily(family, f"Station keeping in steady wind from 8 directions at several speeds{what}.",
                          tuple(members), figure="12 (what the thesis's MPC could not do)")


def station_wind_aligned() -> ScenarioFamily:
    """:func:`station_wind` with the hull heading into the wind from the start."""
    return station_wind(nose_into_wind=True)


def station_wind_rising() -> ScenarioFamily:
    """:func:`station_wind` at 6 m/s from a nose-north start, the wind rising over 60 s (150 s runs).

    How far a wind rising from the side or behind carries the hull off its point while it turns its
    nose into it, and whether it comes back: "held" (within 1 m throughout) is not expected from the
    side, the maximum and final errors are the figures.
    """
    fam = station_wind((6.0,), duration_s=150.0, ramp_s=60.0)
    members = tuple(replace(m, name=m.name.replace("station_wind/", "station_wind_rising/")) for m in fam.members)
    return ScenarioFamily("station_wind_rising", "Station keeping as the wind rises to 6 m/s over 60 s from 8 "
                          "directions, the hull starting nose north.", members, figure=fam.figure)


_REGISTRY: dict[str, Callable[[], Scenario | ScenarioFamily]] = {
    "hover": hover,
    "forward": forward,
    "ystep": ystep,
    "ystep_wind": ystep_wind,
    "track": track,
    "station_wind": station_wind,
    "station_wind_aligned": station_wind_aligned,
    "station_wind_rising": station_wind_rising,
    "targets3d": targets3d,
}

COMPARE_SCENARIOS = ("forward", "ystep", "ystep_wind", "track", "station_wind", "targets3d")
"""The scenarios ``blimp scenario compare`` runs."""


def scenario_names() -> tuple[str, ...]:
    """Names of the registered scenarios."""
    return tuple(_REGISTRY)


def get_scenario(name: str) -> Scenario | ScenarioFamily:
    """The scenario (or family) registered as ``name``."""
    try:
        return _REGISTRY[name]()
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; choose from {', '.join(_REGISTRY)}") from None
