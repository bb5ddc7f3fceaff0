"""Mission files: an operator's mission as TOML, parsed, validated and written back (docs/missions.md).

A mission is what an operator does at the dashboard, written down: a list of steps, each a table with one
action key::

    [mission]
    name = "two_targets"
    radius_m = 0.5                      # default arrival radius of the steps, m
    timeout_s = 60.0                    # default deadline of a step that waits, s

    [[mission.step]]
    goto = [0.0, 0.0, 2.0]              # north, east, altitude (m): replace the queue by it, wait to arrive
    heading_deg = 0.0                   # optional (absent: free, the controller chooses)
    radius_m = 0.3                      # optional, as timeout_s
    hold_s = 5.0                        # optional: then stay this long

    [[mission.step]]
    queue = [[3.0, 0.0, 2.0], [0.0, 0.0, 1.5]]   # replace the queue by these, do not wait
    heading_deg = [0.0, "free"]

    [[mission.step]]
    arrive = [3.0, 0.0, 2.0]            # wait until within radius_m of this point

    [[mission.step]]
    controller = "pid"                  # switch the controller in flight

    [[mission.step]]
    wait = 10.0                         # fly on for 10 s

    [[mission.step]]
    land = true                         # land and wait for the supervisor's "landed" (timeout_s, default 90)

Before the steps the operator takes the control lock, waits for the link and a healthy estimate and arms
(``arm = false`` leaves that out). Every error is a :class:`blimp.config.ConfigError` of one line naming the
file and the key (``mission file m.toml: mission.step[2].goto: N 30 E 0 alt 2 m is outside the geofence``).

In the kernel because three rooms read and write it: the demo's operator (``gcs.missions``, which compiles
a :class:`Mission` into operator steps), the dashboard (``web.app``: the target queue saved as a mission and
loaded back; it does not import the ground station) and the lab's scenario files (``studies.scenario_file``).
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from blimp.config import ConfigError

MISSIONS_DIR = Path(__file__).resolve().parents[1] / "config" / "missions"
"""The shipped missions: ``blimp demo --scenario NAME`` flies ``MISSIONS_DIR/NAME.toml``."""

ACTIONS = ("goto", "queue", "arrive", "controller", "land", "wait")
"""A step's action keys (exactly one per step)."""
_STEP_KEYS = {
    "goto": ("goto", "heading_deg", "radius_m", "timeout_s", "hold_s"),
    "queue": ("queue", "heading_deg"),
    "arrive": ("arrive", "radius_m", "timeout_s"),
    "controller": ("controller",),
    "land": ("land", "timeout_s"),
    "wait": ("wait",),
}
_MISSION_KEYS = ("name", "description", "arm", "radius_m", "timeout_s", "step")
LAND_TIMEOUT_S = 90.0
"""A ``land`` step's default deadline for the supervisor to report "landed", s."""
MAX_ALTITUDE_M = 150.0


class Fence(Protocol):
    """What a target is checked against (``blimp.geofence.GeofenceConfig``, the dashboard's drawn box)."""

    def contains(self, p: tuple[float, float, float]) -> bool: ...


@dataclass(frozen=True)
class Target:
    """A target point: world north, east (m), altitude (m, = -down) and an optional heading."""

    north_m: float
    east_m: float
    altitude_m: float
    heading_deg: float | None = None
    """Degrees from north; None: free (the controller chooses, e.g. nose into the wind)."""

    @property
    def ned_m(self) -> tuple[float, float, float]:
        return (self.north_m, self.east_m, -self.altitude_m)

    @property
    def yaw_rad(self) -> float:
        """The heading in radians (NaN when free), as ``OperatorTargets.yaw_rad`` carries it."""
        return math.nan if self.heading_deg is None else math.radians(self.heading_deg)


@dataclass(frozen=True)
class MissionStep:
    """One step: ``kind`` is one of :data:`ACTIONS`; the fields it does not use keep their defaults."""

    kind: str
    targets: tuple[Target, ...] = ()
    """goto, arrive: one; queue: one or more."""
    radius_m: float | None = None
    """goto, arrive: arrival radius (None: the mission's)."""
    timeout_s: float | None = None
    """goto, arrive, land: deadline (None: the mission's; land: :data:`LAND_TIMEOUT_S`)."""
    hold_s: float = 0.0
    """goto: stay this long after arriving, s."""
    controller: str = ""
    """controller: the controller to switch to."""
    wait_s: float = 0.0
    """wait: how long to fly on, s."""


@dataclass(frozen=True)
class Mission:
    """A parsed mission file."""

    name: str
    steps: tuple[MissionStep, ...]
    description: str = ""
    arm: bool = True
    """Take the control lock, wait for the link and a healthy estimate, arm, before the steps."""
    radius_m: float = 0.5
    timeout_s: float = 60.0

    def targets(self) -> tuple[Target, ...]:
        """Every target the mission flies to, in order (the targets of goto and queue steps)."""
        return tuple(t for s in self.steps if s.kind in ("goto", "queue") for t in s.targets)


# ----------------------------------------------------------------------------------------------
# parsing


def _number(v: Any, key: str, *, low: float = -math.inf, high: float = math.inf, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ConfigError(f"{key}: expected a finite number, got {v!r}")
    if positive and not v > 0:
        raise ConfigError(f"{key}: must be > 0, got {v}")
    if not low <= v <= high:
        raise ConfigError(f"{key}: must be in [{low:g}, {high:g}], got {v}")
    return float(v)


def _point(v: Any, key: str, fence: Fence | None) -> tuple[float, float, float]:
    if not isinstance(v, list) or len(v) != 3:
        raise ConfigError(f"{key}: expected [north, east, altitude] in m, got {v!r}")
    n, e = _number(v[0], f"{key}[0]"), _number(v[1], f"{key}[1]")
    alt = _number(v[2], f"{key}[2]", low=0.0, high=MAX_ALTITUDE_M)
    if fence is not None and not fence.contains((n, e, -alt)):
        raise ConfigError(f"{key}: N {n:g} E {e:g} alt {alt:g} m is outside the geofence")
    return n, e, alt


def _heading(v: Any, key: str) -> float | None:
    if v == "free":
        return None
    return _number(v, key, low=-360.0, high=360.0)


def _step(data: Any, key: str, fence: Fence | None, controllers: tuple[str, ...] | None) -> MissionStep:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{key}: expected a table, got {data!r}")
    kinds = [k for k in ACTIONS if k in data]
    if len(kinds) != 1:
        what = "none" if not kinds else " and ".join(kinds)
        raise ConfigError(f"{key}: a step has exactly one of {', '.join(ACTIONS)}; got {what}")
    kind = kinds[0]
    for k in data:
        if k not in _STEP_KEYS[kind]:
            raise ConfigError(f"{key}.{k}: unknown key in a {kind} step; known keys: {', '.join(_STEP_KEYS[kind])}")

    def opt(name: str, **kw: Any) -> float | None:
        return _number(data[name], f"{key}.{name}", **kw) if name in data else None

    radius = opt("radius_m", positive=True, high=1000.0)
    timeout = opt("timeout_s", positive=True, high=86400.0)
    if kind in ("goto", "arrive"):
        n, e, alt = _point(data[kind], f"{key}.{kind}", fence)
        heading = _heading(data["heading_deg"], f"{key}.heading_deg") if "heading_deg" in data else None
        hold = opt("hold_s", low=0.0, high=86400.0) or 0.0
        return MissionStep(kind, (Target(n, e, alt, heading),), radius, timeout, hold)
    if kind == "queue":
        pts = data["queue"]
        if not isinstance(pts, list) or not pts:
            raise ConfigError(f"{key}.queue: expected a non-empty list of [north, east, altitude], got {pts!r}")
        points = [_point(p, f"{key}.queue[{i}]", fence) for i, p in enumerate(pts)]
        headings: list[float | None] = [None] * len(points)
        if "heading_deg" in data:
            hs = data["heading_deg"]
            if not isinstance(hs, list) or len(hs) != len(points):
                raise ConfigError(f"{key}.heading_deg: expected a list of {len(points)} headings (degrees or "
                                  f"\"free\"), one per queue point, got {hs!r}")
            headings = [_heading(h, f"{key}.heading_deg[{i}]") for i, h in enumerate(hs)]
        return MissionStep(kind, tuple(Target(*p, h) for p, h in zip(points, headings, strict=True)))
    if kind == "controller":
        name = data["controller"]
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{key}.controller: expected a controller name, got {name!r}")
        if controllers is not None and name not in controllers:
            raise ConfigError(f"{key}.controller: unknown controller {name!r}; choose from {', '.join(controllers)}")
        return MissionStep(kind, controller=name)
    if kind == "land":
        if data["land"] is not True:
            raise ConfigError(f"{key}.land: expected true, got {data['land']!r}")
        return MissionStep(kind, timeout_s=timeout)
    return MissionStep(kind, wait_s=_number(data["wait"], f"{key}.wait", low=0.0, high=86400.0))


def mission_from_mapping(data: Mapping[str, Any], where: str = "mission", *, name: str = "",
                         fence: Fence | None = None, controllers: Iterable[str] | None = None) -> Mission:
    """The mission of a parsed table (``where`` is its key path in errors; ``name`` the default name).

    ``fence``: every target must lie inside it; ``controllers``: the names a controller step may switch to
    (None: any)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a table, got {data!r}")
    for k in data:
        if k not in _MISSION_KEYS:
            raise ConfigError(f"{where}.{k}: unknown key; known keys: {', '.join(_MISSION_KEYS)}")

    def text(k: str, default: str) -> str:
        v = data.get(k, default)
        if not isinstance(v, str):
            raise ConfigError(f"{where}.{k}: expected a string, got {v!r}")
        return v

    arm = data.get("arm", True)
    if not isinstance(arm, bool):
        raise ConfigError(f"{where}.arm: expected true or false, got {arm!r}")
    steps = data.get("step", [])
    if not isinstance(steps, list) or not steps:
        raise ConfigError(f"{where}.step: expected one or more [[{where}.step]] tables, got {steps!r}")
    names = tuple(controllers) if controllers is not None else None
    return Mission(
        name=text("name", name) or "mission", description=text("description", ""), arm=arm,
        radius_m=_number(data.get("radius_m", 0.5), f"{where}.radius_m", positive=True, high=1000.0),
        timeout_s=_number(data.get("timeout_s", 60.0), f"{where}.timeout_s", positive=True, high=86400.0),
        steps=tuple(_step(s, f"{where}.step[{i}]", fence, names) for i, s in enumerate(steps)))


def read_document(path: str | Path, kind: str) -> dict[str, Any]:
    """A TOML file as a dict; :class:`ConfigError` naming the file when it is missing, unreadable or not TOML."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{kind} file {p} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{kind} file {p} cannot be read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{kind} file {p} is not valid TOML: {exc}") from None


def load_mission(path: str | Path, *, fence: Fence | None = None,
                 controllers: Iterable[str] | None = None) -> Mission:
    """Read and validate a mission file (a ``[mission]`` table); errors name the file and the key."""
    p = Path(path)
    doc = read_document(p, "mission")
    try:
        extra = sorted(set(doc) - {"mission"})
        if extra or "mission" not in doc:
            raise ConfigError(f"expected one [mission] table, got top-level key(s) {', '.join(extra) or 'none'}")
        return mission_from_mapping(doc["mission"], name=p.stem, fence=fence, controllers=controllers)
    except ConfigError as exc:
        raise ConfigError(f"mission file {p}: {exc}") from None


def shipped_missions() -> dict[str, Path]:
    """The shipped mission files by name (``config/missions/*.toml``)."""
    return {p.stem: p for p in sorted(MISSIONS_DIR.glob("*.toml"))} if MISSIONS_DIR.is_dir() else {}


# ----------------------------------------------------------------------------------------------
# writing


def _num(v: float) -> str:
    return repr(float(v))


def _str(v: str) -> str:
    return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def _pt(t: Target) -> str:
    return f"[{_num(t.north_m)}, {_num(t.east_m)}, {_num(t.altitude_m)}]"


def dumps(mission: Mission) -> str:
    """The mission as TOML text that :func:`mission_from_mapping` reads back to an equal :class:`Mission`."""
    lines = ["[mission]", f"name = {_str(mission.name)}"]
    if mission.description:
        lines.append(f"description = {_str(mission.description)}")
    if not mission.arm:
        lines.append("arm = false")
    lines += [f"radius_m = {_num(mission.radius_m)}", f"timeout_s = {_num(mission.timeout_s)}"]
    for s in mission.steps:
        lines += ["", "[[mission.step]]"]
        if s.kind in ("goto", "arrive"):
            t = s.targets[0]
            lines.append(f"{s.kind} = {_pt(t)}")
            if t.heading_deg is not None:
                lines.append(f"heading_deg = {_num(t.heading_deg)}")
        elif s.kind == "queue":
            lines.append("queue = [" + ", ".join(_pt(t) for t in s.targets) + "]")
            if any(t.heading_deg is not None for t in s.targets):
                lines.append("heading_deg = [" + ", ".join('"free"' if t.heading_deg is None else _num(t.heading_deg)
                                                           for t in s.targets) + "]")
        elif s.kind == "controller":
            lines.append(f"controller = {_str(s.controller)}")
        elif s.kind == "land":
            lines.append("land = true")
        elif s.kind == "wait":
            lines.append(f"wait = {_num(s.wait_s)}")
        if s.radius_m is not None:
            lines.append(f"radius_m = {_num(s.radius_m)}")
        if s.timeout_s is not None:
            lines.append(f"timeout_s = {_num(s.timeout_s)}")
        if s.hold_s:
            lines.append(f"hold_s = {_num(s.hold_s)}")
    return "\n".join(lines) + "\n"


def queue_mission(name: str, points_ned_m: Iterable[tuple[float, float, float]],
                  yaws_rad: Iterable[float] = (), *, description: str = "", hold_s: float = 0.0) -> Mission:
    """A target queue (world NED points, headings in rad, NaN free) as a mission of goto steps, in order."""
    pts = list(points_ned_m)
    yaws = list(yaws_rad) or [math.nan] * len(pts)
    steps = tuple(MissionStep("goto", (Target(n, e, -d, None if not math.isfinite(y) else math.degrees(y)),),
                              hold_s=hold_s) for (n, e, d), y in zip(pts, yaws, strict=True))
    return Mission(name, steps, description)


_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def check_file_name(name: str) -> str:
    """``name`` as a mission file name in a folder (``NAME`` or ``NAME.toml``, no path); ValueError otherwise."""
    stem = name[:-5] if name.endswith(".toml") else name
    if not _SAFE_NAME.match(stem) or ".." in stem:
        raise ValueError(f"mission name {name!r}: use letters, digits, '_', '-' and '.' (no folders)")
    return stem + ".toml"


__all__ = ["ACTIONS", "MISSIONS_DIR", "Fence", "Mission", "MissionStep", "Target", "check_file_name", "dumps",
           "load_mission", "mission_from_mapping", "queue_mission", "shipped_missions"]
