"""Outdoor state estimate from GPS, IMU, magnetometer and the ultrasonic altimeter: one error-state EKF.

* **The filter** (15 error states: position, velocity, attitude as a small world-frame rotation,
  gyro bias, accelerometer bias). The nominal attitude is a rotation matrix propagated on the
  bias-corrected gyro (Rodrigues; re-orthonormalised every 500 steps); the nominal position and
  velocity follow the bias-corrected specific force rotated into NED plus gravity. The covariance is
  propagated first order per IMU sample (white acceleration ``accel_noise_m_s2_sqrt_hz``, gyro noise
  ``gyro_noise_rad_s_sqrt_hz``, bias random walks ``gyro_bias_walk_rad_s_sqrt_s`` and
  ``accel_bias_walk_m_s2_sqrt_s``). Every correction is injected into the nominal state (the attitude
  by left multiplication) and the error reset; Joseph form. What observes what: GPS position and
  velocity observe p and v and, while the hull accelerates, the tilt and yaw (the rotated specific
  force); the magnetometer every rotation but the one about the field's own direction (so, beside
  the tilt, the yaw); the altimeter the height. At rest the accelerometer biases become observable
  through the velocity and height fixes.
* **Before the first fix**: the gyro bias is averaged while the vehicle sits still
  (``bias_calibration_s``); the attitude is the gyro integrated as Euler rates with roll and pitch
  levelled on the accelerometer (time constant ``tilt_time_constant_s``, only when |f| is within
  ``gravity_tolerance`` of g). The filter starts at the first 3-D fix from that attitude
  (``initial_tilt_std_rad``; yaw σ ``mag_heading_std_rad`` with a magnetometer heading, else
  ``unknown_yaw_std_rad``).
* **Magnetometer** (:meth:`GpsImuEstimator.update_magnetometer`): a reading less the calibrated
  hard-iron offset (``mag_hard_iron_frd_gauss``). The first good one sets the yaw (its levelled heading
  plus ``declination_deg``), before or after the filter started; in the filter the whole 3-axis field is
  the measurement, against the Earth's field at home (``declination_deg``, ``mag_inclination_deg``,
  ``mag_strength_gauss``; σ ``mag_field_std_gauss`` per axis). Readings whose strength is off by more
  than ``mag_strength_tolerance`` (a steel beam, a motor at full current), or whose innovation fails
  ``mag_gate_nis`` after the first 10 s, are refused and counted. Without a magnetometer
  (``use_magnetometer`` False, or no readings) the yaw is observed only while the hull accelerates.
* **GPS**: position with ``eph``/``epv`` as σ, moved from the fix's ``valid_at_ns`` to the filter time
  with the estimated velocity (receiver latency), gated (``gate_nis``: a jump is refused and counted,
  not followed); then velocity (``gps_velocity_std_m_s``).
* **Altimeter**: in range, down = −range · cos roll · cos pitch over flat ground at home height
  (``altimeter_std_m``); a reading below its minimum range ("too close", :class:`~blimp.wire.AltimeterSample`)
  says the hull is on or just above the ground: down = −min/2 with σ min/2 (``ground_constraints``).
* **Home** (the NED origin, :attr:`GpsImuConfig.home`): pinned in the config (``[lat, lon, alt]``), or the
  first good 3-D fix (``"first_fix"``), or the vehicle's HOME_POSITION given to :meth:`GpsImuEstimator.set_home`
  by the station (``"vehicle"``; when none has come ``home_wait_s`` after the first good fix, that fix's
  position instead). Fixes are refused until there is a home; a new home restarts the filter at the next
  fix (the attitude and the gyro bias stay). Geodetic → NED is :mod:`blimp.geodesy` (WGS-84; heights MSL).
* **Health**: initialised by the first 3-D fix; unhealthy when no 3-D fix for ``gps_timeout_s``,
  when the IMU is silent for ``imu_timeout_s``, or when a position σ exceeds ``max_position_std_m``.

Pure: every time comes from the sample stamps. Wind is not estimated here (NaN; the station's wind
observer fills it in). Its errors against the emulator's truth are reported per campaign flight
(docs/campaigns.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from blimp.config import require
from blimp.frames import R_world_body, euler_from_R_world_body, wrap_pi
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
    mag_inclination_deg: float = 63.5
    """Dip of the Earth's field below the horizontal at home, degrees (PX4 SITL's home, Zurich: 63.5)."""
    mag_field_std_gauss: float = 0.01
    """σ of each axis of a reading in the filter (noise and residual calibration), gauss."""
    mag_heading_std_rad: float = 0.05
    """σ of the yaw the first magnetometer heading sets, rad (about 3°: noise, residual calibration, tilt)."""
    gyro_noise_rad_s_sqrt_hz: float = 0.0003
    """Attitude process noise: the gyro's white noise density, rad/s/√Hz."""
    gyro_bias_walk_rad_s_sqrt_s: float = 1e-4
    """Process noise of each gyro bias, rad/s/√s."""
    accel_bias_walk_m_s2_sqrt_s: float = 0.006
    """Process noise of the accelerometer biases, m/s²/√s."""
    initial_tilt_std_rad: float = 0.05
    """σ of roll and pitch when the filter starts (levelled on the accelerometer at rest), rad."""
    unknown_yaw_std_rad: float = 0.2
    """σ of the yaw when the filter starts without a magnetometer heading, rad (the GPS velocity then
    observes it only while the hull accelerates)."""
    initial_gyro_bias_std_rad_s: float = 0.003
    """σ of each gyro bias after the calibration at rest, rad/s."""
    initial_accel_bias_std_m_s2: float = 0.1
    """σ of each accelerometer bias when the filter starts, m/s²."""
    tilt_reset_deg: float = 20.0
    """At rest (|f| within ``gravity_tolerance`` of g, |ω| < 0.1 rad/s) a gravity direction this far from the
    estimated attitude's for ``reset_after_s`` means the attitude is lost (a jolt the gyro did not follow: a hard
    landing, a saturated gyro): re-levelled on the accelerometer, yaw from the next magnetometer reading,
    position, velocity and the biases reopened (the wrong attitude corrupted them), counted
    (``resets``), degrees."""
    reset_after_s: float = 1.0
    """How long a disagreement must last before a reset (tilt, magnetometer), s."""
    gps_reset_s: float = 5.0
    """GPS fixes refused by the gate for this long: the filter restarts its position and velocity at the fix
    (the estimate, not the GPS, was wrong), counted (``resets``), s."""
    mag_gate_nis: float = 16.0
    """A field innovation beyond this normalised square per axis (4σ) is refused (in the first 10 s of
    readings, while the filter converges, it is always taken)."""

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
                     "gyro_bias_walk_rad_s_sqrt_s", "mag_gate_nis", "mag_field_std_gauss",
                     "accel_bias_walk_m_s2_sqrt_s", "initial_tilt_std_rad", "unknown_yaw_std_rad",
                     "initial_gyro_bias_std_rad_s", "initial_accel_bias_std_m_s2", "tilt_reset_deg", "reset_after_s",
                     "gps_reset_s"):
            v = getattr(self, name)
            require(math.isfinite(v) and v > 0, f"{name} must be finite and > 0, got {v}")
        require(math.isfinite(self.mag_inclination_deg) and -90 <= self.mag_inclination_deg <= 90,
                f"mag_inclination_deg must be in [-90, 90], got {self.mag_inclination_deg}")
        require(math.isfinite(self.declination_deg) and -180 <= self.declination_deg <= 180,
                f"declination_deg must be in [-180, 180], got {self.declination_deg}")
        require(len(self.mag_hard_iron_frd_gauss) == 3 and all(math.isfinite(v) for v in self.mag_hard_iron_frd_gauss),
                f"mag_hard_iron_frd_gauss must be 3 finite values, got {self.mag_hard_iron_frd_gauss}")


N_ERR = 15
"""Error-state size: δp, δv, δθ (world-frame attitude error), δb_gyro, δb_accel."""
_P, _V, _TH, _BG, _BA = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
_I3 = np.eye(3)
_GRAVITY = np.array([0.0, 0.0, G_M_S2])


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _rotation(theta: np.ndarray) -> np.ndarray:
    """exp([θ]×): the rotation by the vector θ (Rodrigues)."""
    angle = math.sqrt(float(theta @ theta))
    K = _skew(theta)
    if angle < 1e-9:
        return _I3 + K
    return _I3 + (math.sin(angle) / angle) * K + ((1.0 - math.cos(angle)) / (angle * angle)) * (K @ K)


class GpsImuEstimator:
    """See the module docstring. Feed samples in stamp order per sensor; query :meth:`estimate_at`."""

    source = "gps_imu"

    def __init__(self, config: GpsImuConfig | None = None) -> None:
        self.config = config or GpsImuConfig()
        self.config.validate()
        self.rpy = np.zeros(3)
        """Roll, pitch, yaw (rad): the output; before the filter starts, the attitude-only integration."""
        self.gyro_bias = np.zeros(3)
        self.accel_bias = np.zeros(3)
        self.rates = np.zeros(3)
        self._bias_sum = np.zeros(3)
        self._bias_n = 0
        self._bias_t0: int | None = None
        self._calibrated = self.config.bias_calibration_s == 0
        self._imu_ns: int | None = None
        self._f_body = np.array([0.0, 0.0, -G_M_S2])
        """The last specific force less the accelerometer bias, body FRD, m/s²."""
        self.R = np.eye(3)
        """Nominal attitude, body FRD → world NED (once the filter runs)."""
        self.x: np.ndarray | None = None
        """Nominal position and velocity [p, v] NED (None before the first fix)."""
        self.P = np.zeros((N_ERR, N_ERR))
        self.t_ns: int | None = None
        self._fix_ns: int | None = None
        self._yaw_set = False
        """The magnetometer has set the yaw (before the filter starts: the first good reading)."""
        self.rejected = 0
        self.gps_refused = 0
        self.last_refusal = ""
        self._mag_first_ns: int | None = None
        self.mag_used = 0
        self.mag_refused = 0
        self.resets: list[str] = []
        """Why the filter reset part of its state ("tilt", "yaw", "gps"), in order."""
        self._tilt_bad_since: int | None = None
        self._gyro_bias_at_rest = np.zeros(3)
        self._mag_bad_since: int | None = None
        self._gps_good_ns: int | None = None
        self.ground_constraints = 0
        """Altimeter readings closer than its minimum range taken as "on (or just above) the ground"."""
        self.home: tuple[float, float, float] | None = None
        """The NED origin (lat_deg, lon_deg, alt_m MSL); None: none yet (fixes are refused)."""
        self.home_source = ""
        """"config", "vehicle" or "first_fix" ("" before there is a home)."""
        self.home_changes = 0
        self._first_good_fix_ns: int | None = None
        self._steps_since_orthonormal = 0
        c = self.config
        dec, inc = math.radians(c.declination_deg), math.radians(c.mag_inclination_deg)
        self._field_ned = c.mag_strength_gauss * np.array([math.cos(inc) * math.cos(dec),
                                                           math.cos(inc) * math.sin(dec), math.sin(inc)])
        """The Earth's field at home, NED, gauss (declination, inclination, strength)."""
        if not isinstance(self.config.home, str):
            self.set_home(*self.config.home, source="config")

    @property
    def initialised(self) -> bool:
        return self.x is not None

    # -- IMU: attitude before the filter starts, the filter's prediction after -------------------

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
                self._gyro_bias_at_rest = self.gyro_bias.copy()
                self._calibrated = True
        dt = 0.0 if self._imu_ns is None else (s.stamp_ns - self._imu_ns) * 1e-9
        self._imu_ns = s.stamp_ns
        w = gyro - self.gyro_bias
        self.rates = w
        self._f_body = f - self.accel_bias
        if self.x is None:  # no filter yet: integrate the gyro, level on the accelerometer
            if 0.0 < dt < 1.0:
                roll, pitch, _ = self.rpy
                cr, sr, cp, tp = math.cos(roll), math.sin(roll), math.cos(pitch), math.tan(pitch)
                rpy_dot = np.array([w[0] + (sr * w[1] + cr * w[2]) * tp, cr * w[1] - sr * w[2],
                                    (sr * w[1] + cr * w[2]) / max(cp, 1e-3)])
                self.rpy = self.rpy + rpy_dot * dt
                self._level_from(f, min(1.0, dt / c.tilt_time_constant_s))
                self.rpy[2] = wrap_pi(float(self.rpy[2]))
            return True
        if 0.0 < dt < 1.0:
            self.R = self.R @ _rotation(w * dt)
            self._steps_since_orthonormal += 1
            if self._steps_since_orthonormal >= 500:
                u, _, vt = np.linalg.svd(self.R)
                self.R = u @ vt
                self._steps_since_orthonormal = 0
            self._sync_rpy()
        if self.t_ns is not None and s.stamp_ns > self.t_ns:
            self._predict(s.stamp_ns)
        self._check_tilt(s.stamp_ns, f - self.accel_bias, w)
        return True

    def _check_tilt(self, stamp_ns: int, f: np.ndarray, w: np.ndarray) -> None:
        """Re-level when the accelerometer at rest has disagreed with the attitude for ``reset_after_s``."""
        c = self.config
        norm = float(np.linalg.norm(f))
        if abs(norm - G_M_S2) > c.gravity_tolerance * G_M_S2 or float(np.linalg.norm(w)) >= 0.1:
            self._tilt_bad_since = None
            return
        down_body = self.R[2, :]  # the world's down in body axes; at rest f = -g · down_body
        cos_angle = float(-f @ down_body) / norm
        if cos_angle >= math.cos(math.radians(c.tilt_reset_deg)):
            self._tilt_bad_since = None
            return
        if self._tilt_bad_since is None:
            self._tilt_bad_since = stamp_ns
            return
        if (stamp_ns - self._tilt_bad_since) * 1e-9 < c.reset_after_s:
            return
        self._tilt_bad_since = None
        f = f + self.accel_bias  # the biases learnt while the attitude was wrong are wrong too: start them again
        self.accel_bias[:] = 0.0  # (the gyro's from its calibration at rest)
        self.gyro_bias = self._gyro_bias_at_rest.copy()
        self.rpy[0] = math.atan2(-f[1], -f[2])
        self.rpy[1] = math.atan2(f[0], math.hypot(f[1], f[2]))
        self.R = R_world_body(*self.rpy)
        self._reopen(attitude=True, yaw=True, velocity=True, position=True, biases=True)
        self._yaw_set = False  # the next good magnetometer reading sets the yaw
        self.resets.append("tilt")
        self.last_refusal = f"attitude lost ({math.degrees(math.acos(max(-1.0, cos_angle))):.0f}° from the " \
                            "accelerometer at rest): re-levelled"

    def _reopen(self, attitude: bool = False, yaw: bool = False, velocity: bool = False, position: bool = False,
                biases: bool = False) -> None:
        """Forget what the filter knew of these states: their rows and columns zeroed, their prior σ restored."""
        c = self.config
        ba, bg = c.initial_accel_bias_std_m_s2, c.initial_gyro_bias_std_rad_s
        for i, std, on in ((6, c.initial_tilt_std_rad, attitude), (7, c.initial_tilt_std_rad, attitude),
                           (8, c.unknown_yaw_std_rad, yaw), (3, 1.0, velocity), (4, 1.0, velocity), (5, 1.0, velocity),
                           (0, 10.0, position), (1, 10.0, position), (2, 10.0, position),
                           (9, bg, biases), (10, bg, biases), (11, bg, biases),
                           (12, ba, biases), (13, ba, biases), (14, ba, biases)):
            if on:
                self.P[i, :] = 0.0
                self.P[:, i] = 0.0
                self.P[i, i] = std**2

    def _level_from(self, f: np.ndarray, gain: float) -> None:
        norm = float(np.linalg.norm(f))
        if abs(norm - G_M_S2) > self.config.gravity_tolerance * G_M_S2:
            return
        roll_acc = math.atan2(-f[1], -f[2])
        pitch_acc = math.atan2(f[0], math.hypot(f[1], f[2]))
        self.rpy[0] += gain * wrap_pi(roll_acc - float(self.rpy[0]))
        self.rpy[1] += gain * wrap_pi(pitch_acc - float(self.rpy[1]))

    def _sync_rpy(self) -> None:
        roll, pitch, yaw = euler_from_R_world_body(self.R)
        self.rpy[0], self.rpy[1], self.rpy[2] = roll, pitch, yaw

    # -- the error-state Kalman filter ----------------------------------------------------------

    def _start(self, p: np.ndarray, v: np.ndarray, fix: GpsFix, t_ns: int, keep_attitude: bool = False) -> None:
        """Start the filter at a fix: the attitude from the integration so far (``keep_attitude``: the filter's,
        with its covariance), the biases as calibrated."""
        c = self.config
        self.x = np.concatenate([p, v])
        if keep_attitude:
            self.P[0:6, :] = 0.0
            self.P[:, 0:6] = 0.0
            self.P[0:6, 0:6] = np.diag([fix.eph_m**2, fix.eph_m**2, fix.epv_m**2, 1.0, 1.0, 1.0])
        else:
            self.R = R_world_body(*self.rpy)
            yaw_std = c.mag_heading_std_rad if self._yaw_set else c.unknown_yaw_std_rad
            self.P = np.diag([fix.eph_m**2, fix.eph_m**2, fix.epv_m**2, 1.0, 1.0, 1.0,
                              c.initial_tilt_std_rad**2, c.initial_tilt_std_rad**2, yaw_std**2,
                              *([c.initial_gyro_bias_std_rad_s**2] * 3), *([c.initial_accel_bias_std_m_s2**2] * 3)])
        self.t_ns = t_ns
        self._fix_ns = fix.stamp_ns

    def _predict(self, t_ns: int) -> None:
        """Nominal position/velocity on the rotated specific force; P ← F P Fᵀ + Q (first order in dt)."""
        assert self.x is not None and self.t_ns is not None
        dt = (t_ns - self.t_ns) * 1e-9
        if dt <= 0:
            return
        c = self.config
        R = self.R
        a = R @ self._f_body + _GRAVITY
        x = self.x
        x[0:3] += x[3:6] * dt + 0.5 * a * dt * dt
        x[3:6] += a * dt
        F = np.eye(N_ERR)
        F[_P, _V] = _I3 * dt
        F[_V, _TH] = -_skew(R @ self._f_body) * dt
        F[_V, _BA] = -R * dt
        F[_TH, _BG] = -R * dt
        P = F @ self.P @ F.T
        qa = c.accel_noise_m_s2_sqrt_hz**2
        idx = np.arange(3)
        P[idx, idx] += qa * dt**3 / 3
        P[idx, idx + 3] += qa * dt**2 / 2
        P[idx + 3, idx] += qa * dt**2 / 2
        P[idx + 3, idx + 3] += qa * dt
        P[idx + 6, idx + 6] += c.gyro_noise_rad_s_sqrt_hz**2 * dt
        P[idx + 9, idx + 9] += c.gyro_bias_walk_rad_s_sqrt_s**2 * dt
        P[idx + 12, idx + 12] += c.accel_bias_walk_m_s2_sqrt_s**2 * dt
        self.P = P
        self.t_ns = t_ns

    def _correct(self, H: np.ndarray, innovation: np.ndarray, R_meas: np.ndarray, gate_nis: float = math.inf) -> bool:
        """Correct with a measurement whose ``innovation`` (measured − predicted) has Jacobian ``H``; inject the
        error into the nominal state. Refused (False, ``last_refusal`` set) when its NIS exceeds the gate."""
        assert self.x is not None
        PHt = self.P @ H.T
        S = H @ PHt + R_meas
        S_inv = np.linalg.inv(S)
        nis = float(innovation @ S_inv @ innovation)
        if not nis <= gate_nis * len(innovation):
            self.last_refusal = f"innovation {np.round(innovation, 2).tolist()} (NIS {nis:.0f}) refused"
            return False
        K = PHt @ S_inv
        dx = K @ innovation
        I_KH = np.eye(N_ERR) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ R_meas @ K.T
        self.x[0:6] += dx[0:6]
        self.R = _rotation(dx[_TH]) @ self.R
        self.gyro_bias += dx[_BG]
        self.accel_bias += dx[_BA]
        self._sync_rpy()
        return True

    def set_home(self, lat_deg: float, lon_deg: float, alt_m: float, source: str) -> bool:
        """Anchor the NED frame at this point (alt above MSL). A home that moves the origin by more than
        :data:`HOME_SAME_M` restarts the filter at the next fix (the attitude and the gyro bias stay); True
        when it did."""
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg) and math.isfinite(alt_m)
                and -90 <= lat_deg <= 90 and -180 <= lon_deg <= 180):
            raise ValueError(f"home ({lat_deg}, {lon_deg}, {alt_m}) is not a point on the globe")
        if self.home is not None and math.hypot(*geodetic_to_ned(lat_deg, lon_deg, alt_m, *self.home)) <= HOME_SAME_M:
            return False
        if self.home is not None:
            self.home_changes += 1
        self.home, self.home_source = (float(lat_deg), float(lon_deg), float(alt_m)), source
        self.x, self.P, self.t_ns, self._fix_ns = None, np.zeros((N_ERR, N_ERR)), None, None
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
            self._start(p, np.where(np.isfinite(v), v, 0.0), fix, max(t, self._imu_ns or t))
            self._gps_good_ns = t
            return True
        if t > self.t_ns:
            self._predict(t)
        lag = max(0.0, (self.t_ns - fix.valid_at_ns) * 1e-9)
        H = np.zeros((3, N_ERR))
        H[:, _P] = _I3
        innovation = p + self.x[3:6] * lag - self.x[0:3]  # the fix moved from its instant to the filter's
        if not self._correct(H, innovation, np.diag([fix.eph_m**2, fix.eph_m**2, fix.epv_m**2]), c.gate_nis):
            self.gps_refused += 1
            self.last_refusal = "GPS " + self.last_refusal
            if self._gps_good_ns is not None and (t - self._gps_good_ns) * 1e-9 >= c.gps_reset_s:
                self._start(p, np.where(np.isfinite(v), v, 0.0), fix, self.t_ns, keep_attitude=True)
                self._gps_good_ns = t
                self.resets.append("gps")
                self.last_refusal += f"; {c.gps_reset_s:g} s of refused fixes: position and velocity reset to the fix"
                return True
            return False
        self._gps_good_ns = t
        if np.all(np.isfinite(v)):
            Hv = np.zeros((3, N_ERR))
            Hv[:, _V] = _I3
            self._correct(Hv, v - self.x[3:6], _I3 * c.gps_velocity_std_m_s**2, c.gate_nis)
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
        """Set the yaw (the first reading before the filter runs) or correct the filter with the heading;
        True when the reading was used."""
        c = self.config
        if not c.use_magnetometer or not self._calibrated:
            return False
        heading = self.magnetic_heading(s.field_frd_gauss)
        if heading is None:
            self.mag_refused += 1
            return False
        if self._mag_first_ns is None:
            self._mag_first_ns = s.stamp_ns
        if not self._yaw_set:  # the first reading sets the yaw, before or after the filter started
            self._yaw_set = True
            self.rpy[2] = heading
            if self.x is not None:
                self.R = R_world_body(*self.rpy)
                self.P[8, :] = 0.0
                self.P[:, 8] = 0.0
                self.P[8, 8] = c.mag_heading_std_rad**2
            self.mag_used += 1
            return True
        if self.x is None:  # before the filter: a first-order pull toward the magnetometer (the gyro between)
            self.rpy[2] = wrap_pi(float(self.rpy[2]) + 0.1 * wrap_pi(heading - float(self.rpy[2])))
            self.mag_used += 1
            return True
        if self.t_ns is not None and s.stamp_ns > self.t_ns:
            self._predict(s.stamp_ns)
        # in the filter, the whole field: m = Rᵀ B + noise, so ∂m/∂δθ = Rᵀ [B]× under R ← (I + [δθ]×) R (the
        # reading's dependence on roll and pitch is in the model, not hidden in a levelled heading)
        m = np.asarray(s.field_frd_gauss, dtype=float) - np.asarray(c.mag_hard_iron_frd_gauss)
        B = self._field_ned
        H = np.zeros((3, N_ERR))
        H[:, _TH] = self.R.T @ _skew(B)
        settled = (s.stamp_ns - self._mag_first_ns) * 1e-9 > 10.0
        if not self._correct(H, m - self.R.T @ B, _I3 * c.mag_field_std_gauss**2,
                             c.mag_gate_nis if settled else math.inf):
            self.mag_refused += 1
            self.last_refusal = "magnetometer " + self.last_refusal
            if self._mag_bad_since is None:
                self._mag_bad_since = s.stamp_ns
            elif (s.stamp_ns - self._mag_bad_since) * 1e-9 >= 3.0 * c.reset_after_s:
                # a field of the expected strength refused this long: the yaw is lost, not the reading wrong
                self._mag_bad_since = None
                self._yaw_set = False
                self.resets.append("yaw")
                self.last_refusal += f"; refused for {3.0 * c.reset_after_s:g} s: the yaw reset to the next reading"
            return False
        self._mag_bad_since = None
        self.mag_used += 1
        return True

    def update_altimeter(self, s: AltimeterSample) -> bool:
        """A range within the altimeter's span gives the height over flat ground at home; a reading closer than
        its minimum range (``distance_m < min_distance_m``: "too close", the vehicle on or just above the
        ground) gives a height in [0, min], taken as min/2 with σ min/2. No echo (NaN) or beyond the maximum:
        nothing."""
        if self.x is None or self.t_ns is None or not math.isfinite(s.distance_m):
            return False
        if s.distance_m > s.max_distance_m:
            return False
        if s.stamp_ns > self.t_ns:
            self._predict(s.stamp_ns)
        H = np.zeros((1, N_ERR))
        H[0, 2] = 1.0
        if s.distance_m < s.min_distance_m:
            half = 0.5 * s.min_distance_m
            self.ground_constraints += 1
            return self._correct(H, np.array([-half - self.x[2]]), np.array([[max(half, 0.02) ** 2]]))
        down = -s.distance_m * math.cos(self.rpy[0]) * math.cos(self.rpy[1])
        return self._correct(H, np.array([down - self.x[2]]), np.array([[self.config.altimeter_std_m**2]]))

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
