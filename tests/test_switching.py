"""Bumpless switching between controllers mid-flight, in the closed-loop harness.

The switch is what the ground station does when the operator selects another controller: the new
controller is ``reset`` with the force currently commanded, so its first output continues from it.
Rate limit used: the ground-station runner's default ``force_rate_limit_n_s`` = 20 N/s
(``gcs.runner.RunnerConfig``), i.e. at most 2 N per axis per 0.1 s control period. The switch must stay
within it, and the flight after the switch must show no transient: every later force change within the
same limit, and the position within a few centimetres of where it was held.

The controllers see the true state here, so what is measured is the switch itself; with the VICON
estimate the sliding-mode controller's own chatter (sensor noise through its high-gain surfaces)
would swamp it (see docs/controllers.md).
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers.registry import build_controller
from controllers.switching import SwitchingController
from studies.harness import ScenarioResult, run_scenario
from studies.scenarios import Scenario, StepEvent, StepProgram

RATE_LIMIT_N_S = 20.0
DT_S = 0.1
SWITCH_S = 25.0
STEP_MAX_N = RATE_LIMIT_N_S * DT_S

SCENARIO = Scenario(
    "switch", "1 m sideways step in position mode, then hold; the controller changes at 25 s", 45.0,
    StepProgram("position", (("north_m", 0.0), ("east_m", 0.0), ("altitude_m", 1.0)),
                (StepEvent(5.0, "east_m", 1.0),)))


def _fly(first: str, second: str, estimator: str = "truth") -> tuple[ScenarioResult, SwitchingController]:
    c = SwitchingController([(0.0, build_controller(first)), (SWITCH_S, build_controller(second))])
    r = run_scenario(SCENARIO, c, estimator=estimator)
    assert isinstance(r, ScenarioResult)
    return r, c


@pytest.mark.parametrize("first,second", [("pid", "mpc"), ("mpc", "smc"), ("smc", "pid")])
def test_switch_is_within_the_rate_limit_and_leaves_no_transient(first: str, second: str) -> None:
    r, c = _fly(first, second)
    k = round(SWITCH_S / DT_S)
    assert c.switch_times_s == [pytest.approx(SWITCH_S)]
    assert not r.failures
    f = r.force_cmd_n
    jump = np.abs(f[k] - f[k - 1])
    assert np.all(jump <= STEP_MAX_N), f"force jump at the switch {jump} N"
    assert np.all(jump < 0.05)  # in fact the first output continues the force: a few mN
    after = np.abs(np.diff(f[k - 1:k + 100], axis=0))  # the 10 s after the switch
    assert np.all(after <= STEP_MAX_N), f"largest force change after the switch {after.max(axis=0)} N"
    target = np.array([0.0, 1.0, -1.0])
    err_before = np.linalg.norm(r.x[k - 20:k, 6:9] - target, axis=1).max()
    err_after = np.linalg.norm(r.x[k:k + 200, 6:9] - target, axis=1).max()
    assert err_before < 0.1
    assert err_after < err_before + 0.05, f"position error grew from {err_before:.3f} to {err_after:.3f} m"
    assert np.abs(f).max() <= 5.0 + 1e-9


def test_switch_with_the_vicon_estimate_pid_to_mpc() -> None:
    r, _ = _fly("pid", "mpc", estimator="vicon")
    k = round(SWITCH_S / DT_S)
    f = r.force_cmd_n
    assert np.all(np.abs(f[k] - f[k - 1]) <= STEP_MAX_N)
    assert np.all(np.abs(np.diff(f[k - 1:k + 100], axis=0)) <= STEP_MAX_N)
    # with the VICON estimate the PID holds the point (flown by the station: measured 0.059 m off at the
    # switch, 0.085 m since the PID bounds its heading error at 30°, 0.109 m with the station's roll guard: the
    # PID's hold still swings 0.02-0.08 m in the 5 s before), and the MPC takes over without a force transient
    # or a drift over the next 20 s (largest 0.14 m)
    err = np.linalg.norm(r.x[k:k + 200, 6:9] - np.array([0.0, 1.0, -1.0]), axis=1)
    assert err[0] < 0.15 and err.max() < 0.2, (err[0], err.max())


def test_switching_controller_validates_segments_and_reports_the_active_one() -> None:
    with pytest.raises(ValueError, match="start at 0"):
        SwitchingController([(1.0, build_controller("pid"))])
    with pytest.raises(ValueError, match="increase"):
        SwitchingController([(0.0, build_controller("pid")), (0.0, build_controller("smc"))])
    c = SwitchingController([(0.0, build_controller("smc")), (SWITCH_S, build_controller("pid"))])
    assert c.name == "smc->pid"
    assert c.active.name == "smc"
