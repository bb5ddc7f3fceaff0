"""Compiled kernels of the MPCs: ZOH discretisation, the condensing recursion, small least squares.

Plain loops under numba (no BLAS calls), so a step costs the same on a loaded 2-core machine as on
an idle one (OpenBLAS threading made a 16×16 ``scipy.linalg.expm`` take milliseconds here).

Condensing (see :mod:`controllers.mpc.design` for the prediction)::

    ε_k = Φ^k ε0 + Σ_{j<min(k,M)} G_{k−1−j} c_j,   G_l = Φ^l B_ξ,   Φ = A_ξ − B_ξ K
    Δu_k = −K ε_k + S_k c                          (S_k selects c_k for k < M)

The cost ``Σ_{k=1..N} ε_kᵀ W_k ε_k + Σ_{k=0..N−1} Δu_kᵀ R Δu_k`` with ``W_k = Q`` (``Q + Q_N`` at
``k = N``) has, with ``Q_a = Q + Kᵀ R K`` and the backward recursion
``T_{N−1} = Q + Q_N``, ``T_j = Q_a + Φᵀ T_{j+1} Φ``, the Hessian blocks (``i ≤ j``, ``d = j − i``)::

    H_ij = G_dᵀ T_j B_ξ − [i < j] (R K G_{j−1−i})ᵀ  (+ R on the diagonal)
    F_e,j = B_ξᵀ T_j Φ^{j+1} − R K Φ^j             (linear term in ε0)

so the whole condensed QP costs O(N n³) instead of O(N n² M m).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np


@nb.njit(cache=True)
def _matmul(A, B, out):  # pragma: no cover - compiled
    n, k = A.shape
    m = B.shape[1]
    for i in range(n):
        for j in range(m):
            s = 0.0
            for t in range(k):
                s += A[i, t] * B[t, j]
            out[i, j] = s


@nb.njit(cache=True)
def _matmul_tn(A, B, out):  # pragma: no cover - compiled
    """out = Aᵀ B."""
    k, n = A.shape
    m = B.shape[1]
    for i in range(n):
        for j in range(m):
            s = 0.0
            for t in range(k):
                s += A[t, i] * B[t, j]
            out[i, j] = s


@nb.njit(cache=True)
def expm_into(M, out):  # pragma: no cover - compiled
    """Matrix exponential by scaling and squaring of a degree-14 Taylor polynomial (for ‖M‖ ≲ 10)."""
    n = M.shape[0]
    norm = 0.0
    for i in range(n):
        row = 0.0
        for j in range(n):
            row += abs(M[i, j])
        norm = max(norm, row)
    s = 0
    if norm > 0.25:
        s = math.ceil(math.log2(norm / 0.25))
    scale = 1.0 / (2.0**s)
    A = M * scale
    term = np.eye(n)
    res = np.eye(n)
    tmp = np.empty((n, n))
    for k in range(1, 15):
        _matmul(term, A, tmp)
        for i in range(n):
            for j in range(n):
                term[i, j] = tmp[i, j] / k
                res[i, j] += term[i, j]
    for _ in range(s):
        _matmul(res, res, tmp)
        res[:, :] = tmp
    out[:, :] = res


@nb.njit(cache=True)
def zoh_into(A, B, f0, dt, Ad, Bd, dd):  # pragma: no cover - compiled
    """Zero-order hold with affine term: ``[Ad Bd dd] = expm([[A B f0]; 0] dt)`` (thesis eq. (25))."""
    n = A.shape[0]
    m = B.shape[1]
    N = n + m + 1
    aug = np.zeros((N, N))
    for i in range(n):
        for j in range(n):
            aug[i, j] = A[i, j] * dt
        for j in range(m):
            aug[i, n + j] = B[i, j] * dt
        aug[i, n + m] = f0[i] * dt
    e = np.empty((N, N))
    expm_into(aug, e)
    for i in range(n):
        for j in range(n):
            Ad[i, j] = e[i, j]
        for j in range(m):
            Bd[i, j] = e[i, n + j]
        dd[i] = e[i, n + m]


@nb.njit(cache=True)
def condense_into(Phi, Bxi, K, Q, QN, R, Sel, N, M,
                  H, F_e, Gsum_sel, U_c, U_e, Du_c, Du_e, SelPow, SelGam):  # pragma: no cover - compiled
    """Fill the condensed QP pieces (shapes in the module docstring).

    ``Sel`` (ns × nξ) selects the rows whose predictions are needed (outputs, positions):
    ``SelPow[k] = Sel Φ^k`` (k = 0..N), ``SelGam[k] = Sel Γ_k`` (k = 0..N), and
    ``Gsum_sel[j] = Σ_{l=0}^{N−1−j} Sel G_l`` (for the output-residual term).
    """
    nx = Phi.shape[0]
    m = Bxi.shape[1]
    ns = Sel.shape[0]
    # G_l = Φ^l B and Sel G_l
    G = np.empty((N, nx, m))
    SelG = np.empty((N, ns, m))
    G[0] = Bxi
    tmp_nm = np.empty((nx, m))
    for l in range(1, N):
        _matmul(Phi, G[l - 1], tmp_nm)
        G[l] = tmp_nm
    tmp_sm = np.empty((ns, m))
    for l in range(N):
        _matmul(Sel, G[l], tmp_sm)
        SelG[l] = tmp_sm
    # Sel Φ^k
    SelPow[0] = Sel
    tmp_sx = np.empty((ns, nx))
    for k in range(1, N + 1):
        _matmul(SelPow[k - 1], Phi, tmp_sx)
        SelPow[k] = tmp_sx
    # Sel Γ_k
    SelGam[:, :, :] = 0.0
    for k in range(1, N + 1):
        for j in range(min(k, M)):
            for a in range(ns):
                for b in range(m):
                    SelGam[k, a, j * m + b] = SelG[k - 1 - j, a, b]
    # Σ_{l=0}^{L} Sel G_l for L = N-1-j
    acc = np.zeros((ns, m))
    pref = np.empty((N, ns, m))
    for l in range(N):
        for a in range(ns):
            for b in range(m):
                acc[a, b] += SelG[l, a, b]
        pref[l] = acc
    for j in range(M):
        Gsum_sel[j] = pref[N - 1 - j]
    # Φ^k for k = 0..M
    Pw = np.empty((M + 1, nx, nx))
    Pw[0] = np.eye(nx)
    tmp_xx = np.empty((nx, nx))
    for k in range(1, M + 1):
        _matmul(Pw[k - 1], Phi, tmp_xx)
        Pw[k] = tmp_xx
    # Q_a = Q + Kᵀ R K
    RK = np.empty((m, nx))
    _matmul(R, K, RK)
    KtRK = np.empty((nx, nx))
    _matmul_tn(K, RK, KtRK)
    Qa = Q + KtRK
    # T_j, j = N-1 .. 0 (keep j < M)
    T = Q + QN
    Ts = np.empty((M, nx, nx))
    if N - 1 < M:
        Ts[N - 1] = T
    t1 = np.empty((nx, nx))
    for j in range(N - 2, -1, -1):
        _matmul(T, Phi, t1)
        _matmul_tn(Phi, t1, tmp_xx)
        for a in range(nx):
            for b in range(nx):
                T[a, b] = Qa[a, b] + 0.5 * (tmp_xx[a, b] + tmp_xx[b, a])
        if j < M:
            Ts[j] = T
    # Hessian
    TB = np.empty((nx, m))
    blk = np.empty((m, m))
    RKG = np.empty((m, m))
    for j in range(M):
        _matmul(Ts[j], Bxi, TB)
        for d in range(j + 1):
            i = j - d
            _matmul_tn(G[d], TB, blk)
            if d > 0:
                _matmul(RK, G[d - 1], RKG)  # (R K G_{j-1-i}) with j-1-i = d-1
                for a in range(m):
                    for b in range(m):
                        blk[a, b] -= RKG[b, a]  # block (i, j) gets −(R K G)ᵀ: row i is the earlier move
            else:
                for a in range(m):
                    for b in range(m):
                        blk[a, b] += R[a, b]
            for a in range(m):
                for b in range(m):
                    H[i * m + a, j * m + b] = blk[a, b]
                    H[j * m + b, i * m + a] = blk[a, b]
    # linear term F_e
    TP = np.empty((nx, nx))
    rowblk = np.empty((m, nx))
    RKP = np.empty((m, nx))
    for j in range(M):
        _matmul(Ts[j], Pw[j + 1], TP)
        _matmul_tn(Bxi, TP, rowblk)
        _matmul(RK, Pw[j], RKP)
        for a in range(m):
            for b in range(nx):
                F_e[j * m + a, b] = rowblk[a, b] - RKP[a, b]
    # input and move rows for k < M: δu_k − u_ss = (E_u − K) ε_k + c_k ;  Δu_k = −K ε_k + c_k
    EK = np.empty((m, nx))
    for a in range(m):
        for b in range(nx):
            EK[a, b] = -K[a, b]
        EK[a, nx - m + a] += 1.0
    U_c[:, :, :] = 0.0
    Du_c[:, :, :] = 0.0
    tmp_m = np.empty((m, m))
    tmp_mK = np.empty((m, m))
    for k in range(M):
        _matmul(EK, Pw[k], rowblk)
        U_e[k] = rowblk
        for a in range(m):
            for b in range(nx):
                acc2 = 0.0
                for t in range(nx):
                    acc2 += K[a, t] * Pw[k][t, b]
                Du_e[k, a, b] = -acc2
        for j in range(k):
            _matmul(EK, G[k - 1 - j], tmp_m)
            _matmul(K, G[k - 1 - j], tmp_mK)
            for a in range(m):
                for b in range(m):
                    U_c[k, a, j * m + b] = tmp_m[a, b]
                    Du_c[k, a, j * m + b] = -tmp_mK[a, b]
        for a in range(m):
            U_c[k, a, k * m + a] += 1.0
            Du_c[k, a, k * m + a] += 1.0


@nb.njit(cache=True)
def lstsq_into(M, b, out):  # pragma: no cover - compiled
    """Least squares ``min ‖M x − b‖`` for a full-column-rank ``M`` by Householder QR."""
    rows, cols = M.shape
    A = M.copy()
    y = b.copy()
    for k in range(cols):
        norm = 0.0
        for i in range(k, rows):
            norm += A[i, k] * A[i, k]
        norm = math.sqrt(norm)
        if norm == 0.0:
            continue
        alpha = -norm if A[k, k] > 0 else norm
        v0 = A[k, k] - alpha
        vnorm2 = v0 * v0
        for i in range(k + 1, rows):
            vnorm2 += A[i, k] * A[i, k]
        if vnorm2 == 0.0:
            continue
        # apply H = I − 2 v vᵀ / (vᵀ v) to columns k.. and to y
        for j in range(k + 1, cols):
            s = v0 * A[k, j]
            for i in range(k + 1, rows):
                s += A[i, k] * A[i, j]
            f = 2.0 * s / vnorm2
            A[k, j] -= f * v0
            for i in range(k + 1, rows):
                A[i, j] -= f * A[i, k]
        s = v0 * y[k]
        for i in range(k + 1, rows):
            s += A[i, k] * y[i]
        f = 2.0 * s / vnorm2
        y[k] -= f * v0
        for i in range(k + 1, rows):
            y[i] -= f * A[i, k]
        A[k, k] = alpha
    for k in range(cols - 1, -1, -1):
        s = y[k]
        for j in range(k + 1, cols):
            s -= A[k, j] * out[j]
        out[k] = s / A[k, k]


def condense(Phi: np.ndarray, Bxi: np.ndarray, K: np.ndarray, Q: np.ndarray, QN: np.ndarray, R: np.ndarray,
             Sel: np.ndarray, N: int, M: int) -> dict[str, np.ndarray]:
    """Allocate and fill the condensed pieces (see :func:`condense_into`)."""
    nx, m = Bxi.shape
    ns = Sel.shape[0]
    nc = M * m
    out = {
        "H": np.zeros((nc, nc)), "F_e": np.zeros((nc, nx)), "Gsum_sel": np.zeros((M, ns, m)),
        "U_c": np.zeros((M, m, nc)), "U_e": np.zeros((M, m, nx)), "Du_c": np.zeros((M, m, nc)),
        "Du_e": np.zeros((M, m, nx)), "SelPow": np.zeros((N + 1, ns, nx)), "SelGam": np.zeros((N + 1, ns, nc)),
    }
    condense_into(np.ascontiguousarray(Phi), np.ascontiguousarray(Bxi), np.ascontiguousarray(K),
                  np.ascontiguousarray(Q), np.ascontiguousarray(QN), np.ascontiguousarray(R),
                  np.ascontiguousarray(Sel), N, M, out["H"], out["F_e"], out["Gsum_sel"], out["U_c"], out["U_e"],
                  out["Du_c"], out["Du_e"], out["SelPow"], out["SelGam"])
    return out


@nb.njit(cache=True)
def _solve_spd_small(S, Bm, out):  # pragma: no cover - compiled
    """out = S⁻¹ Bm for a small symmetric positive definite S (Cholesky)."""
    n = S.shape[0]
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            s = S[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = math.sqrt(max(s, 1e-300))
            else:
                L[i, j] = s / L[j, j]
    m = Bm.shape[1]
    for c in range(m):
        y = np.empty(n)
        for i in range(n):
            s = Bm[i, c]
            for k in range(i):
                s -= L[i, k] * y[k]
            y[i] = s / L[i, i]
        for i in range(n - 1, -1, -1):
            s = y[i]
            for k in range(i + 1, n):
                s -= L[k, i] * out[k, c]
            out[i, c] = s / L[i, i]


@nb.njit(cache=True)
def riccati_into(A, B, Q, R, P, iters, gamma, K):  # pragma: no cover - compiled
    """``iters`` discounted Riccati iterations ``P ← Q + γ(AᵀPA − AᵀPB (R/γ + BᵀPB)⁻¹ BᵀPA)`` in place,
    then the gain ``K = (R/γ + BᵀPB)⁻¹ BᵀPA``. Warm-started from the previous step's ``P``, a few
    iterations per step track a slowly varying linearisation (time-varying MPC)."""
    n = A.shape[0]
    m = B.shape[1]
    PA = np.empty((n, n))
    PB = np.empty((n, m))
    S = np.empty((m, m))
    BtPA = np.empty((m, n))
    AtPA = np.empty((n, n))
    for _ in range(iters + 1):
        _matmul(P, A, PA)
        _matmul(P, B, PB)
        _matmul_tn(B, PB, S)
        for i in range(m):
            for j in range(m):
                S[i, j] += R[i, j] / gamma
        _matmul_tn(B, PA, BtPA)
        _solve_spd_small(S, BtPA, K)
        if _ == iters:
            break
        _matmul_tn(A, PA, AtPA)
        for i in range(n):
            for j in range(n):
                s = 0.0
                for k in range(m):
                    s += BtPA[k, i] * K[k, j]
                P[i, j] = AtPA[i, j] - s
        for i in range(n):
            for j in range(i, n):
                v = Q[i, j] + gamma * 0.5 * (P[i, j] + P[j, i])
                P[i, j] = v
                P[j, i] = v
