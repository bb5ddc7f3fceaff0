"""The MPC step against its recorded results, and the second QP solver (DAQP) against OSQP.

``tests/data/mpc_step_golden.json`` holds the forces and predicted paths of the linear and the
time-varying MPC over three short flights (speed mode in a side wind, a lateral step at hover, a
moving position reference), recorded by ``tests/data/make_mpc_step_golden.py`` with the NumPy step of
commit ea7473e, before the step's arithmetic moved into compiled kernels (controllers/mpc/step_kernels.py).
OSQP runs to a tight tolerance there so that the comparison is of the step's arithmetic, not of
where an iterative solver stopped. (This module imports only what that commit had: the generator
imports :func:`golden_flights` from it.)
"""

from __future__ import annotations

import importlib.util
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from blimp.linearize import hover_trim
from blimp.model import AirshipModel
from blimp.params import THESIS_BLIMP
from blimp.wire import Reference
from controllers.base import estimate_from_state, position_reference, speed_reference
from controllers.mpc import LinearMpc, MpcConfig, OsqpSettings, TimeVaryingMpc

GOLDEN = Path(__file__).parent / "data" / "mpc_step_golden.json"
TIGHT = OsqpSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=20000)
SMALL = MpcConfig(operating_airspeeds_m_s=(0.0, 0.5, 1.0), osqp=TIGHT)
CONFIGS = {"input": SMALL, "generalized": replace(SMALL, disturbance_model="generalized")}
WIND = np.array([0.3, -0.2, 0.0])
HAS_DAQP = importlib.util.find_spec("daqp") is not None
needs_daqp = pytest.mark.skipif(not HAS_DAQP, reason="daqp not installed (the [daqp] extra)")


def _moving(t: float) -> Reference:
    ref = position_reference(0.5 + 0.2 * t, 0.3, 1.2)
    return replace(ref, velocity_ned_m_s=(0.2, 0.0, 0.0))


FLIGHTS = {
    "speed_side_wind": lambda t: speed_reference(0.6, 0.5, 1.1),
    "hover_east_step": lambda t: speed_reference(0.0, 1.0, 1.0),
    "moving_position": _moving,
}


def fly(ctrl: LinearMpc, reference: Any, steps: int = 15) -> dict[str, list[list[float]]]:
    """A short closed loop on the nonlinear model in a steady wind: the forces and every 10th predicted point."""
    model = AirshipModel(THESIS_BLIMP)
    h = hover_trim(model, 1.0)
    x, f = h.x.copy(), h.u.copy()
    ctrl.reset(f)
    forces, paths = [], []
    for k in range(steps):
        res = ctrl.step(estimate_from_state(x, k * 100_000_000, WIND), reference(0.1 * k), 0.1)
        assert res.ok, res.status
        forces.append([float(v) for v in res.force_body_n])
        assert res.predicted_ned_m is not None
        paths.append([float(v) for v in res.predicted_ned_m[9::10].ravel()])
        tr = model.simulate(x, np.tile(res.force_body_n, (10, 1)), 0.01, motor_force0_n=f,
                            wind_ned_m_s=np.tile(WIND, (10, 1)))
        x, f = tr.x[-1], tr.force_body_n[-1]
    return {"force": forces, "path": paths}


def golden_flights() -> dict[str, Any]:
    """Every (controller, disturbance model, flight) of the golden file."""
    out: dict[str, Any] = {}
    for cls in (LinearMpc, TimeVaryingMpc):
        for dist, cfg in CONFIGS.items():
            ctrl = cls(cfg)
            for name, ref in FLIGHTS.items():
                out[f"{cls.name}/{dist}/{name}"] = fly(ctrl, ref)
    return out


@pytest.fixture(scope="module")
def flights() -> dict[str, Any]:
    return golden_flights()


def test_step_results_equal_the_recorded_numpy_step(flights: dict[str, Any]) -> None:
    golden = json.loads(GOLDEN.read_text())
    assert set(flights) == set(golden)
    for key, rec in golden.items():
        f = np.array(flights[key]["force"])
        p = np.array(flights[key]["path"])
        assert np.max(np.abs(f - np.array(rec["force"]))) < 1e-6, key
        assert np.max(np.abs(p - np.array(rec["path"]))) < 1e-5, key


# ----------------------------------------------------------------------------------------------
# The second QP solver


def _recorded_qps(cfg: MpcConfig, time_varying: bool) -> tuple[LinearMpc, list[dict[str, Any]]]:
    """The QPs one short flight per reference kind solves (vectors, and the TV-MPC's matrices)."""
    from studies.bench_controllers import QpRecorder

    ctrl = (TimeVaryingMpc if time_varying else LinearMpc)(cfg)
    rec = QpRecorder(ctrl, matrices=time_varying)
    orig = ctrl.step

    def step(*a: Any) -> Any:
        res = orig(*a)
        rec(res)
        return res

    ctrl.step = step  # type: ignore[method-assign, assignment]
    for ref in FLIGHTS.values():
        fly(ctrl, ref, steps=8)
    return ctrl, rec.qps


@needs_daqp
@pytest.mark.parametrize("time_varying", [False, True])
def test_daqp_and_osqp_give_the_same_solution_on_the_condensed_qps(time_varying: bool) -> None:
    from studies.bench_controllers import compare_solvers

    ctrl, qps = _recorded_qps(SMALL, time_varying)
    assert len(qps) == 24
    r = compare_solvers(qps, ctrl.config)
    assert r["designs"] >= 2
    assert r["solvers"]["osqp"]["not_ok"] == 0 and r["solvers"]["daqp"]["not_ok"] == 0
    agree = r["solvers"]["daqp"]["vs_osqp"]
    assert agree["max_abs_x_difference"] < 1e-5
    assert agree["max_relative_objective_difference"] < 1e-7


@needs_daqp
def test_daqp_solution_satisfies_the_constraints_when_they_are_active() -> None:
    """A QP whose force bounds bind: DAQP's solution is feasible and matches a tight OSQP's."""
    from controllers.mpc.qp import make_solver

    ctrl = LinearMpc(SMALL)
    d = ctrl._design(0, "speed")
    lay = d.layout
    # a large initial error pushes the first moves into the force bounds
    eps = np.zeros(d.F_e.shape[1])
    eps[0] = -3.0
    eps[7] = 2.0
    q, lo, up = d.qp_vectors(eps, np.zeros(d.ny), np.zeros(3), np.zeros(12), np.zeros(d.ny))
    sols = {}
    for name in ("osqp", "daqp"):
        s = make_solver(name, ctrl.config, d.P_dense, d.A_dense, lay)
        s.update_vectors(q.copy(), lo.copy(), up.copy())
        sols[name] = s.solve()
        assert sols[name].ok, sols[name].status
    x = sols["daqp"].x
    Ax = d.A_dense @ x
    assert np.all(Ax >= lo - 1e-6) and np.all(Ax <= up + 1e-6)
    assert np.any(np.isclose(Ax[lay.u_rows], up[lay.u_rows], atol=1e-6) |
                  np.isclose(Ax[lay.u_rows], lo[lay.u_rows], atol=1e-6)), "no force bound active"
    assert np.max(np.abs(x - sols["osqp"].x)) < 1e-5


@needs_daqp
@pytest.mark.parametrize("time_varying", [False, True])
def test_mpc_flying_daqp_matches_osqp(time_varying: bool) -> None:
    cls = TimeVaryingMpc if time_varying else LinearMpc
    a = fly(cls(SMALL), FLIGHTS["moving_position"])
    b = fly(cls(replace(SMALL, solver="daqp")), FLIGHTS["moving_position"])
    assert np.max(np.abs(np.array(a["force"]) - np.array(b["force"]))) < 1e-5


def test_solver_field_is_validated() -> None:
    from blimp.config import ConfigError
    from controllers.registry import controller_config

    with pytest.raises(ConfigError, match="solver must be one of"):
        controller_config("mpc", settings={"solver": "qpoases"})
    with pytest.raises(ConfigError, match="iter_limit"):
        controller_config("mpc", settings={"solver": "daqp", "daqp": {"iter_limit": 0}})
    if not HAS_DAQP:
        with pytest.raises(ConfigError, match="needs the daqp package"):
            controller_config("mpc", settings={"solver": "daqp"})
    else:
        assert controller_config("mpc", settings={"solver": "daqp"}).solver == "daqp"
    assert math.isfinite(MpcConfig().daqp.primal_tol)
