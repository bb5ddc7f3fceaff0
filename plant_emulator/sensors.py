"""Seeded sensor models: VICON markers, IMU, GPS and ultrasonic altimeter.

Each sensor is a small pure class with ``sample(step_index, x, x_dot, specific_force_body_m_s2,
wind_ned_m_s) -> list[message]``; :class:`SensorSuite` runs the enabled ones and merges their
output by stamp. Inputs are chunks of consecutive physics steps: ``x[i]`` (the 12-state of
``blimp.model``) holds at time ``step_index[i] * physics_dt_s`` and ``x_dot[i]`` (12),
``specific_force_body_m_s2[i]`` (3, body FRD) and ``wind_ned_m_s[i]`` (3) are the matching values.

Rates. A sensor at ``rate_hz`` measures at the steps ``k`` with ``k % (physics_rate / rate_hz) ==
0``; its rate must divide the physics rate. Its measurement stamp is ``round(k * dt * 1e9)`` ns
(:func:`step_stamp_ns`); the GPS adds its latency and holds a fix until a chunk reaches its stamp.

Randomness. The seed is mixed with a domain constant (so the wind and the sensors draw different
streams for one seed) and split with ``numpy.random.SeedSequence.spawn``: one child per sensor
(always in the order VICON, IMU, GPS, altimeter, enabled or not, so enabling one sensor does not
change another's noise), and inside a sensor one generator per kind of draw (Gaussian noise,
event uniforms, ...). Every generator draws a fixed number of values per measurement, in order,
so the output does not depend on how time is cut into chunks.

Vectorised over a chunk: the only Python loops build the output messages and walk VICON
occlusion events (a few per minute).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal

from blimp.config import require
from blimp.frames import FloatArray, ned_to_geodetic
from blimp.wire import AltimeterSample, GpsFix, ImuSample, SensorMessage, ViconMarkers

IntArray = NDArray[np.int64]

_SENSOR_SEED_DOMAIN = 0x53454E53
"""Mixed into the seed so the sensors' random streams differ from the wind's for the same seed."""


def step_stamp_ns(step_index: ArrayLike, dt_s: float) -> IntArray:
    """Stamp of physics step ``k``: ``round(k * dt_s * 1e9)`` ns (half to even, as Python's ``round``)."""
    k = np.asarray(step_index, dtype=np.float64)
    return np.rint(k * dt_s * 1e9).astype(np.int64)


def R_world_body_batch(roll_rad: FloatArray, pitch_rad: FloatArray, yaw_rad: FloatArray) -> FloatArray:
    """``R_world_body`` (N, 3, 3) for arrays of ZYX Euler angles (vectorised ``blimp.frames.R_world_body``)."""
    cf, sf = np.cos(roll_rad), np.sin(roll_rad)
    ct, st = np.cos(pitch_rad), np.sin(pitch_rad)
    cp, sp = np.cos(yaw_rad), np.sin(yaw_rad)
    R = np.empty((np.shape(roll_rad)[0], 3, 3))
    # rows of R_body_world written as columns (transpose)
    R[:, 0, 0] = ct * cp
    R[:, 1, 0] = ct * sp
    R[:, 2, 0] = -st
    R[:, 0, 1] = st * cp * sf - cf * sp
    R[:, 1, 1] = st * sp * sf + cf * cp
    R[:, 2, 1] = ct * sf
    R[:, 0, 2] = st * cp * cf + sf * sp
    R[:, 1, 2] = st * sp * cf - sf * cp
    R[:, 2, 2] = ct * cf
    return R


def _nonneg(value: float, name: str) -> None:
    require(math.isfinite(value) and value >= 0.0, f"{name} must be >= 0, got {value}")


def _positive(value: float, name: str) -> None:
    require(math.isfinite(value) and value > 0.0, f"{name} must be > 0, got {value}")


def _probability(value: float, name: str) -> None:
    require(math.isfinite(value) and 0.0 <= value < 1.0, f"{name} must be in [0, 1), got {value}")


def _columns_to_tuples(a: FloatArray) -> list[tuple[float, float, float]]:
    """(M, 3) array → list of M 3-tuples of Python floats (fast path for message building)."""
    c0, c1, c2 = a.T.tolist()
    return list(zip(c0, c1, c2, strict=True))


# ----------------------------------------------------------------------------------------------
# Configuration


@dataclass(frozen=True)
class ViconConfig:
    """Motion capture: markers on the hull seen by the VICON cameras."""

    enabled: bool = True
    rate_hz: float = 100.0
    """Camera frame rate, Hz (must divide the physics rate)."""
    noise_m: float = 0.001
    """White position noise per marker and axis, 1σ, m."""
    marker_names: tuple[str, ...] = ("front", "left", "right")
    """Marker names, in the order of ``marker_positions_frd_m``."""
    marker_positions_frd_m: tuple[tuple[float, float, float], ...] = (
        (1.2, 0.0, -0.55), (-0.9, -0.45, -0.45), (-0.9, 0.45, -0.45))
    """Marker positions, body FRD relative to the centre of volume, m: on the top of the 3 m × 1.5 m
    ellipsoid hull (on short posts, 4-10 cm above the skin); at least three non-collinear points."""
    occlusion_start_probability: float = 0.002
    """Probability per frame and visible marker that an occlusion starts."""
    occlusion_mean_duration_s: float = 0.2
    """Mean length of an occlusion (geometric number of frames), s."""

    def validate(self) -> None:
        _positive(self.rate_hz, "rate_hz")
        _nonneg(self.noise_m, "noise_m")
        require(len(self.marker_names) == len(self.marker_positions_frd_m),
                f"marker_names has {len(self.marker_names)} names but marker_positions_frd_m has "
                f"{len(self.marker_positions_frd_m)} positions")
        require(len(set(self.marker_names)) == len(self.marker_names),
                f"marker_names must be unique, got {self.marker_names}")
        require(len(self.marker_positions_frd_m) >= 3,
                f"marker_positions_frd_m needs at least 3 markers, got {len(self.marker_positions_frd_m)}")
        p = np.asarray(self.marker_positions_frd_m, dtype=float)
        require(p.ndim == 2 and p.shape[1] == 3 and bool(np.isfinite(p).all()),
                "marker_positions_frd_m must be finite (x, y, z) triples")
        require(np.linalg.matrix_rank(p[1:] - p[0], tol=1e-3) >= 2,
                "marker_positions_frd_m must contain three non-collinear markers")
        _probability(self.occlusion_start_probability, "occlusion_start_probability")
        _positive(self.occlusion_mean_duration_s, "occlusion_mean_duration_s")


@dataclass(frozen=True)
class ImuConfig:
    """MEMS IMU at the centre of volume, body FRD (defaults near PX4 SITL's Gazebo IMU)."""

    enabled: bool = True
    rate_hz: float = 100.0
    """Output rate, Hz: 100-200 and dividing the physics rate."""
    gyro_noise_rad_s: float = 0.003
    """White gyro noise per sample, 1σ, rad/s."""
    gyro_bias_rad_s: float = 0.005
    """1σ of the initial (turn-on) gyro bias, drawn per seed, rad/s."""
    gyro_bias_walk_rad_s2_sqrt_hz: float = 4e-5
    """Gyro bias random walk, rad/s²/√Hz (the bias std grows as this × √t)."""
    accel_noise_m_s2: float = 0.03
    """White accelerometer noise per sample, 1σ, m/s²."""
    accel_bias_m_s2: float = 0.05
    """1σ of the initial accelerometer bias, drawn per seed, m/s²."""
    accel_bias_walk_m_s3_sqrt_hz: float = 0.006
    """Accelerometer bias random walk, m/s³/√Hz."""

    def validate(self) -> None:
        require(math.isfinite(self.rate_hz) and 100.0 <= self.rate_hz <= 200.0,
                f"rate_hz must be in [100, 200], got {self.rate_hz}")
        for name in ("gyro_noise_rad_s", "gyro_bias_rad_s", "gyro_bias_walk_rad_s2_sqrt_hz",
                     "accel_noise_m_s2", "accel_bias_m_s2", "accel_bias_walk_m_s3_sqrt_hz"):
            _nonneg(getattr(self, name), name)


@dataclass(frozen=True)
class GpsConfig:
    """GNSS receiver: position and ground velocity with white and Gauss-Markov errors, latency, dropouts."""

    enabled: bool = True
    rate_hz: float = 5.0
    """Fix rate, Hz (must divide the physics rate)."""
    latency_s: float = 0.2
    """Delay from the instant a fix refers to until the receiver outputs it, s."""
    horizontal_noise_m: float = 1.0
    """White horizontal position noise per axis (north, east), 1σ, m."""
    horizontal_correlated_sigma_m: float = 1.5
    """Stationary 1σ of the Gauss-Markov (slowly wandering) horizontal error per axis, m."""
    vertical_noise_m: float = 2.0
    """White vertical position noise, 1σ, m."""
    vertical_correlated_sigma_m: float = 0.0
    """Stationary 1σ of the Gauss-Markov vertical error, m."""
    correlation_time_s: float = 60.0
    """Time constant of the Gauss-Markov errors, s."""
    velocity_noise_m_s: float = 0.1
    """White ground-velocity noise per axis, 1σ, m/s."""
    dropout_probability: float = 0.01
    """Probability that a fix is lost (no message)."""
    satellites: int = 10
    """Satellites reported as used."""

    def validate(self) -> None:
        _positive(self.rate_hz, "rate_hz")
        _nonneg(self.latency_s, "latency_s")
        for name in ("horizontal_noise_m", "horizontal_correlated_sigma_m", "vertical_noise_m",
                     "vertical_correlated_sigma_m", "velocity_noise_m_s"):
            _nonneg(getattr(self, name), name)
        _positive(self.correlation_time_s, "correlation_time_s")
        _probability(self.dropout_probability, "dropout_probability")
        require(0 <= self.satellites <= 255, f"satellites must be in [0, 255], got {self.satellites}")


@dataclass(frozen=True)
class AltimeterConfig:
    """Downward ultrasonic range finder (e.g. MaxBotix MB1242: 0.2-7.65 m, 10 Hz) along body +z."""

    enabled: bool = True
    rate_hz: float = 10.0
    """Ranging rate, Hz (must divide the physics rate)."""
    noise_m: float = 0.01
    """White range noise, 1σ, m."""
    min_range_m: float = 0.2
    """Shortest range reported; shorter readings are NaN, m."""
    max_range_m: float = 7.0
    """Longest range reported; longer readings are NaN, m."""
    max_tilt_deg: float = 30.0
    """Beyond this tilt of the body z axis from the vertical the echo is lost (NaN), degrees."""
    dropout_probability: float = 0.02
    """Probability that a reading has no echo (NaN)."""

    def validate(self) -> None:
        _positive(self.rate_hz, "rate_hz")
        _nonneg(self.noise_m, "noise_m")
        _nonneg(self.min_range_m, "min_range_m")
        require(math.isfinite(self.max_range_m) and self.max_range_m > self.min_range_m,
                f"max_range_m must be > min_range_m ({self.min_range_m}), got {self.max_range_m}")
        require(math.isfinite(self.max_tilt_deg) and 0.0 < self.max_tilt_deg < 90.0,
                f"max_tilt_deg must be in (0, 90), got {self.max_tilt_deg}")
        _probability(self.dropout_probability, "dropout_probability")


@dataclass(frozen=True)
class HomeConfig:
    """Geodetic origin of the local NED frame (default: PX4 SITL's home, Zurich)."""

    lat_deg: float = 47.397742
    """Latitude, degrees."""
    lon_deg: float = 8.545594
    """Longitude, degrees."""
    alt_m: float = 488.0
    """Altitude above mean sea level, m."""

    def validate(self) -> None:
        require(math.isfinite(self.lat_deg) and -89.0 <= self.lat_deg <= 89.0,
                f"lat_deg must be in [-89, 89], got {self.lat_deg}")
        require(math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0,
                f"lon_deg must be in [-180, 180], got {self.lon_deg}")
        require(math.isfinite(self.alt_m), f"alt_m must be finite, got {self.alt_m}")


@dataclass(frozen=True)
class SensorsConfig:
    """All sensors of the emulated vehicle."""

    vicon: ViconConfig = field(default_factory=ViconConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    gps: GpsConfig = field(default_factory=GpsConfig)
    altimeter: AltimeterConfig = field(default_factory=AltimeterConfig)

    def validate(self) -> None:
        for name in ("vicon", "imu", "gps", "altimeter"):
            try:
                getattr(self, name).validate()
            except ValueError as exc:
                raise ValueError(f"{name}.{exc}") from None


# ----------------------------------------------------------------------------------------------
# Sensors


class _Sensor:
    """Common part: decimation from the physics rate and the step-continuity check."""

    def __init__(self, name: str, rate_hz: float, physics_dt_s: float) -> None:
        require(math.isfinite(physics_dt_s) and physics_dt_s > 0.0, f"physics_dt_s must be > 0, got {physics_dt_s}")
        ratio = 1.0 / (rate_hz * physics_dt_s)
        decimation = round(ratio)
        require(decimation >= 1 and abs(ratio - decimation) <= 1e-6 * ratio,
                f"{name}.rate_hz={rate_hz} must be the physics rate ({1.0 / physics_dt_s:g} Hz) divided by an integer")
        self.name = name
        self.physics_dt_s = float(physics_dt_s)
        self.decimation = int(decimation)
        """Physics steps per measurement."""
        self._next_step: int | None = None

    def sample(self, step_index: ArrayLike, x: ArrayLike, x_dot: ArrayLike, specific_force_body_m_s2: ArrayLike,
               wind_ned_m_s: ArrayLike) -> list[SensorMessage]:
        """Messages of this sensor in the chunk, ordered by stamp (arguments as :meth:`SensorSuite.sample`)."""
        return self.sample_stamped(step_index, x, x_dot, specific_force_body_m_s2, wind_ned_m_s)[1]

    def sample_stamped(self, step_index: ArrayLike, x: ArrayLike, x_dot: ArrayLike,
                       specific_force_body_m_s2: ArrayLike, wind_ned_m_s: ArrayLike
                       ) -> tuple[IntArray, list[SensorMessage]]:
        """Like :meth:`sample`, also returning the messages' ``stamp_ns`` as an array (for merging)."""
        raise NotImplementedError

    def _measurement_rows(self, step_index: IntArray, n_rows: int, arrays: dict[str, FloatArray]) -> IntArray:
        """Check the chunk (consecutive steps, shapes) and return the rows where this sensor measures."""
        k = np.asarray(step_index)
        require(k.ndim == 1 and k.shape[0] == n_rows, f"step_index must have shape ({n_rows},), got {k.shape}")
        for label, arr in arrays.items():
            require(arr.shape == (n_rows, _WIDTHS[label]),
                    f"{label} must have shape ({n_rows}, {_WIDTHS[label]}), got {arr.shape}")
        if n_rows == 0:
            return np.zeros(0, dtype=np.int64)
        first = int(k[0])
        require(n_rows == 1 or bool(np.all(np.diff(k) == 1)), "step_index must be consecutive physics steps")
        require(self._next_step is None or first == self._next_step,
                f"step_index must continue the previous chunk: expected {self._next_step}, got {first}")
        self._next_step = int(k[-1]) + 1
        offset = (-first) % self.decimation
        return np.arange(offset, n_rows, self.decimation, dtype=np.int64)


_WIDTHS = {"x": 12, "x_dot": 12, "specific_force_body_m_s2": 3, "wind_ned_m_s": 3}


def _as_arrays(x: ArrayLike, x_dot: ArrayLike, sf: ArrayLike, wind: ArrayLike) -> dict[str, FloatArray]:
    return {
        "x": np.asarray(x, dtype=float),
        "x_dot": np.asarray(x_dot, dtype=float),
        "specific_force_body_m_s2": np.asarray(sf, dtype=float),
        "wind_ned_m_s": np.asarray(wind, dtype=float),
    }


class ViconSensor(_Sensor):
    """Marker positions in world NED with white noise and random occlusions (NaN)."""

    def __init__(self, config: ViconConfig, physics_dt_s: float, seed_seq: np.random.SeedSequence) -> None:
        config.validate()
        super().__init__("vicon", config.rate_hz, physics_dt_s)
        self.config = config
        self._p_body = np.asarray(config.marker_positions_frd_m, dtype=float)
        noise_seq, start_seq, duration_seq = seed_seq.spawn(3)
        self._noise_rng = np.random.default_rng(noise_seq)
        self._start_rng = np.random.default_rng(start_seq)
        self._duration_rng = np.random.default_rng(duration_seq)
        mean_frames = config.occlusion_mean_duration_s * config.rate_hz
        self._end_probability = min(1.0, 1.0 / mean_frames)
        self._occluded_until = np.zeros(len(config.marker_names), dtype=np.int64)
        """Per marker, the first frame number at which it is visible again."""

    def sample_stamped(self, step_index: ArrayLike, x: ArrayLike, x_dot: ArrayLike,
                       specific_force_body_m_s2: ArrayLike, wind_ned_m_s: ArrayLike
                       ) -> tuple[IntArray, list[SensorMessage]]:
        """VICON frames in this chunk (see :class:`SensorSuite.sample` for the arguments)."""
        k = np.asarray(step_index, dtype=np.int64)
        arrays = _as_arrays(x, x_dot, specific_force_body_m_s2, wind_ned_m_s)
        rows = self._measurement_rows(k, k.shape[0], arrays)
        positions, frames = self.measure(k[rows], arrays["x"][rows])
        stamps = step_stamp_ns(k[rows], self.physics_dt_s)
        names = self.config.marker_names
        # (K, 3, M) nested lists → per frame a tuple of K (x, y, z) tuples, without per-value Python work
        per_marker = [zip(*axes, strict=True) for axes in np.ascontiguousarray(positions.transpose(1, 2, 0)).tolist()]
        return stamps, [ViconMarkers(s, f, names, p) for s, f, p in
                        zip(stamps.tolist(), frames.tolist(), zip(*per_marker, strict=True), strict=True)]

    def measure(self, steps: IntArray, x: FloatArray) -> tuple[FloatArray, IntArray]:
        """Marker positions (M, K, 3), world NED (NaN where occluded), and frame numbers (M,) at ``steps``."""
        m, n_markers = x.shape[0], self._p_body.shape[0]
        R = R_world_body_batch(x[:, 9], x[:, 10], x[:, 11])
        positions = (R.reshape(-1, 3) @ self._p_body.T).reshape(m, 3, n_markers).transpose(0, 2, 1) + x[:, None, 6:9]
        noise = self._noise_rng.standard_normal((m, n_markers, 3))
        positions += self.config.noise_m * noise
        frames = steps // self.decimation
        starts = self._start_rng.random((m, n_markers)) < self.config.occlusion_start_probability
        occluded = np.zeros((m, n_markers), dtype=bool)
        if m:
            first = int(frames[0])
            until = self._occluded_until
            for j in range(n_markers):  # runs carried over from the previous chunk
                if until[j] > first:
                    occluded[: until[j] - first, j] = True
            for row, j in zip(*np.nonzero(starts), strict=True):  # frame-major order: chunk invariant
                frame = first + int(row)
                if frame < until[j]:
                    continue
                length = int(self._duration_rng.geometric(self._end_probability))
                until[j] = frame + length
                occluded[row: row + length, j] = True
        positions[occluded] = np.nan
        return positions, frames


class ImuSensor(_Sensor):
    """Gyro and accelerometer, body FRD: truth + (initial + random-walk) bias + white noise."""

    def __init__(self, config: ImuConfig, physics_dt_s: float, seed_seq: np.random.SeedSequence) -> None:
        config.validate()
        super().__init__("imu", config.rate_hz, physics_dt_s)
        self.config = config
        self._rng = np.random.default_rng(seed_seq)
        c = config
        initial = self._rng.standard_normal(6)
        self.gyro_bias_rad_s: FloatArray = c.gyro_bias_rad_s * initial[:3]
        """Current gyro bias, body FRD, rad/s (truth, for tests and estimator evaluation)."""
        self.accel_bias_m_s2: FloatArray = c.accel_bias_m_s2 * initial[3:]
        """Current accelerometer bias, body FRD, m/s²."""
        sqrt_dt = math.sqrt(self.decimation * self.physics_dt_s)
        self._scale = np.repeat([c.gyro_noise_rad_s, c.accel_noise_m_s2, c.gyro_bias_walk_rad_s2_sqrt_hz * sqrt_dt,
                                 c.accel_bias_walk_m_s3_sqrt_hz * sqrt_dt], 3)

    def sample_stamped(self, step_index: ArrayLike, x: ArrayLike, x_dot: ArrayLike,
                       specific_force_body_m_s2: ArrayLike, wind_ned_m_s: ArrayLike
                       ) -> tuple[IntArray, list[SensorMessage]]:
        """IMU samples in this chunk (see :class:`SensorSuite.sample` for the arguments)."""
        k = np.asarray(step_index, dtype=np.int64)
        arrays = _as_arrays(x, x_dot, specific_force_body_m_s2, wind_ned_m_s)
        rows = self._measurement_rows(k, k.shape[0], arrays)
        gyro, accel = self.measure(arrays["x"][rows], arrays["specific_force_body_m_s2"][rows])
        stamps = step_stamp_ns(k[rows], self.physics_dt_s)
        return stamps, [ImuSample(s, g, a) for s, g, a in
                        zip(stamps.tolist(), _columns_to_tuples(gyro), _columns_to_tuples(accel), strict=True)]

    def measure(self, x: FloatArray, specific_force_body_m_s2: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Gyro (M, 3) rad/s and accelerometer (M, 3) m/s², body FRD, advancing the biases."""
        draws = self._rng.standard_normal((x.shape[0], 12)) * self._scale
        # running sums started from the carried bias (not bias + cumsum): the same additions in the
        # same order however the chunks are cut, so the output is bit-for-bit chunk invariant
        gyro_bias = np.cumsum(np.vstack([self.gyro_bias_rad_s, draws[:, 6:9]]), axis=0)[1:]
        accel_bias = np.cumsum(np.vstack([self.accel_bias_m_s2, draws[:, 9:12]]), axis=0)[1:]
        if x.shape[0]:
            self.gyro_bias_rad_s = gyro_bias[-1].copy()
            self.accel_bias_m_s2 = accel_bias[-1].copy()
        gyro = x[:, 3:6] + gyro_bias + draws[:, 0:3]
        accel = specific_force_body_m_s2 + accel_bias + draws[:, 3:6]
        return gyro, accel


class GpsSensor(_Sensor):
    """GNSS fixes: geodetic position and NED ground velocity with noise, latency and dropouts."""

    def __init__(self, config: GpsConfig, home: HomeConfig, physics_dt_s: float,
                 seed_seq: np.random.SeedSequence) -> None:
        config.validate()
        home.validate()
        super().__init__("gps", config.rate_hz, physics_dt_s)
        self.config = config
        self.home = home
        noise_seq, dropout_seq = seed_seq.spawn(2)
        self._rng = np.random.default_rng(noise_seq)
        self._dropout_rng = np.random.default_rng(dropout_seq)
        c = config
        period = self.decimation * self.physics_dt_s
        self._gm_a = math.exp(-period / c.correlation_time_s)
        self._gm_b = math.sqrt(-math.expm1(-2.0 * period / c.correlation_time_s))
        self._gm_sigma = np.array([c.horizontal_correlated_sigma_m, c.horizontal_correlated_sigma_m,
                                   c.vertical_correlated_sigma_m])
        self._white = np.array([c.horizontal_noise_m, c.horizontal_noise_m, c.vertical_noise_m])
        gm0 = self._gm_sigma * self._rng.standard_normal(3)  # start in the stationary distribution
        self._gm_zi = (self._gm_a * gm0).reshape(1, 3)
        self.latency_ns = round(c.latency_s * 1e9)
        self.eph_m = math.hypot(c.horizontal_noise_m, c.horizontal_correlated_sigma_m)
        self.epv_m = math.hypot(c.vertical_noise_m, c.vertical_correlated_sigma_m)
        self._pending: list[GpsFix] = []

    @property
    def correlated_error_ned_m(self) -> FloatArray:
        """Current Gauss-Markov position error, NED, m (truth, for tests)."""
        return self._gm_zi[0] / self._gm_a

    def sample_stamped(self, step_index: ArrayLike, x: ArrayLike, x_dot: ArrayLike,
                       specific_force_body_m_s2: ArrayLike, wind_ned_m_s: ArrayLike
                       ) -> tuple[IntArray, list[SensorMessage]]:
        """Fixes whose output stamp falls in this chunk, including ones measured in earlier chunks."""
        k = np.asarray(step_index, dtype=np.int64)
        arrays = _as_arrays(x, x_dot, specific_force_body_m_s2, wind_ned_m_s)
        rows = self._measurement_rows(k, k.shape[0], arrays)
        if k.shape[0] == 0:
            return np.zeros(0, dtype=np.int64), []
        pos_ned, vel_ned, kept = self.measure(arrays["x"][rows], arrays["x_dot"][rows])
        valid_at = step_stamp_ns(k[rows][kept], self.physics_dt_s).tolist()
        h = self.home
        c = self.config
        lat_ns = self.latency_ns
        for t_ns, (north, east, down), vel in zip(valid_at, pos_ned[kept].tolist(),
                                                   _columns_to_tuples(vel_ned[kept]), strict=True):
            lat, lon, alt = ned_to_geodetic(north, east, down, h.lat_deg, h.lon_deg, h.alt_m)
            self._pending.append(GpsFix(t_ns + lat_ns, t_ns, 3, lat, lon, alt, vel, self.eph_m, self.epv_m,
                                        c.satellites))
        end_ns = int(step_stamp_ns(k[-1:], self.physics_dt_s)[0])
        n_out = 0
        while n_out < len(self._pending) and self._pending[n_out].stamp_ns <= end_ns:
            n_out += 1
        out: list[SensorMessage] = list(self._pending[:n_out])
        del self._pending[:n_out]
        return np.array([m.stamp_ns for m in out], dtype=np.int64), out

    def measure(self, x: FloatArray, x_dot: FloatArray) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        """Measured NED position (M, 3), ground velocity (M, 3) and which fixes survive dropout (M,)."""
        m = x.shape[0]
        draws = self._rng.standard_normal((m, 9))
        if m == 0:  # lfilter returns a wrong final state for empty input: keep ours
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=bool)
        gm, self._gm_zi = signal.lfilter([self._gm_b], [1.0, -self._gm_a], draws[:, 3:6] * self._gm_sigma,
                                         axis=0, zi=self._gm_zi)
        pos = x[:, 6:9] + draws[:, 0:3] * self._white + gm
        vel = x_dot[:, 6:9] + self.config.velocity_noise_m_s * draws[:, 6:9]
        kept: NDArray[np.bool_] = np.greater_equal(self._dropout_rng.random(m), self.config.dropout_probability)
        return pos, vel, kept


class Altimeter(_Sensor):
    """Ultrasonic range to flat ground (down = 0) along body +z: ``-down / (cos roll cos pitch)``."""

    def __init__(self, config: AltimeterConfig, physics_dt_s: float, seed_seq: np.random.SeedSequence) -> None:
        config.validate()
        super().__init__("altimeter", config.rate_hz, physics_dt_s)
        self.config = config
        noise_seq, dropout_seq = seed_seq.spawn(2)
        self._rng = np.random.default_rng(noise_seq)
        self._dropout_rng = np.random.default_rng(dropout_seq)
        self._cos_max_tilt = math.cos(math.radians(config.max_tilt_deg))

    def sample_stamped(self, step_index: ArrayLike, x: ArrayLike, x_dot: ArrayLike,
                       specific_force_body_m_s2: ArrayLike, wind_ned_m_s: ArrayLike
                       ) -> tuple[IntArray, list[SensorMessage]]:
        """Range readings in this chunk (NaN: out of range, tilted or no echo)."""
        k = np.asarray(step_index, dtype=np.int64)
        arrays = _as_arrays(x, x_dot, specific_force_body_m_s2, wind_ned_m_s)
        rows = self._measurement_rows(k, k.shape[0], arrays)
        distance = self.measure(arrays["x"][rows])
        stamps = step_stamp_ns(k[rows], self.physics_dt_s)
        lo, hi = self.config.min_range_m, self.config.max_range_m
        return stamps, [AltimeterSample(s, d, lo, hi) for s, d in zip(stamps.tolist(), distance.tolist(), strict=True)]

    def measure(self, x: FloatArray) -> FloatArray:
        """Measured range (M,), m; NaN when out of range, tilted beyond ``max_tilt_deg`` or dropped out."""
        c = self.config
        m = x.shape[0]
        noise = self._rng.standard_normal(m)
        dropped = self._dropout_rng.random(m) < c.dropout_probability
        cos_tilt = np.cos(x[:, 9]) * np.cos(x[:, 10])
        tilted = cos_tilt < self._cos_max_tilt
        with np.errstate(divide="ignore", invalid="ignore"):
            distance = -x[:, 8] / cos_tilt + c.noise_m * noise
        bad = tilted | dropped | ~(distance >= c.min_range_m) | ~(distance <= c.max_range_m)
        distance[bad] = np.nan
        return distance


class SensorSuite:
    """All enabled sensors of the vehicle; merges their messages by stamp."""

    def __init__(self, config: SensorsConfig, home: HomeConfig, physics_dt_s: float, seed: int) -> None:
        config.validate()
        home.validate()
        require(seed >= 0, f"seed must be >= 0, got {seed}")
        self.config = config
        vicon_seq, imu_seq, gps_seq, alt_seq = np.random.SeedSequence([seed, _SENSOR_SEED_DOMAIN]).spawn(4)
        self.vicon = ViconSensor(config.vicon, physics_dt_s, vicon_seq) if config.vicon.enabled else None
        self.imu = ImuSensor(config.imu, physics_dt_s, imu_seq) if config.imu.enabled else None
        self.gps = GpsSensor(config.gps, home, physics_dt_s, gps_seq) if config.gps.enabled else None
        self.altimeter = Altimeter(config.altimeter, physics_dt_s, alt_seq) if config.altimeter.enabled else None
        self._sensors: list[ViconSensor | ImuSensor | GpsSensor | Altimeter] = [
            s for s in (self.vicon, self.imu, self.gps, self.altimeter) if s is not None]

    def sample(self, step_index: ArrayLike, x: ArrayLike, x_dot: ArrayLike, specific_force_body_m_s2: ArrayLike,
               wind_ned_m_s: ArrayLike) -> list[SensorMessage]:
        """step_index (N,) int64: consecutive physics step numbers k; the state x[i] (N,12) holds at
        time k*physics_dt_s; x_dot[i] (N,12), specific_force_body_m_s2[i] (N,3) and wind (N,3) are
        the matching arrays. Returns the sensor messages produced in this chunk, ordered by stamp_ns
        (stamp = round(k*dt*1e9) for the measurement instant, plus latency for GPS; ties keep the
        order VICON, IMU, GPS, altimeter). Stateful across calls (biases, Gauss-Markov errors,
        occlusion runs, GPS latency buffer), chunk-size invariant."""
        k = np.asarray(step_index, dtype=np.int64)
        arrays = _as_arrays(x, x_dot, specific_force_body_m_s2, wind_ned_m_s)
        per_sensor = [s.sample_stamped(k, arrays["x"], arrays["x_dot"], arrays["specific_force_body_m_s2"],
                                       arrays["wind_ned_m_s"]) for s in self._sensors]
        merged = [msg for _, msgs in per_sensor for msg in msgs]
        if len(per_sensor) <= 1:
            return merged
        order = np.argsort(np.concatenate([stamps for stamps, _ in per_sensor]), kind="stable")
        return [merged[i] for i in order.tolist()]
