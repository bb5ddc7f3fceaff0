"""Pose and velocity of the blimp from VICON markers: a rigid fit and a Kalman filter, pure.

:class:`ViconEstimator` turns :class:`blimp.wire.ViconMarkers` frames into
:class:`blimp.wire.StateEstimate` values. It reads no clock: every time comes from a message stamp.

Model. The hull carries markers at known body positions ``b_i`` (body FRD, relative to the centre
of volume, CV). A marker seen in the world is ``m_i = p + R_world_body b_i + noise``, where ``p``
is the CV position (world NED). So the offset of the marker centroid from the CV is part of the
measurement model and needs no special case.

* **Rigid fit** (:func:`fit_pose`): with three or more markers, the least-squares rotation and
  translation (Kabsch / Horn, SVD of the cross-covariance of the centred point sets) gives the pose
  of one frame. It initialises the filter and re-acquires it after a loss; with noise-free markers
  it is exact.
* **Kalman filter**: error state ``[δp, δv, δθ, δω, δb]`` (15), nominal state ``p, v`` (world
  NED), attitude quaternion, body rate ``ω`` and gyro bias ``b`` (body FRD; used only when IMU
  samples are given). Process model per axis: constant velocity (white acceleration, density
  ``accel_noise²``) and constant body rate (white angular acceleration). Each frame's markers update
  it jointly (an extended Kalman filter on the marker positions: the linearised, prior-weighted
  form of the same rigid fit). Numba-compiled kernels: about 20 µs per frame.
* **Two markers** (one occluded): position and two attitude DOF are measured; the rotation about
  the line through the two markers is not, and is kept from the prediction: the gain on that axis
  (angle and rate) is zeroed (a Schmidt "consider" update, Joseph-form covariance), so unmodelled
  translational acceleration cannot leak into it. Its variance (and the CV position variance it
  feeds through the lever arm) grows with the recent angular-acceleration level measured while all
  markers were seen (``degraded_correlation_time_s``): the estimate stays healthy and honest. The
  optional gyro (:meth:`ViconEstimator.update_imu`) holds that rotation through the occlusion.
* **Coasting**: with fewer than two usable markers the filter only predicts; the covariance grows
  and the estimate turns unhealthy ``coast_timeout_s`` after the last usable frame (or as soon as a
  position, velocity or attitude σ exceeds its limit). When three markers return after the
  timeout, the rigid fit re-initialises the pose (velocity and rate restart from the last estimate
  with their initial uncertainty) and health returns once the velocity has converged.
* **Rejection**: frames whose stamp is not newer than the last accepted one (out of order,
  duplicate) and malformed frames (names not matching, infinities) are dropped and counted; NaN
  markers are occluded. Outliers are found without the prediction first: a marker whose distances
  to the others disagree with the body geometry by more than ``rigid_tolerance_m`` (a jump of many
  σ) is not used. The remaining, mutually consistent markers are gated against the prediction
  (``gate_sigma``, Mahalanobis, 3 DOF per marker); if they disagree with it (a manoeuvre beyond the
  process model), the motion covariance is widened once and the update retried; if they still
  disagree for ``reacquire_frames`` frames, the prediction is what is wrong and the filter
  re-initialises from the rigid fit.

Wind is not observable from marker positions: the estimate reports NaN wind (controllers read it
as still air). Rates are the filter's body rates; velocities are ground velocities, world NED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Protocol

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from blimp.config import require
from blimp.frames import FloatArray, euler_from_quat
from blimp.vehicle import THESIS_VEHICLE, VehicleDescription, check_markers
from blimp.wire import ImuSample, StateEstimate, ViconMarkers

_NAN3 = (math.nan, math.nan, math.nan)


class _ViconLike(Protocol):
    """A simulated VICON's marker geometry and noise (the emulator's ``ViconConfig``; gcs may not import it)."""

    @property
    def marker_names(self) -> tuple[str, ...]: ...
    @property
    def marker_positions_frd_m(self) -> tuple[tuple[float, float, float], ...]: ...
    @property
    def noise_m(self) -> float: ...


@dataclass(frozen=True)
class ViconEstimatorConfig:
    """Marker geometry and filter tuning of :class:`ViconEstimator`. The geometry is the vehicle's
    (``[vehicle.markers]``, see :meth:`with_vehicle`); the defaults are the thesis blimp's."""

    marker_names: tuple[str, ...] = THESIS_VEHICLE.markers.names
    """Names of the markers the estimator uses, in the order of ``marker_positions_frd_m``."""
    marker_positions_frd_m: tuple[tuple[float, float, float], ...] = THESIS_VEHICLE.markers.positions_frd_m
    """Marker positions, body FRD relative to the centre of volume, m."""
    marker_noise_m: float = 0.001
    """Marker position noise per axis, 1σ, m (VICON: about a millimetre)."""
    accel_noise_m_s2_sqrt_hz: float = 0.05
    """Translational process noise: white acceleration, m/s²/√Hz, per NED axis."""
    angular_accel_noise_rad_s2_sqrt_hz: float = 0.02
    """Rotational process noise: white angular acceleration, rad/s²/√Hz, per body axis."""
    gyro_noise_rad_s: float = 0.003
    """White gyro noise per sample, 1σ, rad/s (used only when IMU samples are given to
    :meth:`ViconEstimator.update_imu`)."""
    gyro_bias_walk_rad_s2_sqrt_hz: float = 4e-5
    """Gyro bias random walk, rad/s²/√Hz."""
    initial_gyro_bias_std_rad_s: float = 0.01
    """Gyro bias σ at initialisation, rad/s."""
    gate_sigma: float = 6.0
    """Outlier gate: a marker further than this many σ (Mahalanobis, 3 DOF) from its prediction is rejected."""
    coast_timeout_s: float = 0.5
    """Unhealthy after this long without a frame with two usable markers, s."""
    max_position_std_m: float = 0.25
    """Unhealthy when any position σ exceeds this, m."""
    max_velocity_std_m_s: float = 0.2
    """Unhealthy when any velocity σ exceeds this (e.g. right after initialisation), m/s."""
    max_attitude_std_rad: float = 0.15
    """Unhealthy when any attitude σ exceeds this (a long occlusion during fast rotation), rad."""
    angular_accel_window_s: float = 2.0
    """Averaging time of the recent angular-acceleration level (measured during full updates), s."""
    degraded_correlation_time_s: float = 0.5
    """With a rotation DOF unmeasured, the angular process noise is the recent mean square angular
    acceleration times this correlation time (at least the tuned value), (rad/s²)² s."""
    initial_velocity_std_m_s: float = 0.5
    """Velocity σ on (re-)initialisation, m/s."""
    initial_rate_std_rad_s: float = 0.3
    """Body-rate σ on (re-)initialisation, rad/s."""
    rigid_tolerance_m: float = 0.01
    """Largest RMS residual of a rigid fit accepted for (re-)initialisation, m."""
    reacquire_frames: int = 5
    """Consecutive frames whose rigid-consistent markers disagree with the prediction before re-initialising."""
    manoeuvre_velocity_std_m_s: float = 0.05
    """Velocity σ added when a frame disagrees with the prediction (a manoeuvre beyond the model), m/s."""
    manoeuvre_attitude_std_rad: float = 0.005
    """Attitude σ added when a frame disagrees with the prediction, rad."""
    manoeuvre_rate_std_rad_s: float = 0.1
    """Body-rate σ added when a frame disagrees with the prediction, rad/s."""

    def validate(self) -> None:
        check_markers(self.marker_names, self.marker_positions_frd_m)
        for name in ("marker_noise_m", "accel_noise_m_s2_sqrt_hz", "angular_accel_noise_rad_s2_sqrt_hz",
                     "gyro_noise_rad_s", "gyro_bias_walk_rad_s2_sqrt_hz", "initial_gyro_bias_std_rad_s",
                     "gate_sigma", "coast_timeout_s", "max_position_std_m", "max_velocity_std_m_s",
                     "max_attitude_std_rad", "angular_accel_window_s", "degraded_correlation_time_s",
                     "initial_velocity_std_m_s", "initial_rate_std_rad_s", "rigid_tolerance_m",
                     "manoeuvre_velocity_std_m_s", "manoeuvre_attitude_std_rad", "manoeuvre_rate_std_rad_s"):
            value = getattr(self, name)
            require(math.isfinite(value) and value > 0.0, f"{name} must be > 0, got {value}")
        require(self.reacquire_frames >= 1, f"reacquire_frames must be >= 1, got {self.reacquire_frames}")

    @staticmethod
    def from_vicon(vicon: _ViconLike, **overrides: float) -> ViconEstimatorConfig:
        """The estimator matching a simulated VICON's configuration (geometry and noise): anything with
        ``marker_names``, ``marker_positions_frd_m`` and ``noise_m``, e.g. the emulator's ``ViconConfig``."""
        base = ViconEstimatorConfig(marker_names=vicon.marker_names,
                                    marker_positions_frd_m=vicon.marker_positions_frd_m,
                                    marker_noise_m=max(vicon.noise_m, 1e-5))
        return base if not overrides else ViconEstimatorConfig(**{**base.__dict__, **overrides})

    def with_vehicle(self, vehicle: VehicleDescription) -> ViconEstimatorConfig:
        """This tuning with the marker geometry of ``vehicle``."""
        return replace(self, marker_names=vehicle.markers.names,
                       marker_positions_frd_m=vehicle.markers.positions_frd_m)


@dataclass
class EstimatorStats:
    """Counters of what the estimator did with the frames it was given."""

    frames: int = 0
    """Frames passed to :meth:`ViconEstimator.update`."""
    updates_full: int = 0
    """Frames that updated the filter with three or more markers."""
    updates_two_markers: int = 0
    """Frames that updated the filter with exactly two markers (one rotation DOF from the prediction)."""
    coasted: int = 0
    """Frames with fewer than two usable markers (prediction only)."""
    all_occluded: int = 0
    """Frames in which no marker had a finite position (NaN frames; included in ``coasted``)."""
    rejected_stamp: int = 0
    """Frames dropped because their stamp was not newer than the last accepted one."""
    rejected_malformed: int = 0
    """Frames dropped because their marker list did not match the configuration or held infinities."""
    markers_gated: int = 0
    """Markers outside the innovation gate (their frame then does not update the filter)."""
    markers_rigid_outliers: int = 0
    """Markers rejected because their distances to the other markers do not match the body geometry."""
    frames_disagreeing: int = 0
    """Frames whose rigid-consistent markers disagreed with the prediction (covariance widened, retried)."""
    initialisations: int = 0
    """Times the pose was (re-)initialised from a rigid fit."""
    imu_used: int = 0
    """IMU samples whose gyro reading updated the filter."""
    imu_rejected: int = 0
    """IMU samples not used: before initialisation, older than the filter, non-finite or gated."""


@dataclass(frozen=True)
class PoseFit:
    """Result of :func:`fit_pose`."""

    R_world_body: FloatArray
    """Rotation body FRD → world NED."""
    position_ned_m: FloatArray
    """Position of the body origin (centre of volume), world NED, m."""
    rms_residual_m: float
    """RMS distance between the measured markers and the fitted ones, m."""


def fit_pose(body_m: ArrayLike, world_m: ArrayLike) -> PoseFit:
    """Least-squares rigid transform ``world ≈ R body + t`` of ≥ 3 non-collinear points (Kabsch / Horn).

    ``body_m`` and ``world_m`` are (N, 3). The centroids are matched first, so the offset of the
    marker centroid from the body origin is handled: ``t = c_world − R c_body``.
    """
    b = np.asarray(body_m, dtype=float)
    w = np.asarray(world_m, dtype=float)
    if b.shape != w.shape or b.ndim != 2 or b.shape[1] != 3 or b.shape[0] < 3:
        raise ValueError(f"fit_pose needs two (N>=3, 3) arrays of the same shape, got {b.shape} and {w.shape}")
    cb = b.mean(axis=0)
    cw = w.mean(axis=0)
    H = (b - cb).T @ (w - cw)
    U, _, Vt = np.linalg.svd(H)
    d = 1.0 if np.linalg.det(Vt.T @ U.T) >= 0.0 else -1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    t = cw - R @ cb
    res = w - (b @ R.T + t)
    return PoseFit(R, t, float(math.sqrt(float(np.mean(np.sum(res * res, axis=1))))))


# ----------------------------------------------------------------------------------------------
# Small rotation helpers (quaternions scalar first, rotating body vectors into the world)


def _quat_from_R(R: FloatArray) -> FloatArray:
    tr = float(np.trace(R))
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1e-300, 1.0 + R[i, i] - R[j, j] - R[k, k]))
        q = np.empty(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q /= np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


# ----------------------------------------------------------------------------------------------


@dataclass
class _FilterState:
    """Nominal state ``s = [p (3), v (3), q (4), ω (3), gyro bias (3)]``, error-state covariance ``P`` (15×15)."""

    t_ns: int
    s: FloatArray
    P: FloatArray = field(repr=False)

    def copy(self) -> _FilterState:
        return _FilterState(self.t_ns, self.s.copy(), self.P.copy())


N_ERR = 15
"""Error-state size: δp, δv (world NED), δθ, δω, δb_gyro (body FRD)."""

# ----------------------------------------------------------------------------------------------
# Compiled filter kernels (numba): about 5 µs per frame instead of 150 µs of small numpy calls.


@nb.njit(cache=True)
def _quat_mul_exp_into(q, rx, ry, rz):  # pragma: no cover - compiled
    """``q ← normalise(q ⊗ exp(r))`` for a body-frame rotation vector ``r``."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        bw, bx, by, bz = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
    else:
        sa = math.sin(0.5 * angle) / angle
        bw, bx, by, bz = math.cos(0.5 * angle), sa * rx, sa * ry, sa * rz
    aw, ax, ay, az = q[0], q[1], q[2], q[3]
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    n = math.sqrt(w * w + x * x + y * y + z * z)
    q[0], q[1], q[2], q[3] = w / n, x / n, y / n, z / n


@nb.njit(cache=True)
def _rot_world_body(q):  # pragma: no cover - compiled
    w, x, y, z = q[0], q[1], q[2], q[3]
    R = np.empty((3, 3))
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)
    return R


@nb.njit(cache=True)
def _propagate_into(s, P, dt, qa, qw, qb):  # pragma: no cover - compiled
    """Constant velocity, constant body rate and random-walk gyro bias over ``dt``; ``P ← F P Fᵀ + Q``.

    ``qa`` is the white-acceleration density (all NED axes), ``qw`` (3) the angular one per body axis.
    """
    for i in range(3):
        s[i] += s[3 + i] * dt
    _quat_mul_exp_into(s[6:10], s[10] * dt, s[11] * dt, s[12] * dt)
    F = np.eye(N_ERR)
    for i in range(3):
        F[i, 3 + i] = dt
        F[6 + i, 9 + i] = dt
    # attitude error transition: exp(-[ω dt ×])
    rx, ry, rz = -s[10] * dt, -s[11] * dt, -s[12] * dt
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2], K[1, 0], K[1, 2], K[2, 0], K[2, 1] = -rz, ry, rz, -rx, -ry, rx
    if angle < 1e-9:
        a, b = 1.0, 0.5
    else:
        a, b = math.sin(angle) / angle, (1.0 - math.cos(angle)) / (angle * angle)
    KK = K @ K
    for i in range(3):
        for j in range(3):
            F[6 + i, 6 + j] = (1.0 if i == j else 0.0) + a * K[i, j] + b * KK[i, j]
    Pn = F @ P @ F.T
    dt2, dt3 = dt * dt / 2.0, dt * dt * dt / 3.0
    for base in (0, 6):
        for i in range(3):
            q = qa if base == 0 else qw[i]
            ia, ib = base + i, base + 3 + i
            Pn[ia, ia] += q * dt3
            Pn[ia, ib] += q * dt2
            Pn[ib, ia] += q * dt2
            Pn[ib, ib] += q * dt
    for i in range(12, 15):
        Pn[i, i] += qb * dt
    P[:, :] = Pn


@nb.njit(cache=True)
def _correct_into(s, P, body, world, visible, sigma2, gate2):  # pragma: no cover - compiled
    """EKF update with the visible markers if all are inside the gate. Returns (markers used, markers gated)."""
    R = _rot_world_body(s[6:10])
    idx = np.flatnonzero(visible)
    k = idx.shape[0]
    H = np.zeros((3 * k, N_ERR))
    nu = np.empty(3 * k)
    for j in range(k):
        b = body[idx[j]]
        for r in range(3):
            H[3 * j + r, r] = 1.0
            # -R [b×]
            H[3 * j + r, 6] = -(R[r, 1] * b[2] - R[r, 2] * b[1])
            H[3 * j + r, 7] = -(R[r, 2] * b[0] - R[r, 0] * b[2])
            H[3 * j + r, 8] = -(R[r, 0] * b[1] - R[r, 1] * b[0])
            nu[3 * j + r] = world[idx[j], r] - (s[r] + R[r, 0] * b[0] + R[r, 1] * b[1] + R[r, 2] * b[2])
    PHt = P @ H.T
    S = H @ PHt
    for i in range(3 * k):
        S[i, i] += sigma2
    keep = np.zeros(k, dtype=np.bool_)
    used = 0
    for j in range(k):
        blk = np.ascontiguousarray(S[3 * j:3 * j + 3, 3 * j:3 * j + 3])
        e = nu[3 * j:3 * j + 3].copy()
        d2 = e @ np.linalg.solve(blk, e)
        if d2 <= gate2:
            keep[j] = True
            used += 1
    gated = k - used
    if gated:
        # the markers passed the rigid-body check, so a gated one means the prediction is off:
        # no partial update (it would pull the filter toward a wrong subset), the caller decides
        return 0, gated
    K = np.linalg.solve(S, PHt.T).T.copy()
    if k == 2:
        # Two markers leave the rotation about the line through them unobserved: keep it (and the
        # rate about it) from the prediction, i.e. no gain on that axis (a Schmidt "consider"
        # update; the Joseph form keeps P consistent for this gain).
        n0 = body[idx[1], 0] - body[idx[0], 0]
        n1 = body[idx[1], 1] - body[idx[0], 1]
        n2 = body[idx[1], 2] - body[idx[0], 2]
        nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        n = np.array([n0 / nn, n1 / nn, n2 / nn])
        for base in (6, 9):
            for c in range(K.shape[1]):
                d = n[0] * K[base, c] + n[1] * K[base + 1, c] + n[2] * K[base + 2, c]
                for i in range(3):
                    K[base + i, c] -= d * n[i]
    dx = K @ nu
    _inject(s, P, K, H, dx, sigma2)
    return used, gated


@nb.njit(cache=True)
def _inject(s, P, K, H, dx, r):  # pragma: no cover - compiled
    """Joseph-form covariance update (measurement noise ``r I``) and error injection into the nominal state."""
    IKH = np.eye(N_ERR) - K @ H
    Pn = IKH @ P @ IKH.T + r * (K @ K.T)
    for i in range(N_ERR):
        for j in range(N_ERR):
            P[i, j] = 0.5 * (Pn[i, j] + Pn[j, i])
    for i in range(6):
        s[i] += dx[i]
    _quat_mul_exp_into(s[6:10], dx[6], dx[7], dx[8])
    for i in range(6):
        s[10 + i] += dx[9 + i]


@nb.njit(cache=True)
def _gyro_correct_into(s, P, gyro, r, gate2):  # pragma: no cover - compiled
    """Update with a gyro reading ``z = ω + b + noise`` (noise variance ``r``). Returns False if gated."""
    H = np.zeros((3, N_ERR))
    nu = np.empty(3)
    for i in range(3):
        H[i, 9 + i] = 1.0
        H[i, 12 + i] = 1.0
        nu[i] = gyro[i] - s[10 + i] - s[13 + i]
    PHt = P @ H.T
    S = H @ PHt
    for i in range(3):
        S[i, i] += r
    if nu @ np.linalg.solve(S, nu) > gate2:
        return False
    K = np.linalg.solve(S, PHt.T).T.copy()
    _inject(s, P, K, H, K @ nu, r)
    return True


@nb.njit(cache=True)
def _rigid_inliers_into(world, body, visible, tol, out):  # pragma: no cover - compiled
    """``out[i]``: visible marker i agrees (distance within ``tol``) with at least one and at least
    half of the other visible markers."""
    m = world.shape[0]
    k = 0
    for i in range(m):
        if visible[i]:
            k += 1
    for i in range(m):
        out[i] = visible[i]
    if k < 2:
        return
    for i in range(m):
        if not visible[i]:
            continue
        agree = 0
        for j in range(m):
            if j == i or not visible[j]:
                continue
            dw = math.sqrt((world[i, 0] - world[j, 0]) ** 2 + (world[i, 1] - world[j, 1]) ** 2
                           + (world[i, 2] - world[j, 2]) ** 2)
            db = math.sqrt((body[i, 0] - body[j, 0]) ** 2 + (body[i, 1] - body[j, 1]) ** 2
                           + (body[i, 2] - body[j, 2]) ** 2)
            if abs(dw - db) <= tol:
                agree += 1
        out[i] = agree >= 1 and 2 * agree >= k - 1


@nb.njit(cache=True)
def _frame_into(world, body, tol, visible, inliers):  # pragma: no cover - compiled
    """One frame's markers ``world`` (K, 3, the configured order): (-1, -1) if a component is infinite (a malformed
    frame); else a marker with a NaN component is occluded (its row set to NaN), ``visible[i]``: marker i is not,
    ``inliers[i]``: it is visible and consistent with the body geometry (``_rigid_inliers_into``; markers whose
    distances to the others disagree by more than ``tol`` are outliers); returns (visible, inliers) counts."""
    m = world.shape[0]
    for i in range(m):
        for r in range(3):
            if np.isinf(world[i, r]):
                return -1, -1
    n_visible = 0
    for i in range(m):
        ok = np.isfinite(world[i, 0]) and np.isfinite(world[i, 1]) and np.isfinite(world[i, 2])
        if not ok:
            world[i, 0] = world[i, 1] = world[i, 2] = np.nan
        else:
            n_visible += 1
        visible[i] = ok
    _rigid_inliers_into(world, body, visible, tol, inliers)
    n_in = 0
    for i in range(m):
        if inliers[i]:
            n_in += 1
    return n_visible, n_in


_SAME_ORDER: list[int] = []
"""``ViconEstimator._index_cache``'s value for names in the configured order (no reordering)."""


class ViconEstimator:
    """Pose, ground velocity and body rates from VICON marker frames (see the module docstring).

    ``update(markers)`` ingests one frame and returns the estimate at its stamp (None when the frame
    was rejected or the filter is not yet initialised). ``estimate_at(stamp_ns)`` extrapolates
    without changing the filter; ``predict(stamp_ns)`` advances it (coasting without a frame).
    """

    source = "vicon"

    def __init__(self, config: ViconEstimatorConfig | None = None) -> None:
        config = config or ViconEstimatorConfig()
        config.validate()
        self.config = config
        self._body = np.asarray(config.marker_positions_frd_m, dtype=float)
        self._names = tuple(config.marker_names)
        self._index_cache: dict[tuple[str, ...], list[int] | None] = {}
        self._sigma2 = config.marker_noise_m**2
        self._qa = config.accel_noise_m_s2_sqrt_hz**2
        self._qw = np.full(3, config.angular_accel_noise_rad_s2_sqrt_hz**2)
        self._alpha2 = np.zeros(3)  # recent mean square angular acceleration per body axis, (rad/s²)²
        self._rate_ref: tuple[int, FloatArray] | None = None
        self._degraded = False
        self._gyro_ns: int | None = None
        self._gate2 = config.gate_sigma**2
        self._qb = config.gyro_bias_walk_rad_s2_sqrt_hz**2
        self._gyro_r = config.gyro_noise_rad_s**2
        c = config
        self._inflation = np.diag(np.concatenate([
            np.zeros(3), np.full(3, c.manoeuvre_velocity_std_m_s**2), np.full(3, c.manoeuvre_attitude_std_rad**2),
            np.full(3, c.manoeuvre_rate_std_rad_s**2), np.zeros(3)]))
        self._x: _FilterState | None = None
        self._last_good_ns: int | None = None
        self._last_stamp_ns: int | None = None
        self._gated_run = 0
        self.stats = EstimatorStats()

    # -- public API -------------------------------------------------------------------------------

    @property
    def initialised(self) -> bool:
        """True once a rigid fit has initialised the pose."""
        return self._x is not None

    @property
    def time_ns(self) -> int | None:
        """Stamp the filter has been advanced to (None before initialisation)."""
        return None if self._x is None else self._x.t_ns

    def reset(self) -> None:
        """Forget everything (counters too)."""
        self.__init__(self.config)  # type: ignore[misc]

    def update(self, markers: ViconMarkers) -> StateEstimate | None:
        """Ingest one frame; the estimate at its stamp, or None if it was rejected / not initialised."""
        if not self.ingest(markers):
            return None
        return self._estimate(self._x, markers.stamp_ns)  # type: ignore[arg-type]

    def ingest(self, markers: ViconMarkers) -> bool:
        """Like :meth:`update` without building the estimate: True when the frame was taken in."""
        self.stats.frames += 1
        stamp = markers.stamp_ns
        if self._last_stamp_ns is not None and stamp <= self._last_stamp_ns:
            self.stats.rejected_stamp += 1
            return False
        world = self._world_points(markers)
        if world is None:
            self.stats.rejected_malformed += 1
            return False
        # occluded rows to NaN, the visible and the mutually consistent markers (prediction-free), counted
        visible = np.empty(world.shape[0], dtype=np.bool_)
        inliers = np.empty(world.shape[0], dtype=np.bool_)
        n_visible, n_in = _frame_into(world, self._body, self.config.rigid_tolerance_m, visible, inliers)
        if n_visible < 0:  # an infinite coordinate: malformed
            self.stats.rejected_malformed += 1
            return False
        self._last_stamp_ns = stamp
        if n_visible == 0:
            self.stats.all_occluded += 1
        if n_in < n_visible:
            self.stats.markers_rigid_outliers += n_visible - n_in
        x = self._x
        if x is None or self._lost(stamp):
            if n_in >= 3 and self._initialise(stamp, world[inliers], self._body[inliers]):
                return True
            if x is None:
                return False
            # lost: only a rigid fit of three markers re-acquires; until then, coast
            self._degraded = True
            self._propagate(x, stamp)
            self.stats.coasted += 1
            return True
        self._degraded = n_in < 3
        self._propagate(x, stamp)
        if n_in < 2:
            self.stats.coasted += 1
            return True
        used = self._correct(x, world, inliers)
        if used < 2:
            # markers agree with the rigid body but not with the prediction: a manoeuvre beyond the
            # process model (or a wrong prediction). Widen the motion uncertainty and try once more.
            self.stats.frames_disagreeing += 1
            x.P += self._inflation
            used = self._correct(x, world, inliers)
        if used >= 3:
            self.stats.updates_full += 1
            self._track_angular_acceleration(x)
        elif used == 2:
            self.stats.updates_two_markers += 1
        if used >= 2:
            self._last_good_ns = stamp
            self._gated_run = 0
            return True
        # still no agreement: the prediction is wrong; coast, and re-initialise if it persists
        self.stats.coasted += 1
        self._gated_run += 1
        if self._gated_run >= self.config.reacquire_frames and n_in >= 3:
            self._initialise(stamp, world[inliers], self._body[inliers])
        return True

    def update_imu(self, sample: ImuSample) -> bool:
        """Optional: use a gyro reading for the body rates (bias estimated while markers are seen).

        Keeps the attitude through marker occlusions. Samples before initialisation or older than
        the filter are ignored (counted). Returns True when the sample was used.
        """
        x = self._x
        gyro = np.asarray(sample.gyro_frd_rad_s, dtype=float)
        if x is None or sample.stamp_ns < x.t_ns or not bool(np.isfinite(gyro).all()):
            self.stats.imu_rejected += 1
            return False
        self._propagate(x, sample.stamp_ns)
        self._gyro_ns = sample.stamp_ns
        if not _gyro_correct_into(x.s, x.P, gyro, self._gyro_r, self._gate2):
            self.stats.imu_rejected += 1
            return False
        self.stats.imu_used += 1
        return True

    def predict(self, stamp_ns: int) -> StateEstimate | None:
        """Advance the filter to ``stamp_ns`` without a measurement (None if not initialised)."""
        if self._x is None:
            return None
        if stamp_ns < self._x.t_ns:
            raise ValueError(f"cannot predict backwards: {stamp_ns} < {self._x.t_ns}")
        self._propagate(self._x, stamp_ns)
        return self._estimate(self._x, stamp_ns)

    def estimate_at(self, stamp_ns: int) -> StateEstimate | None:
        """The estimate extrapolated to ``stamp_ns`` (≥ the last frame), leaving the filter unchanged."""
        if self._x is None:
            return None
        if stamp_ns < self._x.t_ns:
            raise ValueError(f"cannot extrapolate backwards: {stamp_ns} < {self._x.t_ns}")
        copy = self._x.copy()
        self._propagate(copy, stamp_ns)
        return self._estimate(copy, stamp_ns)

    @property
    def covariance(self) -> FloatArray | None:
        """Error-state covariance (15×15: δp, δv world NED; δθ, δω, δb_gyro body FRD), None before initialisation."""
        return None if self._x is None else self._x.P.copy()

    # -- internals --------------------------------------------------------------------------------

    def _world_points(self, markers: ViconMarkers) -> FloatArray | None:
        """Marker positions in the configured order (not yet checked for NaN and infinities: :func:`_frame_into`),
        None for a malformed frame (names not matching, not three numbers a marker)."""
        names = markers.marker_names
        positions = markers.positions_ned_m
        if len(names) != len(positions):
            return None
        names = tuple(names)
        idx = self._index_cache.get(names)
        if idx is None and names not in self._index_cache:
            lookup = {n: i for i, n in enumerate(names)}
            idx = [lookup[n] for n in self._names] if all(n in lookup for n in self._names) else None
            if idx is not None and names == self._names:
                idx = _SAME_ORDER
            self._index_cache[names] = idx
        if idx is None:
            return None
        try:
            pts = np.array(positions if idx is _SAME_ORDER else [positions[i] for i in idx], dtype=float)
        except (TypeError, ValueError):
            return None
        if pts.shape != (len(self._names), 3):
            return None
        return pts

    def _lost(self, stamp_ns: int) -> bool:
        return self._last_good_ns is None or (stamp_ns - self._last_good_ns) * 1e-9 > self.config.coast_timeout_s

    def _initialise(self, stamp_ns: int, world: FloatArray, body: FloatArray) -> bool:
        fit = fit_pose(body, world)
        if fit.rms_residual_m > self.config.rigid_tolerance_m:
            return False
        c = self.config
        old = self._x
        if old is not None:
            self._propagate(old, stamp_ns)
        v = old.s[3:6].copy() if old is not None else np.zeros(3)
        w = old.s[10:13].copy() if old is not None else np.zeros(3)
        bias = old.s[13:16].copy() if old is not None else np.zeros(3)
        bias_var = (float(old.P[12:15, 12:15].diagonal().max()) if old is not None
                    else c.initial_gyro_bias_std_rad_s**2)
        # initial pose uncertainty: the fit's own (σ/√N on position, σ/baseline on attitude), inflated
        spread = float(np.sqrt(np.mean(np.sum((body - body.mean(axis=0)) ** 2, axis=1))))
        pos_var = 4.0 * self._sigma2
        att_var = 4.0 * self._sigma2 / max(spread, 0.05) ** 2
        P = np.zeros((N_ERR, N_ERR))
        P[0:3, 0:3] = np.eye(3) * (pos_var + att_var * float(body.mean(axis=0) @ body.mean(axis=0)))
        P[3:6, 3:6] = np.eye(3) * c.initial_velocity_std_m_s**2
        P[6:9, 6:9] = np.eye(3) * att_var
        P[9:12, 9:12] = np.eye(3) * c.initial_rate_std_rad_s**2
        P[12:15, 12:15] = np.eye(3) * bias_var
        nominal = np.concatenate([fit.position_ned_m, v, _quat_from_R(fit.R_world_body), w, bias])
        self._x = _FilterState(stamp_ns, nominal, P)
        self._last_good_ns = stamp_ns
        self._gated_run = 0
        self.stats.initialisations += 1
        return True

    def _propagate(self, x: _FilterState, stamp_ns: int) -> None:
        dt = (stamp_ns - x.t_ns) * 1e-9
        if dt > 0.0:
            _propagate_into(x.s, x.P, dt, self._qa, self._rotation_noise(stamp_ns), self._qb)
            x.t_ns = stamp_ns

    def _rotation_noise(self, stamp_ns: int) -> FloatArray:
        """Angular process noise per body axis: the tuned value, or, while some rotation is not
        measured (fewer than three markers, no gyro), the recent angular-acceleration level × its
        correlation time, so that the covariance of the extrapolated rotation stays honest."""
        gyro = self._gyro_ns is not None and (stamp_ns - self._gyro_ns) * 1e-9 <= self.config.coast_timeout_s
        if not self._degraded or gyro:
            return self._qw
        return np.maximum(self._qw, self._alpha2 * self.config.degraded_correlation_time_s)

    def _track_angular_acceleration(self, x: _FilterState) -> None:
        """Exponentially weighted mean square of the body angular acceleration (from full updates)."""
        w = x.s[10:13]
        ref = self._rate_ref
        if ref is None:
            self._rate_ref = (x.t_ns, w.copy())
            return
        dt = (x.t_ns - ref[0]) * 1e-9
        if dt < 0.1:  # differences over ≥ 0.1 s keep the rate noise out of the estimate
            return
        if dt <= 1.0:
            a = (w - ref[1]) / dt
            beta = min(1.0, dt / self.config.angular_accel_window_s)
            self._alpha2 = (1.0 - beta) * self._alpha2 + beta * a * a
        self._rate_ref = (x.t_ns, w.copy())

    def _correct(self, x: _FilterState, world: FloatArray, visible: NDArray[np.bool_]) -> int:
        """Joint update with the visible markers that pass the gate; returns how many were used."""
        used, gated = _correct_into(x.s, x.P, self._body, world, visible, self._sigma2, self._gate2)
        self.stats.markers_gated += int(gated)
        return int(used)

    def _healthy(self, d: list[float], stamp_ns: int) -> bool:
        """Health of an estimate at ``stamp_ns`` whose covariance diagonal is ``d``."""
        c = self.config
        return (self._last_good_ns is not None
                and (stamp_ns - self._last_good_ns) * 1e-9 <= c.coast_timeout_s
                and max(d[0], d[1], d[2]) <= c.max_position_std_m**2
                and max(d[3], d[4], d[5]) <= c.max_velocity_std_m_s**2
                and max(d[6], d[7], d[8]) <= c.max_attitude_std_rad**2)

    def ingest_healthy(self, markers: ViconMarkers) -> bool | None:
        """:meth:`ingest` and the health :meth:`update`'s estimate would have, without building it
        (the ground station's per-frame path: it reads the estimate only at its ticks). None: the frame
        was rejected or the filter is not initialised."""
        if not self.ingest(markers):
            return None
        return self._healthy(self._x.P.diagonal().tolist(), markers.stamp_ns)  # type: ignore[union-attr]

    def _estimate(self, x: _FilterState, stamp_ns: int) -> StateEstimate:
        d = x.P.diagonal().tolist()
        pos_std = (math.sqrt(max(d[0], 0.0)), math.sqrt(max(d[1], 0.0)), math.sqrt(max(d[2], 0.0)))
        healthy = self._healthy(d, stamp_ns)
        a = x.s.tolist()
        return StateEstimate(stamp_ns, (a[0], a[1], a[2]), (a[3], a[4], a[5]), euler_from_quat(a[6:10]),
                             (a[10], a[11], a[12]), _NAN3, pos_std, healthy, self.source)
