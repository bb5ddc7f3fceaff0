"""``blimp bench controllers``: step time of every controller in a closed loop against its own QP solve
time, the MPCs' QPs through a second solver (DAQP against OSQP on the same QPs), and the MPC's QP
through cvxpy (parameters, DPP, OSQP backend) as the peer a user would otherwise write.

One closed-loop run on the nonlinear model (compiled RK4, 10 substeps per 0.1 s control period):
forward flight at 1 m/s (speed mode), then a 1 m y step at hover, then holding a point (position
mode). Every controller sees the same references; each step is timed around ``step()`` (the bench is a
tool, so it reads the clock; the controllers do not). In the same run, after each linear-MPC step,
the identical QP (same operating point, same parameters) is solved by cvxpy: a sparse formulation
with the predicted states as variables, parameterised so cvxpy compiles it once per design (DPP), and
OSQP as its solver with the MPC's settings, warm-started. The first moves of both are compared.

Step against solve: each controller's step median and p99 beside its solver's own reported time
(OSQP's ``info.solve_time``, DAQP's ``solve_time``), and their ratio (the Python around the solver).
Second solver: every QP the MPC and the TV-MPC solved in the loop (their vectors, and for the TV-MPC
the matrices of that step) is replayed after the run, in order, through a fresh OSQP and a fresh DAQP
instance per design, each warm-started from its own previous solve as in the controller; both are
timed the same way (wall time of the update and the solve, and the solver's own time), and their
solutions compared. With ``daqp`` installed the MPC and the TV-MPC also fly the loop with
``solver = "daqp"`` (``mpc_daqp``, ``tvmpc_daqp``).

``run_controller_bench(...) -> dict`` and ``format_report(dict) -> str`` are the API (the emulator's
``bench`` subcommand can dispatch to them); ``add_parser``/``run`` make a command of it.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import gc
import importlib
import importlib.util
import json
import math
import os
import platform
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from blimp.linearize import hover_trim
from blimp.model import AirshipModel
from blimp.params import THESIS_BLIMP
from blimp.wire import Reference
from controllers.base import Controller, estimate_from_state, position_reference, speed_reference
from controllers.mpc import Design, LinearMpc, MpcConfig, TimeVaryingMpc
from controllers.mpc.qp import make_solver

TARGETS = {"mpc_median_ms": 0.25, "mpc_p99_ms": 1.0, "peer_ratio": 40.0, "tvmpc_median_ms": 3.0,
           "mpc_step_over_solve": 3.0}


# ----------------------------------------------------------------------------------------------
# Process setting: one BLAS thread (small matrices; threads only contend on a 2-core machine)


@contextlib.contextmanager
def blas_threads(n: int) -> Iterator[bool]:
    """Limit OpenBLAS to ``n`` threads for the block (yields whether a library was found)."""
    libs = []
    try:
        with open("/proc/self/maps") as fh:
            paths = {line.split()[-1] for line in fh if "openblas" in line.lower() and ".so" in line}
    except OSError:
        paths = set()
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in ("scipy_openblas_", "openblas_"):
            for suffix in ("64_", ""):
                setter = getattr(lib, f"{prefix}set_num_threads{suffix}", None)
                getter = getattr(lib, f"{prefix}get_num_threads{suffix}", None)
                if setter is not None and getter is not None:
                    getter.restype = ctypes.c_int
                    libs.append((setter, int(getter())))
                    break
            else:
                continue
            break
    for setter, _ in libs:
        setter(ctypes.c_int(n))
    try:
        yield bool(libs)
    finally:
        for setter, old in libs:
            setter(ctypes.c_int(old))


# ----------------------------------------------------------------------------------------------
# The cvxpy peer


class CvxpyPeer:
    """The QP of one MPC design written the way a cvxpy user would (sparse, parameterised)."""

    def __init__(self, design: Design) -> None:
        import cvxpy as cp

        cfg = design.cfg
        N, M, m = cfg.prediction_horizon, cfg.control_horizon, 3
        nx = design.n_xi
        Phi, B, K = design.Phi, design.B_xi, design.K
        self.eps0 = cp.Parameter(nx)
        self.rho = cp.Parameter(design.ny)
        self.u_ss = cp.Parameter(m)
        self.y_ss = cp.Parameter(design.ny)
        self.c = cp.Variable((M, m))
        E = cp.Variable((N + 1, nx))
        lay = design.layout
        s = cp.Variable(max(lay.n_slack, 1), nonneg=True)
        cons = [E[0] == self.eps0]
        cost = 0
        Q = _psd(design.Q_xi)
        QN = _psd(design.Q_xi + design.Q_N)
        R = design.R
        lin = design.C_xi.T @ design.Q_y
        Eu = np.hstack([np.zeros((m, nx - m)), np.eye(m)])
        lim = np.asarray(cfg.force_limit_n)
        ylo, yhi = design.output_bounds()
        stages = set(int(k) for k in lay.y_stage)
        for k in range(N):
            ck = self.c[k] if k < M else np.zeros(m)
            cons.append(E[k + 1] == Phi @ E[k] + B @ ck)
            du = -K @ E[k] + ck
            cost += 0.5 * cp.quad_form(du, R)
            if k < M:
                u_abs = self.u_ss + (Eu - K) @ E[k] + ck
                cons += [u_abs <= lim, u_abs >= -lim]
        for k in range(1, N + 1):
            cost += 0.5 * cp.quad_form(E[k], QN if k == N else Q) + (lin @ self.rho) @ E[k]
            if k in stages:
                y = self.y_ss + design.C_xi @ E[k]
                for i in range(design.ny):
                    if math.isfinite(yhi[i]):
                        cons.append(y[i] <= yhi[i] + s[0])
                    if math.isfinite(ylo[i]):
                        cons.append(y[i] >= ylo[i] - s[0])
        if lay.n_slack:
            cost += 0.5 * cfg.slack_weight * cp.sum_squares(s) + cfg.slack_weight_linear * cp.sum(s)
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        self.settings = {"eps_abs": cfg.osqp.eps_abs, "eps_rel": cfg.osqp.eps_rel, "max_iter": cfg.osqp.max_iter,
                         "polish": cfg.osqp.polish}
        self._cp = cp
        self.inaccurate = 0
        assert self.problem.is_dpp()

    def solve(self, qp: dict[str, Any]) -> tuple[np.ndarray, float]:
        """Solve for the MPC's parameters this step; returns (first move c_0, wall time s)."""
        eps = qp["eps_vec"]
        self.eps0.value = eps[: self.eps0.shape[0]]
        self.rho.value = qp["rho"]
        self.u_ss.value = qp["u_ss_abs"]
        self.y_ss.value = qp["y_ss_abs"]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # cvxpy warns on OSQP's "solved inaccurate"; counted instead
            t0 = time.perf_counter()
            self.problem.solve(solver=self._cp.OSQP, warm_start=True, **self.settings)
            dt = time.perf_counter() - t0
        if self.problem.status != "optimal":
            self.inaccurate += 1
        c = self.c.value
        return (np.full(3, np.nan) if c is None else np.asarray(c[0])), dt


def _psd(Q: np.ndarray) -> np.ndarray:
    Q = 0.5 * (Q + Q.T)
    w, V = np.linalg.eigh(Q)
    return np.asarray((V * np.maximum(w, 0.0)) @ V.T)


# ----------------------------------------------------------------------------------------------
# The closed-loop run


def _reference(t: float, duration: float, x: np.ndarray, hold: list[float]) -> Reference:
    if t < duration / 3:
        return speed_reference(1.0, 0.0, 1.0)
    if t < 2 * duration / 3:
        return speed_reference(0.0, 1.0, 1.0)
    if not hold:
        hold.extend([float(x[6]), float(x[7])])
    return position_reference(hold[0], hold[1], 1.0)


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values) * 1e3
    if a.size == 0:
        return {"median": math.nan, "p99": math.nan, "max": math.nan, "n": 0}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()), "n": int(a.size)}


def _closed_loop(ctrl: Controller, duration_s: float, on_step: Callable[[Any], None] | None = None
                 ) -> dict[str, Any]:
    plant = AirshipModel(THESIS_BLIMP)
    h = hover_trim(plant, 1.0)
    x, f = h.x.copy(), h.u.copy()
    ctrl.reset(f)
    dt, sub = 0.1, 10
    times, solver_times, iters, ok = [], [], [], 0
    hold: list[float] = []
    n = round(duration_s / dt)
    cmd = np.empty((sub, 3))
    gc.collect()
    for k in range(n):
        t = k * dt
        est = estimate_from_state(x, round(t * 1e9))
        ref = _reference(t, duration_s, x, hold)
        t0 = time.perf_counter()
        res = ctrl.step(est, ref, dt)
        times.append(time.perf_counter() - t0)
        solver_times.append(res.solve_time_s)
        iters.append(res.iterations)
        ok += int(res.ok)
        if on_step is not None:
            on_step(res)
        cmd[:] = res.force_body_n
        tr = plant.simulate(x, cmd, dt / sub, motor_force0_n=f)
        x, f = tr.x[-1], tr.force_body_n[-1]
    warm = times[5:]  # the first steps touch cold caches
    step, solve = _stats(warm), _stats(solver_times[5:])
    return {"step_ms": step, "solver_ms": solve,
            "step_over_solve": {"median": _ratio(step["median"], solve["median"]),
                                "p99": _ratio(step["p99"], solve["p99"])},
            "iterations": {"median": float(np.median(iters)), "max": int(max(iters))},
            "ok_fraction": ok / n, "steps": n,
            "final_state": {"north_m": float(x[6]), "east_m": float(x[7]), "altitude_m": float(-x[8])}}


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else math.nan


def daqp_available() -> bool:
    """Whether the optional ``daqp`` package is importable (``[daqp]`` extra)."""
    return importlib.util.find_spec("daqp") is not None


class QpRecorder:
    """Keeps a copy of every QP a linear or time-varying MPC solved (an ``on_step`` hook of the loop)."""

    def __init__(self, mpc: LinearMpc, matrices: bool) -> None:
        self.mpc, self.matrices = mpc, matrices
        self.qps: list[dict[str, Any]] = []

    def __call__(self, res: Any) -> None:
        qp = self.mpc.last_qp
        if qp is None or not res.ok:
            return
        d: Design = qp["design"]
        rec: dict[str, Any] = {"design": d, "q": d._q.copy(), "l": d._l.copy(), "u": d._u.copy()}
        if self.matrices:
            rec["P"], rec["A"] = d.P_dense.copy(), d.A_dense.copy()
        self.qps.append(rec)


def compare_solvers(qps: list[dict[str, Any]], cfg: MpcConfig, names: tuple[str, ...] = ("osqp", "daqp")
                    ) -> dict[str, Any]:
    """Replay recorded QPs in order through a fresh instance of each solver per design (warm-started from
    its own previous solve); wall time of update + solve and the solver's own time, and the solutions'
    agreement (all variables, the first move, the objective) of each solver against the first."""
    inst: dict[int, dict[str, Any]] = {}
    wall: dict[str, list[float]] = {n: [] for n in names}
    own: dict[str, list[float]] = {n: [] for n in names}
    iters: dict[str, list[int]] = {n: [] for n in names}
    not_ok = dict.fromkeys(names, 0)
    dx: dict[str, list[float]] = {n: [] for n in names[1:]}
    dc0: dict[str, list[float]] = {n: [] for n in names[1:]}
    dobj: dict[str, list[float]] = {n: [] for n in names[1:]}
    pc = time.perf_counter
    for rec in qps:
        d: Design = rec["design"]
        lay = d.layout
        P, A = rec.get("P", d.P_dense), rec.get("A", d.A_dense)
        solvers = inst.get(id(d))
        if solvers is None:
            solvers = inst[id(d)] = {n: make_solver(n, cfg, P, A, lay) for n in names}
        sols = {}
        for n, s in solvers.items():
            q, lo, up = rec["q"].copy(), rec["l"].copy(), rec["u"].copy()
            t0 = pc()
            if "P" in rec:
                s.update_matrices(P, A, lay)
            s.update_vectors(q, lo, up)
            r = s.solve()
            wall[n].append(pc() - t0)
            own[n].append(r.solve_time_s)
            iters[n].append(r.iterations)
            not_ok[n] += int(not r.ok)
            sols[n] = r
        ref = sols[names[0]]
        for n in names[1:]:
            r = sols[n]
            if ref.ok and r.ok:
                dx[n].append(float(np.max(np.abs(r.x - ref.x))))
                dc0[n].append(float(np.max(np.abs(r.x[:3] - ref.x[:3]))))
                dobj[n].append(abs(r.objective - ref.objective) / max(1.0, abs(ref.objective)))
    out: dict[str, Any] = {"qps": len(qps), "designs": len(inst), "solvers": {}}
    for n in names:
        w, o = _stats(wall[n]), _stats(own[n])
        out["solvers"][n] = {"wall_ms": w, "own_ms": o, "not_ok": not_ok[n],
                             "iterations": {"median": float(np.median(iters[n])) if iters[n] else math.nan,
                                            "max": int(max(iters[n])) if iters[n] else 0}}
    for n in names[1:]:
        out["solvers"][n]["vs_" + names[0]] = {
            "max_abs_x_difference": max(dx[n]) if dx[n] else math.nan,
            "median_abs_x_difference": float(np.median(dx[n])) if dx[n] else math.nan,
            "max_first_move_difference_n": max(dc0[n]) if dc0[n] else math.nan,
            "max_relative_objective_difference": max(dobj[n]) if dobj[n] else math.nan,
            "wall_speedup_median": _ratio(out["solvers"][names[0]]["wall_ms"]["median"],
                                          out["solvers"][n]["wall_ms"]["median"]),
            "wall_speedup_p99": _ratio(out["solvers"][names[0]]["wall_ms"]["p99"], out["solvers"][n]["wall_ms"]["p99"]),
        }
    return out


def _optional_controller(module: str, cls: str) -> Controller | None:
    try:
        mod = importlib.import_module(module)
        ctrl: Controller = getattr(mod, cls)()
        return ctrl
    except Exception:  # a peer controller that is absent or broken is left out of the table
        return None


def run_controller_bench(duration_s: float = 60.0, peer: bool = True, time_varying: bool = True,
                         others: bool = True, peer_steps: int | None = None) -> dict[str, Any]:
    """Run the benchmark; ``peer_steps`` limits how many steps also go through cvxpy (None: all)."""
    with blas_threads(1) as limited:
        result: dict[str, Any] = {
            "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(),
                        "blas_threads_limited_to_1": limited},
            "scenario": f"{duration_s:.0f} s closed loop on the nonlinear model: 1 m/s forward (speed mode), "
                        "1 m y step at hover, hold a point (position mode)",
            "mpc_size": {},
            "controllers": {},
        }
        t0 = time.perf_counter()
        mpc = LinearMpc(MpcConfig.thesis())
        build_s = time.perf_counter() - t0
        d0 = mpc._design(0, "speed")
        result["mpc_size"] = {"prediction_horizon": mpc.config.prediction_horizon,
                              "control_horizon": mpc.config.control_horizon, "states": 12, "inputs": 3,
                              "qp_variables": d0.layout.n_vars, "qp_constraints_speed_mode": d0.layout.n_rows,
                              "designs": len(mpc.designs), "build_s": build_s}
        recorded: list[dict[str, Any]] = []
        qps_mpc = QpRecorder(mpc, matrices=False)

        def record(res: Any) -> None:
            qps_mpc(res)
            qp = mpc.last_qp
            if peer and qp is not None and res.ok and (peer_steps is None or len(recorded) < peer_steps):
                recorded.append({k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in qp.items()})

        result["controllers"]["mpc"] = _closed_loop(mpc, duration_s, record)
        result["controllers"]["mpc"]["build_s"] = build_s
        has_daqp = daqp_available()
        result["daqp_installed"] = has_daqp
        if has_daqp:  # the same QPs through OSQP and DAQP (after the run: no interference with its timing)
            result["qp_solvers"] = {"mpc": compare_solvers(qps_mpc.qps, mpc.config)}
        if peer:  # the same QPs, replayed through cvxpy after the run (no interference with the timing)
            peers: dict[int, CvxpyPeer] = {}
            peer_times: list[float] = []
            peer_compile: list[float] = []
            agree: list[float] = []
            for qp in recorded:
                key = id(qp["design"])
                if key not in peers:
                    tc = time.perf_counter()
                    peers[key] = CvxpyPeer(qp["design"])
                    peers[key].solve(qp)  # compiles the DPP problem
                    peer_compile.append(time.perf_counter() - tc)
                c0, dt = peers[key].solve(qp)
                peer_times.append(dt)
                agree.append(float(np.max(np.abs(c0 - qp["c"][:3]))))
            ps = _stats(peer_times)
            result["cvxpy_peer"] = {
                "step_ms": ps, "compile_s": peer_compile, "designs_compiled": len(peers),
                "first_move_max_difference_n": max(agree) if agree else math.nan,
                "first_move_median_difference_n": float(np.median(agree)) if agree else math.nan,
                "not_optimal_solves": sum(p.inaccurate for p in peers.values()),
                "ratio_median": ps["median"] / result["controllers"]["mpc"]["step_ms"]["median"],
                "ratio_p99": ps["p99"] / result["controllers"]["mpc"]["step_ms"]["p99"],
            }
        if time_varying:
            t0 = time.perf_counter()
            tv = TimeVaryingMpc(MpcConfig.thesis())
            b = time.perf_counter() - t0
            qps_tv = QpRecorder(tv, matrices=True)
            result["controllers"]["tvmpc"] = _closed_loop(tv, duration_s, qps_tv)
            result["controllers"]["tvmpc"]["build_s"] = b
            if has_daqp:
                result["qp_solvers"]["tvmpc"] = compare_solvers(qps_tv.qps, tv.config)
        if has_daqp:  # the MPCs flying DAQP
            daqp_cfg = replace(MpcConfig.thesis(), solver="daqp")
            result["controllers"]["mpc_daqp"] = _closed_loop(LinearMpc(daqp_cfg), duration_s)
            if time_varying:
                result["controllers"]["tvmpc_daqp"] = _closed_loop(TimeVaryingMpc(daqp_cfg), duration_s)
        if others:
            for name, module, cls in (("pid", "controllers.pid", "PidController"),
                                      ("smc", "controllers.smc", "SmcController")):
                ctrl = _optional_controller(module, cls)
                if ctrl is not None:
                    result["controllers"][name] = _closed_loop(ctrl, duration_s)
    c = result["controllers"]
    targets = {"mpc_median<0.25ms": c["mpc"]["step_ms"]["median"] < TARGETS["mpc_median_ms"],
               "mpc_p99<1ms": c["mpc"]["step_ms"]["p99"] < TARGETS["mpc_p99_ms"],
               "mpc_step<=3x_solve": c["mpc"]["step_over_solve"]["median"] <= TARGETS["mpc_step_over_solve"]}
    if peer:
        targets["cvxpy/mpc>=40x"] = result["cvxpy_peer"]["ratio_median"] >= TARGETS["peer_ratio"]
    if "tvmpc" in c:
        targets["tvmpc_median<3ms"] = c["tvmpc"]["step_ms"]["median"] < TARGETS["tvmpc_median_ms"]
    result["targets"] = targets
    return result


def format_report(r: dict[str, Any]) -> str:
    """Human-readable summary of :func:`run_controller_bench`'s result."""
    s = r["mpc_size"]
    lines = [f"machine: {r['machine']['cpu_count']} cores, Python {r['machine']['python']}, "
             f"BLAS threads limited: {r['machine']['blas_threads_limited_to_1']}",
             f"scenario: {r['scenario']}",
             f"MPC: N={s['prediction_horizon']}, M={s['control_horizon']}, {s['states']} states, "
             f"QP {s['qp_variables']} variables x {s['qp_constraints_speed_mode']} constraints, "
             f"{s['designs']} designs built in {s['build_s']:.2f} s",
             "step: the controller's step() (wall); solve: its solver's own reported time; ratio = step / solve",
             f"{'controller':<12}{'step med':>9}{'p99':>8}{'max':>8}{'solve med':>10}{'p99':>8}"
             f"{'ratio med':>10}{'p99':>8}{'iter':>6}{'ok':>7}   (ms)"]
    for name, v in r["controllers"].items():
        st, so, ra = v["step_ms"], v["solver_ms"], v["step_over_solve"]
        lines.append(f"{name:<12}{st['median']:>9.3f}{st['p99']:>8.3f}{st['max']:>8.3f}{so['median']:>10.4f}"
                     f"{so['p99']:>8.4f}{ra['median']:>10.2f}{ra['p99']:>8.1f}{v['iterations']['median']:>6.0f}"
                     f"{v['ok_fraction']:>7.1%}")
    if not r.get("daqp_installed", False):
        lines.append("DAQP: not installed (pip install daqp, or the [daqp] extra): no second-solver comparison")
    for ctrl, cmp_ in r.get("qp_solvers", {}).items():
        lines.append(f"QP solvers on the same {cmp_['qps']} QPs of the {ctrl} loop ({cmp_['designs']} designs): "
                     "wall = update + solve as called by the MPC; own = the solver's reported time (ms)")
        lines.append(f"  {'solver':<8}{'wall med':>9}{'p99':>8}{'own med':>9}{'p99':>8}{'iter med':>9}{'max':>5}"
                     f"{'not ok':>7}")
        for n, v in cmp_["solvers"].items():
            w, o = v["wall_ms"], v["own_ms"]
            lines.append(f"  {n:<8}{w['median']:>9.4f}{w['p99']:>8.4f}{o['median']:>9.4f}{o['p99']:>8.4f}"
                         f"{v['iterations']['median']:>9.0f}{v['iterations']['max']:>5}{v['not_ok']:>7}")
            for ref, a in ((k[3:], x) for k, x in v.items() if k.startswith("vs_")):
                lines.append(f"  {n} vs {ref}: wall {a['wall_speedup_median']:.1f}x faster at the median, "
                             f"{a['wall_speedup_p99']:.1f}x at p99; solutions differ by "
                             f"{a['median_abs_x_difference']:.1e} (median), {a['max_abs_x_difference']:.1e} (max, N), "
                             "first move "
                             f"{a['max_first_move_difference_n']:.1e} N (max), objective "
                             f"{a['max_relative_objective_difference']:.1e} (max, relative)")
    if "cvxpy_peer" in r:
        p = r["cvxpy_peer"]
        lines.append(f"{'cvxpy peer':<12}{p['step_ms']['median']:>11.3f}{p['step_ms']['p99']:>9.3f}"
                     f"{p['step_ms']['max']:>9.3f}   (DPP + OSQP, {p['designs_compiled']} designs compiled)")
        lines.append(f"cvxpy / mpc: {p['ratio_median']:.0f}x at the median, {p['ratio_p99']:.0f}x at p99; "
                     f"first moves differ by {p['first_move_median_difference_n']:.1e} N (median), "
                     f"{p['first_move_max_difference_n']:.1e} N (max; {p['not_optimal_solves']} peer solves "
                     "not 'optimal')")
    lines.append("targets: " + ", ".join(f"{k} {'PASS' if v else 'MISS'}" for k, v in r["targets"].items()))
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("out/bench_controllers.json"), help="JSON file to write")
    p.add_argument("--duration-s", type=float, default=60.0, help="closed-loop run length, s")
    p.add_argument("--quick", action="store_true", help="short run without the cvxpy peer on every step")
    p.add_argument("--no-peer", action="store_true", help="skip the cvxpy peer")


def add_parser(subparsers: Any, name: str = "bench-controllers") -> None:
    p = subparsers.add_parser(name, help="controller step times vs a cvxpy peer (JSON)",
                              description=__doc__.split("\n\n")[0] if __doc__ else None)
    add_arguments(p)


def run(args: argparse.Namespace) -> int:
    quick = bool(getattr(args, "quick", False))
    duration = 15.0 if quick else float(getattr(args, "duration_s", 60.0))
    r = run_controller_bench(duration_s=duration, peer=not getattr(args, "no_peer", False),
                             peer_steps=50 if quick else None)
    print(format_report(r))  # noqa: T201 - a command's output
    out = Path(getattr(args, "out", Path("out/bench_controllers.json")))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(r, indent=2, default=float))
    print(f"wrote {out}")  # noqa: T201
    return 0


__all__ = ["CvxpyPeer", "QpRecorder", "add_arguments", "add_parser", "blas_threads", "compare_solvers",
           "daqp_available", "format_report", "run", "run_controller_bench"]
