"""The recording format (docs/contract.md section 2): schemas, writer, streaming reader, validation."""

from fg_rfid._lazy import lazy_exports
from fg_rfid.errors import RecordingError as RecordingError

#: Where each public name lives; a submodule is imported when one of its names is first used
#: (``fg_rfid._lazy``: a command loads only what it needs).
_EXPORTS = {
    "reader": ("Recording", "RecordingSummary", "open_recording", "summarize"),
    "schemas": ("COMMAND", "DEVICE_POSE", "READS", "TRUTH_TAG_POSITION", "TRUTH_USER_POSE", "YAW"),
    "setup": ("Setup",),
    "types": ("Commands", "DevicePoses", "TagPositions", "TagReads", "UserPoses", "YawSamples"),
    "writer": ("RecordingWriter", "write_recording"),
}

__all__ = sorted([name for names in _EXPORTS.values() for name in names] + ["RecordingError"])
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
