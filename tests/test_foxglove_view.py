"""Foxglove's view of the wire (gcs.foxglove_view), in the flight log beside the wire channels, and its layout.

Messages are decoded without Foxglove's SDK (tests/foxglove_decode.py: protobuf from the schema's own
FileDescriptorSet), as an independent reader would.
"""

from __future__ import annotations

import io
import json
import math
import socket
from pathlib import Path

import pytest
from foxglove_decode import decode, stamp_ns
from mcap.reader import SeekingReader
from test_flightlog import wire_samples

from blimp import wire
from blimp.flightlog import read_log, salvage
from blimp.frames import R_world_body_from_quat
from blimp.geofence import GeofenceConfig
from blimp.vehicle import FINNED_VEHICLE, THESIS_VEHICLE
from gcs.foxglove_layout import layout, layout_json, layout_topics
from gcs.foxglove_view import PLOT_FIELDS, SUFFIXES, FoxgloveView, ViewMessage, quat_x_to
from gcs.recorder import McapRecorder

T0 = 1_766_000_000_000_000_000  # December 2025, ns since the UNIX epoch
NAN = math.nan
REPO = Path(__file__).resolve().parents[1]


def _dec(m: ViewMessage) -> dict:
    c = m.channel
    return decode(c.schema_name, c.schema_encoding, c.schema_data, c.message_encoding, m.data)


def _by_topic(out: list[ViewMessage]) -> dict[str, list[dict]]:
    got: dict[str, list[dict]] = {}
    for m in out:
        got.setdefault(m.channel.topic, []).append(_dec(m))
    return got


def _estimate(n: float, e: float, d: float, yaw: float = 0.3, wind: tuple[float, float, float] = (1.0, 0.0, 0.0),
              stamp_ns: int = 5_000_000) -> wire.StateEstimate:
    return wire.StateEstimate(stamp_ns=stamp_ns, position_ned_m=(n, e, d), velocity_ned_m_s=(0.3, 0.4, 0.0),
                              attitude_rpy_rad=(0.05, -0.02, yaw), rates_frd_rad_s=(0.0, 0.0, 0.0), wind_ned_m_s=wind,
                              position_std_m=(0.01, 0.02, 0.01), healthy=True, source="vicon")


def _status(state: str, target: tuple[float, float, float] = (2.0, 1.0, -1.5), reason: str = "operator") -> \
        wire.SupervisorStatus:
    return wire.SupervisorStatus(
        stamp_ns=7, state=state, reason=reason, controller="pid", controllers=("pid",), review=(), controller_ok=True,
        solve_time_ms=0.4, deadline_misses=0, estimate_age_s=0.02, estimator_healthy=True, link_ok=True,
        lock_holder="op", active_target_ned_m=target, queue_ned_m=((3.0, 0.0, -1.0),),
        predicted_ned_m=((0.0, 0.0, -1.0), (0.5, 0.2, -1.1), (1.0, 0.4, -1.2)), replay=False)


def test_pose_and_transforms_are_the_estimate_in_foxglove_frames_stamped_with_the_callers_clock() -> None:
    view = FoxgloveView("b1")
    est = _estimate(1.25, -2.5, -1.75, yaw=0.7)
    got = _by_topic(view.feed(est, T0 + 42))
    pose = got["/b1/pose"][0]
    assert pose["frame_id"] == "world_ned" and stamp_ns(pose["timestamp"]) == T0 + 42  # the log clock, not 1970
    p, q = pose["pose"]["position"], pose["pose"]["orientation"]
    assert (p["x"], p["y"], p["z"]) == (1.25, -2.5, -1.75)
    from blimp.frames import R_world_body

    R = R_world_body_from_quat([q["w"], q["x"], q["y"], q["z"]])
    assert max(abs(a - b) for a, b in zip(R.ravel(), R_world_body(0.05, -0.02, 0.7).ravel(), strict=True)) < 1e-12
    tf = got["/b1/tf"][0]["transforms"]
    assert [(t["parent_frame_id"], t["child_frame_id"]) for t in tf] == [("map", "world_ned"),
                                                                          ("world_ned", "base_link")]
    assert tf[0]["rotation"] == {"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}  # NWU -> NED: half a turn about north
    assert tf[1]["translation"] == {"x": 1.25, "y": -2.5, "z": -1.75}
    plot = got["/b1/plot/estimate"][0]
    assert plot["altitude_m"] == 1.75 and abs(plot["yaw_deg"] - math.degrees(0.7)) < 1e-12
    assert plot["vehicle_stamp_s"] == 0.005 and stamp_ns(plot["timestamp"]) == T0 + 42
    wind = got["/b1/scene/arrows"][0]["entities"][0]
    assert wind["id"] == "wind" and len(wind["arrows"]) == 1
    a = wind["arrows"][0]
    assert abs(a["shaft_length"] + a["head_length"] - 0.5) < 1e-9  # 1 m/s of wind: 0.5 m


def test_vehicle_scene_is_sized_from_the_description() -> None:
    for vehicle in (THESIS_VEHICLE, FINNED_VEHICLE):
        ents = {e["id"]: e for e in _dec(FoxgloveView("b1", vehicle).feed(_estimate(0, 0, -1), T0)[0])["entities"]}
        hull = ents["hull"]["spheres"][0]["size"]
        assert (hull["x"], hull["y"], hull["z"]) == (vehicle.hull_length_m, vehicle.hull_diameter_m,
                                                     vehicle.hull_diameter_m)
        g = ents["gondola"]["cubes"][0]
        assert tuple(g["pose"]["position"][k] for k in "xyz") == vehicle.gondola.position_frd_m
        assert tuple(g["size"][k] for k in "xyz") == vehicle.gondola.size_m
        props = [tuple(c["pose"]["position"][k] for k in "xyz") for c in ents["propellers"]["cylinders"]]
        assert props == [vehicle.main_prop_frd_m, vehicle.tail_prop_frd_m]
        assert len(ents["marker_posts"]["spheres"]) == len(vehicle.markers.names)
        assert all(e["frame_id"] == "base_link" and e["frame_locked"] for e in ents.values())
    assert abs(THESIS_VEHICLE.hull_diameter_m - 1.50) < 0.01


def test_the_vehicle_scene_repeats_once_a_period_and_vicon_is_throttled() -> None:
    view = FoxgloveView("b1", vicon_rate_hz=20.0, body_period_s=1.0)
    markers = wire.ViconMarkers(stamp_ns=1, frame_number=1, marker_names=("a", "b", "c"),
                                positions_ned_m=((1.0, 0.0, -2.0), (NAN, NAN, NAN), (0.0, 1.0, -2.0)))
    topics = [m.channel.topic for k in range(200) for m in view.feed(markers, T0 + k * 10_000_000)]  # 2 s at 100 Hz
    assert topics.count("/b1/scene/vehicle") == 2 and topics.count("/b1/scene/vicon") == 40
    spheres = _dec(view.feed(markers, T0 + 10**10)[-1])["entities"][0]["spheres"]
    assert [s["pose"]["position"]["x"] for s in spheres] == [1.0, 0.0]  # the occluded marker is not drawn


def test_plan_scene_targets_prediction_reference_and_geofence() -> None:
    view = FoxgloveView("b1", geofence=GeofenceConfig())
    view.feed(wire.Reference(stamp_ns=1, mode="position", u_m_s=NAN, north_m=0.5, east_m=0.25, altitude_m=1.2,
                             yaw_rad=0.0, velocity_ned_m_s=(0.0, 0.0, 0.0)), T0)
    got = _by_topic(view.feed(_status("armed"), T0 + 1))
    ents = {e["id"]: e for e in got["/b1/scene/plan"][0]["entities"]}
    assert [tuple(s["pose"]["position"][k] for k in "xyz") for s in ents["targets"]["spheres"]] == \
        [(2.0, 1.0, -1.5), (3.0, 0.0, -1.0)]
    line = ents["prediction"]["lines"][0]
    assert line["type"] == "LINE_STRIP" and [p["x"] for p in line["points"]] == [0.0, 0.5, 1.0]
    assert tuple(ents["reference"]["spheres"][0]["pose"]["position"][k] for k in "xyz") == (0.5, 0.25, -1.2)
    fence = ents["geofence"]["cubes"][0]
    assert tuple(fence["size"][k] for k in "xyz") == (40.0, 40.0, 11.0)
    no_target = _by_topic(view.feed(_status("armed", target=(NAN, NAN, NAN)), T0 + 2))
    assert len({e["id"]: e for e in no_target["/b1/scene/plan"][0]["entities"]}["targets"]["spheres"]) == 1


def test_force_arrow_points_along_the_commanded_body_force() -> None:
    view = FoxgloveView("b1")
    got = _by_topic(view.feed(wire.ForceCommand(stamp_ns=1, force_body_n=(0.0, 2.0, 0.0), controller="pid", ok=True),
                              T0))
    e = got["/b1/scene/arrows"][0]["entities"][0]
    assert e["id"] == "force" and e["frame_id"] == "base_link"
    q = e["arrows"][0]["pose"]["orientation"]
    R = R_world_body_from_quat([q.get("w", 0.0), q.get("x", 0.0), q.get("y", 0.0), q.get("z", 0.0)])
    assert abs(R[1, 0] - 1.0) < 1e-12  # +x of the arrow onto body +y
    assert abs(e["arrows"][0]["shaft_length"] + e["arrows"][0]["head_length"] - 0.5) < 1e-9  # 2 N: 0.5 m
    assert got["/b1/plot/force"][0]["norm_n"] == 2.0
    for d in ((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 0.0, -3.0), (0.3, -0.4, 0.5)):
        x, y, z, w = quat_x_to(d)
        R = R_world_body_from_quat([w, x, y, z])
        n = math.sqrt(sum(c * c for c in d))
        assert max(abs(R[i, 0] - d[i] / n) for i in range(3)) < 1e-12, d


def test_log_says_transitions_statustext_link_and_advisories_once_each() -> None:
    view = FoxgloveView("b1")

    def vs(text: str, link: bool = True, armed: bool = False) -> wire.VehicleStatus:
        return wire.VehicleStatus(stamp_ns=1, link_ok=link, heartbeat_age_s=0.1, armed=armed, system_status=4,
                                  failsafe=False, battery_voltage_v=12.0, battery_remaining_pct=90.0,
                                  last_statustext=text, commands_sent=0, replay_refused=0, signing=False)

    msgs = [view.feed(m, T0 + i) for i, m in enumerate([
        _status("disarmed", reason="start"), _status("disarmed"), _status("armed", reason="operator arm"),
        _status("hold", reason="stale estimate"), vs("Preflight ok"), vs("Preflight ok"), vs("Preflight ok", False),
        vs("Preflight ok", True, armed=True),
        wire.Advisory(stamp_ns=1, active=("wind_beyond_envelope",), text="wind 3.0 m/s beyond 2.2", wind_m_s=3.0,
                      holdable_wind_m_s=2.2, off_reference_m=NAN),
        wire.Advisory(stamp_ns=2, active=("wind_beyond_envelope",), text="again", wind_m_s=3.0, holdable_wind_m_s=2.2,
                      off_reference_m=NAN),
        wire.OperatorCommand(stamp_ns=1, operator="op", action="select_controller", argument="mpc")])]
    logs = [(stamp_ns(d["timestamp"]), d["level"], d["name"], d["message"])
            for out in msgs for t, ds in _by_topic(out).items() if t == "/b1/log" for d in ds]
    assert [(lvl, name, text) for _, lvl, name, text in logs] == [
        ("INFO", "supervisor", "start -> disarmed: start"),
        ("INFO", "supervisor", "disarmed -> armed: operator arm"),
        ("WARNING", "supervisor", "armed -> hold: stale estimate"),
        ("INFO", "vehicle", "STATUSTEXT: Preflight ok"), ("INFO", "vehicle", "link up"),
        ("WARNING", "vehicle", "link lost"), ("INFO", "vehicle", "link up"), ("INFO", "vehicle", "armed"),
        ("WARNING", "envelope", "advisory wind_beyond_envelope: wind 3.0 m/s beyond 2.2"),
        ("INFO", "operator", "op: select_controller mpc")]
    assert [t for t, *_ in logs] == sorted(t for t, *_ in logs) and logs[0][0] == T0


def test_gps_fix_becomes_a_location_fix_and_no_fix_is_not_drawn() -> None:
    view = FoxgloveView("b1")
    fix = wire.GpsFix(stamp_ns=1, valid_at_ns=0, fix_type=3, lat_deg=47.397742, lon_deg=8.545594, alt_m=489.5,
                      vel_ned_m_s=(0.0, 0.0, 0.0), eph_m=1.2, epv_m=2.0, satellites=10)
    got = _by_topic(view.feed(fix, T0))["/b1/gps"][0]
    assert (got["latitude"], got["longitude"], got["altitude"]) == (47.397742, 8.545594, 489.5)
    assert got["position_covariance"][0] == 1.2**2 and got["position_covariance_type"] == "DIAGONAL_KNOWN"
    from dataclasses import replace

    assert "/b1/gps" not in _by_topic(view.feed(replace(fix, fix_type=1), T0 + 1))


def test_plot_messages_keep_to_their_json_schema_and_leave_out_what_was_not_measured() -> None:
    view = FoxgloveView("b1")
    out = view.feed(wire.Reference(stamp_ns=1, mode="position", u_m_s=NAN, north_m=1.0, east_m=0.0, altitude_m=1.0,
                                   yaw_rad=0.0, velocity_ned_m_s=(0.0, 0.0, 0.0)), T0)
    (m,) = [m for m in out if m.channel.topic == "/b1/plot/reference"]
    body, schema = json.loads(m.data), json.loads(m.channel.schema_data)
    assert set(body) <= set(schema["properties"]) and "u_m_s" not in body and "error_m" not in body
    assert schema["title"] == m.channel.schema_name == "blimp.plot.reference"
    assert all(schema["properties"][k]["type"] == "number" for k in PLOT_FIELDS["plot/reference"])


def test_undecodable_or_foreign_samples_draw_nothing() -> None:
    view = FoxgloveView("b1")
    est = wire.encode(_estimate(0, 0, -1))
    assert view.feed_payload(wire.key("b2", "gcs/estimate"), est, T0) == []  # another vehicle
    assert view.feed_payload(wire.key("b1", "gcs/estimate"), b'{"_type":"StateEstimate","_v":1}', T0) == []
    assert view.feed_payload(wire.key("b1", "sensor/imu"), b"junk", T0) == []  # not drawn: not even decoded
    assert len(view.feed_payload(wire.key("b1", "gcs/estimate"), est, T0)) == 5  # vehicle, pose, tf, wind, plot


# ------------------------------------------------------------------------------------------------
# in the flight log


def _record(view: FoxgloveView | None) -> bytes:
    buf = io.BytesIO()
    rec = McapRecorder(buf, view=view)
    for n, (k, p) in enumerate(wire_samples("b1", 30)):
        rec.record(k, p, T0 + n * 1_000_000, b"replay=1" if n % 50 == 49 else None)
    rec.close()
    assert (rec.stats.view_messages > 0) == (view is not None)
    return buf.getvalue()


def test_the_log_gets_foxglove_channels_beside_unchanged_wire_channels() -> None:
    plain, with_view = _record(None), _record(FoxgloveView("b1"))
    a, b = read_log(io.BytesIO(plain)), read_log(io.BytesIO(with_view))
    assert (a.keys, a.key_index, a.payloads, a.log_times_ns) == (b.keys, b.key_index, b.payloads, b.log_times_ns)
    reader = SeekingReader(io.BytesIO(with_view))
    summary = reader.get_summary()
    assert summary is not None
    views = {ch.topic: ch for ch in summary.channels.values() if ch.metadata.get("view") == "foxglove"}
    assert set(views) == {f"/b1/{s}" for s in SUFFIXES}
    for ch in summary.channels.values():  # every channel's schema resolves
        assert ch.schema_id in summary.schemas, ch.topic
    decoded: dict[str, int] = {}
    first = T0
    last = T0 + len(wire_samples("b1", 30)) * 1_000_000
    for schema, channel, message in reader.iter_messages(log_time_order=True):
        if channel.topic not in views:
            continue
        assert schema is not None
        body = decode(schema.name, schema.encoding, schema.data, channel.message_encoding, message.data)
        ts = body.get("timestamp") or (body.get("entities") or body.get("transforms") or [{}])[0].get("timestamp")
        assert ts is not None and stamp_ns(ts) == message.log_time and first <= message.log_time <= last
        decoded[channel.topic] = decoded.get(channel.topic, 0) + 1
    assert set(decoded) == set(views)
    salvaged = io.BytesIO()
    salvage(io.BytesIO(with_view[: len(with_view) // 2]), salvaged)  # a crash: salvage keeps the view's marker
    c = read_log(io.BytesIO(salvaged.getvalue()))
    assert c.keys and all(not k.startswith("/") for k in c.keys)


# ------------------------------------------------------------------------------------------------
# the layout and the command line


def test_the_shipped_layout_is_the_generated_one_and_names_only_view_channels() -> None:
    shipped = (REPO / "config" / "foxglove" / "blimp_layout.json").read_text()
    assert shipped == layout_json("blimp1"), "blimp foxglove --write-layout config/foxglove/blimp_layout.json"
    data = json.loads(shipped)
    view = FoxgloveView("blimp1")
    topics = {c.topic for c in view.channels.values()}
    assert layout_topics(data) <= topics
    assert {"/blimp1/log", "/blimp1/gps", "/blimp1/scene/vehicle"} <= layout_topics(data)
    assert data["configById"]["3D!blimp"]["followTf"] == "map"
    for panel in data["configById"].values():
        for series in panel.get("paths", []):
            topic, field = series["value"].split(".", 1)
            assert field in PLOT_FIELDS[topic.removeprefix("/blimp1/")], series["value"]
    assert layout_topics(layout("b7")) <= {c.topic for c in FoxgloveView("b7").channels.values()}


def test_blimp_foxglove_refuses_a_taken_port_and_a_remote_host_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    from commands import main

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["foxglove", "--port", str(port)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"blimp foxglove: port {port} on 127.0.0.1 is already in use (another 'blimp foxglove' or "
                   "Foxglove bridge?); choose another with --port")
    assert main(["foxglove", "--host", "0.0.0.0"]) == 2
    err = capsys.readouterr().err
    assert "--host 0.0.0.0 is not loopback" in err and "--allow-remote" in err
    assert main(["foxglove", "--vehicle", "/nonexistent/vehicle.toml"]) == 2
    assert "vehicle file /nonexistent/vehicle.toml does not exist" in capsys.readouterr().err


def test_the_endpoint_advertises_every_channel_and_serves_what_the_view_makes() -> None:
    """In-process: the SDK server and channels of gcs.foxglove_live (kept alive by the Endpoint; a dropped
    context closes its channels) and a WebSocket client speaking Foxglove's protocol."""
    import gc
    import threading

    from foxglove_client import Session, watch

    from gcs.foxglove_live import start_endpoint

    view = FoxgloveView("b1")
    endpoint = start_endpoint(view.channels.values(), "127.0.0.1", 0)
    gc.collect()
    stop = threading.Event()

    def feed() -> None:
        k = 0
        while not stop.wait(0.02):
            for m in view.feed(_estimate(0.01 * k, 0.0, -1.0), T0 + k):
                endpoint.log(m)
            k += 1

    feeder = threading.Thread(target=feed)
    feeder.start()
    try:
        def enough(s: Session) -> bool:
            return sum(t == "/b1/pose" for t, _, _ in s.messages) >= 5

        s = watch(f"ws://127.0.0.1:{endpoint.port}", ["/b1/pose", "/b1/plot/estimate"], enough, timeout_s=20.0,
                  expect_topics={f"/b1/{x}" for x in SUFFIXES})
    finally:
        stop.set()
        feeder.join()
        endpoint.stop()
    assert s.server_info["op"] == "serverInfo" and len(s.channels) == len(SUFFIXES)
    assert {c["schemaName"] for t, c in s.channels.items() if t.startswith("/b1/scene/")} == {"foxglove.SceneUpdate"}
    poses = [(lt, b) for t, lt, b in s.messages if t == "/b1/pose"]
    assert len(poses) >= 5 and all(stamp_ns(b["timestamp"]) == lt for lt, b in poses)
    xs = [b["pose"]["position"]["x"] for _, b in poses]
    assert xs == sorted(xs) and xs[-1] > xs[0]  # in order, moving north
    assert any(t == "/b1/plot/estimate" and b["altitude_m"] == 1.0 for t, _, b in s.messages)


def test_a_failing_view_costs_its_own_channels_only(caplog: pytest.LogCaptureFixture) -> None:
    class Broken(FoxgloveView):
        def feed(self, msg: object, now_ns: int) -> list[ViewMessage]:
            raise RuntimeError("a bug in the view")

    buf = io.BytesIO()
    rec = McapRecorder(buf, view=Broken("b1"))
    samples = wire_samples("b1", 3)
    for n, (k, p) in enumerate(samples):
        rec.write(k, p, T0 + n)
    rec.close()
    assert len(read_log(io.BytesIO(buf.getvalue()))) == len(samples) and rec.stats.view_messages == 0
    assert rec.view_errors > 5 and sum("a bug in the view" in r.getMessage() or r.exc_info is not None
                                       for r in caplog.records) == 1  # said once


def test_blimp_log_foxglove_adds_the_view_a_recorder_would_have_written(tmp_path: Path) -> None:
    """A log recorded without the view, then given it offline: the same wire channels, and the same Foxglove
    messages byte for byte as a recorder with the view wrote (one translator, fed in the same order)."""
    from commands import main
    from gcs.foxglove_live import make_view

    plain, with_view = tmp_path / "plain.mcap", tmp_path / "recorded.mcap"
    plain.write_bytes(_record(None))
    with_view.write_bytes(_record(make_view("b1")))  # as 'blimp log record' builds it
    out = tmp_path / "added.mcap"
    assert main(["log", "foxglove", str(plain), str(out)]) == 0

    def views(path: Path) -> list[tuple[str, int, bytes]]:
        with path.open("rb") as f:
            return [(ch.topic, m.log_time, m.data) for _, ch, m in SeekingReader(f).iter_messages(log_time_order=False)
                    if ch.metadata.get("view") == "foxglove"]

    assert views(out) == views(with_view) and len(views(out)) > 100
    a, b = read_log(io.BytesIO(plain.read_bytes())), read_log(io.BytesIO(out.read_bytes()))
    assert (a.keys, a.payloads, a.log_times_ns) == (b.keys, b.payloads, b.log_times_ns)
    with out.open("rb") as f:  # replay=1 channels survive as they were
        summary = SeekingReader(f).get_summary()
    assert summary is not None and any(ch.metadata.get("replay") == "1" for ch in summary.channels.values())
    again = tmp_path / "again.mcap"  # a log that has the view: it is derived anew, not doubled
    assert main(["log", "foxglove", str(out), str(again)]) == 0 and views(again) == views(out)
    assert main(["log", "foxglove", str(out), str(again)]) == 2  # OUT exists
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(plain.read_bytes()[:-300])
    assert main(["log", "foxglove", str(cut), str(tmp_path / "x.mcap")]) == 2 and not (tmp_path / "x.mcap").exists()
