"""Foxglove's view of a flight: wire messages in, messages of Foxglove's own schemas out (pure).

One translator serves both places Foxglove reads from: the recorder writes its output into the flight
log *beside* the wire channels (:class:`gcs.recorder.McapRecorder`), and ``blimp foxglove``
(:mod:`gcs.foxglove_live`) serves it live over Foxglove's WebSocket protocol. It never opens a socket
or reads a clock: :meth:`FoxgloveView.feed` takes a ``blimp.wire`` message and the caller's time and
returns :class:`ViewMessage` records (topic, schema, encoded bytes).

Schemas are Foxglove's published ones, taken from its SDK (PyPI ``foxglove-sdk``: ``foxglove.messages``
builds and encodes them as protobuf; the schema is the SDK's ``FileDescriptorSet``), never written by
hand; the plot channels are plain JSON objects of numbers with a JSON schema generated here.

Channels, topic ``/<vehicle_id>/<suffix>`` (:data:`CHANNELS`):

============================  =========================  ===========================================
``pose``                      ``foxglove.PoseInFrame``   the estimate's pose in ``world_ned``
``tf``                        ``foxglove.FrameTransforms`` ``map`` -> ``world_ned`` -> ``base_link``
``scene/vehicle``             ``foxglove.SceneUpdate``   hull, gondola, propellers, marker posts
                                                         (the vehicle description), once a second
``scene/plan``                ``foxglove.SceneUpdate``   active and queued targets, reference point,
                                                         the controller's predicted path, geofence
``scene/arrows``              ``foxglove.SceneUpdate``   commanded force (``base_link``), estimated
                                                         wind (at the hull, ``world_ned``)
``scene/vicon``               ``foxglove.SceneUpdate``   the VICON markers as measured (20 Hz)
``gps``                       ``foxglove.LocationFix``   the GPS fix (the Map panel)
``log``                       ``foxglove.Log``           supervisor transitions, STATUSTEXT, link,
                                                         arming, advisories, operator commands
``plot/estimate`` ...         JSON (``blimp.plot.*``)    flat numbers for the Plot panel
============================  =========================  ===========================================

Frames: ``map`` is north-west-up (Foxglove's 3-D panel is z-up), ``world_ned`` this project's world
NED (a fixed 180° roll under ``map``), ``base_link`` the hull's body FRD at the centre of volume.

Clock: every Foxglove timestamp is the time the caller passes in, which is the log time of that
channel (the recorder's receive time of the wire sample, ns since the UNIX epoch; the live endpoint's
arrival time). The vehicle's own stamp stays in the wire channels (and in ``vehicle_stamp_s`` of the
plot channels): a Foxglove timeline never reads it as 1970.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from foxglove import messages as fm

from blimp import wire
from blimp.frames import quat_from_euler
from blimp.geofence import GeofenceConfig
from blimp.vehicle import THESIS_VEHICLE, VehicleDescription

ROOT_FRAME = "map"
WORLD_FRAME = "world_ned"
BODY_FRAME = "base_link"

VIEW_NAME = "foxglove"
"""The view's name in a flight log: channel metadata ``{"view": "foxglove"}`` (``blimp.flightlog.VIEW_KEY``)."""

FORCE_ARROW_M_PER_N = 0.25
WIND_ARROW_M_PER_M_S = 0.5
PROPELLER_DIAMETER_OF_HULL = 0.15
"""Drawn propeller diameter as a fraction of the hull diameter (the description has no propeller size)."""


@dataclass(frozen=True)
class ViewChannel:
    """One Foxglove channel: topic, schema (name, encoding, bytes) and message encoding."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str


@dataclass(frozen=True)
class ViewMessage:
    """One message on a view channel; ``log_time_ns`` is also every timestamp inside it."""

    channel: ViewChannel
    data: bytes
    log_time_ns: int


# ----------------------------------------------------------------------------------------------
# channels

_PROTOBUF: dict[str, Any] = {
    "pose": fm.PoseInFrame, "tf": fm.FrameTransforms, "scene/vehicle": fm.SceneUpdate, "scene/plan": fm.SceneUpdate,
    "scene/arrows": fm.SceneUpdate, "scene/vicon": fm.SceneUpdate, "gps": fm.LocationFix, "log": fm.Log,
}
PLOT_FIELDS: dict[str, dict[str, str]] = {
    "plot/estimate": {
        "north_m": "estimated position north, m", "east_m": "east, m", "altitude_m": "altitude (-down), m",
        "speed_m_s": "ground speed, m/s", "roll_deg": "roll, deg", "pitch_deg": "pitch, deg", "yaw_deg": "yaw, deg",
        "wind_north_m_s": "estimated wind north, m/s", "wind_east_m_s": "wind east, m/s",
        "wind_speed_m_s": "horizontal wind speed, m/s", "position_std_m": "largest position 1-sigma, m",
        "healthy": "1 healthy, 0 not"},
    "plot/reference": {
        "north_m": "reference north, m", "east_m": "east, m", "altitude_m": "altitude, m", "yaw_deg": "yaw, deg",
        "u_m_s": "speed-mode forward speed, m/s", "error_m": "distance estimate to reference point, m"},
    "plot/force": {
        "x_n": "commanded force body x (forward), N", "y_n": "body y (right), N", "z_n": "body z (down), N",
        "norm_n": "magnitude, N", "ok": "1 controller ok, 0 not"},
    "plot/supervisor": {
        "solve_time_ms": "controller solve time, ms", "deadline_misses": "deadline misses",
        "estimate_age_s": "estimate age, s", "target_distance_m": "distance to the active target, m",
        "armed": "1 armed/hold, 0 otherwise"},
    "plot/vehicle": {
        "battery_voltage_v": "battery voltage, V", "battery_remaining_pct": "battery remaining, %",
        "heartbeat_age_s": "heartbeat age, s", "link_ok": "1 link up", "armed": "1 armed",
        "failsafe": "1 vehicle failsafe"},
}
"""Plot channel suffix -> field -> description (every field a number; absent when not measured)."""


def plot_schema(suffix: str) -> dict[str, Any]:
    """The JSON schema of a plot channel (numbers, a ``timestamp`` in the log clock, the vehicle stamp)."""
    props: dict[str, Any] = {"timestamp": {"type": "object", "description": "log time (UNIX epoch)",
                                           "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
                             "vehicle_stamp_s": {"type": "number", "description": "the wire message's own stamp, s"}}
    props.update({k: {"type": "number", "description": d} for k, d in PLOT_FIELDS[suffix].items()})
    return {"title": "blimp." + suffix.replace("/", "."), "type": "object", "properties": props}


def _channel(topic: str, suffix: str) -> ViewChannel:
    cls = _PROTOBUF.get(suffix)
    if cls is not None:
        s = cls.get_schema()
        return ViewChannel(topic, s.name, s.encoding, bytes(s.data), "protobuf")
    schema = plot_schema(suffix)
    return ViewChannel(topic, schema["title"], "jsonschema",
                       json.dumps(schema, separators=(",", ":")).encode(), "json")


SUFFIXES: tuple[str, ...] = (*_PROTOBUF, *PLOT_FIELDS)
"""Every view channel's topic suffix (``/<vehicle_id>/<suffix>``)."""


_VICON_KEY_SUFFIX = "/" + wire.ViconMarkers.TOPIC


def view_topic(vehicle_id: str, suffix: str) -> str:
    """``/<vehicle_id>/<suffix>``: a Foxglove topic (never a zenoh key: zenoh keys have no leading slash)."""
    wire.key(vehicle_id, suffix)  # the same vehicle-id rules
    return f"/{vehicle_id}/{suffix}"


# ----------------------------------------------------------------------------------------------
# small builders


def _ts(ns: int) -> fm.Timestamp:
    return fm.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _finite(v: Iterable[float]) -> bool:
    return all(math.isfinite(float(c)) for c in v)


def _v3(v: Sequence[float]) -> fm.Vector3:
    return fm.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _p3(v: Sequence[float]) -> fm.Point3:
    return fm.Point3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _q(x: float, y: float, z: float, w: float) -> fm.Quaternion:
    return fm.Quaternion(x=x, y=y, z=z, w=w)


IDENTITY = (0.0, 0.0, 0.0, 1.0)
NED_IN_MAP = (1.0, 0.0, 0.0, 0.0)
"""``map`` (north-west-up) -> ``world_ned``: 180° about north, ``p_map = diag(1, -1, -1) p_ned``."""


def attitude_quaternion(rpy: Sequence[float]) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of the body FRD -> world NED rotation (Foxglove's order)."""
    w, x, y, z = (float(c) for c in quat_from_euler(float(rpy[0]), float(rpy[1]), float(rpy[2])))
    return x, y, z, w


def quat_x_to(d: Sequence[float]) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` turning +x onto the direction ``d`` (Foxglove arrows point along their pose's +x)."""
    n = math.sqrt(sum(float(c) ** 2 for c in d))
    dx, dy, dz = (float(c) / n for c in d)
    w = 1.0 + dx
    if w < 1e-9:  # opposite to +x: half a turn about z
        return 0.0, 0.0, 1.0, 0.0
    qy, qz = -dz, dy
    m = math.sqrt(w * w + qy * qy + qz * qz)
    return 0.0, qy / m, qz / m, w / m


def _pose(position: Sequence[float] = (0.0, 0.0, 0.0),
          q: tuple[float, float, float, float] = IDENTITY) -> fm.Pose:
    return fm.Pose(position=_v3(position), orientation=_q(*q))


def _color(r: float, g: float, b: float, a: float = 1.0) -> fm.Color:
    return fm.Color(r=r, g=g, b=b, a=a)


def _entity(ns: int, ident: str, frame: str, **primitives: Any) -> fm.SceneEntity:
    return fm.SceneEntity(timestamp=_ts(ns), frame_id=frame, id=ident, lifetime=fm.Duration(sec=0, nsec=0),
                          frame_locked=True, **primitives)


def _arrow(origin: Sequence[float], vector: Sequence[float], scale: float, color: fm.Color,
           diameter: float) -> fm.ArrowPrimitive | None:
    length = scale * math.sqrt(sum(float(c) ** 2 for c in vector))
    if not math.isfinite(length) or length < 0.02:
        return None
    head = min(0.25, 0.35 * length)
    return fm.ArrowPrimitive(pose=_pose(origin, quat_x_to(vector)), shaft_length=length - head,
                             shaft_diameter=diameter, head_length=head, head_diameter=2.5 * diameter, color=color)


_LEVEL: dict[str, fm.LogLevel] = {wire.SupervisorState.ESTOP: fm.LogLevel.Error,
                                  wire.SupervisorState.FAILSAFE: fm.LogLevel.Error,
                                  wire.SupervisorState.HOLD: fm.LogLevel.Warning}


# ----------------------------------------------------------------------------------------------
# the view


class FoxgloveView:
    """Wire messages of one vehicle -> Foxglove messages; keeps only what it needs to draw and to notice changes.

    ``vehicle``: the description the hull, gondola, propellers and marker posts are drawn from.
    ``geofence``: the box drawn in the plan scene (None: none). ``vicon_rate_hz`` throttles the measured
    markers; ``body_period_s`` is how often the (static) vehicle scene is repeated, so a viewer that joins
    late or seeks in a log still has it.
    """

    def __init__(self, vehicle_id: str, vehicle: VehicleDescription = THESIS_VEHICLE, *,
                 geofence: GeofenceConfig | None = None, vicon_rate_hz: float = 20.0,
                 body_period_s: float = 1.0) -> None:
        self.vehicle_id = vehicle_id
        self.vehicle = vehicle
        self.geofence = geofence
        self.channels: dict[str, ViewChannel] = {s: _channel(view_topic(vehicle_id, s), s) for s in SUFFIXES}
        self._prefix = wire.key(vehicle_id, "")
        self._vicon_period_ns = round(1e9 / vicon_rate_hz)
        self._body_period_ns = round(body_period_s * 1e9)
        self._next_vicon_ns: int | None = None
        self._next_body_ns: int | None = None
        self._estimate: wire.StateEstimate | None = None
        self._reference: wire.Reference | None = None
        self._supervisor: wire.SupervisorStatus | None = None
        self._vehicle: wire.VehicleStatus | None = None
        self._advisory: tuple[str, ...] = ()
        self.messages = 0
        """View messages produced so far."""
        self._handlers: dict[type, Callable[[Any, int, list[ViewMessage]], None]] = {
            wire.StateEstimate: self._on_estimate, wire.ForceCommand: self._on_force,
            wire.Reference: self._on_reference, wire.SupervisorStatus: self._on_supervisor,
            wire.VehicleStatus: self._on_vehicle, wire.GpsFix: self._on_gps, wire.ViconMarkers: self._on_vicon,
            wire.Advisory: self._on_advisory, wire.OperatorCommand: self._on_operator_command,
            wire.OperatorTargets: self._on_operator_targets, wire.VehicleCommand: self._on_vehicle_command,
        }
        self._topics = {cls.TOPIC for cls in self._handlers}  # type: ignore[attr-defined]

    def topic(self, suffix: str) -> str:
        return self.channels[suffix].topic

    def wants(self, key: str) -> bool:
        """Whether a zenoh key carries something this view draws (cheap: decide before decoding)."""
        return key.startswith(self._prefix) and key[len(self._prefix):] in self._topics

    def feed_payload(self, key: str, payload: bytes, now_ns: int) -> list[ViewMessage]:
        """The view of one zenoh sample (key, wire bytes) at ``now_ns``; [] for what it does not draw or
        cannot decode (the wire channel keeps such a payload as it was)."""
        if not self.wants(key):
            return []
        if key.endswith(_VICON_KEY_SUFFIX) and self._quiet_until(now_ns):
            return []  # a VICON frame inside its throttle period makes nothing: not decoded (100 Hz)
        try:
            msg = wire.decode(payload)
        except wire.WireError:
            return []
        return self.feed(msg, now_ns)

    def _quiet_until(self, now_ns: int) -> bool:
        """Neither the VICON throttle nor the vehicle scene's period is due at ``now_ns``."""
        return (self._next_vicon_ns is not None and now_ns < self._next_vicon_ns
                and self._next_body_ns is not None and now_ns < self._next_body_ns)

    def feed(self, msg: Any, now_ns: int) -> list[ViewMessage]:
        """The Foxglove messages one wire message makes at ``now_ns`` (ns; every timestamp they carry)."""
        out: list[ViewMessage] = []
        if self._next_body_ns is None or now_ns >= self._next_body_ns:
            self._next_body_ns = now_ns + self._body_period_ns
            self._emit(out, "scene/vehicle", self.vehicle_scene(now_ns), now_ns)
        handler = self._handlers.get(type(msg))
        if handler is not None:
            handler(msg, now_ns, out)
        self.messages += len(out)
        return out

    # -- output

    def _emit(self, out: list[ViewMessage], suffix: str, msg: Any, now_ns: int) -> None:
        out.append(ViewMessage(self.channels[suffix], msg.encode(), now_ns))

    def _plot(self, out: list[ViewMessage], suffix: str, stamp_ns: int, now_ns: int, **values: float) -> None:
        body: dict[str, Any] = {"timestamp": {"sec": now_ns // 1_000_000_000, "nsec": now_ns % 1_000_000_000},
                                "vehicle_stamp_s": stamp_ns * 1e-9}
        body.update({k: float(v) for k, v in values.items() if math.isfinite(float(v))})
        out.append(ViewMessage(self.channels[suffix], json.dumps(body, separators=(",", ":")).encode(), now_ns))

    def _log(self, out: list[ViewMessage], now_ns: int, name: str, text: str,
             level: fm.LogLevel = fm.LogLevel.Info) -> None:
        self._emit(out, "log", fm.Log(timestamp=_ts(now_ns), level=level, message=text, name=name), now_ns)

    # -- scenes

    def vehicle_scene(self, now_ns: int) -> fm.SceneUpdate:
        """Hull (the description's ellipsoid), gondola, propellers and marker posts, in ``base_link``."""
        v = self.vehicle
        length, diameter = v.hull_length_m, v.hull_diameter_m
        prop_d = PROPELLER_DIAMETER_OF_HULL * diameter
        z_onto_x = (0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5))  # a cylinder's axis (its z) onto body x: main
        z_onto_y = (-math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))  # ... onto body y: the tail's side thrust
        grey = _color(0.35, 0.35, 0.38)
        return fm.SceneUpdate(entities=[
            _entity(now_ns, "hull", BODY_FRAME, spheres=[fm.SpherePrimitive(
                pose=_pose(), size=_v3((length, diameter, diameter)), color=_color(0.85, 0.85, 0.9, 0.55))]),
            _entity(now_ns, "gondola", BODY_FRAME, cubes=[fm.CubePrimitive(
                pose=_pose(v.gondola.position_frd_m), size=_v3(v.gondola.size_m), color=grey)]),
            _entity(now_ns, "propellers", BODY_FRAME, cylinders=[
                fm.CylinderPrimitive(pose=_pose(v.main_prop_frd_m, z_onto_x), size=_v3((prop_d, prop_d, 0.02)),
                                     bottom_scale=1.0, top_scale=1.0, color=_color(0.1, 0.1, 0.1, 0.8)),
                fm.CylinderPrimitive(pose=_pose(v.tail_prop_frd_m, z_onto_y), size=_v3((prop_d, prop_d, 0.02)),
                                     bottom_scale=1.0, top_scale=1.0, color=_color(0.1, 0.1, 0.1, 0.8))]),
            _entity(now_ns, "marker_posts", BODY_FRAME, spheres=[
                fm.SpherePrimitive(pose=_pose(p), size=_v3((0.05, 0.05, 0.05)), color=_color(0.2, 0.8, 0.2))
                for p in v.markers.positions_frd_m]),
        ])

    def _plan_scene(self, st: wire.SupervisorStatus, now_ns: int) -> fm.SceneUpdate:
        spheres = []
        if _finite(st.active_target_ned_m):
            spheres.append(fm.SpherePrimitive(pose=_pose(st.active_target_ned_m), size=_v3((0.3, 0.3, 0.3)),
                                              color=_color(1.0, 0.4, 0.1)))
        spheres += [fm.SpherePrimitive(pose=_pose(p), size=_v3((0.2, 0.2, 0.2)), color=_color(1.0, 0.8, 0.1, 0.8))
                    for p in st.queue_ned_m if _finite(p)]
        path = [_p3(p) for p in st.predicted_ned_m if _finite(p)]
        lines = [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=_pose(), thickness=0.03,
                                  scale_invariant=False, points=path, color=_color(0.1, 0.6, 1.0))
                 ] if len(path) >= 2 else []
        entities = [_entity(now_ns, "targets", WORLD_FRAME, spheres=spheres),
                    _entity(now_ns, "prediction", WORLD_FRAME, lines=lines)]
        ref = self._reference
        ref_point = None if ref is None else (ref.north_m, ref.east_m, -ref.altitude_m)
        entities.append(_entity(now_ns, "reference", WORLD_FRAME, spheres=[fm.SpherePrimitive(
            pose=_pose(ref_point), size=_v3((0.12, 0.12, 0.12)), color=_color(0.2, 0.9, 0.3))]
            if ref_point is not None and _finite(ref_point) else []))
        if self.geofence is not None:
            f = self.geofence
            lo, hi = (f.north_m[0], f.east_m[0], f.down_m[0]), (f.north_m[1], f.east_m[1], f.down_m[1])
            entities.append(_entity(now_ns, "geofence", WORLD_FRAME, cubes=[fm.CubePrimitive(
                pose=_pose([(a + b) / 2 for a, b in zip(lo, hi, strict=True)]),
                size=_v3([b - a for a, b in zip(lo, hi, strict=True)]), color=_color(1.0, 0.2, 0.2, 0.06))]))
        return fm.SceneUpdate(entities=entities)

    # -- handlers (one per wire type)

    def _on_estimate(self, est: wire.StateEstimate, now_ns: int, out: list[ViewMessage]) -> None:
        self._estimate = est
        p, rpy = est.position_ned_m, est.attitude_rpy_rad
        if _finite(p) and _finite(rpy):
            q = attitude_quaternion(rpy)
            self._emit(out, "pose", fm.PoseInFrame(timestamp=_ts(now_ns), frame_id=WORLD_FRAME, pose=_pose(p, q)),
                       now_ns)
            self._emit(out, "tf", fm.FrameTransforms(transforms=[
                fm.FrameTransform(timestamp=_ts(now_ns), parent_frame_id=ROOT_FRAME, child_frame_id=WORLD_FRAME,
                                  translation=_v3((0.0, 0.0, 0.0)), rotation=_q(*NED_IN_MAP)),
                fm.FrameTransform(timestamp=_ts(now_ns), parent_frame_id=WORLD_FRAME, child_frame_id=BODY_FRAME,
                                  translation=_v3(p), rotation=_q(*q))]), now_ns)
        wind = est.wind_ned_m_s
        above = (p[0], p[1], p[2] - 0.6 * self.vehicle.hull_diameter_m - 0.3)
        arrow = _arrow(above, wind, WIND_ARROW_M_PER_M_S, _color(0.1, 0.8, 0.9), 0.04) \
            if _finite(p) and _finite(wind) else None
        self._emit(out, "scene/arrows", fm.SceneUpdate(entities=[
            _entity(now_ns, "wind", WORLD_FRAME, arrows=[arrow] if arrow else [])]), now_ns)
        v = est.velocity_ned_m_s
        self._plot(out, "plot/estimate", est.stamp_ns, now_ns, north_m=p[0], east_m=p[1], altitude_m=-p[2],
                   speed_m_s=math.hypot(v[0], v[1], v[2]), roll_deg=math.degrees(rpy[0]),
                   pitch_deg=math.degrees(rpy[1]), yaw_deg=math.degrees(rpy[2]), wind_north_m_s=wind[0],
                   wind_east_m_s=wind[1], wind_speed_m_s=math.hypot(wind[0], wind[1]),
                   position_std_m=max(est.position_std_m), healthy=float(est.healthy))

    def _on_force(self, cmd: wire.ForceCommand, now_ns: int, out: list[ViewMessage]) -> None:
        f = cmd.force_body_n
        arrow = _arrow((0.0, 0.0, 0.0), f, FORCE_ARROW_M_PER_N, _color(0.9, 0.2, 0.8), 0.03) if _finite(f) else None
        self._emit(out, "scene/arrows", fm.SceneUpdate(entities=[
            _entity(now_ns, "force", BODY_FRAME, arrows=[arrow] if arrow else [])]), now_ns)
        self._plot(out, "plot/force", cmd.stamp_ns, now_ns, x_n=f[0], y_n=f[1], z_n=f[2],
                   norm_n=math.hypot(f[0], f[1], f[2]), ok=float(cmd.ok))

    def _on_reference(self, ref: wire.Reference, now_ns: int, out: list[ViewMessage]) -> None:
        self._reference = ref
        est = self._estimate
        point = (ref.north_m, ref.east_m, -ref.altitude_m)
        error = math.dist(est.position_ned_m, point) if est is not None else math.nan
        self._plot(out, "plot/reference", ref.stamp_ns, now_ns, north_m=ref.north_m, east_m=ref.east_m,
                   altitude_m=ref.altitude_m, yaw_deg=math.degrees(ref.yaw_rad), u_m_s=ref.u_m_s, error_m=error)

    def _on_supervisor(self, st: wire.SupervisorStatus, now_ns: int, out: list[ViewMessage]) -> None:
        prev, self._supervisor = self._supervisor, st
        if prev is None or prev.state != st.state:
            was = "start" if prev is None else prev.state
            self._log(out, now_ns, "supervisor", f"{was} -> {st.state}: {st.reason}",
                      _LEVEL.get(st.state, fm.LogLevel.Info))
        if prev is not None and prev.controller != st.controller:
            self._log(out, now_ns, "supervisor", f"controller {prev.controller} -> {st.controller}")
        if prev is not None and prev.lock_holder != st.lock_holder:
            self._log(out, now_ns, "supervisor", f"control lock: {st.lock_holder or 'free'}")
        self._emit(out, "scene/plan", self._plan_scene(st, now_ns), now_ns)
        est = self._estimate
        target = math.dist(est.position_ned_m, st.active_target_ned_m) if est is not None else math.nan
        self._plot(out, "plot/supervisor", st.stamp_ns, now_ns, solve_time_ms=st.solve_time_ms,
                   deadline_misses=st.deadline_misses, estimate_age_s=st.estimate_age_s, target_distance_m=target,
                   armed=float(st.state in (wire.SupervisorState.ARMED, wire.SupervisorState.HOLD)))

    def _on_vehicle(self, vs: wire.VehicleStatus, now_ns: int, out: list[ViewMessage]) -> None:
        prev, self._vehicle = self._vehicle, vs
        if vs.last_statustext and (prev is None or prev.last_statustext != vs.last_statustext):
            self._log(out, now_ns, "vehicle", f"STATUSTEXT: {vs.last_statustext}")
        if prev is None or prev.link_ok != vs.link_ok:
            self._log(out, now_ns, "vehicle", "link up" if vs.link_ok else "link lost",
                      fm.LogLevel.Info if vs.link_ok else fm.LogLevel.Warning)
        if prev is not None and prev.armed != vs.armed:
            self._log(out, now_ns, "vehicle", "armed" if vs.armed else "disarmed")
        if (prev is None and vs.failsafe) or (prev is not None and prev.failsafe != vs.failsafe):
            self._log(out, now_ns, "vehicle", "failsafe" if vs.failsafe else "failsafe cleared",
                      fm.LogLevel.Error if vs.failsafe else fm.LogLevel.Info)
        self._plot(out, "plot/vehicle", vs.stamp_ns, now_ns, battery_voltage_v=vs.battery_voltage_v,
                   battery_remaining_pct=vs.battery_remaining_pct, heartbeat_age_s=vs.heartbeat_age_s,
                   link_ok=float(vs.link_ok), armed=float(vs.armed), failsafe=float(vs.failsafe))

    def _on_gps(self, fix: wire.GpsFix, now_ns: int, out: list[ViewMessage]) -> None:
        if fix.fix_type < 2 or not _finite((fix.lat_deg, fix.lon_deg)):
            return
        known = _finite((fix.eph_m, fix.epv_m))
        cov = [fix.eph_m**2, 0.0, 0.0, 0.0, fix.eph_m**2, 0.0, 0.0, 0.0, fix.epv_m**2] if known else [0.0] * 9
        self._emit(out, "gps", fm.LocationFix(
            timestamp=_ts(now_ns), frame_id=BODY_FRAME, latitude=fix.lat_deg, longitude=fix.lon_deg,
            altitude=fix.alt_m if math.isfinite(fix.alt_m) else 0.0, position_covariance=cov,
            position_covariance_type=(fm.LocationFixPositionCovarianceType.DiagonalKnown if known
                                      else fm.LocationFixPositionCovarianceType.Unknown)), now_ns)

    def _on_vicon(self, m: wire.ViconMarkers, now_ns: int, out: list[ViewMessage]) -> None:
        if self._next_vicon_ns is not None and now_ns < self._next_vicon_ns:
            return
        self._next_vicon_ns = now_ns + self._vicon_period_ns
        self._emit(out, "scene/vicon", fm.SceneUpdate(entities=[_entity(now_ns, "vicon", WORLD_FRAME, spheres=[
            fm.SpherePrimitive(pose=_pose(p), size=_v3((0.07, 0.07, 0.07)), color=_color(1.0, 0.1, 0.1))
            for p in m.positions_ned_m if _finite(p)])]), now_ns)

    def _on_advisory(self, adv: wire.Advisory, now_ns: int, out: list[ViewMessage]) -> None:
        if tuple(adv.active) == self._advisory:
            return
        self._advisory = tuple(adv.active)
        if adv.active:
            self._log(out, now_ns, "envelope", f"advisory {', '.join(adv.active)}: {adv.text}", fm.LogLevel.Warning)
        else:
            self._log(out, now_ns, "envelope", "advisories cleared")

    def _on_operator_command(self, cmd: wire.OperatorCommand, now_ns: int, out: list[ViewMessage]) -> None:
        arg = f" {cmd.argument}" if cmd.argument else ""
        self._log(out, now_ns, "operator", f"{cmd.operator}: {cmd.action}{arg}")

    def _on_operator_targets(self, t: wire.OperatorTargets, now_ns: int, out: list[ViewMessage]) -> None:
        pts = "; ".join(f"N {p[0]:.2f} E {p[1]:.2f} alt {-p[2]:.2f}" for p in t.points_ned_m[:5])
        more = f" (+{len(t.points_ned_m) - 5})" if len(t.points_ned_m) > 5 else ""
        self._log(out, now_ns, "operator", f"{t.operator}: targets {t.action} {pts}{more}".rstrip())

    def _on_vehicle_command(self, cmd: wire.VehicleCommand, now_ns: int, out: list[ViewMessage]) -> None:
        self._log(out, now_ns, "supervisor", f"vehicle command {cmd.action}: {cmd.reason}")


__all__ = ["BODY_FRAME", "PLOT_FIELDS", "ROOT_FRAME", "SUFFIXES", "VIEW_NAME", "WORLD_FRAME", "FoxgloveView",
           "ViewChannel", "ViewMessage", "attitude_quaternion", "plot_schema", "quat_x_to", "view_topic"]
