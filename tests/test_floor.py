"""The floor holds a resting hull in wind until it lifts off (plant_emulator.sim._finish_chunk)."""

from __future__ import annotations

import numpy as np
import pytest

from blimp.frames import R_world_body
from blimp.linearize import hover_trim
from blimp.model import AirshipModel
from blimp.params import THESIS_BLIMP
from plant_emulator.sim import PlantConfig, PlantSimulator
from plant_emulator.wind import WindConfig


def _ground_velocity(sim: PlantSimulator, wind: np.ndarray) -> np.ndarray:
    x = sim.state
    return R_world_body(x[9], x[10], x[11]) @ x[0:3] + wind


@pytest.mark.parametrize("wind", [(0.0, -1.5, 0.0), (-1.5, 0.0, 0.0), (2.0, 2.0, 0.0)])
def test_resting_hull_does_not_slide_in_wind(wind: tuple[float, float, float]) -> None:
    sim = PlantSimulator(PlantConfig(seed=3, initial_yaw_deg=20.0,
                                     wind=WindConfig(steady_ned_m_s=wind, turbulence_sigma_m_s=0.3)))
    assert sim.ground_contact
    for _ in range(600):  # 60 s with the motors off
        chunk = sim.advance(np.zeros(3), 10)
        assert sim.ground_contact
    x = sim.state
    assert np.abs(x[6:9]).max() == 0.0  # not a millimetre over the floor
    assert x[11] == pytest.approx(np.radians(20.0), abs=1e-12)
    assert np.abs(_ground_velocity(sim, chunk.wind_ned_m_s[-1])).max() < 1e-9
    assert np.abs(x[3:6]).max() == 0.0


def test_hull_lifts_off_and_is_free_in_the_air() -> None:
    wind = np.array([0.0, -1.5, 0.0])
    sim = PlantSimulator(PlantConfig(seed=3, wind=WindConfig(steady_ned_m_s=tuple(wind))))
    trim = np.asarray(hover_trim(AirshipModel(THESIS_BLIMP)).u, dtype=float)
    lift = trim + np.array([0.0, 0.0, -1.0])  # 1 N more up than the hover trim
    for _ in range(100):
        sim.advance(lift, 10)
        if not sim.ground_contact and sim.state[8] < -0.5:
            break
    assert not sim.ground_contact and sim.state[8] < -0.5, "the hull did not lift off"
    for _ in range(20):  # in the air the wind carries it
        sim.advance(trim, 10)
    assert sim.state[7] < -0.3  # drifting west with the wind from the east


def test_a_landing_hull_levelled_by_the_floor_is_seen_by_its_gyro() -> None:
    """The floor levels a tilted hull that touches down within one step; the gyro must see that rotation (as a
    real hull's does), or an estimator integrating it carries the touch-down tilt as an error into the next
    flight (the GPS/IMU estimate flew on 30-70 degrees of tilt error after bounces in outdoor campaigns)."""
    from blimp.wire import ImuSample

    sim = PlantSimulator(PlantConfig(seed=3))
    sim.state[8] = -0.3  # 0.3 m up, pitched 25 deg and rolled 15 deg, sinking
    sim.state[9], sim.state[10] = np.radians(15.0), np.radians(25.0)
    sim.state[2] = 0.5
    sim.ground_contact = False
    R = R_world_body(*sim.state[9:12])
    for _ in range(300):  # 3 s: it sinks, touches down and is levelled
        for m in sim.advance(np.zeros(3), 1).messages:
            if isinstance(m, ImuSample):
                w = np.asarray(m.gyro_frd_rad_s) - sim.sensors.imu.gyro_bias_rad_s  # type: ignore[union-attr]
                angle = float(np.linalg.norm(w)) * sim.dt_s
                if angle > 0:
                    k = w / np.linalg.norm(w)
                    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
                    R = R @ (np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K)
    assert sim.ground_contact and sim.state[9] == 0.0 and sim.state[10] == 0.0
    tilt = np.degrees(np.arccos(np.clip(R[2, 2], -1.0, 1.0)))
    assert tilt < 1.0, f"the gyro integrated to {tilt:.1f} deg of tilt on a level hull"
