"""The pure station in closed loop with the emulated plant (in-process, simulated time): arming, flight,
arrival, switching, stale VICON -> hold -> failsafe, estop, replay, overrun fallback, Foxglove, config."""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from blimp.config import ConfigError
from blimp.geodesy import ned_to_geodetic
from blimp.wire import (
    ForceCommand,
    HomePosition,
    NedOrigin,
    OperatorCommand,
    OperatorTargets,
    Reference,
    StateEstimate,
    SupervisorStatus,
    VehicleCommand,
    VehicleStatus,
    ViconMarkers,
)
from controllers.registry import build_controller
from gcs import foxglove
from gcs.gps_estimator import GpsImuConfig
from gcs.station import GcsConfig, Station, load_config, make_station
from plant_emulator.sim import PlantConfig, PlantSimulator

T = 100_000_000  # control period, ns
REPO = Path(__file__).resolve().parents[1]


class Flight:
    """Plant + station in lockstep (the process's sim clock): VICON frames, a vehicle that obeys orders."""

    def __init__(self, controllers: tuple[str, ...] = ("pid",), stopwatch: Any = None, yaw_deg: float = 0.0,
                 **cfg: Any) -> None:
        config = GcsConfig(controllers=controllers, controller=controllers[0], **cfg)
        built = {n: build_controller(n) for n in controllers}
        self.st: Station = make_station(config, stopwatch=stopwatch, controllers=built)
        self.sim = PlantSimulator(PlantConfig(seed=2, initial_yaw_deg=yaw_deg))
        self.armed = False
        self.force = np.zeros(3)
        self.k = 0
        self.vicon = True
        self.replay = False
        self.out: list[tuple[int, str, Any]] = []

    def now(self) -> int:
        return self.k * T

    def handle(self, outs: list[tuple[str, Any]]) -> list[tuple[str, Any]]:
        for topic, msg in outs:
            self.out.append((self.now(), topic, msg))
            if topic == VehicleCommand.TOPIC:
                self.armed = msg.action == "arm"
            elif topic == ForceCommand.TOPIC:
                self.force = np.asarray(msg.force_body_n)
        return outs

    def command(self, action: str, argument: str = "", operator: str = "op") -> list[tuple[str, Any]]:
        return self.handle(self.st.on_command(OperatorCommand(self.now(), operator, action, argument), self.now()))

    def targets(self, points: list[tuple[float, float, float]], yaws: list[float]) -> None:
        self.handle(self.st.on_targets(OperatorTargets(self.now(), "op", "replace", tuple(points), tuple(yaws)),
                                       self.now()))

    def run(self, seconds: float) -> None:
        if self.k == 0:  # the vehicle's home, as the bridge hands it on (vehicle/home)
            h = self.sim.config.home
            self.st.on_home(HomePosition(0, h.lat_deg, h.lon_deg, h.alt_m), 0)
        for _ in range(round(seconds * 10)):
            chunk = self.sim.advance(self.force if self.armed else np.zeros(3), 10)
            self.k += 1
            if self.vicon:
                for m in chunk.messages:
                    self.st.on_sensor(m, m.stamp_ns, self.replay)
            status = VehicleStatus(self.now(), True, 0.1, self.armed, 4, False, math.nan, math.nan, "", 0, 0, False)
            self.st.on_vehicle_status(status, self.now())
            self.handle(self.st.tick(self.now()))

    def of(self, cls: type, since_ns: int = 0) -> list[Any]:
        return [m for t, topic, m in self.out if isinstance(m, cls) and t >= since_ns]

    def status(self) -> SupervisorStatus:
        return self.of(SupervisorStatus)[-1]

    def arm(self, points: list[tuple[float, float, float]] | None = None, yaws: list[float] | None = None) -> None:
        self.run(1.0)  # estimator converges
        self.command("take_lock")
        if points:
            self.targets(points, yaws or [math.nan] * len(points))
        self.command("arm")
        self.run(0.3)
        assert self.st.supervisor.state == "armed", self.st.supervisor.reason


@pytest.fixture(scope="module")
def flown() -> Flight:
    """Take off to 1.5 m, fly 1.5 m north, switch PID -> MPC on the way (one flight shared by several tests)."""
    f = Flight(("pid", "mpc"))
    f.arm([(0.0, 0.0, -1.5), (1.5, 0.0, -1.5)], [0.0, 0.0])
    f.run(25.0)
    f.command("select_controller", "mpc")
    f.run(20.0)
    return f


def test_arming_flight_arrival(flown: Flight) -> None:
    f = flown
    arrivals = f.st.guidance.arrivals
    assert [a.target.position_ned_m for a in arrivals] == [(0.0, 0.0, -1.5), (1.5, 0.0, -1.5)]
    assert all(a.error_m <= 0.3 for a in arrivals)
    # 18.7 s before guidance's acceleration limit, 19.6 s with it (its climb starts from rest)
    assert (arrivals[0].reached_ns - arrivals[0].activated_ns) * 1e-9 < 22.0
    x = f.sim.state
    assert np.linalg.norm(x[6:9] - [1.5, 0.0, -1.5]) < 0.3
    s = f.status()
    assert s.state == "armed" and s.controller == "mpc" and s.controllers == ("pid", "mpc")
    assert s.review[0] == "pass" and s.review[1] in ("pass", "warn")
    assert s.lock_holder == "op" and s.link_ok and s.estimator_healthy
    assert s.active_target_ned_m == (1.5, 0.0, -1.5) and s.queue_ned_m == () and not s.replay
    assert 0.0 <= s.estimate_age_s < 0.05
    vc = f.of(VehicleCommand)
    assert [(c.action, c.reason) for c in vc] == [("arm", "arm by op")]
    # references are smooth position references with feed-forward, estimates carry the wind observer's output
    refs = f.of(Reference)
    steps = [math.dist((a.north_m, a.east_m, a.altitude_m), (b.north_m, b.east_m, b.altitude_m))
             for a, b in itertools.pairwise(refs)]
    assert refs[0].mode == "position" and max(steps) <= 0.05 + 1e-9
    est = f.of(StateEstimate)[-1]
    assert est.healthy and all(math.isfinite(w) for w in est.wind_ned_m_s[:2])


def test_force_limits_and_bumpless_switch(flown: Flight) -> None:
    forces = [m for m in flown.of(ForceCommand) if m.controller in ("pid", "mpc")]
    arr = np.array([m.force_body_n for m in forces])
    assert np.abs(arr).max() <= 5.0
    assert np.abs(np.diff(arr, axis=0)).max() <= 2.0 + 1e-9  # 20 N/s at 10 Hz
    i = next(i for i, m in enumerate(forces) if m.controller == "mpc")
    jump = float(np.abs(arr[i] - arr[i - 1]).max())
    assert jump <= 2.0 + 1e-9
    assert "bumpless" in flown.st.runner.events[-1]


def test_stale_vicon_hold_then_failsafe() -> None:
    f = Flight()
    f.arm([(0.0, 0.0, -1.0)], [0.0])
    f.run(10.0)
    f.vicon = False
    f.run(0.2)
    assert f.st.supervisor.state == "armed"
    cut = f.st._good_rx_ns  # the last VICON frame that reached the station
    assert cut is not None and f.now() - 3 * T < cut <= f.now() - 2 * T
    f.run(0.2)
    t_hold = next(t for t in f.st.supervisor.transitions if t.to_state == "hold")
    assert 0.3 < (t_hold.stamp_ns - cut) * 1e-9 <= 0.4 and "stale" in t_hold.reason  # first tick past 0.3 s
    hold_forces = f.of(ForceCommand, t_hold.stamp_ns)
    trim = f.st.trim_force_body_n
    assert hold_forces[0].controller == "trim"
    assert np.abs(np.asarray(hold_forces[-1].force_body_n) - trim).max() < 1e-9  # reached within the slew limit
    f.run(1.0)
    t_fs = next(t for t in f.st.supervisor.transitions if t.to_state == "failsafe")
    assert 1.0 < (t_fs.stamp_ns - cut) * 1e-9 <= 1.1
    disarm = [c for c in f.of(VehicleCommand) if c.action == "disarm"]
    assert disarm and "stale" in disarm[0].reason
    assert not f.armed  # the vehicle obeyed; zero force was sent while it was still armed
    fs_force = [m for m in f.of(ForceCommand, t_fs.stamp_ns) if m.controller == "zero"]
    assert fs_force and fs_force[0].force_body_n == (0.0, 0.0, 0.0)
    assert f.status().state == "failsafe"


def test_estop_is_immediate_and_replay_commands_nothing() -> None:
    f = Flight()
    f.arm()
    f.run(1.0)
    outs = f.command("estop", operator="someone")
    topics = [t for t, _ in outs]
    assert topics.count(ForceCommand.TOPIC) == 1 and topics.count(VehicleCommand.TOPIC) == 1
    fc = next(m for t, m in outs if t == ForceCommand.TOPIC)
    assert fc.force_body_n == (0.0, 0.0, 0.0)
    assert next(m for t, m in outs if t == SupervisorStatus.TOPIC).state == "estop"

    g = Flight()
    g.replay = True
    g.run(1.0)
    g.command("take_lock")
    outs = g.command("arm")
    g.run(1.0)
    assert g.st.replay and g.status().replay
    assert not g.of(ForceCommand) and not g.of(VehicleCommand)
    assert g.st.supervisor.arming  # it would have armed: it only does not command


def test_overruns_fall_back_to_pid() -> None:
    clock = [0.0, 0.001]

    def stopwatch() -> float:  # read before and after each step: each step "takes" clock[1] s
        clock[0] += clock[1]
        return clock[0]

    f = Flight(("smc", "pid"), stopwatch=stopwatch, runner=replace(GcsConfig().runner, fallback="pid"))
    f.arm([(0.0, 0.0, -1.0)], [0.0])
    clock[1] = 0.0
    f.run(6.0)  # airborne: the controller flies (on the floor the station sits or lifts off itself)
    clock[1] = 0.001
    f.run(0.2)
    assert f.st.runner.deadline_misses == 0
    clock[1] = 0.15  # of a 0.1 s period
    f.run(0.4)
    assert f.st.runner.active == "smc" and f.st.runner.deadline_misses == 4
    f.run(0.1)
    assert f.st.runner.active == "pid"
    assert f.st.runner.deadline_misses >= 5
    assert "overran its 100 ms deadline 5 times in a row" in f.st.reason
    assert f.status().deadline_misses == f.st.runner.deadline_misses


def test_foxglove_payloads() -> None:
    est = StateEstimate(1_500_000_000, (1.0, 2.0, -3.0), (0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2), (0.0, 0.0, 0.0),
                        (math.nan,) * 3, (0.01,) * 3, True, "vicon")
    pose = json.loads(foxglove.pose_in_frame(est))
    assert pose["timestamp"] == {"sec": 1, "nsec": 500_000_000} and pose["frame_id"] == "world_ned"
    q = pose["pose"]["orientation"]
    assert (q["w"], q["z"]) == pytest.approx((math.cos(math.pi / 4), math.sin(math.pi / 4)))
    tf = json.loads(foxglove.frame_transforms(est))["transforms"]
    frames = [(t["parent_frame_id"], t["child_frame_id"]) for t in tf]
    assert frames == [("map", "world_ned"), ("world_ned", "base_link")]
    assert tf[0]["rotation"] == {"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}
    scene = json.loads(foxglove.scene_update(0, active_target_ned_m=(1.0, 0.0, -2.0), queue_ned_m=[(2.0, 0.0, -2.0)],
                                             predicted_ned_m=[(0.0, 0.0, -1.0), (0.5, 0.0, -1.5)],
                                             geofence=((-1.0, -1.0, -2.0), (1.0, 1.0, 0.0))))
    ents = {e["id"]: e for e in scene["entities"]}
    assert set(ents) == {"hull", "targets", "prediction", "geofence"}
    assert len(ents["targets"]["spheres"]) == 2 and len(ents["prediction"]["lines"][0]["points"]) == 2
    assert ents["geofence"]["cubes"][0]["size"] == {"x": 2.0, "y": 2.0, "z": 2.0}
    assert set(foxglove.TOPICS.values()) == {"foxglove.PoseInFrame", "foxglove.FrameTransforms", "foxglove.SceneUpdate"}


def test_config_file_and_errors(tmp_path: Path) -> None:
    assert load_config(str(REPO / "config" / "gcs.toml")) == GcsConfig()
    bad = tmp_path / "bad.toml"
    bad.write_text("[gcs.guidance]\ntau_horizontal_s = 4.0\nspeed = 3\n")
    with pytest.raises(ConfigError, match=r"unknown key 'speed' in gcs\.guidance"):
        load_config(str(bad))
    bad.write_text("[gcs.runner]\nrate_hz = 80.0\n")
    with pytest.raises(ConfigError, match=r"gcs.runner: rate_hz must be in \[1, 50\], got 80.0"):
        load_config(str(bad))
    bad.write_text('[gcs]\ncontroller = "lqr"\n')
    with pytest.raises(ConfigError, match="controller 'lqr' is not in controllers"):
        load_config(str(bad))
    bad.write_text("[gcs.supervisor.geofence]\nnorth_m = [1.0]\n")
    with pytest.raises(ConfigError, match=r"gcs.supervisor.geofence.north_m: expected 2 items"):
        load_config(str(bad))
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(str(tmp_path / "nope.toml"))
    assert load_config(None, clock="sim").clock == "sim"
    with pytest.raises(ConfigError, match="clock must be one of"):
        load_config(None, clock="wall")


def test_process_sim_clock_ticks_on_vicon_stamps_and_watchdog() -> None:
    """The process loop's lockstep clock, driven without zenoh: ticks when VICON stamps cross each period,
    IMU stamps move it (one period behind while VICON drives it, a sample ahead once VICON is a period behind),
    and the wall-clock watchdog takes over when every sensor stops."""
    from blimp import wire
    from gcs.process import GcsProcess, ProcessOptions

    cfg = GcsConfig(controllers=("pid",), clock="sim")
    station = make_station(cfg, controllers={"pid": build_controller("pid")})
    proc = GcsProcess(cfg, ProcessOptions(), station)
    sim = PlantSimulator(PlantConfig(seed=4, initial_altitude_m=1.0))

    def feed(n_periods: int, vicon: bool = True, imu: bool = False) -> None:
        for _ in range(n_periods):
            chunk = sim.advance(np.zeros(3), 10)
            for m in chunk.messages:
                if (vicon and isinstance(m, ViconMarkers)) or (imu and type(m).__name__ == "ImuSample"):
                    proc.inbox.items.append((m.TOPIC, wire.encode(m), False, 0))
            proc._drain()

    feed(5)
    ticks = [m.stamp_ns for t, m in proc.unpublished if t == StateEstimate.TOPIC]
    # each period's last frame (stamped 90 ms into it) completes the period: its tick fires at once
    assert ticks == [1 * T, 2 * T, 3 * T, 4 * T, 5 * T]
    n = station.stats.ticks
    feed(3, vicon=False, imu=True)  # VICON gone, the vehicle still talks: the clock follows the IMU, at first a
    # period behind, then a sample ahead (each period's last sample completes it) once VICON is more than a period
    # behind (a lockstep emulator reads a tick's stamp as the period it answers: plant_emulator.process)
    assert station.stats.ticks == n + 3 and 8 * T <= proc._now_ns() < 9 * T
    # everything silent: after sim_watchdog_s of wall time the clock follows the wall clock
    proc._last_sensor_wall -= cfg.sim_watchdog_s + 1.0
    proc._sim_step()
    assert proc._now_ns() >= 6 * T + 2_000_000_000
    assert station.estimate_age_s(proc._now_ns()) > 2.0


def test_outdoor_estimator_in_the_loop() -> None:
    """estimator_source = "gps_imu": take off on GPS + IMU + altimeter and hold 1.5 m (VICON ignored)."""
    f = Flight(estimator_source="gps_imu")
    f.run(1.5)  # gyro bias calibration on the ground, first fixes
    est = f.of(StateEstimate)[-1]
    assert est.source == "gps_imu" and est.healthy
    f.arm([(0.0, 0.0, -1.5)], [0.0])
    f.run(25.0)
    heights, errors = [], []
    for _ in range(50):  # the last 5 s, sampled each tick
        f.run(0.1)
        heights.append(f.sim.state[8])
        errors.append(f.of(StateEstimate)[-1].position_ned_m[2] - f.sim.state[8])
    x = f.sim.state
    # the altimeter and the EKF give the height within centimetres of the truth ...
    assert max(abs(e) for e in errors) < 0.12, errors
    # ... and the PID holds it (its height loop loses 0.1-0.3 m here while GPS-grade horizontal errors swing
    # the pitch by +-25 deg: 1.28 m mean in this seed)
    assert abs(float(np.mean(heights)) + 1.5) < 0.3, heights
    assert math.dist(x[6:8], (0.0, 0.0)) < 4.0  # GPS-grade horizontal hold
    assert f.st.supervisor.state == "armed"


def test_outdoors_from_a_start_heading_the_magnetometer_gives_the_yaw_and_the_target_is_reached() -> None:
    """Walked out nose south-east (130°): the GPS/IMU estimate takes its yaw from the magnetometer, so the
    station flies to a point 4 m north-east instead of off in a direction rotated by the start heading."""
    f = Flight(estimator_source="gps_imu", yaw_deg=130.0)
    f.run(1.5)
    est = f.of(StateEstimate)[-1]
    assert est.healthy and abs(math.remainder(est.attitude_rpy_rad[2] - math.radians(130.0), math.tau)) < 0.05
    f.arm([(3.0, 3.0, -1.5)], [math.nan])
    f.run(40.0)
    x = f.sim.state
    est = f.of(StateEstimate)[-1]
    # where the station believes it is: holding on a GPS-grade estimate that jumps with each fix (0.53-0.91 m
    # from 25 to 60 s in this seed)
    assert math.dist(est.position_ned_m[:2], (3.0, 3.0)) < 1.0
    # GPS-grade: 1 m white and 1.5 m wandering error per axis (2.2 m in this seed); a yaw wrong by the
    # start heading would have put the leg 7.7 m off
    assert math.dist(x[6:8], (3.0, 3.0)) < 4.0
    assert abs(math.remainder(est.attitude_rpy_rad[2] - x[11], math.tau)) < math.radians(5.0)
    # readings while the tilt estimate is off in hard manoeuvres fail the heading gate and are refused
    assert f.st.gps is not None and f.st.gps.mag_used > 1500 and f.st.gps.mag_refused < 0.1 * f.st.gps.mag_used


def test_geofence_breach_flies_back_inside() -> None:
    from gcs.supervisor import GeofenceConfig, SupervisorConfig

    fence = GeofenceConfig(north_m=(-2.0, 2.0), east_m=(-3.0, 3.0), down_m=(-4.0, 1.0), return_margin_m=1.0)
    f = Flight(supervisor=SupervisorConfig(geofence=fence))
    f.arm([(0.0, 0.0, -1.5), (4.0, 0.0, -1.5)], [0.0, 0.0])  # the second target is outside the box
    f.run(40.0)
    breach = next(t for t in f.st.supervisor.transitions if t.to_state == "hold")
    assert "geofence breach" in breach.reason and "returning to (1.0," in breach.reason
    back = next(t for t in f.st.supervisor.transitions if t.from_state == "hold")
    assert back.to_state == "armed" and back.stamp_ns > breach.stamp_ns
    assert f.st.guidance.active_target is not None and f.st.guidance.active_target.position_ned_m[0] == 1.0
    assert f.sim.state[6] < 2.0 and f.st.supervisor.state == "armed"


def test_mpc_lifts_off_the_floor_without_winding_up() -> None:
    """Found in the HIL flight: an MPC running while the hull rests on the floor wound its disturbance
    observer up and launched the hull at full thrust (10 m up, out of the geofence). The station now sits
    or lifts off on the trim force and hands over once airborne."""
    f = Flight(("mpc", "pid"))
    assert f.sim.state[8] == 0.0  # resting on the floor
    f.arm([(0.0, 0.0, -1.5)], [0.0])
    heights, norths = [], []
    for _ in range(150):
        f.run(0.1)
        heights.append(-f.sim.state[8])
        norths.append(abs(f.sim.state[6]))
    assert max(heights) < 1.9 and abs(heights[-1] - 1.5) < 0.2, (max(heights), heights[-1])
    assert max(norths) < 0.5
    assert f.st.guidance.arrivals and f.st.guidance.arrivals[0].target.position_ned_m == (0.0, 0.0, -1.5)


def test_a_heavier_hull_held_by_the_floor_lifts_off_on_a_growing_force_straight_up() -> None:
    """Found in the indoor campaign: a hull 1 % heavier than the model (0.39 N, the campaign's mass mismatch)
    sat on the floor for the rest of the flight on the trim force plus the fixed margin (the floor holds it
    to about 2.5 N), while guidance's reference ran on to the target 4 m away; when it did lift off, the
    controller met a 4 m error at 0.2 m height and put it back down. The lift force now grows until the hull
    lifts, and the reference stays over the hull until it is airborne."""
    from dataclasses import replace as dc_replace

    from blimp.params import THESIS_BLIMP

    f = Flight(("smc", "pid"))  # the PID reaches the target too, then pitches nose-down past 60° on the heavy hull
    f.sim = PlantSimulator(PlantConfig(seed=2), dc_replace(THESIS_BLIMP, mass_kg=THESIS_BLIMP.mass_kg * 1.01))
    f.arm([(4.0, 0.0, -1.5)], [math.nan])
    lifted_at, north_ref_on_floor = None, []
    for k in range(600):
        f.run(0.1)
        if lifted_at is None:
            if -f.sim.state[8] > f.st.config.ground_contact_m:
                lifted_at = k
            elif f.st.guidance.reference_ned_m is not None:
                north_ref_on_floor.append(f.st.guidance.reference_ned_m[0] - f.sim.state[6])
    assert lifted_at is not None and lifted_at < 100, lifted_at  # within 10 s of arming
    assert max(abs(v) for v in north_ref_on_floor) < 0.05  # the transit did not start on the floor
    assert math.dist(f.sim.state[6:9], (4.0, 0.0, -1.5)) < 0.5


def test_armed_on_the_floor_without_a_climb_it_sits_still() -> None:
    f = Flight(("pid",))
    f.arm()
    f.run(5.0)
    assert -f.sim.state[8] < 0.01
    assert np.abs(f.force).max() < 1e-9


@pytest.mark.parametrize("seed", range(1, 9))
def test_pid_takes_off_in_still_air_and_holds_without_turning_into_a_phantom_wind(seed: int) -> None:
    """A CI run's PID flew 2.3 m off the hover point: its wind filter read 0.3-1.7 m/s in still air at
    lift-off and the into-wind steering chased it. Measured now (8 seeds): within 0.4 m 11 s after arming,
    RMS 0.04 m over the last 20 s of 60, wind estimate at most 0.35 m/s."""
    f = Flight(("pid",))
    f.sim = PlantSimulator(PlantConfig(seed=seed))
    f.arm([(0.0, 0.0, -1.5)], [math.nan])
    err, wind = [], []
    for _ in range(600):
        f.run(0.1)
        x = f.sim.state
        err.append(math.dist((x[6], x[7], x[8]), (0.0, 0.0, -1.5)))
        est = f.st._last_estimate
        if est is not None:
            wind.append(math.hypot(*est.wind_ned_m_s[:2]))
    assert min(i for i, e in enumerate(err) if e < 0.4) < 200  # within 0.4 m in 20 s
    assert max(err[200:]) < 0.5 and math.sqrt(np.mean(np.square(err[-200:]))) < 0.15
    assert max(wind) < 0.45


# -- home outdoors (tests/test_home.py has the estimator's side) ------------------------------------------------

HOME = (47.397742, 8.545594, 488.0)
MS = 1_000_000


def test_the_station_takes_the_vehicles_home_publishes_it_and_refuses_a_new_one_while_armed() -> None:
    f = Flight(estimator_source="gps_imu")
    f.run(1.5)  # the Flight hands the plant's home to the station first, as the bridge does
    origins = f.of(NedOrigin)
    assert origins and origins[-1].source == "vehicle" and not origins[-1].locked
    assert (origins[-1].lat_deg, origins[-1].lon_deg, origins[-1].alt_m) == pytest.approx(HOME)
    assert [o.stamp_ns for o in origins] == [100 * MS, 1100 * MS]  # when set, then at 1 Hz
    assert any("home from the vehicle's HOME_POSITION" in t for _, t in f.st.events)
    # a new home before arming: taken, the filter restarts on the next fix
    moved = ned_to_geodetic(-3.0, 4.0, 0.0, *HOME)
    f.st.on_home(HomePosition(f.now(), *moved), f.now())
    assert f.st.gps is not None and f.st.gps.home == pytest.approx(moved) and f.st.gps.home_changes == 1
    f.run(1.0)
    est = f.st.last_estimate
    assert est is not None and est.healthy
    assert est.position_ned_m[:2] == pytest.approx((3.0, -4.0), abs=2.5)  # GPS-grade, about the new origin
    f.st.on_home(HomePosition(f.now(), *HOME), f.now())  # back to the true home before arming
    f.run(1.0)
    f.arm([(0.0, 0.0, -1.0)], [0.0])
    f.run(1.0)
    assert f.of(NedOrigin)[-1].locked
    # armed: a vehicle that resets its home at arming (as PX4 does) is refused, and that is said once
    f.st.on_home(HomePosition(f.now(), *moved), f.now())
    f.st.on_home(HomePosition(f.now(), *moved), f.now())
    assert f.st.gps.home == pytest.approx(HOME) and f.st.gps.home_changes == 2
    refused = [t for _, t in f.st.events if "refused while armed" in t]
    assert len(refused) == 1
    assert f.st.summary()["home"]["source"] == "vehicle"


def test_a_pinned_station_ignores_the_vehicles_home() -> None:
    f = Flight(estimator_source="gps_imu", gps=GpsImuConfig(home=(47.3977, 8.5456, 490.0)))
    f.run(0.5)
    assert f.st.gps is not None and f.st.gps.home_source == "config"
    assert any("ignored: [gcs.gps] home is pinned in the config" in t for _, t in f.st.events)
    assert any("home pinned in the config: lat 47.3977000" in t for _, t in f.st.events)
    assert f.of(NedOrigin)[-1].source == "config"
