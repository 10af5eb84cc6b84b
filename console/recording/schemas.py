"""The channels of a session recording and their JSON schemas (foxglove's where one fits).

Foxglove Studio opens the file and shows the camera (foxglove.CompressedImage,
in protobuf: console.recording.encoding; with foxglove.CameraCalibration), the attachment's pose
(foxglove.PoseInFrame) and the robot's frames (foxglove.FrameTransforms);
the raw serial bytes and the decoded joint states use this console's own
schemas, since foxglove has none for them.
"""

from __future__ import annotations

import json

SERIAL = "/serial/raw"
IMAGE = "/camera/image"
CALIBRATION = "/camera/calibration"
JOINTS = "/robot/joint_states"
TRANSFORMS = "/tf"
ATTACHMENT_POSE = "/attachment/pose"

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VECTOR = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUATERNION = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}

# the topics in JSON, each with its schema's name and JSON schema; IMAGE is protobuf
# (console.recording.encoding)
SCHEMAS: dict[str, tuple[str, dict]] = {
    SERIAL: (
        "console.SerialBytes",
        {
            "type": "object",
            "title": "console.SerialBytes",
            "description": "Bytes as the serial port delivered them (docs/wire_format.md), base64",
            "properties": {"data": {"type": "string", "contentEncoding": "base64"}},
        },
    ),
    CALIBRATION: (
        "foxglove.CameraCalibration",
        {
            "type": "object",
            "title": "foxglove.CameraCalibration",
            "properties": {
                "timestamp": _TIME,
                "frame_id": {"type": "string"},
                "width": {"type": "integer"},
                "height": {"type": "integer"},
                "distortion_model": {"type": "string"},
                "D": {"type": "array", "items": {"type": "number"}},
                "K": {"type": "array", "items": {"type": "number"}},
                "R": {"type": "array", "items": {"type": "number"}},
                "P": {"type": "array", "items": {"type": "number"}},
            },
        },
    ),
    JOINTS: (
        "console.JointState",
        {
            "type": "object",
            "title": "console.JointState",
            "description": "Joint angles decoded from one sensor frame (NaN as null where invalid)",
            "properties": {
                "timestamp": _TIME,
                "sequence": {"type": "integer"},
                "name": {"type": "array", "items": {"type": "string"}},
                "position_rad": {"type": "array", "items": {"type": ["number", "null"]}},
                "valid": {"type": "array", "items": {"type": "boolean"}},
                "cylinder_length_m": {"type": "array", "items": {"type": "number"}},
                "contact_closed": {"type": ["boolean", "null"]},
                "lock_engaged": {"type": ["boolean", "null"]},
                "problems": {"type": "array", "items": {"type": "string"}},
            },
        },
    ),
    TRANSFORMS: (
        "foxglove.FrameTransforms",
        {
            "type": "object",
            "title": "foxglove.FrameTransforms",
            "properties": {
                "transforms": {
                    "type": "array",
                    "items": {
                        "type": "object",
                        "properties": {
                            "timestamp": _TIME,
                            "parent_frame_id": {"type": "string"},
                            "child_frame_id": {"type": "string"},
                            "translation": _VECTOR,
                            "rotation": _QUATERNION,
                        },
                    },
                }
            },
        },
    ),
    ATTACHMENT_POSE: (
        "foxglove.PoseInFrame",
        {
            "type": "object",
            "title": "foxglove.PoseInFrame",
            "properties": {
                "timestamp": _TIME,
                "frame_id": {"type": "string"},
                "pose": {
                    "type": "object",
                    "properties": {"position": _VECTOR, "orientation": _QUATERNION},
                },
            },
        },
    ),
}


def schema_bytes(topic: str) -> bytes:
    return json.dumps(SCHEMAS[topic][1]).encode()


def stamp(time_ns: int) -> dict:
    return {"sec": time_ns // 1_000_000_000, "nsec": time_ns % 1_000_000_000}
