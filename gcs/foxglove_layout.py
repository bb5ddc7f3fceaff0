"""The Foxglove layout shipped in ``config/foxglove/blimp_layout.json``: built here, for any vehicle id.

Foxglove's layout file as the app exports it and reads with "Layouts" -> "Import from file...":
``configById`` (one configuration per panel, ids ``TYPE!name``) and ``layout`` (the split tree). Panels:
the 3-D panel in the ``map`` frame (north-west-up) with every scene topic of :mod:`gcs.foxglove_view`,
plots of altitude, horizontal position, commanded force and wind against time, the log
(``foxglove.Log``: supervisor transitions, STATUSTEXT, advisories) and the map (``foxglove.LocationFix``).
``blimp foxglove --write-layout FILE --vehicle-id ID`` writes it for another vehicle; a test holds the
shipped file equal to :func:`layout_json` of ``blimp1``.
"""

from __future__ import annotations

import json
from typing import Any

from gcs.foxglove_view import ROOT_FRAME, view_topic

SHIPPED_VEHICLE_ID = "blimp1"


def _plot(title: str, series: list[tuple[str, str]]) -> dict[str, Any]:
    return {"title": title, "paths": [{"value": v, "enabled": True, "timestampMethod": "receiveTime", "label": label}
                                      for v, label in series],
            "showLegend": True, "legendDisplay": "floating", "isSynced": True, "xAxisVal": "timestamp",
            "followingViewWidth": 60}


def layout(vehicle_id: str = SHIPPED_VEHICLE_ID) -> dict[str, Any]:
    """The layout for ``vehicle_id`` (topics ``/<vehicle_id>/...``)."""
    def t(suffix: str) -> str:
        return view_topic(vehicle_id, suffix)

    est, ref, force = t("plot/estimate"), t("plot/reference"), t("plot/force")
    scenes = ("scene/vehicle", "scene/plan", "scene/arrows", "scene/vicon")
    scene_topics: dict[str, dict[str, Any]] = {t(s): {"visible": True} for s in scenes}
    scene_topics[t("pose")] = {"visible": True, "type": "axis", "axisScale": 0.6}
    config: dict[str, Any] = {
        "3D!blimp": {
            "followTf": ROOT_FRAME, "followMode": "follow-none",
            "scene": {"transforms": {"showLabel": False, "axisScale": 0.5}},
            "transforms": {}, "topics": scene_topics,
            "layers": {"grid": {"layerId": "foxglove.Grid", "visible": True, "frameId": ROOT_FRAME, "size": 40,
                                "divisions": 40, "lineWidth": 1, "position": [0, 0, 0], "rotation": [0, 0, 0]}},
            "cameraState": {"perspective": True, "distance": 18, "phi": 55, "thetaOffset": 45,
                            "target": [0, 0, 0], "targetOffset": [0, 0, 0], "targetOrientation": [0, 0, 0, 1],
                            "fovy": 45, "near": 0.01, "far": 5000},
        },
        "Plot!altitude": _plot("altitude, m", [(f"{est}.altitude_m", "estimate"), (f"{ref}.altitude_m", "reference")]),
        "Plot!horizontal": _plot("north / east, m", [(f"{est}.north_m", "north"), (f"{ref}.north_m", "north ref"),
                                                     (f"{est}.east_m", "east"), (f"{ref}.east_m", "east ref")]),
        "Plot!force": _plot("commanded force, N", [(f"{force}.x_n", "x fwd"), (f"{force}.y_n", "y right"),
                                                   (f"{force}.z_n", "z down")]),
        "Plot!wind": _plot("wind, m/s", [(f"{est}.wind_speed_m_s", "speed"), (f"{est}.wind_north_m_s", "north"),
                                         (f"{est}.wind_east_m_s", "east")]),
        "RosOut!log": {"searchTerms": [], "minLogLevel": 1, "topicToRender": t("log")},
        "map!gps": {"layer": "map", "zoomLevel": 19, "disabledTopics": [], "followTopic": t("gps")},
    }
    tree = {"direction": "row", "splitPercentage": 55, "first": "3D!blimp",
            "second": {"direction": "column", "splitPercentage": 66,
                       "first": {"direction": "column", "splitPercentage": 50,
                                 "first": {"direction": "row", "first": "Plot!altitude", "second": "Plot!horizontal"},
                                 "second": {"direction": "row", "first": "Plot!force", "second": "Plot!wind"}},
                       "second": {"direction": "row", "splitPercentage": 60, "first": "RosOut!log",
                                  "second": "map!gps"}}}
    return {"configById": config, "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1},
            "layout": tree}


def layout_json(vehicle_id: str = SHIPPED_VEHICLE_ID) -> str:
    """:func:`layout` as the file's text (indented, a final newline)."""
    return json.dumps(layout(vehicle_id), indent=2) + "\n"


def layout_topics(data: dict[str, Any]) -> set[str]:
    """Every topic a layout names (3-D topics, plot series' topics, the log's and the map's)."""
    found: set[str] = set()
    for panel in data["configById"].values():
        found |= set(panel.get("topics", {}))
        found |= {p["value"].split(".", 1)[0] for p in panel.get("paths", [])}
        found |= {panel[k] for k in ("topicToRender", "followTopic") if k in panel}
    return found
