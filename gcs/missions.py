"""Operator scripts for unattended runs (``blimp demo --headless --scenario NAME``, ``--mission FILE``).

A mission is what an operator would do at the dashboard, written down: take the control lock, arm,
queue targets, wait for arrival, switch controller, land. It is pure data plus a pure stepper
(:class:`MissionRunner`) that is fed the ground station's status and returns the operator messages
to publish; the demo process does the I/O. Missions are files (``config/missions/*.toml``, the format in
docs/missions.md, parsed by :mod:`blimp.mission_file`); :func:`compile_mission` turns one into these steps.
Nothing here commands the vehicle directly: every step goes through the same ``operator/*`` topics the web UI
uses, so a headless run tests the real path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from blimp import mission_file, wire
from blimp.geofence import GeofenceConfig
from blimp.mission_file import LAND_TIMEOUT_S, Mission, shipped_missions

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Step:
    """One operator action, or a wait for a condition (with its own deadline)."""

    kind: str
    """"command" (OperatorCommand ``action``/``argument``), "targets" (replace the queue with ``points``),
    "ready" (wait until the ground station reports the vehicle link up and a healthy estimate),
    "arrive" (wait until the vehicle is within ``radius_m`` of ``points[-1]``), "state" (wait for supervisor
    ``argument``; with ``action`` set, that command is sent again every second meanwhile, as an operator
    clicks again when the station refused), "wait" (``timeout_s`` of flight)."""
    action: str = ""
    argument: str = ""
    points: tuple[Vec3, ...] = ()
    yaws_rad: tuple[float, ...] = ()
    """Heading per target point (empty: free, the controller chooses)."""
    radius_m: float = 0.5
    timeout_s: float = 60.0


def _cmd(action: str, argument: str = "", timeout_s: float = 10.0) -> Step:
    return Step("command", action, argument, timeout_s=timeout_s)


TAKEOFF_NED_M: Vec3 = (0.0, 0.0, -2.0)
LEGS_NED_M: tuple[Vec3, Vec3] = ((3.0, 0.0, -2.0), (0.0, 0.0, -1.5))
"""The two targets of ``two_targets`` (``config/missions/two_targets.toml``, which flies them): 3 m north, then
back over home and 0.5 m lower, both at heading 0. Both legs run along the hull's axis (the second tail first:
propeller and hull are symmetric), which is how an airship is flown. A sideways leg at a fixed heading is the hard
case for every controller here: at hover the tail force moves and yaws the hull in a fixed ratio
(docs/controllers.md), and the PID took 30-60 s or never settled on a 3 m sideways leg with a 90° heading change
(in-process, 8 seeds)."""
LEG_YAWS_RAD: tuple[float, float] = (0.0, 0.0)


def compile_mission(mission: Mission) -> tuple[Step, ...]:
    """A mission file's steps as the operator steps :class:`MissionRunner` walks (docs/missions.md)."""
    out: list[Step] = []
    if mission.arm:
        out += [_cmd("take_lock"), Step("ready", timeout_s=60.0), _cmd("arm"),
                Step("state", "arm", argument="armed", timeout_s=20.0)]
    for s in mission.steps:
        radius = mission.radius_m if s.radius_m is None else s.radius_m
        timeout = mission.timeout_s if s.timeout_s is None else s.timeout_s
        points = tuple(t.ned_m for t in s.targets)
        yaws = tuple(t.yaw_rad for t in s.targets) if any(t.heading_deg is not None for t in s.targets) else ()
        if s.kind in ("goto", "queue"):
            out.append(Step("targets", points=points, yaws_rad=yaws))
        if s.kind in ("goto", "arrive"):
            out.append(Step("arrive", points=points, radius_m=radius, timeout_s=timeout))
        if s.kind == "goto" and s.hold_s > 0:
            out.append(Step("wait", timeout_s=s.hold_s))
        elif s.kind == "controller":
            out.append(_cmd("select_controller", s.controller))
        elif s.kind == "land":
            out += [_cmd("land"), Step("state", argument="landed",
                                       timeout_s=LAND_TIMEOUT_S if s.timeout_s is None else s.timeout_s)]
        elif s.kind == "wait":
            out.append(Step("wait", timeout_s=s.wait_s))
    return tuple(out)


def load_mission(source: str | Path, geofence: GeofenceConfig | None = None) -> Mission:
    """A shipped mission by name (``config/missions/NAME.toml``) or a mission file, checked against ``geofence``
    (default: the ground station's default fence) and the registry's controllers; raises
    :class:`blimp.config.ConfigError` (one line naming the file and the key)."""
    from controllers.registry import REGISTRY

    shipped = shipped_missions()
    path = shipped[str(source)] if str(source) in shipped else Path(source)
    return mission_file.load_mission(path, fence=geofence or GeofenceConfig(), controllers=tuple(REGISTRY))


def mission_names() -> tuple[str, ...]:
    """The shipped missions (``config/missions/*.toml``)."""
    return tuple(shipped_missions())


@dataclass
class MissionRunner:
    """Walks a mission: :meth:`tick` takes the latest status/estimate and returns messages to publish."""

    name: str
    operator: str = "demo"
    steps: tuple[Step, ...] = ()
    index: int = 0
    step_started_ns: int | None = None
    last_resend_ns: int = 0
    failed: str = ""
    log: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.steps:
            if self.name not in shipped_missions():
                raise ValueError(f"unknown mission {self.name!r}; choose from {', '.join(mission_names())} "
                                 "(config/missions/) or give a mission file")
            self.steps = compile_mission(load_mission(self.name))

    @staticmethod
    def of(mission: Mission, operator: str = "demo") -> MissionRunner:
        """The runner of a parsed mission (a file's)."""
        return MissionRunner(mission.name, operator, compile_mission(mission))

    @property
    def done(self) -> bool:
        return self.index >= len(self.steps) or bool(self.failed)

    def tick(self, now_ns: int, status: wire.SupervisorStatus | None,
             estimate: wire.StateEstimate | None) -> list[object]:
        """Advance as far as the conditions allow; return the operator messages to publish now."""
        out: list[object] = []
        while not self.done:
            step = self.steps[self.index]
            if self.step_started_ns is None:
                self.step_started_ns = now_ns
                self.log.append(f"step {self.index + 1}/{len(self.steps)}: {_describe(step)}")
            elapsed_s = (now_ns - self.step_started_ns) * 1e-9
            if step.kind == "command":
                out.append(wire.OperatorCommand(now_ns, self.operator, step.action, step.argument))
            elif step.kind == "targets":
                out.append(wire.OperatorTargets(now_ns, self.operator, "replace", step.points,
                                                step.yaws_rad or tuple(math.nan for _ in step.points)))
            elif step.kind == "ready":
                if status is None or not (status.link_ok and status.estimator_healthy):
                    if elapsed_s > step.timeout_s:
                        self.failed = (f"the ground station did not see the vehicle link and a healthy estimate "
                                       f"within {step.timeout_s:g} s")
                    break
            elif step.kind == "state":
                if status is None or status.state != step.argument:
                    if step.action and (now_ns - max(self.last_resend_ns, self.step_started_ns)) * 1e-9 >= 1.0:
                        self.last_resend_ns = now_ns
                        out.append(wire.OperatorCommand(now_ns, self.operator, step.action, step.argument
                                                        if step.action == "select_controller" else ""))
                    if elapsed_s > step.timeout_s:
                        self.failed = (f"supervisor did not reach {step.argument!r} within {step.timeout_s:g} s "
                                       f"(state {status.state if status else 'unknown'!r}: "
                                       f"{status.reason if status else 'no status'})")
                    break
            elif step.kind == "arrive":
                dist = _distance(estimate, step.points[-1])
                if not dist < step.radius_m:
                    if elapsed_s > step.timeout_s:
                        self.failed = (f"did not arrive within {step.radius_m} m of {step.points[-1]} in "
                                       f"{step.timeout_s:g} s (distance {dist:.2f} m)")
                    break
            elif step.kind == "wait":
                if elapsed_s < step.timeout_s:
                    break
            else:
                self.failed = f"unknown step kind {step.kind!r}"
                break
            self.index += 1
            self.step_started_ns = None
        return out


def _distance(estimate: wire.StateEstimate | None, point: Vec3) -> float:
    if estimate is None:
        return math.inf
    return math.dist(estimate.position_ned_m, point)


def _describe(step: Step) -> str:
    if step.kind == "command":
        return f"{step.action} {step.argument}".strip()
    if step.kind == "targets":
        return "targets " + ", ".join(f"({n:g}, {e:g}, alt {-d:g})" for n, e, d in step.points)
    if step.kind == "arrive":
        n, e, d = step.points[-1]
        return f"arrive within {step.radius_m:g} m of ({n:g}, {e:g}, alt {-d:g})"
    if step.kind == "state":
        return f"wait for supervisor state {step.argument}"
    if step.kind == "ready":
        return "wait for the vehicle link and a healthy estimate"
    return f"fly {step.timeout_s:g} s"
