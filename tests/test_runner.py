"""Controller runner: bumpless switching under the slew limit, review refusal, fallback on failure / overrun."""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
import pytest

from blimp.frames import FloatArray
from blimp.wire import Reference, StateEstimate
from controllers.base import ControlResult, estimate_from_state, position_reference
from controllers.registry import build_controller
from gcs.arbitration import ForceSource, arbitrate
from gcs.runner import ControllerRunner, RunnerConfig, review_verdict


class Fake:
    """A controller that outputs ``force`` (or fails) and records its resets."""

    def __init__(self, name: str, force: tuple[float, float, float], ok: bool = True) -> None:
        self.name = name
        self.force = np.asarray(force, dtype=float)
        self.ok = ok
        self.resets: list[FloatArray | None] = []
        self.steps = 0

    def step(self, estimate: StateEstimate, reference: Reference, dt_s: float) -> ControlResult:
        self.steps += 1
        return ControlResult(self.force.copy(), self.ok, "ok" if self.ok else "solver: max iterations")

    def reset(self, force_body_n: FloatArray | None = None) -> None:
        self.resets.append(None if force_body_n is None else np.asarray(force_body_n).copy())


def hover() -> tuple[StateEstimate, Reference]:
    x = np.zeros(12)
    x[8] = -2.0
    return estimate_from_state(x), position_reference(0.0, 0.0, 2.0)


def test_slew_limit_and_bumpless_switch() -> None:
    a, b = Fake("a", (1.0, 0.0, -1.8)), Fake("b", (-4.0, 3.0, -1.0))
    r = ControllerRunner({"a": a, "b": b}, {}, "a", config=RunnerConfig(rate_hz=10.0, force_rate_limit_n_s=10.0,
                                                                 fallback="a"))
    est, ref = hover()
    r.start(None)
    step_max = r.config.force_rate_limit_n_s * r.period_s

    def fly() -> np.ndarray:  # as the station does: the runner's output through the one slew limit, fed back
        f = arbitrate(ForceSource.CONTROLLER, r.step(est, ref).force_body_n, r.applied_force_body_n, step_max)
        assert f is not None
        r.set_applied(f)
        return f

    outs = [fly() for _ in range(3)]
    # ramps from zero at 1 N per step (10 N/s at 10 Hz)
    assert outs[0] == pytest.approx([1.0, 0.0, -1.0]) and outs[1] == pytest.approx([1.0, 0.0, -1.8])
    ok, why = r.select("b")
    assert ok and "bumpless" in why and r.active == "b"
    assert b.resets[-1] == pytest.approx([1.0, 0.0, -1.8])  # reset with the force applied now
    prev = outs[-1]
    for _ in range(6):
        f = fly()
        assert np.max(np.abs(f - prev)) <= 1.0 + 1e-12
        prev = f
    assert prev == pytest.approx([-4.0, 3.0, -1.0])
    assert r.select("b") == (True, "controller b already active")
    assert not r.select("zzz")[0]


def test_refuses_a_controller_that_failed_review() -> None:
    a, m = Fake("pid", (0.0, 0.0, -1.8)), Fake("mpc", (0.0, 0.0, -1.8))
    r = ControllerRunner({"pid": a, "mpc": m}, {"mpc": "fail: QP Hessian matrix validity"}, "pid")
    ok, why = r.select("mpc")
    assert not ok and "design review fail: QP Hessian" in why and r.active == "pid"
    with pytest.raises(ValueError, match="failed its design review"):
        ControllerRunner({"pid": a, "mpc": m}, {"mpc": "fail: x"}, "mpc")
    with pytest.raises(ValueError, match="fallback controller 'pid'"):
        ControllerRunner({"mpc": m}, {}, "mpc")


def test_fallback_after_failures_and_after_overruns() -> None:
    pid, bad = Fake("pid", (0.0, 0.0, -1.8)), Fake("mpc", (0.0, 0.0, -1.8), ok=False)
    r = ControllerRunner({"pid": pid, "mpc": bad}, {}, "mpc", config=RunnerConfig(max_failures=3))
    est, ref = hover()
    r.set_applied(np.array([0.0, 0.0, -1.5]))
    for _ in range(3):
        s = r.step(est, ref)
        assert not s.ok and s.force_body_n == pytest.approx([0.0, 0.0, -1.5])  # holds what was applied
    assert r.active == "pid"
    assert "failed 3 of its last 3 steps (solver: max iterations): fell back to pid" in r.events[-1]
    assert pid.resets[-1] == pytest.approx([0.0, 0.0, -1.5])
    assert r.step(est, ref).ok

    slow = Fake("mpc", (0.0, 0.0, -1.8))
    r = ControllerRunner({"pid": pid, "mpc": slow}, {}, "mpc", config=RunnerConfig(rate_hz=10.0, max_overruns=3))
    for t in (0.2, 0.2, 0.05, 0.2, 0.2):  # a good step breaks the run
        r.step(est, ref)
        r.report_step_time(t)
    assert r.active == "mpc" and r.deadline_misses == 4
    r.step(est, ref)
    events = r.report_step_time(0.15)
    assert r.active == "pid" and "overran its 100 ms deadline 3 times in a row" in events[0]
    stats = r.step_time_stats_ms()
    assert stats["mpc"]["steps"] == 6 and stats["mpc"]["median_ms"] == pytest.approx(200.0)


def test_exception_and_nan_are_failures() -> None:
    class Boom(Fake):
        def step(self, estimate: StateEstimate, reference: Reference, dt_s: float) -> ControlResult:
            raise RuntimeError("bug")

    r = ControllerRunner({"pid": Fake("pid", (math.nan, 0.0, 0.0)), "x": Boom("x", (0, 0, 0))}, {}, "x")
    est, ref = hover()
    s = r.step(est, ref)
    assert not s.ok and "RuntimeError: bug" in s.status
    r.select("pid")
    s = r.step(est, ref)
    assert not s.ok and s.status == "non-finite force"


def test_real_controllers_switch_without_a_bump() -> None:
    """PID -> SMC with the real laws: the first SMC output continues from the PID's force."""
    r = ControllerRunner({"pid": build_controller("pid"), "smc": build_controller("smc")}, {}, "pid",
                         config=RunnerConfig(force_rate_limit_n_s=1000.0))
    x = np.zeros(12)
    x[8] = -2.0
    x[6] = 0.5
    est = estimate_from_state(x)
    ref = position_reference(1.0, 0.0, 2.5)
    r.start(None)
    for _ in range(5):
        f_pid = r.step(est, ref).force_body_n
        r.set_applied(f_pid)  # as the station reports what it sent
    r.select("smc")
    f_smc = r.step(est, ref).force_body_n
    assert np.max(np.abs(f_smc - f_pid)) < 0.05, (f_pid, f_smc)


def test_review_verdict_of_a_real_mpc() -> None:
    mpc = build_controller("mpc")
    assert review_verdict("pid", build_controller("pid")) == "pass"

    class Report:
        failed: ClassVar[list[str]] = ["QP Hessian matrix validity"]
        checks: ClassVar[list[object]] = []

    assert review_verdict("mpc", mpc, review=lambda c: Report()) == "fail: QP Hessian matrix validity"
    assert review_verdict("mpc", mpc) in ("pass", "warn")


def test_a_flapping_controller_falls_back() -> None:
    """ok, fail, ok, fail, ...: never twice in a row, but 3 failures within 10 steps -> fallback."""

    class Flappy(Fake):
        def step(self, estimate: StateEstimate, reference: Reference, dt_s: float) -> ControlResult:
            self.steps += 1
            return ControlResult(self.force.copy(), self.steps % 2 == 0, "ok" if self.steps % 2 == 0 else "diverged")

    r = ControllerRunner({"pid": Fake("pid", (0.0, 0.0, -1.8)), "tv": Flappy("tv", (0.0, 0.0, -1.8))}, {}, "tv",
                         config=RunnerConfig(max_failures=3, failure_window=10))
    est, ref = hover()
    results = [r.step(est, ref).ok for _ in range(5)]
    assert results == [False, True, False, True, False] and r.active == "pid"
    assert "failed 3 of its last 5 steps (diverged)" in r.events[-1]
    assert r.last_status == "tv: diverged"
