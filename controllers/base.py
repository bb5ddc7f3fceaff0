"""The one controller interface, the result record, and the estimate → model-state conversion.

A controller is a pure object (PX4 ``PositionControl`` style): ``step(estimate, reference, dt_s)``
returns a :class:`ControlResult`; ``reset(force_body_n)`` clears its memory and, for bumpless
switching, initialises it so that its first output continues from the force currently applied.
It never opens a socket, reads a clock, a file or the environment. Invalid input (NaN state,
unhealthy estimate, unknown reference mode) gives ``ok=False`` and a zero force, never garbage.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from blimp.frames import FloatArray, R_body_world
from blimp.params import AirshipParams
from blimp.wire import Reference, StateEstimate


@dataclass
class ControlResult:
    """What a controller returns each step."""

    force_body_n: FloatArray
    """Commanded propulsive force, body FRD, N (already within the force limits)."""
    ok: bool
    """False when no valid command could be computed (the runner falls back / holds)."""
    status: str = "ok"
    """Short reason, e.g. "ok", "solver: max iterations", "invalid estimate: NaN position"."""
    solve_time_s: float = 0.0
    """Solver's own time (from the solver's report; controllers read no clock), s."""
    iterations: int = 0
    """Solver iterations (0 for closed-form laws)."""
    diagnostics: dict[str, Any] = field(default_factory=dict)
    """Controller-specific values: sliding surfaces, integrator states, disturbance estimate, ..."""
    predicted_ned_m: FloatArray | None = None
    """Predicted positions over the horizon (MPC), world NED, (H, 3); None for other laws."""


class Controller(Protocol):
    """The interface every controller implements."""

    name: str
    # Optional: ``caps_horizontal_error = True`` on a controller that caps the horizontal error it acts on
    # itself (the MPCs): the station then does not make guidance's reference wait for a lagging hull.

    def step(self, estimate: StateEstimate, reference: Reference, dt_s: float) -> ControlResult:
        """One control period: the force to apply until the next call."""
        ...

    def reset(self, force_body_n: FloatArray | None = None) -> None:
        """Forget history; start so that the first output continues from ``force_body_n``."""
        ...


ControllerFactory = Callable[[AirshipParams], Controller]
"""Builds a controller from the model parameters it should believe in."""


def invalid(reason: str) -> ControlResult:
    """The result for input a controller cannot act on: no force, ``ok=False``."""
    return ControlResult(np.zeros(3), False, reason)


def check_inputs(estimate: StateEstimate, reference: Reference, dt_s: float) -> str | None:
    """Reason the inputs are unusable, or None when they are fine."""
    if not (dt_s > 0.0 and math.isfinite(dt_s)):
        return f"invalid dt_s {dt_s!r}"
    if not estimate.healthy:
        return "estimate unhealthy"
    e = estimate
    if not all(map(math.isfinite, (*e.position_ned_m, *e.velocity_ned_m_s, *e.attitude_rpy_rad, *e.rates_frd_rad_s))):
        for name in ("position_ned_m", "velocity_ned_m_s", "attitude_rpy_rad", "rates_frd_rad_s"):
            if not all(math.isfinite(v) for v in getattr(estimate, name)):
                return f"invalid estimate: non-finite {name}"
    if reference.mode == "speed":
        if not all(map(math.isfinite, (reference.u_m_s, reference.east_m, reference.altitude_m))):
            return "speed reference needs finite u_m_s, east_m and altitude_m"
    elif reference.mode == "position":
        if not all(map(math.isfinite, (reference.north_m, reference.east_m, reference.altitude_m))):
            return "position reference needs finite north_m, east_m and altitude_m"
    else:
        return f"unknown reference mode {reference.mode!r}"
    return None


def wind_of(estimate: StateEstimate) -> FloatArray:
    """Estimated wind, world NED, m/s (NaN components read as still air)."""
    return np.array(_wind3(estimate.wind_ned_m_s), dtype=float)


def _wind3(w: tuple[float, float, float]) -> tuple[float, float, float]:
    a, b, c = w
    return (a if math.isfinite(a) else 0.0, b if math.isfinite(b) else 0.0, c if math.isfinite(c) else 0.0)


def model_state(estimate: StateEstimate) -> FloatArray:
    """The model's 12-state vector from an estimate (air-relative body velocity via the wind estimate).

    The body velocity is ``R_body_world(roll, pitch, yaw) @ (v_ned − wind)`` written out in floats (one
    array made per call: this runs every control step)."""
    roll, pitch, yaw = estimate.attitude_rpy_rad
    wn, we, wd = _wind3(estimate.wind_ned_m_s)
    vn, ve, vd = estimate.velocity_ned_m_s
    a, b, c = vn - wn, ve - we, vd - wd
    cf, sf = math.cos(roll), math.sin(roll)
    ct, st = math.cos(pitch), math.sin(pitch)
    cp, sp = math.cos(yaw), math.sin(yaw)
    u = ct * cp * a + ct * sp * b - st * c
    v = (st * cp * sf - cf * sp) * a + (st * sp * sf + cf * cp) * b + ct * sf * c
    w = (st * cp * cf + sf * sp) * a + (st * sp * cf - sf * cp) * b + ct * cf * c
    return np.array((u, v, w, *estimate.rates_frd_rad_s, *estimate.position_ned_m, roll, pitch, yaw))


def estimate_from_state(x: FloatArray, stamp_ns: int = 0, wind_ned_m_s: FloatArray | None = None,
                        source: str = "truth") -> StateEstimate:
    """An estimate that is exactly the model state (tests and the truth-fed harness mode)."""
    w = np.zeros(3) if wind_ned_m_s is None else np.asarray(wind_ned_m_s, dtype=float)
    R_wb = R_body_world(x[9], x[10], x[11]).T
    v_ned = R_wb @ x[0:3] + w
    t3 = lambda a: (float(a[0]), float(a[1]), float(a[2]))  # noqa: E731
    return StateEstimate(stamp_ns, t3(x[6:9]), t3(v_ned), t3(x[9:12]), t3(x[3:6]), t3(w), (0.0, 0.0, 0.0),
                         True, source)


def speed_reference(u_m_s: float, east_m: float, altitude_m: float, stamp_ns: int = 0) -> Reference:
    """The thesis's reference [u, py, pz]."""
    nan = math.nan
    return Reference(stamp_ns, "speed", u_m_s, nan, east_m, altitude_m, nan, (nan, nan, nan))


def position_reference(north_m: float, east_m: float, altitude_m: float, yaw_rad: float = math.nan,
                       stamp_ns: int = 0) -> Reference:
    """A position target with optional heading (NaN: the controller picks, e.g. into the wind)."""
    nan = math.nan
    return Reference(stamp_ns, "position", nan, north_m, east_m, altitude_m, yaw_rad, (nan, nan, nan))
