"""Writer of fg_rfid recordings (MCAP with JSON messages and jsonschema schemas)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from mcap.writer import Writer

from fg_rfid.errors import RecordingError
from fg_rfid.recording.schemas import SETUP_METADATA_NAME, TOPICS, schema_bytes
from fg_rfid.recording.setup import Setup


class RecordingWriter:
    """Writes one recording; use as a context manager.

    Messages are written as given; ``log_time`` and ``publish_time`` are the message's
    ``t_ns``. Write each topic in time order (the reader rejects out-of-order timestamps).

    Example::

        with RecordingWriter("walk.mcap", Setup(mode="handheld")) as out:
            out.write("/imu/yaw", {"t_ns": 0, "yaw_rad": 0.1})
    """

    def __init__(self, path: str | os.PathLike[str], setup: Setup):
        self.path = Path(path)
        self.setup = setup
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RecordingError(f"cannot write {self.path}: {exc.strerror}") from None
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="fg_rfid")
        self._channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def _channel(self, topic: str) -> int:
        if topic not in self._channels:
            if topic not in TOPICS:
                raise RecordingError(f"topic {topic!r} is not part of the recording format")
            schema_id = self._writer.register_schema(TOPICS[topic][0], "jsonschema", schema_bytes(topic))
            self._channels[topic] = self._writer.register_channel(topic, "json", schema_id)
            self.counts[topic] = 0
        return self._channels[topic]

    def declare(self, *topics: str) -> None:
        """Registers topics even if no message follows (so readers see them, empty)."""
        for topic in topics:
            self._channel(topic)

    def write(self, topic: str, message: dict[str, Any]) -> None:
        """Writes one message; its ``t_ns`` becomes the MCAP log time."""
        t = int(message["t_ns"])
        self._writer.add_message(
            self._channel(topic), log_time=t, data=json.dumps(message).encode(), publish_time=t
        )
        self.counts[topic] += 1

    def write_many(self, topic: str, messages: list[dict[str, Any]]) -> None:
        for m in messages:
            self.write(topic, m)

    def close(self) -> None:
        """Writes the setup record and the summary and closes the file."""
        if self._file.closed:
            return
        self._writer.add_metadata(SETUP_METADATA_NAME, self.setup.to_metadata())
        self._writer.finish()
        self._file.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            # A failed write leaves no half-file that could pass for a recording.
            self._file.close()
            self.path.unlink(missing_ok=True)


def write_recording(
    path: str | os.PathLike[str], setup: Setup, topics: dict[str, list[dict[str, Any]]]
) -> dict[str, int]:
    """Writes a whole recording at once, merging the topics in time order.

    Returns:
        Messages written per topic.
    """
    merged = sorted(
        ((int(m["t_ns"]), k, topic, m) for k, (topic, msgs) in enumerate(topics.items()) for m in msgs),
        key=lambda item: (item[0], item[1]),
    )
    with RecordingWriter(path, setup) as out:
        out.declare(*topics)
        for _, _, topic, m in merged:
            out.write(topic, m)
        return dict(out.counts)
