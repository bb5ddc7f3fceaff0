"""Outdoors end to end: the whole stack on GPS, a target given in latitude and longitude, arrival checked against
the vehicle's true geodetic position.

Real processes over loopback, real time: an in-test zenoh router, ``blimp emulator`` (VICON off: GNSS, IMU,
altimeter and magnetometer; its home in Sydney, which no ground-station config names), ``blimp bridge``
(MAVLink 2 over UDP; ``--forward`` gives the test the vehicle's own GLOBAL_POSITION_INT, the emulator's truth)
and ``blimp gcs`` on the GPS/IMU estimator with ``[gcs.gps] home = "vehicle"``. The operator is
:class:`stack.operator.OperatorClient`: it reads the station's home on ``gcs/home``, converts a latitude and
longitude to NED with it and sends the target.

The station arrives on its estimate (0.3 m); the truth is then off by the GPS's wandering error (1.5 m per
axis, the EKF's 1.9 m RMS in the outdoor campaign), so the success radius is 4 m (about 2σ). Seed 5, SMC with the
PID as fallback, target 3 m up, real time, two runs beside a busy loop: 38-62 s from arming to arrival, 45-68 s
of wall time; the truth 1.1-1.5 m from the target at arrival and 1.6-1.8 m 3 s later. At 1.5 m up four runs
passed and one failed: a GPS-grade height 1 m off (the hull pitched beyond the altimeter's 30°) breached the
geofence's floor, and the return point (on the floor) landed the hull and replaced the target. With the PID
the height loop sagged to 0.6 m on the GPS-grade estimate in seed 4. The flight-quality claims outdoors are
campaigns (docs/campaigns.md), not this flight. In lockstep the station's GPS estimate went stale at 191 s of
simulated time and the supervisor failed safe: not yet understood, so this flight runs in real time.
"""

from __future__ import annotations

import json
import logging
import math
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import Processes, blimp_command, free_tcp_port, free_udp_port, wait_for
from pymavlink.dialects.v20 import common as mavlink2

from blimp import wire
from blimp.geodesy import geodetic_to_ned, ned_to_geodetic
from blimp.zenoh_session import open_session
from stack.operator import OperatorClient

pytestmark = [pytest.mark.e2e]
log = logging.getLogger(__name__)
VID = "outdoor"
HOME = (-33.8567844, 151.2152967, 12.0)  # the vehicle's home (the emulator's): the Sydney Opera House forecourt
ALT_M = 3.0
"""The target's height above home, m."""
GPS_SUCCESS_RADIUS_M = 4.0
"""Arrival outdoors: the GPS's 1 m white and 1.5 m wandering error per axis make 0.3 m meaningless."""


class Truth:
    """The vehicle's own GLOBAL_POSITION_INT (the emulator's true position), from the bridge's forward endpoint."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.latest: tuple[float, float, float] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        mav = mavlink2.MAVLink(None)
        mav.robust_parsing = True
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            for m in mav.parse_buffer(data) or []:
                if m.get_type() == "GLOBAL_POSITION_INT":
                    self.latest = (m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.sock.close()


def test_outdoors_on_gps_a_latitude_longitude_target_is_reached(processes: Processes, tmp_path: Path) -> None:
    t_start = time.monotonic()
    port, udp = free_tcp_port(), free_udp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = open_session("router", listen=[endpoint])
    truth = Truth()
    emu_cfg = tmp_path / "emulator.toml"
    emu_cfg.write_text(f"[emulator]\nclock = \"realtime\"\n[emulator.plant]\nseed = 5\n[emulator.plant.home]\n"
                       f"lat_deg = {HOME[0]}\nlon_deg = {HOME[1]}\nalt_m = {HOME[2]}\n"
                       "[emulator.plant.sensors.vicon]\nenabled = false\n")
    gcs_cfg = tmp_path / "gcs.toml"
    # SMC, the PID as its fallback: on a GPS-grade estimate the PID's height loop loses 0.1-0.9 m (min 0.61 m of
    # 1.5 in seed 4; SMC 1.06), and a hull near the floor with a GPS-grade height breached the geofence's floor
    gcs_cfg.write_text('[gcs]\nestimator_source = "gps_imu"\ncontrollers = ["smc", "pid"]\ncontroller = "smc"\n'
                       '[gcs.gps]\nhome = "vehicle"\n')
    stats = tmp_path / "gcs_stats.json"
    zc = ["--vehicle-id", VID, "--connect", endpoint, "--mode", "client"]
    operator = OperatorClient(endpoint, VID, "outdoor-op")
    try:
        gcs = processes.start([*blimp_command(), "gcs", "--config", str(gcs_cfg), "--stats-out",
                               str(stats), *zc], name="gcs")
        bridge = processes.start([*blimp_command(), "bridge", "--mavlink", f"udpin:127.0.0.1:{udp}", "--forward",
                                  f"udpout:127.0.0.1:{truth.port}", *zc], name="bridge")
        processes.ready(bridge, "bridge ready", "bridge")
        processes.ready(gcs, "gcs ready", "gcs")
        emulator = processes.start([*blimp_command(), "emulator", "--config", str(emu_cfg), "--mavlink",
                                    f"udpout:127.0.0.1:{udp}", "--duration", "300", *zc], name="emulator")

        # the station's home is the vehicle's (no config names Sydney), and its estimate is healthy on GPS
        def home_and_estimate() -> bool:
            home, est = operator.get(wire.NedOrigin), operator.get(wire.StateEstimate)
            return bool(home and est and est.healthy and est.source == "gps_imu")
        wait_for(home_and_estimate, 90, "the vehicle's home at the gcs and a healthy GPS estimate", poll_s=0.1)
        home = operator.get(wire.NedOrigin)
        assert home.source == "vehicle" and not home.locked
        assert (home.lat_deg, home.lon_deg, home.alt_m) == pytest.approx(HOME, abs=1e-6)
        assert isinstance(operator.get(wire.HomePosition), wire.HomePosition)

        # the operator's target, given as latitude and longitude, 3 m up (outdoors no one flies on GPS a metre
        # over the field: one run's GPS-grade height, 1 m off while the hull pitched beyond the altimeter's 30°,
        # breached the geofence's floor, and the return landed it; the outdoor campaign flies 3-12 m): 8 m north
        # of home (along the hull, twice the success radius away)
        target_lat, target_lon, _ = ned_to_geodetic(8.0, 0.0, 0.0, *HOME)
        n, e, d = geodetic_to_ned(target_lat, target_lon, home.alt_m + ALT_M, home.lat_deg, home.lon_deg, home.alt_m)
        def asked(action: str, done: Callable[[wire.SupervisorStatus], bool]) -> bool:
            st = operator.get(wire.SupervisorStatus)
            if st is not None and done(st):
                return True
            operator.command(action)
            return False
        wait_for(lambda: asked("take_lock", lambda s: s.lock_holder == "outdoor-op"), 10, "the control lock",
                 poll_s=0.3)
        operator.targets((n, e, d))
        wait_for(lambda: operator.get(wire.SupervisorStatus).active_target_ned_m == pytest.approx((n, e, d)), 10,
                 "the target queued")
        t_arm = time.monotonic()
        wait_for(lambda: asked("arm", lambda s: s.state == "armed"), 20, "armed", poll_s=0.5)
        assert operator.get(wire.NedOrigin) is not None

        armed_stamp = operator.get(wire.StateEstimate).stamp_ns

        def true_distance() -> float:
            if truth.latest is None:
                return math.inf
            lat, lon, alt = truth.latest
            tn, te, td = geodetic_to_ned(lat, lon, alt, target_lat, target_lon, HOME[2] + ALT_M)
            return math.hypot(tn, te, td)

        # the station arrives on its estimate (its 0.3 m arrival radius); the truth must then be within the
        # GPS success radius of the latitude/longitude given, and stay there
        def arrived() -> bool:
            est = operator.get(wire.StateEstimate)
            flying = operator.get(wire.SupervisorStatus).state == "armed"
            return flying and math.dist(est.position_ned_m, (n, e, d)) < 0.3
        try:
            wait_for(arrived, 120, "the station at the target on its estimate", poll_s=0.05)
        except AssertionError:
            st, est = operator.get(wire.SupervisorStatus), operator.get(wire.StateEstimate)
            raise AssertionError(f"no arrival: supervisor {st.state} ({st.reason}), estimate "
                                 f"{[round(v, 2) for v in est.position_ned_m]} at {est.stamp_ns * 1e-9:.1f} s, "
                                 f"truth {true_distance():.2f} m from the target") from None
        arrival_m, t_arrive = true_distance(), time.monotonic()
        arrived_stamp = operator.get(wire.StateEstimate).stamp_ns
        assert arrival_m < GPS_SUCCESS_RADIUS_M, f"truth {arrival_m:.2f} m from the lat/lon target at arrival"
        wait_for(lambda: operator.get(wire.StateEstimate).stamp_ns > arrived_stamp + 3_000_000_000, 30,
                 "3 s more of flight")
        held_m = true_distance()
        assert held_m < GPS_SUCCESS_RADIUS_M, f"truth {held_m:.2f} m from the lat/lon target 3 s after arrival"
        # while armed the home is locked: the station says so in gcs/home
        wait_for(lambda: operator.get(wire.NedOrigin).locked, 5, "the home locked while armed")
        for p in (gcs, bridge, emulator):
            assert Processes.stop(p, timeout_s=30.0) == 0, processes.log_text(p)[-2000:]
        summary = json.loads(stats.read_text())
        assert summary["home"]["source"] == "vehicle" and summary["home"]["changes"] == 0
        assert any("home from the vehicle's HOME_POSITION" in ev["text"] for ev in summary["events"])
        ekf = summary["gps_estimator"]  # clean: magnetometer used, resting hull on the ground, no reset

        assert ekf["resets"] == [] and ekf["mag_used"] > 100 and ekf["ground_constraints"] > 10, ekf
        figures = {"true_distance_at_arrival_m": round(arrival_m, 2), "true_distance_3s_later_m": round(held_m, 2),
                   "arm_to_arrival_sim_s": round((arrived_stamp - armed_stamp) * 1e-9, 1),
                   "arm_to_arrival_wall_s": round(t_arrive - t_arm, 1),
                   "wall_s": round(time.monotonic() - t_start, 1)}
        log.warning("outdoor e2e figures: %s", json.dumps(figures))
    finally:
        operator.close()
        truth.close()
        router.close()
