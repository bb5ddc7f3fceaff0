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
event uniforms, ...). Every generator draws a fixed number of values per measurement (the VICON
occlusion lengths: one per occlusion), in order, so the output does not depend on how time is cut
into chunks.

Implementation. The per-measurement arithmetic of each sensor (marker rotation, noise, bias
random walks, Gauss-Markov errors, occlusion runs, dropouts) is one numba-compiled kernel per
chunk, and the random values are drawn in blocks and read in order
(``plant_emulator.kernel_support.DrawStream``), which yields the same values as drawing them per
measurement. Python builds the output messages and merges them by stamp. :meth:`SensorSuite.sample`
and the sensors' ``sample`` check their input; ``sample_steps`` is the unchecked fast path that
:class:`plant_emulator.sim.PlantSimulator` calls once per chunk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from operator import attrgetter

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from blimp.config import require
from blimp.frames import FloatArray, R_world_body, ned_to_geodetic
from blimp.vehicle import THESIS_VEHICLE, check_markers
from blimp.wire import AltimeterSample, GpsFix, ImuSample, MagnetometerSample, SensorMessage, ViconMarkers
from plant_emulator.kernel_support import dot3, geometric_stream, normal_stream, uniform_stream

IntArray = NDArray[np.int64]

_SENSOR_SEED_DOMAIN = 0x53454E53
_MAG_SEED_DOMAIN = 0x4D4147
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
    marker_names: tuple[str, ...] = THESIS_VEHICLE.markers.names
    """Marker names, in the order of ``marker_positions_frd_m``. The emulator sets both from the vehicle
    description (``[vehicle.markers]``, ``blimp.vehicle``); the defaults are the thesis blimp's."""
    marker_positions_frd_m: tuple[tuple[float, float, float], ...] = THESIS_VEHICLE.markers.positions_frd_m
    """Marker positions, body FRD relative to the centre of volume, m; at least three non-collinear points."""
    occlusion_start_probability: float = 0.002
    """Probability per frame and visible marker that an occlusion starts."""
    occlusion_mean_duration_s: float = 0.2
    """Mean length of an occlusion (geometric number of frames), s."""

    def validate(self) -> None:
        _positive(self.rate_hz, "rate_hz")
        _nonneg(self.noise_m, "noise_m")
        check_markers(self.marker_names, self.marker_positions_frd_m)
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
    """Shortest range measured; nearer, the sensor says "too close" (a reading below this), m."""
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
class MagnetometerConfig:
    """Three-axis magnetometer of the flight controller, body FRD: the Earth's field at home turned into
    the body, plus the vehicle's own constant field (hard iron) and white noise. Defaults: the field at
    PX4 SITL's home (Zurich, WMM 2025: declination 3.0° east, inclination 63.5° down, 0.48 gauss) and
    a hard-iron offset of a few hundredths of a gauss, as from motor magnets and wiring."""

    enabled: bool = True
    rate_hz: float = 50.0
    """Output rate, Hz (must divide the physics rate)."""
    declination_deg: float = 3.0
    """Angle from true north to magnetic north, east positive, degrees."""
    inclination_deg: float = 63.5
    """Dip of the field below the horizontal, degrees (positive in the northern hemisphere)."""
    strength_gauss: float = 0.48
    """Total field strength, gauss."""
    hard_iron_frd_gauss: tuple[float, float, float] = (0.04, -0.03, 0.02)
    """The vehicle's own constant field, body FRD, gauss (what a compass calibration measures)."""
    noise_gauss: float = 0.003
    """White noise per axis and sample, 1σ, gauss."""

    def validate(self) -> None:
        _positive(self.rate_hz, "rate_hz")
        require(math.isfinite(self.declination_deg) and -180.0 <= self.declination_deg <= 180.0,
                f"declination_deg must be in [-180, 180], got {self.declination_deg}")
        require(math.isfinite(self.inclination_deg) and -90.0 < self.inclination_deg < 90.0,
                f"inclination_deg must be in (-90, 90), got {self.inclination_deg}")
        _positive(self.strength_gauss, "strength_gauss")
        require(len(self.hard_iron_frd_gauss) == 3 and all(math.isfinite(v) and abs(v) <= 2.0
                                                          for v in self.hard_iron_frd_gauss),
                f"hard_iron_frd_gauss must be 3 finite values within 2 gauss, got {self.hard_iron_frd_gauss}")
        _nonneg(self.noise_gauss, "noise_gauss")

    @property
    def field_ned_gauss(self) -> FloatArray:
        """The Earth's field at home, world NED, gauss."""
        d, i = math.radians(self.declination_deg), math.radians(self.inclination_deg)
        return self.strength_gauss * np.array([math.cos(i) * math.cos(d), math.cos(i) * math.sin(d), math.sin(i)])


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
    mag: MagnetometerConfig = field(default_factory=MagnetometerConfig)

    def validate(self) -> None:
        for name in ("vicon", "imu", "gps", "altimeter", "mag"):
            try:
                getattr(self, name).validate()
            except ValueError as exc:
                raise ValueError(f"{name}.{exc}") from None


# ----------------------------------------------------------------------------------------------
# Compiled kernels: one per sensor, over the measurement rows row0, row0 + stride, ... of a chunk.
# Each reads its random values in order from blocks (``DrawStream``) at the given positions and
# keeps the operation order of the vectorised numpy formulation it replaced (same results).


@nb.njit(cache=True)
def _vicon_into(x, row0, stride, p_body, noise_m, noise, noise_pos, u_start, start_pos, p_start,
                durations, duration_pos, first_frame, until, out):  # pragma: no cover - compiled
    """Marker positions (M, K, 3) into ``out``: ``R_world_body p + position + noise``, NaN while occluded.

    Per frame and marker (frame-major): one uniform from ``u_start``; if it is below ``p_start`` and
    the marker is visible, an occlusion of ``durations[...]`` frames starts (``until`` holds, per
    marker, the first frame at which it is visible again, carried across chunks). Returns the
    number of durations used.
    """
    n_markers = p_body.shape[0]
    used = 0
    for i in range(out.shape[0]):
        r = row0 + i * stride
        cf, sf = math.cos(x[r, 9]), math.sin(x[r, 9])
        ct, st = math.cos(x[r, 10]), math.sin(x[r, 10])
        cp, sp = math.cos(x[r, 11]), math.sin(x[r, 11])
        # R_world_body (as R_world_body_batch)
        r00, r01, r02 = ct * cp, st * cp * sf - cf * sp, st * cp * cf + sf * sp
        r10, r11, r12 = ct * sp, st * sp * sf + cf * cp, st * sp * cf - sf * cp
        r20, r21, r22 = -st, ct * sf, ct * cf
        frame = first_frame + i
        for j in range(n_markers):
            p0, p1, p2 = p_body[j, 0], p_body[j, 1], p_body[j, 2]
            q = noise_pos + 3 * (i * n_markers + j)
            out[i, j, 0] = dot3(r00, r01, r02, p0, p1, p2) + x[r, 6] + noise_m * noise[q]
            out[i, j, 1] = dot3(r10, r11, r12, p0, p1, p2) + x[r, 7] + noise_m * noise[q + 1]
            out[i, j, 2] = dot3(r20, r21, r22, p0, p1, p2) + x[r, 8] + noise_m * noise[q + 2]
            if u_start[start_pos + i * n_markers + j] < p_start and frame >= until[j]:
                until[j] = frame + durations[duration_pos + used]
                used += 1
            if frame < until[j]:
                out[i, j, 0] = math.nan
                out[i, j, 1] = math.nan
                out[i, j, 2] = math.nan
    return used


@nb.njit(cache=True)
def _imu_into(x, sf, row0, stride, draws, pos, scale, bias, out):  # pragma: no cover - compiled
    """Gyro (``out[:, 0:3]``) and accelerometer (``out[:, 3:6]``): truth + bias + white noise.

    Per measurement 12 normals, times ``scale``: gyro noise, accel noise, gyro and accel bias
    increments; the bias (6, gyro then accel) is a running sum carried across chunks.
    """
    for i in range(out.shape[0]):
        r = row0 + i * stride
        q = pos + 12 * i
        for a in range(3):
            bias[a] = bias[a] + draws[q + 6 + a] * scale[6 + a]
            bias[3 + a] = bias[3 + a] + draws[q + 9 + a] * scale[9 + a]
            out[i, a] = x[r, 3 + a] + bias[a] + draws[q + a] * scale[a]
            out[i, 3 + a] = sf[r, a] + bias[3 + a] + draws[q + 3 + a] * scale[3 + a]


@nb.njit(cache=True)
def _gps_into(x, x_dot, row0, stride, draws, pos, white, gm_sigma, gm_b, gm_a1, velocity_noise, gm_zi,
              u_drop, drop_pos, p_drop, out, kept):  # pragma: no cover - compiled
    """NED position (``out[:, 0:3]``) with white and Gauss-Markov errors, ground velocity
    (``out[:, 3:6]``) with white noise, and survival of the dropout (``kept``).

    Per fix 9 normals (position white, Gauss-Markov drive, velocity) and one uniform. The
    Gauss-Markov error is ``lfilter([gm_b], [1, gm_a1])`` with carried state ``gm_zi`` (3).
    """
    for i in range(out.shape[0]):
        r = row0 + i * stride
        q = pos + 9 * i
        for a in range(3):
            drive = draws[q + 3 + a] * gm_sigma[a]
            gm = gm_zi[a] + gm_b * drive
            gm_zi[a] = drive * 0.0 - gm * gm_a1
            out[i, a] = x[r, 6 + a] + draws[q + a] * white[a] + gm
            out[i, 3 + a] = x_dot[r, 6 + a] + velocity_noise * draws[q + 6 + a]
        kept[i] = u_drop[drop_pos + i] >= p_drop


@nb.njit(cache=True, error_model="numpy")
def _altimeter_into(x, row0, stride, noise, pos, u_drop, drop_pos, noise_m, p_drop, cos_max_tilt, min_range,
                    max_range, out):  # pragma: no cover - compiled
    """Range along body +z to the ground plane plus noise; NaN if tilted, dropped or beyond the maximum;
    ``min_range / 2`` (below the minimum: "too close") when nearer than the minimum range."""
    for i in range(out.shape[0]):
        r = row0 + i * stride
        cos_tilt = math.cos(x[r, 9]) * math.cos(x[r, 10])
        distance = -x[r, 8] / cos_tilt + noise_m * noise[pos + i]
        dropped = u_drop[drop_pos + i] < p_drop
        if cos_tilt < cos_max_tilt or dropped or not distance <= max_range:
            distance = math.nan
        elif distance < min_range:
            distance = 0.5 * min_range
        out[i] = distance


# ----------------------------------------------------------------------------------------------
# Sensors


_WIDTHS = {"x": 12, "x_dot": 12, "specific_force_body_m_s2": 3, "wind_ned_m_s": 3}
_stamp_of = attrgetter("stamp_ns")


def _check_shapes(n_rows: int, x: FloatArray, x_dot: FloatArray, sf: FloatArray, wind: FloatArray) -> None:
    if x.shape == x_dot.shape == (n_rows, 12) and sf.shape == wind.shape == (n_rows, 3):
        return
    for label, arr in zip(_WIDTHS, (x, x_dot, sf, wind), strict=True):
        if arr.shape != (n_rows, _WIDTHS[label]):
            raise ValueError(f"{label} must have shape ({n_rows}, {_WIDTHS[label]}), got {arr.shape}")


def _as_rows(label: str, a: ArrayLike, width: int, n_rows: int | None = None) -> FloatArray:
    """``a`` as a C-contiguous float64 (n_rows, width) array (the kernels do not check bounds)."""
    arr = np.ascontiguousarray(a, dtype=float)
    rows = arr.shape[0] if n_rows is None and arr.ndim == 2 else n_rows
    if arr.shape != (rows, width):
        raise ValueError(f"{label} must have shape ({'M' if rows is None else rows}, {width}), got {arr.shape}")
    return arr


def _check_chunk(step_index: ArrayLike, x: ArrayLike, x_dot: ArrayLike, sf: ArrayLike, wind: ArrayLike
                 ) -> tuple[IntArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Validate a chunk given as arrays (shapes, consecutive steps); return them as contiguous float64."""
    k = np.asarray(step_index, dtype=np.int64)
    n = k.shape[0] if k.ndim == 1 else -1
    require(k.ndim == 1, f"step_index must have shape ({n},), got {k.shape}")
    arrays = [np.ascontiguousarray(a, dtype=float) for a in (x, x_dot, sf, wind)]
    _check_shapes(n, *arrays)
    require(n <= 1 or bool(np.all(np.diff(k) == 1)), "step_index must be consecutive physics steps")
    return k, arrays[0], arrays[1], arrays[2], arrays[3]


def _step_stamps(first_step: int, n_steps: int, dt_s: float) -> list[int]:
    """:func:`step_stamp_ns` of the steps ``first_step ..`` as a list of Python ints (the same values)."""
    if n_steps <= 64:  # Python's round is half to even, as np.rint; k * dt_s * 1e9 is the same float
        return [round(k * dt_s * 1e9) for k in range(first_step, first_step + n_steps)]
    return step_stamp_ns(np.arange(first_step, first_step + n_steps, dtype=np.int64), dt_s).tolist()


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
        k, xa, x_dot_a, sf, _ = _check_chunk(step_index, x, x_dot, specific_force_body_m_s2, wind_ned_m_s)
        if k.shape[0] == 0:
            return np.zeros(0, dtype=np.int64), []
        first = int(k[0])
        messages = self.sample_steps(first, xa, x_dot_a, sf, _step_stamps(first, k.shape[0], self.physics_dt_s))
        return np.array([m.stamp_ns for m in messages], dtype=np.int64), messages

    def sample_steps(self, first_step: int, x: FloatArray, x_dot: FloatArray, specific_force_body_m_s2: FloatArray,
                     stamps_ns: list[int]) -> list[SensorMessage]:
        """Messages of the chunk of steps ``first_step, first_step + 1, ...`` (one row of the
        C-contiguous float64 arrays per step, at least one, shapes already checked) whose step stamps
        are ``stamps_ns``: the unchecked fast path behind :meth:`sample` and :meth:`SensorSuite.sample`."""
        raise NotImplementedError

    def _start_chunk(self, first_step: int, n_steps: int) -> tuple[int, int]:
        """Check that the chunk continues the previous one; return the first row at which this
        sensor measures and the number of measurements in the chunk."""
        require(self._next_step is None or first_step == self._next_step,
                f"step_index must continue the previous chunk: expected {self._next_step}, got {first_step}")
        self._next_step = first_step + n_steps
        offset = (-first_step) % self.decimation
        count = 0 if offset >= n_steps else (n_steps - 1 - offset) // self.decimation + 1
        return offset, count


class ViconSensor(_Sensor):
    """Marker positions in world NED with white noise and random occlusions (NaN)."""

    def __init__(self, config: ViconConfig, physics_dt_s: float, seed_seq: np.random.SeedSequence) -> None:
        config.validate()
        super().__init__("vicon", config.rate_hz, physics_dt_s)
        self.config = config
        self._p_body = np.ascontiguousarray(config.marker_positions_frd_m, dtype=float)
        noise_seq, start_seq, duration_seq = seed_seq.spawn(3)
        mean_frames = config.occlusion_mean_duration_s * config.rate_hz
        self._end_probability = min(1.0, 1.0 / mean_frames)
        self._noise = normal_stream(np.random.default_rng(noise_seq))
        self._starts = uniform_stream(np.random.default_rng(start_seq))
        self._durations = geometric_stream(np.random.default_rng(duration_seq), self._end_probability, block=256)
        self._occluded_until = np.zeros(len(config.marker_names), dtype=np.int64)
        """Per marker, the first frame number at which it is visible again."""

    def sample_steps(self, first_step: int, x: FloatArray, x_dot: FloatArray, specific_force_body_m_s2: FloatArray,
                     stamps_ns: list[int]) -> list[SensorMessage]:
        """VICON frames in this chunk (see :meth:`_Sensor.sample_steps`)."""
        offset, count = self._start_chunk(first_step, x.shape[0])
        if count == 0:
            return []
        first_frame = (first_step + offset) // self.decimation
        positions = self._measure(x, offset, self.decimation, count, first_frame)
        names = self.config.marker_names
        # flat list of M·K·3 floats → (x, y, z) tuples → per frame a tuple of K of them (zip over
        # one shared iterator groups consecutive items), without per-value Python work
        values = iter(positions.ravel().tolist())
        triples = iter(zip(values, values, values, strict=True))
        per_frame = zip(*[triples] * len(names), strict=True)
        return [ViconMarkers(s, f, names, p) for s, f, p in
                zip(stamps_ns[offset::self.decimation], range(first_frame, first_frame + count), per_frame,
                    strict=True)]

    def measure(self, steps: IntArray, x: FloatArray) -> tuple[FloatArray, IntArray]:
        """Marker positions (M, K, 3), world NED (NaN where occluded), and frame numbers (M,) at ``steps``."""
        frames = np.asarray(steps, dtype=np.int64) // self.decimation
        xa = _as_rows("x", x, 12, frames.shape[0])
        return self._measure(xa, 0, 1, xa.shape[0], int(frames[0]) if frames.shape[0] else 0), frames

    def _measure(self, x: FloatArray, row0: int, stride: int, count: int, first_frame: int) -> FloatArray:
        """Positions (count, K, 3) measured at the rows ``row0 + i * stride`` of ``x``; frames from ``first_frame``."""
        n_markers = self._p_body.shape[0]
        n_noise, n_starts = 3 * n_markers * count, n_markers * count
        out = np.empty((count, n_markers, 3))
        noise, noise_pos = self._noise.claim(n_noise)
        u_start, start_pos = self._starts.claim(n_starts)
        durations = self._durations.reserve(n_starts)  # at most one occlusion per frame and marker
        used = _vicon_into(x, row0, stride, self._p_body, self.config.noise_m, noise, noise_pos,
                           u_start, start_pos, self.config.occlusion_start_probability,
                           durations, self._durations.pos, first_frame, self._occluded_until, out)
        self._durations.consume(used)
        return out


class ImuSensor(_Sensor):
    """Gyro and accelerometer, body FRD: truth + (initial + random-walk) bias + white noise."""

    def __init__(self, config: ImuConfig, physics_dt_s: float, seed_seq: np.random.SeedSequence) -> None:
        config.validate()
        super().__init__("imu", config.rate_hz, physics_dt_s)
        self.config = config
        rng = np.random.default_rng(seed_seq)
        c = config
        initial = rng.standard_normal(6)
        self._bias = np.concatenate([c.gyro_bias_rad_s * initial[:3], c.accel_bias_m_s2 * initial[3:]])
        """Gyro then accelerometer bias, carried across chunks."""
        self._draws = normal_stream(rng)
        sqrt_dt = math.sqrt(self.decimation * self.physics_dt_s)
        self._scale = np.repeat([c.gyro_noise_rad_s, c.accel_noise_m_s2, c.gyro_bias_walk_rad_s2_sqrt_hz * sqrt_dt,
                                 c.accel_bias_walk_m_s3_sqrt_hz * sqrt_dt], 3)

    @property
    def gyro_bias_rad_s(self) -> FloatArray:
        """Current gyro bias, body FRD, rad/s (truth, for tests and estimator evaluation)."""
        return self._bias[:3].copy()

    @property
    def accel_bias_m_s2(self) -> FloatArray:
        """Current accelerometer bias, body FRD, m/s²."""
        return self._bias[3:].copy()

    def sample_steps(self, first_step: int, x: FloatArray, x_dot: FloatArray, specific_force_body_m_s2: FloatArray,
                     stamps_ns: list[int]) -> list[SensorMessage]:
        """IMU samples in this chunk (see :meth:`_Sensor.sample_steps`)."""
        offset, count = self._start_chunk(first_step, x.shape[0])
        if count == 0:
            return []
        values = iter(self._measure(x, specific_force_body_m_s2, offset, self.decimation, count).ravel().tolist())
        triples = iter(zip(values, values, values, strict=True))  # per row: gyro, then accel
        return [ImuSample(s, g, a) for s, g, a in
                zip(stamps_ns[offset::self.decimation], triples, triples, strict=True)]

    def measure(self, x: FloatArray, specific_force_body_m_s2: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Gyro (M, 3) rad/s and accelerometer (M, 3) m/s², body FRD, advancing the biases."""
        xa = _as_rows("x", x, 12)
        sf = _as_rows("specific_force_body_m_s2", specific_force_body_m_s2, 3, xa.shape[0])
        out = self._measure(xa, sf, 0, 1, xa.shape[0])
        return out[:, :3], out[:, 3:]

    def _measure(self, x: FloatArray, sf: FloatArray, row0: int, stride: int, count: int) -> FloatArray:
        """Gyro and accelerometer (count, 6) from the rows ``row0 + i * stride``."""
        out = np.empty((count, 6))
        draws, pos = self._draws.claim(12 * count)
        _imu_into(x, sf, row0, stride, draws, pos, self._scale, self._bias, out)
        return out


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
        rng = np.random.default_rng(noise_seq)
        c = config
        period = self.decimation * self.physics_dt_s
        self._gm_a = math.exp(-period / c.correlation_time_s)
        self._gm_b = math.sqrt(-math.expm1(-2.0 * period / c.correlation_time_s))
        self._gm_sigma = np.array([c.horizontal_correlated_sigma_m, c.horizontal_correlated_sigma_m,
                                   c.vertical_correlated_sigma_m])
        self._white = np.array([c.horizontal_noise_m, c.horizontal_noise_m, c.vertical_noise_m])
        gm0 = self._gm_sigma * rng.standard_normal(3)  # start in the stationary distribution
        self._gm_zi = self._gm_a * gm0
        """State of the Gauss-Markov filter (lfilter's ``zi``), per NED axis."""
        self._draws = normal_stream(rng)
        self._dropouts = uniform_stream(np.random.default_rng(dropout_seq))
        self.latency_ns = round(c.latency_s * 1e9)
        self.eph_m = math.hypot(c.horizontal_noise_m, c.horizontal_correlated_sigma_m)
        self.epv_m = math.hypot(c.vertical_noise_m, c.vertical_correlated_sigma_m)
        self._pending: list[GpsFix] = []

    @property
    def correlated_error_ned_m(self) -> FloatArray:
        """Current Gauss-Markov position error, NED, m (truth, for tests)."""
        return self._gm_zi / self._gm_a

    def sample_steps(self, first_step: int, x: FloatArray, x_dot: FloatArray, specific_force_body_m_s2: FloatArray,
                     stamps_ns: list[int]) -> list[SensorMessage]:
        """Fixes whose output stamp falls in this chunk, including ones measured in earlier chunks."""
        offset, count = self._start_chunk(first_step, x.shape[0])
        if count:
            out, kept = self._measure(x, x_dot, offset, self.decimation, count)
            h = self.home
            c = self.config
            lat_ns = self.latency_ns
            for t_ns, (north, east, down, *vel), keep in zip(stamps_ns[offset::self.decimation], out.tolist(),
                                                              kept.tolist(), strict=True):
                if keep:
                    lat, lon, alt = ned_to_geodetic(north, east, down, h.lat_deg, h.lon_deg, h.alt_m)
                    self._pending.append(GpsFix(t_ns + lat_ns, t_ns, 3, lat, lon, alt, tuple(vel), self.eph_m,
                                                self.epv_m, c.satellites))
        pending = self._pending
        if not pending or pending[0].stamp_ns > stamps_ns[-1]:
            return []
        end_ns = stamps_ns[-1]
        n_out = 1
        while n_out < len(pending) and pending[n_out].stamp_ns <= end_ns:
            n_out += 1
        out_msgs: list[SensorMessage] = list(pending[:n_out])
        del pending[:n_out]
        return out_msgs

    def measure(self, x: FloatArray, x_dot: FloatArray) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        """Measured NED position (M, 3), ground velocity (M, 3) and which fixes survive dropout (M,)."""
        xa = _as_rows("x", x, 12)
        out, kept = self._measure(xa, _as_rows("x_dot", x_dot, 12, xa.shape[0]), 0, 1, xa.shape[0])
        return out[:, :3], out[:, 3:], kept

    def _measure(self, x: FloatArray, x_dot: FloatArray, row0: int, stride: int, count: int
                 ) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Position and velocity (count, 6) and survival (count,) from the rows ``row0 + i * stride``."""
        out = np.empty((count, 6))
        kept = np.empty(count, dtype=np.bool_)
        if count == 0:
            return out, kept
        c = self.config
        draws, pos = self._draws.claim(9 * count)
        u_drop, drop_pos = self._dropouts.claim(count)
        _gps_into(x, x_dot, row0, stride, draws, pos, self._white, self._gm_sigma, self._gm_b, -self._gm_a,
                  c.velocity_noise_m_s, self._gm_zi, u_drop, drop_pos, c.dropout_probability, out, kept)
        return out, kept


class Altimeter(_Sensor):
    """Ultrasonic range to flat ground (down = 0) along body +z: ``-down / (cos roll cos pitch)``."""

    def __init__(self, config: AltimeterConfig, physics_dt_s: float, seed_seq: np.random.SeedSequence) -> None:
        config.validate()
        super().__init__("altimeter", config.rate_hz, physics_dt_s)
        self.config = config
        noise_seq, dropout_seq = seed_seq.spawn(2)
        self._noise = normal_stream(np.random.default_rng(noise_seq))
        self._dropouts = uniform_stream(np.random.default_rng(dropout_seq))
        self._cos_max_tilt = math.cos(math.radians(config.max_tilt_deg))

    def sample_steps(self, first_step: int, x: FloatArray, x_dot: FloatArray, specific_force_body_m_s2: FloatArray,
                     stamps_ns: list[int]) -> list[SensorMessage]:
        """Range readings in this chunk (NaN: out of range, tilted or no echo)."""
        offset, count = self._start_chunk(first_step, x.shape[0])
        if count == 0:
            return []
        distance = self._measure(x, offset, self.decimation, count)
        lo, hi = self.config.min_range_m, self.config.max_range_m
        return [AltimeterSample(s, d, lo, hi) for s, d in
                zip(stamps_ns[offset::self.decimation], distance.tolist(), strict=True)]

    def measure(self, x: FloatArray) -> FloatArray:
        """Measured range (M,), m; NaN when out of range, tilted beyond ``max_tilt_deg`` or dropped out."""
        xa = _as_rows("x", x, 12)
        return self._measure(xa, 0, 1, xa.shape[0])

    def _measure(self, x: FloatArray, row0: int, stride: int, count: int) -> FloatArray:
        """Ranges (count,) from the rows ``row0 + i * stride``."""
        c = self.config
        out = np.empty(count)
        noise, pos = self._noise.claim(count)
        u_drop, drop_pos = self._dropouts.claim(count)
        _altimeter_into(x, row0, stride, noise, pos, u_drop, drop_pos, c.noise_m, c.dropout_probability,
                        self._cos_max_tilt, c.min_range_m, c.max_range_m, out)
        return out


class Magnetometer(_Sensor):
    """Body-frame magnetic field: ``R_world_bodyᵀ B_ned + hard iron + noise`` (see :class:`MagnetometerConfig`)."""

    def __init__(self, config: MagnetometerConfig, physics_dt_s: float, seed_seq: np.random.SeedSequence) -> None:
        config.validate()
        super().__init__("mag", config.rate_hz, physics_dt_s)
        self.config = config
        self._field_ned = config.field_ned_gauss
        self._hard_iron = np.asarray(config.hard_iron_frd_gauss, dtype=float)
        self._rng = np.random.default_rng(seed_seq)

    def sample_steps(self, first_step: int, x: FloatArray, x_dot: FloatArray, specific_force_body_m_s2: FloatArray,
                     stamps_ns: list[int]) -> list[SensorMessage]:
        """Magnetometer readings in this chunk (see :meth:`_Sensor.sample_steps`)."""
        offset, count = self._start_chunk(first_step, x.shape[0])
        if count == 0:
            return []
        field = self.measure(x[offset::self.decimation][:count])
        return [MagnetometerSample(s, (m[0], m[1], m[2])) for s, m in
                zip(stamps_ns[offset::self.decimation], field.tolist(), strict=True)]

    def measure(self, x: FloatArray) -> FloatArray:
        """Measured field (M, 3), body FRD, gauss, at the states ``x`` (M, 12)."""
        xa = _as_rows("x", x, 12)
        out = np.empty((xa.shape[0], 3))
        noise = self._rng.standard_normal((xa.shape[0], 3)) * self.config.noise_gauss
        for j, row in enumerate(xa):
            out[j] = R_world_body(row[9], row[10], row[11]).T @ self._field_ned + self._hard_iron + noise[j]
        return out


class SensorSuite:
    """All enabled sensors of the vehicle; merges their messages by stamp."""

    def __init__(self, config: SensorsConfig, home: HomeConfig, physics_dt_s: float, seed: int) -> None:
        config.validate()
        home.validate()
        require(seed >= 0, f"seed must be >= 0, got {seed}")
        self.config = config
        self.physics_dt_s = float(physics_dt_s)
        vicon_seq, imu_seq, gps_seq, alt_seq = np.random.SeedSequence([seed, _SENSOR_SEED_DOMAIN]).spawn(4)
        self.vicon = ViconSensor(config.vicon, physics_dt_s, vicon_seq) if config.vicon.enabled else None
        self.imu = ImuSensor(config.imu, physics_dt_s, imu_seq) if config.imu.enabled else None
        self.gps = GpsSensor(config.gps, home, physics_dt_s, gps_seq) if config.gps.enabled else None
        self.altimeter = Altimeter(config.altimeter, physics_dt_s, alt_seq) if config.altimeter.enabled else None
        # its own seed domain: the other sensors' draws are those of the suites before it had a magnetometer
        mag_seq = np.random.SeedSequence([seed, _SENSOR_SEED_DOMAIN, _MAG_SEED_DOMAIN])
        self.mag = Magnetometer(config.mag, physics_dt_s, mag_seq) if config.mag.enabled else None
        self._sensors: list[ViconSensor | ImuSensor | GpsSensor | Altimeter | Magnetometer] = [
            s for s in (self.vicon, self.imu, self.gps, self.altimeter, self.mag) if s is not None]

    def sample(self, step_index: ArrayLike, x: ArrayLike, x_dot: ArrayLike, specific_force_body_m_s2: ArrayLike,
               wind_ned_m_s: ArrayLike) -> list[SensorMessage]:
        """step_index (N,) int64: consecutive physics step numbers k; the state x[i] (N,12) holds at
        time k*physics_dt_s; x_dot[i] (N,12), specific_force_body_m_s2[i] (N,3) and wind (N,3) are
        the matching arrays. Returns the sensor messages produced in this chunk, ordered by stamp_ns
        (stamp = round(k*dt*1e9) for the measurement instant, plus latency for GPS; ties keep the
        order VICON, IMU, GPS, altimeter, magnetometer). Stateful across calls (biases, Gauss-Markov errors,
        occlusion runs, GPS latency buffer), chunk-size invariant."""
        k, xa, x_dot_a, sf, wind = _check_chunk(step_index, x, x_dot, specific_force_body_m_s2, wind_ned_m_s)
        if k.shape[0] == 0:
            return []
        return self.sample_steps(int(k[0]), xa, x_dot_a, sf, wind)

    def sample_steps(self, first_step: int, x: FloatArray, x_dot: FloatArray, specific_force_body_m_s2: FloatArray,
                     wind_ned_m_s: FloatArray) -> list[SensorMessage]:
        """:meth:`sample` for the steps ``first_step, first_step + 1, ...``, one row each (at least one)
        of C-contiguous float64 arrays: the fast path of :class:`plant_emulator.sim.PlantSimulator`."""
        n = x.shape[0]
        _check_shapes(n, x, x_dot, specific_force_body_m_s2, wind_ned_m_s)
        if n == 0:
            return []
        stamps = _step_stamps(first_step, n, self.physics_dt_s)
        merged: list[SensorMessage] = []
        for sensor in self._sensors:
            merged += sensor.sample_steps(first_step, x, x_dot, specific_force_body_m_s2, stamps)
        if len(self._sensors) > 1:
            merged.sort(key=_stamp_of)  # stable: ties keep the sensor order
        return merged
