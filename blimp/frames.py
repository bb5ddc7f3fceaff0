"""Frames, rotations and the one conversion from the thesis's mixed axes.

Conventions used everywhere in this project (as MAVLink uses them):

* World frame: local NED (north, east, down) in metres, origin at the configured home on the
  ground. Altitude above home is ``altitude_m = -down_m``.
* Body frame: FRD (forward, right, down), origin at the hull's centre of volume (CV).
* Euler angles: aerospace ZYX sequence (yaw ``psi``, pitch ``theta``, roll ``phi``), radians.
* ``R_body_world`` maps world vectors into the body frame (the thesis's ``R_BAI``, eq. (1)), and
  ``R_world_body = R_body_world.T``, so that ``p_world = R_world_body @ p_body + t_world``.
* Quaternions are scalar first, ``q = (w, x, y, z)``, and rotate body vectors into the world.
* Geodetic ⇄ NED about home: :mod:`blimp.geodesy` (WGS-84, ``pymap3d``); :func:`geodetic_to_ned` and
  :func:`ned_to_geodetic` are re-exported here for their callers.

The thesis mixes z-up and z-down values: its model (rotation matrix, gravity vector ``G=[0 0 g]``,
centre-of-mass offset ``rhocm``) is z-down, its propeller arms ``L_fp``/``L_bp`` and its plots are
z-up (x forward, y left). :func:`flu_to_frd` converts the z-up values once, where the parameters are
built (``blimp.params``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from blimp.geodesy import geodetic_to_ned, ned_to_geodetic

__all__ = ["FloatArray", "R_body_world", "R_world_body", "R_world_body_from_quat", "euler_from_R_world_body",
           "euler_from_quat", "flu_to_frd", "geodetic_to_ned", "ned_to_geodetic", "quat_from_euler", "skew",
           "wrap_pi"]

FloatArray = NDArray[np.float64]


def flu_to_frd(v_flu: ArrayLike) -> FloatArray:
    """Convert a vector from forward-left-up (the thesis's z-up body axes) to forward-right-down."""
    v = np.asarray(v_flu, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


def R_body_world(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Rotation from world NED to body FRD for ZYX Euler angles (thesis eq. (1))."""
    cf, sf = math.cos(roll_rad), math.sin(roll_rad)
    ct, st = math.cos(pitch_rad), math.sin(pitch_rad)
    cp, sp = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array(
        [
            [ct * cp, ct * sp, -st],
            [st * cp * sf - cf * sp, st * sp * sf + cf * cp, ct * sf],
            [st * cp * cf + sf * sp, st * sp * cf - sf * cp, ct * cf],
        ]
    )


def R_world_body(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Rotation from body FRD to world NED: ``p_world = R_world_body @ p_body + t_world``."""
    return R_body_world(roll_rad, pitch_rad, yaw_rad).T


def euler_from_R_world_body(R: FloatArray) -> tuple[float, float, float]:
    """ZYX Euler angles ``(roll, pitch, yaw)`` in radians from ``R_world_body``."""
    pitch = -math.asin(max(-1.0, min(1.0, float(R[2, 0]))))
    roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
    yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return roll, pitch, yaw


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Unit quaternion ``(w, x, y, z)`` rotating body FRD vectors into world NED."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def euler_from_quat(q: ArrayLike) -> tuple[float, float, float]:
    """ZYX Euler angles ``(roll, pitch, yaw)`` in radians from a quaternion ``(w, x, y, z)``."""
    w, x, y, z = (float(c) for c in np.asarray(q, dtype=float))
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def R_world_body_from_quat(q: ArrayLike) -> FloatArray:
    """Rotation matrix body FRD → world NED from a quaternion ``(w, x, y, z)``."""
    w, x, y, z = (float(c) for c in np.asarray(q, dtype=float))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def skew(v: ArrayLike) -> FloatArray:
    """Cross-product matrix: ``skew(a) @ b == np.cross(a, b)``.

    The thesis writes ``S(a)`` for the opposite sign (``S(a) b = b × a``), i.e. ``S(a) = -skew(a)``.
    """
    a = np.asarray(v, dtype=float)
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi
