"""Linear MPC on OSQP (scheduled over operating points) and time-varying MPC, one interface.

Thesis chapter 2.2 / 3.1: sample time 0.1 s, prediction horizon 80, control horizon 10, hard input
bounds ±5 N on the *total* force (trim + deviation), softened output bounds (OV max 5) with a slack
penalty (ECR 1e5), weights on the outputs and the input moves. Where this differs from the thesis, it
is for a measured reason:

* The model is the full 12-state linearisation of the shared nonlinear model (``blimp.linearize``)
  at trim points, not a 3-state reduction; the state comes from the ground station's estimate.
* Offset-free: the model is augmented with a constant input disturbance ``d`` estimated by a
  steady-state Kalman filter on the augmented model (thesis eq. (27)); the steady-state target is
  recomputed from ``d`` every step. Detectability of the augmented model is checked at construction.
* Buoyancy: the net weight (1.85 N of a 40 N balance) is estimated while the hull is at rest and the
  model rebuilt with it when it is off by more than 0.4 N (a 10 % mass error triples it, flips the
  roll/lateral coupling of the linear model and destabilises forward flight).
* Operating points: trims holding station nose-into a head wind of 0..8 m/s (the same linear
  dynamics as forward flight at that air speed), switched on the estimated air speed with
  hysteresis, bumplessly (the applied force carries over, the disturbance estimate is re-expressed so
  the one-step prediction does not jump). Low-speed points of the speed mode are also built every
  30° of heading (lateral moves at hover yaw the hull, and the hover model is valid near its heading).
* The QP is condensed to the ``10 × 3`` move variables plus one slack, set up once per design; each
  step only ``update(q=, l=, u=)``, warm-started.
* ``prediction="prestabilized"`` (default) predicts with the LQR law of the same cost after the free
  moves (closed-loop paradigm): the hull is open-loop unstable in yaw in forward flight, and an 80-step
  prediction with the input held (``"open_loop"``, the thesis's form) has a Hessian condition number
  of 8e10-8e11 at 6 m/s (1e18 with the thesis's literal weights). Unconstrained, the prestabilised
  MPC equals the LQR. At hover the tail's force moves and yaws the hull in a fixed ratio: that
  conserved combination is kept out of the LQR and the target is kept on its reachable level set.
* The horizontal (and vertical) error handed to the MPC is capped at 0.5 m (1 m): far targets are
  approached through a moving intermediate target instead of saturating for long stretches.

Reference modes (``blimp.wire.Reference``):

* ``speed``: outputs ``[u, east, altitude]`` (the thesis's ``[u, py, pz]``), world frame, flying north.
* ``position``: outputs ``[north, east, altitude, yaw]`` in a *heading frame* (origin at the target,
  x along the current heading). The dynamics do not depend on position or heading, so the model
  trimmed at yaw 0 is exact in that frame. With ``yaw_rad`` NaN the controller picks the heading:
  nose into the (estimated) wind, else toward the target when far, else into the estimated
  disturbance force, else hold (then the heading is not weighted in the target).

Weights follow MATLAB's convention: the cost is ``Σ (w_y (y − r))² + (w_Δu Δu)²``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import NDArray

from blimp.config import require
from blimp.frames import FloatArray, R_world_body, wrap_pi
from blimp.linearize import linearize, output_matrix
from blimp.model import N_INPUTS, N_STATES, AirshipModel
from blimp.params import THESIS_BLIMP, AirshipParams
from blimp.wire import Reference, StateEstimate
from controllers.mpc import kernels
from controllers.base import ControlResult, check_inputs, invalid, model_state, wind_of
from controllers.mpc.design import (
    DISTURBANCE_MODELS,
    POSITION_IDX,
    POSITION_OUTPUTS,
    SPEED_OUTPUTS,
    YAW_IDX,
    DesignError,
    Observer,
    OperatingPoint,
    check_detectability,
    conserved_directions,
    delta_u_system,
    disturbance_matrices,
    kalman_observer,
    lqr_projected,
    operating_point,
    rotated_operating_point,
    rotation_z,
    schedule_variable,
    target_operator,
)

INF = math.inf
IntArray = NDArray[np.intp]
MODES = ("speed", "position")
_OK_STATUSES = ("solved", "solved inaccurate")
MOVING_REFERENCE_MIN_M_S = 0.3
"""Position mode: a reference moving at least this fast horizontally is flown nose along its air
velocity, with the moving-reference schedule hysteresis, m/s."""


@dataclass(frozen=True)
class OsqpSettings:
    """OSQP settings used by the MPC (see osqp.org/docs/interfaces/solver_settings.html)."""

    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 200
    polish: bool = False
    adaptive_rho: bool = True
    check_termination: int = 5
    rho: float = 0.1

    def validate(self) -> None:
        require(self.eps_abs > 0 and self.eps_rel > 0, "osqp eps_abs and eps_rel must be > 0")
        require(self.max_iter >= 1, f"osqp max_iter must be >= 1, got {self.max_iter}")
        require(self.check_termination >= 1, "osqp check_termination must be >= 1")
        require(self.rho > 0, f"osqp rho must be > 0, got {self.rho}")


@dataclass(frozen=True)
class HeadingConfig:
    """How the position mode picks the heading when the reference leaves ``yaw_rad`` NaN."""

    into_wind_min_m_s: float = 1.0
    """Wind estimate above which the nose is turned into the wind, m/s."""
    into_disturbance_min_n: float = 0.3
    """Without a wind estimate: horizontal disturbance force above which the nose turns against it, N."""
    toward_target_min_m: float = 3.0
    """Farther than this from the target (and in weaker wind) the nose points at the target, m."""
    max_heading_error_rad: float = 0.5
    """The yaw reference handed to the MPC is at most this far from the current heading, rad."""
    turn_first_rad: float = math.pi
    """Farther than this from the chosen heading (into the wind or the disturbance), the position mode
    switches to its turning design (``MpcConfig.turn_output_weights``) and the heading has priority in
    the steady-state target, rad. ``pi``: off (the thesis preset). ``MpcConfig.finned()`` turns first
    beyond 1 rad (with ``max_heading_error_rad`` pi and ``into_wind_min_m_s`` 0.5): a wind rising from
    the side or behind then costs a bounded excursion instead of the blimp (docs/controllers.md)."""

    def validate(self) -> None:
        require(self.into_wind_min_m_s >= 0, "heading into_wind_min_m_s must be >= 0")
        require(self.into_disturbance_min_n >= 0, "heading into_disturbance_min_n must be >= 0")
        require(self.toward_target_min_m > 0, "heading toward_target_min_m must be > 0")
        require(0 < self.max_heading_error_rad <= math.pi, "heading max_heading_error_rad must be in (0, pi]")
        require(0 < self.turn_first_rad <= math.pi, "heading turn_first_rad must be in (0, pi]")


@dataclass(frozen=True)
class MpcConfig:
    """Linear / time-varying MPC design. Defaults are the thesis preset (``MpcConfig.thesis()``)."""

    sample_time_s: float = 0.1
    """Controller period, s (thesis: 0.1)."""
    prediction_horizon: int = 80
    """Prediction horizon N, steps (thesis: 80)."""
    control_horizon: int = 10
    """Control horizon M: free moves (thesis: 10)."""
    force_limit_n: tuple[float, float, float] = (5.0, 5.0, 5.0)
    """Hard bound on the total force per body axis (trim + deviation), ±N (thesis: ±5)."""
    move_limit_n: float = INF
    """Hard bound on each move |Δu| within the control horizon, N per step (inf: none)."""
    speed_output_weights: tuple[float, float, float] = (3.0, 1.0, 1.0)
    """Weights on ``[u (per m/s), east (per m), altitude (per m)]`` in speed mode."""
    position_output_weights: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 0.5)
    """Weights on ``[north, east, altitude (per m), yaw (per rad)]`` in position mode."""
    move_weights: tuple[float, float, float] = (3.0, 3.0, 3.0)
    """Weights on the input moves Δu ``[fx, fy, fz]``, per N. (0.6 settles a 2 m y step in 11 s but
    lets a lateral correction during the acceleration to 1 m/s couple into pitch and diverge.)"""
    state_weights: tuple[float, ...] = (0.0, 0.0, 0.0, 0.3, 0.3, 0.3, 0.0, 0.0, 0.0, 0.1, 0.1, 0.1)
    """Small weights on the deviation of each of the 12 states from its target (damp the pendulum
    and yaw modes that the outputs do not see)."""
    turn_output_weights: tuple[float, float, float, float] = (0.05, 0.05, 1.0, 3.0)
    """Position mode while turning to a heading farther than ``heading.turn_first_rad`` (e.g. into a
    rising wind): the heading first, the position nearly let go (a design of its own)."""
    input_weight: float = 0.0
    """Weight on the input's deviation from its steady-state target (thesis MV weight: 0)."""
    speed_output_max: tuple[float, float, float] = (5.0, 5.0, 5.0)
    """Soft upper bounds on ``[u, east, altitude]`` in speed mode (thesis: OV max 5)."""
    speed_output_min: tuple[float, float, float] = (-INF, -INF, -INF)
    """Soft lower bounds on ``[u, east, altitude]`` in speed mode."""
    position_altitude_bounds_m: tuple[float, float] = (-INF, INF)
    """Soft bounds on the altitude in position mode, m."""
    output_constraint_stride: int = 4
    """Soft output bounds are imposed at every this-many prediction steps (1: all N)."""
    slack_weight: float = 1e5
    """Quadratic penalty on the slack of the soft bounds (thesis ECR weight 1e5)."""
    slack_weight_linear: float = 1e3
    """Linear penalty on the slack (exact penalty: a small violation is never cheaper)."""
    prediction: str = "prestabilized"
    """``prestabilized`` (LQR law after the free moves) or ``open_loop`` (thesis: input held)."""
    terminal_cost: bool = True
    """Add the LQR cost-to-go at the end of the horizon (prestabilized only)."""
    operating_airspeeds_m_s: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0)
    """Head-wind air speeds of the scheduled operating points, m/s (trims at yaw 0; none in the
    2.4-2.8 m/s band where the model has no trim within ±5 N)."""
    schedule_hysteresis_m_s: float = 0.1
    """A switch to another operating point needs this much more closeness, m/s."""
    moving_reference_hysteresis_m_s: float = 0.4
    """Position mode with a moving reference (``Reference.velocity_ned_m_s``): the switching
    hysteresis, m/s. Measured on the 1 m/s line: with 0.1 the points of 0.5, 1 and 1.5 m/s chatter
    around the line speed and the pitch mode diverges (RMS 22 m); with 0.4, RMS 0.29 m (seed 1; seeds
    2 and 4 0.22 and 0.26 m, seed 3 still diverges after the start: the linear MPC is marginal there)."""
    speed_yaw_schedule_deg: float = 30.0
    """Speed mode (world frame): low-speed operating points are also built at headings this far apart
    (0: none). Lateral moves at hover yaw the hull far from the trim heading (the tail's force yaws it),
    and the hover linearisation is only valid near its own heading."""
    speed_yaw_schedule_max_airspeed_m_s: float = 0.5
    """Heading-scheduled points are built for operating points up to this air speed, m/s."""
    tv_riccati_iterations: int = 0
    """Time-varying MPC: Riccati iterations per step for the prestabilising gain of the current
    linearisation (warm-started; 0: the scheduled point's gain, which measured more robust near the
    2.8 m/s trim fold)."""
    tv_riccati_discount: float = 0.999
    """Discount of those iterations (keeps the cost of the modes no force can move bounded)."""
    horizontal_error_max_m: float = 0.5
    """The horizontal position error handed to the MPC is capped at this (the target is approached
    through a moving intermediate target), m. Large steps otherwise drive the linear model far from
    its operating point and saturate the propellers for long stretches."""
    vertical_error_max_m: float = 1.0
    """Same for the altitude error, m."""
    adapt_net_weight: bool = True
    """Estimate the net weight (weight minus buoyancy: 1.85 N of a 40 N balance, so a few percent of
    mass or helium changes it by tens of percent) from the disturbance estimate and rebuild the model
    with it. The linear model's roll/pitch coupling scales with the net weight, and a wrong one
    destabilises forward flight."""
    net_weight_tolerance_n: float = 0.4
    """Rebuild the model when the filtered net-weight error exceeds this, N."""
    net_weight_filter_s: float = 1.5
    """Time constant of the net-weight error filter, s; the hull must be at rest in the air mass (air
    speed below 0.3 m/s, rates below 0.03 rad/s, force changing less than 0.05 N per step, not
    saturated) for twice this long."""
    net_weight_max_n: float = 10.0
    """Largest net weight (either sign) the adaptation accepts, N."""
    yaw_schedule_hysteresis_deg: float = 2.0
    """A switch to another heading point needs this much more closeness, degrees."""
    trim_altitude_m: float = 1.0
    """Altitude of the trims, m (the dynamics do not depend on it)."""
    modes: tuple[str, ...] = MODES
    """Reference modes to build designs for."""
    disturbance_model: str = "input"
    """Offset-free disturbance model: ``input`` (3), ``generalized`` (9) or ``output`` (refused: not
    detectable with integrating outputs)."""
    kf_state_noise: tuple[float, ...] = (1e-4,) * 6 + (1e-6,) * 6
    """Kalman filter process noise variance per state (per step)."""
    kf_disturbance_noise: float = 1e-4
    """Kalman filter process noise variance of each disturbance (per step)."""
    kf_measurement_noise: tuple[float, ...] = (1e-4,) * 6 + (1e-4,) * 3 + (1e-5,) * 3
    """Kalman filter measurement noise variance per state."""
    heading: HeadingConfig = field(default_factory=HeadingConfig)
    osqp: OsqpSettings = field(default_factory=OsqpSettings)

    @staticmethod
    def thesis() -> MpcConfig:
        """The thesis's design (Ts 0.1 s, N 80, M 10, ±5 N hard, soft OV max 5, ECR 1e5)."""
        return MpcConfig()

    @staticmethod
    def finned() -> MpcConfig:
        """The design for the finned airframe (``blimp.params.FINNED_BLIMP``; ``for_airframe`` picks it).

        With the thesis weights the finned hull's roll mode is nearly undamped in the loop: at the
        1.5-2 m/s operating points the lateral force rocks it ±30° and a 3 m offset or a VICON-noisy
        hold diverges. Roll (and pitch) angle and rate weights of 10 and 1 damp it, and an along-axis
        position weight of 3 holds a 6 m/s head wind: RMS 0.22 m (VICON estimate; 1.20 m with the
        thesis weights), 0.20-0.21 m from every direction when the nose starts into the wind (with the
        1 m error cap below; 0.22-0.23 with 0.5). No 8 m/s operating point: the fins' drag makes that
        trim 6.4 N, past the ±5 N bounds (the design review fails such a point).

        A wind rising from the side or behind while the nose points elsewhere: the into-wind heading
        from 0.5 m/s of estimated wind, the whole heading error handed to the MPC, and its turning
        design beyond 1 rad (the position nearly let go until the nose is round). With the thesis
        heading settings (1 m/s, 0.5 rad, no turn) such a wind from 135° or 225° rising to 6 m/s in
        20 s blew the hull 450 m away; now every direction stays within 25 m and comes back
        (``station_wind``), within 10.4 m when the wind rises over 60 s (``station_wind_rising``, RMS
        0.6-2.5 m).

        The error handed to the MPC capped at 1 m, not 0.5: back from a 3 m offset in a 6 m/s wind in
        RMS 0.55-1.18 m instead of 0.61-1.58, the 2 m y step settled in 16 s instead of 51 s (1.4 %
        overshoot), the 3-D targets 1.25 / 2.09 m RMS instead of 1.52 / 2.45 (a 3 m cap diverged).
        """
        return MpcConfig(position_output_weights=(3.0, 1.0, 1.0, 0.5),
                         operating_airspeeds_m_s=(0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0),
                         state_weights=(0.0, 0.0, 0.0, 10.0, 1.0, 0.3, 0.0, 0.0, 0.0, 10.0, 1.0, 0.1),
                         heading=HeadingConfig(into_wind_min_m_s=0.5, max_heading_error_rad=math.pi,
                                               turn_first_rad=1.0),
                         horizontal_error_max_m=1.0)

    @staticmethod
    def for_airframe(params: AirshipParams) -> MpcConfig:
        """The default design for an airframe: :meth:`finned` when it has fins, else :meth:`thesis`."""
        return MpcConfig.finned() if params.fin_area_m2 > 0.0 else MpcConfig.thesis()

    @staticmethod
    def thesis_matlab_weights() -> MpcConfig:
        """The thesis's literal MATLAB weights (OV 41.26·4.953, MVRate 0.00242/4.953): nearly free
        moves, a Hessian near singular; kept for comparison and for the design review."""
        beta = 4.953
        w = 41.26442895 * beta
        r = 0.00242339473838763 / beta
        return MpcConfig(speed_output_weights=(w, w, w), position_output_weights=(w, w, w, w),
                         move_weights=(r, r, r), state_weights=(0.0,) * 12, prediction="open_loop",
                         terminal_cost=False)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad field."""
        require(0.0 < self.sample_time_s <= 2.0, f"sample_time_s must be in (0, 2], got {self.sample_time_s}")
        require(1 <= self.control_horizon <= self.prediction_horizon,
                f"need 1 <= control_horizon <= prediction_horizon, got {self.control_horizon}, "
                f"{self.prediction_horizon}")
        require(self.prediction_horizon <= 1000, f"prediction_horizon must be <= 1000, got {self.prediction_horizon}")
        require(all(f > 0 and math.isfinite(f) for f in self.force_limit_n),
                f"force_limit_n must be finite and > 0, got {self.force_limit_n}")
        require(self.move_limit_n > 0, f"move_limit_n must be > 0, got {self.move_limit_n}")
        for name in ("speed_output_weights", "position_output_weights", "turn_output_weights", "move_weights",
                     "state_weights"):
            vals = getattr(self, name)
            require(all(math.isfinite(v) and v >= 0 for v in vals), f"{name} must be finite and >= 0, got {vals}")
        require(len(self.state_weights) == N_STATES, f"state_weights needs {N_STATES} values")
        require(all(v > 0 for v in self.move_weights), f"move_weights must be > 0, got {self.move_weights}")
        require(math.isfinite(self.input_weight) and self.input_weight >= 0, "input_weight must be finite and >= 0")
        for lo, hi, what in ((self.speed_output_min, self.speed_output_max, "speed_output_min/max"),
                             ((self.position_altitude_bounds_m[0],), (self.position_altitude_bounds_m[1],),
                              "position_altitude_bounds_m")):
            require(all(not math.isnan(v) for v in (*lo, *hi)), f"{what} must not be NaN")
            require(all(a < b for a, b in zip(lo, hi, strict=True)), f"{what}: min must be < max, got {lo}, {hi}")
        require(self.output_constraint_stride >= 1, "output_constraint_stride must be >= 1")
        require(self.slack_weight > 0 and self.slack_weight_linear >= 0, "slack weights must be > 0 (quadratic), >= 0")
        require(self.prediction in ("prestabilized", "open_loop"),
                f"prediction must be 'prestabilized' or 'open_loop', got {self.prediction!r}")
        require(len(self.operating_airspeeds_m_s) >= 1, "need at least one operating point")
        require(all(0.0 <= v <= 10.0 for v in self.operating_airspeeds_m_s),
                "operating_airspeeds_m_s must be in [0, 10] m/s")
        require(list(self.operating_airspeeds_m_s) == sorted(set(self.operating_airspeeds_m_s)),
                "operating_airspeeds_m_s must be strictly increasing")
        require(self.schedule_hysteresis_m_s >= 0, "schedule_hysteresis_m_s must be >= 0")
        require(self.moving_reference_hysteresis_m_s >= 0, "moving_reference_hysteresis_m_s must be >= 0")
        require(self.speed_yaw_schedule_deg == 0 or 5.0 <= self.speed_yaw_schedule_deg <= 180.0,
                f"speed_yaw_schedule_deg must be 0 or in [5, 180], got {self.speed_yaw_schedule_deg}")
        require(self.yaw_schedule_hysteresis_deg >= 0, "yaw_schedule_hysteresis_deg must be >= 0")
        require(self.horizontal_error_max_m > 0 and self.vertical_error_max_m > 0,
                "horizontal_error_max_m and vertical_error_max_m must be > 0")
        require(self.tv_riccati_iterations >= 0, "tv_riccati_iterations must be >= 0")
        require(0.9 <= self.tv_riccati_discount <= 1.0, "tv_riccati_discount must be in [0.9, 1]")
        require(self.net_weight_tolerance_n > 0, "net_weight_tolerance_n must be > 0")
        require(self.net_weight_filter_s > 0, "net_weight_filter_s must be > 0")
        require(self.net_weight_max_n > 0, "net_weight_max_n must be > 0")
        require(len(self.modes) >= 1 and all(m in MODES for m in self.modes), f"modes must be a subset of {MODES}")
        require(self.disturbance_model in DISTURBANCE_MODELS,
                f"disturbance_model must be one of {DISTURBANCE_MODELS}, got {self.disturbance_model!r}")
        require(len(self.kf_state_noise) == N_STATES and all(v > 0 for v in self.kf_state_noise),
                f"kf_state_noise needs {N_STATES} values > 0")
        require(len(self.kf_measurement_noise) == N_STATES and all(v > 0 for v in self.kf_measurement_noise),
                f"kf_measurement_noise needs {N_STATES} values > 0")
        require(self.kf_disturbance_noise > 0, "kf_disturbance_noise must be > 0")
        self.heading.validate()
        self.osqp.validate()


# ----------------------------------------------------------------------------------------------
# One design: an operating point × a reference mode, with its condensed QP and OSQP instance


@dataclass
class QpLayout:
    """Row layout of the condensed QP ``min ½ zᵀPz + qᵀz, l ≤ A z ≤ u`` with ``z = [c; slack]``.

    Rows: hard bounds on the total force for the ``M`` free moves (``3M``), optional move limits
    (``3M``), soft output bounds at every ``output_constraint_stride``-th stage (one row per finite
    bound, sharing one slack), and ``slack ≥ 0``. The sparsity pattern is structural (every entry a
    row may depend on), so the time-varying MPC can update values in place.
    """

    nc: int
    n_slack: int
    u_rows: IntArray
    u_axis: IntArray
    du_rows: IntArray
    y_rows: IntArray
    y_stage: IntArray
    y_out: IntArray
    y_sign: FloatArray
    l_const: FloatArray
    u_const: FloatArray
    P_mask: tuple[IntArray, IntArray]
    A_mask: tuple[IntArray, IntArray]
    n_rows: int

    @property
    def n_vars(self) -> int:
        return self.nc + self.n_slack


def build_layout(cfg: MpcConfig, ny: int, ylo: FloatArray, yhi: FloatArray) -> QpLayout:
    """Row layout and sparsity patterns for one reference mode."""
    M, m = cfg.control_horizon, N_INPUTS
    nc = M * m
    lim = np.asarray(cfg.force_limit_n, dtype=float)
    r = 0
    u_rows = np.arange(r, r + M * m)
    u_axis = np.tile(np.arange(m), M)
    r += M * m
    lo = list(np.tile(-lim, M))
    hi = list(np.tile(lim, M))
    du_rows = np.zeros(0, dtype=int)
    if math.isfinite(cfg.move_limit_n):
        du_rows = np.arange(r, r + M * m)
        r += M * m
        lo += [-cfg.move_limit_n] * (M * m)
        hi += [cfg.move_limit_n] * (M * m)
    ys, yo, sg = [], [], []
    for k in range(cfg.output_constraint_stride, cfg.prediction_horizon + 1, cfg.output_constraint_stride):
        for i in range(ny):
            if math.isfinite(yhi[i]):
                ys.append(k)
                yo.append(i)
                sg.append(-1.0)
                lo.append(-INF)
                hi.append(float(yhi[i]))
            if math.isfinite(ylo[i]):
                ys.append(k)
                yo.append(i)
                sg.append(1.0)
                lo.append(float(ylo[i]))
                hi.append(INF)
    y_rows = np.arange(r, r + len(ys))
    r += len(ys)
    n_slack = 1 if ys else 0
    if n_slack:
        lo.append(0.0)
        hi.append(INF)
    n_rows = r + n_slack
    nz = nc + n_slack
    P_pat = np.zeros((nz, nz), dtype=bool)
    P_pat[:nc, :nc] = np.triu(np.ones((nc, nc), dtype=bool))
    if n_slack:
        P_pat[nc, nc] = True
    A_pat = np.zeros((n_rows, nz), dtype=bool)
    for idx, row in enumerate(u_rows):
        A_pat[row, : (idx // m + 1) * m] = True
    for idx, row in enumerate(du_rows):
        A_pat[row, : (idx // m + 1) * m] = True
    A_pat[y_rows, :nc] = True
    if n_slack:
        A_pat[y_rows, nc] = True
        A_pat[n_rows - 1, nc] = True
    return QpLayout(nc, n_slack, u_rows, u_axis, du_rows, y_rows, np.asarray(ys, dtype=int), np.asarray(yo, dtype=int),
                    np.asarray(sg), np.asarray(lo), np.asarray(hi), _mask_index(P_pat), _mask_index(A_pat), n_rows)


def _mask_index(pattern: NDArray[np.bool_]) -> tuple[IntArray, IntArray]:
    """(rows, cols) of a boolean pattern in CSC (column-major) order."""
    cols, rows = np.nonzero(pattern.T)
    return rows, cols


def _csc(dense: FloatArray, mask: tuple[IntArray, IntArray]) -> sp.csc_matrix:
    rows, cols = mask
    indptr = np.zeros(dense.shape[1] + 1, dtype=np.int64)
    np.add.at(indptr, cols + 1, 1)
    return sp.csc_matrix((dense[rows, cols], rows.astype(np.int64), np.cumsum(indptr)), shape=dense.shape)


class Design:
    """Everything fixed for one operating point and one reference mode (its own OSQP instance)."""

    def __init__(self, cfg: MpcConfig, op: OperatingPoint, mode: str, Bdist: FloatArray) -> None:
        self.cfg = cfg
        self.op = op
        self.mode = mode
        self.outputs = SPEED_OUTPUTS if mode == "speed" else POSITION_OUTPUTS
        self.C = output_matrix(self.outputs)
        self.ny = len(self.outputs)
        self.free: tuple[int, ...] = (6,) if mode == "speed" else ()
        weights = {"speed": cfg.speed_output_weights, "position": cfg.position_output_weights,
                   "turn": cfg.turn_output_weights}[mode]
        self.w_y = np.asarray(weights, dtype=float)
        self.Q_y = np.diag(self.w_y**2)
        self.R = np.diag(np.asarray(cfg.move_weights, dtype=float) ** 2)
        self.Bdist = Bdist
        n, m = N_STATES, N_INPUTS
        self.n_xi = n + m
        self.C_xi = np.hstack([self.C, np.zeros((self.ny, m))])
        self.Sel = np.vstack([self.C_xi, np.eye(self.n_xi)[list(POSITION_IDX)]])
        Q_xi = self.C_xi.T @ self.Q_y @ self.C_xi
        Q_xi[:n, :n] += np.diag(np.asarray(cfg.state_weights, dtype=float) ** 2)
        Q_xi[n:, n:] += cfg.input_weight**2 * np.eye(m)
        for i in self.free:
            Q_xi[i, :] = 0.0
            Q_xi[:, i] = 0.0
        self.Q_xi = Q_xi
        self.keep = [i for i in range(self.n_xi) if i not in self.free]
        self.Ad, self.Bd = op.disc.Ad, op.disc.Bd
        A_xi, B_xi = delta_u_system(self.Ad, self.Bd)
        keep = self.keep
        W = conserved_directions(A_xi[np.ix_(keep, keep)], B_xi[keep])
        self.W_keep = W
        self.W = np.zeros((self.n_xi, W.shape[1]))
        self.W[keep] = W
        self.K = np.zeros((m, self.n_xi))
        self.P_N = np.zeros((self.n_xi, self.n_xi))
        self.Q_N = np.zeros_like(Q_xi)
        if cfg.prediction == "prestabilized":
            Kr, Pr = lqr_projected(A_xi[np.ix_(keep, keep)], B_xi[keep], Q_xi[np.ix_(keep, keep)], self.R, W)
            self.K[:, keep] = Kr
            self.P_N[np.ix_(keep, keep)] = Pr
            if cfg.terminal_cost:
                self.Q_N = self.P_N - Q_xi
        w_t = self.w_y**2 + 1e-9
        self.T = target_operator(self.Ad, self.Bd, self.C, self.free, w_t.tolist(), W)
        if mode != "speed":  # no heading preference: the yaw is not weighted in the target
            w_t = w_t.copy()
            w_t[3] = 1e-9
        self.T_free_yaw = (target_operator(self.Ad, self.Bd, self.C, self.free, w_t.tolist(), W)
                           if mode != "speed" else self.T)
        # turning to a commanded heading at hover: the heading first, the conserved quantity let go
        # (the lateral offset it costs is recovered once the hull is in the airflow)
        w_turn = self.w_y**2 + 1e-9
        if mode != "speed":
            w_turn[3] = max(w_turn[3], 1e2 * float(np.max(w_turn[:3])))
        self.T_turn = self.T
        if mode != "speed":
            T_turn = target_operator(self.Ad, self.Bd, self.C, self.free, w_turn.tolist(), None)
            self.T_turn = np.hstack([T_turn, np.zeros((T_turn.shape[0], W.shape[1]))])
        ylo, yhi = self.output_bounds()
        self.layout = build_layout(cfg, self.ny, ylo, yhi)
        self.pieces = self.condense(A_xi, B_xi)
        self.base_pieces = self.pieces
        self.A_xi, self.B_xi = A_xi, B_xi
        self.Phi = A_xi - B_xi @ self.K
        self.P_dense = np.zeros((self.layout.n_vars, self.layout.n_vars))
        self.A_dense = np.zeros((self.layout.n_rows, self.layout.n_vars))
        self.E_rows = np.zeros((self.layout.n_rows, self.n_xi))
        self.fill()
        self.solver: Any = None
        self.last_solution: tuple[FloatArray, FloatArray] | None = None

    def output_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Soft output bounds of this mode (absolute units)."""
        if self.mode == "speed":
            cfg = self.cfg
            return np.asarray(cfg.speed_output_min, dtype=float), np.asarray(cfg.speed_output_max, dtype=float)
        lo = np.full(self.ny, -INF)
        hi = np.full(self.ny, INF)
        lo[2], hi[2] = self.cfg.position_altitude_bounds_m
        return lo, hi

    def condense(self, A_xi: FloatArray, B_xi: FloatArray, drift: FloatArray | None = None,
                 K: FloatArray | None = None, Q_N: FloatArray | None = None) -> dict[str, FloatArray]:
        """The condensed pieces for the model ``(A_ξ, B_ξ)`` with this design's gain and weights.

        With ``drift`` ``r`` the error dynamics are ``ε⁺ = Φ ε + B_ξ c + r`` (the target is not an
        equilibrium of this model): ``ε`` is augmented with a constant 1 and every ``ε``-matrix of the
        result gets one more column.
        """
        cfg = self.cfg
        K = self.K if K is None else K
        QN = self.Q_N if Q_N is None else Q_N
        Phi = A_xi - B_xi @ K
        Q, Sel = self.Q_xi, self.Sel
        if drift is not None:
            n = Phi.shape[0]
            Phi = np.block([[Phi, drift[:, None]], [np.zeros((1, n)), np.ones((1, 1))]])
            B_xi = np.vstack([B_xi, np.zeros((1, B_xi.shape[1]))])
            K = np.hstack([K, np.zeros((K.shape[0], 1))])
            Q = np.pad(Q, ((0, 1), (0, 1)))
            QN = np.pad(QN, ((0, 1), (0, 1)))
            Sel = np.hstack([Sel, np.zeros((Sel.shape[0], 1))])
        return kernels.condense(Phi, B_xi, K, Q, QN, self.R, Sel, cfg.prediction_horizon, cfg.control_horizon)

    def fill(self) -> None:
        """Write the QP matrices (dense buffers) and the row offset matrix from ``self.pieces``."""
        lay, pc = self.layout, self.pieces
        nc, m, M = lay.nc, N_INPUTS, self.cfg.control_horizon
        ne = pc["F_e"].shape[1]
        self.H = pc["H"]
        self.F_e = pc["F_e"]
        self.F_r = np.concatenate([pc["Gsum_sel"][j][: self.ny].T @ self.Q_y for j in range(M)])
        self.P_dense[:nc, :nc] = self.H
        if lay.n_slack:
            self.P_dense[nc, nc] = self.cfg.slack_weight
        A = self.A_dense
        if self.E_rows.shape[1] != ne:
            self.E_rows = np.zeros((lay.n_rows, ne))
        E = self.E_rows
        A[lay.u_rows, :nc] = pc["U_c"].reshape(M * m, nc)
        E[lay.u_rows] = pc["U_e"].reshape(M * m, ne)
        if lay.du_rows.size:
            A[lay.du_rows, :nc] = pc["Du_c"].reshape(M * m, nc)
            E[lay.du_rows] = pc["Du_e"].reshape(M * m, ne)
        if lay.y_rows.size:
            A[lay.y_rows, :nc] = pc["SelGam"][lay.y_stage, lay.y_out]
            A[lay.y_rows, nc] = lay.y_sign
            E[lay.y_rows] = pc["SelPow"][lay.y_stage, lay.y_out]
            A[-1, nc] = 1.0

    def setup_solver(self) -> None:
        lay, s = self.layout, self.cfg.osqp
        self.solver = osqp.OSQP()
        q = np.zeros(lay.n_vars)
        q[lay.nc:] = self.cfg.slack_weight_linear
        self.solver.setup(_csc(self.P_dense, lay.P_mask), q, _csc(self.A_dense, lay.A_mask), lay.l_const, lay.u_const,
                          eps_abs=s.eps_abs, eps_rel=s.eps_rel, max_iter=s.max_iter, polishing=s.polish,
                          adaptive_rho=s.adaptive_rho, check_termination=s.check_termination, rho=s.rho,
                          warm_starting=True, verbose=False)

    def update_solver_matrices(self) -> None:
        """Push new P and A values (same pattern) to OSQP (time-varying MPC)."""
        lay = self.layout
        self.solver.update(Px=self.P_dense[lay.P_mask], Ax=self.A_dense[lay.A_mask])

    def unconstrained_moves(self, eps0: FloatArray, rho: FloatArray) -> FloatArray:
        """The unconstrained optimum ``c* = −H⁻¹ (F_e ε0 + F_r ρ)`` (thesis eq. (39) in this parametrisation)."""
        return np.asarray(-np.linalg.solve(self.H, self.F_e @ eps0 + self.F_r @ rho))

    def nbytes(self) -> int:
        """Memory held by this design's arrays, bytes (the OSQP workspace is estimated from nnz)."""
        total = 0
        for v in self.__dict__.values():
            if isinstance(v, np.ndarray):
                total += v.nbytes
            elif isinstance(v, dict):
                total += sum(a.nbytes for a in v.values() if isinstance(a, np.ndarray))
        nnz = len(self.layout.P_mask[0]) + len(self.layout.A_mask[0])
        return total + 40 * nnz + 200 * (self.layout.n_vars + self.layout.n_rows)


# ----------------------------------------------------------------------------------------------
# The controllers


@dataclass
class _Frame:
    """The operating frame of one step: yaw ``psi`` and origin (world NED) of its axes."""

    psi: float
    origin: FloatArray
    R: FloatArray
    """Frame → world rotation."""


def _deviation(x: FloatArray, u: FloatArray, sm: _StepModel) -> FloatArray:
    """``[x − x_lin; u − u_lin]`` with the heading difference wrapped."""
    xi = np.concatenate([x - sm.x_lin, u - sm.u_lin])
    xi[YAW_IDX] = wrap_pi(float(xi[YAW_IDX]))
    return xi


def _to_frame(x_w: FloatArray, fr: _Frame) -> FloatArray:
    x = x_w.copy()
    x[6:9] = fr.R.T @ (x_w[6:9] - fr.origin)
    x[YAW_IDX] = wrap_pi(float(x_w[YAW_IDX]) - fr.psi)
    return x


def _from_frame(x_f: FloatArray, fr: _Frame) -> FloatArray:
    x = x_f.copy()
    x[6:9] = fr.origin + fr.R @ x_f[6:9]
    x[YAW_IDX] = wrap_pi(float(x_f[YAW_IDX]) + fr.psi)
    return x


@dataclass
class _Point:
    """An operating point with its observer and disturbance matrix (the Kalman filter's model)."""

    op: OperatingPoint
    obs: Observer
    Bdist: FloatArray
    version: int
    """Model version (incremented by each buoyancy update)."""


@dataclass
class _StepModel:
    """The prediction model of one step: linearisation point and discrete matrices (deviation form)."""

    x_lin: FloatArray
    u_lin: FloatArray
    Ad: FloatArray
    Bd: FloatArray
    e: FloatArray
    K: FloatArray
    """Prestabilising gain used in the prediction."""


class LinearMpc:
    """Scheduled linear MPC on OSQP (``name = "mpc"``). Pure: no clock, no I/O.

    ``step(estimate, reference, dt_s)`` follows :class:`controllers.base.Controller`;
    ``reset(force_body_n)`` makes the next output continue from that force (bumpless switching).
    """

    name = "mpc"
    _heading_points = True
    """Build the heading-scheduled points of the speed mode (the time-varying MPC linearises at the
    current heading itself and does not need them)."""

    def __init__(self, config: MpcConfig | None = None, params: AirshipParams = THESIS_BLIMP) -> None:
        cfg = MpcConfig.thesis() if config is None else config
        cfg.validate()
        self.config = cfg
        self.params = params
        self.dt_s = cfg.sample_time_s
        self.limit = np.asarray(cfg.force_limit_n, dtype=float)
        # operating-point specifications: (air-speed group, air speed, heading)
        self._specs: list[tuple[int, float, float]] = []
        for g, V in enumerate(cfg.operating_airspeeds_m_s):
            self._specs.append((g, float(V), 0.0))
            heading_points = self._heading_points and "speed" in cfg.modes and cfg.speed_yaw_schedule_deg > 0
            if heading_points and cfg.speed_yaw_schedule_max_airspeed_m_s >= V:
                n_yaw = max(1, round(360.0 / cfg.speed_yaw_schedule_deg))
                self._specs += [(g, float(V), wrap_pi(j * 2 * math.pi / n_yaw)) for j in range(1, n_yaw)]
        self._group = [g for g, _, _ in self._specs]
        self._group_base = [i for i, (_, _, yaw) in enumerate(self._specs) if yaw == 0.0]
        self._group_values = np.array([self._specs[i][1] for i in self._group_base])
        self._set_model(params)
        self.build_all()
        self.nd = self.Bdist[0].shape[1] if self.Bdist[0] is not None else 3
        self.reset()

    # -- the model and its designs (built at construction, rebuilt lazily after a buoyancy update) --
    def _set_model(self, params: AirshipParams) -> None:
        self._model_version = getattr(self, "_model_version", -1) + 1
        self.model_params = params
        self.model = AirshipModel(params)
        n = len(self._specs)
        self.ops: list[OperatingPoint] = [None] * n  # type: ignore[list-item]
        self.observers: list[Observer] = [None] * n  # type: ignore[list-item]
        self.Bdist: list[FloatArray] = [None] * n  # type: ignore[list-item]
        self.designs: dict[tuple[int, str], Design] = {}

    def _point(self, i: int) -> OperatingPoint:
        """Operating point ``i`` of the current model (built on first use)."""
        if self.ops[i] is None:
            cfg = self.config
            g, V, yaw = self._specs[i]
            if yaw == 0.0:
                op = operating_point(self.model, V, self.dt_s, cfg.trim_altitude_m, cfg.force_limit_n)
                if not op.ok:
                    raise DesignError(f"no trim at head-wind air speed {V} m/s (residual {op.residual:.3g})")
            else:
                op = rotated_operating_point(self.model, self._point(self._group_base[g]), yaw, self.dt_s)
            Bdist, Cdist = disturbance_matrices(cfg.disturbance_model, op.disc.Bd, POSITION_OUTPUTS)
            check_detectability(op.disc.Ad, Bdist, np.eye(N_STATES), Cdist, cfg.disturbance_model)
            self.observers[i] = kalman_observer(op.disc.Ad, op.disc.Bd, Bdist, Cdist, cfg.kf_state_noise,
                                                cfg.kf_disturbance_noise, cfg.kf_measurement_noise)
            self.Bdist[i] = Bdist
            self.ops[i] = op
        return self.ops[i]

    def _design(self, i: int, mode: str) -> Design:
        """Design of point ``i`` for ``mode`` (built on first use)."""
        d = self.designs.get((i, mode))
        if d is None:
            op = self._point(i)
            d = Design(self.config, op, mode, self.Bdist[i])
            d.setup_solver()
            prev = getattr(self, "_previous_designs", {}).get((i, mode))
            if prev is not None and prev.last_solution is not None:  # continue from the superseded model's plan
                d.solver.warm_start(x=prev.last_solution[0], y=prev.last_solution[1])
            self.designs[(i, mode)] = d
        return d

    def build_all(self) -> None:
        """Build every operating point and design of the current model (construction, design review)."""
        for i, (_, _, yaw) in enumerate(self._specs):
            for mode in self.config.modes:
                if mode == "speed" or yaw == 0.0:
                    self._design(i, mode)
                if mode == "position" and yaw == 0.0 and self.config.heading.turn_first_rad < math.pi:
                    self._design(i, "turn")

    # -- state ----------------------------------------------------------------------------------
    def reset(self, force_body_n: FloatArray | None = None) -> None:
        """Forget the estimate and the plan; the first output continues from ``force_body_n``."""
        f = np.zeros(3) if force_body_n is None else np.asarray(force_body_n, dtype=float).reshape(3)
        self.u_applied = np.clip(np.where(np.isfinite(f), f, 0.0), -self.limit, self.limit)
        self.x_prior_w: FloatArray | None = None
        self.d_w = np.zeros(self.nd)
        self.op_index: int | None = None
        self.heading_choice: float | None = None
        self.heading_source = "hold"
        self.last_mode: str | None = None
        self._kf_point: _Point | None = None
        self._turning = False
        self._v_ref_f = np.zeros(3)
        self.last_qp: dict[str, Any] | None = None
        """The last QP's parameters and solution (for the benchmark's cvxpy peer and the tests)."""
        self.net_weight_error_n = 0.0
        self.adaptations = 0
        self._steady_s = 0.0
        self._last_force = self.u_applied.copy()
        self._previous_designs: dict[tuple[int, str], Design] = {}
        if self.model_params is not self.params:
            self._set_model(self.params)
            self.build_all()
        for d in self.designs.values():
            if d.pieces is not d.base_pieces:
                d.pieces = d.base_pieces
                d.fill()
                d.update_solver_matrices()
            d.solver.update_settings(rho=self.config.osqp.rho)
            d.solver.warm_start(x=np.zeros(d.layout.n_vars), y=np.zeros(d.layout.n_rows))

    # -- helpers --------------------------------------------------------------------------------
    def _schedule(self, s: float, mode: str, yaw_rad: float, hysteresis_m_s: float | None = None) -> int:
        """Operating point for air speed ``s`` (and, in speed mode, heading), with hysteresis."""
        hyst = self.config.schedule_hysteresis_m_s if hysteresis_m_s is None else hysteresis_m_s
        dist = np.abs(self._group_values - s)
        best = int(np.argmin(dist))
        cur = self._group[self.op_index] if self.op_index is not None else None
        g = best if cur is None or best == cur or dist[best] < dist[cur] - hyst else cur
        base = self._group_base[g]
        if mode != "speed":
            return base
        members = [i for i in range(len(self._specs)) if self._group[i] == g]
        if len(members) == 1:
            return base
        err = [abs(wrap_pi(yaw_rad - self._specs[i][2])) for i in members]
        pick = members[int(np.argmin(err))]
        if self.op_index in members and self.op_index != pick:
            hyst = math.radians(self.config.yaw_schedule_hysteresis_deg)
            if abs(wrap_pi(yaw_rad - self._specs[self.op_index][2])) < min(err) + hyst:
                pick = self.op_index
        return pick

    def _frame(self, mode: str, x_w: FloatArray, ref: Reference) -> _Frame:
        if mode == "speed":
            return _Frame(0.0, np.zeros(3), np.eye(3))
        psi = float(x_w[YAW_IDX])
        err = np.array([ref.north_m, ref.east_m, -ref.altitude_m]) - x_w[6:9]
        return _Frame(psi, x_w[6:9] + self._cap_error(err), rotation_z(psi))

    def _cap_error(self, err: FloatArray) -> FloatArray:
        """Position error handed to the MPC, horizontal and vertical parts capped (a carrot on a stick)."""
        cfg = self.config
        out = err.copy()
        h = float(math.hypot(err[0], err[1]))
        if h > cfg.horizontal_error_max_m:
            out[:2] *= cfg.horizontal_error_max_m / h
        out[2] = float(np.clip(err[2], -cfg.vertical_error_max_m, cfg.vertical_error_max_m))
        return out

    def _rotate_dist(self, d: FloatArray, R: FloatArray) -> FloatArray:
        if self.config.disturbance_model != "generalized":
            return d
        out = d.copy()
        out[6:9] = R @ d[6:9]
        return out

    def _e_trim(self, op: OperatingPoint, wind_f: FloatArray) -> FloatArray:
        e = op.disc.dd.copy()
        e[6:9] += self.dt_s * (wind_f - op.wind_ned_m_s)
        return e

    def _ctx(self, i: int) -> _Point:
        op = self._point(i)
        return _Point(op, self.observers[i], self.Bdist[i], self._model_version)

    def _heading(self, x_w: FloatArray, wind_w: FloatArray, ref: Reference, d_w: FloatArray) -> float:
        """Heading the position mode aims for (world, rad); sets ``heading_source``."""
        if math.isfinite(ref.yaw_rad):
            self.heading_source = "reference"
            self.heading_choice = float(ref.yaw_rad)
            return self.heading_choice
        h = self.config.heading
        v_ref_w = _reference_velocity(ref)
        if float(math.hypot(v_ref_w[0], v_ref_w[1])) >= MOVING_REFERENCE_MIN_M_S:
            # a moving reference: nose into the air the reference point flies through
            self.heading_source = "along reference"
            self.heading_choice = math.atan2(v_ref_w[1] - wind_w[1], v_ref_w[0] - wind_w[0])
            return self.heading_choice
        wind_speed = float(math.hypot(wind_w[0], wind_w[1]))
        dn, de = ref.north_m - x_w[6], ref.east_m - x_w[7]
        dist = float(math.hypot(dn, de))
        force = self._disturbance_force_world(x_w, d_w)
        prev = self.heading_source
        if wind_speed >= h.into_wind_min_m_s or (prev == "into wind" and wind_speed >= 0.5 * h.into_wind_min_m_s):
            self.heading_source = "into wind"
            self.heading_choice = math.atan2(-wind_w[1], -wind_w[0])
        elif dist >= h.toward_target_min_m or (prev == "toward target" and dist >= 0.5 * h.toward_target_min_m):
            self.heading_source = "toward target"
            self.heading_choice = math.atan2(de, dn)
        elif float(math.hypot(force[0], force[1])) >= h.into_disturbance_min_n:
            self.heading_source = "into disturbance"
            self.heading_choice = math.atan2(-force[1], -force[0])
        else:
            self.heading_source = "hold"
            if self.heading_choice is None:
                self.heading_choice = float(x_w[YAW_IDX])
        return float(self.heading_choice)

    def _disturbance_force_world(self, x_w: FloatArray, d_w: FloatArray) -> FloatArray:
        if self.config.disturbance_model != "input":
            return np.zeros(3)
        return np.asarray(R_world_body(x_w[9], x_w[10], x_w[11]) @ d_w[:3])

    # -- model of the step (overridden by the time-varying MPC) --------------------------------
    def _step_model(self, design: Design, pt: _Point, x_hat_f: FloatArray, wind_f: FloatArray, x_ss_abs: FloatArray,
                    u_ss_abs: FloatArray, d_hat: FloatArray) -> tuple[_StepModel, FloatArray, FloatArray]:
        """The prediction model, ``ξ0`` and ``ξ_ss`` in its deviation coordinates (here: the trim)."""
        op = pt.op
        sm = _StepModel(op.x, op.u, design.Ad, design.Bd, self._e_trim(op, wind_f), design.K)
        return sm, _deviation(x_hat_f, self.u_applied, sm), _deviation(x_ss_abs, u_ss_abs, sm)

    def _target_disturbance(self, pt: _Point, x_hat_f: FloatArray, d_hat: FloatArray, wind_f: FloatArray) -> FloatArray:
        """The disturbance estimate expressed for the scheduled trim's model (here: the same model)."""
        return d_hat

    # -- Kalman filter --------------------------------------------------------------------------
    def _kf_update(self, pt: _Point, x_f: FloatArray, fr: _Frame, wind_f: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Measurement update of the augmented Kalman filter at point ``pt`` (frame coordinates)."""
        op = pt.op
        y = x_f - op.x
        y[YAW_IDX] = wrap_pi(float(y[YAW_IDX]))
        if self.x_prior_w is None:  # first step after reset: assume the vehicle is at rest under the applied force
            return y, self._initial_disturbance(pt, y, x_f, wind_f)
        xp = _to_frame(self.x_prior_w, fr) - op.x
        xp[YAW_IDX] = wrap_pi(float(xp[YAW_IDX]))
        dp = self._rotate_dist(self.d_w, fr.R.T)
        innov = y - xp
        innov[YAW_IDX] = wrap_pi(float(innov[YAW_IDX]))
        corr = pt.obs.L @ innov
        return xp + corr[:N_STATES], dp + corr[N_STATES:]

    def _initial_disturbance(self, pt: _Point, dx: FloatArray, x_f: FloatArray, wind_f: FloatArray) -> FloatArray:
        """Disturbance that makes the measured state a steady state under the applied force (bumpless start)."""
        op = pt.op
        resid = dx - (op.disc.Ad @ dx + op.disc.Bd @ (self.u_applied - op.u) + self._e_trim(op, wind_f))
        return self._fit_disturbance(pt, resid)

    def _fit_disturbance(self, pt: _Point, resid: FloatArray) -> FloatArray:
        rows = list(range(6)) + ([7, 8] if self.config.disturbance_model == "generalized" else [])
        return _small_lstsq(pt.Bdist[rows], resid[rows])

    def _transfer_disturbance(self, old: _Point, new: _Point, dx_old: FloatArray, d_old: FloatArray,
                              wind_f: FloatArray) -> FloatArray:
        """Re-express the disturbance at a new operating point so the one-step prediction is unchanged."""
        return self._transfer_disturbance_exact(old, new, dx_old, d_old, wind_f)

    def _transfer_disturbance_exact(self, old: _Point, new: _Point, dx_old: FloatArray, d_old: FloatArray,
                                    wind_f: FloatArray) -> FloatArray:
        o, n = old.op, new.op
        nxt_old = o.x + o.disc.Ad @ dx_old + o.disc.Bd @ (self.u_applied - o.u) + old.Bdist @ d_old \
            + self._e_trim(o, wind_f)
        dx_n = o.x + dx_old - n.x
        dx_n[YAW_IDX] = wrap_pi(float(dx_n[YAW_IDX]))
        nxt_new = n.x + n.disc.Ad @ dx_n + n.disc.Bd @ (self.u_applied - n.u) + self._e_trim(n, wind_f)
        rows = list(range(6)) + ([6, 7, 8] if self.config.disturbance_model == "generalized" else [])
        return _small_lstsq(new.Bdist[rows], (nxt_old - nxt_new)[rows])

    # -- buoyancy (net weight) adaptation -------------------------------------------------------
    def _adapt_buoyancy(self, x_w: FloatArray, force: FloatArray, held: FloatArray, first: bool = False) -> None:
        """Estimate the net weight while the hull is at rest and, past the tolerance, rebuild the model.

        At rest in the air mass (air speed, rates and force changes small) the propellers carry the net
        weight alone: ``W = −(R_world_body f)_z``. The estimate is low-passed (the first step after
        ``reset`` is taken at once if the hull is at rest), and the designs are rebuilt as they are used.
        """
        cfg = self.config
        if not cfg.adapt_net_weight:
            return
        at_rest = (float(np.max(np.abs(x_w[3:6]))) < 0.03 and float(np.linalg.norm(x_w[0:3])) < 0.3
                   and float(np.max(np.abs(force - self._last_force))) < 0.05
                   and float(np.max(np.abs(force))) < 0.95 * float(np.min(self.limit)))
        applied = held if first else force
        self._last_force = force.copy()
        if not at_rest and not (first and float(np.max(np.abs(x_w[3:6]))) < 0.03
                                and float(np.linalg.norm(x_w[0:3])) < 0.3):
            self._steady_s = 0.0
            return
        err = -float((R_world_body(x_w[9], x_w[10], x_w[11]) @ applied)[2]) - self.model_params.net_weight_n
        if first:
            self.net_weight_error_n = err
        else:
            self._steady_s += self.dt_s
            alpha = min(1.0, self.dt_s / cfg.net_weight_filter_s)
            self.net_weight_error_n += alpha * (err - self.net_weight_error_n)
            if self._steady_s < 2.0 * cfg.net_weight_filter_s:
                return
        if abs(self.net_weight_error_n) >= cfg.net_weight_tolerance_n:
            self._rebuild_with_net_weight_error()

    def _rebuild_with_net_weight_error(self) -> None:
        cfg = self.config
        p = self.model_params
        lim = cfg.net_weight_max_n
        new_weight = float(np.clip(p.net_weight_n + self.net_weight_error_n, -lim, lim))
        rho_gas = p.rho_gas_kg_m3 + (new_weight - p.net_weight_n) / (p.gravity_m_s2 * p.volume_m3)
        if rho_gas < 0.0 or abs(new_weight - p.net_weight_n) < 1e-9:
            return
        self._previous_designs = self.designs
        self._set_model(replace(p, rho_gas_kg_m3=rho_gas))
        self.net_weight_error_n = 0.0
        self._steady_s = 0.0
        self.adaptations += 1

    # -- the step -------------------------------------------------------------------------------
    def step(self, estimate: StateEstimate, reference: Reference, dt_s: float) -> ControlResult:
        """One control period (see the module docstring)."""
        reason = check_inputs(estimate, reference, dt_s)
        if reason is not None:
            return invalid(reason)
        mode = reference.mode
        if mode not in self.config.modes:
            return invalid(f"reference mode {mode!r} is not configured for this MPC")
        if abs(dt_s - self.dt_s) > 0.5 * self.dt_s:
            return invalid(f"dt_s {dt_s} differs from the MPC sample time {self.dt_s}")
        x_w = model_state(estimate)
        wind_w = wind_of(estimate)
        v_ref_w = _reference_velocity(reference) if mode == "position" else np.zeros(3)
        moving = float(math.hypot(v_ref_w[0], v_ref_w[1])) >= MOVING_REFERENCE_MIN_M_S
        i_op = self._schedule(schedule_variable(x_w), mode, float(x_w[YAW_IDX]),
                              self.config.moving_reference_hysteresis_m_s if moving else None)
        fr = self._frame(mode, x_w, reference)
        x_f = _to_frame(x_w, fr)
        wind_f = fr.R.T @ wind_w
        # Kalman update in the previous point's model; transfer the estimate on a switch (or a new model)
        pt = self._ctx(i_op)
        kf = self._kf_point if self._kf_point is not None else pt
        dx_hat, d_hat = self._kf_update(kf, x_f, fr, wind_f)
        switched_from = None
        if kf.op is not pt.op:
            switched_from = kf.op.airspeed_m_s
            d_hat = self._transfer_disturbance(kf, pt, dx_hat, d_hat, wind_f)
        self.op_index = i_op
        self.last_mode = mode
        x_hat_f = kf.op.x + dx_hat
        # reference (absolute, operating frame) and heading
        heading = math.nan
        y_off = np.zeros(len(SPEED_OUTPUTS if mode == "speed" else POSITION_OUTPUTS))
        yaw_free = turning = False
        if mode == "speed":
            err = np.array([0.0, reference.east_m - x_w[7], -reference.altitude_m - x_w[8]])
            capped = x_w[6:9] + self._cap_error(err)
            r_abs = np.array([reference.u_m_s, capped[1], -capped[2]])
        else:
            heading = self._heading(x_w, wind_w, reference, self._rotate_dist(d_hat, fr.R))
            lim = self.config.heading.max_heading_error_rad
            r_abs = np.array([0.0, 0.0, 0.0, float(np.clip(wrap_pi(heading - fr.psi), -lim, lim))])
            y_off[2] = -fr.origin[2]
            yaw_free = self.heading_source == "hold"
            err_yaw = abs(wrap_pi(heading - fr.psi))
            limit = self.config.heading.turn_first_rad * (0.5 if self._turning else 1.0)
            turning = self._turning = (self.heading_source in ("into wind", "into disturbance") and err_yaw > limit
                                       and self.config.heading.turn_first_rad < math.pi)
        design = self._design(i_op, "turn" if turning else mode)
        # position mode with a moving reference: the frame moves with the reference point, so the
        # target is a steady state moving at the reference velocity (a feed-forward), not a hover
        self._v_ref_f = fr.R.T @ v_ref_w
        # steady-state target on the scheduled trim family (offset-free through d)
        op, Bdist = pt.op, pt.Bdist
        e_op = self._e_trim(op, wind_f)
        e_op[6:9] -= self.dt_s * self._v_ref_f
        dx_op = x_hat_f - op.x
        dx_op[YAW_IDX] = wrap_pi(float(dx_op[YAW_IDX]))
        xi0_op = np.concatenate([dx_op, self.u_applied - op.u])
        d_op = self._target_disturbance(pt, x_hat_f, d_hat, wind_f)
        r_op = r_abs - design.C @ op.x
        T_op = design.T_turn if turning else (design.T_free_yaw if yaw_free else design.T)
        ss_op = T_op @ np.concatenate(
            [-(Bdist @ d_op + e_op), r_op, design.W.T @ xi0_op])
        x_ss_abs = op.x + ss_op[:N_STATES]
        u_ss_abs = op.u + ss_op[N_STATES:]
        rho = design.C @ ss_op[:N_STATES] - r_op
        # the prediction model of this step (scheduled trim, or the current linearisation)
        sm, xi0, xi_ss = self._step_model(design, pt, x_hat_f, wind_f, x_ss_abs, u_ss_abs, d_hat)
        dx = xi0[:N_STATES]
        eps0 = xi0 - xi_ss
        eps_vec = eps0 if design.F_e.shape[1] == eps0.size else np.append(eps0, 1.0)
        lay = design.layout
        q = np.empty(lay.n_vars)
        q[: lay.nc] = design.F_e @ eps_vec + design.F_r @ rho
        q[lay.nc:] = self.config.slack_weight_linear
        val = design.E_rows @ eps_vec
        val[lay.u_rows] += u_ss_abs[lay.u_axis]
        if lay.y_rows.size:
            val[lay.y_rows] += (design.C @ x_ss_abs + y_off)[lay.y_out]
            if mode == "position":  # the altitude of the moving origin at each constrained stage
                val[lay.y_rows] += np.where(lay.y_out == 2, -v_ref_w[2] * self.dt_s * lay.y_stage, 0.0)
            val[-1] = 0.0
        solver = design.solver
        solver.update(q=q, l=lay.l_const - val, u=lay.u_const - val)
        res = solver.solve(raise_error=False)
        info = res.info
        status = str(info.status)
        z = res.x
        ok = (status in _OK_STATUSES or (status == "maximum iterations reached" and info.prim_res < 1e-2)) \
            and z is not None and bool(np.all(np.isfinite(z)))
        diag: dict[str, Any] = {"operating_point_m_s": pt.op.airspeed_m_s, "mode": mode}
        if not ok:  # hold the applied force; keep the estimator running with it
            force = np.clip(self.u_applied, -self.limit, self.limit)
            dx_next = sm.Ad @ dx + sm.Bd @ (force - sm.u_lin) + Bdist @ d_hat + sm.e
            self.x_prior_w = _from_frame(sm.x_lin + dx_next, fr)
            self.d_w = self._rotate_dist(d_hat, fr.R)
            self._kf_point = pt
            return ControlResult(force, False, f"solver: {status}", float(info.solve_time), int(info.iter), diag)
        c = z[: lay.nc]
        self.last_qp = {"design": design, "eps_vec": eps_vec, "rho": rho, "u_ss_abs": u_ss_abs,
                        "y_ss_abs": design.C @ x_ss_abs + y_off, "c": c}
        du0 = -sm.K @ eps0 + c[:N_INPUTS]
        force = np.clip(self.u_applied + du0, -self.limit, self.limit)
        # Kalman prediction with the force actually commanded
        dx_next = sm.Ad @ dx + sm.Bd @ (force - sm.u_lin) + Bdist @ d_hat + sm.e
        self.x_prior_w = _from_frame(sm.x_lin + dx_next, fr)
        self.d_w = self._rotate_dist(d_hat, fr.R)
        held = self.u_applied
        self.u_applied = force
        first = self._kf_point is None
        self._kf_point = pt
        design.last_solution = (z.copy(), res.y.copy())
        self._adapt_buoyancy(x_w, force, held, first)
        pc = design.pieces
        ny = design.ny
        p_f = pc["SelPow"][1:, ny:ny + 3] @ eps_vec + pc["SelGam"][1:, ny:ny + 3] @ c + x_ss_abs[6:9]
        if design.free:  # the uncontrolled coordinate (north in speed mode) drifts at the target's rate
            x_ss = ss_op[:N_STATES]
            drift = float((op.disc.Ad @ x_ss + op.disc.Bd @ ss_op[N_STATES:] + Bdist @ d_op + e_op - x_ss)[6])
            p_f[:, 0] += drift * np.arange(1, p_f.shape[0] + 1)
        pred = fr.origin + p_f @ fr.R.T + np.outer(self.dt_s * np.arange(1, p_f.shape[0] + 1), v_ref_w)
        diag.update({
            "disturbance": self.d_w.copy(),
            "target_force_n": u_ss_abs,
            "slack": float(z[lay.nc]) if lay.n_slack else 0.0,
            "objective": float(info.obj_val),
            "net_weight_model_n": self.model_params.net_weight_n,
        })
        if mode == "position":
            diag["heading_ref_rad"] = heading
            diag["heading_source"] = self.heading_source
        if switched_from is not None:
            diag["switched_from_m_s"] = switched_from
        return ControlResult(force, True, "ok" if status == "solved" else f"ok ({status})", float(info.solve_time),
                             int(info.iter), diag, pred)

    def memory_bytes(self) -> int:
        """Memory held by the MPC data (all designs, observers), bytes."""
        total = sum(d.nbytes() for d in self.designs.values())
        total += sum(o.L.nbytes + o.P.nbytes + o.A_aug.nbytes for o in self.observers)
        return total


class TimeVaryingMpc(LinearMpc):
    """MPC re-linearised and re-discretised at the current estimate every step (``name = "tvmpc"``).

    Each step: ``linearize`` of the compiled model at ``(x̂, u_prev, W)`` (~10 µs), ZOH with the affine
    term (compiled, ~25 µs), the condensing recursion (compiled), the steady-state target (compiled
    least squares) and ``update(Px=, Ax=, q=, l=, u=)`` of the scheduled design's OSQP instance (same
    sparsity pattern). The prestabilising gain, the terminal cost and the Kalman gain come from the
    nearest scheduled operating point. This is the time-varying MPC the thesis could not run
    (2 s per linearisation in Simulink).
    """

    name = "tvmpc"
    _heading_points = False

    def _linearise(self, x_f: FloatArray, u: FloatArray, wind_f: FloatArray) -> _StepModel:
        x_lin = x_f.copy()
        x_lin[6:9] = 0.0
        lin = linearize(self.model, x_lin, u, wind_f, outputs=())
        Ad = np.empty((N_STATES, N_STATES))
        Bd = np.empty((N_STATES, N_INPUTS))
        e = np.empty(N_STATES)
        kernels.zoh_into(lin.A, lin.B, lin.f0, self.dt_s, Ad, Bd, e)
        return _StepModel(x_lin, u.copy(), Ad, Bd, e, np.zeros((N_INPUTS, N_STATES + N_INPUTS)))

    def _initial_disturbance(self, pt: _Point, dx: FloatArray, x_f: FloatArray, wind_f: FloatArray) -> FloatArray:
        sm = self._linearise(x_f, self.u_applied, wind_f)
        return self._fit_disturbance(pt, -sm.e)

    def _transfer_disturbance(self, old: _Point, new: _Point, dx_old: FloatArray, d_old: FloatArray,
                              wind_f: FloatArray) -> FloatArray:
        # the prediction model is the current linearisation whichever design is scheduled: keep d,
        # unless the model itself changed (buoyancy update)
        if old.version == new.version:
            return d_old
        return super()._transfer_disturbance(old, new, dx_old, d_old, wind_f)

    def _step_model(self, design: Design, pt: _Point, x_hat_f: FloatArray, wind_f: FloatArray, x_ss_abs: FloatArray,
                    u_ss_abs: FloatArray, d_hat: FloatArray) -> tuple[_StepModel, FloatArray, FloatArray]:
        sm = self._linearise(x_hat_f, self.u_applied, wind_f)
        xi0 = _deviation(x_hat_f, self.u_applied, sm)
        xi_ss = _deviation(x_ss_abs, u_ss_abs, sm)
        A_xi, B_xi = delta_u_system(sm.Ad, sm.Bd)
        # the target is an equilibrium of the trim family, not of this linearisation: carry the drift
        drift = A_xi @ xi_ss - xi_ss
        drift[:N_STATES] += pt.Bdist @ d_hat + sm.e
        drift[6:9] -= self.dt_s * self._v_ref_f  # position mode: the frame moves with the reference
        for i in design.free:
            drift[i] = 0.0
        if self.config.prediction == "prestabilized" and self.config.tv_riccati_iterations > 0:
            K, Q_N = self._local_gain(design, A_xi, B_xi)
        else:
            K, Q_N = design.K, design.Q_N
        sm.K = K
        design.pieces = design.condense(A_xi, B_xi, drift, K, Q_N)
        design.fill()
        design.update_solver_matrices()
        return sm, xi0, xi_ss

    def _local_gain(self, design: Design, A_xi: FloatArray, B_xi: FloatArray) -> tuple[FloatArray, FloatArray]:
        """LQR gain of the current linearisation by a few warm-started Riccati iterations."""
        keep = design.keep
        P = self._riccati.get(id(design))
        if P is None:
            P = np.ascontiguousarray(design.P_N[np.ix_(keep, keep)])
            self._riccati[id(design)] = P
        Kr = np.empty((N_INPUTS, len(keep)))
        kernels.riccati_into(np.ascontiguousarray(A_xi[np.ix_(keep, keep)]), np.ascontiguousarray(B_xi[keep]),
                                 np.ascontiguousarray(design.Q_xi[np.ix_(keep, keep)]), design.R, P,
                                 self.config.tv_riccati_iterations, self.config.tv_riccati_discount, Kr)
        K = np.zeros((N_INPUTS, design.n_xi))
        K[:, keep] = Kr
        Q_N = np.zeros((design.n_xi, design.n_xi))
        if self.config.terminal_cost:
            Q_N[np.ix_(keep, keep)] = P
            Q_N -= design.Q_xi
        return K, Q_N

    def reset(self, force_body_n: FloatArray | None = None) -> None:
        """See :meth:`LinearMpc.reset` (also forgets the Riccati iterates)."""
        self._riccati: dict[int, FloatArray] = {}
        super().reset(force_body_n)

    def _target_disturbance(self, pt: _Point, x_hat_f: FloatArray, d_hat: FloatArray, wind_f: FloatArray) -> FloatArray:
        # d is defined against the current linearisation; re-express it for the trim's model
        sm = self._linearise(x_hat_f, self.u_applied, wind_f)
        local = _Point(replace(pt.op, x=sm.x_lin, u=sm.u_lin, wind_ned_m_s=wind_f.copy(),
                               disc=replace(pt.op.disc, Ad=sm.Ad, Bd=sm.Bd, dd=sm.e)), pt.obs, pt.Bdist, pt.version)
        dx = x_hat_f - sm.x_lin
        return self._transfer_disturbance_exact(local, pt, dx, d_hat, wind_f)


def _reference_velocity(reference: Reference) -> FloatArray:
    """The reference's velocity feed-forward (world NED, m/s); NaN components count as 0."""
    v = np.asarray(reference.velocity_ned_m_s, dtype=float).reshape(3)
    return np.where(np.isfinite(v), v, 0.0)


def _small_lstsq(M: FloatArray, b: FloatArray, regularisation: float = 1e-9) -> FloatArray:
    """``argmin ‖M x − b‖² + ε‖x‖²`` by the compiled QR (no LAPACK threads in the control loop)."""
    n = M.shape[1]
    A = np.vstack([M, regularisation * np.eye(n)])
    rhs = np.concatenate([b, np.zeros(n)])
    out = np.empty(n)
    kernels.lstsq_into(A, rhs, out)
    return out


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
