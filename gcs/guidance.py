"""Guidance: the operator's target queue turned into a smooth position reference, pure.

The operator edits a queue of targets (:class:`blimp.wire.OperatorTargets`: replace / append /
clear; points world NED with an optional heading). The first target is the active one; guidance
flies to it with an **exponential demand program** (the second source's method): each axis of the
reference approaches the target as ``1 - exp(-t/tau)`` (``tau_horizontal_s`` for north/east,
``tau_vertical_s`` for down), so the reference starts where the previous one was (no step) and
arrives without overshoot. Far from the target that would ask for a large speed, so the reference's
speed is limited (``max_speed_m_s`` horizontally, ``max_climb_rate_m_s`` vertically): far away the
reference moves along the straight line at the limit, near the target it is exponential. The
reference's rate changes by at most ``max_accel_m_s2`` (so it starts from rest instead of stepping to the
speed limit when a target becomes active), and the reference carries that rate as the velocity
feed-forward. While the hull rests on the floor the station pins the reference's north/east over it
(:meth:`Guidance.pin_horizontal`): it lifts off straight up.

Arrival: the *measured* position within ``arrival_radius_m`` of the active target for ``dwell_s``
→ the next target becomes active. After the last one guidance keeps station on it. Takeoff is the
operator's first target at altitude. :meth:`Guidance.land` clears the queue and descends, at the
present north/east, to ``land_height_m`` above the ground (``ground_down_m``, 0: the NED origin is on
the floor); on arrival :attr:`Guidance.landed` turns True and the supervisor disarms.

A **scripted reference** (:meth:`Guidance.fly_program`) replaces the target queue with a reference
given as a function of time (the thesis's test programs: speed steps, a line track): while it runs,
:meth:`Guidance.step` returns the program's reference; an operator edit, a landing or the
supervisor's geofence return ends it and the queue takes over from where the program left the
reference.

Pure: no clock, every time comes from the caller's stamps.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from blimp.config import require
from blimp.frames import FloatArray
from blimp.wire import OperatorTargets, Reference, Vec3

NAN3: Vec3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class GuidanceConfig:
    """Tuning of the demand programs and the arrival test."""

    tau_horizontal_s: float = 4.0
    """Time constant of the exponential demand program, north and east, s."""
    tau_vertical_s: float = 3.0
    """Time constant of the exponential demand program, down, s."""
    max_speed_m_s: float = 0.5
    """Horizontal speed limit of the reference, m/s (inf: pure exponential)."""
    max_climb_rate_m_s: float = 0.4
    """Vertical speed limit of the reference, m/s (inf: pure exponential)."""
    max_accel_m_s2: float = 0.15
    """Acceleration limit of the reference, horizontally and vertically, m/s² (inf: none). Without it the
    demand program's rate jumps from rest to the speed limit when a target becomes active, and every
    controller answers that step with saturated forces that swing the hull's roll pendulum (the tail hangs
    0.56 m below the centre of volume). 0.15 exceeds the program's own deceleration near a target
    (``max_speed_m_s / tau_horizontal_s``, ``max_climb_rate_m_s / tau_vertical_s``), so only starts and turns
    are shaped, and the arrival stays without overshoot."""
    max_lead_m: float = 2.0
    """The reference waits for the hull: its horizontal speed limit falls linearly from ``max_speed_m_s`` at
    half this lead (the horizontal distance from the measured position to the reference) to 0 at it, m
    (inf: it never waits). Without it a hull that turns before it moves falls behind a reference running on
    at full speed, and the growing error saturates the forces through the turn."""
    arrival_radius_m: float = 0.3
    """A target is reached when the measured position is this close to it, m..."""
    dwell_s: float = 1.0
    """... for this long without leaving the radius, s."""
    land_height_m: float = 0.2
    """"land" descends to this height above the ground, m."""
    ground_down_m: float = 0.0
    """Where the ground is, world NED down, m. The NED origin is on the floor (VICON's origin, the
    emulator's home), so 0; not the arming position, which after a re-arm in the air is not the ground."""
    max_targets: int = 100
    """Longest queue accepted."""

    def validate(self) -> None:
        for name in ("tau_horizontal_s", "tau_vertical_s", "arrival_radius_m"):
            v = getattr(self, name)
            require(math.isfinite(v) and v > 0, f"{name} must be finite and > 0, got {v}")
        for name in ("max_speed_m_s", "max_climb_rate_m_s", "max_accel_m_s2", "max_lead_m"):
            v = getattr(self, name)
            require(v > 0, f"{name} must be > 0 (inf: no limit), got {v}")
        require(math.isfinite(self.dwell_s) and self.dwell_s >= 0, f"dwell_s must be >= 0, got {self.dwell_s}")
        require(math.isfinite(self.land_height_m) and 0 <= self.land_height_m <= 5,
                f"land_height_m must be in [0, 5], got {self.land_height_m}")
        require(math.isfinite(self.ground_down_m) and abs(self.ground_down_m) <= 100,
                f"ground_down_m must be within 100 m of the origin, got {self.ground_down_m}")
        require(1 <= self.max_targets <= 10_000, f"max_targets must be in [1, 10000], got {self.max_targets}")


@dataclass(frozen=True)
class Target:
    """One queued target."""

    position_ned_m: Vec3
    yaw_rad: float
    kind: str = "target"
    """"target" (operator), "land" (descend and disarm), "return" (geofence return point)."""


@dataclass(frozen=True)
class Arrival:
    """A target that was reached (for logs and figures)."""

    target: Target
    activated_ns: int
    """When it became the active target."""
    reached_ns: int
    """When the measured position first entered the radius (the start of the dwell)."""
    done_ns: int
    """When the dwell ended."""
    error_m: float
    """Distance from the target when the dwell ended, m."""


class Guidance:
    """The target queue and the reference toward the active target (see the module docstring)."""

    def __init__(self, config: GuidanceConfig | None = None) -> None:
        self.config = config or GuidanceConfig()
        self.config.validate()
        c = self.config
        self._tau = np.array([c.tau_horizontal_s, c.tau_horizontal_s, c.tau_vertical_s])
        self._queue: list[Target] = []
        self._active: Target | None = None
        self._activated_ns = 0
        self._inside_since_ns: int | None = None
        self._ref: FloatArray | None = None
        self._ref_vel = np.zeros(3)
        self._ref_yaw = math.nan
        self._t_ns: int | None = None
        self.home_ned_m: FloatArray | None = None
        self.landed = False
        self.arrivals: list[Arrival] = []
        self._program: Callable[[int], Reference] | None = None

    # -- queue ----------------------------------------------------------------------------------

    @property
    def active_target(self) -> Target | None:
        return self._active

    @property
    def queue(self) -> tuple[Target, ...]:
        """Targets after the active one."""
        return tuple(self._queue)

    @property
    def reference_ned_m(self) -> FloatArray | None:
        """Where the reference is now, world NED, m (None before the first step)."""
        return None if self._ref is None else self._ref.copy()

    @property
    def program_active(self) -> bool:
        """A scripted reference is being flown."""
        return self._program is not None

    def fly_program(self, program: Callable[[int], Reference] | None) -> None:
        """Fly ``program`` (station time ns -> reference) instead of the queue; None ends it."""
        self._program = program

    def edit(self, msg: OperatorTargets) -> None:
        """Apply an operator edit; raises ``ValueError`` naming what is wrong (the queue is then unchanged)."""
        self._program = None
        if msg.action not in ("replace", "append", "clear"):
            raise ValueError(f"unknown targets action {msg.action!r}: use replace, append or clear")
        if len(msg.yaw_rad) != len(msg.points_ned_m):
            raise ValueError(f"targets: {len(msg.points_ned_m)} points but {len(msg.yaw_rad)} headings")
        for i, p in enumerate(msg.points_ned_m):
            if not all(math.isfinite(v) for v in p):
                raise ValueError(f"targets: point {i} {p} is not finite")
        if any(math.isinf(y) for y in msg.yaw_rad):
            raise ValueError("targets: a heading is infinite (NaN means free)")
        new = [Target((float(p[0]), float(p[1]), float(p[2])), float(y))
               for p, y in zip(msg.points_ned_m, msg.yaw_rad, strict=True)]
        if msg.action == "clear":
            self._queue.clear()
            self._hold_here(msg.stamp_ns)
            return
        pending = [] if msg.action == "replace" else ([*([self._active] if self._active else []), *self._queue])
        if msg.action == "append" and self._active is not None and self._active.kind == "hold":
            pending = list(self._queue)
        total = pending + new
        if len(total) > self.config.max_targets:
            raise ValueError(f"targets: {len(total)} targets exceed max_targets {self.config.max_targets}")
        self.landed = False
        if msg.action == "replace" or self._active is None or self._active.kind == "hold":
            self._queue = total[1:] if total else []
            if total:
                self._activate(total[0], msg.stamp_ns)
            else:
                self._hold_here(msg.stamp_ns)
        else:
            self._queue.extend(new)

    def land(self, stamp_ns: int) -> None:
        """Clear the queue and descend to ``land_height_m`` above home at the present north/east."""
        self._program = None
        self._queue.clear()
        here = self._ref if self._ref is not None else np.zeros(3)
        self._activate(Target((float(here[0]), float(here[1]), self.config.ground_down_m - self.config.land_height_m),
                              math.nan, "land"), stamp_ns)

    def go_to(self, point_ned_m: Vec3, stamp_ns: int, kind: str = "return") -> None:
        """Replace the queue with one point (the supervisor's geofence return)."""
        self._program = None
        self._queue.clear()
        self._activate(Target(point_ned_m, math.nan, kind), stamp_ns)

    def _activate(self, target: Target, stamp_ns: int) -> None:
        self._active = target
        self._activated_ns = stamp_ns
        self._inside_since_ns = None
        self._ref_yaw = target.yaw_rad

    def _hold_here(self, stamp_ns: int) -> None:
        if self._ref is None:
            self._active = None
            return
        self._activate(Target((float(self._ref[0]), float(self._ref[1]), float(self._ref[2])), self._ref_yaw, "hold"),
                       stamp_ns)

    # -- reference ------------------------------------------------------------------------------

    def reset(self, position_ned_m: Vec3 | FloatArray, stamp_ns: int, yaw_rad: float = math.nan) -> None:
        """Start from the vehicle's position (at arming): home, reference and station keeping there.

        Targets queued before arming stay queued and are flown after it.
        """
        p = np.asarray(position_ned_m, dtype=float).reshape(3)
        if not np.all(np.isfinite(p)):
            raise ValueError(f"guidance reset needs a finite position, got {p}")
        self.home_ned_m = p.copy()
        self._ref = p.copy()
        self._ref_vel = np.zeros(3)
        self._t_ns = stamp_ns
        self.landed = False
        if self._active is None or self._active.kind in ("hold", "land", "return"):
            self._active = None
            self._hold_here(stamp_ns)
            self._ref_yaw = yaw_rad
        else:
            self._activated_ns = stamp_ns
            self._inside_since_ns = None

    def pin_horizontal(self, position_ned_m: Vec3 | FloatArray) -> None:
        """Keep the reference's north/east on the vehicle's while it rests on the floor and cannot follow: it
        lifts off straight up, and the transit starts from where it is once airborne (from rest, within the
        acceleration limit), not from wherever the reference ran to meanwhile. Targets, their activation
        times and the climb are unchanged."""
        if self._ref is None or self._program is not None:
            return
        p = np.asarray(position_ned_m, dtype=float).reshape(3)
        if np.all(np.isfinite(p[0:2])):
            self._ref[0:2] = p[0:2]
            self._ref_vel[0:2] = 0.0

    def step(self, stamp_ns: int, position_ned_m: Vec3 | FloatArray, *, wait: bool = True) -> Reference:
        """Advance the reference to ``stamp_ns`` and run the arrival test on the measured position; ``wait``:
        the reference waits for a lagging hull (``GuidanceConfig.max_lead_m``; False for a controller that
        flies towards a capped error of its own)."""
        if self._ref is None or self._t_ns is None:
            self.reset(position_ned_m, stamp_ns)
        assert self._ref is not None and self._t_ns is not None
        if self._program is not None:
            return self._program_step(stamp_ns, np.asarray(position_ned_m, dtype=float))
        dt = max(0.0, (stamp_ns - self._t_ns) * 1e-9)
        self._t_ns = stamp_ns
        target = self._active
        if target is not None and dt > 0.0:
            goal = np.asarray(target.position_ned_m, dtype=float)
            delta = (goal - self._ref) * (1.0 - np.exp(-dt / self._tau))
            c = self.config
            speed = self._speed_limit(np.asarray(position_ned_m, dtype=float)) if wait else c.max_speed_m_s
            h = math.hypot(delta[0], delta[1])
            if h > speed * dt:
                delta[0:2] *= speed * dt / h
            if abs(delta[2]) > c.max_climb_rate_m_s * dt:
                delta[2] = math.copysign(c.max_climb_rate_m_s * dt, delta[2])
            if math.isfinite(c.max_accel_m_s2):
                # the reference's own rate changes by at most max_accel_m_s2 · dt (horizontal as a vector)
                step = delta / dt - self._ref_vel
                lim = c.max_accel_m_s2 * dt
                hs = math.hypot(step[0], step[1])
                if hs > lim:
                    step[0:2] *= lim / hs
                step[2] = max(-lim, min(lim, step[2]))
                vel = self._ref_vel + step
                self._ref = self._ref + vel * dt
                self._ref_vel = vel
            else:
                self._ref = self._ref + delta
                # feed-forward: the program's rate at the new reference, within the same limits
                vel = (goal - self._ref) / self._tau
                hv = math.hypot(vel[0], vel[1])
                if hv > speed:
                    vel[0:2] *= speed / hv
                vel[2] = max(-c.max_climb_rate_m_s, min(c.max_climb_rate_m_s, vel[2]))
                self._ref_vel = vel
        elif target is None:
            self._ref_vel = np.zeros(3)
        self._arrival(stamp_ns, np.asarray(position_ned_m, dtype=float))
        r, v = self._ref, self._ref_vel
        return Reference(stamp_ns, "position", math.nan, float(r[0]), float(r[1]), float(-r[2]), self._ref_yaw,
                         (float(v[0]), float(v[1]), float(v[2])))

    def _speed_limit(self, position: FloatArray) -> float:
        """The reference's horizontal speed limit this step: ``max_speed_m_s``, less while the hull lags
        (``GuidanceConfig.max_lead_m``)."""
        c = self.config
        if not math.isfinite(c.max_lead_m) or self._ref is None or not np.all(np.isfinite(position[0:2])):
            return c.max_speed_m_s
        lag = math.hypot(self._ref[0] - position[0], self._ref[1] - position[1])
        return c.max_speed_m_s * min(1.0, max(0.0, 2.0 * (1.0 - lag / c.max_lead_m)))

    def _program_step(self, stamp_ns: int, position: FloatArray) -> Reference:
        assert self._program is not None
        ref = replace(self._program(stamp_ns), stamp_ns=stamp_ns)
        # the queue takes over from here when the program ends: its position where it sets one, else the vehicle's
        p = np.array([ref.north_m, ref.east_m, -ref.altitude_m])
        self._ref = np.where(np.isfinite(p), p, position)
        self._ref_vel = np.zeros(3)
        self._ref_yaw = ref.yaw_rad
        self._t_ns = stamp_ns
        return ref

    def _arrival(self, stamp_ns: int, position: FloatArray) -> None:
        target = self._active
        if target is None or target.kind == "hold":
            return
        err = float(np.linalg.norm(np.asarray(target.position_ned_m) - position))
        if target.kind == "land":  # landing is about height: where it touches down is where it is
            err = abs(float(target.position_ned_m[2]) - float(position[2]))
        if not math.isfinite(err) or err > self.config.arrival_radius_m:
            self._inside_since_ns = None
            return
        if self._inside_since_ns is None:
            self._inside_since_ns = stamp_ns
        if (stamp_ns - self._inside_since_ns) * 1e-9 + 1e-9 < self.config.dwell_s:
            return
        self.arrivals.append(Arrival(target, self._activated_ns, self._inside_since_ns, stamp_ns, err))
        if target.kind == "land":
            self.landed = True
            self._hold_here(stamp_ns)
            return
        if self._queue:
            self._activate(self._queue.pop(0), stamp_ns)
        else:
            # station keeping on the last target (it stays the active one)
            self._active = Target(target.position_ned_m, target.yaw_rad, "hold")
            self._inside_since_ns = None
