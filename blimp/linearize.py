"""Trim (MATLAB ``trim``), linearisation (``linmod``) and ZOH discretisation (thesis eq. (25)).

* :func:`trim` finds an equilibrium of the nonlinear model: given fixed states (e.g. the thesis's
  targets ``u = 1 m/s``, ``py``, ``pz``) it solves for the free states and the forces so that the
  velocity, rate and attitude derivatives vanish (positions may move: steady flight).
* :func:`linearize` returns ``A, B, C, D`` (and the wind input matrix) at *any* operating point by
  central differences of the compiled right-hand side: about 30 evaluations of well under a
  microsecond each, so it runs every control step (the thesis needed at least 2 s).
* :func:`discretize` is the zero-order-hold map of thesis eq. (25), computed from the matrix
  exponential of the augmented matrix so a singular ``A`` (position integrators) and an affine
  term (linearising away from equilibrium, for time-varying MPC) are both handled.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import ArrayLike

from blimp import figure_cache
from blimp.frames import FloatArray
from blimp.model import INPUT_NAMES, N_INPUTS, N_STATES, STATE_NAMES, AirshipModel, rhs_into

THESIS_OUTPUTS = ("u_m_s", "east_m", "altitude_m")
"""The thesis's controlled outputs ``[u, py, pz]``: forward air speed, lateral position, altitude."""


@nb.njit(cache=True)
def _jacobians_into(x, u, wind, wacc, c, A, B, Bw):  # pragma: no cover
    n = x.shape[0]
    xp = x.copy()
    up = u.copy()
    wp = wind.copy()
    fp = np.empty(n)
    fm = np.empty(n)
    for j in range(n):
        h = 1e-6 * max(1.0, abs(x[j]))
        xp[j] = x[j] + h
        rhs_into(xp, u, wind, wacc, c, fp)
        xp[j] = x[j] - h
        rhs_into(xp, u, wind, wacc, c, fm)
        xp[j] = x[j]
        for i in range(n):
            A[i, j] = (fp[i] - fm[i]) / (2 * h)
    for j in range(u.shape[0]):
        h = 1e-6 * max(1.0, abs(u[j]))
        up[j] = u[j] + h
        rhs_into(x, up, wind, wacc, c, fp)
        up[j] = u[j] - h
        rhs_into(x, up, wind, wacc, c, fm)
        up[j] = u[j]
        for i in range(n):
            B[i, j] = (fp[i] - fm[i]) / (2 * h)
    for j in range(3):
        h = 1e-6 * max(1.0, abs(wind[j]))
        wp[j] = wind[j] + h
        rhs_into(x, u, wp, wacc, c, fp)
        wp[j] = wind[j] - h
        rhs_into(x, u, wp, wacc, c, fm)
        wp[j] = wind[j]
        for i in range(n):
            Bw[i, j] = (fp[i] - fm[i]) / (2 * h)


@dataclass(frozen=True)
class LinearModel:
    """``ẋ ≈ f0 + A (x − x0) + B (u − u0) + Bw (W − W0)``, ``y = C x + D u`` (deviations)."""

    A: FloatArray
    B: FloatArray
    Bw: FloatArray
    C: FloatArray
    D: FloatArray
    x0: FloatArray
    u0: FloatArray
    wind0: FloatArray
    f0: FloatArray
    """``f(x0, u0, W0)``: zero at an equilibrium, the affine term elsewhere."""
    outputs: tuple[str, ...]


@dataclass(frozen=True)
class DiscreteModel:
    """``x[k+1] = Ad x[k] + Bd u[k] + dd`` in deviation variables, sample time ``dt_s``."""

    Ad: FloatArray
    Bd: FloatArray
    dd: FloatArray
    C: FloatArray
    D: FloatArray
    dt_s: float


def output_matrix(outputs: Sequence[str]) -> FloatArray:
    """Rows selecting named outputs from the state; ``altitude_m`` is ``-down_m``."""
    C = np.zeros((len(outputs), N_STATES))
    for i, name in enumerate(outputs):
        if name == "altitude_m":
            C[i, STATE_NAMES.index("down_m")] = -1.0
        elif name in STATE_NAMES:
            C[i, STATE_NAMES.index(name)] = 1.0
        else:
            raise ValueError(f"unknown output {name!r}; choose from {(*STATE_NAMES, 'altitude_m')}")
    return C


def linearize(model: AirshipModel, x0: ArrayLike, u0: ArrayLike, wind_ned_m_s: ArrayLike | None = None,
              outputs: Sequence[str] = THESIS_OUTPUTS) -> LinearModel:
    """Jacobians of the model at ``(x0, u0, W)`` (the ``linmod`` equivalent)."""
    x = np.ascontiguousarray(x0, dtype=float)
    u = np.ascontiguousarray(u0, dtype=float)
    w = np.zeros(3) if wind_ned_m_s is None else np.ascontiguousarray(wind_ned_m_s, dtype=float)
    wacc = np.zeros(3)
    A = np.empty((N_STATES, N_STATES))
    B = np.empty((N_STATES, N_INPUTS))
    Bw = np.empty((N_STATES, 3))
    _jacobians_into(x, u, w, wacc, model.constants, A, B, Bw)
    f0 = np.empty(N_STATES)
    rhs_into(x, u, w, wacc, model.constants, f0)
    C = output_matrix(outputs)
    return LinearModel(A, B, Bw, C, np.zeros((len(outputs), N_INPUTS)), x.copy(), u.copy(), w.copy(), f0,
                       tuple(outputs))


def discretize(lin: LinearModel, dt_s: float) -> DiscreteModel:
    """Zero-order-hold discretisation (thesis eq. (25)) including the affine term ``f0``."""
    n, m = lin.B.shape
    aug = np.zeros((n + m + 1, n + m + 1))
    aug[:n, :n] = lin.A
    aug[:n, n:n + m] = lin.B
    aug[:n, n + m] = lin.f0
    import scipy.linalg  # here, not at import: a station of PID alone never discretises (issue 15, memory)

    e = scipy.linalg.expm(aug * dt_s)
    return DiscreteModel(e[:n, :n], e[:n, n:n + m], e[:n, n + m], lin.C, lin.D, float(dt_s))


# Derivatives that must vanish at a trim point: velocities, rates and attitude; the rate of a
# position coordinate vanishes too when that coordinate is held (e.g. ``altitude_m`` or ``east_m``).
_TRIM_RESIDUAL_ROWS = (0, 1, 2, 3, 4, 5, 9, 10, 11)
_POSITION_ROWS = {"north_m": 6, "east_m": 7, "down_m": 8, "altitude_m": 8}


@dataclass(frozen=True)
class TrimResult:
    """An operating point of the nonlinear model."""

    x: FloatArray
    u: FloatArray
    x_dot: FloatArray
    residual: float
    """Largest absolute derivative that should vanish, left at the solution."""
    ok: bool


def trim(model: AirshipModel, fixed: Mapping[str, float] | None = None, *,
         free_states: Sequence[str] | None = None,
         wind_ned_m_s: ArrayLike | None = None, x_guess: ArrayLike | None = None,
         u_guess: ArrayLike | None = None, tol: float = 1e-9) -> TrimResult:
    """Equilibrium for the given fixed states (MATLAB ``trim``).

    ``fixed`` names states (or ``altitude_m``) with their values, e.g. the thesis's
    ``{"u_m_s": 1.0, "east_m": 0.0, "altitude_m": 1.0}``. A fixed position is *held* (its rate is
    zero too). ``free_states`` defaults to ``v, w, roll, pitch`` minus the fixed ones; every other
    state stays at ``x_guess`` (default zero). The forces are always free. Solved by least squares
    (``scipy.optimize.least_squares``), or read back from :mod:`blimp.figure_cache` when a process turned
    it on and solved the same trim before (the identical result).
    """
    fixed = dict(fixed or {})
    if free_states is None:
        free_states = tuple(s for s in ("v_m_s", "w_m_s", "roll_rad", "pitch_rad") if s not in fixed)
    x = np.zeros(N_STATES) if x_guess is None else np.array(x_guess, dtype=float)
    for name, value in fixed.items():
        if name == "altitude_m":
            x[STATE_NAMES.index("down_m")] = -value
        elif name in STATE_NAMES:
            x[STATE_NAMES.index(name)] = value
        else:
            raise ValueError(f"unknown trim target {name!r}")
    for name in free_states:
        if name not in STATE_NAMES:
            raise ValueError(f"unknown free state {name!r}")
        if name in fixed:
            raise ValueError(f"state {name!r} is both fixed and free")
    free_idx = np.array([STATE_NAMES.index(s) for s in free_states], dtype=int)
    u0 = np.array([0.0, 0.0, -model.params.net_weight_n]) if u_guess is None else np.array(u_guess, dtype=float)
    wind = np.zeros(3) if wind_ned_m_s is None else np.asarray(wind_ned_m_s, dtype=float)
    rows = np.array(sorted(set(_TRIM_RESIDUAL_ROWS) | {_POSITION_ROWS[k] for k in fixed if k in _POSITION_ROWS}))

    def residual(z: FloatArray) -> FloatArray:
        xs = x.copy()
        xs[free_idx] = z[: len(free_idx)]
        return model.f(xs, z[len(free_idx):], wind)[rows]

    z0 = np.concatenate([x[free_idx], u0])
    entry = figure_cache.key("trim", {"model": f"{type(model).__module__}.{type(model).__qualname__}",
                                      "constants": model.constants.tolist(), "x": x.tolist(),
                                      "free": free_idx.tolist(), "z0": z0.tolist(), "wind": wind.tolist(),
                                      "rows": rows.tolist(), "tol": float(tol)})
    hit = figure_cache.lookup(entry)
    if hit is not None:
        try:
            got = TrimResult(np.array(hit["x"], dtype=float), np.array(hit["u"], dtype=float),
                             np.array(hit["x_dot"], dtype=float), float(hit["residual"]), bool(hit["ok"]))
            if got.x.shape == got.x_dot.shape == (N_STATES,) and got.u.shape == (N_INPUTS,):
                return got
        except (KeyError, TypeError, ValueError):
            pass  # a corrupt entry: solved again and rewritten
    import scipy.optimize  # here, not at import: a warm figure cache never needs it (issue 15, memory)

    sol = scipy.optimize.least_squares(residual, z0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    xs = x.copy()
    xs[free_idx] = sol.x[: len(free_idx)]
    us = sol.x[len(free_idx):]
    xdot = model.f(xs, us, wind)
    res = float(np.max(np.abs(xdot[rows])))
    result = TrimResult(xs, us, xdot, res, bool(res < tol * 1e3 and sol.success))
    figure_cache.store(entry, {"x": xs.tolist(), "u": us.tolist(), "x_dot": xdot.tolist(), "residual": res,
                               "ok": result.ok})
    return result


def hover_trim(model: AirshipModel, altitude_m: float = 1.0, yaw_rad: float = 0.0) -> TrimResult:
    """Hover at ``altitude_m`` (no wind): the force that holds the hull still."""
    return trim(model, {"u_m_s": 0.0, "north_m": 0.0, "east_m": 0.0, "altitude_m": altitude_m, "yaw_rad": yaw_rad})


def wind_trim(model: AirshipModel, wind_ned_m_s: Sequence[float], altitude_m: float = 1.0,
              north_east_m: tuple[float, float] = (0.0, 0.0)) -> tuple[FloatArray, FloatArray]:
    """State and force that hold a position in a steady wind with the nose into it (the level-hull
    branch, found from an air-speed guess equal to the wind). Raises ``ValueError`` if there is none
    within the force limits."""
    w = np.asarray(wind_ned_m_s, dtype=float)
    speed = float(np.hypot(w[0], w[1]))
    yaw = math.atan2(-w[1], -w[0]) if speed > 0 else 0.0
    guess = np.zeros(12)
    guess[0] = speed
    fixed = {"north_m": north_east_m[0], "east_m": north_east_m[1], "altitude_m": altitude_m, "yaw_rad": yaw}
    t = trim(model, fixed, free_states=("u_m_s", "v_m_s", "w_m_s", "roll_rad", "pitch_rad"), wind_ned_m_s=w,
             x_guess=guess)
    if not t.ok or np.any(np.abs(t.u) > np.asarray(model.params.force_limit_n)):
        raise ValueError(f"no trim holds the position in wind {w.tolist()} m/s within the force limits "
                         f"(residual {t.residual:.3g}, force {np.round(t.u, 3).tolist()})")
    return t.x.copy(), t.u.copy()


__all__ = [
    "INPUT_NAMES",
    "THESIS_OUTPUTS",
    "DiscreteModel",
    "LinearModel",
    "TrimResult",
    "discretize",
    "hover_trim",
    "linearize",
    "output_matrix",
    "trim",
    "wind_trim",
]
