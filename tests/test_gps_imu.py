"""The outdoor GPS/IMU/altimeter filter on the emulator's own sensor models (truth known)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from blimp import wire
from blimp.frames import R_world_body
from blimp.linearize import hover_trim
from blimp.model import AirshipModel
from gcs.gps_imu import GpsImuConfig, GpsImuEstimator
from plant_emulator.sim import PlantConfig, PlantSimulator


def _fly(seconds: float, seed: int = 3, gps_jump_at_s: float | None = None, gps_gap_s: tuple[float, float] | None = None
         ) -> tuple[GpsImuEstimator, list[tuple[float, np.ndarray, np.ndarray, wire.StateEstimate]]]:
    """Hover at 3 m, then push forward and back; feed the filter the sensor stream (attitude from truth,
    as the vehicle's ATTITUDE carries it). Returns the filter and (t, true pos, true ground vel, estimate)."""
    sim = PlantSimulator(PlantConfig(initial_altitude_m=3.0, seed=seed))
    model = AirshipModel()
    trim_force = np.asarray(hover_trim(model, 3.0).u)
    est = GpsImuEstimator(GpsImuConfig())
    rows = []
    for k in range(round(seconds * 10)):
        t = k * 0.1
        x = sim.state
        alt_err = 3.0 - (-x[8])
        cmd = trim_force + np.array([1.0 if 10 <= t < 25 else (-1.0 if 25 <= t < 40 else 0.0), 0.0,
                                     -np.clip(0.8 * alt_err - 1.5 * 0.0, -2, 2)])
        chunk = sim.advance(cmd, 10)
        for m in chunk.messages:
            if isinstance(m, wire.ImuSample):
                i = min(int(np.searchsorted(chunk.t_s, m.stamp_ns * 1e-9 - 1e-6)), len(chunk.x) - 1)
                xs = chunk.x[i]
                est.update_attitude(wire.VehicleAttitude(m.stamp_ns, (xs[9], xs[10], xs[11]), (xs[3], xs[4], xs[5])))
                est.update_imu(m)
            elif isinstance(m, wire.GpsFix):
                t_fix = m.valid_at_ns * 1e-9
                if gps_gap_s and gps_gap_s[0] <= t_fix < gps_gap_s[1]:
                    continue
                if gps_jump_at_s is not None and abs(t_fix - gps_jump_at_s) < 0.1:
                    m = dataclasses.replace(m, lat_deg=m.lat_deg + 30.0 / 6378137.0 * 180 / math.pi)
                est.update_gps(m)
            elif isinstance(m, wire.AltimeterSample):
                est.update_altimeter(m)
        e = est.estimate(sim.t_ns)
        if e is not None:
            xe = sim.state
            v_ground = R_world_body(xe[9], xe[10], xe[11]) @ xe[0:3] + chunk.wind_ned_m_s[-1]
            rows.append((sim.t_s, xe[6:9].copy(), v_ground, e))
    return est, rows


def _errors(rows: list, t_from: float) -> tuple[float, float, float]:
    sel = [r for r in rows if r[0] >= t_from]
    dp = np.array([np.asarray(r[3].position_ned_m) - r[1] for r in sel])
    dv = np.array([np.asarray(r[3].velocity_ned_m_s) - r[2] for r in sel])
    return (float(np.sqrt(np.mean(np.sum(dp[:, :2] ** 2, axis=1)))), float(np.sqrt(np.mean(dp[:, 2] ** 2))),
            float(np.sqrt(np.mean(np.sum(dv ** 2, axis=1)))))


def test_tracks_a_flight_to_gps_accuracy_and_altitude_to_centimetres() -> None:
    est, rows = _fly(50.0)
    horiz, vert, vel = _errors(rows, 5.0)
    moved = max(abs(r[1][0]) for r in rows)
    assert moved > 3.0  # the hull really flew forward and back
    assert horiz < 2.5, horiz  # GPS: 1 m white + 1.5 m slowly wandering per axis
    assert vert < 0.1, vert  # the altimeter (1 cm) carries it; tilted beyond 30° it drops out and the IMU coasts
    assert vel < 0.25, vel
    assert est.stats.gps_used > 200 and est.stats.altimeter_used > 300
    assert all(r[3].healthy for r in rows if r[0] > 2.0)
    std = rows[-1][3].position_std_m
    assert 0.3 < std[0] < 3.0 and std[2] < 0.1  # reported covariance agrees with the errors' size


def test_a_gps_jump_is_refused_and_a_gap_coasts_then_reports_unhealthy() -> None:
    est, rows = _fly(40.0, gps_jump_at_s=20.0, gps_gap_s=(28.0, 34.0))
    assert est.stats.gps_refused >= 1 and "GPS innovation" in est.stats.last_refusal
    near_jump = [r for r in rows if 20.0 <= r[0] <= 21.0]
    assert max(abs(r[3].position_ned_m[0] - r[1][0]) for r in near_jump) < 4.0  # not pulled 30 m north
    in_gap = [r for r in rows if 31.0 <= r[0] <= 34.0]
    assert in_gap and not any(r[3].healthy for r in in_gap)  # stale GPS flagged
    assert in_gap[-1][3].position_std_m[0] > rows[[r[0] for r in rows].index(in_gap[0][0])][3].position_std_m[0] * 0.99
    after = [r for r in rows if r[0] >= 36.0]
    assert after and all(r[3].healthy for r in after)  # recovers when fixes return
    assert max(abs(r[3].position_ned_m[0] - r[1][0]) for r in after) < 4.0


def test_bad_config_names_the_key() -> None:
    with pytest.raises(ValueError, match="gate_nis"):
        GpsImuEstimator(GpsImuConfig(gate_nis=-1.0))
    with pytest.raises(ValueError, match="gps_position_sigma_m"):
        GpsImuEstimator(GpsImuConfig(gps_position_sigma_m=(1.0, 0.0, 1.0)))
