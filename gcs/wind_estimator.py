"""Wind from motion: a Kalman filter on the horizontal wind using the hull model as the sensor.

VICON (or GPS) sees where the hull goes, not the air it moves in. The hull model does: for a given
wind, the model predicts the hull's ground acceleration from the applied force (drag acts on the
air-relative velocity). Each control period the filter compares the measured change of ground
velocity with the model's prediction and corrects the wind estimate along the model's sensitivity
``∂a/∂W`` (three extra right-hand-side calls). Horizontal wind only: a vertical wind would be
indistinguishable from a ballast error.

The force in the model is the *motor* force: the commanded force through the vehicle's first-order
motor lag (``AirshipParams.motor_time_constant_s``), averaged over the period. With the raw command
a controller working its tail hard made up 0.3-1.7 m/s of "wind" in still air, and a PID in
into-wind mode chased it in circles. On the floor (``update(..., frozen=True)``) the floor's reaction
is not in the model, so the filter holds its estimate there and restarts its differences after lift-off.

Pure: stamps come from the estimates; ``update`` returns the estimate with ``wind_ned_m_s`` filled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from blimp.config import require
from blimp.frames import FloatArray, R_world_body
from blimp.model import AirshipModel
from blimp.params import THESIS_BLIMP, AirshipParams
from blimp.wire import StateEstimate


@dataclass(frozen=True)
class WindEstimatorConfig:
    """Tuning of the wind filter."""

    wind_walk_m_s_sqrt_s: float = 0.05
    """How fast the wind may change (random walk), m/s per √s."""
    accel_noise_m_s2: float = 0.1
    """Noise of the measured ground acceleration (velocity differences over one period), m/s²."""
    accel_noise_gps_m_s2: float = 1.0
    """The same with the GPS/IMU estimate (``estimator_source = "gps_imu"``), whose velocity is GPS-grade, m/s².
    With the VICON figure outdoors, a hover in still air made up 2.4 m/s of wind and the PID, chasing it,
    rolled the hull over (seed 4); with 1.0 the made-up wind stays below 0.25 m/s."""
    initial_std_m_s: float = 0.5
    """Prior uncertainty of the wind per axis, m/s."""
    max_wind_m_s: float = 20.0
    """Estimates beyond this are clipped (the filter is then reset on the next gap)."""
    max_gap_s: float = 1.0
    """A gap between estimates longer than this skips the update (no acceleration measurable)."""
    velocity_lag_s: float = 0.1
    """The estimated velocity lags the hull's (the VICON Kalman filter's smoothing); the modelled motor
    force is lagged by as much again (a first-order stage) so that predicted and measured accelerations
    line up, s (0: off). Measured in the scenario harness (VICON estimate): without it the PID's 3-D
    targets RMS 5.1 m, with 0.1 s 1.57 m."""

    def validate(self) -> None:
        for name in ("wind_walk_m_s_sqrt_s", "accel_noise_m_s2", "accel_noise_gps_m_s2", "initial_std_m_s",
                     "max_wind_m_s", "max_gap_s"):
            value = getattr(self, name)
            require(value > 0 and math.isfinite(value), f"{name} must be finite and > 0, got {value}")
        require(self.velocity_lag_s >= 0 and math.isfinite(self.velocity_lag_s),
                f"velocity_lag_s must be finite and >= 0, got {self.velocity_lag_s}")


class WindEstimator:
    """Horizontal wind (NED) estimated from ground motion, applied force and the hull model."""

    def __init__(self, params: AirshipParams = THESIS_BLIMP, config: WindEstimatorConfig | None = None) -> None:
        self.config = config or WindEstimatorConfig()
        self.config.validate()
        self.model = AirshipModel(params)
        self.motor_time_constant_s = params.motor_time_constant_s
        self.reset()

    def reset(self) -> None:
        self.wind_ne_m_s = np.zeros(2)
        self.P = np.eye(2) * self.config.initial_std_m_s**2
        self._prev: StateEstimate | None = None
        self._motor_force_n = np.zeros(3)
        self._aligned_force_n = np.zeros(3)
        self.updates = 0
        self.frozen_updates = 0

    @property
    def std_m_s(self) -> FloatArray:
        """One-sigma uncertainty of the north and east wind, m/s."""
        return np.sqrt(np.diag(self.P))

    def _ground_accel(self, est: StateEstimate, force_body_n: FloatArray,
                      winds_ned: list[FloatArray]) -> list[FloatArray]:
        """The model's ground acceleration (world NED) at ``est`` under ``force_body_n``, one per wind of
        ``winds_ned`` (the attitude and its rotation are worked out once)."""
        roll, pitch, yaw = est.attitude_rpy_rad
        R_wb = R_world_body(roll, pitch, yaw)
        v_ground = np.asarray(est.velocity_ned_m_s, dtype=float)
        wx, wy, wz = est.rates_frd_rad_s
        rest = np.array([wx, wy, wz, *est.position_ned_m, roll, pitch, yaw])
        out = []
        for wind_ned in winds_ned:
            v = R_wb.T @ (v_ground - wind_ned)
            xd = self.model.f(np.concatenate([v, rest]), force_body_n, wind_ned)
            # d/dt (R_wb v_air) = R_wb (v̇_air + ω × v_air) in steady wind
            out.append(R_wb @ (xd[0:3] + np.array([wy * v[2] - wz * v[1], wz * v[0] - wx * v[2],
                                                   wx * v[1] - wy * v[0]])))
        return out

    def update(self, estimate: StateEstimate, applied_force_body_n: FloatArray, frozen: bool = False) -> StateEstimate:
        """Fold in a new estimate; ``applied_force_body_n`` is the force commanded since the previous one.

        ``frozen``: the hull rests on (or touches) the floor; the estimate is held and not corrected.
        """
        prev = self._prev
        cmd = np.asarray(applied_force_body_n, dtype=float)
        if frozen:
            self._prev = None
            self._motor_force_n = cmd.copy()
            self._aligned_force_n = cmd.copy()
            self.frozen_updates += 1
        else:
            self._prev = estimate
            dt = (estimate.stamp_ns - prev.stamp_ns) * 1e-9 if prev is not None else math.nan
            if prev is None or not 0.0 < dt <= self.config.max_gap_s:
                self._motor_force_n = cmd.copy()  # no interval to integrate over: assume it settled
                self._aligned_force_n = cmd.copy()
            else:
                force = self._motor_mean(cmd, dt)
                if estimate.healthy and prev.healthy:
                    self._correct(prev, estimate, force, dt)
        w = (float(self.wind_ne_m_s[0]), float(self.wind_ne_m_s[1]), 0.0)
        return replace(estimate, wind_ned_m_s=w)

    def _motor_mean(self, cmd: FloatArray, dt: float) -> FloatArray:
        """Mean motor force over ``dt`` under ``cmd`` through the first-order lag (then the velocity-lag
        stage, ``WindEstimatorConfig.velocity_lag_s``); advances both lag states."""
        mean, self._motor_force_n = _lag_mean(self._motor_force_n, cmd, dt, self.motor_time_constant_s)
        mean, self._aligned_force_n = _lag_mean(self._aligned_force_n, mean, dt, self.config.velocity_lag_s)
        return mean

    def _correct(self, prev: StateEstimate, now: StateEstimate, force: FloatArray, dt: float) -> None:
        cfg = self.config
        wind = np.array([self.wind_ne_m_s[0], self.wind_ne_m_s[1], 0.0])
        h = 1e-4
        a_pred, a_n, a_e = self._ground_accel(prev, force, [wind, wind + np.array([h, 0.0, 0.0]),
                                                            wind + np.array([0.0, h, 0.0])])
        a_meas = (np.asarray(now.velocity_ned_m_s) - np.asarray(prev.velocity_ned_m_s)) / dt
        H = np.empty((3, 2))
        H[:, 0] = (a_n - a_pred) / h
        H[:, 1] = (a_e - a_pred) / h
        if not (np.all(np.isfinite(a_pred)) and np.all(np.isfinite(a_meas)) and np.all(np.isfinite(H))):
            return
        self.P = self.P + np.eye(2) * cfg.wind_walk_m_s_sqrt_s**2 * dt
        R = np.eye(3) * (cfg.accel_noise_m_s2**2 * (0.1 / dt))
        S = H @ self.P @ H.T + R
        K = self.P @ H.T @ np.linalg.inv(S)
        self.wind_ne_m_s = np.clip(self.wind_ne_m_s + K @ (a_meas - a_pred), -cfg.max_wind_m_s, cfg.max_wind_m_s)
        self.P = (np.eye(2) - K @ H) @ self.P
        self.P = 0.5 * (self.P + self.P.T)
        self.updates += 1


def _lag_mean(state: FloatArray, inp: FloatArray, dt: float, tau: float) -> tuple[FloatArray, FloatArray]:
    """Mean output over ``dt`` of a first-order lag (time constant ``tau``) from ``state`` under a constant
    ``inp``, and its state at the end."""
    if tau <= 0.0:
        return inp.copy(), inp.copy()
    decay = math.exp(-dt / tau)
    return inp + (state - inp) * (tau / dt) * (1.0 - decay), inp + (state - inp) * decay
