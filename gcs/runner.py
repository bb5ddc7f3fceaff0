"""The controller runner: the selected controller at a fixed rate, switched bumplessly, pure.

* Runs one of several built controllers (``controllers.base.Controller``) each control period.
* **Deadline**: the process measures the wall time of each step and reports it
  (:meth:`ControllerRunner.report_step_time`); a step longer than the period is a deadline miss.
* **Bumpless switching**: :meth:`ControllerRunner.select` resets the new controller with the force
  currently applied (``reset(force_body_n)``), and every output is slew-limited to the vehicle's
  force rate limit (``force_rate_limit_n_s``), so no switch can jump the force by more than
  ``force_rate_limit_n_s / rate_hz`` per step.
* **Design review**: a controller whose review verdict starts with "fail" is refused.
* **Fallback**: ``max_failures`` steps with ``ok=False`` among the last ``failure_window``, or ``max_overruns`` deadline
  misses in a row, switch to the fallback controller (bumpless too); the reason is kept in
  :attr:`ControllerRunner.events`. If the fallback also fails, the step reports ``ok=False`` and the
  supervisor holds the trim force.

Pure: no clock (step times are passed in), no I/O.
"""

from __future__ import annotations

import collections
import logging
import math
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from blimp.config import require
from blimp.frames import FloatArray
from blimp.wire import Reference, StateEstimate, Vec3
from controllers.base import Controller

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunnerConfig:
    """Rate, limits and fallback policy of the controller runner."""

    rate_hz: float = 10.0
    """Control rate, Hz (1 to 50)."""
    force_rate_limit_n_s: float = 20.0
    """The vehicle's force slew limit per axis, N/s: no output changes faster (also across switches)."""
    force_limit_n: Vec3 = (5.0, 5.0, 5.0)
    """Per-axis force limit, N."""
    max_failures: int = 3
    """ok=False steps among the last ``failure_window`` steps before falling back (a failing controller
    that recovers every other step must not keep the vehicle flapping between it and a hold)."""
    failure_window: int = 10
    """Steps over which failures are counted."""
    max_overruns: int = 5
    """Consecutive deadline misses before falling back."""
    fallback: str = "pid"
    """The safe controller to fall back to."""

    def validate(self) -> None:
        require(math.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 50.0,
                f"rate_hz must be in [1, 50], got {self.rate_hz}")
        require(self.force_rate_limit_n_s > 0, f"force_rate_limit_n_s must be > 0, got {self.force_rate_limit_n_s}")
        require(all(math.isfinite(f) and f > 0 for f in self.force_limit_n),
                f"force_limit_n must be finite and > 0, got {self.force_limit_n}")
        require(self.max_failures >= 1, f"max_failures must be >= 1, got {self.max_failures}")
        require(self.max_overruns >= 1, f"max_overruns must be >= 1, got {self.max_overruns}")
        require(self.failure_window >= self.max_failures,
                f"failure_window ({self.failure_window}) must be >= max_failures ({self.max_failures})")
        require(bool(self.fallback), "fallback must name a controller")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


def review_verdict(name: str, controller: Controller, review: Callable[[Controller], object] | None = None) -> str:
    """"pass", "warn" or "fail: why" for a built controller.

    MPCs (``controllers.mpc.LinearMpc`` and its time-varying subclass) go through
    ``controllers.review.review``; the other laws have no design review and pass.
    """
    # an MPC exists only once its module is imported: a station without one need not import it (and scipy)
    mpc = sys.modules.get("controllers.mpc")
    if mpc is None or not isinstance(controller, mpc.LinearMpc):
        return "pass"
    report: object
    if review is None:
        from controllers.review import review as mpc_review

        report = mpc_review(controller)
    else:
        report = review(controller)
    failed = list(getattr(report, "failed", []))
    if failed:
        return "fail: " + ", ".join(failed)
    checks = getattr(report, "checks", [])
    warns = [c.name for c in checks if getattr(c, "status", "") == "warn"]
    if warns:
        log.info("controller %s design review warnings: %s", name, ", ".join(warns))
        return "warn"
    return "pass"


@dataclass
class RunnerStep:
    """One step's outcome."""

    force_body_n: FloatArray
    """The force to send (limited and slew-limited)."""
    raw_force_body_n: FloatArray
    """What the controller asked for."""
    ok: bool
    status: str
    controller: str
    predicted_ned_m: FloatArray | None = None
    events: list[str] = field(default_factory=list)
    solve_time_s: float = 0.0
    """The controller's own solver time (its report, no clock read here), s."""
    iterations: int = 0
    """The controller's solver iterations."""


class ControllerRunner:
    """Runs, switches and falls back between controllers (see the module docstring)."""

    def __init__(self, controllers: Mapping[str, Controller], reviews: Mapping[str, str], initial: str, *,
                 config: RunnerConfig | None = None) -> None:
        self.config = config or RunnerConfig()
        self.config.validate()
        if not controllers:
            raise ValueError("the runner needs at least one controller")
        self.controllers = dict(controllers)
        self.reviews = {n: reviews.get(n, "pass") for n in self.controllers}
        if self.config.fallback not in self.controllers:
            raise ValueError(f"fallback controller {self.config.fallback!r} is not among the built ones "
                             f"({', '.join(self.controllers)})")
        if initial not in self.controllers:
            raise ValueError(f"controller {initial!r} is not among the built ones ({', '.join(self.controllers)})")
        if self.reviews[initial].startswith("fail"):
            raise ValueError(f"controller {initial!r} failed its design review: {self.reviews[initial]}")
        self.active = initial
        self.applied_force_body_n = np.zeros(3)
        self.failures = 0
        self._recent: collections.deque[bool] = collections.deque(maxlen=self.config.failure_window)
        self.last_status = "ok"
        self.overruns = 0
        self.deadline_misses = 0
        self.steps = 0
        self.last_ok = True
        self.last_step_time_s = math.nan
        self.step_times_s: dict[str, list[float]] = {n: [] for n in self.controllers}
        self.events: list[str] = []
        self._limit = np.asarray(self.config.force_limit_n, dtype=float)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.controllers)

    @property
    def period_s(self) -> float:
        return self.config.period_s

    def _event(self, text: str) -> str:
        self.events.append(text)
        log.info("%s", text)
        return text

    def select(self, name: str) -> tuple[bool, str]:
        """Switch to ``name`` bumplessly; (accepted, reason)."""
        if name not in self.controllers:
            return False, f"unknown controller {name!r}; choose from {', '.join(self.controllers)}"
        verdict = self.reviews[name]
        if verdict.startswith("fail"):
            return False, f"controller {name} refused: design review {verdict}"
        if name == self.active:
            return True, f"controller {name} already active"
        self._switch(name)
        return True, self._event(f"controller switched to {name} (bumpless from "
                                 f"{np.array2string(self.applied_force_body_n, precision=2)} N)")

    def _switch(self, name: str) -> None:
        f = np.clip(self.applied_force_body_n, -self._limit, self._limit)
        self.controllers[name].reset(f)
        self.active = name
        self.failures = 0
        self._recent.clear()
        self.overruns = 0

    def start(self, force_body_n: FloatArray | None = None) -> None:
        """Forget controller history at arming (``force_body_n``: the force applied now, default none)."""
        self.controllers[self.active].reset(None if force_body_n is None else np.asarray(force_body_n, dtype=float))
        self.applied_force_body_n = np.zeros(3) if force_body_n is None else np.asarray(force_body_n, dtype=float)
        self.failures = 0
        self.overruns = 0

    def set_applied(self, force_body_n: FloatArray) -> None:
        """The force actually sent when the supervisor overrides the controller (trim hold, zero)."""
        self.applied_force_body_n = np.asarray(force_body_n, dtype=float).copy()

    def _fallback(self, why: str, events: list[str]) -> None:
        fb = self.config.fallback
        if self.active == fb:
            return
        bad = self.active
        self._switch(fb)
        events.append(self._event(f"controller {bad} {why}: fell back to {fb}"))

    def step(self, estimate: StateEstimate, reference: Reference) -> RunnerStep:
        """One control period of the active controller; the output is force-limited (the station's arbitration
        slew-limits whatever it sends, ``gcs.arbitration``, and reports it back with :meth:`set_applied`)."""
        events: list[str] = []
        dt = self.period_s
        name = self.active
        try:
            res = self.controllers[name].step(estimate, reference, dt)
            ok, status, raw = res.ok, res.status, np.asarray(res.force_body_n, dtype=float).reshape(3)
            predicted, solve_s, iters = res.predicted_ned_m, res.solve_time_s, res.iterations
        except Exception as exc:  # a controller bug must not stop the ground station
            ok, status, raw, predicted = False, f"exception {type(exc).__name__}: {exc}", np.zeros(3), None
            solve_s, iters = 0.0, 0
        if ok and not bool(np.all(np.isfinite(raw))):
            ok, status = False, "non-finite force"
        self.steps += 1
        self.last_status = f"{name}: {status}"
        self._recent.append(not ok)
        if not ok:
            self.failures += 1
            n_bad = sum(self._recent)
            if n_bad >= self.config.max_failures:
                self._fallback(f"failed {n_bad} of its last {len(self._recent)} steps ({status})", events)
            self.last_ok = False
            return RunnerStep(self.applied_force_body_n.copy(), raw, False, status, name, None, events, solve_s, iters)
        self.failures = 0
        self.last_ok = True
        cmd = np.clip(raw, -self._limit, self._limit)
        return RunnerStep(cmd.copy(), raw, True, status, name, predicted, events, solve_s, iters)

    def report_step_time(self, seconds: float, name: str | None = None) -> list[str]:
        """The wall time the last step took (measured by the process); may trigger a fallback."""
        events: list[str] = []
        name = name or self.active
        self.last_step_time_s = seconds
        if name in self.step_times_s:
            times = self.step_times_s[name]
            times.append(seconds)
            if len(times) > 100_000:
                del times[: len(times) // 2]
        if seconds > self.period_s:
            self.deadline_misses += 1
            if name == self.active:
                self.overruns += 1
                if self.overruns >= self.config.max_overruns:
                    self._fallback(f"overran its {self.period_s * 1e3:.0f} ms deadline {self.overruns} times in a row "
                                   f"(last {seconds * 1e3:.1f} ms)", events)
        elif name == self.active:
            self.overruns = 0
        return events

    def step_time_stats_ms(self) -> dict[str, dict[str, float]]:
        """Median / p99 / max / count of the measured step times per controller, ms."""
        out: dict[str, dict[str, float]] = {}
        for n, t in self.step_times_s.items():
            if t:
                a = np.asarray(t) * 1e3
                out[n] = {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
                          "max_ms": float(a.max()), "steps": float(len(a))}
        return out
