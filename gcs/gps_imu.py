"""Outdoor state estimate: GPS, IMU and ultrasonic altimeter fused by a Kalman filter (pure).

Loosely coupled, as small autopilots do it without a magnetometer on the ground side:

* attitude comes from the vehicle's own attitude estimate (``VehicleAttitude``, MAVLink ATTITUDE),
  rates from the IMU gyro (or the attitude message when no IMU is fresh);
* translation is a 12-state linear Kalman filter ``[p_ned, v_ned, b_acc_ned, b_gps_ned]`` driven by
  the IMU's specific force rotated into NED plus gravity (``a = R_wb f + g``), with a slowly wandering
  accelerometer bias and the receiver's slowly wandering position error as a Gauss-Markov state (so
  the reported covariance does not shrink below what GPS can know by averaging correlated errors);
* GPS position (flat earth about home) and ground velocity correct it at the time the fix refers to
  (``valid_at_ns``: the receiver's latency): the innovation is formed against the state remembered
  at that time and the correction applied to the current state (Larsen's delayed-measurement form);
* the ultrasonic range, tilt-corrected (``h = r cos(roll) cos(pitch)``, flat ground at home), corrects
  the altitude far better than GPS can while it is in range;
* every measurement is gated (normalised innovation squared): a GPS jump is refused and counted,
  not followed. Health is false while GPS or the IMU is stale or the attitude is missing.

Inputs are ``blimp.wire`` messages with their own stamps; the filter reads no clock.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

import numpy as np

from blimp.frames import FloatArray, R_world_body, geodetic_to_ned
from blimp.wire import AltimeterSample, GpsFix, ImuSample, StateEstimate, VehicleAttitude

GRAVITY_M_S2 = 9.80665
N = 12
"""State: position NED (0:3), velocity NED (3:6), accelerometer bias NED (6:9), GPS wander NED (9:12)."""


@dataclass(frozen=True)
class GpsImuConfig:
    """Noise model and limits of :class:`GpsImuEstimator` (defaults match the emulator's sensors)."""

    home_lat_deg: float = 47.397742
    """Geodetic origin of the NED frame, degrees (must match the vehicle's home)."""
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    """Altitude of home (and of the flat ground under the altimeter) above mean sea level, m."""
    accel_noise_m_s2: float = 0.05
    """Accelerometer white noise density used as process noise on velocity, m/s² (1σ per step)."""
    accel_bias_walk_m_s3: float = 0.002
    """Random walk of the accelerometer bias, m/s³."""
    gps_position_sigma_m: tuple[float, float, float] = (1.0, 1.0, 2.0)
    """GPS white position error per NED axis, 1σ, m."""
    gps_wander_sigma_m: tuple[float, float, float] = (1.5, 1.5, 0.5)
    """GPS slowly wandering (Gauss-Markov) position error per NED axis, stationary 1σ, m."""
    gps_wander_tau_s: float = 60.0
    """Correlation time of the wandering error, s."""
    gps_velocity_sigma_m_s: float = 0.15
    """GPS velocity error per axis, 1σ, m/s."""
    altimeter_sigma_m: float = 0.03
    """Altimeter range error, 1σ, m."""
    gate_nis: float = 25.0
    """Innovations whose normalised square exceeds this are refused (5σ for one axis)."""
    gps_stale_s: float = 1.5
    """No GPS fix for this long: unhealthy."""
    imu_stale_s: float = 0.2
    """No IMU sample for this long: unhealthy (the filter then coasts on velocity)."""
    attitude_stale_s: float = 0.5
    """No attitude for this long: unhealthy."""
    history_s: float = 1.0
    """How far back the filter remembers states for delayed GPS fixes, s."""

    def validate(self) -> None:
        for name in ("accel_noise_m_s2", "accel_bias_walk_m_s3", "gps_velocity_sigma_m_s", "altimeter_sigma_m",
                     "gate_nis", "gps_wander_tau_s", "gps_stale_s", "imu_stale_s", "attitude_stale_s", "history_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"GpsImuConfig.{name} must be finite and > 0, got {v!r}")
        if len(self.gps_position_sigma_m) != 3 or not all(s > 0 for s in self.gps_position_sigma_m):
            raise ValueError(f"GpsImuConfig.gps_position_sigma_m must be three values > 0, "
                             f"got {self.gps_position_sigma_m!r}")
        if len(self.gps_wander_sigma_m) != 3 or not all(s >= 0 for s in self.gps_wander_sigma_m):
            raise ValueError(f"GpsImuConfig.gps_wander_sigma_m must be three values >= 0, "
                             f"got {self.gps_wander_sigma_m!r}")


@dataclass
class GpsImuStats:
    """What the filter did with its inputs."""

    imu: int = 0
    gps_used: int = 0
    gps_refused: int = 0
    """Fixes refused by the innovation gate (jumps) or for having no 3-D fix."""
    altimeter_used: int = 0
    altimeter_refused: int = 0
    out_of_order: int = 0
    """Samples older than the filter's time, dropped (IMU) or applied late (GPS within history)."""
    last_refusal: str = ""


@dataclass
class _Snapshot:
    stamp_ns: int
    x: FloatArray


@dataclass
class GpsImuEstimator:
    """GPS/IMU/altimeter Kalman filter; feed messages in any order of arrival, read :meth:`estimate`."""

    config: GpsImuConfig = field(default_factory=GpsImuConfig)
    stats: GpsImuStats = field(default_factory=GpsImuStats)

    def __post_init__(self) -> None:
        self.config.validate()
        self.x = np.zeros(N)
        self.P = np.diag([1e4] * 3 + [1e2] * 3 + [0.1] * 3 + [s * s + 1e-6 for s in self.config.gps_wander_sigma_m])
        self.stamp_ns: int | None = None
        self.initialised = False
        self.attitude: VehicleAttitude | None = None
        self.gyro_frd_rad_s: tuple[float, float, float] | None = None
        self.last_imu_ns: int | None = None
        self.last_gps_ns: int | None = None
        self._history: collections.deque[_Snapshot] = collections.deque()

    # -- inputs

    def update_attitude(self, msg: VehicleAttitude) -> None:
        if all(math.isfinite(v) for v in msg.attitude_rpy_rad):
            self.attitude = msg

    def update_imu(self, msg: ImuSample) -> bool:
        """Propagate to the sample's stamp with its specific force; False if it was unusable."""
        f = np.asarray(msg.accel_frd_m_s2, dtype=float)
        if not np.all(np.isfinite(f)) or self.attitude is None:
            return False
        if self.stamp_ns is not None and msg.stamp_ns <= self.stamp_ns:
            self.stats.out_of_order += 1
            return False
        self.stats.imu += 1
        if all(math.isfinite(g) for g in msg.gyro_frd_rad_s):
            self.gyro_frd_rad_s = msg.gyro_frd_rad_s
        self.last_imu_ns = msg.stamp_ns
        if self.stamp_ns is None or not self.initialised:
            self.stamp_ns = msg.stamp_ns
            return True
        roll, pitch, yaw = self.attitude.attitude_rpy_rad
        a_ned = R_world_body(roll, pitch, yaw) @ f + np.array([0.0, 0.0, GRAVITY_M_S2])
        self._propagate((msg.stamp_ns - self.stamp_ns) * 1e-9, a_ned)
        self.stamp_ns = msg.stamp_ns
        self._remember()
        return True

    def update_gps(self, msg: GpsFix) -> bool:
        """Correct with a fix (at its ``valid_at_ns``); False if refused."""
        if msg.fix_type < 3 or not all(math.isfinite(v) for v in (msg.lat_deg, msg.lon_deg, msg.alt_m)):
            return self._refuse_gps(f"no 3-D fix (fix_type {msg.fix_type})")
        c = self.config
        p = np.array(geodetic_to_ned(msg.lat_deg, msg.lon_deg, msg.alt_m, c.home_lat_deg, c.home_lon_deg,
                                     c.home_alt_m))
        v = np.asarray(msg.vel_ned_m_s, dtype=float)
        if not self.initialised:
            self.x[:] = 0.0
            self.x[0:3] = p
            self.x[3:6] = np.where(np.isfinite(v), v, 0.0)
            self.P = np.diag([a * a + b * b for a, b in zip(c.gps_position_sigma_m, c.gps_wander_sigma_m, strict=True)]
                             + [c.gps_velocity_sigma_m_s ** 2] * 3 + [0.05 ** 2] * 3
                             + [s * s + 1e-6 for s in c.gps_wander_sigma_m])
            self.P[0:3, 9:12] = self.P[9:12, 0:3] = -np.diag([s * s for s in c.gps_wander_sigma_m])
            self.initialised = True
            self.stamp_ns = max(self.stamp_ns or 0, msg.valid_at_ns)
            self.last_gps_ns = msg.stamp_ns
            self.stats.gps_used += 1
            self._history.clear()
            self._remember()
            return True
        past = self._state_at(msg.valid_at_ns)
        rows = [0, 1, 2]
        z = list(p)
        r = [s * s for s in c.gps_position_sigma_m]
        if np.all(np.isfinite(v)):
            rows += [3, 4, 5]
            z += list(v)
            r += [c.gps_velocity_sigma_m_s ** 2] * 3
        H = np.zeros((len(rows), N))
        H[np.arange(len(rows)), rows] = 1.0
        H[0:3, 9:12] = np.eye(3)  # the fix is the position plus the receiver's wandering error
        innovation = np.asarray(z) - H @ past
        if not self._correct(H, innovation, np.diag(r), "GPS"):
            self.stats.gps_refused += 1
            return False
        self.last_gps_ns = msg.stamp_ns
        self.stats.gps_used += 1
        return True

    def update_altimeter(self, msg: AltimeterSample) -> bool:
        """Correct the altitude with a tilt-corrected range; False if out of range or refused."""
        if not self.initialised or self.attitude is None or not math.isfinite(msg.distance_m):
            return False
        if not (msg.min_distance_m < msg.distance_m < msg.max_distance_m):
            return False
        roll, pitch, _ = self.attitude.attitude_rpy_rad
        height_m = msg.distance_m * math.cos(roll) * math.cos(pitch)
        H = np.zeros((1, N))
        H[0, 2] = 1.0
        innovation = np.array([-height_m - self.x[2]])
        if self._correct(H, innovation, np.array([[self.config.altimeter_sigma_m ** 2]]), "altimeter"):
            self.stats.altimeter_used += 1
            return True
        self.stats.altimeter_refused += 1
        return False

    # -- output

    def healthy(self, now_ns: int) -> bool:
        c = self.config

        def fresh(t: int | None, limit_s: float) -> bool:
            return t is not None and (now_ns - t) * 1e-9 <= limit_s

        return (self.initialised and fresh(self.last_gps_ns, c.gps_stale_s) and fresh(self.last_imu_ns, c.imu_stale_s)
                and self.attitude is not None and fresh(self.attitude.stamp_ns, c.attitude_stale_s))

    def estimate(self, now_ns: int | None = None) -> StateEstimate | None:
        """The current estimate (None before the first GPS fix and attitude)."""
        if not self.initialised or self.attitude is None or self.stamp_ns is None:
            return None
        now = self.stamp_ns if now_ns is None else now_ns
        t3 = lambda a: (float(a[0]), float(a[1]), float(a[2]))  # noqa: E731
        rates = self.gyro_frd_rad_s if self.gyro_frd_rad_s is not None else self.attitude.rates_frd_rad_s
        std = np.sqrt(np.maximum(np.diag(self.P)[0:3], 0.0))
        nan = math.nan
        return StateEstimate(self.stamp_ns, t3(self.x[0:3]), t3(self.x[3:6]), self.attitude.attitude_rpy_rad,
                             t3(rates), (nan, nan, nan), t3(std), self.healthy(now), "gps_imu")

    # -- filter internals

    def _propagate(self, dt_s: float, a_ned: FloatArray) -> None:
        if dt_s <= 0 or dt_s > 1.0:
            return
        c = self.config
        phi = math.exp(-dt_s / c.gps_wander_tau_s)
        F = np.eye(N)
        F[0:3, 3:6] = np.eye(3) * dt_s
        F[0:3, 6:9] = -0.5 * dt_s * dt_s * np.eye(3)
        F[3:6, 6:9] = -dt_s * np.eye(3)
        F[9:12, 9:12] = phi * np.eye(3)
        acc = a_ned - self.x[6:9]
        self.x[0:3] += self.x[3:6] * dt_s + 0.5 * acc * dt_s * dt_s
        self.x[3:6] += acc * dt_s
        self.x[9:12] *= phi
        q_v = (c.accel_noise_m_s2 ** 2) * dt_s
        q_b = (c.accel_bias_walk_m_s3 ** 2) * dt_s
        q_g = [(1.0 - phi * phi) * s * s for s in c.gps_wander_sigma_m]
        Q = np.diag([0.25 * q_v * dt_s * dt_s] * 3 + [q_v] * 3 + [q_b] * 3 + q_g)
        self.P = F @ self.P @ F.T + Q

    def _correct(self, H: FloatArray, innovation: FloatArray, R: FloatArray, what: str) -> bool:
        S = H @ self.P @ H.T + R
        try:
            S_inv = np.linalg.inv(S)
        except np.linalg.LinAlgError:
            return False
        nis = float(innovation @ S_inv @ innovation)
        if not math.isfinite(nis) or nis > self.config.gate_nis * len(innovation):
            self.stats.last_refusal = f"{what} innovation {np.round(innovation, 2).tolist()} (NIS {nis:.0f}) refused"
            return False
        K = self.P @ H.T @ S_inv
        dx = K @ innovation
        self.x += dx
        for snap in self._history:  # remembered states get the same correction (for later delayed fixes)
            snap.x += dx
        I_KH = np.eye(N) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T  # Joseph form: stays symmetric positive definite
        return True

    def _refuse_gps(self, why: str) -> bool:
        self.stats.gps_refused += 1
        self.stats.last_refusal = f"GPS {why}"
        return False

    def _remember(self) -> None:
        assert self.stamp_ns is not None
        self._history.append(_Snapshot(self.stamp_ns, self.x.copy()))
        horizon_ns = round(self.config.history_s * 1e9)
        while self._history and self._history[0].stamp_ns < self.stamp_ns - horizon_ns:
            self._history.popleft()

    def _state_at(self, stamp_ns: int) -> FloatArray:
        """The state remembered nearest before ``stamp_ns`` (the oldest remembered if none is that old)."""
        if not self._history:
            return self.x
        if stamp_ns < self._history[0].stamp_ns:
            self.stats.out_of_order += 1
            return self._history[0].x
        best = self._history[0].x
        for snap in self._history:
            if snap.stamp_ns > stamp_ns:
                break
            best = snap.x
        return best
