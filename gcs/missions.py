"""Operator scripts for unattended runs (``blimp demo --headless --scenario NAME``).

A mission is what an operator would do at the dashboard, written down: take the control lock, arm,
queue targets, wait for arrival, switch controller, land. It is pure data plus a pure stepper
(:class:`MissionRunner`) that is fed the ground station's status and returns the operator messages
to publish; the demo process does the I/O. Nothing here commands the vehicle directly: every step
goes through the same ``operator/*`` topics the web UI uses, so a headless run tests the real path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from blimp import wire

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
"""The two targets of ``two_targets``: 3 m north, then back over home and 0.5 m lower, both at heading 0.
Both legs run along the hull's axis (the second tail first: propeller and hull are symmetric), which is
how an airship is flown. A sideways leg at a fixed heading is the hard case for every controller here:
at hover the tail force moves and yaws the hull in a fixed ratio (docs/controllers.md), and the PID
took 30-60 s or never settled on a 3 m sideways leg with a 90° heading change (in-process, 8 seeds)."""
LEG_YAWS_RAD: tuple[float, float] = (0.0, 0.0)

MISSIONS: dict[str, tuple[Step, ...]] = {
    # take off to 2 m and hold; the interactive demo then leaves the vehicle to the web operator
    "hover": (
        _cmd("take_lock"), Step("ready", timeout_s=60.0), _cmd("arm"),
        Step("state", "arm", argument="armed", timeout_s=20.0),
        Step("targets", points=(TAKEOFF_NED_M,)), Step("arrive", points=(TAKEOFF_NED_M,), radius_m=0.3,
                                                       timeout_s=60.0),
        Step("wait", timeout_s=10.0),
    ),
    # the HIL flight: hover, two targets, a controller switch in flight, land
    "two_targets": (
        _cmd("take_lock"), Step("ready", timeout_s=60.0), _cmd("arm"),
        Step("state", "arm", argument="armed", timeout_s=20.0),
        Step("targets", points=(TAKEOFF_NED_M,)), Step("arrive", points=(TAKEOFF_NED_M,), radius_m=0.3),
        Step("targets", points=LEGS_NED_M, yaws_rad=LEG_YAWS_RAD),
        Step("arrive", points=LEGS_NED_M[:1], radius_m=0.5, timeout_s=60.0),
        _cmd("select_controller", "pid"),
        Step("arrive", points=LEGS_NED_M[1:], radius_m=0.5, timeout_s=60.0),
        _cmd("land"), Step("state", argument="landed", timeout_s=90.0),
    ),
}


def mission_names() -> tuple[str, ...]:
    return tuple(MISSIONS)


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
            if self.name not in MISSIONS:
                raise ValueError(f"unknown mission {self.name!r}; choose from {', '.join(MISSIONS)}")
            self.steps = MISSIONS[self.name]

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
