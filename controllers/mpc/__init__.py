"""Linear MPC on OSQP (scheduled over operating points) and time-varying MPC, one interface.

Modules: :mod:`~controllers.mpc.config` (the design and its presets), :mod:`~controllers.mpc.design`
(pure linear algebra: operating points, disturbance models, Kalman filter, LQR, targets),
:mod:`~controllers.mpc.kernels` (compiled ZOH, condensing, least squares),
:mod:`~controllers.mpc.qp` (the condensed QP of one design, set up once),
:mod:`~controllers.mpc.observer` (the offset-free disturbance observer),
:mod:`~controllers.mpc.heading` (the heading frame and the heading choice),
:mod:`~controllers.mpc.linear` (:class:`LinearMpc`) and :mod:`~controllers.mpc.time_varying`
(:class:`TimeVaryingMpc`).

Thesis chapter 2.2 / 3.1: sample time 0.1 s, prediction horizon 80, control horizon 10, hard input
bounds ±5 N on the *total* force (trim + deviation), softened output bounds (OV max 5) with a slack
penalty (ECR 1e5), weights on the outputs and the input moves. Where this differs from the thesis:

* The model is the full 12-state linearisation of the shared nonlinear model (``blimp.linearize``)
  at trim points, not a 3-state reduction; the state comes from the ground station's estimate.
* Offset-free: the model is augmented with a constant input disturbance ``d`` estimated by a
  steady-state Kalman filter on the augmented model (thesis eq. (27)); the steady-state target is
  recomputed from ``d`` every step. Detectability of the augmented model is checked at construction.
* Buoyancy: the net weight is estimated while the hull is at rest and the model rebuilt with it when
  it is off by more than a tolerance (the linear model's roll/lateral coupling scales with it).
* Operating points: trims holding station nose-into a head wind (the same linear dynamics as forward
  flight at that air speed), switched on the estimated air speed with hysteresis, bumplessly (the
  applied force carries over, the disturbance estimate is re-expressed so the one-step prediction
  does not jump). Low-speed points of the speed mode are also built at several headings (lateral
  moves at hover yaw the hull, and the hover model is valid near its heading).
* The QP is condensed to the ``M × 3`` move variables plus one slack, set up once per design; each
  step only ``update(q=, l=, u=)``, warm-started.
* ``prediction="prestabilized"`` (default) predicts with the LQR law of the same cost after the free
  moves (closed-loop paradigm): the hull is open-loop unstable in yaw in forward flight, and a long
  prediction with the input held (``"open_loop"``, the thesis's form) is badly conditioned.
  Unconstrained, the prestabilised MPC equals the LQR. At hover the tail's force moves and yaws the
  hull in a fixed ratio: that conserved combination is kept out of the LQR and the target is kept on
  its reachable level set.
* The horizontal and vertical errors handed to the MPC are capped: far targets are approached
  through a moving intermediate target instead of saturating for long stretches.

Reference modes (``blimp.wire.Reference``):

* ``speed``: outputs ``[u, east, altitude]`` (the thesis's ``[u, py, pz]``), world frame, flying north.
* ``position``: outputs ``[north, east, altitude, yaw]`` in a *heading frame* (origin at the target,
  x along the current heading); with ``yaw_rad`` NaN the controller picks the heading
  (:mod:`controllers.mpc.heading`).

Weights follow MATLAB's convention: the cost is ``Σ (w_y (y − r))² + (w_Δu Δu)²``.
"""

from blimp.params import THESIS_BLIMP, AirshipParams
from controllers.mpc.config import HeadingConfig, MpcConfig, OsqpSettings
from controllers.mpc.design import DesignError
from controllers.mpc.linear import LinearMpc
from controllers.mpc.qp import Design, QpLayout, build_layout
from controllers.mpc.time_varying import TimeVaryingMpc


def mpc_from_config(config: MpcConfig | None = None, params: AirshipParams = THESIS_BLIMP,
                    time_varying: bool = False) -> LinearMpc:
    """Build the linear (or time-varying) MPC; raises :class:`DesignError` for a design that cannot work."""
    cls = TimeVaryingMpc if time_varying else LinearMpc
    return cls(config, params)


__all__ = [
    "Design",
    "DesignError",
    "HeadingConfig",
    "LinearMpc",
    "MpcConfig",
    "OsqpSettings",
    "QpLayout",
    "TimeVaryingMpc",
    "build_layout",
    "mpc_from_config",
]
