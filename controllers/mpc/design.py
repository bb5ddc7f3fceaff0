"""Pure linear algebra of the MPCs: operating points, disturbance models, observer, LQR, condensing.

Everything here is a function of arrays (no solver, no state); :mod:`controllers.mpc` builds the
controllers from it and :mod:`controllers.review` checks a design with it.

Prediction model (discrete, deviation variables about an operating point, thesis eq. (25))::

    δx⁺ = A δx + B δu + B_d d + e        e: affine term (trim drift f0, wind feed-forward)
    d⁺  = d                              (offset-free disturbance, estimated by a Kalman filter)

The QP works in the Δu form of the thesis (cost on outputs and on input *moves*). With
``ξ = [δx; δu_prev]`` and the steady-state target ``ξ_ss`` (outputs at the reference for the current
disturbance estimate), the predicted moves are ``Δu_k = −K (ξ_k − ξ_ss) + c_k`` with ``c_k`` free for
the first ``M`` steps (the control horizon) and zero after. ``K = 0`` is the thesis's formulation
(input held after the control horizon); ``K`` = the LQR gain of the same cost is the pre-stabilised
("closed-loop paradigm") form, which keeps the 80-step prediction bounded where the hull is open-loop
unstable (yaw in forward flight) and makes the unconstrained MPC equal to the LQR. Either way the
decision variables are the ``M × 3`` move variables ``c`` (plus slacks).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from blimp.frames import FloatArray
from blimp.linearize import DiscreteModel, LinearModel, discretize, linearize, output_matrix, trim
from blimp.model import N_INPUTS, N_STATES, STATE_NAMES, AirshipModel

SPEED_OUTPUTS = ("u_m_s", "east_m", "altitude_m")
"""Controlled outputs of the speed mode (the thesis's ``[u, py, pz]``)."""
POSITION_OUTPUTS = ("north_m", "east_m", "altitude_m", "yaw_rad")
"""Controlled outputs of the position mode (heading frame, see :mod:`controllers.mpc`)."""
DISTURBANCE_MODELS = ("input", "generalized", "output")
"""``input``: d enters like the force (3); ``generalized``: a disturbance on each velocity, rate and
position-rate row (9: unknown forces, moments and a wind bias); ``output``: a disturbance on each
controlled output (not detectable when an output integrates, as positions do: refused)."""

POSITION_IDX = (6, 7, 8)
YAW_IDX = 11


class DesignError(ValueError):
    """The MPC design cannot be built as configured (the message says which check failed)."""


# ----------------------------------------------------------------------------------------------
# Operating points


@dataclass(frozen=True)
class OperatingPoint:
    """A trim of the nonlinear model: holding station nose-into a head wind of ``airspeed_m_s``.

    Positions and yaw of the trim are zero (the operating frame of :mod:`controllers.mpc`); the
    dynamics do not depend on them, so one trim serves every position and heading. Forward flight at
    air speed ``V`` in still air and holding station nose-into a wind of ``V`` share ``A`` and ``B``;
    they differ only in the position drift, which the wind feed-forward term carries
    (``e = T_s (W − W_trim)`` on the position rows). Between about 2.4 and 2.8 m/s the model has no
    trim within ±5 N (the nose-down branch needs more than 5 N of vertical force, the nose-up branch
    begins at 2.8 m/s); operating points are not placed there.
    """

    airspeed_m_s: float
    x: FloatArray
    """Trim state (12), positions zero, yaw ``yaw_rad``."""
    u: FloatArray
    """Trim force, body FRD, N."""
    wind_ned_m_s: FloatArray
    """Wind of the trim in the operating frame, ``(−V, 0, 0)``."""
    lin: LinearModel
    disc: DiscreteModel
    residual: float
    """Largest derivative left at the trim (should be ~0)."""
    ok: bool
    yaw_rad: float = 0.0
    """Heading of the trim (world frame designs of the speed mode are scheduled in heading too)."""

    @property
    def schedule_value(self) -> float:
        """Longitudinal air speed ``hypot(u, w)`` of the trim (what the scheduler compares)."""
        return float(math.hypot(self.x[0], self.x[2]))


def schedule_variable(x: FloatArray) -> float:
    """Longitudinal air speed of a state, m/s (0 when the air comes from behind)."""
    return float(math.hypot(max(float(x[0]), 0.0), float(x[2]))) if x[0] > 0 else 0.0


def operating_point(model: AirshipModel, airspeed_m_s: float, dt_s: float, altitude_m: float = 1.0,
                    force_limit_n: Sequence[float] | None = None) -> OperatingPoint:
    """Trim holding station in a head wind of ``airspeed_m_s`` (yaw 0), then ``linearize`` + ZOH.

    Several starting guesses (nose down and nose up) are tried and the trim with the smallest force
    within ``force_limit_n`` is kept.
    """
    V = float(airspeed_m_s)
    wind = np.array([-V, 0.0, 0.0])
    limit = np.asarray(model.params.force_limit_n if force_limit_n is None else force_limit_n, dtype=float)
    best = None
    for pitch in (-0.3, 0.0, 0.25, -0.6, 0.6):
        guess = np.zeros(N_STATES)
        guess[0], guess[2], guess[8], guess[10] = V * math.cos(pitch), V * math.sin(pitch), -altitude_m, pitch
        t = trim(model, {"north_m": 0.0, "east_m": 0.0, "altitude_m": altitude_m, "yaw_rad": 0.0},
                 free_states=("u_m_s", "v_m_s", "w_m_s", "roll_rad", "pitch_rad"), wind_ned_m_s=wind,
                 x_guess=guess)
        if not t.ok:
            continue
        score = float(np.max(np.abs(t.u) / limit))
        if best is None or score < best[0] - 1e-9:
            best = (score, t)
    if best is None:
        t = trim(model, {"north_m": 0.0, "east_m": 0.0, "altitude_m": altitude_m, "yaw_rad": 0.0},
                 free_states=("u_m_s", "v_m_s", "w_m_s", "roll_rad", "pitch_rad"), wind_ned_m_s=wind)
    else:
        t = best[1]
    x = t.x.copy()
    x[list(POSITION_IDX)] = 0.0
    x[YAW_IDX] = 0.0
    lin = linearize(model, x, t.u, wind, outputs=STATE_NAMES)
    return OperatingPoint(V, x, t.u.copy(), wind, lin, discretize(lin, dt_s), t.residual, t.ok)


def rotated_operating_point(model: AirshipModel, op: OperatingPoint, yaw_rad: float, dt_s: float) -> OperatingPoint:
    """The same trim turned to heading ``yaw_rad`` (wind turned with it), re-linearised and discretised."""
    x = op.x.copy()
    x[YAW_IDX] = yaw_rad
    wind = rotation_z(yaw_rad) @ op.wind_ned_m_s
    lin = linearize(model, x, op.u, wind, outputs=STATE_NAMES)
    return OperatingPoint(op.airspeed_m_s, x, op.u.copy(), wind, lin, discretize(lin, dt_s), op.residual, op.ok,
                          float(yaw_rad))


def linear_model_at(model: AirshipModel, x: FloatArray, u: FloatArray, wind_ned_m_s: FloatArray,
                    dt_s: float) -> DiscreteModel:
    """Linearise + discretise at any point (time-varying MPC); the affine term carries ``f(x, u, W)``."""
    return discretize(linearize(model, x, u, wind_ned_m_s, outputs=STATE_NAMES), dt_s)


# ----------------------------------------------------------------------------------------------
# Disturbance model, detectability, Kalman filter


def disturbance_matrices(kind: str, Bd_input: FloatArray, outputs: Sequence[str]) -> tuple[FloatArray, FloatArray]:
    """``(B_d, C_d)`` of the disturbance model ``kind`` for a full-state measurement (``C_m = I``)."""
    n = Bd_input.shape[0]
    if kind == "input":
        return Bd_input.copy(), np.zeros((n, Bd_input.shape[1]))
    if kind == "generalized":
        rows = list(range(6)) + list(POSITION_IDX)
        Bd = np.zeros((n, len(rows)))
        for j, i in enumerate(rows):
            Bd[i, j] = 1.0
        return Bd, np.zeros((n, len(rows)))
    if kind == "output":
        Cy = output_matrix(outputs)
        return np.zeros((n, len(outputs))), Cy.T.copy()
    raise DesignError(f"unknown disturbance model {kind!r}; choose from {DISTURBANCE_MODELS}")


def detectability_rank(Ad: FloatArray, Bd: FloatArray, Cm: FloatArray, Cd: FloatArray) -> tuple[int, int]:
    """Rank of ``[[I − A, −B_d], [C_m, C_d]]`` and the rank needed (``n + n_d``)."""
    n = Ad.shape[0]
    M = np.block([[np.eye(n) - Ad, -Bd], [Cm, Cd]])
    s = np.linalg.svd(M, compute_uv=False)
    rank = int(np.sum(s > 1e-9 * max(1.0, float(s[0]))))
    return rank, n + Bd.shape[1]


def check_detectability(Ad: FloatArray, Bd: FloatArray, Cm: FloatArray, Cd: FloatArray, kind: str = "") -> None:
    """Raise :class:`DesignError` unless the disturbance-augmented model is detectable.

    Two conditions (Pannocchia & Rawlings 2003): ``(A, C_m)`` detectable and the rank test
    ``rank [[I − A, −B_d], [C_m, C_d]] = n + n_d``.
    """
    n = Ad.shape[0]
    for lam in np.linalg.eigvals(Ad):
        if abs(lam) >= 1.0 - 1e-9:
            pbh = np.vstack([lam * np.eye(n) - Ad, Cm])
            if np.linalg.matrix_rank(pbh, tol=1e-9) < n:
                raise DesignError(f"(A, C_m) is not detectable: mode {lam:.4g} is unobservable")
    rank, need = detectability_rank(Ad, Bd, Cm, Cd)
    if rank < need:
        what = f"disturbance model {kind!r}" if kind else "disturbance model"
        raise DesignError(
            f"{what} is not detectable: rank [[I-A, -Bd], [C, Cd]] = {rank} < n + nd = {need}. "
            "A disturbance on an output that integrates (a position) cannot be told apart from a state "
            "offset; use the 'input' or 'generalized' disturbance model.")


@dataclass(frozen=True)
class Observer:
    """Steady-state Kalman filter on the augmented model ``z = [δx; d]`` (thesis eq. (27)), filter form."""

    A_aug: FloatArray
    B_aug: FloatArray
    C_aug: FloatArray
    L: FloatArray
    """Gain: ``z ← z⁻ + L (y − C z⁻)``."""
    P: FloatArray
    """A-priori error covariance."""


def kalman_observer(Ad: FloatArray, Bd: FloatArray, Bdist: FloatArray, Cdist: FloatArray,
                    q_state: Sequence[float], q_dist: float, r_meas: Sequence[float]) -> Observer:
    """Steady-state Kalman gain of ``[[A, B_d],[0, I]]`` measured through ``[I, C_d]`` (DARE)."""
    n, nd = Ad.shape[0], Bdist.shape[1]
    A_aug = np.block([[Ad, Bdist], [np.zeros((nd, n)), np.eye(nd)]])
    B_aug = np.vstack([Bd, np.zeros((nd, Bd.shape[1]))])
    C_aug = np.hstack([np.eye(n), Cdist])
    Q = np.diag(np.concatenate([np.asarray(q_state, dtype=float), np.full(nd, float(q_dist))]))
    R = np.diag(np.asarray(r_meas, dtype=float))
    try:
        P = scipy.linalg.solve_discrete_are(A_aug.T, C_aug.T, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"Kalman filter design failed (augmented model not detectable?): {exc}") from None
    L = P @ C_aug.T @ np.linalg.inv(C_aug @ P @ C_aug.T + R)
    return Observer(A_aug, B_aug, C_aug, L, P)


# ----------------------------------------------------------------------------------------------
# LQR and the steady-state target


def lqr(A: FloatArray, B: FloatArray, Q: FloatArray, R: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Discrete LQR: gain ``K`` (``u = −K x``) and cost-to-go ``P``."""
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"LQR design failed (not stabilisable/detectable with these weights?): {exc}") from None
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P


def delta_u_system(Ad: FloatArray, Bd: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``ξ = [δx; δu_prev]`` with input Δu: ``ξ⁺ = A_ξ ξ + B_ξ Δu``."""
    n, m = Bd.shape
    A_xi = np.block([[Ad, Bd], [np.zeros((m, n)), np.eye(m)]])
    B_xi = np.vstack([Bd, np.eye(m)])
    return A_xi, B_xi


def conserved_directions(A: FloatArray, B: FloatArray, rtol: float = 1e-8) -> FloatArray:
    """Orthonormal basis ``W`` of the quantities no input can change: ``Wᵀ A = Wᵀ``, ``Wᵀ B = 0``.

    At hover the tail's side force moves the hull sideways *and* yaws it in a fixed ratio, so one
    combination of side velocity, yaw rate, lateral position and heading is conserved by the linear
    model (it is an uncontrollable mode at 1). The LQR is designed on the complement and the
    steady-state target is kept on the reachable level set of these quantities.
    """
    M = np.hstack([A - np.eye(A.shape[0]), B])
    U, s, _ = np.linalg.svd(M)
    tol = rtol * max(1.0, float(s[0]))
    s_full = np.concatenate([s, np.zeros(A.shape[0] - s.size)])
    return U[:, s_full <= tol]


def lqr_projected(A: FloatArray, B: FloatArray, Q: FloatArray, R: FloatArray, W: FloatArray
                  ) -> tuple[FloatArray, FloatArray]:
    """LQR on the complement of the conserved directions ``W`` (padded back to the full state)."""
    if W.shape[1] == 0:
        return lqr(A, B, Q, R)
    U, _, _ = np.linalg.svd(W, full_matrices=True)
    V = U[:, W.shape[1]:]
    Kz, Pz = lqr(V.T @ A @ V, V.T @ B, V.T @ Q @ V, R)
    return Kz @ V.T, V @ Pz @ V.T


def target_operator(Ad: FloatArray, Bd: FloatArray, C: FloatArray, free: Sequence[int],
                    output_weights: Sequence[float], W: FloatArray | None = None,
                    regularisation: float = 1e-6) -> FloatArray:
    """Linear map ``T`` with ``[x_ss; u_ss] = T @ [−(B_d d + e); r; Wᵀ ξ0]`` (free rows of ``x_ss`` are 0).

    Solves the steady-state target problem ``(A − I) x + B u = −(B_d d + e)``, ``C x = r`` in weighted
    least squares: the dynamic rows with a large weight (a true steady state), the output rows with
    the output weights (a compromise when the reference cannot be held), the conserved quantities
    ``W`` (over the kept entries of ``ξ = [δx; δu]``) at their current values, and a tiny Tikhonov term
    that picks the smallest deviation from the trim when the target is not unique (e.g. the heading
    at hover). ``free`` are states with no steady state and no cost (north in speed mode).
    """
    n, m = Bd.shape
    ny = C.shape[0]
    keep = [i for i in range(n) if i not in set(free)]
    nk = len(keep) + m
    Wk = np.zeros((nk, 0)) if W is None else W
    nw = Wk.shape[1]
    Mdyn = np.hstack([(Ad - np.eye(n))[np.ix_(keep, keep)], Bd[keep]])
    Mout = np.hstack([C[:, keep], np.zeros((ny, m))])
    wy = np.sqrt(np.asarray(output_weights, dtype=float))
    big = 1e3
    Mstack = np.vstack([big * Mdyn, wy[:, None] * Mout, big * Wk.T, regularisation * np.eye(nk)])
    pinv = np.linalg.pinv(Mstack)
    nkx = len(keep)
    T_keep = np.hstack([big * pinv[:, :nkx], pinv[:, nkx:nkx + ny] * wy[None, :],
                        big * pinv[:, nkx + ny:nkx + ny + nw]])
    T = np.zeros((n + m, n + ny + nw))
    rows = keep + list(range(n, n + m))
    cols = keep + list(range(n, n + ny + nw))
    T[np.ix_(rows, cols)] = T_keep
    return T


# ----------------------------------------------------------------------------------------------
# Condensing


@dataclass(frozen=True)
class Condensed:
    """The condensed QP in the move variables ``c`` (``M·m``) for initial error ``ε0 = ξ0 − ξ_ss``.

    Cost ``½ cᵀ H c + (F_e ε0 + F_r ρ)ᵀ c`` (``ρ = C x_ss − r``, the target's output residual).
    Stacked predictions over ``k = 0..N``: ``ε_k = Ψ_k ε0 + Γ_k c + k·δ`` and the applied deviation
    input ``δu_k = u_ss + U_e[k] ε0 + U_c[k] c`` (``k = 0..N−1``).
    """

    H: FloatArray
    F_e: FloatArray
    F_r: FloatArray
    Psi: FloatArray
    """(N+1, nξ, nξ)."""
    Gamma: FloatArray
    """(N+1, nξ, M·m)."""
    U_e: FloatArray
    """(N, m, nξ)."""
    U_c: FloatArray
    """(N, m, M·m)."""
    Phi: FloatArray
    K: FloatArray


def condense_reference(A_xi: FloatArray, B_xi: FloatArray, K: FloatArray, Q_xi: FloatArray, R: FloatArray,
             Q_N: FloatArray, C_xi: FloatArray, Q_y: FloatArray, N: int, M: int) -> Condensed:
    """Reference (slow, einsum) condensing used by the tests: the recursion ``Ψ_{k+1} = Φ Ψ_k``, ``Φ = A_ξ − B_ξ K``."""
    nxi, m = B_xi.shape
    nc = M * m
    Phi = A_xi - B_xi @ K
    Psi = np.empty((N + 1, nxi, nxi))
    Psi[0] = np.eye(nxi)
    G = np.empty((N, nxi, m))
    G[0] = B_xi
    for k in range(1, N + 1):
        Psi[k] = Phi @ Psi[k - 1]
        if k < N:
            G[k] = Phi @ G[k - 1]
    Gamma = np.zeros((N + 1, nxi, nc))
    for j in range(M):
        # c_j enters at step j+1 onward: Γ_k[:, j] = Φ^{k-1-j} B_ξ
        Gamma[j + 1:, :, j * m:(j + 1) * m] = G[: N - j]
    # moves Δu_k = −K ε_k + S_k c  (k = 0..N−1)
    S = np.zeros((N, m, nc))
    for j in range(M):
        S[j, :, j * m:(j + 1) * m] = np.eye(m)
    KG = np.einsum("ia,kaj->kij", K, Gamma[:N])
    Du_c = S - KG
    Du_e = -np.einsum("ia,kab->kib", K, Psi[:N])
    Eu = np.hstack([np.zeros((m, nxi - m)), np.eye(m)])
    U_c = np.einsum("ia,kaj->kij", Eu, Gamma[:N]) + Du_c
    U_e = np.einsum("ia,kab->kib", Eu, Psi[:N]) + Du_e
    # cost over k = 1..N (states) and k = 0..N−1 (moves)
    Gs = Gamma[1:]
    QG = np.einsum("ab,kbj->kaj", Q_xi, Gs)
    QG[-1] += Q_N @ Gs[-1]
    H = np.einsum("kai,kaj->ij", Gs, QG)
    RD = np.einsum("ab,kbj->kaj", R, Du_c)
    H += np.einsum("kai,kaj->ij", Du_c, RD)
    H = 0.5 * (H + H.T)
    F_e = np.einsum("kai,kab->ib", QG, Psi[1:]) + np.einsum("kai,kab->ib", RD, Du_e)
    F_r = np.einsum("kai,ab->ib", Gs, C_xi.T @ Q_y)
    return Condensed(H, F_e, F_r, Psi, Gamma, U_e, U_c, Phi, K)


def thesis_prediction_matrices(Ad: FloatArray, Bd: FloatArray, C: FloatArray, N: int, M: int
                               ) -> tuple[FloatArray, FloatArray]:
    """``S_x`` and ``S_u`` of thesis eq. (29)-(30) for the increment model (independent reference).

    ``Y_p = S_x Δx(k) + I y(k) + S_u ΔU`` with ``S_x`` rows ``Σ_{i=1}^{k} C A^i`` and ``S_u`` blocks
    ``Σ_{i=1}^{k−j} C A^{i−1} B``. Used by the tests to check the condensed QP against eq. (39).
    """
    ny, n = C.shape
    m = Bd.shape[1]
    Sx = np.zeros((N * ny, n))
    Su = np.zeros((N * ny, M * m))
    Ai = np.eye(n)
    acc_x = np.zeros((ny, n))
    blocks = []  # Σ_{i=1}^{k} C A^{i-1} B
    acc_u = np.zeros((ny, m))
    for k in range(1, N + 1):
        acc_u = acc_u + C @ Ai @ Bd
        Ai = Ai @ Ad
        acc_x = acc_x + C @ Ai
        Sx[(k - 1) * ny:k * ny] = acc_x
        blocks.append(acc_u.copy())
    for k in range(1, N + 1):
        for j in range(min(k, M)):
            Su[(k - 1) * ny:k * ny, j * m:(j + 1) * m] = blocks[k - 1 - j]
    return Sx, Su


def spectral_radius(A: FloatArray) -> float:
    """Largest eigenvalue modulus."""
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def rotation_z(yaw_rad: float) -> FloatArray:
    """Yaw rotation, frame → world (``p_world = R p_frame``)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


__all__ = [
    "DISTURBANCE_MODELS",
    "N_INPUTS",
    "N_STATES",
    "POSITION_OUTPUTS",
    "SPEED_OUTPUTS",
    "Condensed",
    "DesignError",
    "Observer",
    "OperatingPoint",
    "check_detectability",
    "condense_reference",
    "conserved_directions",
    "delta_u_system",
    "detectability_rank",
    "disturbance_matrices",
    "kalman_observer",
    "linear_model_at",
    "lqr",
    "lqr_projected",
    "operating_point",
    "rotated_operating_point",
    "rotation_z",
    "schedule_variable",
    "spectral_radius",
    "target_operator",
    "thesis_prediction_matrices",
]
