"""Design review of an MPC, like MATLAB's ``review(mpc)``: run on demand and before the ground station
accepts a controller.

``review(controller_or_config) -> ReviewReport``. Each check has a name (MATLAB's where one exists),
a status (``pass`` / ``warn`` / ``fail``), the numbers it is based on and a message:

* **MPC object creation**: the configuration validates and the controller builds.
* **Weights**: no negative weights, outputs weighted, every move weighted (else the Hessian is singular).
* **QP Hessian matrix validity**: the condensed Hessian of every design is positive definite and
  reasonably conditioned (smallest eigenvalue, condition number).
* **Closed-loop internal stability**: eigenvalues of the controller alone (observer, disturbance
  estimate, input integrator) with the unconstrained MPC law; the offset-free integrators sit at 1.
* **Closed-loop nominal stability**: eigenvalues of the unconstrained MPC law with the observer on
  the linear model of each operating point; modes no input can move (north in speed mode, the
  conserved lateral/yaw combination at hover) are counted and excluded, the rest must be inside the
  unit circle.
* **Closed-loop steady-state gains**: simulated on the linear model, a step of each reference
  reaches its target (unit gain where the target is reachable) and a constant input disturbance
  leaves no output error (offset-free). Not the turning designs (``heading.turn_first_rad``): they
  run only until the nose is round (and off the wind no heading is a steady state).
* **Detectability**: rank test of the disturbance-augmented model at every operating point.
* **Hard MV constraints**: force limits positive, the hover trim inside them (fail), every scheduled trim
  inside them (warn: a head wind the model cannot hold station in; with margin).
* **Other hard constraints**: move limits can reach the trims within the control horizon.
* **Soft constraints**: bounds consistent, trims inside them, the slack penalty large against the
  output weights and exact (linear term).
* **Operating points**: trims converged, the schedule covers the speed range without big gaps.
* **Memory size for MPC data**: bytes held by all designs and observers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from blimp.frames import FloatArray
from blimp.model import N_INPUTS, N_STATES
from blimp.params import THESIS_BLIMP, AirshipParams
from controllers.mpc import Design, LinearMpc, MpcConfig
from controllers.mpc.design import detectability_rank

PASS, WARN, FAIL = "pass", "warn", "fail"
GAIN_TOL = 0.02
"""Largest steady-state output error after a reference step, relative to the step (the hover lateral
channel, a 400 s mode the tail can barely move, ends about 1 % short on the linear model)."""


@dataclass
class Check:
    """One review item."""

    name: str
    status: str
    message: str
    numbers: dict[str, Any] = field(default_factory=dict)


@dataclass
class ReviewReport:
    """The review of one MPC design."""

    checks: list[Check]

    @property
    def ok(self) -> bool:
        """No check failed (warnings allowed)."""
        return all(c.status != FAIL for c in self.checks)

    def check(self, name: str) -> Check:
        """The check called ``name``."""
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    @property
    def failed(self) -> list[str]:
        return [c.name for c in self.checks if c.status == FAIL]

    def format(self) -> str:
        """A readable table (one line per check, then its numbers)."""
        width = max(len(c.name) for c in self.checks)
        lines = [f"MPC design review: {'PASS' if self.ok else 'FAIL'}"
                 f" ({sum(c.status == PASS for c in self.checks)} pass, {sum(c.status == WARN for c in self.checks)} "
                 f"warn, {sum(c.status == FAIL for c in self.checks)} fail)"]
        for c in self.checks:
            lines.append(f"  {c.name:<{width}}  {c.status.upper():<4}  {c.message}")
            if c.numbers:
                nums = ", ".join(f"{k}={_fmt(v)}" for k, v in c.numbers.items())
                lines.append(f"  {'':<{width}}        {nums}")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "checks": [{"name": c.name, "status": c.status, "message": c.message,
                                           "numbers": {k: _jsonable(v) for k, v in c.numbers.items()}}
                                          for c in self.checks]}


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v


# ----------------------------------------------------------------------------------------------
# The unconstrained MPC law as a linear system (for the stability and gain checks)


def controller_matrices(ctrl: LinearMpc, i: int, mode: str, yaw_free: bool = False) -> dict[str, FloatArray]:
    """Linear controller of design ``(i, mode)`` with the constraints inactive (``yaw_free``: the
    position mode without a heading preference).

    State ``z = [x̂⁻ (12); d̂ (nd); u_prev (3)]`` in deviations from the trim, measurement ``y = x``
    (deviation), reference ``r`` (output deviation): ``z⁺ = Mz z + My y + Mr r``,
    ``u = Nz z + Ny y + Nr r`` (the deviation force applied this step).
    """
    d: Design = ctrl._design(i, mode)
    pt = ctrl._ctx(i)
    n, m = N_STATES, N_INPUTS
    nd = pt.Bdist.shape[1]
    L = pt.obs.L
    Lx, Ld = L[:n], L[n:]
    Ad, Bd, Bdist = pt.op.disc.Ad, pt.op.disc.Bd, pt.Bdist
    Hinv = np.linalg.inv(d.H)
    T = d.T_free_yaw if yaw_free else (d.T_turn if mode == "turn" else d.T)  # as LinearMpc.step picks it

    def law(z: FloatArray, y: FloatArray, r: FloatArray) -> tuple[FloatArray, FloatArray]:
        xp, dp, up = z[:n], z[n:n + nd], z[n + nd:]
        innov = y - xp
        xh = xp + Lx @ innov
        dh = dp + Ld @ innov
        xi0 = np.concatenate([xh, up])
        ss = T @ np.concatenate([-(Bdist @ dh), r, d.W.T @ xi0])
        eps0 = xi0 - ss
        rho = d.C @ ss[:n] - r
        c = -Hinv @ (d.F_e @ eps0 + d.F_r @ rho)
        u = up + (-d.K @ eps0 + c[:m])
        return np.concatenate([Ad @ xh + Bd @ u + Bdist @ dh, dh, u]), u

    nz, ny = n + nd + m, d.ny
    zero_z, zero_y, zero_r = np.zeros(nz), np.zeros(n), np.zeros(ny)
    out = {"Mz": np.zeros((nz, nz)), "My": np.zeros((nz, n)), "Mr": np.zeros((nz, ny)),
           "Nz": np.zeros((m, nz)), "Ny": np.zeros((m, n)), "Nr": np.zeros((m, ny))}
    for j in range(nz):
        e = zero_z.copy()
        e[j] = 1.0
        out["Mz"][:, j], out["Nz"][:, j] = law(e, zero_y, zero_r)
    for j in range(n):
        e = zero_y.copy()
        e[j] = 1.0
        out["My"][:, j], out["Ny"][:, j] = law(zero_z, e, zero_r)
    for j in range(ny):
        e = zero_r.copy()
        e[j] = 1.0
        out["Mr"][:, j], out["Nr"][:, j] = law(zero_z, zero_y, e)
    out.update({"Ad": Ad, "Bd": Bd, "C": d.C})
    return out


def closed_loop(cm: dict[str, FloatArray]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Plant ``x⁺ = A x + B (u + d)`` in closed loop: ``[x; z]⁺ = Acl [x; z] + Br r + Bw d``."""
    A, B = cm["Ad"], cm["Bd"]
    n, nz = A.shape[0], cm["Mz"].shape[0]
    Acl = np.zeros((n + nz, n + nz))
    Acl[:n, :n] = A + B @ cm["Ny"]
    Acl[:n, n:] = B @ cm["Nz"]
    Acl[n:, :n] = cm["My"]
    Acl[n:, n:] = cm["Mz"]
    Br = np.vstack([B @ cm["Nr"], cm["Mr"]])
    Bw = np.vstack([B, np.zeros((nz, B.shape[1]))])
    return Acl, Br, Bw


def _structural_marginal(d: Design) -> int:
    """Modes no force can move: the free north (speed mode) and the conserved quantities."""
    return len(d.free) + d.W.shape[1]


# ----------------------------------------------------------------------------------------------
# The review


def review(target: LinearMpc | MpcConfig, params: AirshipParams = THESIS_BLIMP,
           max_designs: int | None = None) -> ReviewReport:
    """Review an MPC (or the design a configuration would build). ``max_designs`` limits the
    closed-loop checks to that many designs (heading-scheduled copies are skipped first)."""
    checks: list[Check] = []
    cfg = target.config if isinstance(target, LinearMpc) else target
    ctrl: LinearMpc | None = target if isinstance(target, LinearMpc) else None
    checks.append(_check_weights(cfg))
    checks.append(_check_soft(cfg))
    if ctrl is None:
        try:
            cfg.validate()
            ctrl = LinearMpc(cfg, params)
            checks.insert(0, Check("MPC object creation", PASS, "configuration valid, controller built",
                                   {"designs": len(ctrl.designs)}))
        except Exception as exc:  # the review reports every failure instead of raising
            checks.insert(0, Check("MPC object creation", FAIL, f"{type(exc).__name__}: {exc}"))
            return ReviewReport(checks)
    else:
        ctrl.build_all()
        checks.insert(0, Check("MPC object creation", PASS, "controller built", {"designs": len(ctrl.designs)}))
    keys = sorted(ctrl.designs, key=lambda k: (ctrl._specs[k[0]][2] != 0.0, k[0], k[1]))
    if max_designs is not None:
        keys = keys[:max_designs]
    checks.append(_check_hessian(ctrl))
    checks.extend(_check_closed_loop(ctrl, keys))
    checks.append(_check_detectability(ctrl))
    checks.append(_check_hard_mv(ctrl))
    checks.append(_check_other_hard(ctrl))
    checks.append(_check_soft_trims(ctrl))
    checks.append(_check_operating_points(ctrl))
    checks.append(_check_memory(ctrl))
    return ReviewReport(checks)


def _check_weights(cfg: MpcConfig) -> Check:
    groups = {"speed_output_weights": cfg.speed_output_weights, "position_output_weights": cfg.position_output_weights,
              "move_weights": cfg.move_weights, "state_weights": cfg.state_weights, "input_weight": (cfg.input_weight,)}
    bad = {k: v for k, v in groups.items() if any((not math.isfinite(x)) or x < 0 for x in v)}
    nums = {"min_output_weight": float(min(*cfg.speed_output_weights, *cfg.position_output_weights)),
            "min_move_weight": float(min(cfg.move_weights))}
    if bad:
        return Check("Weights", FAIL, f"negative or non-finite weights: {bad}", nums)
    if min(cfg.move_weights) <= 0:
        return Check("Weights", FAIL, "a zero move weight makes the QP Hessian singular", nums)
    if max(cfg.speed_output_weights) == 0 or max(cfg.position_output_weights) == 0:
        return Check("Weights", FAIL, "no output is weighted", nums)
    ratio = max(*cfg.speed_output_weights, *cfg.position_output_weights) / min(cfg.move_weights)
    nums["output_to_move_ratio"] = float(ratio)
    if ratio > 1e4:
        return Check("Weights", WARN, "moves nearly free: deadbeat-like and ill-conditioned", nums)
    return Check("Weights", PASS, "weights non-negative, every move weighted", nums)


def _check_soft(cfg: MpcConfig) -> Check:
    lo, hi = list(cfg.speed_output_min), list(cfg.speed_output_max)
    alo, ahi = cfg.position_altitude_bounds_m
    nums: dict[str, Any] = {"slack_weight": cfg.slack_weight, "slack_weight_linear": cfg.slack_weight_linear}
    bad = [i for i, (a, b) in enumerate(zip(lo, hi, strict=True)) if not a < b]
    if bad or not alo < ahi:
        return Check("Soft constraints", FAIL, f"infeasible soft bounds (min >= max): speed outputs {bad}, "
                     f"altitude {(alo, ahi)}", nums)
    if not cfg.slack_weight > 0:
        return Check("Soft constraints", FAIL, "slack weight must be > 0", nums)
    wmax = max(*cfg.speed_output_weights, *cfg.position_output_weights) ** 2
    nums["slack_to_output_weight"] = cfg.slack_weight / max(wmax, 1e-12)
    if nums["slack_to_output_weight"] < 1e3:
        return Check("Soft constraints", WARN, "slack penalty small against the output weights: bounds will be "
                     "violated cheaply", nums)
    if cfg.slack_weight_linear <= 0:
        return Check("Soft constraints", WARN, "no linear slack penalty: the soft bounds are not exact", nums)
    return Check("Soft constraints", PASS, "bounds consistent, slack penalty large and exact", nums)


def _check_hessian(ctrl: LinearMpc) -> Check:
    mins, conds = [], []
    for d in ctrl.designs.values():
        ev = np.linalg.eigvalsh(0.5 * (d.H + d.H.T))
        mins.append(float(ev[0]))
        conds.append(float(ev[-1] / ev[0]) if ev[0] > 0 else math.inf)
    nums = {"min_eigenvalue": min(mins), "max_condition_number": max(conds), "designs": len(mins)}
    if min(mins) <= 0:
        return Check("QP Hessian matrix validity", FAIL, "Hessian not positive definite", nums)
    if max(conds) > 1e12:
        return Check("QP Hessian matrix validity", FAIL, "Hessian numerically singular for OSQP (cond > 1e12)", nums)
    if max(conds) > 1e8:
        return Check("QP Hessian matrix validity", WARN, "Hessian ill-conditioned (cond > 1e8): OSQP will be slow "
                     "and inaccurate", nums)
    return Check("QP Hessian matrix validity", PASS, "positive definite, well conditioned", nums)


def _check_closed_loop(ctrl: LinearMpc, keys: list[tuple[int, str]]) -> list[Check]:
    internal, nominal, marginal_bad = [], [], []
    gain_err: list[float] = []
    dist_err: list[float] = []
    slowest: list[float] = []
    heading_gain_err: list[float] = []
    yaw_gains: list[tuple[float, float]] = []
    for key in keys:
        i, mode = key
        d = ctrl.designs[key]
        cm = controller_matrices(ctrl, i, mode)
        internal.append(float(np.max(np.abs(np.linalg.eigvals(cm["Mz"])))))
        Acl, Br, Bw = closed_loop(cm)
        ev = np.linalg.eigvals(Acl)
        mags = np.abs(ev)
        k = _structural_marginal(d)
        order = np.argsort(np.abs(ev - 1.0))
        structural = order[:k]
        if k and np.max(np.abs(ev[structural] - 1.0)) > 1e-6:
            marginal_bad.append(key)
        rest = np.delete(mags, structural)
        nominal.append(float(rest.max()) if rest.size else 0.0)
        slowest.append(float(-ctrl.dt_s / math.log(rest.max())) if rest.size and 0 < rest.max() < 1 else math.inf)
        if mode == "turn":  # runs only until the nose is round: judged for stability, not for its targets
            continue
        ge, de, yg = _steady_state_errors(ctrl, d, cm, Acl, Br, Bw)
        (gain_err if ctrl._specs[i][2] == 0.0 else heading_gain_err).append(ge)
        if mode == "position":
            yaw_gains.append((ctrl._specs[i][1], round(yg, 3)))
        dist_err.append(de)
    out = []
    imax = max(internal)
    msg = ("controller poles inside or on the unit circle (integrators of the offset-free estimate at 1)"
           if imax <= 1 + 1e-6 else "controller alone is unstable (acceptable only if the closed loop is stable)")
    out.append(Check("Closed-loop internal stability", PASS if imax <= 1 + 1e-6 else WARN, msg,
                     {"max_controller_pole": imax, "designs": len(keys)}))
    nmax = max(nominal)
    nums_n: dict[str, Any] = {"max_closed_loop_pole": nmax, "slowest_time_constant_s": max(slowest),
                              "designs": len(keys)}
    if marginal_bad:
        out.append(Check("Closed-loop nominal stability", FAIL,
                         f"marginal modes not where expected in {marginal_bad[:3]}", nums_n))
    elif nmax >= 1.0:
        worst = keys[int(np.argmax(nominal))]
        out.append(Check("Closed-loop nominal stability", FAIL, f"unstable closed loop at {_key_name(ctrl, worst)}",
                         nums_n))
    elif nmax > 0.9999:
        out.append(Check("Closed-loop nominal stability", WARN, "stable but very slow modes", nums_n))
    else:
        out.append(Check("Closed-loop nominal stability", PASS, "unconstrained MPC + observer stable at every "
                         "operating point (uncontrollable integrators excluded)", nums_n))
    g, de = max(gain_err, default=0.0), max(dist_err)
    g = g if math.isfinite(g) else math.inf
    de = de if math.isfinite(de) else math.inf
    hg = max(heading_gain_err, default=0.0)
    nums: dict[str, Any] = {"max_reference_error": g, "max_offset_under_disturbance": de, "designs": len(keys),
                            "heading_copies_max_reference_error": hg, "position_mode_yaw_gain": yaw_gains}
    if g >= GAIN_TOL or de >= GAIN_TOL:
        out.append(Check("Closed-loop steady-state gains", FAIL, "steady-state error on the linear model", nums))
    elif hg >= GAIN_TOL:
        out.append(Check("Closed-loop steady-state gains", WARN, "unit gain and no offset at every trim heading; the "
                         "heading-scheduled hover copies hold a forward-speed step only for minutes (flying crabbed at "
                         "hover drifts the conserved lateral/yaw quantity)", nums))
    else:
        out.append(Check("Closed-loop steady-state gains", PASS, "unit gain to reachable targets; a constant "
                         "input disturbance leaves no offset", nums))
    return out


def _key_name(ctrl: LinearMpc, key: tuple[int, str]) -> str:
    _, V, yaw = ctrl._specs[key[0]]
    return f"{V} m/s, heading {math.degrees(yaw):.0f} deg, {key[1]} mode"


def _sum_of_powers(A: FloatArray, B: FloatArray, doublings: int) -> FloatArray:
    """``Σ_{j < 2^k} A^j B`` by doubling (the response after ``2^k`` steps of a constant input)."""
    S = B.copy()
    P = A.copy()
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(doublings):
            S = S + P @ S
            P = P @ P
    return np.nan_to_num(S, nan=np.inf)


def _steady_state_errors(ctrl: LinearMpc, d: Design, cm: dict[str, FloatArray], Acl: FloatArray, Br: FloatArray,
                         Bw: FloatArray, doublings: int = 18) -> tuple[float, float, float]:
    """On the linear closed loop, after ``2^18`` steps (7 h: past the slowest hover mode): the largest
    output error after a step of each reference (relative to the step), the offset left by a constant
    input disturbance (m or m/s), and the yaw gain of the position mode. The heading is a preference
    the physics holds only in part (off the wind no trim exists; at hover it is tied to the lateral
    position), so position steps are checked with the heading free, as the controller runs them."""
    n = N_STATES
    size = 0.1
    outs = [0, 1, 2]
    if d.mode == "position":
        i = next(k for k, v in ctrl.designs.items() if v is d)[0]
        cm_free = controller_matrices(ctrl, i, "position", yaw_free=True)
        A_f, Br_f, _ = closed_loop(cm_free)
        resp_r = _sum_of_powers(A_f, Br_f, doublings)[:n]
        resp_yaw = _sum_of_powers(Acl, Br, doublings)[:n]
        r = np.zeros(d.ny)
        r[3] = size
        with np.errstate(over="ignore", invalid="ignore"):
            yaw_gain = float((cm["C"] @ resp_yaw @ r)[3] / size)
    else:
        resp_r = _sum_of_powers(Acl, Br, doublings)[:n]
        yaw_gain = 1.0
    C = cm["C"]
    gain_err = 0.0
    for j in outs:
        r = np.zeros(d.ny)
        r[j] = size
        with np.errstate(over="ignore", invalid="ignore"):
            y = (C @ resp_r @ r)[outs]
        gain_err = max(gain_err, float(np.max(np.abs(y - r[outs]))) / size)
    resp_w = _sum_of_powers(Acl, Bw, doublings)[:n]
    with np.errstate(over="ignore", invalid="ignore"):
        dist_err = float(np.max(np.abs((C @ resp_w @ np.array([0.2, 0.2, 0.2]))[outs])))
    return gain_err, dist_err, yaw_gain


def _check_detectability(ctrl: LinearMpc) -> Check:
    ranks = []
    for i, op in enumerate(ctrl.ops):
        if op is None:
            continue
        nd = ctrl.Bdist[i].shape[1]
        rank, need = detectability_rank(op.disc.Ad, ctrl.Bdist[i], np.eye(N_STATES), np.zeros((N_STATES, nd)))
        ranks.append((rank, need))
    short = [r for r in ranks if r[0] < r[1]]
    nums = {"rank": min(r[0] for r in ranks), "needed": ranks[0][1], "operating_points": len(ranks),
            "disturbance_model": ctrl.config.disturbance_model}
    if short:
        return Check("Detectability", FAIL, "disturbance-augmented model not detectable", nums)
    return Check("Detectability", PASS, "rank [[I-A, -Bd], [C, Cd]] = n + nd at every operating point", nums)


def _check_hard_mv(ctrl: LinearMpc) -> Check:
    lim = ctrl.limit
    ratios = [float(np.max(np.abs(op.u) / lim)) for op in ctrl.ops if op is not None]
    worst = int(np.argmax(ratios))
    nums = {"force_limit_n": lim.tolist(), "max_trim_over_limit": ratios[worst],
            "worst_point_m_s": ctrl._specs[worst][1]}
    if np.any(lim <= 0) or not np.all(np.isfinite(lim)):
        return Check("Hard MV constraints", FAIL, "force limits must be finite and > 0", nums)
    over = sorted(ctrl._specs[i][1] for i, r in enumerate(ratios) if r > 1.0)
    nums["untrimmable_from_m_s"] = over[0] if over else None
    if over and over[0] <= 0.0:
        return Check("Hard MV constraints", FAIL, "trim force outside the hard limits at hover: "
                     "the bounds conflict with the equilibrium", nums)
    if over:  # the top of the schedule: a wind this model cannot hold station in, whatever the controller
        return Check("Hard MV constraints", WARN, f"no trim inside the hard limits from {over[0]:g} m/s head wind: "
                     "this model holds station only below it", nums)
    if ratios[worst] > 0.9:
        return Check("Hard MV constraints", WARN, "trim force within 10 % of a limit: little authority left", nums)
    return Check("Hard MV constraints", PASS, "every trim force inside the hard limits", nums)


def _check_other_hard(ctrl: LinearMpc) -> Check:
    cfg = ctrl.config
    if not math.isfinite(cfg.move_limit_n):
        return Check("Other hard constraints", PASS, "no move limits (only the force bounds are hard)",
                     {"move_limit_n": cfg.move_limit_n})
    reach = cfg.move_limit_n * cfg.control_horizon
    need = max(float(np.max(np.abs(op.u))) for op in ctrl.ops if op is not None)
    nums = {"move_limit_n": cfg.move_limit_n, "reach_in_control_horizon_n": reach, "largest_trim_force_n": need}
    if reach < need:
        return Check("Other hard constraints", WARN,
                     "move limit cannot reach the trim force within the control horizon", nums)
    return Check("Other hard constraints", PASS, "move limits consistent with the force bounds", nums)


def _check_soft_trims(ctrl: LinearMpc) -> Check:
    cfg = ctrl.config
    lo, hi = np.asarray(cfg.speed_output_min), np.asarray(cfg.speed_output_max)
    outside = []
    for i, op in enumerate(ctrl.ops):
        if op is None or "speed" not in cfg.modes:
            continue
        y = np.array([op.x[0], 0.0, cfg.trim_altitude_m])
        if np.any(y < lo) or np.any(y > hi):
            outside.append(ctrl._specs[i][1])
    nums = {"soft_rows_per_mode": {m: int(ctrl._design(ctrl._group_base[0], m).layout.y_rows.size) for m in cfg.modes}}
    if outside:
        return Check("Soft constraint settings", WARN,
                     f"trims outside the soft output bounds at {sorted(set(outside))} m/s (those points always pay "
                     "the slack)", nums)
    return Check("Soft constraint settings", PASS, "every trim inside the soft output bounds", nums)


def _check_operating_points(ctrl: LinearMpc) -> Check:
    speeds = sorted({V for _, V, _ in ctrl._specs})
    residual = max(op.residual for op in ctrl.ops if op is not None)
    gaps = np.diff(speeds) if len(speeds) > 1 else np.zeros(1)
    nums = {"airspeeds_m_s": speeds, "max_trim_residual": residual, "largest_gap_m_s": float(np.max(gaps)),
            "points": len(ctrl._specs)}
    if residual > 1e-6:
        return Check("Operating points", FAIL, "a trim did not converge", nums)
    if float(np.max(gaps)) > 2.5:
        return Check("Operating points", WARN, "large gap between scheduled operating points", nums)
    return Check("Operating points", PASS, "trims converged; schedule covers the speed range", nums)


def _check_memory(ctrl: LinearMpc) -> Check:
    b = ctrl.memory_bytes()
    nums = {"bytes": b, "megabytes": b / 1e6}
    if b > 1e9:
        return Check("Memory size for MPC data", FAIL, "MPC data above 1 GB", nums)
    if b > 256e6:
        return Check("Memory size for MPC data", WARN, "MPC data above 256 MB", nums)
    return Check("Memory size for MPC data", PASS, "MPC data size fine", nums)


__all__ = ["FAIL", "PASS", "WARN", "Check", "ReviewReport", "closed_loop", "controller_matrices", "review"]
