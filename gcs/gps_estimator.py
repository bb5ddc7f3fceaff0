"""Outdoor state estimate from GPS, IMU and the ultrasonic altimeter, pure and deliberately modest.

* **Attitude**: the gyro (minus a bias averaged while the vehicle sits still before the first fix is
  used, ``bias_calibration_s``) integrated as ZYX Euler rates; roll and pitch are pulled toward the
  accelerometer's gravity direction with time constant ``tilt_time_constant_s`` when the specific
  force is within ``gravity_tolerance`` of g (a complementary filter; a blimp accelerates gently).
  Yaw comes from the magnetometer (:meth:`GpsImuEstimator.update_magnetometer`): the first reading
  sets it, later ones correct it through a two-state Kalman filter of yaw and the gyro's z bias (the
  gyro propagates it in between). A reading is the field less the calibrated hard-iron offset
  (``mag_hard_iron_frd_gauss``), levelled with the estimated roll and pitch; its heading plus the
  declination (``declination_deg``) is true yaw. Readings whose strength is off the expected field by
  more than ``mag_strength_tolerance`` (a steel beam, a motor at full current) or whose heading
  innovation fails the gate are refused and counted. Without a magnetometer (``use_magnetometer``
  False, or no readings) the yaw is the gyro's alone, starting at 0, and drifts with the residual bias.
* **Position and velocity** (world NED): a linear Kalman filter, state ``[p, v]``, driven by the
  accelerometer rotated into NED plus gravity (white acceleration noise ``accel_noise_m_s2_sqrt_hz``),
  corrected by GPS position (``eph``/``epv`` as σ; the fix is moved from its ``valid_at_ns`` to the
  filter time with the estimated velocity: receiver latency), GPS velocity, and the altimeter
  (down = −range · cos roll · cos pitch over flat ground at home height).
* **Home** (the NED origin, :attr:`GpsImuConfig.home`): pinned in the config (``[lat, lon, alt]``), or the
  first good 3-D fix (``"first_fix"``), or the vehicle's HOME_POSITION given to :meth:`GpsImuEstimator.set_home`
  by the station (``"vehicle"``; when none has come ``home_wait_s`` after the first good fix, that fix's
  position instead). Fixes are refused until there is a home; a new home resets the position filter (the
  attitude and the gyro bias stay). Geodetic → NED is :mod:`blimp.geodesy` (WGS-84; heights MSL).
* **Health**: initialised by the first 3-D fix; unhealthy when no 3-D fix for ``gps_timeout_s``,
  when the IMU is silent for ``imu_timeout_s``, or when a position σ exceeds ``max_position_std_m``.

Pure: every time comes from the sample stamps. Wind is not estimated here (NaN; the station's wind
observer fills it in).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from blimp.config import require
from blimp.frames import R_world_body, wrap_pi
from blimp.geodesy import geodetic_to_ned
from blimp.wire import AltimeterSample, GpsFix, ImuSample, MagnetometerSample, StateEstimate

G_M_S2 = 9.80665
HOME_MODES = ("vehicle", "first_fix")
HOME_SAME_M = 0.01
"""A home within this of the current one is the same home (no reset), m."""
_NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class GpsImuConfig:
    """Home, noise levels and timeouts of :class:`GpsImuEstimator`."""

    home: str | tuple[float, float, float] = "vehicle"
    """The NED origin (the ground at home): "vehicle" (its HOME_POSITION, else the first good fix after
    ``home_wait_s``), "first_fix", or pinned ``(lat_deg, lon_deg, alt_m)``, alt above mean sea level."""
    home_wait_s: float = 5.0
    """With home "vehicle": wait this long after the first good fix for the vehicle's home, s."""
    accel_noise_m_s2_sqrt_hz: float = 0.3
    """Process noise: acceleration not explained by the accelerometer, m/s²/√Hz."""
    gps_velocity_std_m_s: float = 0.15
    """σ of the GPS velocity, m/s."""
    altimeter_std_m: float = 0.05
    """σ of the altimeter-derived height, m."""
    tilt_time_constant_s: float = 2.0
    """Roll/pitch pull toward the accelerometer's gravity direction, s."""
    gravity_tolerance: float = 0.1
    """Use the accelerometer for tilt only when |f| is within this fraction of g."""
    bias_calibration_s: float = 1.0
    """Average the gyro this long before the first fix is used (the vehicle must sit still), s."""
    gps_timeout_s: float = 1.5
    """Unhealthy after this long without a 3-D fix, s."""
    imu_timeout_s: float = 0.2
    """Unhealthy after this long without an IMU sample, s."""
    max_position_std_m: float = 5.0
    """Unhealthy when a position σ exceeds this, m."""
    gate_nis: float = 25.0
    """A GPS fix whose position innovation has a normalised square above this per axis (5σ) is a jump:
    refused and counted (``gps_refused``, ``last_refusal``), not followed."""
    use_magnetometer: bool = True
    """Take the yaw from the magnetometer (False: gyro only)."""
    declination_deg: float = 3.0
    """Magnetic declination at home, east positive, degrees (PX4 SITL's home, Zurich: 3.0)."""
    mag_hard_iron_frd_gauss: tuple[float, float, float] = (0.04, -0.03, 0.02)
    """The vehicle's own field as its compass calibration measured it, body FRD, gauss (subtracted)."""
    mag_strength_gauss: float = 0.48
    """Expected strength of the Earth's field at home, gauss."""
    mag_strength_tolerance: float = 0.25
    """A reading whose strength (after the hard-iron offset) is off ``mag_strength_gauss`` by more than
    this fraction is a magnetic disturbance: refused."""
    mag_heading_std_rad: float = 0.05
    """σ of the magnetometer's heading, rad (about 3°: noise, residual calibration and tilt error)."""
    gyro_noise_rad_s_sqrt_hz: float = 0.0003
    """Yaw process noise: the gyro's white noise density, rad/s/√Hz."""
    gyro_bias_walk_rad_s_sqrt_s: float = 1e-4
    """Process noise of the z gyro bias, rad/s/√s."""
    mag_gate_nis: float = 16.0
    """A heading innovation beyond this normalised square (4σ) is refused (after the first 10 s of readings,
    while the filter converges, it is always taken)."""

    def validate(self) -> None:
        for name in ("accel_noise_m_s2_sqrt_hz", "gps_velocity_std_m_s", "altimeter_std_m", "tilt_time_constant_s",
                     "gravity_tolerance", "gps_timeout_s", "imu_timeout_s", "max_position_std_m", "gate_nis"):
            v = getattr(self, name)
            require(math.isfinite(v) and v > 0, f"{name} must be finite and > 0, got {v}")
        require(math.isfinite(self.bias_calibration_s) and self.bias_calibration_s >= 0,
                f"bias_calibration_s must be >= 0, got {self.bias_calibration_s}")
        require(math.isfinite(self.home_wait_s) and self.home_wait_s >= 0,
                f"home_wait_s must be >= 0, got {self.home_wait_s}")
        if isinstance(self.home, str):
            require(self.home in HOME_MODES,
                    f"home must be one of {', '.join(HOME_MODES)} or [lat_deg, lon_deg, alt_m], got {self.home!r}")
        else:
            require(len(self.home) == 3, f"home must be [lat_deg, lon_deg, alt_m], got {self.home}")
            lat, lon, alt = self.home
            require(math.isfinite(lat) and -90 <= lat <= 90, f"home latitude must be in [-90, 90], got {lat}")
            require(math.isfinite(lon) and -180 <= lon <= 180, f"home longitude must be in [-180, 180], got {lon}")
            require(math.isfinite(alt), f"home altitude must be finite, got {alt}")
        for name in ("mag_strength_gauss", "mag_strength_tolerance", "mag_heading_std_rad", "gyro_noise_rad_s_sqrt_hz",
                     "gyro_bias_walk_rad_s_sqrt_s", "mag_gate_nis"):
            v = getattr(self, name)
            require(math.isfinite(v) and v > 0, f"{name} must be finite and > 0, got {v}")
        require(math.isfinite(self.declination_deg) and -180 <= self.declination_deg <= 180,
                f"declination_deg must be in [-180, 180], got {self.declination_deg}")
        require(len(self.mag_hard_iron_frd_gauss) == 3 and all(math.isfinite(v) for v in self.mag_hard_iron_frd_gauss),
                f"mag_hard_iron_frd_gauss must be 3 finite values, got {self.mag_hard_iron_frd_gauss}")


class GpsImuEstimator:
    """See the module docstring. Feed samples in stamp order per sensor; query :meth:`estimate_at`."""

    source = "gps_imu"

    def __init__(self, config: GpsImuConfig | None = None) -> None:
        self.config = config or GpsImuConfig()
        self.config.validate()
        self.rpy = np.zeros(3)
        self.gyro_bias = np.zeros(3)
        self.rates = np.zeros(3)
        self._bias_sum = np.zeros(3)
        self._bias_n = 0
        self._bias_t0: int | None = None
        self._calibrated = self.config.bias_calibration_s == 0
        self._imu_ns: int | None = None
        self._accel_ned = np.zeros(3)
        self.x: np.ndarray | None = None  # [p, v] NED
        self.P = np.zeros((6, 6))
        self.t_ns: int | None = None
        self._fix_ns: int | None = None
        self.rejected = 0
        self.gps_refused = 0
        self.last_refusal = ""
        self.yaw_P: np.ndarray | None = None
        """Covariance of [yaw, z gyro bias] once the magnetometer has set the yaw (None before)."""
        self._mag_first_ns: int | None = None
        self.mag_used = 0
        self.mag_refused = 0
        self.home: tuple[float, float, float] | None = None
        """The NED origin (lat_deg, lon_deg, alt_m MSL); None: none yet (fixes are refused)."""
        self.home_source = ""
        """"config", "vehicle" or "first_fix" ("" before there is a home)."""
        self.home_changes = 0
        self._first_good_fix_ns: int | None = None
        if not isinstance(self.config.home, str):
            self.set_home(*self.config.home, source="config")

    @property
    def initialised(self) -> bool:
        return self.x is not None

    # -- IMU --------------------------------------------------------------------------------------

    def update_imu(self, s: ImuSample) -> bool:
        gyro = np.asarray(s.gyro_frd_rad_s, dtype=float)
        f = np.asarray(s.accel_frd_m_s2, dtype=float)
        if not (np.all(np.isfinite(gyro)) and np.all(np.isfinite(f))) or (self._imu_ns is not None
                                                                           and s.stamp_ns <= self._imu_ns):
            self.rejected += 1
            return False
        c = self.config
        if not self._calibrated:
            if self._bias_t0 is None:
                self._bias_t0 = s.stamp_ns
                self._level_from(f, 1.0)
            self._bias_sum += gyro
            self._bias_n += 1
            if (s.stamp_ns - self._bias_t0) * 1e-9 >= c.bias_calibration_s:
                self.gyro_bias = self._bias_sum / self._bias_n
                self._calibrated = True
        dt = 0.0 if self._imu_ns is None else (s.stamp_ns - self._imu_ns) * 1e-9
        self._imu_ns = s.stamp_ns
        w = gyro - self.gyro_bias
        self.rates = w
        if 0.0 < dt < 1.0:
            roll, pitch, _ = self.rpy
            cr, sr, cp, tp = math.cos(roll), math.sin(roll), math.cos(pitch), math.tan(pitch)
            rpy_dot = np.array([w[0] + (sr * w[1] + cr * w[2]) * tp, cr * w[1] - sr * w[2],
                                (sr * w[1] + cr * w[2]) / max(cp, 1e-3)])
            self.rpy = self.rpy + rpy_dot * dt
            self._level_from(f, min(1.0, dt / c.tilt_time_constant_s))
            self.rpy[2] = wrap_pi(float(self.rpy[2]))
            if self.yaw_P is not None:  # the yaw's uncertainty grows with the gyro's noise and bias:
                # P ← F P Fᵀ + Q with F = [[1, a], [0, 1]], a = −dt·cos roll / cos pitch, written out (every sample)
                a = -dt * cr / max(cp, 1e-3)
                P = self.yaw_P
                p00, p01, p11 = float(P[0, 0]), float(P[0, 1]), float(P[1, 1])
                n00 = p00 + 2.0 * a * p01 + a * a * p11 + c.gyro_noise_rad_s_sqrt_hz**2 * dt
                n01 = p01 + a * p11
                P[0, 0], P[0, 1], P[1, 0], P[1, 1] = n00, n01, n01, p11 + c.gyro_bias_walk_rad_s_sqrt_s**2 * dt
        self._accel_ned = R_world_body(*self.rpy) @ f + np.array([0.0, 0.0, G_M_S2])
        if self.x is not None and self.t_ns is not None and s.stamp_ns > self.t_ns:
            self._predict(s.stamp_ns)
        return True

    def _level_from(self, f: np.ndarray, gain: float) -> None:
        norm = float(np.linalg.norm(f))
        if abs(norm - G_M_S2) > self.config.gravity_tolerance * G_M_S2:
            return
        roll_acc = math.atan2(-f[1], -f[2])
        pitch_acc = math.atan2(f[0], math.hypot(f[1], f[2]))
        self.rpy[0] += gain * wrap_pi(roll_acc - float(self.rpy[0]))
        self.rpy[1] += gain * wrap_pi(pitch_acc - float(self.rpy[1]))

    # -- the Kalman filter ------------------------------------------------------------------------

    def _predict(self, t_ns: int) -> None:
        assert self.x is not None and self.t_ns is not None
        dt = (t_ns - self.t_ns) * 1e-9
        if dt <= 0:
            return
        F = np.eye(6)
        F[0:3, 3:6] = np.eye(3) * dt
        a = self._accel_ned
        self.x = F @ self.x + np.concatenate([0.5 * a * dt * dt, a * dt])
        q = self.config.accel_noise_m_s2_sqrt_hz ** 2
        Q = np.zeros((6, 6))
        Q[0:3, 0:3] = np.eye(3) * q * dt**3 / 3
        Q[0:3, 3:6] = Q[3:6, 0:3] = np.eye(3) * q * dt**2 / 2
        Q[3:6, 3:6] = np.eye(3) * q * dt
        self.P = F @ self.P @ F.T + Q
        self.t_ns = t_ns

    def _correct(self, H: np.ndarray, z: np.ndarray, R: np.ndarray, gate_nis: float = math.inf) -> bool:
        assert self.x is not None
        S = H @ self.P @ H.T + R
        S_inv = np.linalg.inv(S)
        innovation = z - H @ self.x
        nis = float(innovation @ S_inv @ innovation)
        if not nis <= gate_nis * len(z):
            self.last_refusal = f"innovation {np.round(innovation, 2).tolist()} m (NIS {nis:.0f}) refused"
            return False
        K = self.P @ H.T @ S_inv
        self.x = self.x + K @ innovation
        I_KH = np.eye(6) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T
        return True

    def set_home(self, lat_deg: float, lon_deg: float, alt_m: float, source: str) -> bool:
        """Anchor the NED frame at this point (alt above MSL). A home that moves the origin by more than
        :data:`HOME_SAME_M` resets the position filter (the next fix starts it again); True when it did."""
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg) and math.isfinite(alt_m)
                and -90 <= lat_deg <= 90 and -180 <= lon_deg <= 180):
            raise ValueError(f"home ({lat_deg}, {lon_deg}, {alt_m}) is not a point on the globe")
        if self.home is not None and math.hypot(*geodetic_to_ned(lat_deg, lon_deg, alt_m, *self.home)) <= HOME_SAME_M:
            return False
        if self.home is not None:
            self.home_changes += 1
        self.home, self.home_source = (float(lat_deg), float(lon_deg), float(alt_m)), source
        self.x, self.P, self.t_ns, self._fix_ns = None, np.zeros((6, 6)), None, None
        return True

    def update_gps(self, fix: GpsFix) -> bool:
        c = self.config
        vals = (fix.lat_deg, fix.lon_deg, fix.alt_m, fix.eph_m, fix.epv_m)
        if fix.fix_type < 3 or not all(math.isfinite(v) for v in vals) or not self._calibrated:
            self.rejected += 1
            return False
        if self.home is None:
            good = fix.eph_m <= c.max_position_std_m and fix.epv_m <= c.max_position_std_m
            if good and self._first_good_fix_ns is None:
                self._first_good_fix_ns = fix.stamp_ns
            waited = self._first_good_fix_ns is not None and (fix.stamp_ns - self._first_good_fix_ns) * 1e-9 >= (
                0.0 if c.home == "first_fix" else c.home_wait_s)
            if not (good and waited):
                self.rejected += 1
                return False
            self.set_home(fix.lat_deg, fix.lon_deg, fix.alt_m, "first_fix")
        assert self.home is not None
        p = np.asarray(geodetic_to_ned(fix.lat_deg, fix.lon_deg, fix.alt_m, *self.home))
        v = np.asarray(fix.vel_ned_m_s, dtype=float)
        t = fix.stamp_ns
        if self.x is None or self.t_ns is None:
            self.x = np.concatenate([p, np.where(np.isfinite(v), v, 0.0)])
            self.P = np.diag([fix.eph_m**2, fix.eph_m**2, fix.epv_m**2, 1.0, 1.0, 1.0])
            self.t_ns = max(t, self._imu_ns or t)
            self._fix_ns = t
            return True
        if t > self.t_ns:
            self._predict(t)
        lag = max(0.0, (self.t_ns - fix.valid_at_ns) * 1e-9)
        H = np.zeros((3, 6))
        H[:, 0:3] = np.eye(3)
        z = p + self.x[3:6] * lag
        if not self._correct(H, z, np.diag([fix.eph_m**2, fix.eph_m**2, fix.epv_m**2]), c.gate_nis):
            self.gps_refused += 1
            self.last_refusal = "GPS " + self.last_refusal
            return False
        if np.all(np.isfinite(v)):
            Hv = np.zeros((3, 6))
            Hv[:, 3:6] = np.eye(3)
            self._correct(Hv, v, np.eye(3) * c.gps_velocity_std_m_s**2)
        self._fix_ns = t
        return True

    def magnetic_heading(self, field_frd_gauss: tuple[float, float, float]) -> float | None:
        """True yaw from one reading at the current roll and pitch (None: a disturbed or invalid reading)."""
        c = self.config
        m = np.asarray(field_frd_gauss, dtype=float) - np.asarray(c.mag_hard_iron_frd_gauss)
        strength = float(np.linalg.norm(m))
        if not (math.isfinite(strength) and abs(strength - c.mag_strength_gauss)
                <= c.mag_strength_tolerance * c.mag_strength_gauss):
            return None
        level = R_world_body(float(self.rpy[0]), float(self.rpy[1]), 0.0) @ m  # body → heading frame
        if math.hypot(level[0], level[1]) < 0.2 * strength:  # field nearly vertical: no heading in it
            return None
        return wrap_pi(math.radians(c.declination_deg) - math.atan2(float(level[1]), float(level[0])))

    def update_magnetometer(self, s: MagnetometerSample) -> bool:
        """Set (first reading) or correct the yaw and the z gyro bias; True when the reading was used."""
        c = self.config
        if not c.use_magnetometer or not self._calibrated:
            return False
        heading = self.magnetic_heading(s.field_frd_gauss)
        if heading is None:
            self.mag_refused += 1
            return False
        if self.yaw_P is None:
            self.rpy[2] = heading
            self.yaw_P = np.diag([c.mag_heading_std_rad**2, 0.003**2])
            self._mag_first_ns = s.stamp_ns
            self.mag_used += 1
            return True
        innovation = wrap_pi(heading - float(self.rpy[2]))
        S = float(self.yaw_P[0, 0]) + c.mag_heading_std_rad**2
        settled = self._mag_first_ns is not None and (s.stamp_ns - self._mag_first_ns) * 1e-9 > 10.0
        if settled and innovation * innovation / S > c.mag_gate_nis:
            self.mag_refused += 1
            return False
        K = self.yaw_P[:, 0] / S
        self.rpy[2] = wrap_pi(float(self.rpy[2]) + K[0] * innovation)
        self.gyro_bias[2] += K[1] * innovation
        self.yaw_P = self.yaw_P - np.outer(K, self.yaw_P[0, :])
        self.yaw_P = 0.5 * (self.yaw_P + self.yaw_P.T)
        self.mag_used += 1
        return True

    def update_altimeter(self, s: AltimeterSample) -> bool:
        if self.x is None or self.t_ns is None or not math.isfinite(s.distance_m):
            return False
        if not (s.min_distance_m <= s.distance_m <= s.max_distance_m):
            return False
        if s.stamp_ns > self.t_ns:
            self._predict(s.stamp_ns)
        down = -s.distance_m * math.cos(self.rpy[0]) * math.cos(self.rpy[1])
        H = np.zeros((1, 6))
        H[0, 2] = 1.0
        self._correct(H, np.array([down]), np.array([[self.config.altimeter_std_m**2]]))
        return True

    # -- output -----------------------------------------------------------------------------------

    def estimate_at(self, stamp_ns: int) -> StateEstimate | None:
        """The estimate extrapolated to ``stamp_ns`` (None before the first 3-D fix)."""
        if self.x is None or self.t_ns is None:
            return None
        dt = max(0.0, (stamp_ns - self.t_ns) * 1e-9)
        p = self.x[0:3] + self.x[3:6] * dt
        v = self.x[3:6]
        std = np.sqrt(np.maximum(np.diag(self.P)[0:3], 0.0) + (self.config.accel_noise_m_s2_sqrt_hz**2) * dt**3 / 3)
        c = self.config
        healthy = (self._fix_ns is not None and (stamp_ns - self._fix_ns) * 1e-9 <= c.gps_timeout_s
                   and self._imu_ns is not None and (stamp_ns - self._imu_ns) * 1e-9 <= c.imu_timeout_s
                   and float(std.max()) <= c.max_position_std_m)
        t3 = lambda a: (float(a[0]), float(a[1]), float(a[2]))  # noqa: E731
        return StateEstimate(stamp_ns, t3(p), t3(v), t3(self.rpy), t3(self.rates), _NAN3, t3(std), healthy,
                             self.source)
