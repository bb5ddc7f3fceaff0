"""Time-varying MPC: re-linearised and re-discretised at the current estimate every step (``name = "tvmpc"``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from blimp.frames import FloatArray
from blimp.linearize import linearize
from blimp.model import N_INPUTS, N_STATES
from controllers.mpc import kernels
from controllers.mpc.design import delta_u_system
from controllers.mpc.linear import LinearMpc, StepModel, deviation
from controllers.mpc.observer import ScheduledPoint
from controllers.mpc.qp import Design


class TimeVaryingMpc(LinearMpc):
    """MPC re-linearised and re-discretised at the current estimate every step (``name = "tvmpc"``).

    Each step: ``linearize`` of the compiled model at ``(x̂, u_prev, W)``, ZOH with the affine term
    (compiled), the condensing recursion (compiled), the steady-state target (compiled least squares)
    and ``update(Px=, Ax=, q=, l=, u=)`` of the scheduled design's OSQP instance (same sparsity
    pattern). The prestabilising gain, the terminal cost and the Kalman gain come from the nearest
    scheduled operating point. The target is an equilibrium of the trim family, not of the current
    linearisation: its drift is carried in the condensed pieces.
    """

    name = "tvmpc"
    _heading_points = False
    _last_lin: tuple[tuple[int, bytes, bytes, bytes], StepModel] | None = None
    """The last linearisation and its key (model version, the point's bytes)."""

    def _linearise(self, x_f: FloatArray, u: FloatArray, wind_f: FloatArray) -> StepModel:
        """The linearisation and ZOH at ``(x_f, u, wind_f)``; the target and the prediction of one step ask
        for the same point, so the last one is kept (keyed on the exact values)."""
        key = (self._model_version, x_f.tobytes(), u.tobytes(), wind_f.tobytes())
        last = self._last_lin
        if last is not None and last[0] == key:
            return replace(last[1])  # its own record (the step sets its gain); the arrays are only read
        sm = self._linearise_at(x_f, u, wind_f)
        self._last_lin = (key, sm)
        return replace(sm)

    def _linearise_at(self, x_f: FloatArray, u: FloatArray, wind_f: FloatArray) -> StepModel:
        x_lin = x_f.copy()
        x_lin[6:9] = 0.0
        lin = linearize(self.model, x_lin, u, wind_f, outputs=())
        Ad = np.empty((N_STATES, N_STATES))
        Bd = np.empty((N_STATES, N_INPUTS))
        e = np.empty(N_STATES)
        kernels.zoh_into(lin.A, lin.B, lin.f0, self.dt_s, Ad, Bd, e)
        return StepModel(x_lin, u.copy(), Ad, Bd, e, np.zeros((N_INPUTS, N_STATES + N_INPUTS)))

    def _initial_disturbance(self, pt: ScheduledPoint, dx: FloatArray, x_f: FloatArray,
                             wind_f: FloatArray) -> FloatArray:
        sm = self._linearise(x_f, self.u_applied, wind_f)
        return self._fit_disturbance(pt, -sm.e)

    def _transfer_disturbance(self, old: ScheduledPoint, new: ScheduledPoint, dx_old: FloatArray, d_old: FloatArray,
                              wind_f: FloatArray) -> FloatArray:
        # the prediction model is the current linearisation whichever design is scheduled: keep d,
        # unless the model itself changed (buoyancy update)
        if old.version == new.version:
            return d_old
        return super()._transfer_disturbance(old, new, dx_old, d_old, wind_f)

    def _step_model(self, design: Design, pt: ScheduledPoint, x_hat_f: FloatArray, wind_f: FloatArray,
                    x_ss_abs: FloatArray, u_ss_abs: FloatArray, d_hat: FloatArray) -> StepModel:
        sm = self._linearise(x_hat_f, self.u_applied, wind_f)
        xi_ss = deviation(x_ss_abs, u_ss_abs, sm)
        A_xi, B_xi = delta_u_system(sm.Ad, sm.Bd)
        # the target is an equilibrium of the trim family, not of this linearisation: carry the drift
        drift = A_xi @ xi_ss - xi_ss
        drift[:N_STATES] += pt.Bdist @ d_hat + sm.e
        drift[6:9] -= self.dt_s * self._v_ref_f  # position mode: the frame moves with the reference
        for i in design.free:
            drift[i] = 0.0
        if self.config.prediction == "prestabilized" and self.config.tv_riccati_iterations > 0:
            K, Q_N = self._local_gain(design, A_xi, B_xi)
        else:
            K, Q_N = design.K, design.Q_N
        sm.K = K
        design.pieces = design.condense(A_xi, B_xi, drift, K, Q_N)
        design.fill()
        design.update_solver_matrices()
        return sm

    def _local_gain(self, design: Design, A_xi: FloatArray, B_xi: FloatArray) -> tuple[FloatArray, FloatArray]:
        """LQR gain of the current linearisation by a few warm-started Riccati iterations."""
        keep = design.keep
        P = self._riccati.get(id(design))
        if P is None:
            P = np.ascontiguousarray(design.P_N[np.ix_(keep, keep)])
            self._riccati[id(design)] = P
        Kr = np.empty((N_INPUTS, len(keep)))
        kernels.riccati_into(np.ascontiguousarray(A_xi[np.ix_(keep, keep)]), np.ascontiguousarray(B_xi[keep]),
                                 np.ascontiguousarray(design.Q_xi[np.ix_(keep, keep)]), design.R, P,
                                 self.config.tv_riccati_iterations, self.config.tv_riccati_discount, Kr)
        K = np.zeros((N_INPUTS, design.n_xi))
        K[:, keep] = Kr
        Q_N = np.zeros((design.n_xi, design.n_xi))
        if self.config.terminal_cost:
            Q_N[np.ix_(keep, keep)] = P
            Q_N -= design.Q_xi
        return K, Q_N

    def reset(self, force_body_n: FloatArray | None = None) -> None:
        """See :meth:`LinearMpc.reset` (also forgets the Riccati iterates)."""
        self._riccati: dict[int, FloatArray] = {}
        self._last_lin = None
        super().reset(force_body_n)

    def _target_disturbance(self, pt: ScheduledPoint, x_hat_f: FloatArray, d_hat: FloatArray,
                            wind_f: FloatArray) -> FloatArray:
        # d is defined against the current linearisation; re-express it for the trim's model
        sm = self._linearise(x_hat_f, self.u_applied, wind_f)
        local = ScheduledPoint(replace(pt.op, x=sm.x_lin, u=sm.u_lin, wind_ned_m_s=wind_f.copy(),
                               disc=replace(pt.op.disc, Ad=sm.Ad, Bd=sm.Bd, dd=sm.e)), pt.obs, pt.Bdist, pt.version)
        dx = x_hat_f - sm.x_lin
        return self._transfer_disturbance_exact(local, pt, dx, d_hat, wind_f)



__all__ = ["TimeVaryingMpc"]
