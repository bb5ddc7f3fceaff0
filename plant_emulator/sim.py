"""The pure plant: model + actuators + wind + sensors, advanced in chunks of physics steps.

No sockets and no clock: the caller says how many steps to advance and with which force command,
and gets back the truth trajectory and the sensor messages produced. The vehicle endpoint
(``plant_emulator.vehicle``) drives it in real time or lockstep; the benchmark drives it flat out.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from blimp.config import require
from blimp.frames import FloatArray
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
        k = self.step_index + np.arange(n_steps, dtype=np.int64)
        wind, wind_acc = self.wind.sample(k * self.dt_s)
        traj = self.model.simulate(self.state, self._cmd, self.dt_s, motor_force0_n=self.motor_force_body_n,
                                   wind_ned_m_s=wind, wind_acc_ned_m_s2=wind_acc)
        x = traj.x
        # sensors see each step's start state, where x_dot and the specific force were evaluated
        x_start = np.vstack([self.state[None, :], x[:-1]])
        self._apply_ground(x)
        self.state = x[-1].copy()
        self.motor_force_body_n = traj.force_body_n[-1].copy()
        self.step_index += n_steps
        messages = self.sensors.sample(k, x_start, traj.x_dot, traj.specific_force_body_m_s2, wind)
        t_end_s = (k + 1).astype(np.float64) * self.dt_s
        return SimChunk(t_end_s, x, traj.force_body_n, wind, messages)

    def _apply_ground(self, x: FloatArray) -> None:
        """The floor at down = 0: a hull resting on it stays there (no penetration, no bounce)."""
        below = x[:, 8] > 0.0
        self.ground_contact = bool(below[-1])
        if below.any():
            x[below, 8] = 0.0
            # velocity into the ground and the rotation are absorbed by the floor
            x[below, 0:6] = np.where(x[below, 2:3] > 0.0, 0.0, x[below, 0:6])
            x[below, 9:11] = 0.0
