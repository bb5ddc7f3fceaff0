"""Design review: the thesis preset passes, broken designs fail with the right check named."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import replace

import pytest

from blimp.params import THESIS_BLIMP
from controllers.mpc import LinearMpc, MpcConfig
from controllers.review import FAIL, PASS, WARN, review
from studies.bench_controllers import blas_threads

SMALL = MpcConfig(operating_airspeeds_m_s=(0.0, 1.0, 3.0, 6.0), speed_yaw_schedule_deg=0.0)
NAMES = ("MPC object creation", "Weights", "Soft constraints", "QP Hessian matrix validity",
         "Closed-loop internal stability", "Closed-loop nominal stability", "Closed-loop steady-state gains",
         "Detectability", "Hard MV constraints", "Other hard constraints", "Soft constraint settings",
         "Operating points", "Memory size for MPC data")


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread() -> Iterator[None]:
    with blas_threads(1):
        yield


def test_thesis_preset_passes_every_check_that_matters() -> None:
    ctrl = LinearMpc(MpcConfig.thesis())
    rep = review(ctrl)
    assert rep.ok, rep.format()
    assert [c.name for c in rep.checks] == list(NAMES)
    for name in ("MPC object creation", "Weights", "QP Hessian matrix validity", "Closed-loop internal stability",
                 "Closed-loop nominal stability", "Detectability", "Memory size for MPC data"):
        assert rep.check(name).status == PASS, rep.check(name)
    hess = rep.check("QP Hessian matrix validity").numbers
    assert hess["min_eigenvalue"] > 0 and hess["max_condition_number"] < 1e3  # measured 1.65
    nominal = rep.check("Closed-loop nominal stability").numbers
    assert nominal["max_closed_loop_pole"] < 1.0
    gains = rep.check("Closed-loop steady-state gains")
    assert gains.status in (PASS, WARN)
    assert gains.numbers["max_reference_error"] < 0.02  # unit gain at every trim heading (hover lateral: 1.1 %)
    assert gains.numbers["max_offset_under_disturbance"] < 1e-6  # offset-free
    assert rep.check("Detectability").numbers["rank"] == rep.check("Detectability").numbers["needed"] == 15
    assert 1e6 < rep.check("Memory size for MPC data").numbers["bytes"] < 256e6
    text = rep.format()
    assert "MPC design review: PASS" in text and "Closed-loop nominal stability" in text
    json.dumps(rep.as_dict())


def test_negative_weight_fails_weights_and_creation() -> None:
    rep = review(replace(SMALL, move_weights=(-0.5, 0.6, 0.6)))
    assert not rep.ok
    assert rep.check("Weights").status == FAIL and "negative" in rep.check("Weights").message
    assert rep.check("MPC object creation").status == FAIL
    assert "move_weights" in rep.check("MPC object creation").message


def test_infeasible_soft_bounds_fail_soft_constraints() -> None:
    rep = review(replace(SMALL, speed_output_min=(-5.0, 2.0, -5.0), speed_output_max=(5.0, 1.0, 5.0)))
    assert not rep.ok
    assert rep.check("Soft constraints").status == FAIL and "infeasible" in rep.check("Soft constraints").message


def test_force_limits_below_the_trim_fail_hard_mv_constraints() -> None:
    rep = review(replace(SMALL, force_limit_n=(1.0, 1.0, 1.0)))
    assert not rep.ok
    assert rep.failed == ["Hard MV constraints"]
    assert rep.check("Hard MV constraints").numbers["max_trim_over_limit"] > 1.7  # hover needs 1.77 N


def test_thesis_literal_matlab_weights_are_flagged() -> None:
    """OV 41.26*4.953 and MVRate 0.00242/4.953 with the input held after 10 moves, on the 12-state model."""
    rep = review(replace(MpcConfig.thesis_matlab_weights(), operating_airspeeds_m_s=(0.0, 1.0, 6.0),
                         speed_yaw_schedule_deg=0.0))
    assert not rep.ok
    assert rep.check("Weights").status == WARN
    assert rep.check("QP Hessian matrix validity").status == FAIL
    assert rep.check("QP Hessian matrix validity").numbers["max_condition_number"] > 1e12
    assert rep.check("Closed-loop nominal stability").status == FAIL


def test_a_model_that_cannot_trim_the_top_of_the_schedule_warns_but_flies() -> None:
    """Drag x1.2 (a campaign's model mismatch): no trim inside ±5 N at the 8 m/s point; a head wind this model
    cannot hold station in whatever the controller, so a warning, not a refusal to arm."""
    from controllers.registry import build_controller
    from gcs.runner import review_verdict
    from studies.harness import Mismatch

    params = Mismatch(mass=1.0, added_mass=1.0, drag=1.2).apply(THESIS_BLIMP)
    ctrl = build_controller("mpc", params)
    assert review_verdict("mpc", ctrl) == "warn"
    assert isinstance(ctrl, LinearMpc)
    check = next(c for c in review(ctrl, params).checks if c.name == "Hard MV constraints")
    assert check.numbers["untrimmable_from_m_s"] == 8.0 and "from 8 m/s" in check.message
