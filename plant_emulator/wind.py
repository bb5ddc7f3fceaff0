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

Implementation. The per-sample work (gusts, the three filter recursions with carried state, the
rotation to NED) runs in one numba-compiled kernel per call, with the recursions in the operation
order of ``scipy.signal.lfilter`` (direct form II transposed); the white noise is drawn in blocks
(``plant_emulator.kernel_support``) and read in order, so a call costs a few microseconds
whatever its length and the output does not depend on how time is cut into chunks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import ArrayLike

from blimp.config import require
from blimp.frames import FloatArray
from plant_emulator.kernel_support import dot3, normal_stream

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
    from scipy import linalg, signal  # a turbulent wind's design only (scipy.signal costs ~50 MB of RSS)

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


@nb.njit(cache=True)
def _turbulence_sample(n_long, n_lat, n_vert, coef, zi):  # pragma: no cover - compiled
    """One sample of the three filters driven by unit white noise; returns the hull-averaged
    turbulence and its derivative on the turbulence axes (6 floats) and advances the state ``zi``.

    Each recursion is ``scipy.signal.lfilter``'s (direct form II transposed) in the same operation
    order; the first-order numerator is padded with a zero, as lfilter pads it.
    ``coef``: b_long0, a_long1, b_lat0, b_lat1, b_lat2, a_lat1, a_lat2, b_hull0, b_hull1, a_hull1, tau.
    ``zi``: longitudinal delay, lateral delays (2), vertical delays (2), hull delays (3 axes).
    """
    # point turbulence z: longitudinal Gauss-Markov, lateral and vertical second-order Tustin filters
    z0 = zi[0] + coef[0] * n_long
    zi[0] = n_long * 0.0 - z0 * coef[1]
    z1 = zi[1] + coef[2] * n_lat
    zi[1] = zi[2] + n_lat * coef[3] - z1 * coef[5]
    zi[2] = n_lat * coef[4] - z1 * coef[6]
    z2 = zi[3] + coef[2] * n_vert
    zi[3] = zi[4] + n_vert * coef[3] - z2 * coef[5]
    zi[4] = n_vert * coef[4] - z2 * coef[6]
    # hull averaging y, and its derivative (z - y) / tau
    y0 = zi[5] + coef[7] * z0
    zi[5] = z0 * coef[8] - y0 * coef[9]
    y1 = zi[6] + coef[7] * z1
    zi[6] = z1 * coef[8] - y1 * coef[9]
    y2 = zi[7] + coef[7] * z2
    zi[7] = z2 * coef[8] - y2 * coef[9]
    tau = coef[10]
    return y0, y1, y2, (z0 - y0) / tau, (z1 - y1) / tau, (z2 - y2) / tau


@nb.njit(cache=True)
def _burn_in(noise, coef, zi):  # pragma: no cover - compiled
    """Advance the turbulence filters over ``noise`` (row-major (n, 3)) without output."""
    for i in range(noise.shape[0] // 3):
        _turbulence_sample(noise[3 * i], noise[3 * i + 1], noise[3 * i + 2], coef, zi)


@nb.njit(cache=True)
def _wind_into(t, steady, gust_start, gust_duration, gust_amp, turbulent, noise, pos, coef, zi, R,
               wind, wind_acc):  # pragma: no cover - compiled
    """Wind and its derivative at the times ``t`` (N,) into ``wind``, ``wind_acc`` (N, 3), world NED.

    Steady wind, plus each 1-cosine gust in turn, plus (if ``turbulent``) the turbulence rotated by
    ``R`` (R_ned_wind), driven by ``noise[pos:pos + 3 N]`` (row-major (N, 3)), state carried in ``zi``.
    """
    for i in range(t.shape[0]):
        for a in range(3):
            wind[i, a] = steady[a]
            wind_acc[i, a] = 0.0
        for g in range(gust_start.shape[0]):
            d = gust_duration[g]
            phase = (t[i] - gust_start[g]) / d
            if phase >= 0.0 and phase <= 1.0:
                ang = 2.0 * math.pi * phase
                s = 0.5 * (1.0 - math.cos(ang))
                s_dot = (math.pi / d) * math.sin(ang)
                for a in range(3):
                    wind[i, a] += s * gust_amp[g, a]
                    wind_acc[i, a] += s_dot * gust_amp[g, a]
        if turbulent:
            j = pos + 3 * i
            y0, y1, y2, d0, d1, d2 = _turbulence_sample(noise[j], noise[j + 1], noise[j + 2], coef, zi)
            for a in range(3):
                wind[i, a] += dot3(y0, y1, y2, R[a, 0], R[a, 1], R[a, 2])
                wind_acc[i, a] += dot3(d0, d1, d2, R[a, 0], R[a, 1], R[a, 2])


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
        self.R_ned_wind = np.ascontiguousarray(wind_axes_ned(config.steady_ned_m_s))
        """Columns: longitudinal, lateral, vertical turbulence axes in world NED."""
        noise_seq, burn_seq = np.random.SeedSequence([seed, _WIND_SEED_DOMAIN]).spawn(2)
        self._noise = normal_stream(np.random.default_rng(noise_seq))
        """Unit white noise driving the filters, three values (long, lat, vert) per sample."""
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
        if self._turbulent:
            from scipy import signal  # only a turbulent wind designs the filter (scipy.signal: ~50 MB of RSS)

            b_lat, a_lat = signal.bilinear([math.sqrt(3.0) * T, 1.0], [T * T, 2.0 * T, 1.0], fs=1.0 / dt)
            b_lat = np.asarray(b_lat, dtype=float)
            a_lat = np.asarray(a_lat, dtype=float)
            self._b_lat = b_lat * (sigma / _stationary_std(b_lat, a_lat))
        else:  # still air: zero input forever, so zero output through the same (Tustin) denominator, by hand
            k = 2.0 / dt
            tk2, tk = (T * k) ** 2, 2.0 * T * k
            a_lat = np.array([tk2 + tk + 1.0, 2.0 - 2.0 * tk2, tk2 - tk + 1.0]) / (tk2 + tk + 1.0)
            self._b_lat = np.zeros(3)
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

        # the kernel's coefficients, normalised by a[0] as lfilter does (a[0] is 1: exact)
        b_l, a_l = self._b_long / self._a_long[0], self._a_long / self._a_long[0]
        b_t, a_t = self._b_lat / self._a_lat[0], self._a_lat / self._a_lat[0]
        b_h, a_hl = self._b_hull / self._a_hull[0], self._a_hull / self._a_hull[0]
        self._coef = np.array([b_l[0], a_l[1], b_t[0], b_t[1], b_t[2], a_t[1], a_t[2], b_h[0], b_h[1], a_hl[1], tau])
        self._zi = np.zeros(8)
        """Filter state: longitudinal (1), lateral (2), vertical (2) and hull (3) delays."""
        if self._turbulent:
            n_burn = min(_MAX_BURN_IN_SAMPLES, math.ceil(_BURN_IN_TIME_CONSTANTS * (2.0 * T + tau) / dt))
            burn_rng = np.random.default_rng(burn_seq)
            while n_burn > 0:
                n = min(n_burn, _BURN_IN_BLOCK)
                _burn_in(burn_rng.standard_normal(3 * n), self._coef, self._zi)
                n_burn -= n

    def sample(self, t_s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Wind velocity and its time derivative, world NED, shape (N,3) each, at the (consecutive,
        equally spaced by dt_s) times t_s. Stateful: successive calls continue the same realisation."""
        t = np.ascontiguousarray(t_s, dtype=float).reshape(-1)
        if t.shape[0] == 0:
            return np.empty((0, 3)), np.zeros((0, 3))
        self._check_times(t)
        return self._sample(t)

    def sample_steps(self, first_step: int, n_steps: int) -> tuple[FloatArray, FloatArray]:
        """:meth:`sample` at the times ``k * dt_s`` of the steps ``k = first_step .. first_step + n_steps - 1``
        (the fast path of :class:`plant_emulator.sim.PlantSimulator`: no per-sample checks needed)."""
        if n_steps <= 0:
            return np.empty((0, 3)), np.zeros((0, 3))
        t = np.arange(first_step, first_step + n_steps, dtype=np.float64) * self.dt_s
        t_first, t_last = float(t[0]), float(t[-1])
        if self._last_t is not None:
            dt = self.dt_s
            if abs(t_first - (self._last_t + dt)) > 1e-6 * dt + 1e-12 * max(abs(t_first), abs(t_last)):
                raise ValueError(f"t_s must continue the previous call: expected {self._last_t + dt}, got {t_first}")
        self._last_t = t_last
        return self._sample(t)

    def _sample(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        n = t.shape[0]
        wind = np.empty((n, 3))
        wind_acc = np.empty((n, 3))
        noise, pos = self._noise.claim(3 * n if self._turbulent else 0)
        _wind_into(t, self._steady, self._gust_start, self._gust_duration, self._gust_amp, self._turbulent,
                   noise, pos, self._coef, self._zi, self.R_ned_wind, wind, wind_acc)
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
