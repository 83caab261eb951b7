"""Topics, schemas and the setup record of the recording format (docs/contract.md section 2).

Each topic has one ``jsonschema`` schema with ``json`` messages. Extra fields in messages are
allowed (``additionalProperties`` is not restricted) and ignored by the reader.
"""

from __future__ import annotations

import json

FORMAT_VERSION = "1"
SETUP_METADATA_NAME = "fg_rfid.setup"
MODES = ("handheld", "fixed", "known_trajectory")

READS = "/rfid/reads"
YAW = "/imu/yaw"
COMMAND = "/handheld/command"
DEVICE_POSE = "/device/pose"
TRUTH_USER_POSE = "/truth/user_pose"
TRUTH_TAG_POSITION = "/truth/tag_position"

COMMANDS = ("SCAN", "TURN", "MOVE")
EVENTS = ("start", "end")

_INT = {"type": "integer"}
_NUM = {"type": "number"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_STR = {"type": "string"}

#: topic -> (schema name, properties, required fields)
TOPICS: dict[str, tuple[str, dict[str, dict], tuple[str, ...]]] = {
    READS: (
        "fg_rfid.TagRead",
        {
            "t_ns": _INT,
            "epc": {"type": "string", "pattern": "^[0-9A-Fa-f]+$"},
            "antenna": {"type": "integer", "minimum": 1},
            "phase_rad": _NUM,
            "frequency_hz": _NUM,
            "rssi_dbm": _NUM_OR_NULL,
            "doppler_hz": _NUM_OR_NULL,
        },
        ("t_ns", "epc", "antenna", "phase_rad", "frequency_hz"),
    ),
    YAW: ("fg_rfid.Yaw", {"t_ns": _INT, "yaw_rad": _NUM}, ("t_ns", "yaw_rad")),
    COMMAND: (
        "fg_rfid.Command",
        {"t_ns": _INT, "command": {"enum": list(COMMANDS)}, "event": {"enum": list(EVENTS)}},
        ("t_ns", "command", "event"),
    ),
    DEVICE_POSE: (
        "fg_rfid.DevicePose",
        {"t_ns": _INT, "x": _NUM, "y": _NUM, "z": _NUM, "yaw_rad": _NUM},
        ("t_ns", "x", "y", "z"),
    ),
    TRUTH_USER_POSE: (
        "fg_rfid.UserPose",
        {"t_ns": _INT, "x": _NUM, "y": _NUM, "yaw_rad": _NUM},
        ("t_ns", "x", "y", "yaw_rad"),
    ),
    TRUTH_TAG_POSITION: (
        "fg_rfid.TagPosition",
        {"t_ns": _INT, "epc": _STR, "x": _NUM, "y": _NUM, "z": _NUM},
        ("t_ns", "epc", "x", "y", "z"),
    ),
}

#: Topics each mode's estimators need (beyond these, a recording may hold any topic).
REQUIRED_TOPICS: dict[str, tuple[str, ...]] = {
    "handheld": (READS, YAW, COMMAND),
    "fixed": (READS,),
    "known_trajectory": (READS, DEVICE_POSE),
}


def schema_bytes(topic: str) -> bytes:
    """The jsonschema document of ``topic``'s schema, as written into recordings."""
    name, properties, required = TOPICS[topic]
    schema = {"title": name, "type": "object", "properties": properties, "required": list(required)}
    return json.dumps(schema, separators=(",", ":")).encode()
