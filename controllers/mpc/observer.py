"""The offset-free disturbance observer of the MPCs, on the model of one operating point.

The prediction model is augmented with a constant disturbance ``d`` (``input``: like the force;
``generalized``: on each velocity, rate and position-rate row) and a steady-state Kalman filter on
the augmented model (thesis eq. (27), designed by :func:`controllers.mpc.design.kalman_observer`)
estimates ``[δx; d]`` from the full-state estimate of the ground station. The steady-state target
is recomputed from ``d`` every step, which makes the MPC offset-free.

Here: the filter's measurement update, the bumpless first estimate (the measured state taken as a
steady state under the applied force), and the transfer of ``d`` to another operating point that
leaves the one-step prediction unchanged (bumpless switching). All states are in the operating
frame of the step (:mod:`controllers.mpc.heading`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from blimp.frames import FloatArray, wrap_pi
from blimp.model import N_STATES
from controllers.mpc import kernels
from controllers.mpc.design import YAW_IDX, Observer, OperatingPoint


@dataclass
class ScheduledPoint:
    """An operating point with its observer and disturbance matrix (the Kalman filter's model)."""

    op: OperatingPoint
    obs: Observer
    Bdist: FloatArray
    version: int
    """Model version (incremented by each buoyancy update)."""


def trim_drift(op: OperatingPoint, wind_f: FloatArray, dt_s: float) -> FloatArray:
    """Affine term ``e`` of the trim's discrete model with the wind feed-forward (frame coordinates)."""
    e = op.disc.dd.copy()
    e[6:9] += dt_s * (wind_f - op.wind_ned_m_s)
    return e


def trim_deviation(x_f: FloatArray, op: OperatingPoint) -> FloatArray:
    """``x − x_trim`` with the heading difference wrapped."""
    dx = x_f - op.x
    dx[YAW_IDX] = wrap_pi(float(dx[YAW_IDX]))
    return dx


def rotate_disturbance(d: FloatArray, R: FloatArray, disturbance_model: str) -> FloatArray:
    """Rotate the position-rate part of a ``generalized`` disturbance (the others are body quantities)."""
    if disturbance_model != "generalized":
        return d
    out = d.copy()
    out[6:9] = R @ d[6:9]
    return out


def measurement_update(obs: Observer, dx_meas: FloatArray, dx_prior: FloatArray,
                       d_prior: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Kalman correction ``[δx; d] = z⁻ + L (y − δx⁻)`` (deviations from the trim, yaw wrapped)."""
    innov = dx_meas - dx_prior
    innov[YAW_IDX] = wrap_pi(float(innov[YAW_IDX]))
    corr = obs.L @ innov
    return dx_prior + corr[:N_STATES], d_prior + corr[N_STATES:]


def fit_disturbance(Bdist: FloatArray, resid: FloatArray, disturbance_model: str) -> FloatArray:
    """The disturbance that best explains the one-step residual ``resid`` on the velocity/rate rows."""
    rows = list(range(6)) + ([7, 8] if disturbance_model == "generalized" else [])
    return small_lstsq(Bdist[rows], resid[rows])


def initial_disturbance(pt: ScheduledPoint, dx: FloatArray, u_applied: FloatArray, e: FloatArray,
                        disturbance_model: str) -> FloatArray:
    """Disturbance that makes the measured state a steady state under the applied force (bumpless start)."""
    op = pt.op
    resid = dx - (op.disc.Ad @ dx + op.disc.Bd @ (u_applied - op.u) + e)
    return fit_disturbance(pt.Bdist, resid, disturbance_model)


def transfer_disturbance(old: ScheduledPoint, new: ScheduledPoint, dx_old: FloatArray, d_old: FloatArray,
                         u_applied: FloatArray, e_old: FloatArray, e_new: FloatArray,
                         disturbance_model: str) -> FloatArray:
    """Re-express the disturbance at a new operating point so the one-step prediction is unchanged.

    ``e_old`` and ``e_new`` are the affine terms of the two points (:func:`trim_drift`).
    """
    o, n = old.op, new.op
    nxt_old = o.x + o.disc.Ad @ dx_old + o.disc.Bd @ (u_applied - o.u) + old.Bdist @ d_old + e_old
    dx_n = o.x + dx_old - n.x
    dx_n[YAW_IDX] = wrap_pi(float(dx_n[YAW_IDX]))
    nxt_new = n.x + n.disc.Ad @ dx_n + n.disc.Bd @ (u_applied - n.u) + e_new
    rows = list(range(6)) + ([6, 7, 8] if disturbance_model == "generalized" else [])
    return small_lstsq(new.Bdist[rows], (nxt_old - nxt_new)[rows])


def small_lstsq(M: FloatArray, b: FloatArray, regularisation: float = 1e-9) -> FloatArray:
    """``argmin ‖M x − b‖² + ε‖x‖²`` by the compiled QR (no LAPACK threads in the control loop)."""
    n = M.shape[1]
    A = np.vstack([M, regularisation * np.eye(n)])
    rhs = np.concatenate([b, np.zeros(n)])
    out = np.empty(n)
    kernels.lstsq_into(A, rhs, out)
    return out


__all__ = [
    "ScheduledPoint",
    "fit_disturbance",
    "initial_disturbance",
    "measurement_update",
    "rotate_disturbance",
    "small_lstsq",
    "transfer_disturbance",
    "trim_deviation",
    "trim_drift",
]
