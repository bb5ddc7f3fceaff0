"""Net-weight (weight minus buoyancy) adaptation of the MPC model, as pure functions.

At rest in the air mass (air speed, rates and force changes small) the propellers carry the net
weight alone: ``W = −(R_world_body f)_z``. :class:`controllers.mpc.linear.LinearMpc` low-passes the
error of its model's net weight and, past ``MpcConfig.net_weight_tolerance_n``, rebuilds the model
with the gas density that gives the estimated net weight.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from blimp.frames import FloatArray, R_world_body
from blimp.params import AirshipParams

STILL_RATE_RAD_S = 0.03
"""Body rates below this count as still, rad/s."""
STILL_AIRSPEED_M_S = 0.3
"""Air speeds below this count as still, m/s."""
STEADY_FORCE_STEP_N = 0.05
"""Force changes below this per step count as steady, N."""
UNSATURATED_FRACTION = 0.95
"""Forces below this fraction of the smallest limit count as unsaturated."""


def hull_still(x_w: FloatArray) -> bool:
    """Rates and air speed small (the state's body velocities are relative to the air)."""
    u, v, w, p, q, r = x_w[:6].tolist()
    return max(abs(p), abs(q), abs(r)) < STILL_RATE_RAD_S and math.sqrt(u * u + v * v + w * w) < STILL_AIRSPEED_M_S


def at_rest(x_w: FloatArray, force: FloatArray, last_force: FloatArray, limit: FloatArray) -> bool:
    """Still, with a steady and unsaturated force: the propellers carry the net weight alone."""
    if not hull_still(x_w):
        return False
    f, g = force.tolist(), last_force.tolist()
    return (max(abs(a - b) for a, b in zip(f, g, strict=True)) < STEADY_FORCE_STEP_N
            and max(abs(a) for a in f) < UNSATURATED_FRACTION * min(limit.tolist()))


def net_weight_error(x_w: FloatArray, force: FloatArray, net_weight_n: float) -> float:
    """Net weight carried by ``force`` at the state's attitude minus the model's, N."""
    return -float((R_world_body(x_w[9], x_w[10], x_w[11]) @ force)[2]) - net_weight_n


def adapted_params(p: AirshipParams, error_n: float, max_n: float) -> AirshipParams | None:
    """Parameters with the gas density that makes the net weight ``p.net_weight_n + error_n`` (bounded
    to ±``max_n``); None when nothing changes or no density can."""
    new_weight = float(np.clip(p.net_weight_n + error_n, -max_n, max_n))
    rho_gas = p.rho_gas_kg_m3 + (new_weight - p.net_weight_n) / (p.gravity_m_s2 * p.volume_m3)
    if rho_gas < 0.0 or abs(new_weight - p.net_weight_n) < 1e-9:
        return None
    return replace(p, rho_gas_kg_m3=rho_gas)


__all__ = ["adapted_params", "at_rest", "hull_still", "net_weight_error"]
