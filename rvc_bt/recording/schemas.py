"""Topics and JSON schemas of a trial recording (MCAP, JSON message encoding), Foxglove's where one exists.

Foxglove recognises a schema by its exact name (`foxglove.CompressedImage`, `foxglove.Log`,
`foxglove.PoseInFrame`); the rest are our own `rvc_bt.*` objects, which Foxglove plots field by field.
Topic names and schema names are part of the recording contract (docs/recording.md): add, never rename.
"""

from __future__ import annotations

import json
from typing import Any

RECORDING_VERSION = 1
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"

_TIME: dict[str, Any] = {
    "type": "object", "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0},
                   "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
}
_VECTOR3: dict[str, Any] = {
    "type": "object", "title": "foxglove.Vector3",
    "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}},
}
_QUATERNION: dict[str, Any] = {
    "type": "object", "title": "foxglove.Quaternion",
    "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"},
                   "w": {"type": "number"}},
}

FOXGLOVE_COMPRESSED_IMAGE: dict[str, Any] = {
    "title": "foxglove.CompressedImage", "description": "A compressed image", "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of image"},
        "frame_id": {"type": "string", "description": "Frame of reference for the image"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
        "format": {"type": "string", "description": "Image format (jpeg, png, webp)"},
    },
}
FOXGLOVE_LOG: dict[str, Any] = {
    "title": "foxglove.Log", "description": "A log message", "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of log message"},
        "level": {"title": "foxglove.LogLevel", "description": "Log level",
                  "oneOf": [{"title": "UNKNOWN", "const": 0}, {"title": "DEBUG", "const": 1},
                            {"title": "INFO", "const": 2}, {"title": "WARNING", "const": 3},
                            {"title": "ERROR", "const": 4}, {"title": "FATAL", "const": 5}]},
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
}
FOXGLOVE_POSE_IN_FRAME: dict[str, Any] = {
    "title": "foxglove.PoseInFrame", "description": "A timestamped pose for an object in a reference frame",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of pose"},
        "frame_id": {"type": "string", "description": "Frame of reference for pose position and orientation"},
        "pose": {"type": "object", "title": "foxglove.Pose", "description": "Pose in 3D space",
                 "properties": {"position": _VECTOR3, "orientation": _QUATERNION}},
    },
}


def _object(name: str, description: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {"title": name, "description": description, "type": "object", "properties": properties}


_NUM = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}
_NUMS = {"type": "array", "items": {"type": "number"}}
_NULLABLE_NUM = {"type": ["number", "null"]}

RVC_FRAME_HEADER = _object("rvc_bt.FrameHeader", "Header of the camera frame published at the same time",
                           {"seq": _INT, "stamp_s": _NUM, "width": _INT, "height": _INT,
                            "px_per_mm": _NUM, "encoding": _STR})
RVC_ROBOT_STATE = _object("rvc_bt.RobotState", "Measured joint positions (m, rad) and velocities, one per tick",
                          {"tick": _INT, "seq": _INT, "stamp_s": _NUM, "q": _NUMS, "dq": _NUMS, "mode": _STR,
                           "tip_m": {"type": ["array", "null"], "items": {"type": "number"}}})
RVC_ROBOT_COMMAND = _object("rvc_bt.RobotCommand", "The joint-velocity command the executive sent this tick",
                            {"tick": _INT, "seq": _INT, "stamp_s": _NUM, "deadline_s": _NUM, "dq": _NUMS})
RVC_SCORES = _object("rvc_bt.DetectorScores", "Perception readings after a tick (tip, NCC, p(puncture))",
                     {"tick": _INT, "stamp_s": _NUM,
                      "tip_px": {"type": ["array", "null"], "items": {"type": "number"}},
                      "tip_confidence": _NULLABLE_NUM, "ncc_score": _NULLABLE_NUM, "ncc_drop": _NULLABLE_NUM,
                      "p_puncture": _NULLABLE_NUM})
RVC_ENTRIES = _object("rvc_bt.Entries", "The tree's shared entries after a tick (goal, contact point, ...)",
                      {"tick": _INT, "stamp_s": _NUM, "entries": {"type": "object"}})
RVC_SNAPSHOT = _object("rvc_bt.TreeSnapshot", "Tree snapshot as published on rvc/bt/snapshot (docs/executive.md)",
                       {"tick": _INT, "stamp_s": _NUM, "nodes": {"type": "array"}, "changed": {"type": "boolean"}})
RVC_EVENT = _object("rvc_bt.Event", "Something that happened: true contact/puncture (sim), detections, e-stops "
                    "(source: who sent it), trial end",
                    {"stamp_s": _NUM, "type": _STR, "source": _STR, "detail": {"type": "object"}})
RVC_TRUTH = _object("rvc_bt.SimTruth", "The simulator's ground truth of one control step (sim/truth.py)",
                    {"step": _INT, "stamp_s": _NUM, "tip_m": _NUMS, "nominal_tip_m": _NUMS, "tip_px": _NUMS,
                     "needle_state": _STR, "force_n": _NUM, "rcm_error_m": _NUM, "events": {"type": "array"},
                     "metrics": {"type": "object"}})
RVC_META = _object("rvc_bt.TrialMeta", "What was run: tree, seed, trial id, camera, recording version",
                   {"version": _INT, "trial_id": _STR, "tree": _STR,
                    "seed": {"type": ["integer", "null"], "description": "null: unknown (no simulator said)"},
                    "seed_source": {"type": "string", "enum": ["simulator", "--seed", "unknown"]},
                    "px_per_mm": _NUM,
                    "overrides": {"type": "array", "items": _STR, "description": "the run's --set NODE.PARAM=V"},
                    "params": {"type": "object", "description": "every skill's and condition's parameters as "
                                                                "run (after --set): node name → {param: value}"}})

# topic → schema: the recording's channels.
TOPICS: dict[str, dict[str, Any]] = {
    "/rvc/meta": RVC_META,
    "/rvc/camera/frame": FOXGLOVE_COMPRESSED_IMAGE,
    "/rvc/camera/frame_header": RVC_FRAME_HEADER,
    "/rvc/robot/state": RVC_ROBOT_STATE,
    "/rvc/robot/command": RVC_ROBOT_COMMAND,
    "/rvc/robot/tip_pose": FOXGLOVE_POSE_IN_FRAME,
    "/rvc/perception/scores": RVC_SCORES,
    "/rvc/bt/entries": RVC_ENTRIES,
    "/rvc/bt/snapshot": RVC_SNAPSHOT,
    "/rvc/events": RVC_EVENT,
    "/rvc/log": FOXGLOVE_LOG,
    "/rvc/sim/truth": RVC_TRUTH,
    "/rvc/sim/tip_pose": FOXGLOVE_POSE_IN_FRAME,
}


def schema_bytes(schema: dict[str, Any]) -> bytes:
    """The schema as MCAP stores it (UTF-8 JSON)."""
    return json.dumps(schema, separators=(",", ":")).encode("utf-8")


def foxglove_time(stamp_s: float) -> dict[str, int]:
    """Seconds → Foxglove's {sec, nsec} (clamped at 0: Foxglove times are unsigned)."""
    ns = max(0, round(stamp_s * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def pose_in_frame(stamp_s: float, position_m: list[float], frame_id: str = "world") -> dict[str, Any]:
    """A foxglove.PoseInFrame message at `position_m` (identity orientation)."""
    x, y, z = (float(v) for v in position_m[:3])
    return {"timestamp": foxglove_time(stamp_s), "frame_id": frame_id,
            "pose": {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}
