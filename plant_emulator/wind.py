"""Seeded wind: steady wind, 1-cosine gusts and Dryden turbulence, averaged over the hull.

The wind is a pure, deterministic function of its configuration, the sample period and the seed.
:meth:`WindModel.sample` returns the wind velocity and its time derivative in world NED at
consecutive, equally spaced times; successive calls continue one realisation, so the output does
not depend on how the caller cuts time into chunks.

Components (summed):

* steady wind ``steady_ned_m_s``;
* discrete gusts, each ``A (1 - cos(2π (t - t0) / d)) / 2`` for ``t0 <= t <= t0 + d`` (the
  "1-cosine" discrete gust of MIL-F-8785C §3.7.3 / MIL-HDBK-1797 §4.9.1), with its analytic
  derivative ``A π / d sin(2π (t - t0) / d)``;
* Dryden turbulence (MIL-F-8785C §3.7.2.2; MIL-HDBK-1797 Appendix A, "Dryden form"), frozen
  turbulence carried past the vehicle at ``turbulence_airspeed_m_s`` (Taylor's hypothesis), with
  ``T = L / V``::

      H_long(s) = σ √(2T/π) / (1 + T s)
      H_lat(s)  = H_vert(s) = σ √(T/π) (1 + √3 T s) / (1 + T s)²

  One intensity ``σ`` and one scale ``L`` on the three axes (the isotropic form that MIL-F-8785C
  gives above 2000 ft; near the ground the handbook reduces ``L_w`` to the height, which can be
  configured through ``turbulence_length_scale_m``). The longitudinal axis is the direction of the
  steady horizontal wind (north if there is none), the lateral axis is horizontal to its right
  and the vertical axis is down.

Discretisation. The longitudinal filter is discretised exactly (a first-order Gauss-Markov
process); the lateral and vertical filters with the bilinear (Tustin) transform. Each discrete
filter is driven by unit white noise and scaled so that its stationary standard deviation is
exactly ``σ`` (the continuous gains above fix only the shape of the spectrum). The filters start
in their stationary distribution (a seeded burn-in), so statistics do not ramp up from zero.

Hull averaging. The hull (length ``ℓ``) cannot feel eddies much shorter than itself; the point
turbulence ``z`` is passed through ``τ ẏ = z − y`` with ``τ = ℓ / V``, discretised exactly for an
input that is linear between samples (first-order hold). The returned turbulence ``y`` is
continuously differentiable and its derivative ``ẏ = (z − y) / τ`` is returned as the wind
acceleration: it is finite and is the true derivative of the returned wind, so integrating it
(trapezoidal rule) reproduces the wind. Averaging lowers the standard deviation below ``σ``;
:attr:`WindModel.turbulence_std_m_s` gives the exact stationary value of what is returned.

Filtering uses ``scipy.signal.lfilter`` with carried filter state: no Python loop per sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import linalg, signal

from blimp.config import require
from blimp.frames import FloatArray

_WIND_SEED_DOMAIN = 0x57494E44
"""Mixed into the seed so the wind's random streams differ from the sensors' for the same seed."""
_BURN_IN_TIME_CONSTANTS = 12.0
_MAX_BURN_IN_SAMPLES = 2_000_000
_BURN_IN_BLOCK = 200_000


def _finite3(v: tuple[float, float, float]) -> bool:
    return len(v) == 3 and all(math.isfinite(float(c)) for c in v)


@dataclass(frozen=True)
class GustConfig:
    """One discrete 1-cosine gust, world NED."""

    start_s: float
    """Time the gust starts, s."""
    duration_s: float
    """Length of the gust, s; the peak is at ``start_s + duration_s / 2``."""
    amplitude_ned_m_s: tuple[float, float, float]
    """Peak gust velocity, world NED, m/s."""

    def validate(self) -> None:
        require(math.isfinite(self.start_s), f"start_s must be finite, got {self.start_s}")
        require(math.isfinite(self.duration_s) and self.duration_s > 0.0,
                f"duration_s must be > 0, got {self.duration_s}")
        require(_finite3(self.amplitude_ned_m_s),
                f"amplitude_ned_m_s must be three finite numbers, got {self.amplitude_ned_m_s}")


@dataclass(frozen=True)
class WindConfig:
    """Wind seen by the hull: steady + gusts + hull-averaged Dryden turbulence."""

    steady_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Mean wind velocity (the air's motion, where it blows to), world NED, m/s."""
    gusts: tuple[GustConfig, ...] = ()
    """Discrete 1-cosine gusts."""
    turbulence_sigma_m_s: float = 0.0
    """Dryden turbulence intensity σ on each of the three axes (point value, before hull averaging), m/s."""
    turbulence_length_scale_m: float = 10.0
    """Dryden scale length L on each axis, m (low altitude: of the order of the height)."""
    turbulence_airspeed_m_s: float = 1.0
    """Speed at which the frozen turbulence moves past the hull (Taylor's hypothesis), m/s; for a
    hovering blimp this is the mean wind speed."""
    hull_length_m: float = 3.0
    """Hull length for spatial averaging (low-pass with τ = hull_length_m / turbulence_airspeed_m_s), m."""

    def validate(self) -> None:
        require(_finite3(self.steady_ned_m_s),
                f"steady_ned_m_s must be three finite numbers, got {self.steady_ned_m_s}")
        for i, gust in enumerate(self.gusts):
            try:
                gust.validate()
            except ValueError as exc:
                raise ValueError(f"gusts[{i}].{exc}") from None
        require(math.isfinite(self.turbulence_sigma_m_s) and self.turbulence_sigma_m_s >= 0.0,
                f"turbulence_sigma_m_s must be >= 0, got {self.turbulence_sigma_m_s}")
        require(math.isfinite(self.turbulence_length_scale_m) and self.turbulence_length_scale_m > 0.0,
                f"turbulence_length_scale_m must be > 0, got {self.turbulence_length_scale_m}")
        require(math.isfinite(self.turbulence_airspeed_m_s) and self.turbulence_airspeed_m_s > 0.0,
                f"turbulence_airspeed_m_s must be > 0, got {self.turbulence_airspeed_m_s}")
        require(math.isfinite(self.hull_length_m) and self.hull_length_m > 0.0,
                f"hull_length_m must be > 0, got {self.hull_length_m}")


def _stationary_std(b: ArrayLike, a: ArrayLike) -> float:
    """Stationary output standard deviation of the discrete filter ``b/a`` driven by unit white noise."""
    b_arr = np.atleast_1d(np.asarray(b, dtype=float))
    a_arr = np.atleast_1d(np.asarray(a, dtype=float))
    n = max(len(a_arr), len(b_arr))
    b_arr = np.concatenate([b_arr, np.zeros(n - len(b_arr))])
    a_arr = np.concatenate([a_arr, np.zeros(n - len(a_arr))])
    A, B, C, D = signal.tf2ss(b_arr, a_arr)
    if A.size == 0:
        return float(abs(D[0, 0]))
    P = linalg.solve_discrete_lyapunov(A, B @ B.T, method="bilinear")
    return float(math.sqrt(float((C @ P @ C.T + D @ D.T)[0, 0])))


def wind_axes_ned(steady_ned_m_s: tuple[float, float, float]) -> FloatArray:
    """``R_ned_wind``: columns are the longitudinal, lateral and vertical turbulence axes in NED."""
    north, east = float(steady_ned_m_s[0]), float(steady_ned_m_s[1])
    horizontal = math.hypot(north, east)
    e_long = np.array([north / horizontal, east / horizontal, 0.0]) if horizontal > 1e-9 else np.array(
        [1.0, 0.0, 0.0])
    e_down = np.array([0.0, 0.0, 1.0])
    e_lat = np.cross(e_down, e_long)
    return np.column_stack([e_long, e_lat, e_down])


class WindModel:
    """Seeded, stateful wind generator; see the module docstring for the model."""

    def __init__(self, config: WindConfig, dt_s: float, seed: int) -> None:
        config.validate()
        require(math.isfinite(dt_s) and dt_s > 0.0, f"dt_s must be > 0, got {dt_s}")
        require(seed >= 0, f"seed must be >= 0, got {seed}")
        self.config = config
        self.dt_s = float(dt_s)
        self._steady = np.asarray(config.steady_ned_m_s, dtype=float)
        self._gust_start = np.array([g.start_s for g in config.gusts], dtype=float)
        self._gust_duration = np.array([g.duration_s for g in config.gusts], dtype=float)
        self._gust_amp = np.array([g.amplitude_ned_m_s for g in config.gusts], dtype=float).reshape(-1, 3)
        self.R_ned_wind = wind_axes_ned(config.steady_ned_m_s)
        """Columns: longitudinal, lateral, vertical turbulence axes in world NED."""
        noise_seq, burn_seq = np.random.SeedSequence([seed, _WIND_SEED_DOMAIN]).spawn(2)
        self._rng = np.random.default_rng(noise_seq)
        self._last_t: float | None = None

        sigma = config.turbulence_sigma_m_s
        V = config.turbulence_airspeed_m_s
        T = config.turbulence_length_scale_m / V
        tau = config.hull_length_m / V
        self.tau_s = tau
        """Time constant of the hull-averaging low-pass, s."""
        self._turbulent = sigma > 0.0
        dt = self.dt_s
        # longitudinal: exact discretisation of the first-order Dryden filter (Gauss-Markov)
        a_long = math.exp(-dt / T)
        self._b_long = np.array([sigma * math.sqrt(-math.expm1(-2.0 * dt / T))])
        self._a_long = np.array([1.0, -a_long])
        # lateral / vertical: Tustin of (1 + √3 T s) / (1 + T s)², scaled to std σ
        b_lat, a_lat = signal.bilinear([math.sqrt(3.0) * T, 1.0], [T * T, 2.0 * T, 1.0], fs=1.0 / dt)
        b_lat = np.asarray(b_lat, dtype=float)
        a_lat = np.asarray(a_lat, dtype=float)
        self._b_lat = b_lat * (sigma / _stationary_std(b_lat, a_lat)) if self._turbulent else b_lat * 0.0
        self._a_lat = a_lat
        # hull averaging: τ ẏ = z − y, exact for z linear between samples (first-order hold)
        a_h = math.exp(-dt / tau)
        one_minus_a = -math.expm1(-dt / tau)
        r = tau / dt
        b1 = 1.0 - r * one_minus_a
        b0 = r * one_minus_a - a_h
        self._b_hull = np.array([b1, b0])
        self._a_hull = np.array([1.0, -a_h])
        # stationary std of the returned (hull-averaged) turbulence on each turbulence axis
        if self._turbulent:
            std_long = _stationary_std(np.convolve(self._b_long, self._b_hull), np.convolve(self._a_long, self._a_hull))
            std_lat = _stationary_std(np.convolve(self._b_lat, self._b_hull), np.convolve(self._a_lat, self._a_hull))
        else:
            std_long = std_lat = 0.0
        self.turbulence_std_m_s: tuple[float, float, float] = (std_long, std_lat, std_lat)
        """Exact stationary standard deviation of the returned turbulence (longitudinal, lateral,
        vertical axes), m/s: below ``turbulence_sigma_m_s`` because of hull averaging."""

        self._zi_long = np.zeros((1, 1))
        self._zi_lat = np.zeros((2, 2))
        self._zi_hull = np.zeros((1, 3))
        if self._turbulent:
            n_burn = min(_MAX_BURN_IN_SAMPLES, math.ceil(_BURN_IN_TIME_CONSTANTS * (2.0 * T + tau) / dt))
            burn_rng = np.random.default_rng(burn_seq)
            while n_burn > 0:
                n = min(n_burn, _BURN_IN_BLOCK)
                self._turbulence(burn_rng.standard_normal((n, 3)))
                n_burn -= n

    def _turbulence(self, noise: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Hull-averaged turbulence and its derivative on the turbulence axes, advancing the filters."""
        z = np.empty_like(noise)
        z[:, :1], self._zi_long = signal.lfilter(self._b_long, self._a_long, noise[:, :1], axis=0, zi=self._zi_long)
        z[:, 1:], self._zi_lat = signal.lfilter(self._b_lat, self._a_lat, noise[:, 1:], axis=0, zi=self._zi_lat)
        y, self._zi_hull = signal.lfilter(self._b_hull, self._a_hull, z, axis=0, zi=self._zi_hull)
        return y, (z - y) / self.tau_s

    def sample(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Wind velocity and its time derivative, world NED, shape (N,3) each, at the (consecutive,
        equally spaced by dt_s) times t_s. Stateful: successive calls continue the same realisation."""
        t = np.asarray(t_s, dtype=float).reshape(-1)
        n = t.shape[0]
        wind = np.empty((n, 3))
        wind_acc = np.zeros((n, 3))
        if n == 0:
            return wind, wind_acc
        self._check_times(t)
        wind[:] = self._steady
        for t0, d, amp in zip(self._gust_start, self._gust_duration, self._gust_amp, strict=True):
            phase = (t - t0) / d
            inside = (phase >= 0.0) & (phase <= 1.0)
            if not inside.any():
                continue
            ang = 2.0 * math.pi * phase[inside]
            wind[inside] += np.outer(0.5 * (1.0 - np.cos(ang)), amp)
            wind_acc[inside] += np.outer((math.pi / d) * np.sin(ang), amp)
        if self._turbulent:
            y, y_dot = self._turbulence(self._rng.standard_normal((n, 3)))
            wind += y @ self.R_ned_wind.T
            wind_acc += y_dot @ self.R_ned_wind.T
        return wind, wind_acc

    def _check_times(self, t: FloatArray) -> None:
        dt = self.dt_s
        tol = 1e-6 * dt + 1e-12 * float(np.max(np.abs(t)))
        if t.shape[0] > 1:
            err = np.abs(np.diff(t) - dt)
            if float(err.max()) > tol:
                raise ValueError(f"t_s must be equally spaced by dt_s={dt}; worst spacing error {err.max():.3g} s")
        if self._last_t is not None and abs(t[0] - (self._last_t + dt)) > tol:
            raise ValueError(f"t_s must continue the previous call: expected {self._last_t + dt}, got {t[0]}")
        self._last_t = float(t[-1])
