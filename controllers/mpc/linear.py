"""Scheduled linear MPC on OSQP (``name = "mpc"``).

The model is the full 12-state linearisation of the shared nonlinear model (``blimp.linearize``) at
trims holding station nose-into a head wind (the same linear dynamics as forward flight at that air
speed); the state comes from the ground station's estimate. Each step:

1. schedule the operating point on the estimated air speed (and, in speed mode at low speed, the
   heading) with hysteresis;
2. express the estimate in the operating frame (:mod:`controllers.mpc.heading`) and run the
   offset-free Kalman filter (:mod:`controllers.mpc.observer`); on a switch of operating point the
   disturbance estimate is re-expressed so the one-step prediction does not jump (bumpless);
3. pick the reference: speed mode ``[u, east, altitude]`` in the world frame; position mode
   ``[north, east, altitude, yaw]`` in the heading frame, heading chosen when the reference leaves
   it NaN; position errors capped (a moving intermediate target);
4. compute the steady-state target on the trim for the current disturbance estimate;
5. update the condensed QP of the design (:mod:`controllers.mpc.qp`) and solve it, warm-started;
6. predict the state for the filter with the force actually commanded, and adapt the net weight
   (weight minus buoyancy) while the hull is at rest, rebuilding the model past a tolerance.
"""

from __future__ import annotations

import copy
import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from blimp.frames import FloatArray, wrap_pi
from blimp.model import N_INPUTS, N_STATES, AirshipModel
from blimp.params import THESIS_BLIMP, AirshipParams
from blimp.wire import Reference, StateEstimate
from controllers.base import ControlResult, check_inputs, invalid, model_state, wind_of
from controllers.mpc.buoyancy import adapted_params, at_rest, hull_still, net_weight_error
from controllers.mpc.config import MpcConfig
from controllers.mpc.design import (
    POSITION_OUTPUTS,
    SPEED_OUTPUTS,
    YAW_IDX,
    DesignError,
    Observer,
    OperatingPoint,
    check_detectability,
    disturbance_matrices,
    kalman_observer,
    operating_point,
    rotated_operating_point,
    schedule_variable,
)
from controllers.mpc.heading import (
    Frame,
    cap_error3,
    choose_heading,
    disturbance_force_world,
    is_moving,
    operating_frame,
    reference_velocity,
    to_frame,
    turn_first,
)
from controllers.mpc.observer import (
    ScheduledPoint,
    fit_disturbance,
    initial_disturbance,
    rotate_disturbance,
    transfer_disturbance,
    trim_deviation,
    trim_drift,
)
from controllers.mpc.qp import Design
from controllers.mpc.step_kernels import (
    deviations_into,
    force_into,
    kf_predict_into,
    kf_update_into,
    path_into,
    target_into,
)
from controllers.mpc.step_kernels import warm as warm_step_kernels

DESIGN_CACHE_ENTRIES = 128
"""Operating points and designs :func:`enable_design_cache` keeps by default (least recently used dropped)."""
_ZERO3 = np.zeros(3)
"""The speed mode's reference velocity (shared: never written; writable for the kernels' one array type)."""
_cache_entries = 0
"""Entries kept per process now; 0 (the default: the ground station builds its controllers once) keeps none."""
_POINT_CACHE: OrderedDict[tuple[Any, ...], tuple[OperatingPoint, Observer, FloatArray]] = OrderedDict()
_DESIGN_CACHE: OrderedDict[tuple[Any, ...], Design] = OrderedDict()


def enable_design_cache(entries: int = DESIGN_CACHE_ENTRIES) -> None:
    """Keep operating points and designs in this process so that the next controller of the same design and
    model (every campaign flight after a worker's first) copies them instead of trimming, linearising and
    condensing again: a thesis-preset build (44 designs, 27 MB of arrays) in about a tenth of its time.
    Keyed on the frozen config, the frozen model parameters and the operating point; a copy is handed out
    (the designs carry per-controller state), the OSQP instance is always the controller's own. Costs
    the memory of one more set of designs per distinct design; 0 turns it off and empties it."""
    global _cache_entries
    _cache_entries = max(0, int(entries))
    if _cache_entries == 0:
        clear_design_cache()


def _cached(cache: OrderedDict[tuple[Any, ...], Any], key: tuple[Any, ...]) -> Any:
    hit = cache.get(key)
    if hit is not None:
        cache.move_to_end(key)
    return hit


def _remember(cache: OrderedDict[tuple[Any, ...], Any], key: tuple[Any, ...], value: Any) -> None:
    cache[key] = value
    while len(cache) > _cache_entries:
        cache.popitem(last=False)


def clear_design_cache() -> None:
    """Forget every cached operating point and design of this process (tests, benchmarks of the build)."""
    _POINT_CACHE.clear()
    _DESIGN_CACHE.clear()


@dataclass
class StepModel:
    """The prediction model of one step: linearisation point and discrete matrices (deviation form)."""

    x_lin: FloatArray
    u_lin: FloatArray
    Ad: FloatArray
    Bd: FloatArray
    e: FloatArray
    K: FloatArray
    """Prestabilising gain used in the prediction."""


def deviation(x: FloatArray, u: FloatArray, sm: StepModel) -> FloatArray:
    """``[x − x_lin; u − u_lin]`` with the heading difference wrapped."""
    xi = np.empty(N_STATES + N_INPUTS)
    np.subtract(x, sm.x_lin, out=xi[:N_STATES])
    np.subtract(u, sm.u_lin, out=xi[N_STATES:])
    xi[YAW_IDX] = wrap_pi(float(xi[YAW_IDX]))
    return xi


@dataclass(slots=True)
class _Estimate:
    """Step 1-2: the scheduled point, the operating frame and the filtered estimate in it."""

    i_op: int
    fr: Frame
    wind_f: FloatArray
    pt: ScheduledPoint
    x_hat_f: FloatArray
    d_hat: FloatArray
    switched_from: float | None


@dataclass(slots=True)
class _Aim:
    """Step 3: the reference in the operating frame (absolute outputs) and how the target treats it."""

    r_abs: FloatArray
    y_off: FloatArray
    heading: float
    yaw_free: bool
    turning: bool


@dataclass(slots=True)
class _Target:
    """Step 4: the steady-state target on the scheduled trim (``ss_op`` as deviations from it)."""

    ss_op: FloatArray
    x_ss_abs: FloatArray
    u_ss_abs: FloatArray
    rho: FloatArray
    d_op: FloatArray
    e_op: FloatArray


class LinearMpc:
    """Scheduled linear MPC on OSQP (``name = "mpc"``). Pure: no clock, no I/O.

    ``step(estimate, reference, dt_s)`` follows :class:`controllers.base.Controller`;
    ``reset(force_body_n)`` makes the next output continue from that force (bumpless switching).
    """

    name = "mpc"
    caps_horizontal_error = True
    """It flies towards a carrot of its own (the horizontal error capped at ``horizontal_error_max_m``), so
    the station does not make guidance's reference wait for the hull (``GuidanceConfig.max_lead_m``): a
    waiting reference took the outdoor MPC from 13 to 2 targets' flights of 20."""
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
        self._group_values = [self._specs[i][1] for i in self._group_base]
        self._members = [[i for i, gi in enumerate(self._group) if gi == g] for g in range(len(self._group_base))]
        self._neg_limit = -self.limit
        self._rotate_d = cfg.disturbance_model == "generalized"
        """Whether the disturbance has a position-rate part that rotates with the frame."""
        self._e_step = np.zeros(N_STATES)
        """The trim's affine term of this step (with the wind feed-forward), from the target."""
        self._set_model(params)
        self.build_all()
        warm_step_kernels()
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
        self._ctxs: list[ScheduledPoint | None] = [None] * n

    def _point(self, i: int) -> OperatingPoint:
        """Operating point ``i`` of the current model (built on first use)."""
        if self.ops[i] is None:
            cfg = self.config
            g, V, yaw = self._specs[i]
            key = (cfg, self.model_params, self._specs[i])
            hit = _cached(_POINT_CACHE, key)
            if hit is not None:
                self.ops[i], self.observers[i], self.Bdist[i] = copy.deepcopy(hit)
                return self.ops[i]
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
            if _cache_entries:
                _remember(_POINT_CACHE, key, copy.deepcopy((op, self.observers[i], Bdist)))
        return self.ops[i]

    def _design(self, i: int, mode: str) -> Design:
        """Design of point ``i`` for ``mode`` (built on first use)."""
        d = self.designs.get((i, mode))
        if d is None:
            op = self._point(i)
            key = (self.config, self.model_params, self._specs[i], mode)
            template = _cached(_DESIGN_CACHE, key)
            if template is None:
                d = Design(self.config, op, mode, self.Bdist[i])
                if _cache_entries:
                    _remember(_DESIGN_CACHE, key, copy.deepcopy(d, {id(self.config): self.config}))
            else:  # this controller's own copy, on its own operating point
                d = copy.deepcopy(template, {id(template.cfg): self.config, id(template.op): op})
            d.setup_solver()
            prev = getattr(self, "_previous_designs", {}).get((i, mode))
            if prev is not None and prev.last_solution is not None:  # continue from the superseded model's plan
                d.solver.warm_start(prev.last_solution[0], prev.last_solution[1])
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
        self._kf_point: ScheduledPoint | None = None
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
            d.solver.reset(d.layout.n_vars, d.layout.n_rows)

    # -- helpers --------------------------------------------------------------------------------
    def _schedule(self, s: float, mode: str, yaw_rad: float, hysteresis_m_s: float | None = None) -> int:
        """Operating point for air speed ``s`` (and, in speed mode, heading), with hysteresis."""
        hyst = self.config.schedule_hysteresis_m_s if hysteresis_m_s is None else hysteresis_m_s
        dist = [abs(v - s) for v in self._group_values]
        best = min(range(len(dist)), key=dist.__getitem__)
        cur = self._group[self.op_index] if self.op_index is not None else None
        g = best if cur is None or best == cur or dist[best] < dist[cur] - hyst else cur
        base = self._group_base[g]
        if mode != "speed":
            return base
        members = self._members[g]
        if len(members) == 1:
            return base
        err = [abs(wrap_pi(yaw_rad - self._specs[i][2])) for i in members]
        pick = members[int(np.argmin(err))]
        if self.op_index in members and self.op_index != pick:
            hyst = math.radians(self.config.yaw_schedule_hysteresis_deg)
            if abs(wrap_pi(yaw_rad - self._specs[self.op_index][2])) < min(err) + hyst:
                pick = self.op_index
        return pick

    def _rotate_dist(self, d: FloatArray, R: FloatArray) -> FloatArray:
        return rotate_disturbance(d, R, self.config.disturbance_model)

    def _e_trim(self, op: OperatingPoint, wind_f: FloatArray) -> FloatArray:
        return trim_drift(op, wind_f, self.dt_s)

    def _ctx(self, i: int) -> ScheduledPoint:
        pt = self._ctxs[i]
        if pt is None:
            op = self._point(i)
            pt = self._ctxs[i] = ScheduledPoint(op, self.observers[i], self.Bdist[i], self._model_version)
        return pt

    def _heading(self, x_w: FloatArray, wind_w: FloatArray, ref: Reference, d_w: FloatArray) -> float:
        """Heading the position mode aims for (world, rad); sets ``heading_source``."""
        force = disturbance_force_world(x_w, d_w, self.config.disturbance_model)
        self.heading_choice, self.heading_source = choose_heading(
            self.config.heading, x_w, wind_w, ref, force, self.heading_source, self.heading_choice)
        return float(self.heading_choice)

    # -- model of the step (overridden by the time-varying MPC) --------------------------------
    def _step_model(self, design: Design, pt: ScheduledPoint, x_hat_f: FloatArray, wind_f: FloatArray,
                    x_ss_abs: FloatArray, u_ss_abs: FloatArray, d_hat: FloatArray) -> StepModel:
        """The prediction model of this step, in deviations from its ``(x_lin, u_lin)`` (here: the trim,
        whose affine term with the wind feed-forward the target computed: ``self._e_step``)."""
        op = pt.op
        return StepModel(op.x, op.u, design.Ad, design.Bd, self._e_step, design.K)

    def _target_disturbance(self, pt: ScheduledPoint, x_hat_f: FloatArray, d_hat: FloatArray,
                            wind_f: FloatArray) -> FloatArray:
        """The disturbance estimate expressed for the scheduled trim's model (here: the same model)."""
        return d_hat

    # -- Kalman filter (controllers.mpc.observer) -----------------------------------------------
    def _kf_update(self, pt: ScheduledPoint, x_f: FloatArray, fr: Frame,
                   wind_f: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Measurement update of the augmented Kalman filter at point ``pt`` (frame coordinates)."""
        if self.x_prior_w is None:  # first step after reset: assume the vehicle is at rest under the applied force
            y = trim_deviation(x_f, pt.op)
            return y, self._initial_disturbance(pt, y, x_f, wind_f)
        dx_hat = np.empty(N_STATES)
        d_hat = np.empty(self.nd)
        kf_update_into(x_f, self.x_prior_w, fr.origin, fr.R, fr.psi, pt.op.x, self.d_w, self._rotate_d, pt.obs.L,
                       dx_hat, d_hat)
        return dx_hat, d_hat

    def _initial_disturbance(self, pt: ScheduledPoint, dx: FloatArray, x_f: FloatArray,
                             wind_f: FloatArray) -> FloatArray:
        """Disturbance that makes the measured state a steady state under the applied force (bumpless start)."""
        return initial_disturbance(pt, dx, self.u_applied, self._e_trim(pt.op, wind_f), self.config.disturbance_model)

    def _fit_disturbance(self, pt: ScheduledPoint, resid: FloatArray) -> FloatArray:
        return fit_disturbance(pt.Bdist, resid, self.config.disturbance_model)

    def _transfer_disturbance(self, old: ScheduledPoint, new: ScheduledPoint, dx_old: FloatArray,
                              d_old: FloatArray, wind_f: FloatArray) -> FloatArray:
        """Re-express the disturbance at a new operating point so the one-step prediction is unchanged."""
        return self._transfer_disturbance_exact(old, new, dx_old, d_old, wind_f)

    def _transfer_disturbance_exact(self, old: ScheduledPoint, new: ScheduledPoint, dx_old: FloatArray,
                                    d_old: FloatArray, wind_f: FloatArray) -> FloatArray:
        return transfer_disturbance(old, new, dx_old, d_old, self.u_applied, self._e_trim(old.op, wind_f),
                                    self._e_trim(new.op, wind_f), self.config.disturbance_model)

    def _kf_predict(self, sm: StepModel, dx: FloatArray, force: FloatArray, pt: ScheduledPoint,
                    d_hat: FloatArray, fr: Frame) -> None:
        """Kalman prediction with the force actually commanded (stored in world coordinates)."""
        self.x_prior_w = np.empty(N_STATES)
        self.d_w = np.empty(self.nd)
        kf_predict_into(sm.Ad, sm.Bd, pt.Bdist, dx, force, sm.u_lin, d_hat, sm.e, sm.x_lin, fr.origin, fr.R, fr.psi,
                        self._rotate_d, self.x_prior_w, self.d_w)

    # -- buoyancy (net weight) adaptation -------------------------------------------------------
    def _adapt_buoyancy(self, x_w: FloatArray, force: FloatArray, held: FloatArray, first: bool = False) -> None:
        """Estimate the net weight while the hull is at rest and, past the tolerance, rebuild the model.

        See :mod:`controllers.mpc.buoyancy`. The estimate is low-passed (the first step after ``reset``
        is taken at once if the hull is still), and the designs are rebuilt as they are used.
        """
        cfg = self.config
        if not cfg.adapt_net_weight:
            return
        resting = at_rest(x_w, force, self._last_force, self.limit)
        applied = held if first else force
        self._last_force = force.copy()
        if not resting and not (first and hull_still(x_w)):
            self._steady_s = 0.0
            return
        err = net_weight_error(x_w, applied, self.model_params.net_weight_n)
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
        params = adapted_params(self.model_params, self.net_weight_error_n, self.config.net_weight_max_n)
        if params is None:
            return
        self._previous_designs = self.designs
        self._set_model(params)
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
        v_ref_w = reference_velocity(reference) if mode == "position" else _ZERO3
        est = self._estimate(mode, x_w, wind_w, reference, v_ref_w)
        aim = self._aim(mode, x_w, wind_w, reference, est)
        design = self._design(est.i_op, "turn" if aim.turning else mode)
        # position mode with a moving reference: the frame moves with the reference point, so the
        # target is a steady state moving at the reference velocity (a feed-forward), not a hover
        self._v_ref_f = _ZERO3 if v_ref_w is _ZERO3 else est.fr.R.T @ v_ref_w
        tgt = self._target(design, est, aim)
        # the prediction model of this step (scheduled trim, or the current linearisation)
        pt, d_hat, fr = est.pt, est.d_hat, est.fr
        sm = self._step_model(design, pt, est.x_hat_f, est.wind_f, tgt.x_ss_abs, tgt.u_ss_abs, d_hat)
        # ξ0 and ε0 = ξ0 − ξ_ss in the step model's deviations (ε with a trailing 1 for pieces with a drift)
        xi0 = np.empty(N_STATES + N_INPUTS)
        eps_vec = np.empty(design.F_e.shape[1])
        deviations_into(est.x_hat_f, self.u_applied, tgt.x_ss_abs, tgt.u_ss_abs, sm.x_lin, sm.u_lin, xi0, eps_vec)
        dx = xi0[:N_STATES]
        lay = design.layout
        y_ss_abs = np.empty(design.ny)
        res = design.solve(eps_vec, tgt.rho, tgt.u_ss_abs, tgt.x_ss_abs, aim.y_off,
                           -float(v_ref_w[2]) * self.dt_s if mode == "position" else 0.0, y_ss_abs)
        status = res.status
        z = res.x
        diag: dict[str, Any] = {"operating_point_m_s": pt.op.airspeed_m_s, "mode": mode}
        if not res.ok:  # hold the applied force; keep the estimator running with it
            force = np.minimum(np.maximum(self.u_applied, self._neg_limit), self.limit)
            self._kf_predict(sm, dx, force, pt, d_hat, fr)
            self._kf_point = pt
            return ControlResult(force, False, f"solver: {status}", res.solve_time_s, res.iterations, diag)
        c = z[: lay.nc]
        self.last_qp = {"design": design, "eps_vec": eps_vec, "rho": tgt.rho, "u_ss_abs": tgt.u_ss_abs,
                        "y_ss_abs": y_ss_abs, "c": c}
        force = np.empty(N_INPUTS)
        force_into(self.u_applied, sm.K, eps_vec, c, self.limit, force)
        self._kf_predict(sm, dx, force, pt, d_hat, fr)
        held = self.u_applied
        self.u_applied = force
        first = self._kf_point is None
        self._kf_point = pt
        design.last_solution = (z, res.y)
        self._adapt_buoyancy(x_w, force, held, first)
        pred = self._predicted_path(design, tgt, pt, eps_vec, c, fr, v_ref_w)
        diag.update({
            "disturbance": self.d_w.copy(),
            "target_force_n": tgt.u_ss_abs,
            "slack": float(z[lay.nc]) if lay.n_slack else 0.0,
            "objective": res.objective,
            "net_weight_model_n": self.model_params.net_weight_n,
        })
        if mode == "position":
            diag["heading_ref_rad"] = aim.heading
            diag["heading_source"] = self.heading_source
        if est.switched_from is not None:
            diag["switched_from_m_s"] = est.switched_from
        return ControlResult(force, True, "ok" if status == "solved" else f"ok ({status})", res.solve_time_s,
                             res.iterations, diag, pred)

    def _estimate(self, mode: str, x_w: FloatArray, wind_w: FloatArray, reference: Reference,
                  v_ref_w: FloatArray) -> _Estimate:
        """Schedule, frame and Kalman update in the previous point's model; transfer ``d`` on a switch."""
        i_op = self._schedule(schedule_variable(x_w), mode, float(x_w[YAW_IDX]),
                              self.config.moving_reference_hysteresis_m_s if is_moving(v_ref_w) else None)
        fr = operating_frame(mode, x_w, reference, self.config)
        x_f = to_frame(x_w, fr)
        wind_f = wind_w if fr.identity else fr.R.T @ wind_w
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
        return _Estimate(i_op, fr, wind_f, pt, kf.op.x + dx_hat, d_hat, switched_from)

    def _aim(self, mode: str, x_w: FloatArray, wind_w: FloatArray, reference: Reference, est: _Estimate) -> _Aim:
        """The reference in the operating frame; in position mode the heading and the turning decision."""
        fr = est.fr
        y_off = np.zeros(len(SPEED_OUTPUTS if mode == "speed" else POSITION_OUTPUTS))
        if mode == "speed":
            pe, pd = x_w[7:9].tolist()
            _, ce, cd = cap_error3(0.0, reference.east_m - pe, -reference.altitude_m - pd, self.config)
            return _Aim(np.array((reference.u_m_s, pe + ce, -(pd + cd))), y_off, math.nan, False, False)
        h = self.config.heading
        heading = self._heading(x_w, wind_w, reference, self._rotate_dist(est.d_hat, fr.R))
        lim = h.max_heading_error_rad
        r_abs = np.array([0.0, 0.0, 0.0, float(np.clip(wrap_pi(heading - fr.psi), -lim, lim))])
        y_off[2] = -fr.origin[2]
        yaw_free = self.heading_source == "hold"
        turning = self._turning = turn_first(h, self.heading_source, wrap_pi(heading - fr.psi), self._turning)
        return _Aim(r_abs, y_off, heading, yaw_free, turning)

    def _target(self, design: Design, est: _Estimate, aim: _Aim) -> _Target:
        """Steady-state target on the scheduled trim family (offset-free through ``d``)."""
        pt = est.pt
        op = pt.op
        self._e_step = e_trim = self._e_trim(op, est.wind_f)
        d_op = self._target_disturbance(pt, est.x_hat_f, est.d_hat, est.wind_f)
        r_op = aim.r_abs - design.y_op
        T_op = design.T_turn if aim.turning else (design.T_free_yaw if aim.yaw_free else design.T)
        e_op, ss_op = np.empty(N_STATES), np.empty(N_STATES + N_INPUTS)
        rho, x_ss_abs, u_ss_abs = np.empty(design.ny), np.empty(N_STATES), np.empty(N_INPUTS)
        target_into(est.x_hat_f, self.u_applied, op.x, op.u, e_trim, self._v_ref_f, self.dt_s, pt.Bdist, d_op, r_op,
                    design.W, T_op, design.C, e_op, ss_op, rho, x_ss_abs, u_ss_abs)
        return _Target(ss_op, x_ss_abs, u_ss_abs, rho, d_op, e_op)

    def _predicted_path(self, design: Design, tgt: _Target, pt: ScheduledPoint, eps_vec: FloatArray,
                        c: FloatArray, fr: Frame, v_ref_w: FloatArray) -> FloatArray:
        """Predicted positions over the horizon (world NED, m) from the condensed pieces; the uncontrolled
        coordinate (north in speed mode, ``design.free``) drifts at the target's rate."""
        out = np.empty((self.config.prediction_horizon, 3))
        path_into(design.path_eT, design.path_cT, eps_vec, c, tgt.x_ss_abs, bool(design.free), design.Ad, design.Bd,
                  pt.Bdist, tgt.ss_op, tgt.d_op, tgt.e_op, fr.origin, fr.R, self.dt_s, v_ref_w, out)
        return out

    def memory_bytes(self) -> int:
        """Memory held by the MPC data (all designs, observers), bytes."""
        total = sum(d.nbytes() for d in self.designs.values())
        total += sum(o.L.nbytes + o.P.nbytes + o.A_aug.nbytes for o in self.observers)
        return total


__all__ = ["LinearMpc", "StepModel", "deviation"]
