"""The Foxglove layout shipped for ``oasis monitor --foxglove`` (docs/monitor/oasis-foxglove-layout.json).

Classic Foxglove layout JSON (``configById`` + a mosaic ``layout``), which both Foxglove and
Lichtblick import (Layouts -> Import from file). Panels:

- 3D: landmarks (ellipsoids coloured by semantic group, labels), trajectories, the corrected pose
  and the frame tree, displayed in the z-up ``map`` frame following the vehicle;
- Image: the camera (``/camera/image``) with the discovered-mask outlines (``/viz/masks``);
- Image: the sonar fan (``/viz/sonar_fan``);
- State transitions of the MAVLink output state, a plot of component latencies;
- Raw messages: ``/autopilot/output`` and ``/health/supervisor``; Log: ``/viz/warnings``.

``python -m onboard.monitor.layout > docs/monitor/oasis-foxglove-layout.json`` regenerates it.
"""

from __future__ import annotations

import json
import sys
from typing import Any

MAP_3D = "3D!oasis_map"
CAMERA = "Image!oasis_camera"
SONAR = "Image!oasis_sonar"
OUTPUT_STATE = "StateTransitions!oasis_output"
LATENCY = "Plot!oasis_latency"
OUTPUT_RAW = "RawMessages!oasis_output"
SUPERVISOR_RAW = "RawMessages!oasis_supervisor"
WARNINGS = "Log!oasis_warnings"


def _split(direction: str, first: Any, second: Any, percent: float) -> dict:
    return {"direction": direction, "first": first, "second": second, "splitPercentage": percent}


def _raw(topic: str) -> dict:
    return {
        "topicPath": topic,
        "diffEnabled": False,
        "diffMethod": "custom",
        "diffTopicPath": "",
        "showFullMessageForDiff": False,
        "expansion": "all",
    }


def layout() -> dict:
    """The layout as a dict (serialise with json.dumps)."""
    config_by_id = {
        MAP_3D: {
            "cameraState": {
                "distance": 25.0,
                "perspective": True,
                "phi": 50.0,
                "thetaOffset": 45.0,
                "target": [0, 0, 0],
                "targetOffset": [0, 0, 0],
                "targetOrientation": [0, 0, 0, 1],
                "fovy": 45.0,
                "near": 0.5,
                "far": 5000.0,
            },
            "followMode": "follow-position",
            "followTf": "body",
            "fixedFrame": "map",
            "scene": {"transforms": {"showLabel": True, "axisScale": 0.6}},
            "transforms": {"frame:body": {"visible": True}, "frame:body_odometry": {"visible": False}},
            "topics": {
                "/viz/landmarks": {"visible": True, "showOutlines": True},
                "/viz/trajectory": {"visible": True},
                "/viz/pose_corrected": {"visible": True, "type": "arrow"},
                "/viz/pose_odometry": {"visible": False, "type": "arrow"},
            },
            "layers": {
                "grid": {
                    "visible": True,
                    "layerId": "foxglove.Grid",
                    "frameId": "map",
                    "size": 100,
                    "divisions": 100,
                    "lineWidth": 1,
                    "color": "#248eff55",
                    "position": [0, 0, 0],
                    "rotation": [0, 0, 0],
                    "order": 1,
                }
            },
        },
        CAMERA: {
            "imageMode": {"imageTopic": "/camera/image", "annotations": {"/viz/masks": {"visible": True}}},
            "foxglovePanelTitle": "camera + discovered objects",
        },
        SONAR: {"imageMode": {"imageTopic": "/viz/sonar_fan"}, "foxglovePanelTitle": "sonar fan"},
        OUTPUT_STATE: {
            "paths": [{"value": "/autopilot/output.state", "timestampMethod": "receiveTime"}],
            "isSynced": True,
            "foxglovePanelTitle": "MAVLink output state",
        },
        LATENCY: {
            "paths": [
                {"value": f"/health/{c}.latency_ms", "enabled": True, "timestampMethod": "receiveTime", "label": c}
                for c in ("perception", "fusion", "ekf", "mapper")
            ],
            "showLegend": True,
            "isSynced": True,
            "foxglovePanelTitle": "component latency (ms)",
        },
        OUTPUT_RAW: {**_raw("/autopilot/output"), "foxglovePanelTitle": "MAVLink output"},
        SUPERVISOR_RAW: {**_raw("/health/supervisor"), "foxglovePanelTitle": "supervisor"},
        WARNINGS: {"searchTerms": [], "minLogLevel": 1, "topicToRender": "/viz/warnings"},
    }
    left = _split("column", MAP_3D, _split("row", _split("column", OUTPUT_STATE, LATENCY, 40), WARNINGS, 55), 68)
    right = _split("column", CAMERA, _split("column", SONAR, _split("row", OUTPUT_RAW, SUPERVISOR_RAW, 50), 55), 38)
    return {
        "configById": config_by_id,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": _split("row", left, right, 60),
    }


def layout_json() -> str:
    return json.dumps(layout(), indent=2) + "\n"


def topics(obj: Any = None) -> set[str]:
    """Every topic the layout refers to (for tests: each must be one the bridge serves)."""
    obj = layout() if obj is None else obj
    found: set[str] = set()
    if isinstance(obj, dict):
        for k, v in obj.items():
            if isinstance(k, str) and k.startswith("/"):
                found.add(k)
            found |= topics(v)
    elif isinstance(obj, list):
        for v in obj:
            found |= topics(v)
    elif isinstance(obj, str) and obj.startswith("/"):
        found.add(obj.split(".", 1)[0])
    return found


if __name__ == "__main__":  # pragma: no cover
    sys.stdout.write(layout_json())
