"""The recording format (docs/contract.md section 2): schemas, writer, streaming reader, validation."""

from fg_rfid.errors import RecordingError
from fg_rfid.recording.reader import Recording, RecordingSummary, open_recording, summarize
from fg_rfid.recording.schemas import (
    COMMAND,
    DEVICE_POSE,
    READS,
    TRUTH_TAG_POSITION,
    TRUTH_USER_POSE,
    YAW,
)
from fg_rfid.recording.setup import Setup
from fg_rfid.recording.types import Commands, DevicePoses, TagPositions, TagReads, UserPoses, YawSamples
from fg_rfid.recording.writer import RecordingWriter, write_recording

__all__ = [
    "COMMAND",
    "DEVICE_POSE",
    "READS",
    "TRUTH_TAG_POSITION",
    "TRUTH_USER_POSE",
    "YAW",
    "Commands",
    "DevicePoses",
    "Recording",
    "RecordingError",
    "RecordingSummary",
    "RecordingWriter",
    "Setup",
    "TagPositions",
    "TagReads",
    "UserPoses",
    "YawSamples",
    "open_recording",
    "summarize",
    "write_recording",
]
