"""Recordings with topics outside the format (a camera, protobuf, CDR): skipped without decoding."""

import json
import os

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from fg_rfid.handheld.locate import locate
from fg_rfid.recording import open_recording, summarize
from tests.cli_helpers import run_cli

HANDHELD = "data/handheld-exp2a-seed1.mcap"
#: Bytes that no JSON, UTF-8 or protobuf decoder accepts: decoding any of them would fail.
JUNK = b"\xff\xfe\x00\x80 not json \x00" * 8
FOREIGN = {
    "/camera/image/compressed": ("foxglove.CompressedImage", "protobuf", "protobuf"),
    "/robot/odom": ("nav_msgs/msg/Odometry", "ros2msg", "cdr"),
    "/vendor/blob": (None, None, "x-vendor"),
}


def _with_foreign_topics(source, out):
    """``source`` with three foreign channels of junk interleaved with its messages."""
    with open(source, "rb") as f:
        reader = make_reader(f)
        messages = [(channel, schema, message) for schema, channel, message in reader.iter_messages()]
        metadata = list(reader.iter_metadata())
    with open(out, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="robot-logger")
        ids = {}
        for topic, (schema_name, schema_encoding, encoding) in FOREIGN.items():
            sid = 0 if schema_name is None else w.register_schema(schema_name, schema_encoding, b"\x0a\x03abc")
            ids[topic] = w.register_channel(topic, encoding, sid)
        copied = {}
        for k, (channel, schema, message) in enumerate(messages):
            if channel.topic not in copied:
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                copied[channel.topic] = w.register_channel(channel.topic, channel.message_encoding, sid)
            if k % 7 == 0:
                for channel_id in ids.values():
                    w.add_message(channel_id, log_time=message.log_time, data=JUNK, publish_time=message.log_time)
            w.add_message(copied[channel.topic], log_time=message.log_time, data=message.data, publish_time=message.publish_time)
        for record in metadata:
            w.add_metadata(record.name, record.metadata)
        w.finish()


@pytest.fixture(scope="module")
def with_camera(tmp_path_factory):
    out = tmp_path_factory.mktemp("foreign") / "walk-with-camera.mcap"
    _with_foreign_topics(HANDHELD, out)
    return out


def test_estimates_are_identical_with_and_without_a_camera_topic(with_camera):
    plain = locate(HANDHELD, method="scan")
    other = locate(with_camera, method="scan")
    assert [e.to_json() for e in other.estimates] == [e.to_json() for e in plain.estimates]
    assert other.target.to_json() == plain.target.to_json()
    fg_plain, fg_other = locate(HANDHELD), locate(with_camera)
    assert [e.to_json() for e in fg_other.estimates] == [e.to_json() for e in fg_plain.estimates]


def test_every_reader_path_skips_the_foreign_topics(with_camera):
    rec, plain = open_recording(with_camera), open_recording(HANDHELD)
    assert rec.reads().t_ns.tolist() == plain.reads().t_ns.tolist()
    assert len(rec.yaw()) == len(plain.yaw()) and len(rec.commands()) == len(plain.commands())
    assert len(rec.truth_user_poses()) == len(plain.truth_user_poses())
    assert {topic for topic, _ in rec.messages()} <= set(plain.topic_counts())
    rec.require_mode("handheld")


def test_info_lists_foreign_topics(with_camera):
    summary = summarize(with_camera)
    assert set(summary.foreign_topics) == set(FOREIGN)
    camera = summary.foreign_topics["/camera/image/compressed"]
    assert (camera.message_encoding, camera.schema) == ("protobuf", "foxglove.CompressedImage")
    assert summary.foreign_topics["/vendor/blob"].schema is None
    assert summary.topics["/camera/image/compressed"] == camera.messages > 0
    proc = run_cli("info", with_camera, "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["foreign_topics"]["/robot/odom"] == {"message_encoding": "cdr", "schema": "nav_msgs/msg/Odometry",
                                                    "messages": camera.messages}
    text = run_cli("info", with_camera)
    assert text.returncode == 0 and "foreign" in text.stdout and "/robot/odom" in text.stdout


def test_a_format_topic_that_is_not_json_is_still_an_error(tmp_path):
    out = tmp_path / "bad.mcap"
    with open(out, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("fg_rfid.TagRead", "protobuf", b"")
        ch = w.register_channel("/rfid/reads", "protobuf", sid)
        w.add_message(ch, log_time=0, data=JUNK, publish_time=0)
        w.add_metadata("fg_rfid.setup", {"format_version": "1", "mode": "fixed"})
        w.finish()
    assert os.path.getsize(out) > 0
    proc = run_cli("info", out)
    assert proc.returncode != 0 and "is not JSON" in proc.stderr
