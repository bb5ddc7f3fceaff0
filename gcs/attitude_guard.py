"""The attitude guard: the station never lets a force command pump the roll pendulum past its limit (pure).

The tail thruster hangs ``r_z`` (0.56 m on the thesis airframe) below the centre of volume, so its side
force ``F_y`` is also a roll moment ``L = -r_z F_y``; the roll pendulum (``m g z_cm`` = 7.8 N m/rad of
stiffness, period about 3 s) is lightly damped, and a saturated side force that follows the swing pumps
it up to a roll-over (the commonest failure of every controller in the flight-in-wind campaigns). The
guard reads the pendulum's amplitude, ``φ_e = √(φ² + (p/ω)²)`` (the roll it would swing to), and while it
exceeds ``roll_soft_deg`` it scales down the part of the command that puts energy into the swing (``L p >
0``), to nothing at ``roll_hard_deg``. A command that damps the swing passes untouched, so the guard
only takes away what would tip the hull over; the controller is told what was applied (anti-windup).

Roll only: the same guard on the pitch pendulum (the forward force at the main thrusters, 0.82 m below the
centre of volume, about the hover trim's -16.6°) took the indoor SMC campaign from 189 to 182 flights of
200: the forward force is what holds a head wind and flies a leg, and the head-wind trims pitch far from
the hover's (docs/campaigns.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from blimp.config import require
from blimp.frames import FloatArray
from blimp.params import AirshipParams


@dataclass(frozen=True)
class AttitudeGuardConfig:
    """Where the guard acts (``GcsConfig.attitude_guard``)."""

    enabled: bool = True
    roll_soft_deg: float = 20.0
    """Roll amplitude from which the pumping side force is scaled down, degrees..."""
    roll_hard_deg: float = 45.0
    """... to nothing at this amplitude, degrees."""

    def validate(self) -> None:
        require(0.0 < self.roll_soft_deg < self.roll_hard_deg <= 90.0,
                f"attitude guard: need 0 < roll_soft_deg < roll_hard_deg <= 90, got {self.roll_soft_deg}, "
                f"{self.roll_hard_deg}")


class AttitudeGuard:
    """Scales the roll-pumping side force of a command (see the module docstring)."""

    def __init__(self, config: AttitudeGuardConfig, params: AirshipParams) -> None:
        config.validate()
        self.config = config
        self.tail_arm_z_m = float(params.tail_prop_arm_frd_m[2])
        """The side force's lever below the centre of volume, m."""
        stiffness = max(params.mass_kg * params.gravity_m_s2 * float(params.rho_cm_frd_m[2]), 1e-9)
        self.roll_omega_rad_s = math.sqrt(stiffness / float(params.mass_matrix()[3, 3]))
        """The roll pendulum's natural frequency (stiffness over the roll inertia with its added inertia), rad/s."""
        self._soft, self._hard = math.radians(config.roll_soft_deg), math.radians(config.roll_hard_deg)
        self.scaled = 0
        """Commands it scaled so far."""

    def apply(self, force_body_n: FloatArray, attitude_rpy_rad: FloatArray | tuple[float, float, float],
              rates_frd_rad_s: FloatArray | tuple[float, float, float]) -> FloatArray:
        """The command to send: ``force_body_n`` with its roll-pumping side force scaled (a new array)."""
        f = np.array(force_body_n, dtype=float)
        roll, p = float(attitude_rpy_rad[0]), float(rates_frd_rad_s[0])
        if not (self.config.enabled and math.isfinite(roll) and math.isfinite(p)):
            return f
        amp = math.hypot(roll, p / self.roll_omega_rad_s)
        if amp <= self._soft or -self.tail_arm_z_m * f[1] * p <= 0.0:
            return f  # a small swing, or the side force damps it (or is idle)
        f[1] *= max(0.0, min(1.0, (self._hard - amp) / (self._hard - self._soft)))
        self.scaled += 1
        return f


__all__ = ["AttitudeGuard", "AttitudeGuardConfig"]
