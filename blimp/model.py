"""The nonlinear 6-DOF airship model (thesis eq. (1)-(6)) as a value: ``f(x, u, wind) -> x_dot``.

State ``x`` (12, see ``STATE_NAMES``): air-relative body velocity ``[u v w]`` (FRD, m/s; the thesis's
``U_A``), body rates ``[p q r]`` (rad/s), position of the centre of volume ``[north east down]`` (m),
ZYX Euler angles ``[roll pitch yaw]`` (rad). Input ``f`` (3): propulsive force in body FRD, N; the
main propeller's ``Fx, Fz`` act at ``main_prop_arm_frd_m``, the tail's ``Fy`` at
``tail_prop_arm_frd_m``. Exogenous: wind velocity and wind acceleration, world NED.

Equations (Kirchhoff form about the centre of volume, ``ν = [v_air, ω]``)::

    M_gen ν̇ = τ_gravity + τ_propulsion + τ_aero − [ω×P ; ω×H + v×P] − τ_wind
    P, H    = momenta of M_gen ν (the −v×P term is the Munk moment of the added mass)
    τ_wind  = [(m − ρV) R Ẇ ; M ρ_cm × R Ẇ]         (thesis's R·Ẇ terms, with buoyancy in
                                                     accelerating air: Froude-Krylov)
    ṗ_ned   = R_world_body v_air + W
    Θ̇       = T(roll, pitch) ω

The right-hand side is compiled with numba, so one call costs well under a microsecond; the
emulator, the trim/linearisation (``blimp.linearize``) and the MPC all use this one function.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import ArrayLike

from blimp.frames import FloatArray, R_world_body
from blimp.params import (
    K_ADDED_T,
    K_DLIN,
    K_DPY,
    K_DROLL,
    K_FIN,
    K_G,
    K_KAX,
    K_KCR,
    K_KROT,
    K_LBP,
    K_LFP,
    K_MASS,
    K_MGEN,
    K_MINV,
    K_MUNK_CORR,
    K_NET_MASS,
    K_RHO,
    THESIS_BLIMP,
    AirshipParams,
    ModelConstants,
)

STATE_NAMES = (
    "u_m_s", "v_m_s", "w_m_s",
    "p_rad_s", "q_rad_s", "r_rad_s",
    "north_m", "east_m", "down_m",
    "roll_rad", "pitch_rad", "yaw_rad",
)
"""Names of the 12 states; ``u, v, w`` are air-relative, body FRD."""
INPUT_NAMES = ("fx_n", "fy_n", "fz_n")
"""Names of the 3 inputs: propulsive force, body FRD, N."""
N_STATES = 12
N_INPUTS = 3

IU, IV, IW, IP, IQ, IR, IN, IE, ID, IROLL, IPITCH, IYAW = range(12)


@nb.njit(cache=True, fastmath=False)
def rhs_into(x, f, wind, wind_acc, c, out):  # pragma: no cover - compiled
    """Write ``x_dot`` into ``out``. Compiled; arguments are 1-D float64 arrays (see module doc)."""
    u, v, w = x[0], x[1], x[2]
    p, q, r = x[3], x[4], x[5]
    cf, sf = math.cos(x[9]), math.sin(x[9])
    ct, st = math.cos(x[10]), math.sin(x[10])
    cp, sp = math.cos(x[11]), math.sin(x[11])
    # R_body_world rows (thesis eq. (1))
    r00 = ct * cp
    r01 = ct * sp
    r02 = -st
    r10 = st * cp * sf - cf * sp
    r11 = st * sp * sf + cf * cp
    r12 = ct * sf
    r20 = st * cp * cf + sf * sp
    r21 = st * sp * cf - sf * cp
    r22 = ct * cf
    # wind acceleration in body
    awx = r00 * wind_acc[0] + r01 * wind_acc[1] + r02 * wind_acc[2]
    awy = r10 * wind_acc[0] + r11 * wind_acc[1] + r12 * wind_acc[2]
    awz = r20 * wind_acc[0] + r21 * wind_acc[1] + r22 * wind_acc[2]
    g = c[K_G]
    mnet = c[K_NET_MASS]
    ms = c[K_MASS]
    rx, ry, rz = c[K_RHO], c[K_RHO + 1], c[K_RHO + 2]
    # --- gravity and buoyancy: net weight at CV, structural weight's moment about CV
    wgt = mnet * g
    fx_t = wgt * r02
    fy_t = wgt * r12
    fz_t = wgt * r22
    gx, gy, gz = ms * g * r02, ms * g * r12, ms * g * r22
    mx_t = ry * gz - rz * gy
    my_t = rz * gx - rx * gz
    mz_t = rx * gy - ry * gx
    # --- propulsion: main (Fx, Fz) at L_fp, tail (Fy) at L_bp
    fx, fy, fz = f[0], f[1], f[2]
    ax, ay, az = c[K_LFP], c[K_LFP + 1], c[K_LFP + 2]
    bx, by, bz = c[K_LBP], c[K_LBP + 1], c[K_LBP + 2]
    fx_t += fx
    fy_t += fy
    fz_t += fz
    mx_t += ay * fz - az * 0.0 + (by * 0.0 - bz * fy)
    my_t += az * fx - ax * fz
    mz_t += ax * 0.0 - ay * fx + bx * fy
    # --- hull aerodynamics (A0, M0): axial and cross-flow drag, rotational damping
    dl = c[K_DLIN]
    vc = math.sqrt(v * v + w * w)
    fx_t -= (c[K_KAX] * abs(u) + dl) * u
    fy_t -= (c[K_KCR] * vc + dl) * v
    fz_t -= (c[K_KCR] * vc + dl) * w
    mx_t -= c[K_DROLL] * p
    my_t -= (c[K_DPY] + c[K_KROT] * abs(q)) * q
    mz_t -= (c[K_DPY] + c[K_KROT] * abs(r)) * r
    # viscous correction of the Munk moment: give back (1 - efficiency) of -v × (M_A,t v)
    kc = c[K_MUNK_CORR]
    xa, ya, za = c[K_ADDED_T] * u, c[K_ADDED_T + 1] * v, c[K_ADDED_T + 2] * w
    mx_t += kc * (v * za - w * ya)
    my_t += kc * (w * xa - u * za)
    mz_t += kc * (u * ya - v * xa)
    # --- tail fins (FINNED_BLIMP): lift against the local cross-flow at the fins, -½ρSa |u| v_local
    kf = c[K_FIN]
    if kf != 0.0:
        xf = c[K_FIN + 1]
        v_loc = v + r * xf  # v + (ω × r_fin)_y with r_fin = (xf, 0, 0)
        w_loc = w - q * xf
        fyf = -kf * abs(u) * v_loc
        fzf = -kf * abs(u) * w_loc
        fy_t += fyf
        fz_t += fzf
        my_t += -xf * fzf
        mz_t += xf * fyf
    # --- wind acceleration (thesis R·Ẇ terms; buoyancy of accelerating air)
    fx_t -= mnet * awx
    fy_t -= mnet * awy
    fz_t -= mnet * awz
    mx_t -= ms * (ry * awz - rz * awy)
    my_t -= ms * (rz * awx - rx * awz)
    mz_t -= ms * (rx * awy - ry * awx)
    # --- Coriolis and centripetal terms in Kirchhoff form (includes the Munk moment)
    mg = c[K_MGEN:K_MGEN + 36]
    P0 = mg[0] * u + mg[1] * v + mg[2] * w + mg[3] * p + mg[4] * q + mg[5] * r
    P1 = mg[6] * u + mg[7] * v + mg[8] * w + mg[9] * p + mg[10] * q + mg[11] * r
    P2 = mg[12] * u + mg[13] * v + mg[14] * w + mg[15] * p + mg[16] * q + mg[17] * r
    H0 = mg[18] * u + mg[19] * v + mg[20] * w + mg[21] * p + mg[22] * q + mg[23] * r
    H1 = mg[24] * u + mg[25] * v + mg[26] * w + mg[27] * p + mg[28] * q + mg[29] * r
    H2 = mg[30] * u + mg[31] * v + mg[32] * w + mg[33] * p + mg[34] * q + mg[35] * r
    fx_t -= q * P2 - r * P1
    fy_t -= r * P0 - p * P2
    fz_t -= p * P1 - q * P0
    mx_t -= (q * H2 - r * H1) + (v * P2 - w * P1)
    my_t -= (r * H0 - p * H2) + (w * P0 - u * P2)
    mz_t -= (p * H1 - q * H0) + (u * P1 - v * P0)
    # --- accelerations
    mi = c[K_MINV:K_MINV + 36]
    for i in range(6):
        out[i] = (mi[6 * i] * fx_t + mi[6 * i + 1] * fy_t + mi[6 * i + 2] * fz_t
                  + mi[6 * i + 3] * mx_t + mi[6 * i + 4] * my_t + mi[6 * i + 5] * mz_t)
    # --- kinematics: position (ground velocity = R_world_body v_air + W), Euler rates
    out[6] = r00 * u + r10 * v + r20 * w + wind[0]
    out[7] = r01 * u + r11 * v + r21 * w + wind[1]
    out[8] = r02 * u + r12 * v + r22 * w + wind[2]
    tt = st / ct
    out[9] = p + (q * sf + r * cf) * tt
    out[10] = q * cf - r * sf
    out[11] = (q * sf + r * cf) / ct


@nb.njit(cache=True)
def rk4_into(x, f, wind, wind_acc, dt, c, out, k1, k2, k3, k4, xt, wt):  # pragma: no cover
    """One RK4 step of length ``dt`` with the force held and the wind extrapolated linearly.

    ``k1`` holds ``x_dot`` at the start of the step on return (used for the accelerometer).
    Scratch arrays are passed in so the inner loop allocates nothing.
    """
    n = x.shape[0]
    rhs_into(x, f, wind, wind_acc, c, k1)
    h = 0.5 * dt
    for i in range(n):
        xt[i] = x[i] + h * k1[i]
    for i in range(3):
        wt[i] = wind[i] + h * wind_acc[i]
    rhs_into(xt, f, wt, wind_acc, c, k2)
    for i in range(n):
        xt[i] = x[i] + h * k2[i]
    rhs_into(xt, f, wt, wind_acc, c, k3)
    for i in range(n):
        xt[i] = x[i] + dt * k3[i]
    for i in range(3):
        wt[i] = wind[i] + dt * wind_acc[i]
    rhs_into(xt, f, wt, wind_acc, c, k4)
    for i in range(n):
        out[i] = x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@nb.njit(cache=True)
def actuator_into(f_state, cmd, dt, limit, tau, rate, out):  # pragma: no cover
    """Saturate the command per axis, apply first-order lag and an optional slew limit."""
    alpha = 1.0 - math.exp(-dt / tau) if tau > 0 else 1.0
    for i in range(3):
        target = cmd[i]
        if not math.isfinite(target):
            target = 0.0
        if target > limit[i]:
            target = limit[i]
        elif target < -limit[i]:
            target = -limit[i]
        step = alpha * (target - f_state[i])
        max_step = rate * dt
        if step > max_step:
            step = max_step
        elif step < -max_step:
            step = -max_step
        out[i] = f_state[i] + step


@nb.njit(cache=True)
def simulate_into(x0, f0, cmd, wind, wind_acc, dt, c, limit, tau, rate,
                  out_x, out_f, out_xdot, out_sf):  # pragma: no cover - compiled
    """Integrate ``cmd.shape[0]`` steps from ``x0`` with motor state ``f0``.

    Per step ``k``: the actuator moves toward ``cmd[k]``, then RK4 over ``dt`` with wind ``wind[k]``,
    ``wind_acc[k]``. Writes the state after each step to ``out_x[k]``, the applied force to
    ``out_f[k]``, ``x_dot`` at the start of the step to ``out_xdot[k]`` and the specific force
    (accelerometer reading at the centre of volume, body FRD) to ``out_sf[k]``.
    """
    n = cmd.shape[0]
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
    g = c[K_G]
    for k in range(n):
        actuator_into(fs, cmd[k], dt, limit, tau, rate, fn)
        fs[:] = fn
        rk4_into(x, fs, wind[k], wind_acc[k], dt, c, xn, k1, k2, k3, k4, xt, wt)
        # specific force at the start of the step: v̇ + ω×v + R Ẇ − R g
        cf, sf = math.cos(x[9]), math.sin(x[9])
        ct, st = math.cos(x[10]), math.sin(x[10])
        cp, sp = math.cos(x[11]), math.sin(x[11])
        wa = wind_acc[k]
        awx = ct * cp * wa[0] + ct * sp * wa[1] - st * wa[2]
        awy = (st * cp * sf - cf * sp) * wa[0] + (st * sp * sf + cf * cp) * wa[1] + ct * sf * wa[2]
        awz = (st * cp * cf + sf * sp) * wa[0] + (st * sp * cf - sf * cp) * wa[1] + ct * cf * wa[2]
        u, v, w, p, q, r = x[0], x[1], x[2], x[3], x[4], x[5]
        out_sf[k, 0] = k1[0] + (q * w - r * v) + awx - g * (-st)
        out_sf[k, 1] = k1[1] + (r * u - p * w) + awy - g * (ct * sf)
        out_sf[k, 2] = k1[2] + (p * v - q * u) + awz - g * (ct * cf)
        for i in range(12):
            out_xdot[k, i] = k1[i]
            x[i] = xn[i]
            out_x[k, i] = xn[i]
        for i in range(3):
            out_f[k, i] = fs[i]


@nb.njit(cache=True, parallel=True)
def simulate_batch_into(X0, F0, cmd, wind, wind_acc, dt, c, limit, tau, rate,
                        out_x, out_f):  # pragma: no cover - compiled
    """Integrate a batch of vehicles (leading axis) in parallel; keeps only final states.

    ``cmd``, ``wind``, ``wind_acc`` have shape ``(B, N, 3)``; ``out_x`` ``(B, 12)`` and ``out_f``
    ``(B, 3)`` receive the final state and motor force of each vehicle.
    """
    b_count = X0.shape[0]
    n = cmd.shape[1]
    for b in nb.prange(b_count):
        x = X0[b].copy()
        fs = F0[b].copy()
        fn = np.empty(3)
        xn = np.empty(12)
        k1 = np.empty(12)
        k2 = np.empty(12)
        k3 = np.empty(12)
        k4 = np.empty(12)
        xt = np.empty(12)
        wt = np.empty(3)
        for k in range(n):
            actuator_into(fs, cmd[b, k], dt, limit, tau, rate, fn)
            fs[:] = fn
            rk4_into(x, fs, wind[b, k], wind_acc[b, k], dt, c, xn, k1, k2, k3, k4, xt, wt)
            x[:] = xn
        out_x[b] = x
        out_f[b] = fs


@dataclass(frozen=True)
class Trajectory:
    """Result of :meth:`AirshipModel.simulate`: arrays over ``N`` steps (time along axis 0)."""

    x: FloatArray
    """States after each step, (N, 12)."""
    force_body_n: FloatArray
    """Force the motors applied during each step, body FRD, (N, 3)."""
    x_dot: FloatArray
    """State derivative at the start of each step, (N, 12)."""
    specific_force_body_m_s2: FloatArray
    """Accelerometer reading at the centre of volume at the start of each step, body FRD, (N, 3)."""


class AirshipModel:
    """The plant as a value: parameters plus the compiled right-hand side.

    ``f(x, u, wind_ned_m_s, wind_acc_ned_m_s2)`` is the python-control style entry point; the
    ``simulate`` methods integrate many steps in compiled code.
    """

    def __init__(self, params: AirshipParams = THESIS_BLIMP) -> None:
        self.params = params
        self.constants = ModelConstants.from_params(params).values
        self._limit = np.asarray(params.force_limit_n, dtype=float)
        self._zero3 = np.zeros(3)

    def f(self, x: ArrayLike, u: ArrayLike, wind_ned_m_s: ArrayLike | None = None,
          wind_acc_ned_m_s2: ArrayLike | None = None) -> FloatArray:
        """State derivative ``x_dot`` (12) for state ``x``, force ``u`` and the wind."""
        out = np.empty(N_STATES)
        rhs_into(
            np.asarray(x, dtype=float), np.asarray(u, dtype=float),
            self._zero3 if wind_ned_m_s is None else np.asarray(wind_ned_m_s, dtype=float),
            self._zero3 if wind_acc_ned_m_s2 is None else np.asarray(wind_acc_ned_m_s2, dtype=float),
            self.constants, out,
        )
        return out

    def step(self, x: ArrayLike, u: ArrayLike, dt_s: float, wind_ned_m_s: ArrayLike | None = None,
             wind_acc_ned_m_s2: ArrayLike | None = None) -> FloatArray:
        """One RK4 step with the force ``u`` applied exactly (no actuator dynamics)."""
        out = np.empty(N_STATES)
        k1, k2, k3, k4, xt = (np.empty(N_STATES) for _ in range(5))
        rk4_into(
            np.asarray(x, dtype=float), np.asarray(u, dtype=float),
            self._zero3 if wind_ned_m_s is None else np.asarray(wind_ned_m_s, dtype=float),
            self._zero3 if wind_acc_ned_m_s2 is None else np.asarray(wind_acc_ned_m_s2, dtype=float),
            float(dt_s), self.constants, out, k1, k2, k3, k4, xt, np.empty(3),
        )
        return out

    def simulate(self, x0: ArrayLike, cmd_body_n: ArrayLike, dt_s: float, *, motor_force0_n: ArrayLike | None = None,
                 wind_ned_m_s: ArrayLike | None = None, wind_acc_ned_m_s2: ArrayLike | None = None,
                 actuators: bool = True) -> Trajectory:
        """Integrate ``len(cmd_body_n)`` steps of ``dt_s`` with saturation, motor lag and slew limit.

        ``wind_*`` are ``(N, 3)`` arrays (or ``None`` for still air). With ``actuators=False`` the
        command is applied exactly (for comparisons with the linearisation).
        """
        cmd = np.ascontiguousarray(cmd_body_n, dtype=float).reshape(-1, 3)
        n = cmd.shape[0]
        wind = np.zeros((n, 3)) if wind_ned_m_s is None else np.ascontiguousarray(wind_ned_m_s, dtype=float)
        wacc = np.zeros((n, 3)) if wind_acc_ned_m_s2 is None else np.ascontiguousarray(
            wind_acc_ned_m_s2, dtype=float)
        f0 = np.zeros(3) if motor_force0_n is None else np.asarray(motor_force0_n, dtype=float)
        if actuators:
            limit, tau, rate = self._limit, self.params.motor_time_constant_s, self.params.force_rate_limit_n_s
        else:
            limit, tau, rate = np.full(3, np.inf), 0.0, np.inf
        out_x = np.empty((n, N_STATES))
        out_f = np.empty((n, 3))
        out_xdot = np.empty((n, N_STATES))
        out_sf = np.empty((n, 3))
        simulate_into(np.asarray(x0, dtype=float), f0, cmd, wind, wacc, float(dt_s), self.constants,
                      limit, float(tau), float(rate), out_x, out_f, out_xdot, out_sf)
        return Trajectory(out_x, out_f, out_xdot, out_sf)

    def simulate_batch(self, X0: ArrayLike, cmd_body_n: ArrayLike, dt_s: float, *,
                       wind_ned_m_s: ArrayLike | None = None,
                       wind_acc_ned_m_s2: ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
        """Integrate ``B`` vehicles at once (parallel over cores); returns final states and forces."""
        X = np.ascontiguousarray(X0, dtype=float).reshape(-1, N_STATES)
        cmd = np.ascontiguousarray(cmd_body_n, dtype=float)
        b, n = cmd.shape[0], cmd.shape[1]
        wind = np.zeros((b, n, 3)) if wind_ned_m_s is None else np.ascontiguousarray(wind_ned_m_s, dtype=float)
        wacc = np.zeros((b, n, 3)) if wind_acc_ned_m_s2 is None else np.ascontiguousarray(
            wind_acc_ned_m_s2, dtype=float)
        out_x = np.empty((b, N_STATES))
        out_f = np.empty((b, 3))
        simulate_batch_into(X, np.zeros((b, 3)), cmd, wind, wacc, float(dt_s), self.constants, self._limit,
                            self.params.motor_time_constant_s, self.params.force_rate_limit_n_s, out_x, out_f)
        return out_x, out_f

    def energy_j(self, x: ArrayLike) -> float:
        """Kinetic (hull and entrained air) plus potential energy, J; conserved without drag or input."""
        xa = np.asarray(x, dtype=float)
        nu = xa[:6]
        p = self.params
        kinetic = 0.5 * float(nu @ p.mass_matrix() @ nu)
        R = R_world_body(xa[IROLL], xa[IPITCH], xa[IYAW])
        cm_down_m = float((R @ np.asarray(p.rho_cm_frd_m))[2])
        net_mass = p.total_mass_kg - p.displaced_air_kg
        potential = -p.gravity_m_s2 * (net_mass * xa[ID] + p.mass_kg * cm_down_m)
        return kinetic + potential
