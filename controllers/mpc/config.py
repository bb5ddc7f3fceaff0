"""Configuration of the MPCs: the design (:class:`MpcConfig`) and its presets, OSQP and heading settings.

Weights follow MATLAB's convention: the cost is ``Σ (w_y (y − r))² + (w_Δu Δu)²``.
"""

from __future__ import annotations

import importlib.util
import math
from dataclasses import dataclass, field

from blimp.config import require
from blimp.model import N_STATES
from blimp.params import AirshipParams
from controllers.mpc.design import DISTURBANCE_MODELS

INF = math.inf
MODES = ("speed", "position")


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


SOLVERS = ("osqp", "daqp")
"""QP solvers the MPCs can use (``MpcConfig.solver``)."""


@dataclass(frozen=True)
class DaqpSettings:
    """DAQP settings used by the MPC with ``solver = "daqp"`` (see darnstrom.github.io/daqp/parameters).

    DAQP is a dual active-set method: it returns the exact optimum of the QP (to ``primal_tol`` on the
    constraints), where OSQP stops at ``eps_abs``/``eps_rel``. ``eps_prox`` < 0: a proximal term is
    added only when the Hessian turns out singular (DAQP's default)."""

    primal_tol: float = 1e-6
    dual_tol: float = 1e-12
    iter_limit: int = 1000
    eps_prox: float = -1e-6

    def validate(self) -> None:
        require(self.primal_tol > 0 and self.dual_tol > 0, "daqp primal_tol and dual_tol must be > 0")
        require(self.iter_limit >= 1, f"daqp iter_limit must be >= 1, got {self.iter_limit}")
        require(math.isfinite(self.eps_prox), f"daqp eps_prox must be finite, got {self.eps_prox}")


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
    the steady-state target, rad. ``pi``: off (the thesis preset); ``MpcConfig.finned()`` turns first
    beyond 1 rad."""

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
    """Weights on the input moves Δu ``[fx, fy, fz]``, per N (lighter move weights let a lateral
    correction during an acceleration couple into pitch)."""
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
    hysteresis, m/s (wider than ``schedule_hysteresis_m_s``: at a line speed between two operating
    points a narrow band chatters between them and excites the pitch mode)."""
    speed_yaw_schedule_deg: float = 30.0
    """Speed mode (world frame): low-speed operating points are also built at headings this far apart
    (0: none). Lateral moves at hover yaw the hull far from the trim heading (the tail's force yaws it),
    and the hover linearisation is only valid near its own heading."""
    speed_yaw_schedule_max_airspeed_m_s: float = 0.5
    """Heading-scheduled points are built for operating points up to this air speed, m/s."""
    tv_riccati_iterations: int = 0
    """Time-varying MPC: Riccati iterations per step for the prestabilising gain of the current
    linearisation (warm-started; 0: the scheduled point's gain)."""
    tv_riccati_discount: float = 0.999
    """Discount of those iterations (keeps the cost of the modes no force can move bounded)."""
    horizontal_error_max_m: float = 0.5
    """The horizontal position error handed to the MPC is capped at this (the target is approached
    through a moving intermediate target), m. Large steps otherwise drive the linear model far from
    its operating point and saturate the propellers for long stretches."""
    vertical_error_max_m: float = 1.0
    """Same for the altitude error, m."""
    adapt_net_weight: bool = True
    """Estimate the net weight (weight minus buoyancy: a small difference of two large forces, so a
    few percent of mass or helium changes it by tens of percent) while the hull is at rest and rebuild
    the model with it. The linear model's roll/pitch coupling scales with the net weight, and a wrong
    one destabilises forward flight."""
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
    solver: str = "osqp"
    """QP solver of the condensed QP: ``osqp`` (operator splitting, the default) or ``daqp`` (dual
    active set: the exact optimum; on the bench's QPs about 5x faster than OSQP per update + solve for
    the MPC, 7x for the TV-MPC, whose matrices change every step). ``daqp`` needs the optional
    ``daqp`` package (the ``[daqp]`` extra). See docs/controllers.md, "QP solver"."""
    osqp: OsqpSettings = field(default_factory=OsqpSettings)
    daqp: DaqpSettings = field(default_factory=DaqpSettings)

    @staticmethod
    def thesis() -> MpcConfig:
        """The thesis's design (Ts 0.1 s, N 80, M 10, ±5 N hard, soft OV max 5, ECR 1e5)."""
        return MpcConfig()

    @staticmethod
    def finned() -> MpcConfig:
        """The design for the finned airframe (``blimp.params.FINNED_BLIMP``; ``for_airframe`` picks it).

        Changed from :meth:`thesis`: roll and pitch angle and rate weights of 10 and 1 (with the thesis
        weights the finned hull's roll mode is nearly undamped in the loop), an along-axis position
        weight of 3 (holds a strong head wind), no 8 m/s operating point (the fins' drag puts that trim
        past the ±5 N bounds; the design review fails such a point), the into-wind heading from 0.5 m/s
        of estimated wind with the whole heading error handed to the MPC and its turning design beyond
        1 rad (a wind rising from the side or behind: the position is nearly let go until the nose is
        round), and the horizontal error handed to the MPC capped at 1 m instead of 0.5.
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
        require(self.solver in SOLVERS, f"solver must be one of {SOLVERS}, got {self.solver!r}")
        require(self.solver != "daqp" or importlib.util.find_spec("daqp") is not None,
                "solver = 'daqp' needs the daqp package (pip install daqp, or the project's [daqp] extra)")
        self.osqp.validate()
        self.daqp.validate()


__all__ = ["INF", "MODES", "SOLVERS", "DaqpSettings", "HeadingConfig", "MpcConfig", "OsqpSettings"]
