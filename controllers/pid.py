"""PID control of the blimp: one loop per output, with the heading managed through the tail force.

Law (one compiled kernel, :func:`pid_law`, used both by :class:`PidController` and by the compiled
closed-loop simulation that the PSO tuner runs, so the two cannot drift apart)::

    F_body = sat( F_ff + loops(e, ẏ) )            per axis within ±force_limit_n

* Feed-forward ``F_ff = R_body_world · F_trim_world``: the hover trim of ``blimp.linearize`` (its
  force is ``[0, 0, −net_weight]`` in the world, 1.848 N up) expressed at the current attitude, so
  it equals the trim force exactly at the trim attitude (16.6° nose down) and stays vertical when
  the hull pitches or rolls.
* Each loop is ``P + I + D`` with the derivative **on the measurement** (never on the error, so a
  set-point step gives no derivative kick), low-pass filtered with ``derivative_filter_s``. Position
  loops differentiate with the estimate's velocity, the speed loop by backward differences of ``u``,
  the heading loop with the Euler yaw rate.
* The integral term is stored in output units, so a gain change or a bumpless reset needs no
  rescaling. Anti-windup: conditional integration (no integration of an error that pushes an axis
  further into saturation) plus back-calculation of the saturation excess with ``1/tracking_time_s``,
  and each integral term is bounded by ``integrator_limit_n``.
* Attitude dampers (stability augmentation, not loops of an output): the tail force against the
  roll rate (the tail hangs 0.56 m below the centre of volume, and the pendulum roll mode at
  2.1 rad/s is almost undamped: without this every sideways move leaves the hull rocking), and the
  forward force against the pitch rate and the washed-out pitch (the main propeller hangs 0.82 m
  below the centre of volume).

Reference modes (``blimp.wire.Reference``):

* ``"speed"`` (the thesis's ``[u, py, pz]``): ``fx`` holds the forward air speed ``u``; ``fz`` the
  altitude (world vertical force divided by the body-z tilt); ``fy`` the east position. At forward
  speed the hull is yaw-unstable (Munk moment, no fins), so with ``σ = ramp(|u_ref|)`` going from 0
  (hover) to 1 (cruise) the tail force changes from the east loop to a heading loop whose set-point
  is the track heading (``yaw_rad``, or north, the thesis's x axis) turned by a line-of-sight angle
  ``atan(e_east / lookahead_m)`` toward the east target. In hover the heading is held only loosely
  (``hold_heading_share``): the only yaw actuator is the tail, which also pushes sideways, and yaw
  and lateral position are then nearly uncontrollable together (a sideways move by the tail force
  alone turns the hull by about 0.4-0.7 rad per metre), so the thesis's own hover y-step reference
  drifts in heading; the position mode, where the main propeller helps, is the better reference there.
* ``"position"`` (``[north, east, altitude]`` + heading): the world position errors are expressed in
  the levelled heading frame (along / lateral / vertical), each with its PID, and rotated into the
  body with the pitch and roll; ``fx`` and ``fz`` take their components, ``fy`` the lateral one
  (weighted by the lateral share of the heading mode) plus the heading loop (tail moment ``M = fy·x_tail``).
  Desired heading (cascade): the reference yaw when given; otherwise, for a moving reference (line
  track), along its velocity with a line-of-sight correction toward the path; otherwise into the wind
  (by default tail first, ``steering.tail_into_wind``) when the wind estimate exceeds
  ``into_wind_min_m_s`` (plus a crab angle ``crab_rad_per_m · e_lateral`` that lets the wind push the
  hull sideways toward the target); otherwise toward the target when it is farther
  than ``far_radius_m`` (the strong main propeller then does the travelling); otherwise the heading
  held only loosely (``hold_heading_share`` of the heading loop's P and I, the full yaw-rate damping)
  until the target is again farther than ``far_radius_m`` (hysteresis down to ``near_radius_m``).

The heading error is limited (``steering.max_heading_error_deg``, 30° by default: a large turn goes at a
bounded rate instead of a saturated tail force that rolls the hull). Heading management lives in
:func:`steer`, shared with the sliding-mode controller.

Wind: no trim holds a fixed heading in a crosswind (the tail force that balances the side drag also
yaws the hull), so any wind above ``into_wind_min_m_s`` turns the hull's axis into it (tail first by
default: see ``SteeringConfig.tail_into_wind``). Above about 2.2 m/s head wind the hover trim's
nose-down branch ends (the Munk moment beats the pendulum) and no trim exists up to about 2.85 m/s.

Bumpless switching: ``reset(F)`` makes the first step solve the integrators so that the output is
exactly ``F`` for that step's inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from blimp.config import require
from blimp.frames import FloatArray, R_world_body
from blimp.linearize import hover_trim
from blimp.model import AirshipModel
from blimp.params import THESIS_BLIMP, AirshipParams
from blimp.wire import Reference, StateEstimate
from controllers.base import ControlResult, check_inputs, invalid, model_state, wind_of

# ----------------------------------------------------------------------------------------------
# Flat layouts shared by the Python class and the compiled kernels

LOOP_NAMES = ("speed_u", "lateral", "altitude", "along", "heading")
"""The five loops; ``speed_u`` and ``lateral``/``altitude`` serve the speed mode, ``along``/``lateral``/
``altitude``/``heading`` the position mode (``heading`` also the speed mode at cruise)."""
L_U, L_LAT, L_ALT, L_ALONG, L_HEAD = range(5)
N_LOOPS = 5

# gains vector g
G_KP = 0  # kp[5]
G_KI = 5  # ki[5]
G_KD = 10  # kd[5]
G_TAU_D = 15
G_KAW = 16
G_COND = 17
G_LIMIT = 18  # [3]
G_TRIM_W = 21  # trim force, world NED [3]
G_TAIL_X = 24
G_TRACK_YAW = 25  # start of the steering block [N_STEER] (S_* layout)
G_ILIM = 43  # [5] integrator limits in output units (G_TRACK_YAW + N_STEER)
G_KROLL = 48
G_KPITCH = 49
G_KTHETA = 50
G_WASHOUT = 51
N_GAINS = 52

# steering vector (heading management; a block of the PID gains, and the SMC's own)
S_TRACK_YAW = 0
S_SIGMA_LO = 1
S_SIGMA_HI = 2
S_LOOKAHEAD = 3
S_LOS_MAX = 4
S_WIND_MIN = 5
S_FAR = 6
S_NEAR = 7
S_LAT_WIND = 8
S_LAT_REF = 9
S_CRAB = 10
S_CRAB_MAX = 11
S_HOLD_P = 12
S_MAX_HEAD_ERR = 13
S_WIND_P = 14
S_WIND_D = 15
S_TAIL_FIRST = 16
S_WIND_FIRST = 17
N_STEER = 18

# memory vector
M_I = 0  # integrators [5]
M_D = 5  # filtered derivatives [5], then filtered roll and pitch rates [2]
M_UPREV = 12
M_INIT = 13
M_HMODE = 14
M_LATCH = 15
M_PEND = 16
M_FPEND = 17  # [3]
M_THLP = 20  # low-passed pitch (washout of the pitch stiffness)
N_MEM = 21

# diagnostics vector
D_P = 0  # [5]
D_I = 5  # [5] integrator value used this step
D_D = 10  # [5]
D_E = 15  # [5] loop errors
D_YAWD = 20
D_HMODE = 21
D_SIGMA = 22
D_WLAT = 23
D_UNSAT = 24  # [3]
D_DAMP = 27  # [2] pitch damper on fx, roll damper on fy
N_DIAG = 29

WIND_EXIT_FRACTION = 0.5
"""Into-wind steering starts above ``into_wind_min_m_s`` and ends below this fraction of it (hysteresis:
a wind estimate hovering at the threshold must not flip the heading mode every step)."""
WIND_FULL_FACTOR = 2.5
"""The into-wind heading set-point turns all the way into the wind from this multiple of ``into_wind_min_m_s``
on, and proportionally less below it, from the heading held when the wind came up (a small spurious
wind estimate, e.g. in a lift-off transient, must not turn the hull all the way)."""

MODE_SPEED = 0
MODE_POSITION = 1
HEADING_MODES = ("hold", "target", "wind", "reference", "track")
H_HOLD, H_TARGET, H_WIND, H_REF, H_TRACK = range(5)


@nb.njit(cache=True)
def wrap_pi(a):  # pragma: no cover - compiled
    """Angle wrapped to [-π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@nb.njit(cache=True)
def _clip(v, lo, hi):  # pragma: no cover - compiled
    return lo if v < lo else (hi if v > hi else v)


@nb.njit(cache=True)
def steer(mode, ref, x, wind_ned, st, state, out):  # pragma: no cover - compiled
    """Heading management shared by the PID and the sliding-mode controller (module docstring).

    ``st``: steering settings (``S_*`` layout); ``state``: ``[heading mode, latched yaw]`` (updated;
    a negative mode means "not started": the latch takes the current yaw). Writes
    ``[heading mode, desired yaw, cruise blend σ, lateral share, share of the heading loop's P (and I),
    share of its D]`` to ``out`` (6 values).
    """
    yaw = x[11]
    if state[0] < 0.0:
        state[0] = H_HOLD
        state[1] = yaw
    hmode = H_HOLD
    sigma = 0.0
    w_lat = 1.0
    w_head_p = 1.0
    w_head_d = 1.0
    yaw_d = yaw
    if mode == MODE_SPEED:
        lo, hi = st[S_SIGMA_LO], st[S_SIGMA_HI]
        sigma = _clip((abs(ref[0]) - lo) / (hi - lo), 0.0, 1.0)
        track = ref[3] if math.isfinite(ref[3]) else st[S_TRACK_YAW]
        los = math.atan((ref[1] - x[7]) * math.cos(track) / st[S_LOOKAHEAD])
        yaw_d = track + sigma * _clip(los, -st[S_LOS_MAX], st[S_LOS_MAX])
        hmode = H_TRACK
        w_lat = 1.0 - sigma
    else:
        en = ref[0] - x[6]
        ee = ref[1] - x[7]
        dist = math.sqrt(en * en + ee * ee)
        wh = math.sqrt(wind_ned[0] * wind_ned[0] + wind_ned[1] * wind_ned[1])
        vrn = ref[4] if math.isfinite(ref[4]) else 0.0
        vre = ref[5] if math.isfinite(ref[5]) else 0.0
        vr = math.sqrt(vrn * vrn + vre * vre)
        in_wind = wh > st[S_WIND_MIN] or (state[0] == H_WIND and wh > WIND_EXIT_FRACTION * st[S_WIND_MIN])
        if math.isfinite(ref[3]):
            hmode = H_REF
            yaw_d = ref[3]
            w_lat = st[S_LAT_REF]
        elif vr > st[S_SIGMA_LO] and not (in_wind and st[S_WIND_FIRST] != 0.0):
            # a moving reference (line track): nose along its velocity, turned by a line-of-sight angle
            # toward the path; the blend to the heading loop is the speed mode's cruise blend
            hmode = H_TRACK
            track = math.atan2(vre, vrn)
            e_cross = -math.sin(track) * en + math.cos(track) * ee
            los = math.atan(e_cross / st[S_LOOKAHEAD])
            yaw_d = track + _clip(los, -st[S_LOS_MAX], st[S_LOS_MAX])
            sigma = _clip((vr - st[S_SIGMA_LO]) / (st[S_SIGMA_HI] - st[S_SIGMA_LO]), 0.0, 1.0)
            w_lat = 1.0 - sigma
        elif in_wind:
            hmode = H_WIND
            e_lat = -math.sin(yaw) * en + math.cos(yaw) * ee
            crab = _clip(st[S_CRAB] * e_lat, -st[S_CRAB_MAX], st[S_CRAB_MAX])
            # the air past the (moving) reference point: the wind less the reference's own velocity
            fn = wind_ned[0] - (vrn if st[S_WIND_FIRST] != 0.0 else 0.0)
            fe = wind_ned[1] - (vre if st[S_WIND_FIRST] != 0.0 else 0.0)
            # tail into the wind: the nose points downwind (along the flow); else the nose into it
            tail = st[S_TAIL_FIRST] != 0.0
            yaw_w = math.atan2(fe, fn) - crab if tail else math.atan2(-fe, -fn) + crab
            if int(state[0]) != H_WIND and int(state[0]) != H_HOLD:
                state[1] = yaw
            # a weak wind (whose estimated direction is also the least sure) moves the set-point only
            # part of the way from the heading held when it came up: full at WIND_FULL_FACTOR × threshold
            ramp = _clip((wh - st[S_WIND_MIN]) / ((WIND_FULL_FACTOR - 1.0) * st[S_WIND_MIN] + 1e-9), 0.0, 1.0)
            yaw_d = state[1] + ramp * wrap_pi(yaw_w - state[1])
            w_lat = st[S_LAT_WIND]
            w_head_p = st[S_WIND_P]
            w_head_d = st[S_WIND_D]
        else:
            prev = int(state[0])
            if dist > st[S_FAR] or (prev == H_TARGET and dist > st[S_NEAR]):
                hmode = H_TARGET
                yaw_d = math.atan2(ee, en)
                state[1] = yaw_d
            else:
                hmode = H_HOLD
                if prev != H_HOLD:
                    state[1] = yaw
                yaw_d = state[1]
                w_head_p = st[S_HOLD_P]
            w_lat = 1.0
        state[0] = hmode
    out[0] = hmode
    out[1] = yaw_d
    out[2] = sigma
    out[3] = w_lat
    out[4] = w_head_p
    out[5] = w_head_d


@nb.njit(cache=True)
def _to_body(mode, loop, ff, damp_x, damp_y, w_lat, w_head, c_lat, r22, tail_x, lv, out):  # pragma: no cover
    """Unsaturated body force from the loop outputs (``lv``: levelled → body rotation, row-major 9)."""
    if mode == MODE_SPEED:
        out[0] = ff[0] + loop[L_U]
        out[2] = ff[2] - loop[L_ALT] / r22
        out[1] = ff[1] + w_lat * loop[L_LAT] / c_lat + w_head * loop[L_HEAD] / tail_x
    else:
        a_l, y_l, v_l = loop[L_ALONG], loop[L_LAT], -loop[L_ALT]
        out[0] = ff[0] + lv[0] * a_l + lv[1] * y_l + lv[2] * v_l
        out[1] = ff[1] + w_lat * (lv[3] * a_l + lv[4] * y_l + lv[5] * v_l) + loop[L_HEAD] / tail_x
        out[2] = ff[2] + lv[6] * a_l + lv[7] * y_l + lv[8] * v_l
    out[0] += damp_x
    out[1] += damp_y


@nb.njit(cache=True)
def _to_loops(mode, fb, w_lat, c_lat, r22, tail_x, lv, out):  # pragma: no cover
    """Map a body-force change ``fb`` back into loop-output changes (the inverse of :func:`_to_body`).

    The tail force is given to the lateral loop when its share is at least 0.5, else to the heading
    loop (used for bumpless initialisation and for anti-windup back-calculation).
    """
    for i in range(N_LOOPS):
        out[i] = 0.0
    if mode == MODE_SPEED:
        out[L_U] = fb[0]
        out[L_ALT] = -fb[2] * r22
        if w_lat >= 0.5:
            out[L_LAT] = fb[1] * c_lat / w_lat
        else:
            out[L_HEAD] = fb[1] * tail_x
    else:
        by = fb[1] / w_lat if w_lat >= 0.5 else 0.0
        out[L_ALONG] = lv[0] * fb[0] + lv[3] * by + lv[6] * fb[2]
        out[L_LAT] = lv[1] * fb[0] + lv[4] * by + lv[7] * fb[2]
        out[L_ALT] = -(lv[2] * fb[0] + lv[5] * by + lv[8] * fb[2])
        if w_lat < 0.5:
            out[L_HEAD] = fb[1] * tail_x


@nb.njit(cache=True)
def pid_law(x, vel_ned, wind_ned, mode, ref, dt, g, mem, out, diag):  # pragma: no cover - compiled
    """One PID step (see the module docstring). Writes the body force to ``out`` and updates ``mem``.

    ``x``: model state (12); ``vel_ned``: ground velocity, world NED; ``wind_ned``: wind estimate;
    ``mode``: 0 speed, 1 position; ``ref``: ``[u_ref or north_ref, east_ref, altitude_ref, yaw_ref,
    v_north, v_east, v_down]`` (``yaw_ref`` NaN: not commanded; the reference velocity, world NED, is
    the position mode's feed-forward, NaN: none); ``g``: gains (``G_*`` layout); ``mem``: memory (``M_*``);
    ``diag``: diagnostics (``D_*``).
    """
    cf, sf = math.cos(x[9]), math.sin(x[9])
    ct, st = math.cos(x[10]), math.sin(x[10])
    yaw = x[11]
    cp, sp = math.cos(yaw), math.sin(yaw)
    # R_body_world rows
    r00, r01, r02 = ct * cp, ct * sp, -st
    r10, r11, r12 = st * cp * sf - cf * sp, st * sp * sf + cf * cp, ct * sf
    r20, r21, r22 = st * cp * cf + sf * sp, st * sp * cf - sf * cp, ct * cf
    tw0, tw1, tw2 = g[G_TRIM_W], g[G_TRIM_W + 1], g[G_TRIM_W + 2]
    ff = np.empty(3)
    ff[0] = r00 * tw0 + r01 * tw1 + r02 * tw2
    ff[1] = r10 * tw0 + r11 * tw1 + r12 * tw2
    ff[2] = r20 * tw0 + r21 * tw1 + r22 * tw2
    # levelled frame -> body: R_body_world(roll, pitch, 0), row-major
    lv = np.empty(9)
    lv[0], lv[1], lv[2] = ct, 0.0, -st
    lv[3], lv[4], lv[5] = st * sf, cf, ct * sf
    lv[6], lv[7], lv[8] = st * cf, -sf, ct * cf
    altitude = -x[8]
    climb = -vel_ned[2]
    yaw_rate = (x[4] * sf + x[5] * cf) / ct
    u = x[0]
    tail_x = g[G_TAIL_X]
    if mem[M_INIT] == 0.0:
        mem[M_UPREV] = u
        mem[M_THLP] = x[10]
        mem[M_HMODE] = -1.0
        for i in range(N_LOOPS + 2):
            mem[M_D + i] = 0.0
        mem[M_INIT] = 1.0
        first = True
    else:
        first = False
    alpha = dt / (g[G_TAU_D] + dt)

    e = np.zeros(N_LOOPS)
    draw = np.zeros(N_LOOPS + 2)  # raw derivative of each measurement, then roll and pitch rates
    # reference velocity (position mode feed-forward, world NED; NaN: none): the derivative terms act
    # on the velocity error, which is still no derivative of a set-point step
    vrn = ref[4] if math.isfinite(ref[4]) else 0.0
    vre = ref[5] if math.isfinite(ref[5]) else 0.0
    vrd = ref[6] if math.isfinite(ref[6]) else 0.0
    if mode == MODE_SPEED:
        vrn, vre, vrd = 0.0, 0.0, 0.0
    e[L_ALT] = ref[2] - altitude
    draw[L_ALT] = climb + vrd
    draw[L_U] = 0.0 if first else (u - mem[M_UPREV]) / dt
    draw[N_LOOPS] = x[3]
    draw[N_LOOPS + 1] = x[4]
    mem[M_UPREV] = u
    so = np.empty(6)
    steer(mode, ref, x, wind_ned, g[G_TRACK_YAW:G_TRACK_YAW + N_STEER], mem[M_HMODE:M_HMODE + 2], so)
    hmode, yaw_d, sigma, w_lat, w_head_p = int(so[0]), so[1], so[2], so[3], so[4]
    w_head_d = so[5]
    c_lat = 1.0
    if mode == MODE_SPEED:
        e[L_U] = ref[0] - u
        e[L_LAT] = ref[1] - x[7]
        draw[L_LAT] = vel_ned[1]
        c_lat = cp
        if abs(c_lat) < 0.3:
            c_lat = 0.3 if c_lat >= 0.0 else -0.3
    else:
        en = ref[0] - x[6]
        ee = ref[1] - x[7]
        e[L_ALONG] = cp * en + sp * ee
        e[L_LAT] = -sp * en + cp * ee
        draw[L_ALONG] = cp * (vel_ned[0] - vrn) + sp * (vel_ned[1] - vre)
        draw[L_LAT] = -sp * (vel_ned[0] - vrn) + cp * (vel_ned[1] - vre)
    e_max = g[G_TRACK_YAW + S_MAX_HEAD_ERR]
    e[L_HEAD] = _clip(wrap_pi(yaw_d - yaw), -e_max, e_max)
    draw[L_HEAD] = yaw_rate
    # filtered derivative of the measurement (position loops start from the measured rate)
    for i in range(N_LOOPS + 2):
        if first and i != L_U:
            mem[M_D + i] = draw[i]
        else:
            mem[M_D + i] += alpha * (draw[i] - mem[M_D + i])
    p = np.zeros(N_LOOPS)
    d = np.zeros(N_LOOPS)
    for i in range(N_LOOPS):
        p[i] = g[G_KP + i] * e[i]
        d[i] = -g[G_KD + i] * mem[M_D + i]
    p[L_HEAD] *= w_head_p
    d[L_HEAD] *= w_head_d
    # attitude dampers: tail force against the roll rate (tail below the CV), fx against the pitch rate
    damp_y = g[G_KROLL] * mem[M_D + N_LOOPS]
    # pitch stiffness on the washed-out pitch (the Munk moment makes pitch diverge in wind; the trim
    # pitch itself changes with the air speed, so only departures faster than the washout are resisted)
    if not first:
        mem[M_THLP] += dt / (g[G_WASHOUT] + dt) * (x[10] - mem[M_THLP])
    damp_x = -g[G_KPITCH] * mem[M_D + N_LOOPS + 1] - g[G_KTHETA] * (x[10] - mem[M_THLP])
    w_head = (sigma + (1.0 - sigma) * g[G_TRACK_YAW + S_HOLD_P]) if mode == MODE_SPEED else 1.0
    active = np.ones(N_LOOPS)
    if mode == MODE_SPEED:
        active[L_ALONG] = 0.0
        if w_lat == 0.0:
            active[L_LAT] = 0.0
        if w_head == 0.0:
            active[L_HEAD] = 0.0
    else:
        active[L_U] = 0.0
        if w_head_p == 0.0:
            active[L_HEAD] = 0.0
    icur = mem[M_I:M_I + N_LOOPS]
    for i in range(N_LOOPS):
        if active[i] == 0.0:
            icur[i] = 0.0
    loop = np.zeros(N_LOOPS)
    unsat = np.empty(3)
    dl = np.zeros(N_LOOPS)
    if mem[M_PEND] != 0.0:
        # bumpless: choose the integrators so that this step's output is exactly the pending force
        for i in range(N_LOOPS):
            icur[i] = 0.0
            loop[i] = p[i] + d[i]
        _to_body(mode, loop, ff, damp_x, damp_y, w_lat, w_head, c_lat, r22, tail_x, lv, unsat)
        fb = np.empty(3)
        for k in range(3):
            fb[k] = mem[M_FPEND + k] - unsat[k]
        _to_loops(mode, fb, w_lat, c_lat, r22, tail_x, lv, dl)
        if mode == MODE_SPEED and w_lat < 0.5:
            dl[L_HEAD] /= w_head
        for i in range(N_LOOPS):
            icur[i] = dl[i]
        mem[M_PEND] = 0.0
    for i in range(N_LOOPS):
        loop[i] = p[i] + icur[i] + d[i]
    _to_body(mode, loop, ff, damp_x, damp_y, w_lat, w_head, c_lat, r22, tail_x, lv, unsat)
    for k in range(3):
        lim = g[G_LIMIT + k]
        out[k] = _clip(unsat[k], -lim, lim)
    for i in range(N_LOOPS):
        diag[D_P + i] = p[i]
        diag[D_I + i] = icur[i]
        diag[D_D + i] = d[i]
        diag[D_E + i] = e[i]
    # anti-windup: saturation excess mapped back to each loop's output space
    fb = np.empty(3)
    for k in range(3):
        fb[k] = out[k] - unsat[k]
    exl = np.zeros(N_LOOPS)
    _to_loops(mode, fb, w_lat, c_lat, r22, tail_x, lv, exl)
    if w_head > 0.0:
        exl[L_HEAD] = fb[1] * tail_x
    kaw = g[G_KAW]
    cond = g[G_COND] != 0.0
    for i in range(N_LOOPS):
        if active[i] == 0.0:
            continue
        inc = g[G_KI + i] * e[i]
        if i == L_HEAD:
            inc *= w_head_p
        if cond and exl[i] * inc < 0.0 and abs(exl[i]) > 1e-12:
            inc = 0.0
        icur[i] = _clip(icur[i] + dt * (inc + kaw * exl[i]), -g[G_ILIM + i], g[G_ILIM + i])
    diag[D_YAWD] = yaw_d
    diag[D_HMODE] = hmode
    diag[D_SIGMA] = sigma
    diag[D_WLAT] = w_lat
    diag[D_UNSAT] = unsat[0]
    diag[D_UNSAT + 1] = unsat[1]
    diag[D_UNSAT + 2] = unsat[2]
    diag[D_DAMP] = damp_x
    diag[D_DAMP + 1] = damp_y


# ----------------------------------------------------------------------------------------------
# Configuration


@dataclass(frozen=True)
class LoopGains:
    """Gains of one PID loop (units: output per error, per error·s, per error rate)."""

    kp: float = 0.0
    ki: float = 0.0
    kd: float = 0.0

    def validate(self) -> None:
        for name in ("kp", "ki", "kd"):
            v = getattr(self, name)
            require(math.isfinite(v) and v >= 0.0, f"{name} must be finite and >= 0, got {v!r}")


@dataclass(frozen=True)
class SteeringConfig:
    """Heading management of both reference modes (shared by the PID and the sliding-mode controller)."""

    track_yaw_deg: float = 0.0
    """Speed mode: track heading when the reference gives none (the thesis flies along north, x)."""
    cruise_blend_m_s: tuple[float, float] = (0.2, 0.5)
    """Speed mode: |u_ref| where the tail force starts and ends its change from east to heading control."""
    lookahead_m: float = 4.0
    """Speed mode at cruise: line-of-sight distance for the heading correction toward the east target, m."""
    max_los_deg: float = 30.0
    """Largest line-of-sight heading correction, degrees."""
    into_wind_min_m_s: float = 0.2
    """Position mode without a yaw reference: turn the nose into the wind above this wind estimate, m/s."""
    far_radius_m: float = 3.0
    """Position mode in still air: turn toward the target when it is farther than this, m."""
    near_radius_m: float = 1.0
    """... and keep doing so until it is nearer than this (hysteresis), m."""
    lateral_share_wind: float = 0.998
    """Weight of the lateral position loop on ``fy`` while the heading is held in the wind (tuned)."""
    lateral_share_reference: float = 0.5
    """Weight of the lateral position loop on ``fy`` while a reference heading is held."""
    crab_rad_per_m: float = 0.5
    """Into-wind mode: heading offset per metre of lateral error (the wind then pushes toward the target;
    tuned)."""
    max_crab_deg: float = 20.0
    """Largest crab angle, degrees."""
    hold_heading_share: float = 0.959
    """(Tuned.) Position mode in still air near the target: fraction of the heading loop's P (and I) term that
    holds the latched heading (0: the heading is free, only its rate is damped; it then wanders,
    because every sideways correction by the tail force also yaws the hull)."""
    wind_heading_share: float = 0.944
    """Fraction of the heading loop's P (and I) term while the heading is held in the wind (tuned)."""
    wind_heading_damping_share: float = 1.0
    """Fraction of the heading loop's D term (yaw-rate damping) while the heading is held in the wind."""
    tail_into_wind: bool = True
    """Position mode in wind: hold the tail, not the nose, into the wind (the nose points downwind). With
    the nose up-wind the heading loop and the position fight (the tail force that holds the nose up-wind
    pushes the hull downwind); with the tail up-wind the tail force that corrects the lateral position
    also turns the hull the right way. The model's propeller and hull are symmetric fore and aft, so
    holding either way costs the same drag. False: the nose into the wind, as the thesis and DESIGN.md
    assume."""
    wind_before_track: bool = False
    """Position mode with a moving reference (guidance's transit between targets) in a wind above
    ``into_wind_min_m_s``: keep the hull's axis in the air flow past the moving reference point (the
    wind less the reference velocity) instead of turning the nose along the ground track, which in a
    cross wind turns the hull broadside to it. False: the track first. The tuned SMC says True (``blimp
    campaign config/campaigns/indoor.toml --flights 20``: 19/20 against 14/20); the PID's default stays False
    (the same 20 flights with ``[gcs.pid.steering] wind_before_track = true``: 13/20 against 12/20, within the
    noise of 20 flights)."""
    max_heading_error_deg: float = 180.0
    """Heading error the heading loop (and the sliding surface) acts on is limited to this, degrees:
    a large turn (into a wind from behind) then goes at a bounded rate instead of a saturated tail
    force, which would roll the hull (the tail hangs below the centre of volume). 180: no limit. The PID
    and the tuned sliding-mode controller fly 30 (``blimp campaign config/campaigns/indoor.toml --flights
    100 --controllers pid``: 66/100 flights against 33/100 unbounded; SMC, 200 flights: 170 against 161), the
    LQR surface 20."""

    def validate(self) -> None:
        require(math.isfinite(self.track_yaw_deg), f"track_yaw_deg must be finite, got {self.track_yaw_deg!r}")
        lo, hi = self.cruise_blend_m_s
        require(0.0 <= lo < hi, f"cruise_blend_m_s must satisfy 0 <= low < high, got {self.cruise_blend_m_s!r}")
        require(self.lookahead_m > 0.0 and math.isfinite(self.lookahead_m),
                f"lookahead_m must be finite and > 0, got {self.lookahead_m!r}")
        require(0.0 <= self.max_los_deg <= 90.0, f"max_los_deg must be in [0, 90], got {self.max_los_deg!r}")
        require(self.into_wind_min_m_s >= 0.0, f"into_wind_min_m_s must be >= 0, got {self.into_wind_min_m_s!r}")
        require(0.0 <= self.near_radius_m <= self.far_radius_m,
                f"need 0 <= near_radius_m <= far_radius_m, got {self.near_radius_m!r}, {self.far_radius_m!r}")
        for name in ("lateral_share_wind", "lateral_share_reference"):
            v = getattr(self, name)
            require(0.0 <= v <= 1.0, f"{name} must be in [0, 1], got {v!r}")
        require(math.isfinite(self.crab_rad_per_m) and self.crab_rad_per_m >= 0.0,
                f"crab_rad_per_m must be finite and >= 0, got {self.crab_rad_per_m!r}")
        require(0.0 <= self.max_crab_deg <= 90.0, f"max_crab_deg must be in [0, 90], got {self.max_crab_deg!r}")
        require(0.0 < self.max_heading_error_deg <= 180.0,
                f"max_heading_error_deg must be in (0, 180], got {self.max_heading_error_deg!r}")
        for name in ("hold_heading_share", "wind_heading_share", "wind_heading_damping_share"):
            v = getattr(self, name)
            require(0.0 <= v <= 1.0, f"{name} must be in [0, 1], got {v!r}")

    def vector(self) -> FloatArray:
        """The flat steering vector (``S_*`` layout) of :func:`steer`."""
        v = np.zeros(N_STEER)
        v[S_TRACK_YAW] = math.radians(self.track_yaw_deg)
        v[S_SIGMA_LO], v[S_SIGMA_HI] = self.cruise_blend_m_s
        v[S_LOOKAHEAD] = self.lookahead_m
        v[S_LOS_MAX] = math.radians(self.max_los_deg)
        v[S_WIND_MIN] = self.into_wind_min_m_s
        v[S_FAR] = self.far_radius_m
        v[S_NEAR] = self.near_radius_m
        v[S_LAT_WIND] = self.lateral_share_wind
        v[S_LAT_REF] = self.lateral_share_reference
        v[S_CRAB] = self.crab_rad_per_m
        v[S_CRAB_MAX] = math.radians(self.max_crab_deg)
        v[S_HOLD_P] = self.hold_heading_share
        v[S_MAX_HEAD_ERR] = math.radians(self.max_heading_error_deg)
        v[S_WIND_P] = self.wind_heading_share
        v[S_WIND_D] = self.wind_heading_damping_share
        v[S_TAIL_FIRST] = 1.0 if self.tail_into_wind else 0.0
        v[S_WIND_FIRST] = 1.0 if self.wind_before_track else 0.0
        return v


@dataclass(frozen=True)
class PidConfig:
    """PID gains and the heading-management settings (loadable from TOML with ``blimp.config``).

    The default gains (and the steering values marked "tuned") come from PSO runs (``blimp tune pid``),
    rounded to 3 digits; ``config/pid_tuned.toml`` holds the result. How they were run: docs/controllers.md,
    "Design notes (moved from docstrings)".
    """

    speed_u: LoopGains = field(default_factory=lambda: LoopGains(kp=13.2, ki=2.80, kd=0.674))
    """Forward air speed ``u`` → ``fx`` (speed mode): N/(m/s), N/m, N/(m/s²)."""
    lateral: LoopGains = field(default_factory=lambda: LoopGains(kp=6.61, ki=1.00, kd=9.32))
    """East (speed mode) / lateral (position mode) position → ``fy``: N/m, N/(m s), N s/m."""
    altitude: LoopGains = field(default_factory=lambda: LoopGains(kp=8.91, ki=0.461, kd=19.3))
    """Altitude → world vertical force: N/m, N/(m s), N s/m."""
    along: LoopGains = field(default_factory=lambda: LoopGains(kp=15.0, ki=0.685, kd=24.8))
    """Position along the heading → ``fx`` (position mode): N/m, N/(m s), N s/m."""
    heading: LoopGains = field(default_factory=lambda: LoopGains(kp=10.7, ki=0.00898, kd=39.2))
    """Heading → tail yaw moment (``fy = M / x_tail``): N m/rad, N m/(rad s), N m s/rad."""
    derivative_filter_s: float = 0.1
    """Time constant of the first-order filter on every derivative term, s (0: unfiltered)."""
    tracking_time_s: float = 2.0
    """Back-calculation anti-windup: the integrator sheds saturation excess at 1/tracking_time_s (inf: off)."""
    conditional_integration: bool = True
    """Also stop integrating an error that drives a saturated axis further into saturation."""
    force_limit_n: tuple[float, float, float] = (5.0, 5.0, 5.0)
    """Output saturation per body axis, ±N."""
    steering: SteeringConfig = field(default_factory=lambda: SteeringConfig(max_heading_error_deg=30.0))
    """Heading management (cascade: which heading to hold, how the tail force is shared)."""
    integrator_limit_n: float = 5.0
    """Bound on each integral term (force loops N; the heading loop ×|x_tail|, N m)."""
    roll_damping_n_s_rad: float = 2.12
    """Roll damper: tail force per roll rate, N/(rad/s) (the tail hangs below the centre of volume, so
    ``fy`` rolls the hull; the pendulum roll mode at 2.1 rad/s has a damping ratio under 0.01)."""
    pitch_damping_n_s_rad: float = 1.77
    """Pitch damper: forward force against the pitch rate, N/(rad/s) (the main propeller hangs 0.82 m
    below the centre of volume; the pendulum pitch mode at 0.6 rad/s is lightly damped)."""
    pitch_stiffness_n_rad: float = 0.193
    """Forward force against the washed-out pitch, N/rad: in wind the Munk moment beats the pendulum
    (pitch diverges at 1.5 1/s in a 6 m/s head wind), and ``fx`` is the only strong pitch actuator."""
    pitch_washout_s: float = 5.0
    """Time constant of the pitch low-pass the stiffness acts against, s (slow trim changes pass)."""

    def validate(self) -> None:
        for name in LOOP_NAMES:
            loop = getattr(self, name)
            try:
                loop.validate()
            except ValueError as exc:
                raise ValueError(f"{name}.{exc}") from None
        require(math.isfinite(self.derivative_filter_s) and self.derivative_filter_s >= 0.0,
                f"derivative_filter_s must be finite and >= 0, got {self.derivative_filter_s!r}")
        require(self.tracking_time_s > 0.0, f"tracking_time_s must be > 0 (inf: off), got {self.tracking_time_s!r}")
        require(all(math.isfinite(f) and f > 0.0 for f in self.force_limit_n),
                f"force_limit_n must be finite and > 0, got {self.force_limit_n!r}")
        require(math.isfinite(self.integrator_limit_n) and self.integrator_limit_n > 0.0,
                f"integrator_limit_n must be finite and > 0, got {self.integrator_limit_n!r}")
        try:
            self.steering.validate()
        except ValueError as exc:
            raise ValueError(f"steering.{exc}") from None
        require(self.pitch_washout_s > 0.0 and math.isfinite(self.pitch_washout_s),
                f"pitch_washout_s must be finite and > 0, got {self.pitch_washout_s!r}")
        for name in ("roll_damping_n_s_rad", "pitch_damping_n_s_rad", "pitch_stiffness_n_rad"):
            v = getattr(self, name)
            require(math.isfinite(v) and v >= 0.0, f"{name} must be finite and >= 0, got {v!r}")


def gains_vector(config: PidConfig, params: AirshipParams = THESIS_BLIMP,
                 trim_force_world_n: FloatArray | None = None) -> FloatArray:
    """The flat gains vector ``g`` of :func:`pid_law` for a config and the airframe parameters."""
    config.validate()
    g = np.zeros(N_GAINS)
    for i, name in enumerate(LOOP_NAMES):
        loop = getattr(config, name)
        g[G_KP + i], g[G_KI + i], g[G_KD + i] = loop.kp, loop.ki, loop.kd
    tail_x = params.tail_prop_arm_frd_m[0]
    if tail_x >= 0.0:
        raise ValueError(f"the tail propeller must sit behind the centre of volume, got x = {tail_x}")
    g[G_TAU_D] = config.derivative_filter_s
    g[G_KAW] = 0.0 if math.isinf(config.tracking_time_s) else 1.0 / config.tracking_time_s
    g[G_COND] = 1.0 if config.conditional_integration else 0.0
    g[G_LIMIT:G_LIMIT + 3] = config.force_limit_n
    if trim_force_world_n is None:
        trim_force_world_n = trim_force_world(params)
    g[G_TRIM_W:G_TRIM_W + 3] = trim_force_world_n
    g[G_TAIL_X] = tail_x
    g[G_TRACK_YAW:G_TRACK_YAW + N_STEER] = config.steering.vector()
    g[G_ILIM:G_ILIM + N_LOOPS] = config.integrator_limit_n
    g[G_ILIM + L_HEAD] = config.integrator_limit_n * abs(tail_x)
    g[G_KROLL] = config.roll_damping_n_s_rad
    g[G_KPITCH] = config.pitch_damping_n_s_rad
    g[G_KTHETA] = config.pitch_stiffness_n_rad
    g[G_WASHOUT] = config.pitch_washout_s
    return g


def trim_force_world(params: AirshipParams = THESIS_BLIMP) -> FloatArray:
    """The hover trim force (``blimp.linearize.hover_trim``) expressed in the world frame, N."""
    h = hover_trim(AirshipModel(params), altitude_m=1.0)
    if not h.ok:
        raise ValueError(f"hover trim did not converge (residual {h.residual:.3g})")
    return R_world_body(h.x[9], h.x[10], h.x[11]) @ h.u


N_REF = 7
"""Length of the kernel's reference vector (see :func:`pid_law`)."""


def reference_vector(reference: Reference) -> tuple[int, FloatArray]:
    """``(mode, ref)`` for :func:`pid_law` from a wire reference (validated by the caller)."""
    v = reference.velocity_ned_m_s
    if reference.mode == "speed":
        return MODE_SPEED, np.array([reference.u_m_s, reference.east_m, reference.altitude_m, reference.yaw_rad,
                                     *v])
    return MODE_POSITION, np.array([reference.north_m, reference.east_m, reference.altitude_m, reference.yaw_rad, *v])


def diagnostics_dict(diag: FloatArray, mem: FloatArray) -> dict[str, object]:
    """Readable diagnostics from the kernel's flat arrays."""
    out: dict[str, object] = {}
    for i, name in enumerate(LOOP_NAMES):
        out[name] = {"error": float(diag[D_E + i]), "p": float(diag[D_P + i]), "i": float(diag[D_I + i]),
                     "d": float(diag[D_D + i]), "integrator": float(mem[M_I + i])}
    out["yaw_setpoint_rad"] = float(diag[D_YAWD])
    out["heading_mode"] = HEADING_MODES[int(diag[D_HMODE])]
    out["cruise_blend"] = float(diag[D_SIGMA])
    out["lateral_share"] = float(diag[D_WLAT])
    out["unsaturated_force_body_n"] = [float(diag[D_UNSAT + k]) for k in range(3)]
    out["pitch_damper_fx_n"] = float(diag[D_DAMP])
    out["roll_damper_fy_n"] = float(diag[D_DAMP + 1])
    return out


class PidController:
    """The PID law behind the :class:`controllers.base.Controller` interface."""

    name = "pid"

    def __init__(self, config: PidConfig = PidConfig(), params: AirshipParams = THESIS_BLIMP) -> None:
        self.config = config
        self.params = params
        self._g = gains_vector(config, params)
        self._mem = np.zeros(N_MEM)
        self._diag = np.zeros(N_DIAG)
        self._out = np.zeros(3)

    @property
    def gains(self) -> FloatArray:
        """The flat gains vector (read-only copy)."""
        return self._g.copy()

    def reset(self, force_body_n: FloatArray | None = None) -> None:
        """Forget history; with ``force_body_n`` the first output equals it (bumpless switching)."""
        self._mem[:] = 0.0
        if force_body_n is not None:
            f = np.asarray(force_body_n, dtype=float).reshape(3)
            if not np.all(np.isfinite(f)):
                raise ValueError(f"bumpless reset needs a finite force, got {f}")
            lim = np.asarray(self.config.force_limit_n)
            if np.any(np.abs(f) > lim):
                raise ValueError(f"bumpless reset force {f} exceeds the force limit {lim}")
            self._mem[M_PEND] = 1.0
            self._mem[M_FPEND:M_FPEND + 3] = f

    def step(self, estimate: StateEstimate, reference: Reference, dt_s: float) -> ControlResult:
        reason = check_inputs(estimate, reference, dt_s)
        if reason is not None:
            return invalid(reason)
        x = model_state(estimate)
        mode, ref = reference_vector(reference)
        mem = self._mem.copy()
        pid_law(x, np.asarray(estimate.velocity_ned_m_s, dtype=float), wind_of(estimate), mode, ref, float(dt_s),
                self._g, mem, self._out, self._diag)
        if not np.all(np.isfinite(self._out)) or not np.all(np.isfinite(mem)):
            return invalid("pid: non-finite output")
        self._mem = mem
        return ControlResult(self._out.copy(), True, "ok", diagnostics=diagnostics_dict(self._diag, mem))
