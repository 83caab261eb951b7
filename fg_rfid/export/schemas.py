"""JSON schemas of Foxglove's well-known message types, derived from the ``foxglove-sdk`` package.

The SDK ships each well-known type (``foxglove.PoseInFrame``, ``foxglove.SceneUpdate``, ...)
as a protobuf ``FileDescriptorSet``; this module turns that definition into the JSON schema of
the type's JSON encoding, as Foxglove publishes it: field names as in the ``.proto`` files,
``time`` and ``duration`` as ``{"sec", "nsec"}`` objects, enums as their integer values, bytes
as base64 text. Every field is required and no other field is allowed, so a message that
validates is complete, and a field the SDK renames fails validation instead of vanishing.
"""

from __future__ import annotations

import json
from functools import cache
from typing import Any

from fg_rfid.errors import ExportError

_DOUBLE, _FLOAT, _INT64, _UINT64, _INT32, _FIXED64, _FIXED32, _BOOL, _STRING = 1, 2, 3, 4, 5, 6, 7, 8, 9
_MESSAGE, _BYTES, _UINT32, _ENUM = 11, 12, 13, 14
_REPEATED = 3
_UNSIGNED = (_UINT64, _FIXED64, _FIXED32, _UINT32)
_INTEGER = (_INT64, _INT32, *_UNSIGNED)

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
    "required": ["sec", "nsec"],
    "additionalProperties": False,
}
_DURATION = {
    "type": "object",
    "title": "duration",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
    "required": ["sec", "nsec"],
    "additionalProperties": False,
}
_WELL_KNOWN = {".google.protobuf.Timestamp": _TIME, ".google.protobuf.Duration": _DURATION}


def _descriptors(name: str) -> tuple[dict[str, Any], dict[str, list[int]]]:
    """The message and enum descriptors of the SDK's definition of ``foxglove.<name>``, by full name."""
    import foxglove.messages
    from google.protobuf import descriptor_pb2

    short = name.removeprefix("foxglove.")
    message_type = getattr(foxglove.messages, short, None)
    if message_type is None or not hasattr(message_type, "get_schema"):
        raise ExportError(f"{name} is not a Foxglove well-known message type of foxglove-sdk")
    files = descriptor_pb2.FileDescriptorSet.FromString(bytes(message_type.get_schema().data))
    messages: dict[str, Any] = {}
    enums: dict[str, list[int]] = {}

    def collect(prefix: str, message_types: Any, enum_types: Any) -> None:
        for enum in enum_types:
            enums[f"{prefix}.{enum.name}"] = [v.number for v in enum.value]
        for message in message_types:
            full = f"{prefix}.{message.name}"
            messages[full] = message
            collect(full, message.nested_type, message.enum_type)

    for file in files.file:
        collect(f".{file.package}", file.message_type, file.enum_type)
    return messages, enums


def _field_schema(field: Any, messages: dict[str, Any], enums: dict[str, list[int]]) -> dict[str, Any]:
    if field.type == _MESSAGE:
        value = _WELL_KNOWN.get(field.type_name) or _object_schema(messages[field.type_name], messages, enums)
    elif field.type == _ENUM:
        value = {"type": "integer", "enum": enums[field.type_name]}
    elif field.type in (_DOUBLE, _FLOAT):
        value = {"type": "number"}
    elif field.type in _INTEGER:
        value = {"type": "integer", "minimum": 0} if field.type in _UNSIGNED else {"type": "integer"}
    elif field.type == _BOOL:
        value = {"type": "boolean"}
    elif field.type == _BYTES:
        value = {"type": "string", "contentEncoding": "base64"}
    elif field.type == _STRING:
        value = {"type": "string"}
    else:
        raise ExportError(f"protobuf field type {field.type} of {field.name} has no JSON mapping here")
    return {"type": "array", "items": value} if field.label == _REPEATED else value


def _object_schema(message: Any, messages: dict[str, Any], enums: dict[str, list[int]]) -> dict[str, Any]:
    properties = {f.name: _field_schema(f, messages, enums) for f in message.field}
    return {"type": "object", "properties": properties, "required": list(properties), "additionalProperties": False}


@cache
def _schema_text(name: str) -> str:
    messages, enums = _descriptors(name)
    schema = _object_schema(messages[f".{name}"], messages, enums)
    return json.dumps({"title": name, **schema}, separators=(",", ":"))


def foxglove_json_schema(name: str) -> dict[str, Any]:
    """The JSON schema of the Foxglove well-known type ``name`` (e.g. ``"foxglove.PoseInFrame"``).

    Raises:
        ExportError: ``name`` is not a well-known type of the installed ``foxglove-sdk``.
    """
    return json.loads(_schema_text(name))


def foxglove_schema_bytes(name: str) -> bytes:
    """:func:`foxglove_json_schema` as the compact bytes an MCAP schema record holds."""
    return _schema_text(name).encode()
