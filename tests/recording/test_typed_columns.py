"""The typed arrays' chunk-at-a-time decoding agrees with the message-by-message checker: the
same error (topic, message index, what is wrong) for every bad message, the same arrays for
every good recording, whatever the writer (other writers' spacing, text that is not ASCII,
payloads that are not JSON alone but would be JSON joined)."""

import itertools
import json
import math

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from fg_rfid.errors import RecordingError
from fg_rfid.recording import COMMAND, DEVICE_POSE, READS, TRUTH_TAG_POSITION, TRUTH_USER_POSE, YAW, open_recording
from fg_rfid.recording.reader import _TYPES
from tests.recording.recordings import sample_reads

_GOOD = {
    READS: sample_reads(1)[0] | {"rssi_dbm": -50.0, "doppler_hz": 0.5},
    YAW: {"t_ns": 5, "yaw_rad": 0.3},
    COMMAND: {"t_ns": 5, "command": "SCAN", "event": "start"},
    DEVICE_POSE: {"t_ns": 5, "x": 1.0, "y": 2.0, "z": 0.5, "yaw_rad": 0.1},
    TRUTH_USER_POSE: {"t_ns": 5, "x": 1.0, "y": 2.0, "yaw_rad": 0.1},
    TRUTH_TAG_POSITION: {"t_ns": 5, "epc": "e200aa", "x": 1.0, "y": 2.0, "z": 0.5},
}
_VALUES = [None, True, 1, -1, 0, 1.5, 2 ** 70, "", "ab", "not-hex!", "SCAN", "end", [1], {"a": 1}, 4095.0, 866.9,
           2.4e9, 1e300]


def _write(path, topic, payloads, chunk_size=1 << 20):
    """One recording: ``payloads`` (bytes) on ``topic`` and, interleaved, good yaw messages."""
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=chunk_size)
        w.start()
        sid = w.register_schema("any", "jsonschema", b"{}")
        channel = w.register_channel(topic, "json", sid)
        yaw = w.register_channel(YAW, "json", sid) if topic != YAW else channel
        for i, data in enumerate(payloads):
            w.add_message(channel, log_time=i, data=data, publish_time=i)
            if topic != YAW:
                w.add_message(yaw, log_time=i, data=json.dumps({"t_ns": i, "yaw_rad": 0.0}).encode(), publish_time=i)
        w.add_metadata("fg_rfid.setup", {"format_version": "1", "mode": "handheld"})
        w.finish()
    return path


def _checked(path, topics):
    """What the message-by-message checker says: the error, or the messages per topic."""
    try:
        found = {topic: [] for topic in topics}
        for topic, m in open_recording(path).messages(topics):
            found[topic].append(m)
        return found
    except RecordingError as exc:
        return str(exc)


def _typed(path, topics):
    try:
        return open_recording(path)._topics(topics)
    except RecordingError as exc:
        return str(exc)


def _agree(path, topics):
    expected, got = _checked(path, topics), _typed(path, topics)
    if isinstance(expected, str):
        assert got == expected
        return False
    assert not isinstance(got, str), got
    for topic in topics:
        want = _TYPES[topic].from_messages(expected[topic])
        for name, column in vars(want).items():
            np.testing.assert_array_equal(getattr(got[topic], name), column, err_msg=f"{topic} {name}")
    return True


def _series(topic, n=12):
    good = _GOOD[topic]
    return [good | {"t_ns": good["t_ns"] + i} for i in range(n)]


@pytest.mark.parametrize("topic", list(_GOOD))
def test_every_field_value_and_absence(tmp_path, topic):
    good = _GOOD[topic]
    candidates = [{k: v for k, v in good.items() if k != key} for key in good]
    candidates += [good | {key: value} for key, value in itertools.product(good, _VALUES)]
    accepted = 0
    for n, bad in enumerate(candidates):
        messages = _series(topic)
        messages[7] = bad | ({"t_ns": messages[7]["t_ns"]} if "t_ns" in bad and type(bad["t_ns"]) is int else {})
        path = _write(tmp_path / f"{n}.mcap", topic, [json.dumps(m).encode() for m in messages])
        accepted += _agree(path, (topic, YAW) if topic != YAW else (YAW,))
    assert 0 < accepted < len(candidates)


@pytest.mark.parametrize("text", [b"NaN", b"Infinity", b"-Infinity", b"1e400"])
def test_numbers_json_does_not_have(tmp_path, text):
    messages = [json.dumps(m).encode() for m in _series(READS)]
    messages[3] = messages[3].replace(b'"phase_rad": ', b'"phase_rad": ' + text + b", \"x\": ")
    assert not _agree(_write(tmp_path / "n.mcap", READS, messages), (READS,))


def test_other_writers_text(tmp_path):
    """Spacing, key order, unicode in extra fields, UTF-16: valid, read as the checker reads them."""
    base = _series(READS, 6)
    payloads = [
        b"  " + json.dumps(base[0]).encode() + b"\n",
        json.dumps(dict(reversed(list(base[1].items())))).encode(),
        json.dumps(base[2] | {"site": "Mus\u00e9e"}, ensure_ascii=False).encode(),
        json.dumps(base[3]).encode("utf-16"),
        json.dumps(base[4], indent=2).encode(),
        json.dumps(base[5] | {"t_ns": base[5]["t_ns"], "epc": "E200AA"}).encode(),
    ]
    assert _agree(_write(tmp_path / "w.mcap", READS, payloads), (READS,))


def test_payloads_that_are_json_only_joined(tmp_path):
    """Each message must be JSON alone: three that are not, but would be one array's items."""
    good = json.dumps(_GOOD[YAW])
    payloads = [good[:-1].encode() + b', "s": "', b'", "q": 1}', good.encode()]
    assert not _agree(_write(tmp_path / "j.mcap", YAW, payloads), (YAW,))


def test_time_order_within_and_across_chunks(tmp_path):
    for chunk_size in (1 << 20, 300):
        messages = _series(YAW, 40)
        messages[25]["t_ns"], messages[26]["t_ns"] = messages[26]["t_ns"], messages[25]["t_ns"]
        path = _write(tmp_path / f"o{chunk_size}.mcap", YAW, [json.dumps(m).encode() for m in messages], chunk_size)
        assert not _agree(path, (YAW,))
        with pytest.raises(RecordingError, match="message 26"):
            open_recording(path).yaw()


def test_the_first_error_in_file_order_across_topics(tmp_path):
    """A bad read after a bad yaw message: the yaw's error, as the checker reads them in order."""
    reads = [json.dumps(m).encode() for m in _series(READS)]
    reads[5] = json.dumps(_GOOD[READS] | {"antenna": 0}).encode()
    path = tmp_path / "two.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("any", "jsonschema", b"{}")
        r, y = w.register_channel(READS, "json", sid), w.register_channel(YAW, "json", sid)
        for i, data in enumerate(reads):
            yaw = {"t_ns": i, "yaw_rad": math.nan if i == 4 else 0.0}
            w.add_message(y, log_time=i, data=json.dumps(yaw).encode(), publish_time=i)
            w.add_message(r, log_time=i, data=data, publish_time=i)
        w.add_metadata("fg_rfid.setup", {"format_version": "1", "mode": "handheld"})
        w.finish()
    assert not _agree(path, (READS, YAW))
    with pytest.raises(RecordingError, match="message 4 on /imu/yaw"):
        open_recording(path).reads()


def test_read_chunks_from_the_kept_reads_are_the_streamed_ones(tmp_path):
    path = _write(tmp_path / "k.mcap", READS, [json.dumps(m).encode() for m in sample_reads(700)], chunk_size=2000)
    streamed = list(open_recording(path).read_chunks(chunk_size=64))
    rec = open_recording(path)
    rec.reads()
    kept = list(rec.read_chunks(chunk_size=64))
    assert [len(c) for c in streamed] == [len(c) for c in kept] == [64] * 10 + [60]
    for a, b in zip(streamed, kept):
        np.testing.assert_array_equal(a.t_ns, b.t_ns)
        np.testing.assert_array_equal(a.phase_rad, b.phase_rad)
