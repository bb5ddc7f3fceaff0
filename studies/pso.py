"""Particle-swarm tuning of the PID gains on the nonlinear model (the second source's method).

Why on the nonlinear model: gains tuned by PSO on the linearisation scored 17× worse when re-scored
on the nonlinear model with saturation (RECIPES.md). So every particle is scored by a closed-loop
simulation of :func:`controllers.pid.pid_law` (the same compiled kernel :class:`PidController`
calls) with the nonlinear 6-DOF model (``blimp.model.rk4_into``), the motor lag and the ±5 N
saturation (``blimp.model.actuator_into``): the control law at ``control_dt_s`` (10 Hz), the
physics at ``physics_dt_s`` (100 Hz). The whole swarm is scored at once, one particle-scenario per
thread (numba ``prange``).

Cost: ITAE ``Σ (t − t_step) |e| dt`` (or ISE ``Σ e² dt``) per output, ``t_step`` being the time of
the last reference change of that output, divided by that output's normalising scale and summed.
A run that diverges (non-finite state, an error beyond ``divergence_m``) scores ``DIVERGED_COST``.

The search is bounded (each gain within its interval, velocities clamped to a fraction of the
interval), seeded (``numpy.random.default_rng(seed)``: same seed, same gains) and particle 0 starts
at the initial gains, so the result is never worse than the starting point.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any

import numba as nb
import numpy as np

from blimp.config import require
from blimp.frames import FloatArray
from blimp.linearize import hover_trim, wind_trim
from blimp.model import AirshipModel, actuator_into, rk4_into
from blimp.params import THESIS_BLIMP, AirshipParams
from blimp.wire import Reference
from controllers.base import Controller, ControlResult, estimate_from_state, position_reference, speed_reference
from controllers.pid import (
    G_KD,
    G_KI,
    G_KP,
    G_KPITCH,
    G_KROLL,
    G_KTHETA,
    G_TRACK_YAW,
    LOOP_NAMES,
    MODE_POSITION,
    MODE_SPEED,
    N_DIAG,
    N_MEM,
    N_REF,
    S_CRAB,
    S_HOLD_P,
    S_LAT_WIND,
    S_WIND_D,
    S_WIND_P,
    PidConfig,
    PidController,
    gains_vector,
    pid_law,
)

DIVERGED_COST = 1e9
"""Cost of a run that diverged or produced non-finite states."""

TERMS = ("kp", "ki", "kd")
_TERM_OFFSET = {"kp": G_KP, "ki": G_KI, "kd": G_KD}


# ----------------------------------------------------------------------------------------------
# Scenarios


@dataclass(frozen=True)
class Scenario:
    """A closed-loop test: start in hover, follow a piecewise-constant reference, optional steady wind."""

    name: str
    mode: str = "position"
    """Reference mode, "position" ([north, east, altitude]) or "speed" ([u, east, altitude])."""
    duration_s: float = 60.0
    steps: tuple[tuple[float, float, float, float], ...] = ((0.0, 0.0, 0.0, 1.0),)
    """``(t_s, first, east_m, altitude_m)``: from ``t_s`` on the reference is (north or u, east, altitude)."""
    yaw_rad: float = math.nan
    """Reference heading (NaN: the controller chooses)."""
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Steady wind, world NED, m/s."""
    start_altitude_m: float = 1.0
    """Hover trim altitude at the start (state and motor force at trim), m."""
    start_yaw_rad: float = 0.0
    """Heading at the start, rad (a small offset excites the heading loop in symmetric scenarios)."""
    wind_ramp_s: float = 0.0
    """The wind grows linearly from zero to ``wind_ned_m_s`` over this time, s (0: steady from the start)."""
    start_in_wind_trim: bool = False
    """Start at the trim that holds the position in the steady wind, nose into it (instead of hover).
    Needed above about 2.2 m/s head wind: the hover trim's nose-down branch ends there (no trim with
    held position exists between about 2.25 and 2.9 m/s) and a level-hull branch takes over."""
    control_dt_s: float = 0.1
    physics_dt_s: float = 0.01
    weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Cost weight per output (first, east, altitude)."""

    def validate(self) -> None:
        require(self.mode in ("speed", "position"), f"mode must be 'speed' or 'position', got {self.mode!r}")
        require(self.duration_s > 0.0, f"duration_s must be > 0, got {self.duration_s!r}")
        require(len(self.steps) >= 1 and self.steps[0][0] == 0.0, "steps must start at t = 0")
        require(all(b[0] > a[0] for a, b in zip(self.steps, self.steps[1:], strict=False)),
                "step times must increase")
        ratio = self.control_dt_s / self.physics_dt_s
        require(self.physics_dt_s > 0 and ratio >= 1 and abs(ratio - round(ratio)) < 1e-9,
                f"control_dt_s must be a whole multiple of physics_dt_s, got {self.control_dt_s}, {self.physics_dt_s}")
        require(all(w >= 0.0 for w in self.weights), f"weights must be >= 0, got {self.weights!r}")

    @property
    def n_control(self) -> int:
        return round(self.duration_s / self.control_dt_s)

    @property
    def n_sub(self) -> int:
        return round(self.control_dt_s / self.physics_dt_s)

    def reference_at(self, t_s: float) -> tuple[float, float, float]:
        """(first, east, altitude) in force at time ``t_s``."""
        ref = self.steps[0][1:]
        for s in self.steps:
            if t_s + 1e-9 >= s[0]:
                ref = s[1:]
        return ref

    def reference_array(self) -> FloatArray:
        """``(n_control, 7)`` reference rows for the kernel (first, east, altitude, yaw, no velocity)."""
        out = np.zeros((self.n_control, N_REF))
        for k in range(self.n_control):
            out[k, :3] = self.reference_at(k * self.control_dt_s)
            out[k, 3] = self.yaw_rad
        return out

    def wire_reference(self, t_s: float) -> Reference:
        """The wire reference in force at ``t_s``."""
        first, east, alt = self.reference_at(t_s)
        if self.mode == "speed":
            return speed_reference(first, east, alt)
        return position_reference(first, east, alt, self.yaw_rad)

    def scales(self) -> FloatArray:
        """Normalising scale of each output's error: its largest reference change (at least 1)."""
        arr = np.array([s[1:] for s in self.steps])
        span = arr.max(axis=0) - arr.min(axis=0)
        return np.maximum(span, 1.0)


SCENARIOS: dict[str, Scenario] = {
    "y_step_2m": Scenario("y_step_2m", steps=((0.0, 0.0, 0.0, 1.0), (5.0, 0.0, 2.0, 1.0))),
    "y_step_1m": Scenario("y_step_1m", duration_s=40.0, steps=((0.0, 0.0, 0.0, 1.0), (5.0, 0.0, 1.0, 1.0))),
    "y_step_0_5m": Scenario("y_step_0_5m", duration_s=40.0, steps=((0.0, 0.0, 0.0, 1.0), (5.0, 0.0, 0.5, 1.0))),
    "y_steps": Scenario("y_steps", duration_s=90.0,
                        steps=((0.0, 0.0, 0.0, 1.0), (5.0, 0.0, 1.0, 1.0), (30.0, 0.0, 3.0, 1.0),
                               (60.0, 0.0, 6.0, 1.0))),
    "y_step_2m_speed": Scenario("y_step_2m_speed", mode="speed", steps=((0.0, 0.0, 0.0, 1.0), (5.0, 0.0, 2.0, 1.0))),
    "forward_1m_s": Scenario("forward_1m_s", mode="speed", duration_s=60.0, steps=((0.0, 1.0, 0.0, 1.0),),
                             start_yaw_rad=0.1, weights=(1.0, 0.2, 1.0)),
    "wind_3m_s": Scenario("wind_3m_s", duration_s=60.0, wind_ned_m_s=(-3.0, 0.0, 0.0), start_in_wind_trim=True),
    "wind_1_5m_s_step": Scenario("wind_1_5m_s_step", wind_ned_m_s=(0.0, -1.5, 0.0), start_in_wind_trim=True,
                                 steps=((0.0, 0.0, 0.0, 1.0), (5.0, 1.0, 1.0, 1.5))),
    "wind_side_2m_s": Scenario("wind_side_2m_s", duration_s=60.0, wind_ned_m_s=(0.0, -2.0, 0.0), wind_ramp_s=20.0),
    "wind_head_2m_s": Scenario("wind_head_2m_s", duration_s=60.0, wind_ned_m_s=(-2.0, 0.0, 0.0), wind_ramp_s=20.0),
    "wind_tail_2m_s": Scenario("wind_tail_2m_s", duration_s=60.0, wind_ned_m_s=(2.0, 0.0, 0.0), wind_ramp_s=20.0,
                               start_yaw_rad=0.05),
    "wind_side_4m_s": Scenario("wind_side_4m_s", duration_s=80.0, wind_ned_m_s=(0.0, -4.0, 0.0), wind_ramp_s=30.0),
    "wind_head_4m_s": Scenario("wind_head_4m_s", duration_s=80.0, wind_ned_m_s=(-4.0, 0.0, 0.0), wind_ramp_s=30.0),
    "wind_tail_4m_s": Scenario("wind_tail_4m_s", duration_s=80.0, wind_ned_m_s=(4.0, 0.0, 0.0), wind_ramp_s=30.0,
                               start_yaw_rad=0.05),
    "wind_head_2m_s_yawed": Scenario("wind_head_2m_s_yawed", duration_s=60.0, wind_ned_m_s=(-2.0, 0.0, 0.0),
                                     wind_ramp_s=20.0, start_yaw_rad=0.1),
    "wind_head_4m_s_yawed": Scenario("wind_head_4m_s_yawed", duration_s=80.0, wind_ned_m_s=(-4.0, 0.0, 0.0),
                                     wind_ramp_s=30.0, start_yaw_rad=0.1),
    "wind_head_6m_s_yawed": Scenario("wind_head_6m_s_yawed", duration_s=90.0, wind_ned_m_s=(-6.0, 0.0, 0.0),
                                     wind_ramp_s=20.0, start_yaw_rad=0.1),
}
"""Named scenarios (``y_step_2m``: the thesis's hover y-step in position mode; ``y_steps``: its
0 → 1 → 3 → 6 m sequence; ``*_speed``: the thesis's own [u, py, pz] reference; ``wind_side_2m_s``,
``wind_head_2m_s``, ``wind_tail_2m_s``: station keeping from a hover nose north while a 2 m/s wind from the
east, the north or the south ramps up over 20 s, so the heading must turn into it, as in the harness's
``station_wind``; ``wind_head_*_yawed``: a head wind with the nose 0.1 rad off it at the start, so a
lateral-yaw mode that a perfectly symmetric start never excites shows in the cost)."""


@dataclass(frozen=True)
class CostConfig:
    """How a closed-loop run is scored."""

    kind: str = "itae"
    """"itae" (Σ (t − t_step)|e|dt) or "ise" (Σ e² dt), errors normalised by each output's scale."""
    overshoot_weight: float = 100.0
    """Added cost per unit of overshoot (fraction of the step) of each step response (0: pure ITAE/ISE)."""
    divergence_m: float = 20.0
    """A run whose position error exceeds this (or whose speed error exceeds a fifth of it) scores DIVERGED_COST."""

    def validate(self) -> None:
        require(self.kind in ("itae", "ise"), f"cost kind must be 'itae' or 'ise', got {self.kind!r}")
        require(math.isfinite(self.overshoot_weight) and self.overshoot_weight >= 0.0,
                f"overshoot_weight must be finite and >= 0, got {self.overshoot_weight!r}")
        require(self.divergence_m > 0.0, f"divergence_m must be > 0, got {self.divergence_m!r}")


# ----------------------------------------------------------------------------------------------
# Compiled closed loop


@nb.njit(cache=False)  # calls kernels of other modules: numba's cache would not see them change
def closed_loop_into(x0, f0, g, mode, refs, wind, wind_acc, dt_ctrl, n_sub, c, limit, tau, rate,
                     out_x, out_cmd):  # pragma: no cover - compiled
    """Simulate the PID law and the plant: ``refs.shape[0]`` control periods of ``n_sub`` physics steps.

    ``wind``/``wind_acc``: ``(n_control * n_sub, 3)``; the controller sees the wind at the start of
    each period as its estimate. Writes the state at the start of each period and the final one to
    ``out_x`` (``n_control + 1, 12``) and the commands to ``out_cmd``.
    """
    n = refs.shape[0]
    dtp = dt_ctrl / n_sub
    x = x0.copy()
    fs = f0.copy()
    fn = np.empty(3)
    xn = np.empty(12)
    k1 = np.empty(12)
    k2 = np.empty(12)
    k3 = np.empty(12)
    k4 = np.empty(12)
    xt = np.empty(12)
    wt = np.empty(3)
    mem = np.zeros(N_MEM)
    diag = np.zeros(N_DIAG)
    cmd = np.zeros(3)
    vel = np.zeros(3)
    for i in range(12):
        out_x[0, i] = x[i]
    for k in range(n):
        w = wind[k * n_sub]
        cf, sf = math.cos(x[9]), math.sin(x[9])
        ct, st = math.cos(x[10]), math.sin(x[10])
        cp, sp = math.cos(x[11]), math.sin(x[11])
        # ground velocity = R_world_body v_air + W
        vel[0] = ct * cp * x[0] + (st * cp * sf - cf * sp) * x[1] + (st * cp * cf + sf * sp) * x[2] + w[0]
        vel[1] = ct * sp * x[0] + (st * sp * sf + cf * cp) * x[1] + (st * sp * cf - sf * cp) * x[2] + w[1]
        vel[2] = -st * x[0] + ct * sf * x[1] + ct * cf * x[2] + w[2]
        pid_law(x, vel, w, mode, refs[k], dt_ctrl, g, mem, cmd, diag)
        for i in range(3):
            out_cmd[k, i] = cmd[i]
        for j in range(n_sub):
            idx = k * n_sub + j
            actuator_into(fs, cmd, dtp, limit, tau, rate, fn)
            fs[:] = fn
            rk4_into(x, fs, wind[idx], wind_acc[idx], dtp, c, xn, k1, k2, k3, k4, xt, wt)
            x[:] = xn
        for i in range(12):
            out_x[k + 1, i] = x[i]


@nb.njit(cache=True)
def cost_of(xs, refs, mode, dt, scales, weights, ise, divergence, overshoot_weight):  # pragma: no cover
    """ITAE (``ise`` False) or ISE cost of one closed-loop run plus the overshoot penalty (module doc)."""
    n = refs.shape[0]
    total = 0.0
    t_step = np.zeros(3)
    size = np.zeros(3)
    over = np.zeros(3)
    penalty = 0.0
    for k in range(n):
        xk = xs[k + 1]
        for i in range(12):
            if not math.isfinite(xk[i]):
                return 1e9
        t = (k + 1) * dt
        if k > 0:
            for j in range(3):
                if refs[k, j] != refs[k - 1, j]:
                    t_step[j] = k * dt
                    penalty += weights[j] * over[j]
                    size[j] = refs[k, j] - refs[k - 1, j]
                    over[j] = 0.0
        y0 = xk[0] if mode == 0 else xk[6]
        e0 = refs[k, 0] - y0
        e1 = refs[k, 1] - xk[7]
        e2 = refs[k, 2] + xk[8]
        if abs(e0) > divergence * (1.0 if mode == 1 else 0.2) or abs(e1) > divergence or abs(e2) > divergence:
            return 1e9
        es = (e0 / scales[0], e1 / scales[1], e2 / scales[2])
        for j in range(3):
            if ise:
                total += weights[j] * es[j] * es[j] * dt
            else:
                total += weights[j] * (t - t_step[j]) * abs(es[j]) * dt
            if size[j] != 0.0:
                # error is ref - y: beyond the target when its sign is opposite to the step's
                o = -es[j] * scales[j] / size[j]
                if o > over[j]:
                    over[j] = o
    for j in range(3):
        penalty += weights[j] * over[j]
    return total + overshoot_weight * penalty


@nb.njit(cache=False, parallel=True)
def evaluate_batch(G, scen_x0, scen_f0, scen_mode, scen_refs, scen_wind, scen_wacc, scen_n, scen_dt, scen_nsub,
                   scen_scales, scen_weights, c, limit, tau, rate, ise, divergence, overshoot_weight, out_cost,
                   out_x, out_cmd):  # pragma: no cover - compiled
    """Closed loop of every (gains row of ``G``, scenario) pair in parallel.

    Scenario arrays are padded to the longest one (``scen_n`` control periods each). Writes the cost
    of each pair to ``out_cost`` ``(B, S)`` and its trajectory to ``out_x`` ``(B·S, n_max + 1, 12)``
    and ``out_cmd`` ``(B·S, n_max, 3)``.
    """
    b_count = G.shape[0]
    s_count = scen_x0.shape[0]
    for idx in nb.prange(b_count * s_count):
        b = idx // s_count
        s = idx % s_count
        n = scen_n[s]
        closed_loop_into(scen_x0[s], scen_f0[s], G[b], scen_mode[s], scen_refs[s, :n], scen_wind[s],
                         scen_wacc[s], scen_dt[s], scen_nsub[s], c, limit, tau, rate, out_x[idx, :n + 1],
                         out_cmd[idx, :n])
        out_cost[b, s] = cost_of(out_x[idx, :n + 1], scen_refs[s, :n], scen_mode[s], scen_dt[s], scen_scales[s],
                                 scen_weights[s], ise, divergence, overshoot_weight)


# ----------------------------------------------------------------------------------------------
# Python-side runners


@dataclass(frozen=True)
class ClosedLoopRun:
    """A closed-loop run at the control rate: states at the start of each period (and the final one)."""

    t_s: FloatArray
    """Time of each row of ``x``, s."""
    x: FloatArray
    """States, (n_control + 1, 12)."""
    force_cmd_body_n: FloatArray
    """Commanded force each period, (n_control, 3)."""
    refs: FloatArray
    """Reference rows (first, east, altitude, yaw, reference velocity NED), (n_control, 7)."""


class Plant:
    """The compiled plant + scenario arrays shared by the compiled and the Python closed loops."""

    def __init__(self, params: AirshipParams = THESIS_BLIMP) -> None:
        self.params = params
        self.model = AirshipModel(params)
        self.limit = np.asarray(params.force_limit_n, dtype=float)
        self.tau = float(params.motor_time_constant_s)
        self.rate = float(params.force_rate_limit_n_s)
        self._trims: dict[tuple[float, float, float, float], tuple[FloatArray, FloatArray]] = {}

    def start(self, scenario: Scenario) -> tuple[FloatArray, FloatArray]:
        """Initial state and motor force: hover trim (or the in-wind trim) at the start altitude."""
        alt = scenario.start_altitude_m
        if scenario.start_in_wind_trim:
            x0, f0 = wind_trim(self.model, scenario.wind_ned_m_s, alt,
                               (scenario.steps[0][1], scenario.steps[0][2]) if scenario.mode == "position" else (0, 0))
            return x0, f0
        key = (alt, 0.0, 0.0, 0.0)
        if key not in self._trims:
            h = hover_trim(self.model, altitude_m=alt)
            self._trims[key] = (h.x.copy(), h.u.copy())
        x0, f0 = self._trims[key]
        x0 = x0.copy()
        x0[11] = scenario.start_yaw_rad
        return x0, f0.copy()

    def wind_arrays(self, scenario: Scenario) -> tuple[FloatArray, FloatArray]:
        """Wind and wind acceleration at every physics step, world NED."""
        n = scenario.n_control * scenario.n_sub
        w = np.asarray(scenario.wind_ned_m_s, dtype=float)
        if scenario.wind_ramp_s <= 0.0:
            return np.tile(w, (n, 1)), np.zeros((n, 3))
        t = np.arange(n) * scenario.physics_dt_s
        frac = np.clip(t / scenario.wind_ramp_s, 0.0, 1.0)
        acc = np.where(t < scenario.wind_ramp_s, 1.0 / scenario.wind_ramp_s, 0.0)
        return frac[:, None] * w, acc[:, None] * w


def simulate_compiled(g: FloatArray, scenario: Scenario, plant: Plant | None = None) -> ClosedLoopRun:
    """One compiled closed-loop run of the gains vector ``g`` (as the tuner scores it)."""
    params = plant.params if plant is not None else THESIS_BLIMP
    return SwarmEvaluator([scenario], params).evaluate(np.asarray(g, dtype=float))[1][0][0]


def simulate_controller(controller: Controller, scenario: Scenario, plant: Plant | None = None,
                        results: list[ControlResult] | None = None) -> ClosedLoopRun:
    """The same closed loop with any :class:`controllers.base.Controller` stepped from Python.

    The plant advances with ``AirshipModel.simulate`` one control period at a time (motor state
    carried over); the controller sees :func:`controllers.base.estimate_from_state` of the truth
    with the wind at the start of the period. Each step's result is appended to ``results`` if given.
    """
    scenario.validate()
    plant = plant or Plant()
    x, f = plant.start(scenario)
    wind, wacc = plant.wind_arrays(scenario)
    n, n_sub, dt = scenario.n_control, scenario.n_sub, scenario.control_dt_s
    xs = np.empty((n + 1, 12))
    cmds = np.empty((n, 3))
    xs[0] = x
    for k in range(n):
        w = wind[k * n_sub]
        est = estimate_from_state(x, stamp_ns=round(k * dt * 1e9), wind_ned_m_s=w)
        res = controller.step(est, scenario.wire_reference(k * dt), dt)
        if not res.ok:
            raise RuntimeError(f"controller failed at t = {k * dt:.1f} s: {res.status}")
        if results is not None:
            results.append(res)
        cmds[k] = res.force_body_n
        sl = slice(k * n_sub, (k + 1) * n_sub)
        tr = plant.model.simulate(x, np.tile(res.force_body_n, (n_sub, 1)), scenario.physics_dt_s, motor_force0_n=f,
                                  wind_ned_m_s=wind[sl], wind_acc_ned_m_s2=wacc[sl])
        x = tr.x[-1].copy()
        f = tr.force_body_n[-1].copy()
        xs[k + 1] = x
    return ClosedLoopRun(np.arange(n + 1, dtype=float) * dt, xs, cmds, scenario.reference_array())


def run_cost(run: ClosedLoopRun, scenario: Scenario, cost: CostConfig = CostConfig()) -> float:
    """Cost of a run (the tuner's cost function, for runs made either way)."""
    mode = MODE_SPEED if scenario.mode == "speed" else MODE_POSITION
    return float(cost_of(run.x, run.refs, mode, scenario.control_dt_s, scenario.scales(),
                         np.asarray(scenario.weights, dtype=float), cost.kind == "ise", cost.divergence_m,
                         cost.overshoot_weight))


# ----------------------------------------------------------------------------------------------
# Step metrics


@dataclass(frozen=True)
class StepMetrics:
    """Response of one output to one reference step."""

    settling_time_s: float
    """Time after the step after which the output stays within the band of the step size (inf: never)."""
    overshoot_fraction: float
    """Largest excursion beyond the target, as a fraction of the step size."""
    steady_state_error: float
    """Mean absolute error over the last ``tail_s`` of the run (output units)."""


def step_metrics(t_s: FloatArray, y: FloatArray, t_step_s: float, y_from: float, y_to: float,
                 band: float = 0.02, tail_s: float = 5.0, t_end_s: float = math.inf) -> StepMetrics:
    """Settling time (to ``band`` of the step), overshoot and steady-state error of a step response
    between ``t_step_s`` and ``t_end_s`` (the next step, if any)."""
    size = y_to - y_from
    after = (t_s >= t_step_s) & (t_s < t_end_s)
    ta, ya = t_s[after], y[after]
    err = ya - y_to
    outside = np.abs(err) > band * abs(size)
    if not outside.any():
        settle = 0.0
    elif outside[-1]:
        settle = math.inf
    else:
        last = int(np.nonzero(outside)[0][-1])
        settle = float(ta[last + 1] - t_step_s)
    over = float(max(0.0, np.max((ya - y_to) * np.sign(size))) / abs(size)) if size != 0 else 0.0
    tail = ta >= ta[-1] - tail_s
    return StepMetrics(settle, over, float(np.mean(np.abs(err[tail]))))


# ----------------------------------------------------------------------------------------------
# The swarm


SCALAR_GAINS = {"roll_damping_n_s_rad": G_KROLL, "pitch_damping_n_s_rad": G_KPITCH,
                "pitch_stiffness_n_rad": G_KTHETA, "steering.hold_heading_share": G_TRACK_YAW + S_HOLD_P,
                "steering.lateral_share_wind": G_TRACK_YAW + S_LAT_WIND,
                "steering.crab_rad_per_m": G_TRACK_YAW + S_CRAB,
                "steering.wind_heading_share": G_TRACK_YAW + S_WIND_P,
                "steering.wind_heading_damping_share": G_TRACK_YAW + S_WIND_D}
"""PidConfig fields outside the loops that the tuner can search."""


def gain_index(name: str) -> int:
    """Index in the gains vector of a tunable gain (``"lateral.kp"`` or a :data:`SCALAR_GAINS` name)."""
    if name in SCALAR_GAINS:
        return SCALAR_GAINS[name]
    loop, _, term = name.partition(".")
    if loop not in LOOP_NAMES or term not in TERMS:
        raise ValueError(f"unknown gain {name!r}: use LOOP.TERM with LOOP in {LOOP_NAMES} and TERM in {TERMS}, "
                         f"or one of {sorted(SCALAR_GAINS)}")
    return _TERM_OFFSET[term] + LOOP_NAMES.index(loop)


@dataclass(frozen=True)
class GainBound:
    """One tuned gain (``"lateral.kp"``, ``"roll_damping_n_s_rad"``, ...) and its search interval."""

    name: str
    low: float
    high: float

    def validate(self) -> None:
        gain_index(self.name)
        require(0.0 <= self.low < self.high and math.isfinite(self.high),
                f"bounds of {self.name} must satisfy 0 <= low < high, got {self.low}, {self.high}")

    @property
    def index(self) -> int:
        return gain_index(self.name)


DEFAULT_BOUNDS: tuple[GainBound, ...] = (
    GainBound("lateral.kp", 0.1, 8.0),
    GainBound("lateral.ki", 0.0, 1.0),
    GainBound("lateral.kd", 0.0, 20.0),
    GainBound("along.kp", 0.1, 15.0),
    GainBound("along.ki", 0.0, 1.0),
    GainBound("along.kd", 0.0, 20.0),
    GainBound("altitude.kp", 0.1, 10.0),
    GainBound("altitude.ki", 0.0, 2.0),
    GainBound("altitude.kd", 0.0, 20.0),
    GainBound("heading.kd", 0.0, 40.0),
    GainBound("roll_damping_n_s_rad", 0.0, 20.0),
    GainBound("pitch_damping_n_s_rad", 0.0, 20.0),
)
"""Gains tuned by default (those the position-mode y-step exercises), with their intervals."""


@dataclass(frozen=True)
class PsoConfig:
    """Swarm settings."""

    particles: int = 30
    iterations: int = 50
    seed: int = 0
    inertia: float = 0.72
    cognitive: float = 1.49
    social: float = 1.49
    max_velocity_fraction: float = 0.2
    """Velocity clamp per dimension, as a fraction of its search interval."""
    cost: CostConfig = field(default_factory=CostConfig)
    bounds: tuple[GainBound, ...] = field(default_factory=lambda: DEFAULT_BOUNDS)

    def validate(self) -> None:
        require(self.particles >= 1, f"particles must be >= 1, got {self.particles}")
        require(self.iterations >= 0, f"iterations must be >= 0, got {self.iterations}")
        self.cost.validate()
        require(0.0 < self.max_velocity_fraction <= 1.0, "max_velocity_fraction must be in (0, 1]")
        require(len(self.bounds) >= 1, "bounds must name at least one gain")
        names = [b.name for b in self.bounds]
        require(len(set(names)) == len(names), "bounds name a gain twice")
        for b in self.bounds:
            b.validate()


@dataclass(frozen=True)
class PsoIteration:
    """Progress after one iteration."""

    iteration: int
    best_cost: float
    best_gains: dict[str, float]
    mean_cost: float


@dataclass(frozen=True)
class PsoResult:
    """Outcome of :func:`tune_pid`."""

    config: Any
    """The initial config with the best gains in place (a :class:`PidConfig`; :func:`pso_search`'s ``build``:
    whatever it makes)."""
    best_cost: float
    initial_cost: float
    best_gains: dict[str, float]
    history: list[PsoIteration]
    evaluations: int


class SwarmEvaluator:
    """Scores many gain vectors at once on a fixed set of scenarios (compiled, parallel)."""

    def __init__(self, scenarios: Sequence[Scenario], params: AirshipParams = THESIS_BLIMP,
                 cost: CostConfig = CostConfig()) -> None:
        if not scenarios:
            raise ValueError("need at least one scenario")
        cost.validate()
        self.plant = Plant(params)
        self.scenarios = tuple(scenarios)
        self.cost = cost
        s = len(scenarios)
        for sc in scenarios:
            sc.validate()
        n_max = max(sc.n_control for sc in scenarios)
        p_max = max(sc.n_control * sc.n_sub for sc in scenarios)
        self._x0 = np.zeros((s, 12))
        self._f0 = np.zeros((s, 3))
        self._mode = np.zeros(s, dtype=np.int64)
        self._refs = np.zeros((s, n_max, N_REF))
        self._wind = np.zeros((s, p_max, 3))
        self._wacc = np.zeros((s, p_max, 3))
        self._n = np.zeros(s, dtype=np.int64)
        self._dt = np.zeros(s)
        self._nsub = np.zeros(s, dtype=np.int64)
        self._scales = np.zeros((s, 3))
        self._weights = np.zeros((s, 3))
        for i, sc in enumerate(scenarios):
            self._x0[i], self._f0[i] = self.plant.start(sc)
            self._mode[i] = MODE_SPEED if sc.mode == "speed" else MODE_POSITION
            self._refs[i, :sc.n_control] = sc.reference_array()
            w, wa = self.plant.wind_arrays(sc)
            self._wind[i, :len(w)] = w
            self._wacc[i, :len(wa)] = wa
            self._n[i] = sc.n_control
            self._dt[i] = sc.control_dt_s
            self._nsub[i] = sc.n_sub
            self._scales[i] = sc.scales()
            self._weights[i] = sc.weights

    def evaluate(self, G: FloatArray) -> tuple[FloatArray, list[list[ClosedLoopRun]]]:
        """Cost per (row of ``G``, scenario) ``(B, S)`` and the runs, ``runs[b][s]``."""
        G = np.ascontiguousarray(np.atleast_2d(G), dtype=float)
        b, s = G.shape[0], len(self.scenarios)
        n_max = self._refs.shape[1]
        cost = np.empty((b, s))
        xs = np.zeros((b * s, n_max + 1, 12))
        cmds = np.zeros((b * s, n_max, 3))
        evaluate_batch(G, self._x0, self._f0, self._mode, self._refs, self._wind, self._wacc, self._n, self._dt,
                       self._nsub, self._scales, self._weights, self.plant.model.constants, self.plant.limit,
                       self.plant.tau, self.plant.rate, self.cost.kind == "ise", self.cost.divergence_m,
                       self.cost.overshoot_weight, cost, xs, cmds)
        runs = []
        for i in range(b):
            row = []
            for j, sc in enumerate(self.scenarios):
                n = sc.n_control
                k = i * s + j
                row.append(ClosedLoopRun(np.arange(n + 1, dtype=float) * sc.control_dt_s, xs[k, :n + 1], cmds[k, :n],
                                         self._refs[j, :n]))
            runs.append(row)
        return cost, runs

    def costs(self, G: FloatArray) -> FloatArray:
        """Total cost of each row of ``G`` (gains vectors) over the scenarios."""
        return self.evaluate(G)[0].sum(axis=1)


def config_with(config: PidConfig, bounds: Sequence[GainBound], values: FloatArray) -> PidConfig:
    """``config`` with the named gains set to ``values``."""
    changes: dict[str, object] = {name: getattr(config, name) for name in LOOP_NAMES}
    for b, v in zip(bounds, values, strict=True):
        if b.name.startswith("steering."):
            changes["steering"] = replace(changes.get("steering", config.steering),  # type: ignore[type-var]
                                          **{b.name.partition(".")[2]: float(v)})
        elif b.name in SCALAR_GAINS:
            changes[b.name] = float(v)
        else:
            loop, _, term = b.name.partition(".")
            changes[loop] = replace(changes[loop], **{term: float(v)})  # type: ignore[type-var]
    return replace(config, **changes)  # type: ignore[arg-type]


def tune_pid(scenarios: Sequence[Scenario], pso: PsoConfig | None = None, initial: PidConfig | None = None,
             params: AirshipParams = THESIS_BLIMP,
             progress: Callable[[PsoIteration], None] | None = None) -> PsoResult:
    """Particle-swarm search of the gains named in ``pso.bounds`` (others stay at ``initial``)."""
    pso = pso if pso is not None else PsoConfig()
    initial = initial if initial is not None else PidConfig()
    pso.validate()
    initial.validate()
    evaluator = SwarmEvaluator(scenarios, params, pso.cost)
    idx = np.array([b.index for b in pso.bounds])
    base = gains_vector(initial, params)

    def score(P: FloatArray) -> FloatArray:
        G = np.tile(base, (P.shape[0], 1))
        G[:, idx] = P
        return evaluator.costs(G)

    return pso_search(score, base[idx], pso, initial, progress)


def pso_search(score: Callable[[FloatArray], FloatArray], x_init: FloatArray, pso: PsoConfig, initial: Any,
               progress: Callable[[PsoIteration], None] | None = None,
               build: Callable[[FloatArray], Any] | None = None) -> PsoResult:
    """The swarm over ``pso.bounds``: ``score`` maps particle positions (n, d) to costs (n); particle 0 starts at
    ``x_init`` (clipped into the bounds). The result's config is ``build(best)`` or, without ``build``, the PID
    config ``initial`` with the best gains."""
    bounds = pso.bounds
    lo = np.array([b.low for b in bounds])
    hi = np.array([b.high for b in bounds])
    rng = np.random.default_rng(pso.seed)
    n, d = pso.particles, len(bounds)
    pos = lo + rng.random((n, d)) * (hi - lo)
    pos[0] = np.clip(x_init, lo, hi)
    vmax = pso.max_velocity_fraction * (hi - lo)
    vel = (rng.random((n, d)) * 2.0 - 1.0) * vmax
    cost = score(pos)
    evaluations = n
    initial_cost = float(cost[0])
    pbest, pbest_cost = pos.copy(), cost.copy()
    g = int(np.argmin(pbest_cost))
    gbest, gbest_cost = pbest[g].copy(), float(pbest_cost[g])
    history: list[PsoIteration] = []

    def gains_dict(v: FloatArray) -> dict[str, float]:
        return {b.name: float(x) for b, x in zip(bounds, v, strict=True)}

    for it in range(1, pso.iterations + 1):
        r1, r2 = rng.random((n, d)), rng.random((n, d))
        vel = pso.inertia * vel + pso.cognitive * r1 * (pbest - pos) + pso.social * r2 * (gbest - pos)
        vel = np.clip(vel, -vmax, vmax)
        pos = pos + vel
        # reflect at the bounds (and stop there)
        below, above = pos < lo, pos > hi
        pos = np.where(below, lo, np.where(above, hi, pos))
        vel = np.where(below | above, -0.5 * vel, vel)
        cost = score(pos)
        evaluations += n
        better = cost < pbest_cost
        pbest[better], pbest_cost[better] = pos[better], cost[better]
        g = int(np.argmin(pbest_cost))
        if pbest_cost[g] < gbest_cost:
            gbest, gbest_cost = pbest[g].copy(), float(pbest_cost[g])
        finite = cost[cost < DIVERGED_COST]
        rec = PsoIteration(it, gbest_cost, gains_dict(gbest), float(np.mean(finite)) if finite.size else math.inf)
        history.append(rec)
        if progress is not None:
            progress(rec)
    best = build(gbest) if build is not None else config_with(initial, bounds, gbest)
    return PsoResult(best, gbest_cost, initial_cost, gains_dict(gbest), history, evaluations)


# ----------------------------------------------------------------------------------------------
# Config file


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def pid_config_toml(config: PidConfig, header: Sequence[str] = (), table: str = "") -> str:
    """TOML text of a whole :class:`PidConfig`: top-level keys (``blimp.config.load_toml(PidConfig, path)``
    reads it back), or under ``[table]`` (``table="gcs.pid"``: a ground-station file, ``blimp gcs --config``)."""
    lines = [f"# {h}" for h in header]
    if table:
        lines.append(f"[{table}]")
    prefix = f"{table}." if table else ""
    tables: list[tuple[str, object]] = []
    for f in fields(config):
        v = getattr(config, f.name)
        if is_dataclass(v):
            tables.append((f.name, v))
        else:
            lines.append(f"{f.name} = {_toml_value(v)}")
    for name, sub in tables:
        lines.append("")
        lines.append(f"[{prefix}{name}]")
        for f in fields(sub):  # type: ignore[arg-type]
            lines.append(f"{f.name} = {_toml_value(getattr(sub, f.name))}")
    return "\n".join(lines) + "\n"


def score_controller(config: PidConfig, scenarios: Sequence[Scenario], cost: CostConfig = CostConfig(),
                     params: AirshipParams = THESIS_BLIMP) -> float:
    """Cost of a config, stepped through the Python :class:`PidController` (an independent re-score)."""
    plant = Plant(params)
    total = 0.0
    for sc in scenarios:
        run = simulate_controller(PidController(config, params), sc, plant)
        total += run_cost(run, sc, cost)
    return total
