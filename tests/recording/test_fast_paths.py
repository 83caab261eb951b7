"""The reader's fast paths give what the slow ones give: the record parser against the mcap
library's, the fast message test against the checker, the kept reads against a fresh pass."""

import io
import itertools
import json
import math

import numpy as np
import pytest
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from fg_rfid.errors import RecordingError
from fg_rfid.recording import COMMAND, DEVICE_POSE, READS, YAW, open_recording
from fg_rfid.recording.mcap_records import iter_records
from tests.recording.recordings import handheld, sample_reads


def _write(path, compression, chunk_size=1024, index_types=IndexType.ALL):
    with open(path, "wb") as f:
        w = Writer(f, compression=compression, chunk_size=chunk_size, index_types=index_types)
        w.start(profile="", library="test")
        sid = w.register_schema("fg_rfid.TagRead", "jsonschema", b"{}")
        ch = w.register_channel(READS, "json", sid)
        for i, m in enumerate(sample_reads(300)):
            w.add_message(ch, log_time=m["t_ns"], data=json.dumps(m).encode(), publish_time=i, sequence=i)
        w.add_metadata("fg_rfid.setup", {"format_version": "1", "mode": "fixed"})
        w.finish()


def _library_records(path):
    with open(path, "rb") as f:
        return [r for r in StreamReader(f).records if isinstance(r, (Schema, Channel, Message, Metadata))]


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE])
@pytest.mark.parametrize("chunk_size", [256, 1 << 20])
def test_records_are_the_libraries(tmp_path, compression, chunk_size):
    path = tmp_path / "r.mcap"
    _write(path, compression, chunk_size)
    with open(path, "rb") as f:
        ours = [r for r in iter_records(f, 1 << 30) if isinstance(r, (Schema, Channel, Message, Metadata))]
    assert ours == _library_records(path)
    assert sum(isinstance(r, Message) for r in ours) == 300


def test_unchunked_messages(tmp_path):
    """A writer that puts messages outside chunks (chunk size 0 disables chunking in some writers):
    the top-level message records are read too."""
    path = tmp_path / "flat.mcap"
    buffer = io.BytesIO()
    w = Writer(buffer, use_chunking=False, index_types=IndexType.NONE)
    w.start()
    sid = w.register_schema("fg_rfid.TagRead", "jsonschema", b"{}")
    ch = w.register_channel(READS, "json", sid)
    for i, m in enumerate(sample_reads(20)):
        w.add_message(ch, log_time=m["t_ns"], data=json.dumps(m).encode(), publish_time=i)
    w.add_metadata("fg_rfid.setup", {"format_version": "1", "mode": "fixed"})
    w.finish()
    path.write_bytes(buffer.getvalue())
    assert len(open_recording(path).reads()) == 20


def test_a_corrupt_chunk_is_a_recording_error(tmp_path):
    path = tmp_path / "c.mcap"
    _write(path, CompressionType.NONE, 1 << 20)
    data = bytearray(path.read_bytes())
    at = data.index(b'"epc"') - 40  # inside the chunk's first message record header region
    data[at:at + 8] = b"\xff" * 8
    path.write_bytes(bytes(data))
    with pytest.raises(RecordingError):
        open_recording(path).reads()


# -- the fast message test never accepts what the checker rejects -------------------------------

_GOOD = {
    READS: sample_reads(1)[0] | {"rssi_dbm": -50.0, "doppler_hz": 0.5},
    YAW: {"t_ns": 5, "yaw_rad": 0.3},
    COMMAND: {"t_ns": 5, "command": "SCAN", "event": "start"},
    DEVICE_POSE: {"t_ns": 5, "x": 1.0, "y": 2.0, "z": 0.5, "yaw_rad": 0.1},
}
_BAD_VALUES = [None, True, False, 1, -1, 0, 1.5, math.nan, math.inf, -math.inf, "", "ab", "not-hex!", "SCAN",
               "start", [1], {"a": 1}, 4095.0, 866.9, 2.4e9, 1e300]


@pytest.mark.parametrize("topic", list(_GOOD))
def test_the_fast_test_agrees_with_the_checker(tmp_path, topic):
    rec = open_recording(handheld(tmp_path))
    good = _GOOD[topic]
    assert rec._is_valid(topic, good)
    rec._check_message(topic, 0, good)
    candidates = [{k: v for k, v in good.items() if k != key} for key in good]  # each field missing
    candidates += [good | {key: value} for key, value in itertools.product(good, _BAD_VALUES)]
    candidates += [[good], "text", 3]
    accepted = 0
    for m in candidates:
        if rec._is_valid(topic, m):
            accepted += 1
            rec._check_message(topic, 0, m)  # must not raise
        else:
            with pytest.raises(RecordingError):
                rec._check_message(topic, 0, m)
    assert 0 < accepted < len(candidates)


def test_kept_reads_are_a_fresh_pass(tmp_path):
    reads = sample_reads(40) + sample_reads(30, epc="BEEF", t0=500_000_000)
    rec = open_recording(handheld(tmp_path, reads=reads))
    assert rec.epc_counts() == {"e200aa": 40, "BEEF": 30}
    streamed = np.concatenate([c.t_ns for c in rec.read_chunks("beef")])
    np.testing.assert_array_equal(rec.reads("beef").t_ns, streamed)
    np.testing.assert_array_equal(rec.reads("BEEF").phase_rad, open_recording(rec.path).reads("BEEF").phase_rad)
    assert len(rec.reads()) == 70
    with pytest.raises(RecordingError, match="never read"):
        rec.reads("abcdef")
