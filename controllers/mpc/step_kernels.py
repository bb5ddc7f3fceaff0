"""Compiled arithmetic of one MPC step: the Kalman update, the steady-state target, the QP vectors, the
commanded force with the Kalman prediction, and the predicted path.

The control step is a chain of small products (12-30 wide) whose cost in NumPy is the per-call
overhead, not the flops: about 100 array operations of ~0.7 µs each made the step 4x its OSQP solve.
Each kernel here fuses one stage of that chain (plain loops, no BLAS) and writes into the caller's
arrays; the Python around them keeps the control flow (scheduling, heading, switching), so the
time-varying MPC reuses them with its own prediction model. Same arithmetic as the NumPy it replaced
(the summation order differs: results agree to rounding).

Index conventions: the 12-state vector is ``[u v w p q r x y z roll pitch yaw]``, yaw at 11 (wrapped to
[-pi, pi) after every difference); a frame is ``(origin, R frame->world, psi)``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

QP_INF = 1e30
"""Bounds at or beyond this are absent: OSQP's ``OSQP_INFTY`` and DAQP's ``DAQP_INF`` (the vectors are
clipped to it once for both solvers)."""


@nb.njit(cache=True)
def _wrap(a):  # pragma: no cover - compiled
    return (a + math.pi) % (2 * math.pi) - math.pi


@nb.njit(cache=True)
def kf_update_into(x_f, x_prior_w, origin, R, psi, op_x, d_w, rotate_d, L, dx_out, d_out):  # pragma: no cover
    """Measurement update of the offset-free Kalman filter in the frame ``(origin, R, psi)``.

    ``y = x_f − x_trim``; the prior ``x⁻`` is ``x_prior_w`` (world) taken into the frame minus the trim;
    ``d⁻`` is ``d_w`` with its position-rate part rotated into the frame when ``rotate_d``;
    ``[δx; d] = [x⁻; d⁻] + L (y − x⁻)``. Writes ``δx`` and ``d``.
    """
    n = x_f.shape[0]
    nd = d_w.shape[0]
    xp = np.empty(n)
    innov = np.empty(n)
    for i in range(n):
        xp[i] = x_prior_w[i]
    for i in range(3):
        s = 0.0
        for k in range(3):
            s += R[k, i] * (x_prior_w[6 + k] - origin[k])
        xp[6 + i] = s
    xp[11] = _wrap(x_prior_w[11] - psi)
    for i in range(n):
        xp[i] -= op_x[i]
    xp[11] = _wrap(xp[11])
    for i in range(n):
        innov[i] = (x_f[i] - op_x[i]) - xp[i]
    innov[11] = _wrap(_wrap(x_f[11] - op_x[11]) - xp[11])
    for i in range(nd):
        d_out[i] = d_w[i]
    if rotate_d:
        for i in range(3):
            s = 0.0
            for k in range(3):
                s += R[k, i] * d_w[6 + k]
            d_out[6 + i] = s
    for i in range(n):
        s = 0.0
        for k in range(n):
            s += L[i, k] * innov[k]
        dx_out[i] = xp[i] + s
    for i in range(nd):
        s = 0.0
        for k in range(n):
            s += L[n + i, k] * innov[k]
        d_out[i] += s


@nb.njit(cache=True)
def target_into(x_hat_f, u_applied, op_x, op_u, e_trim, v_ref_f, dt, Bdist, d_op, r_op, W, T_op, C,
                e_op, ss_op, rho, x_ss_abs, u_ss_abs):  # pragma: no cover - compiled
    """Steady-state target on the trim ``(op_x, op_u)``.

    ``e_op = e_trim`` less ``dt v_ref_f`` on the position rows (the frame moves with the reference);
    ``ss_op = T_op [−(Bdist d_op + e_op); r_op; Wᵀ ξ0]`` with ``ξ0 = [x̂ − x_trim; u_applied − u_trim]``;
    ``rho = C ss_op[:n] − r_op``; the absolute target state and force. Writes the five outputs.
    """
    n = op_x.shape[0]
    m = op_u.shape[0]
    nd = d_op.shape[0]
    ny = r_op.shape[0]
    nw = W.shape[1]
    for i in range(n):
        e_op[i] = e_trim[i]
    for i in range(3):
        e_op[6 + i] -= dt * v_ref_f[i]
    xi0 = np.empty(n + m)
    for i in range(n):
        xi0[i] = x_hat_f[i] - op_x[i]
    xi0[11] = _wrap(xi0[11])
    for i in range(m):
        xi0[n + i] = u_applied[i] - op_u[i]
    rhs = np.empty(n + ny + nw)
    for i in range(n):
        s = 0.0
        for k in range(nd):
            s += Bdist[i, k] * d_op[k]
        rhs[i] = -(s + e_op[i])
    for i in range(ny):
        rhs[n + i] = r_op[i]
    for j in range(nw):
        s = 0.0
        for i in range(n + m):
            s += W[i, j] * xi0[i]
        rhs[n + ny + j] = s
    cols = rhs.shape[0]
    for i in range(n + m):
        s = 0.0
        for k in range(cols):
            s += T_op[i, k] * rhs[k]
        ss_op[i] = s
    for i in range(ny):
        s = 0.0
        for k in range(n):
            s += C[i, k] * ss_op[k]
        rho[i] = s - r_op[i]
    for i in range(n):
        x_ss_abs[i] = op_x[i] + ss_op[i]
    for i in range(m):
        u_ss_abs[i] = op_u[i] + ss_op[n + i]


@nb.njit(cache=True)
def deviations_into(x, u, x_ss, u_ss, x_lin, u_lin, xi0, eps_vec):  # pragma: no cover - compiled
    """``ξ0 = [x − x_lin; u − u_lin]``, ``ε0 = ξ0 − [x_ss − x_lin; u_ss − u_lin]`` (each yaw difference
    wrapped) into ``eps_vec[:n+m]``; a longer ``eps_vec`` (pieces carrying a drift) ends in 1."""
    n = x.shape[0]
    m = u.shape[0]
    for i in range(n):
        xi0[i] = x[i] - x_lin[i]
    xi0[11] = _wrap(xi0[11])
    for i in range(m):
        xi0[n + i] = u[i] - u_lin[i]
    for i in range(n):
        eps_vec[i] = xi0[i] - (x_ss[i] - x_lin[i])
    eps_vec[11] = xi0[11] - _wrap(x_ss[11] - x_lin[11])
    for i in range(m):
        eps_vec[n + i] = xi0[n + i] - (u_ss[i] - u_lin[i])
    for i in range(n + m, eps_vec.shape[0]):
        eps_vec[i] = 1.0


@nb.njit(cache=True)
def qp_vectors_into(eps_vec, rho, u_ss_abs, x_ss_abs, C, y_off, F_e, F_r, E_rows, u_rows, u_axis, y_rows,
                    y_out, alt_stage, altitude_step, l_const, u_const, y_ss_abs, q, lo, up):  # pragma: no cover
    """This step's QP vectors: ``q[:nc] = F_e ε + F_r ρ`` (the slack entries are left as they are) and
    ``l, u = l_const, u_const − (E ε + the target's force and output offsets)``, clipped to ±``QP_INF``;
    also ``y_ss_abs = C x_ss + y_off``. ``altitude_step`` moves each constrained altitude by that much
    per stage (``alt_stage``: the stage on altitude rows, 0 elsewhere)."""
    nc = F_e.shape[0]
    ne = eps_vec.shape[0]
    ny = rho.shape[0]
    nx = x_ss_abs.shape[0]
    rows = E_rows.shape[0]
    for i in range(ny):
        s = y_off[i]
        for k in range(nx):
            s += C[i, k] * x_ss_abs[k]
        y_ss_abs[i] = s
    for i in range(nc):
        s = 0.0
        for k in range(ne):
            s += F_e[i, k] * eps_vec[k]
        t = 0.0
        for k in range(ny):
            t += F_r[i, k] * rho[k]
        q[i] = s + t
    val = np.empty(rows)
    for i in range(rows):
        s = 0.0
        for k in range(ne):
            s += E_rows[i, k] * eps_vec[k]
        val[i] = s
    for j in range(u_rows.shape[0]):
        val[u_rows[j]] += u_ss_abs[u_axis[j]]
    if y_rows.shape[0] > 0:
        for j in range(y_rows.shape[0]):
            val[y_rows[j]] += y_ss_abs[y_out[j]]
        if altitude_step != 0.0:
            for j in range(y_rows.shape[0]):
                val[y_rows[j]] += altitude_step * alt_stage[j]
        val[rows - 1] = 0.0
    for i in range(rows):
        a = l_const[i] - val[i]
        b = u_const[i] - val[i]
        lo[i] = a if a > -QP_INF else -QP_INF
        up[i] = b if b < QP_INF else QP_INF


@nb.njit(cache=True)
def force_into(u_applied, K, eps_vec, c, limit, force):  # pragma: no cover - compiled
    """The commanded force ``clip(u_applied − K ε0 + c_0, ±limit)`` (``ε0``: the first ``K.shape[1]`` of
    ``eps_vec``)."""
    m, ne = K.shape
    for a in range(m):
        s = 0.0
        for k in range(ne):
            s += K[a, k] * eps_vec[k]
        f = u_applied[a] + (c[a] - s)
        lim = limit[a]
        force[a] = -lim if f < -lim else (lim if f > lim else f)


@nb.njit(cache=True)
def kf_predict_into(Ad, Bd, Bdist, dx, force, u_lin, d_hat, e, x_lin, origin, R, psi, rotate_d,
                    x_prior_w, d_w):  # pragma: no cover - compiled
    """Kalman prediction with the force actually commanded: ``x_lin + Ad δx + Bd (f − u_lin) + Bdist d + e``
    taken from the frame ``(origin, R, psi)`` to the world, and ``d`` with its position-rate part rotated to
    the world when ``rotate_d``."""
    n = Ad.shape[0]
    m = Bd.shape[1]
    nd = d_hat.shape[0]
    nxt = np.empty(n)
    for i in range(n):
        s = 0.0
        for k in range(n):
            s += Ad[i, k] * dx[k]
        for k in range(m):
            s += Bd[i, k] * (force[k] - u_lin[k])
        for k in range(nd):
            s += Bdist[i, k] * d_hat[k]
        nxt[i] = x_lin[i] + (s + e[i])
    for i in range(n):
        x_prior_w[i] = nxt[i]
    for i in range(3):
        s = origin[i]
        for k in range(3):
            s += R[i, k] * nxt[6 + k]
        x_prior_w[6 + i] = s
    x_prior_w[11] = _wrap(nxt[11] + psi)
    for i in range(nd):
        d_w[i] = d_hat[i]
    if rotate_d:
        for i in range(3):
            s = 0.0
            for k in range(3):
                s += R[i, k] * d_hat[6 + k]
            d_w[6 + i] = s


@nb.njit(cache=True)
def path_into(path_eT, path_cT, eps_vec, c, x_ss_abs, free_x, Ad, Bd, Bdist, ss_op, d_op, e_op, origin, R, dt,
              v_ref_w, out):  # pragma: no cover - compiled
    """Predicted positions (world) ``p_k = origin + R (P_k [ε; c] + x_ss + k drift e_x) + k dt v_ref``,
    ``k = 1..N``, ``P_k`` the stage's position rows of the condensed pieces (given transposed, so the
    products run along contiguous rows). With ``free_x`` the frame's x (the uncontrolled north of the
    speed mode) drifts at the target's rate on the trim model, ``drift = (Ad x_ss + Bd u_ss + Bdist d +
    e − x_ss)_x`` (``ss_op`` as deviations from the trim); else ``drift = 0``."""
    N = out.shape[0]
    rows = 3 * N
    n = Ad.shape[0]
    drift = 0.0
    if free_x:
        s = e_op[6] - ss_op[6]
        for k in range(n):
            s += Ad[6, k] * ss_op[k]
        for k in range(Bd.shape[1]):
            s += Bd[6, k] * ss_op[n + k]
        for k in range(d_op.shape[0]):
            s += Bdist[6, k] * d_op[k]
        drift = s
    p = np.zeros(rows)
    for t in range(eps_vec.shape[0]):
        a = eps_vec[t]
        for r in range(rows):
            p[r] += path_eT[t, r] * a
    for t in range(c.shape[0]):
        a = c[t]
        for r in range(rows):
            p[r] += path_cT[t, r] * a
    for k in range(N):
        p0 = p[3 * k] + x_ss_abs[6] + drift * (k + 1)
        p1 = p[3 * k + 1] + x_ss_abs[7]
        p2 = p[3 * k + 2] + x_ss_abs[8]
        for j in range(3):
            out[k, j] = origin[j] + (R[j, 0] * p0 + R[j, 1] * p1 + R[j, 2] * p2) + dt * (k + 1) * v_ref_w[j]


def warm() -> None:
    """Call every kernel once on small arrays of the types the MPCs pass (C-contiguous float64, int64
    indices), so that a controller's first step does not load them from numba's cache (milliseconds
    each) or compile them. The MPCs call it at construction. (The kernels do not check bounds: the
    shapes below are consistent ones.)"""
    n, m, nd, ny, nw, nc, rows, N = 12, 3, 9, 3, 1, 6, 4, 2
    ne = n + m
    v = np.zeros
    eye = np.eye(3)
    kf_update_into(v(n), v(n), v(3), eye, 0.0, v(n), v(nd), True, v((n + nd, n)), v(n), v(nd))
    target_into(v(n), v(m), v(n), v(m), v(n), v(3), 0.1, v((n, nd)), v(nd), v(ny), v((ne, nw)),
                v((ne, n + ny + nw)), v((ny, n)), v(n), v(ne), v(ny), v(n), v(m))
    deviations_into(v(n), v(m), v(n), v(m), v(n), v(m), v(ne), v(ne))
    idx = np.zeros(1, dtype=np.int64)
    qp_vectors_into(v(ne), v(ny), v(m), v(n), v((ny, n)), v(ny), v((nc, ne)), v((nc, ny)), v((rows, ne)), idx, idx,
                    idx, idx, v(1), 0.0, v(rows), v(rows), v(ny), v(nc + 1), v(rows), v(rows))
    force_into(v(m), v((m, ne)), v(ne), v(nc), np.ones(m), v(m))
    kf_predict_into(v((n, n)), v((n, m)), v((n, nd)), v(n), v(m), v(m), v(nd), v(n), v(n), v(3), eye, 0.0, True,
                    v(n), v(nd))
    path_into(v((ne, 3 * N)), v((nc, 3 * N)), v(ne), v(nc), v(n), True, v((n, n)), v((n, m)), v((n, nd)), v(ne),
              v(nd), v(n), v(3), eye, 0.1, v(3), v((N, 3)))


__all__ = ["QP_INF", "deviations_into", "force_into", "kf_predict_into", "kf_update_into", "path_into",
           "qp_vectors_into", "target_into", "warm"]
