"""The pure plant: model + actuators + wind + sensors, advanced in chunks of physics steps.

No sockets and no clock: the caller says how many steps to advance and with which force command,
and gets back the truth trajectory and the sensor messages produced. The vehicle endpoint
(``plant_emulator.vehicle``) drives it in real time or lockstep; the benchmark drives it flat out.

One :meth:`PlantSimulator.advance` is a handful of compiled calls (wind, model, floor, one per
sensor) plus building the messages, so its cost depends little on the number of steps: at 100 Hz
physics a 0.1 s control period costs some tens of microseconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np
from numpy.typing import ArrayLike

from blimp.config import require
from blimp.frames import FloatArray, R_world_body
from blimp.model import N_STATES, AirshipModel
from blimp.params import THESIS_BLIMP, AirshipParams
from blimp.wire import SensorMessage
from plant_emulator.sensors import HomeConfig, SensorsConfig, SensorSuite
from plant_emulator.wind import WindConfig, WindModel


@dataclass(frozen=True)
class PlantConfig:
    """What the emulated vehicle is: airframe, physics rate, wind, sensors, start state."""

    physics_rate_hz: float = 100.0
    """Integration rate of the nonlinear model, Hz."""
    seed: int = 1
    """Seed of every random process (wind, sensor noise); same seed, same flight."""
    initial_altitude_m: float = 0.0
    """Altitude of the centre of volume above home at start, m (0: resting on the ground)."""
    initial_yaw_deg: float = 0.0
    """Heading at start, degrees from north."""
    wind: WindConfig = field(default_factory=WindConfig)
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    home: HomeConfig = field(default_factory=HomeConfig)

    def validate(self) -> None:
        require(10.0 <= self.physics_rate_hz <= 2000.0,
                f"physics_rate_hz must be in [10, 2000], got {self.physics_rate_hz}")
        require(self.initial_altitude_m >= 0.0, f"initial_altitude_m must be >= 0, got {self.initial_altitude_m}")


@dataclass(frozen=True)
class SimChunk:
    """What happened during one :meth:`PlantSimulator.advance` call (arrays over its N steps)."""

    t_s: FloatArray
    """Time at the end of each step, s."""
    x: FloatArray
    """True state after each step, (N, 12)."""
    force_body_n: FloatArray
    """Force the motors applied during each step, (N, 3)."""
    wind_ned_m_s: FloatArray
    """Wind during each step, (N, 3)."""
    messages: list[SensorMessage]
    """Sensor messages produced, ordered by stamp."""


@nb.njit(cache=True)
def _finish_chunk(state0, x, first_step, dt, x_start, t_end, wind):  # pragma: no cover - compiled
    """Bookkeeping of one chunk, in place: the floor applied to ``x``, then ``x_start[i]`` = state at the
    start of step ``i`` (``state0``, then ``x[i - 1]`` as the floor left it), ``t_end[i]`` = time at its end.
    Returns whether the last step ended on the floor (ground contact).

    The floor at down = 0 holds what rests on it (the hull is held on the floor, as a handler or a mast
    holds a blimp until it lifts off): no penetration, no bounce, no roll or pitch, and no motion over the
    ground. Its position and heading stay where it touched (or where the chunk began, when it began on the
    floor) and its air-relative velocity is minus the wind in the body frame, so its ground velocity is
    zero. It is free again once it rises above the floor."""
    n, n_states = x.shape
    contact = False
    pinned = state0[8] >= 0.0
    pin_n, pin_e, pin_yaw = state0[6], state0[7], state0[11]
    for i in range(n):
        t_end[i] = (first_step + i + 1) * dt
        if x[i, 8] >= 0.0 and (pinned or x[i, 8] > 0.0):
            if not pinned:
                pinned = True
                pin_n, pin_e, pin_yaw = x[i, 6], x[i, 7], x[i, 11]
            x[i, 6] = pin_n
            x[i, 7] = pin_e
            x[i, 8] = 0.0
            x[i, 9] = 0.0
            x[i, 10] = 0.0
            x[i, 11] = pin_yaw
            c = math.cos(pin_yaw)
            s = math.sin(pin_yaw)
            # body velocity through the air = R(yaw)^T (0 - wind): at rest over the ground
            x[i, 0] = -(c * wind[i, 0] + s * wind[i, 1])
            x[i, 1] = -(-s * wind[i, 0] + c * wind[i, 1])
            x[i, 2] = -wind[i, 2]
            for j in range(3, 6):
                x[i, j] = 0.0
            contact = True
        else:
            pinned = False
            contact = False
    for j in range(n_states):
        x_start[0, j] = state0[j]
    for i in range(1, n):
        for j in range(n_states):
            x_start[i, j] = x[i - 1, j]
    return contact


def _rotation_vector(R: FloatArray) -> FloatArray:
    """log(R): the rotation vector (axis times angle, rad) of the rotation matrix ``R``."""
    cos_a = min(1.0, max(-1.0, 0.5 * (float(np.trace(R)) - 1.0)))
    angle = math.acos(cos_a)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-9:
        return 0.5 * v
    if math.pi - angle < 1e-3:  # about half a turn: the axis from the symmetric part (R + I)/2 ≈ a aᵀ
        B = 0.5 * (R + np.eye(3))
        i = int(np.argmax(np.diag(B)))
        axis = B[:, i] / math.sqrt(max(B[i, i], 1e-12))
        if float(axis @ v) < 0.0:  # the skew part's sign, where there is one
            axis = -axis
        return angle * axis / float(np.linalg.norm(axis))
    return angle / (2.0 * math.sin(angle)) * v


def _hold_on_floor(x: FloatArray, wind_ned_m_s: FloatArray) -> None:
    """In place: ``x`` at rest over the floor (level, no rates, air-relative velocity minus the wind)."""
    c, s = math.cos(x[11]), math.sin(x[11])
    w = wind_ned_m_s
    x[0], x[1], x[2] = -(c * w[0] + s * w[1]), -(-s * w[0] + c * w[1]), -w[2]
    x[3:6] = 0.0
    x[8] = 0.0
    x[9] = x[10] = 0.0


class PlantSimulator:
    """The emulated blimp as a pure, deterministic object."""

    def __init__(self, config: PlantConfig = PlantConfig(), params: AirshipParams = THESIS_BLIMP) -> None:
        config.validate()
        self.config = config
        self.model = AirshipModel(params)
        self.dt_s = 1.0 / config.physics_rate_hz
        self.wind = WindModel(config.wind, self.dt_s, config.seed)
        self.sensors = SensorSuite(config.sensors, config.home, self.dt_s, config.seed)
        self.step_index = 0
        x0 = np.zeros(N_STATES)
        x0[8] = -config.initial_altitude_m
        x0[11] = np.radians(config.initial_yaw_deg)
        self.state = x0
        self.motor_force_body_n = np.zeros(3)
        self.ground_contact = config.initial_altitude_m <= 0.0
        self._cmd = np.zeros((0, 3))

    @property
    def t_s(self) -> float:
        """Simulated time, s."""
        return self.step_index * self.dt_s

    @property
    def t_ns(self) -> int:
        """Simulated time, ns (exact: derived from the step counter)."""
        return round(self.step_index * self.dt_s * 1e9)

    def advance(self, cmd_body_n: ArrayLike, n_steps: int = 1) -> SimChunk:
        """Hold the force command for ``n_steps`` physics steps; return truth and sensor output."""
        if n_steps < 1:
            raise ValueError(f"n_steps must be >= 1, got {n_steps}")
        cmd = np.asarray(cmd_body_n, dtype=float).reshape(3)
        if self._cmd.shape[0] != n_steps:
            self._cmd = np.empty((n_steps, 3))
        self._cmd[:] = cmd
        first = self.step_index
        wind, wind_acc = self.wind.sample_steps(first, n_steps)
        if self.ground_contact:  # held on the floor: the chunk starts at rest over the ground
            _hold_on_floor(self.state, wind[0])
        traj = self.model.simulate(self.state, self._cmd, self.dt_s, motor_force0_n=self.motor_force_body_n,
                                   wind_ned_m_s=wind, wind_acc_ned_m_s2=wind_acc)
        x = traj.x
        # sensors see each step's start state, where x_dot and the specific force were evaluated;
        # the floor (a hull resting on it is held there) is applied to x after the chunk
        x_start = np.empty_like(x)
        t_end_s = np.empty(n_steps)
        self.ground_contact = _finish_chunk(self.state, x, first, self.dt_s, x_start, t_end_s, wind)
        self.state = x[-1].copy()
        self.motor_force_body_n = traj.force_body_n[-1].copy()
        self.step_index += n_steps
        levelled = (x[:, 8] >= 0.0) & (np.abs(x_start[:, 9:11]).max(axis=1) > 0.0)
        for i in np.flatnonzero(levelled):  # the floor levelled a landing hull in this step: its gyro sees the
            # rotation (start attitude -> the floor's), as a real hull's does, instead of an attitude jump it
            # never measured (the GPS/IMU estimate then flew on a 30-70 degree tilt error)
            dR = R_world_body(*x_start[i, 9:12]).T @ R_world_body(*x[i, 9:12])
            x_start[i, 3:6] = _rotation_vector(dR) / self.dt_s
        sf = traj.specific_force_body_m_s2
        on_floor = x_start[:, 8] >= 0.0
        if on_floor.any():  # a hull held on the floor is at rest: its accelerometer reads gravity alone (level),
            g = self.model.params.gravity_m_s2  # unless the free motion is up, off the floor (lift-off)
            held = on_floor & (sf[:, 2] + g >= 0.0)
            sf[held] = (0.0, 0.0, -g)
        messages = self.sensors.sample_steps(first, x_start, traj.x_dot, sf, wind)
        return SimChunk(t_end_s, x, traj.force_body_n, wind, messages)
