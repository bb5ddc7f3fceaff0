"""The dashboard's pure parts: frames, click rays, geometry, trail, plots, status, control lock, replay model."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest

from blimp import wire
from blimp.frames import R_world_body
from blimp.params import AirshipParams
from gcs.recorder import McapRecorder
from web import scene as sc
from web.lock import ControlLock
from web.replay import LogReadError, ReplaySession, list_logs


def estimate(t_ns: int, pos: tuple[float, float, float], rpy: tuple[float, float, float] = (0.0, 0.0, 0.0),
             wind: tuple[float, float, float] = (math.nan,) * 3, healthy: bool = True) -> wire.StateEstimate:
    return wire.StateEstimate(t_ns, pos, (0.0, 0.0, 0.0), rpy, (0.0, 0.0, 0.0), wind, (0.01,) * 3, healthy, "vicon")


def quat_to_R(wxyz: tuple[float, float, float, float]) -> np.ndarray:
    w, x, y, z = wxyz
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_ned_to_viser_is_north_west_up_and_its_own_inverse() -> None:
    assert sc.ned_to_viser((1.0, 2.0, -3.0)).tolist() == [1.0, -2.0, 3.0]
    assert sc.viser_to_ned(sc.ned_to_viser((0.3, -0.7, -1.1))).tolist() == pytest.approx([0.3, -0.7, -1.1])
    assert np.linalg.det(sc.C_VISER_NED) == pytest.approx(1.0)  # a rotation, not a mirror


@pytest.mark.parametrize("rpy", [(0.0, 0.0, 0.0), (0.1, -0.2, 0.7), (0.0, 0.0, -2.5), (0.3, 0.4, 3.0)])
def test_drawn_attitude_matches_the_ned_pose(rpy: tuple[float, float, float]) -> None:
    # a body point given in FLU, drawn by viser with the quaternion, equals C @ (R_world_body @ p_frd)
    p_flu = np.array([1.5, 0.2, -0.8])
    drawn = quat_to_R(sc.wxyz_viser_from_rpy(*rpy)) @ p_flu
    ned = R_world_body(*rpy) @ (sc.C_VISER_NED @ p_flu)
    assert drawn == pytest.approx(sc.ned_to_viser(ned), abs=1e-12)


def test_yaw_east_points_the_nose_to_negative_viser_y() -> None:
    nose = quat_to_R(sc.wxyz_viser_from_rpy(0.0, 0.0, math.pi / 2)) @ np.array([1.0, 0.0, 0.0])
    assert nose == pytest.approx([0.0, -1.0, 0.0], abs=1e-12)  # east = -west


def test_click_ray_meets_the_ground_and_takes_the_altitude_field() -> None:
    # camera 10 m up over (N 2, W 1), looking down 45 deg towards +north
    d = (1 / math.sqrt(2), 0.0, -1 / math.sqrt(2))
    hit = sc.ground_click_to_ned((2.0, 1.0, 10.0), d, altitude_m=1.5)
    assert hit is not None
    n, e, down = hit
    assert (n, e, down) == pytest.approx((12.0, -1.0, -1.5))
    assert sc.ground_click_to_ned((0.0, 0.0, 5.0), (1.0, 0.0, 0.0), 1.0) is None  # horizontal
    assert sc.ground_click_to_ned((0.0, 0.0, 5.0), (0.0, 0.0, 1.0), 1.0) is None  # pointing up
    assert sc.ground_click_to_ned((0.0, 0.0, -1.0), (0.0, 0.0, -1.0), 1.0) is None  # below ground, going down
    with pytest.raises(ValueError, match="altitude_m"):
        sc.ground_click_to_ned((0.0, 0.0, 5.0), (0.0, 0.0, -1.0), math.nan)
    with pytest.raises(ValueError, match="click ray"):
        sc.ground_click_to_ned((0.0, 0.0), (0.0, 0.0, -1.0), 1.0)


def test_hull_mesh_has_the_airship_volume_and_length() -> None:
    p = AirshipParams()
    g = sc.BlimpGeometry.from_params(p)
    a, b = g.hull_semi_axes_m
    mesh = sc.ellipsoid_mesh(a, b, n_lon=96, n_lat=48)
    assert 2 * a == pytest.approx(3.0)
    assert sc.mesh_volume_m3(mesh) == pytest.approx(p.volume_m3, rel=0.01)  # 3.553 m³
    assert mesh.vertices[:, 0].max() - mesh.vertices[:, 0].min() == pytest.approx(3.0)
    # propellers and gondola below the hull (FLU: negative z), tail prop at the stern
    assert g.main_prop_flu_m[2] < -b + 0.1 and g.gondola_flu_m[2] < -b
    assert g.tail_prop_flu_m[0] == pytest.approx(-1.4795)


def test_box_edges_and_contains() -> None:
    box = sc.Box((-1.0, -2.0, -3.0), (1.0, 2.0, 0.0))
    edges = box.edges_viser()
    assert edges.shape == (12, 2, 3)
    lengths = sorted(float(np.linalg.norm(a - b)) for a, b in edges)
    assert lengths == pytest.approx([2.0] * 4 + [3.0] * 4 + [4.0] * 4)
    assert box.contains((0.5, 1.0, -2.0)) and not box.contains((0.5, 1.0, 0.5))
    with pytest.raises(ValueError, match="min < max"):
        sc.Box((0.0, 0.0, 0.0), (1.0, 1.0, 0.0))


def test_trail_fades_with_age_and_forgets_old_points() -> None:
    trail = sc.Trail(duration_s=10.0)
    for i in range(11):
        trail.add(float(i), (float(i), 0.0, -1.0))
    trail.add(10.001, (10.001, 0.0, -1.0))  # closer than min_step: dropped
    segs, cols = trail.segments(now_s=10.0, color=(0.0, 0.0, 1.0), background=(1.0, 1.0, 1.0))
    assert segs.shape == (10, 2, 3)
    assert segs[-1, 1].tolist() == pytest.approx([10.0, 0.0, 1.0])
    assert cols[0, 0].tolist() == pytest.approx([1.0, 1.0, 1.0])  # 10 s old: background
    assert cols[-1, 1].tolist() == pytest.approx([0.0, 0.0, 1.0])  # new: full colour
    segs, _ = trail.segments(now_s=15.0)
    assert len(segs) == 5  # points older than 10 s are gone


def test_series_window_is_relative_to_now_and_decimated() -> None:
    s = sc.SeriesBuffer(2)
    for i in range(1000):
        s.add(i * 0.1, (float(i), -float(i)))
    t, a, b = s.window(now_s=99.9, window_s=10.0, max_points=50)
    assert t[0] == pytest.approx(-10.0, abs=0.11) and t[-1] <= 0.0
    assert len(t) <= 50 and a[-1] == -b[-1]
    with pytest.raises(ValueError, match="2 values"):
        s.add(200.0, (1.0,))


def test_fill_gaps_leaves_no_nan_for_uplot() -> None:
    nan = math.nan
    assert sc.fill_gaps(np.array([nan, 1.0, nan, 3.0, nan]), np.zeros(5)).tolist() == [1.0, 1.0, 1.0, 3.0, 3.0]
    assert sc.fill_gaps(np.array([nan, nan]), np.array([7.0, 8.0])).tolist() == [7.0, 8.0]


def test_state_stale_status_and_plots() -> None:
    st = sc.DashboardState()
    st.on_message(wire.Reference(0, "position", math.nan, 1.0, 2.0, 1.5, math.nan, (math.nan,) * 3), 0.0)
    st.on_message(estimate(0, (0.9, 2.1, -1.4)), 0.0)
    st.on_message(wire.ForceCommand(0, (1.0, -0.5, 0.2), "mpc", True), 0.0)
    assert not st.estimate_stale(0.5) and st.estimate_stale(1.5)
    _t, n, e, alt, rn, re_, ralt = st.position.window(0.5, 30.0)
    assert (n[0], e[0], alt[0], rn[0], re_[0], ralt[0]) == pytest.approx((0.9, 2.1, 1.4, 1.0, 2.0, 1.5))
    rows = {k: (v, lvl) for k, v, lvl in sc.status_lines(st, 3.0)}
    assert "STALE" in rows["estimator"][0] and rows["estimator"][1] == "bad"
    assert rows["link"] == ("no vehicle status yet", "bad")
    vs = wire.VehicleStatus(0, True, 0.2, True, 4, False, 11.9, 15.0, "", 10, 0, False)
    ss = wire.SupervisorStatus(0, "estop", "operator e-stop", "mpc", ("mpc",), ("pass",), True, 2.5, 3, 0.05, True,
                               True, "ann", (math.nan,) * 3, (), (), False)
    st.on_message(vs, 3.0)
    st.on_message(ss, 3.0)
    rows = {k: (v, lvl) for k, v, lvl in sc.status_lines(st, 3.5, replay=True)}
    assert rows["mode"][0].startswith("REPLAY")
    assert rows["armed"] == ("ARMED", "warn")
    assert rows["battery"] == ("11.90 V 15 %", "bad")
    assert rows["supervisor"] == ("ESTOP: operator e-stop", "bad")
    assert rows["solve time"] == ("2.50 ms, 3 deadline misses", "warn")
    assert rows["lock"][0] == "ann"


def test_link_down_from_the_report_or_its_silence() -> None:
    st = sc.DashboardState()
    assert sc.link_down(st, 0.0) == (False, 0.0)
    st.on_message(wire.VehicleStatus(0, False, 4.2, False, 4, False, math.nan, math.nan, "", 0, 0, False), 10.0)
    assert sc.link_down(st, 10.5) == (True, 4.2)
    st.on_message(wire.VehicleStatus(0, True, 0.1, False, 4, False, math.nan, math.nan, "", 0, 0, False), 11.0)
    assert sc.link_down(st, 12.0) == (False, 0.0)
    assert sc.link_down(st, 15.0) == (True, 4.0)  # the bridge went quiet


def test_force_arrows_sit_at_the_propellers_and_scale_with_force() -> None:
    g = sc.BlimpGeometry.from_params()
    est = estimate(0, (1.0, 2.0, -1.5), rpy=(0.0, 0.0, math.pi / 2))
    arrows = sc.force_arrows_viser(est, wire.ForceCommand(0, (2.0, 0.0, -1.0), "pid", True), g, scale_m_per_n=0.5)
    assert arrows.shape == (2, 2, 3)  # Fx and Fz; Fy = 0 draws nothing
    fx = arrows[0, 1] - arrows[0, 0]
    assert fx == pytest.approx([0.0, -1.0, 0.0], abs=1e-9)  # nose east: 1 m towards east = -y
    fz = arrows[1, 1] - arrows[1, 0]
    assert fz == pytest.approx([0.0, 0.0, 0.5], abs=1e-9)  # -1 N down = up
    wind = sc.wind_arrow_viser(estimate(0, (0.0, 0.0, -1.0), wind=(1.0, 0.0, 0.0)), scale_m_per_m_s=1.0)
    assert wind is not None and (wind[0, 1] - wind[0, 0]).tolist() == pytest.approx([1.0, 0.0, 0.0])
    assert sc.wind_arrow_viser(estimate(0, (0.0, 0.0, -1.0))) is None


def test_control_lock_one_holder_and_the_ground_station_wins() -> None:
    lock = ControlLock()
    assert lock.take(1, "ann") == ""
    assert lock.take(2, "bob") == "control is held by ann"
    assert lock.holds(1) and not lock.holds(2)
    assert lock.describe(2) == "control held by ann"
    assert "not confirmed" in lock.describe(1)
    lock.on_gcs_holder("ann")
    assert lock.describe(1) == "you (ann) hold control"
    assert not lock.release(2) and lock.release(1)
    lock.on_gcs_holder("carl")  # a script or another dashboard
    assert lock.take(2, "bob") == "the ground station reports control held by carl"
    lock.on_gcs_holder("")
    assert lock.take(2, "bob") == ""
    lock.on_gcs_holder("carl")
    assert not lock.holds(2)
    with pytest.raises(ValueError, match="operator name"):
        lock.take(3, "bad/name")


def write_log(path: Path, vehicle_id: str = "b1", n: int = 50) -> None:
    buf = io.BytesIO()
    with McapRecorder(buf) as rec:
        for i in range(n):
            t = 1_000_000_000_000 + i * 100_000_000
            rec.write(wire.key(vehicle_id, "gcs/estimate"), wire.encode(estimate(t, (0.1 * i, 0.0, -1.0))), t)
            rec.write(wire.key(vehicle_id, "sensor/imu"), b'{"_type":"ImuSample"}', t)
    path.write_bytes(buf.getvalue())


def test_replay_session_plays_seeks_and_rebuilds_the_state(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    write_log(path)
    r = ReplaySession(path, "b1", now_s=0.0)
    assert len(r.items) == 50 and r.duration_s == pytest.approx(4.9)
    st = sc.DashboardState()
    r.seek(st, 0.0, now_s=0.0)
    assert r.paused
    r.play(0.0)
    r.step(st, now_s=1.0)  # 1 s of log at 1x
    est = st.get(wire.StateEstimate)
    assert isinstance(est, wire.StateEstimate) and est.position_ned_m[0] == pytest.approx(1.0)
    r.set_speed(2.0, 1.0)
    r.step(st, now_s=2.0)
    est = st.get(wire.StateEstimate)
    assert isinstance(est, wire.StateEstimate) and est.position_ned_m[0] == pytest.approx(3.0)
    r.seek(st, 0.5, now_s=2.0)
    est = st.get(wire.StateEstimate)
    assert isinstance(est, wire.StateEstimate) and est.position_ned_m[0] == pytest.approx(0.5)
    assert r.offset_s(2.0) == pytest.approx(0.5, abs=1e-6)
    assert list_logs(tmp_path) == [path]
    with pytest.raises(LogReadError, match="no dashboard messages"):
        ReplaySession(path, "other", now_s=0.0)
    with pytest.raises(LogReadError, match="no such file"):
        ReplaySession(tmp_path / "missing.mcap", "b1", now_s=0.0)
    with pytest.raises(ValueError, match="speed"):
        r.set_speed(0.0, 2.0)


def test_bind_check_refuses_remote_without_the_flag() -> None:
    from web.cli import check_bind

    assert check_bind("127.0.0.1", False) and check_bind("::1", False) and check_bind("localhost", False)
    with pytest.raises(ValueError, match="--allow-remote"):
        check_bind("0.0.0.0", False)
    assert check_bind("0.0.0.0", True) is False


def test_geofence_drawn_is_the_supervisors(tmp_path: Path) -> None:
    from web.cli import gcs_geofence

    assert gcs_geofence(None) == sc.Box((-20.0, -20.0, -10.0), (20.0, 20.0, 0.0))  # gcs defaults, ground at 0
    cfg = tmp_path / "gcs.toml"
    cfg.write_text("[gcs.supervisor.geofence]\nnorth_m = [-3.0, 4.0]\neast_m = [-2.0, 2.0]\ndown_m = [-5.0, 1.0]\n")
    assert gcs_geofence(str(cfg)) == sc.Box((-3.0, -2.0, -5.0), (4.0, 2.0, 0.0))
    cfg.write_text("[gcs.supervisor.geofence]\nnorth_m = [4.0, -3.0]\n")
    with pytest.raises(ValueError, match="north_m"):
        gcs_geofence(str(cfg))


def test_web_refuses_a_remote_bind_without_the_flag() -> None:
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "commands", "web", "--host", "0.0.0.0", "--no-zenoh"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "--allow-remote" in out.stderr


def test_a_latitude_longitude_target_goes_through_the_stations_home() -> None:
    from blimp.geodesy import ned_to_geodetic

    home = wire.NedOrigin(0, 47.397742, 8.545594, 488.0, "vehicle", False)
    lat, lon, _ = ned_to_geodetic(12.0, -7.5, 0.0, home.lat_deg, home.lon_deg, home.alt_m)
    assert sc.latlon_to_ned(lat, lon, 2.5, home) == pytest.approx((12.0, -7.5, -2.5), abs=1e-3)
    with pytest.raises(ValueError, match="no home yet"):
        sc.latlon_to_ned(lat, lon, 2.5, None)
    with pytest.raises(ValueError, match="latitude must be in"):
        sc.latlon_to_ned(91.0, lon, 2.5, home)
    with pytest.raises(ValueError, match="km from home"):
        sc.latlon_to_ned(48.0, 8.5, 2.5, home)  # a typing mistake, 67 km north
    assert sc.home_label(home) == "home 47.397742, 8.545594, 488.0 m MSL (vehicle)"
    state = sc.DashboardState()
    state.on_message(home, 0.0)
    assert ("home", "47.397742, 8.545594, 488.0 m MSL (vehicle)", "ok") in sc.status_lines(state, 0.0)


def test_preflight_table_rows_and_override_offers() -> None:
    names = ("link", "battery", "wind")
    r = wire.PreflightReport(1, names, ("pass", "fail", "fail"), ("up", "11.80 V, 32 %", "2.10 m/s"),
                             ("-", ">= 40 %", "< 1.98 m/s"), ("link up", "battery low: 32 % < 40 %", "wind 2.10 m/s"),
                             (False, True, True), ("", "ann", ""), False, "failed: wind (overridden: battery)")
    rows = sc.preflight_rows(r)
    assert rows[1] == ("battery", "overridden", "11.80 V, 32 %", ">= 40 %",
                       "battery low: 32 % < 40 % (overridden by ann)")
    assert sc.preflight_overridable(r) == ("wind",) and sc.preflight_overridable(None) == ()
    page = sc.preflight_html(r, 0.5)
    assert "preflight: failed: wind (overridden: battery)" in page and "#c62828" in page
    assert "wind: wind 2.10 m/s" in page and "OVERRIDDEN" in page and "&lt; 1.98 m/s" in page
    assert "(report 5.0 s old)" in sc.preflight_html(r, 5.0)
    assert "no report" in sc.preflight_html(None, math.inf)
