"""Heading management of the position mode, and the operating frame of a step.

The position mode works in a *heading frame*: origin at the (capped) target, x along the current
heading. The dynamics do not depend on position or heading, so the model trimmed at yaw 0 is exact
in that frame. With ``yaw_rad`` NaN in the reference the heading is chosen here: along a moving
reference's air velocity, else nose into the (estimated) wind, else toward the target when far,
else into the estimated disturbance force, else hold (then the heading is not weighted in the
steady-state target). Each choice has hysteresis (half its threshold to leave it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from blimp.frames import FloatArray, R_world_body, wrap_pi
from blimp.wire import Reference
from controllers.mpc.config import HeadingConfig, MpcConfig
from controllers.mpc.design import YAW_IDX, rotation_z

MOVING_REFERENCE_MIN_M_S = 0.3
"""Position mode: a reference moving at least this fast horizontally is flown nose along its air
velocity, with the moving-reference schedule hysteresis, m/s."""
TURN_FIRST_SOURCES = ("into wind", "into disturbance")
"""Heading sources for which a large heading error switches to the turning design."""


@dataclass
class Frame:
    """The operating frame of one step: yaw ``psi`` and origin (world NED) of its axes."""

    psi: float
    origin: FloatArray
    R: FloatArray
    """Frame → world rotation."""
    identity: bool = False
    """The world frame itself (speed mode): the conversions are copies."""


WORLD_FRAME = Frame(0.0, np.zeros(3), np.eye(3), True)
"""The speed mode's operating frame (shared: never written. Its arrays are left writable so that the
compiled step kernels see one array type in both modes, :mod:`controllers.mpc.step_kernels`)."""


def to_frame(x_w: FloatArray, fr: Frame) -> FloatArray:
    """A world state expressed in the frame ``fr`` (positions and yaw; body quantities unchanged)."""
    x = x_w.copy()
    if fr.identity:
        x[YAW_IDX] = wrap_pi(float(x_w[YAW_IDX]))
        return x
    x[6:9] = fr.R.T @ (x_w[6:9] - fr.origin)
    x[YAW_IDX] = wrap_pi(float(x_w[YAW_IDX]) - fr.psi)
    return x


def from_frame(x_f: FloatArray, fr: Frame) -> FloatArray:
    """Inverse of :func:`to_frame`."""
    x = x_f.copy()
    if fr.identity:
        x[YAW_IDX] = wrap_pi(float(x_f[YAW_IDX]))
        return x
    x[6:9] = fr.origin + fr.R @ x_f[6:9]
    x[YAW_IDX] = wrap_pi(float(x_f[YAW_IDX]) + fr.psi)
    return x


def cap_error(err: FloatArray, cfg: MpcConfig) -> FloatArray:
    """Position error handed to the MPC, horizontal and vertical parts capped (a carrot on a stick)."""
    return np.array(cap_error3(float(err[0]), float(err[1]), float(err[2]), cfg))


def cap_error3(n: float, e: float, d: float, cfg: MpcConfig) -> tuple[float, float, float]:
    """:func:`cap_error` on floats."""
    h = math.hypot(n, e)
    if h > cfg.horizontal_error_max_m:
        k = cfg.horizontal_error_max_m / h
        n, e = n * k, e * k
    v = cfg.vertical_error_max_m
    return n, e, min(max(d, -v), v)


def operating_frame(mode: str, x_w: FloatArray, ref: Reference, cfg: MpcConfig) -> Frame:
    """Speed mode: the world frame. Position mode: the heading frame at the capped target."""
    if mode == "speed":
        return WORLD_FRAME
    psi = float(x_w[YAW_IDX])
    err = np.array([ref.north_m, ref.east_m, -ref.altitude_m]) - x_w[6:9]
    return Frame(psi, x_w[6:9] + cap_error(err, cfg), rotation_z(psi))


def reference_velocity(reference: Reference) -> FloatArray:
    """The reference's velocity feed-forward (world NED, m/s); NaN components count as 0."""
    v = np.asarray(reference.velocity_ned_m_s, dtype=float).reshape(3)
    return np.where(np.isfinite(v), v, 0.0)


def is_moving(v_ref_w: FloatArray) -> bool:
    """Whether a reference velocity counts as a moving reference (see :data:`MOVING_REFERENCE_MIN_M_S`)."""
    return float(math.hypot(v_ref_w[0], v_ref_w[1])) >= MOVING_REFERENCE_MIN_M_S


def disturbance_force_world(x_w: FloatArray, d_w: FloatArray, disturbance_model: str) -> FloatArray:
    """The estimated disturbance force (world NED, N); zero unless the disturbance enters like the force."""
    if disturbance_model != "input":
        return np.zeros(3)
    return np.asarray(R_world_body(x_w[9], x_w[10], x_w[11]) @ d_w[:3])


def choose_heading(h: HeadingConfig, x_w: FloatArray, wind_w: FloatArray, ref: Reference,
                   force_w: FloatArray, previous_source: str, previous_heading: float | None) -> tuple[float, str]:
    """Heading the position mode aims for (world, rad) and its source (see the module docstring).

    ``force_w`` is the estimated disturbance force (world, N); ``previous_source`` and
    ``previous_heading`` are the last step's choice (hysteresis; the heading held in ``hold``).
    """
    if math.isfinite(ref.yaw_rad):
        return float(ref.yaw_rad), "reference"
    v_ref_w = reference_velocity(ref)
    if is_moving(v_ref_w):  # nose into the air the reference point flies through
        return math.atan2(v_ref_w[1] - wind_w[1], v_ref_w[0] - wind_w[0]), "along reference"
    wind_speed = float(math.hypot(wind_w[0], wind_w[1]))
    dn, de = ref.north_m - x_w[6], ref.east_m - x_w[7]
    dist = float(math.hypot(dn, de))
    prev = previous_source
    if wind_speed >= h.into_wind_min_m_s or (prev == "into wind" and wind_speed >= 0.5 * h.into_wind_min_m_s):
        return math.atan2(-wind_w[1], -wind_w[0]), "into wind"
    if dist >= h.toward_target_min_m or (prev == "toward target" and dist >= 0.5 * h.toward_target_min_m):
        return math.atan2(de, dn), "toward target"
    if float(math.hypot(force_w[0], force_w[1])) >= h.into_disturbance_min_n:
        return math.atan2(-force_w[1], -force_w[0]), "into disturbance"
    return (float(x_w[YAW_IDX]) if previous_heading is None else previous_heading), "hold"


def turn_first(h: HeadingConfig, source: str, heading_error_rad: float, turning: bool) -> bool:
    """Whether the position mode flies its turning design (heading first) this step.

    On beyond ``h.turn_first_rad`` of heading error for a heading into the wind or the disturbance;
    off again below half of it (hysteresis). Never when ``turn_first_rad`` is pi.
    """
    limit = h.turn_first_rad * (0.5 if turning else 1.0)
    return source in TURN_FIRST_SOURCES and abs(heading_error_rad) > limit and h.turn_first_rad < math.pi


__all__ = [
    "MOVING_REFERENCE_MIN_M_S",
    "WORLD_FRAME",
    "Frame",
    "cap_error",
    "cap_error3",
    "choose_heading",
    "disturbance_force_world",
    "from_frame",
    "is_moving",
    "operating_frame",
    "reference_velocity",
    "to_frame",
    "turn_first",
]
