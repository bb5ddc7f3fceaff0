"""The condensed QP of one design: row layout, sparsity patterns and the OSQP instance set up once.

One :class:`Design` per operating point and reference mode holds everything fixed for it: output
selection, weights, the prestabilising LQR gain and terminal cost, the steady-state target
operators, the condensed QP and its own OSQP instance. Each step only updates vectors
(``update(q=, l=, u=)``); the time-varying MPC also updates the matrix values in place (same pattern).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import NDArray

from blimp.frames import FloatArray
from blimp.linearize import output_matrix
from blimp.model import N_INPUTS, N_STATES
from controllers.mpc import kernels
from controllers.mpc.config import INF, DaqpSettings, MpcConfig, OsqpSettings
from controllers.mpc.design import (
    POSITION_IDX,
    POSITION_OUTPUTS,
    SPEED_OUTPUTS,
    DesignError,
    OperatingPoint,
    conserved_directions,
    delta_u_system,
    lqr_projected,
    target_operator,
)
from controllers.mpc.step_kernels import QP_INF, qp_vectors_into

IntArray = NDArray[np.intp]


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


class QpResult:
    """One solve: the primal ``x`` and dual ``y`` (both the caller's own copies), the solver's status and
    whether the MPC may use ``x`` (``ok``), its iterations, its own solve time and the objective
    ``½ xᵀPx + qᵀx``. A plain slotted class: one is made every control step."""

    __slots__ = ("iterations", "objective", "ok", "solve_time_s", "status", "x", "y")

    def __init__(self, x: FloatArray, y: FloatArray, status: str, ok: bool, iterations: int, solve_time_s: float,
                 objective: float) -> None:
        self.x, self.y, self.status, self.ok = x, y, status, ok
        self.iterations, self.solve_time_s, self.objective = iterations, solve_time_s, objective


_OSQP_OK = ("solved", "solved inaccurate")


class OsqpQp:
    """OSQP set up once; each step updates the vectors, warm-started.

    The hot path calls the extension object behind ``osqp.OSQP`` (its ``update_data_vec`` and ``solve``)
    directly: the Python wrapper's ``update`` looks a constant up through ``importlib`` and copies the
    bounds, and its ``solve`` builds a namespace of every info field. Same arithmetic: the bounds are
    clipped to ``±OSQP_INFTY`` as the wrapper does (by :meth:`Design.qp_vectors`, to ``QP_INF``, the
    same 1e30).
    """

    name = "osqp"

    def __init__(self, P: sp.csc_matrix, q: FloatArray, A: sp.csc_matrix, l: FloatArray, u: FloatArray,
                 s: OsqpSettings) -> None:
        self.settings = s
        self.wrapper = osqp.OSQP()
        self.wrapper.setup(P, q, A, l, u, eps_abs=s.eps_abs, eps_rel=s.eps_rel, max_iter=s.max_iter,
                           polishing=s.polish, adaptive_rho=s.adaptive_rho, check_termination=s.check_termination,
                           rho=s.rho, warm_starting=True, verbose=False)
        self._ext = self.wrapper._solver
        self._inf = float(osqp.constant("OSQP_INFTY"))
        self._clip = self._inf < QP_INF  # Design.qp_vectors clips to QP_INF already (OSQP's own value)

    def update_vectors(self, q: FloatArray, l: FloatArray, u: FloatArray) -> None:
        if self._clip:
            np.maximum(l, -self._inf, out=l)
            np.minimum(u, self._inf, out=u)
        self._ext.update_data_vec(q=q, l=l, u=u)

    def update_matrices(self, P_dense: FloatArray, A_dense: FloatArray, lay: QpLayout) -> None:
        self.wrapper.update(Px=P_dense[lay.P_mask], Ax=A_dense[lay.A_mask])

    def solve(self) -> QpResult:
        ext = self._ext
        ext.solve()
        info = ext.info
        status = str(info.status)
        sol = ext.solution
        x = sol.x
        ok = (status in _OSQP_OK or (status == "maximum iterations reached" and info.prim_res < 1e-2)) \
            and x is not None and math.isfinite(x.sum())
        obj = math.nan if status == "problem non convex" else float(info.obj_val)
        return QpResult(x, sol.y, status, ok, int(info.iter), float(info.solve_time), obj)

    def warm_start(self, x: FloatArray, y: FloatArray) -> None:
        self._ext.warm_start(x, y)

    def reset(self, n_vars: int, n_rows: int) -> None:
        """Forget the warm start (and the adapted step size ``rho``)."""
        self.wrapper.update_settings(rho=self.settings.rho)
        self._ext.warm_start(np.zeros(n_vars), np.zeros(n_rows))


DAQP_STATUS = {1: "solved", 2: "solved (soft optimal)", -1: "primal infeasible", -2: "cycling",
               -3: "unbounded", -4: "maximum iterations reached", -5: "problem non convex",
               -6: "overdetermined initial active set", -7: "time limit reached", -8: "unsupported problem"}
"""DAQP's exit flags, worded like OSQP's statuses where one means the same."""


class DaqpQp:
    """DAQP (dual active set, dense) set up once on the condensed QP; each step updates the vectors and
    starts from the last step's active set. ``±inf`` bounds are passed as ``±1e30`` (DAQP's infinity)."""

    name = "daqp"

    def __init__(self, P_dense: FloatArray, q: FloatArray, A_dense: FloatArray, l: FloatArray, u: FloatArray,
                 s: DaqpSettings) -> None:
        import daqp  # optional dependency: only a design that flies DAQP imports it

        self.settings = s
        self.model = daqp.Model()
        self.model.settings = {"primal_tol": s.primal_tol, "dual_tol": s.dual_tol, "iter_limit": s.iter_limit,
                               "eps_prox": s.eps_prox}
        self._n_rows = A_dense.shape[0]
        self._zero_sense = np.zeros(self._n_rows, dtype=np.int32)
        self._setup_args = (_full_symmetric(P_dense), q.copy(), np.ascontiguousarray(A_dense),
                            np.minimum(u, DAQP_INF), np.maximum(l, -DAQP_INF))
        flag, _ = self.model.setup(*self._setup_args)
        if flag < 0:
            raise DesignError(f"DAQP could not set the condensed QP up (exit flag {flag}: "
                              f"{DAQP_STATUS.get(flag, 'unknown')}); is the Hessian positive definite?")

    def update_vectors(self, q: FloatArray, l: FloatArray, u: FloatArray) -> None:
        """The step's vectors (DAQP keeps references to them: they must not change until :meth:`solve`;
        :meth:`Design.qp_vectors` clipped them to ``QP_INF`` = ``DAQP_INF``)."""
        self.model.update(f=q, bupper=u, blower=l)

    def update_matrices(self, P_dense: FloatArray, A_dense: FloatArray, lay: QpLayout) -> None:
        self.model.update(H=_full_symmetric(P_dense), A=np.ascontiguousarray(A_dense))

    def solve(self) -> QpResult:
        x, fval, flag, info = self.model.solve()
        if flag == -6:  # the warm start's active set is overdetermined: once more from an empty one
            self.model.update(sense=self._zero_sense)
            x, fval, flag, info = self.model.solve()
        ok = flag > 0 and math.isfinite(x.sum())
        return QpResult(x, info["lam"], DAQP_STATUS.get(flag, f"exit flag {flag}"), ok, int(info["iterations"]),
                        float(info["solve_time"]), float(fval))

    def warm_start(self, x: FloatArray, y: FloatArray) -> None:
        """Start the next solve from the active set of the multipliers ``y`` (< 0: lower bound, > 0: upper)."""
        sense = np.where(y > 0, 1, np.where(y < 0, 3, 0)).astype(np.int32)
        self.model.update(sense=sense)

    def reset(self, n_vars: int, n_rows: int) -> None:
        """Forget the warm start (an empty active set)."""
        self.model.update(sense=self._zero_sense)


DAQP_INF = QP_INF
"""DAQP treats bounds at or beyond this (1e30) as absent."""


def _full_symmetric(P_dense: FloatArray) -> FloatArray:
    """The full symmetric matrix of an upper-triangular-stored ``P`` (DAQP takes the dense Hessian)."""
    U = np.triu(P_dense)
    return np.ascontiguousarray(U + np.triu(U, 1).T)


def _csc(dense: FloatArray, mask: tuple[IntArray, IntArray]) -> sp.csc_matrix:
    rows, cols = mask
    indptr = np.zeros(dense.shape[1] + 1, dtype=np.int64)
    np.add.at(indptr, cols + 1, 1)
    return sp.csc_matrix((dense[rows, cols], rows.astype(np.int64), np.cumsum(indptr)), shape=dense.shape)


def make_solver(name: str, cfg: MpcConfig, P_dense: FloatArray, A_dense: FloatArray, lay: QpLayout
                ) -> OsqpQp | DaqpQp:
    """A solver instance (``"osqp"`` or ``"daqp"``, settings from ``cfg``) set up on the condensed QP with
    the dense matrices ``P_dense`` (upper triangle used) and ``A_dense`` of the layout ``lay``."""
    q = np.zeros(lay.n_vars)
    q[lay.nc:] = cfg.slack_weight_linear
    if name == "daqp":
        return DaqpQp(P_dense, q, A_dense, lay.l_const, lay.u_const, cfg.daqp)
    return OsqpQp(_csc(P_dense, lay.P_mask), q, _csc(A_dense, lay.A_mask), lay.l_const, lay.u_const, cfg.osqp)


class Design:
    """Everything fixed for one operating point and one reference mode (its own solver instance)."""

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
        self.Ad, self.Bd = np.ascontiguousarray(op.disc.Ad), np.ascontiguousarray(op.disc.Bd)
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
        self.y_op = self.C @ op.x
        self.steps = np.arange(1.0, cfg.prediction_horizon + 1.0)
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
        if drift is not None:  # the augmented matrices written into zeros (np.block and np.pad cost ~60 µs)
            n = Phi.shape[0]
            Phi_a = np.zeros((n + 1, n + 1))
            Phi_a[:n, :n] = Phi
            Phi_a[:n, n] = drift
            Phi_a[n, n] = 1.0
            B_a = np.zeros((n + 1, B_xi.shape[1]))
            B_a[:n] = B_xi
            K_a = np.zeros((K.shape[0], n + 1))
            K_a[:, :n] = K
            Q_a = np.zeros((n + 1, n + 1))
            Q_a[:n, :n] = Q
            QN_a = np.zeros((n + 1, n + 1))
            QN_a[:n, :n] = QN
            Sel_a = np.zeros((Sel.shape[0], n + 1))
            Sel_a[:, :n] = Sel
            Phi, B_xi, K, Q, QN, Sel = Phi_a, B_a, K_a, Q_a, QN_a, Sel_a
        return kernels.condense(Phi, B_xi, K, Q, QN, self.R, Sel, cfg.prediction_horizon, cfg.control_horizon)

    def fill(self) -> None:
        """Write the QP matrices (dense buffers) and the row offset matrix from ``self.pieces``."""
        lay, pc = self.layout, self.pieces
        nc, m, M = lay.nc, N_INPUTS, self.cfg.control_horizon
        ne = pc["F_e"].shape[1]
        self.H = pc["H"]
        self.F_e = pc["F_e"]
        self.F_r = np.concatenate([pc["Gsum_sel"][j][: self.ny].T @ self.Q_y for j in range(M)])
        ny = self.ny
        # the predicted positions' pieces, transposed: (ε or c entries) x (3 per stage), for the path kernel
        self.path_eT = np.ascontiguousarray(pc["SelPow"][1:, ny:ny + 3].reshape(-1, ne).T)
        self.path_cT = np.ascontiguousarray(pc["SelGam"][1:, ny:ny + 3].reshape(-1, nc).T)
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
        """This design's own solver instance (``cfg.solver``), set up once on the current matrices."""
        lay = self.layout
        self.solver = make_solver(self.cfg.solver, self.cfg, self.P_dense, self.A_dense, lay)
        self._q = np.empty(lay.n_vars)
        self._q[lay.nc:] = self.cfg.slack_weight_linear
        self._l = np.empty(lay.n_rows)
        self._u = np.empty(lay.n_rows)
        self._alt_stage = np.where(lay.y_out == 2, lay.y_stage, 0).astype(float)

    def update_solver_matrices(self) -> None:
        """Push new P and A values (same pattern) to the solver (time-varying MPC)."""
        self.solver.update_matrices(self.P_dense, self.A_dense, self.layout)

    def qp_vectors(self, eps_vec: FloatArray, rho: FloatArray, u_ss_abs: FloatArray, x_ss_abs: FloatArray,
                   y_off: FloatArray, altitude_step_m: float = 0.0, y_ss_abs: FloatArray | None = None
                   ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(q, l, u)`` of this step's QP (this design's buffers, overwritten by the next call; the
        bounds clipped to ±``QP_INF``, both solvers' infinity).

        ``eps_vec`` is the initial error ``ε0`` (with a trailing 1 when the pieces carry a drift),
        ``rho`` the target's output residual, ``u_ss_abs`` the target force and ``x_ss_abs`` the target
        state (absolute), whose outputs are ``C x_ss_abs + y_off`` (written to ``y_ss_abs`` when given).
        ``altitude_step_m``: the origin of a moving frame changes the altitude bound by this much per
        prediction step (position mode).
        """
        lay = self.layout
        y_ss = np.empty(self.ny) if y_ss_abs is None else y_ss_abs
        qp_vectors_into(eps_vec, rho, u_ss_abs, x_ss_abs, self.C, y_off, self.F_e, self.F_r, self.E_rows,
                        lay.u_rows, lay.u_axis, lay.y_rows, lay.y_out, self._alt_stage, float(altitude_step_m),
                        lay.l_const, lay.u_const, y_ss, self._q, self._l, self._u)
        return self._q, self._l, self._u

    def solve(self, eps_vec: FloatArray, rho: FloatArray, u_ss_abs: FloatArray, x_ss_abs: FloatArray,
              y_off: FloatArray, altitude_step_m: float = 0.0, y_ss_abs: FloatArray | None = None) -> QpResult:
        """Update the QP vectors for this step (:meth:`qp_vectors`) and solve, warm-started."""
        self.solver.update_vectors(*self.qp_vectors(eps_vec, rho, u_ss_abs, x_ss_abs, y_off, altitude_step_m,
                                                    y_ss_abs))
        return self.solver.solve()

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


__all__ = ["DAQP_STATUS", "DaqpQp", "Design", "OsqpQp", "QpLayout", "QpResult", "build_layout", "make_solver"]
