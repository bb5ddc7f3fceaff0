"""Foxglove well-known-schema messages (JSON) so a recorded flight plays back in Foxglove's 3-D panel.

These are *not* ``blimp.wire`` types: they follow Foxglove's published schemas and carry no
``_type``/``_v`` envelope. Topics (keys ``blimp/<id>/<topic>``) and the MCAP schema name the
recorder must register for each (message encoding ``json``) are in :data:`TOPICS`:

* ``foxglove/pose``       -> ``foxglove.PoseInFrame``: the estimated pose, frame ``world_ned``.
* ``foxglove/transforms`` -> ``foxglove.FrameTransforms``: ``map`` -> ``world_ned`` (a fixed 180°
  roll: Foxglove's 3-D view is z-up, so ``map`` is north-west-up and ``world_ned`` is this
  project's world NED) and ``world_ned`` -> ``base_link`` (the hull, body FRD).
* ``foxglove/scene``      -> ``foxglove.SceneUpdate``: the hull ellipsoid, the active and queued
  targets, the MPC's predicted path, the geofence box.

Set the 3-D panel's display frame to ``map``. Timestamps are ``{"sec", "nsec"}`` from the stamp.
Pure functions: values in, ``bytes`` out.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

from blimp.frames import quat_from_euler
from blimp.vehicle import THESIS_VEHICLE
from blimp.wire import StateEstimate, Vec3

POSE_TOPIC = "foxglove/pose"
TRANSFORMS_TOPIC = "foxglove/transforms"
SCENE_TOPIC = "foxglove/scene"
TOPICS: dict[str, str] = {
    POSE_TOPIC: "foxglove.PoseInFrame",
    TRANSFORMS_TOPIC: "foxglove.FrameTransforms",
    SCENE_TOPIC: "foxglove.SceneUpdate",
}
"""Topic -> Foxglove schema name (MCAP schema encoding ``jsonschema``, message encoding ``json``)."""

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_TRANSFORM = {"type": "object", "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                                               "child_frame_id": {"type": "string"}, "translation": _VEC3,
                                               "rotation": _QUAT}}
_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": {"timestamp": _TIME, "frame_id": {"type": "string"},
                             "pose": {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}},
    "foxglove.FrameTransforms": {"transforms": {"type": "array", "items": _TRANSFORM}},
    "foxglove.SceneUpdate": {"deletions": {"type": "array", "items": {"type": "object"}},
                             "entities": {"type": "array", "items": {"type": "object"}}},
}


def json_schema(schema_name: str) -> dict[str, Any]:
    """The JSON schema the recorder registers for a Foxglove type (its top level, after Foxglove's
    published schema; Foxglove recognises the type by the schema name)."""
    return {"title": schema_name, "description": f"Foxglove well-known schema {schema_name} (JSON encoding)",
            "type": "object", "properties": _SCHEMAS[schema_name]}


ROOT_FRAME = "map"
WORLD_FRAME = "world_ned"
BODY_FRAME = "base_link"
_NED_IN_NWU = {"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}  # 180° about north: NWU -> NED


def _time(stamp_ns: int) -> dict[str, int]:
    return {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}


def _vec(v: Sequence[float]) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(rpy: Sequence[float]) -> dict[str, float]:
    w, x, y, z = (float(c) for c in quat_from_euler(float(rpy[0]), float(rpy[1]), float(rpy[2])))
    return {"x": x, "y": y, "z": z, "w": w}


def _dumps(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def _finite(v: Sequence[float]) -> bool:
    return all(math.isfinite(float(c)) for c in v)


def pose_in_frame(est: StateEstimate) -> bytes:
    """``foxglove.PoseInFrame`` of the estimate (position NED, orientation body FRD in NED)."""
    return _dumps({"timestamp": _time(est.stamp_ns), "frame_id": WORLD_FRAME,
                   "pose": {"position": _vec(est.position_ned_m), "orientation": _quat(est.attitude_rpy_rad)}})


def frame_transforms(est: StateEstimate) -> bytes:
    """``foxglove.FrameTransforms``: map (NWU, z up) -> world_ned -> base_link (FRD)."""
    t = _time(est.stamp_ns)
    return _dumps({"transforms": [
        {"timestamp": t, "parent_frame_id": ROOT_FRAME, "child_frame_id": WORLD_FRAME,
         "translation": _vec((0.0, 0.0, 0.0)), "rotation": _NED_IN_NWU},
        {"timestamp": t, "parent_frame_id": WORLD_FRAME, "child_frame_id": BODY_FRAME,
         "translation": _vec(est.position_ned_m), "rotation": _quat(est.attitude_rpy_rad)},
    ]})


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def _entity(stamp_ns: int, ident: str, frame: str, **primitives: list[dict[str, Any]]) -> dict[str, Any]:
    e: dict[str, Any] = {"timestamp": _time(stamp_ns), "frame_id": frame, "id": ident,
                         "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True, "metadata": []}
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        e[kind] = primitives.get(kind, [])
    return e


def scene_update(stamp_ns: int, *, hull_length_m: float = THESIS_VEHICLE.hull_length_m,
                 hull_diameter_m: float = THESIS_VEHICLE.hull_diameter_m,
                 active_target_ned_m: Vec3 | None = None, queue_ned_m: Sequence[Vec3] = (),
                 predicted_ned_m: Sequence[Vec3] = (), geofence: tuple[Vec3, Vec3] | None = None) -> bytes:
    """``foxglove.SceneUpdate``: hull (in base_link), targets, predicted path and geofence (in world_ned).

    The hull is the vehicle description's ellipsoid (``VehicleDescription.hull_length_m`` and
    ``hull_diameter_m``; default the thesis blimp's, 3 m × 1.50 m)."""
    entities = [_entity(stamp_ns, "hull", BODY_FRAME, spheres=[{
        "pose": {"position": _vec((0.0, 0.0, 0.0)), "orientation": _IDENTITY},
        "size": _vec((hull_length_m, hull_diameter_m, hull_diameter_m)), "color": _color(0.85, 0.85, 0.9, 0.8)}])]
    targets = []
    if active_target_ned_m is not None and _finite(active_target_ned_m):
        targets.append({"pose": {"position": _vec(active_target_ned_m), "orientation": _IDENTITY},
                        "size": _vec((0.3, 0.3, 0.3)), "color": _color(1.0, 0.3, 0.1)})
    for p in queue_ned_m:
        if _finite(p):
            targets.append({"pose": {"position": _vec(p), "orientation": _IDENTITY},
                            "size": _vec((0.2, 0.2, 0.2)), "color": _color(1.0, 0.8, 0.1, 0.8)})
    entities.append(_entity(stamp_ns, "targets", WORLD_FRAME, spheres=targets))
    path = [_vec(p) for p in predicted_ned_m if _finite(p)]
    lines = []
    if len(path) >= 2:
        lines.append({"type": 0, "pose": {"position": _vec((0.0, 0.0, 0.0)), "orientation": _IDENTITY},
                      "thickness": 0.03, "scale_invariant": False, "points": path, "color": _color(0.1, 0.6, 1.0),
                      "colors": [], "indices": []})
    entities.append(_entity(stamp_ns, "prediction", WORLD_FRAME, lines=lines))
    if geofence is not None:
        lo, hi = geofence
        centre = tuple((a + b) / 2 for a, b in zip(lo, hi, strict=True))
        size = tuple(b - a for a, b in zip(lo, hi, strict=True))
        entities.append(_entity(stamp_ns, "geofence", WORLD_FRAME, cubes=[{
            "pose": {"position": _vec(centre), "orientation": _IDENTITY}, "size": _vec(size),
            "color": _color(0.2, 1.0, 0.2, 0.08)}]))
    return _dumps({"deletions": [], "entities": entities})
