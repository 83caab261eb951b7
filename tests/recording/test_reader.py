"""fg_rfid.recording.reader: summaries, streaming, and every validation error of the reader."""

import json

import numpy as np
import pytest
from mcap.writer import IndexType, Writer

from fg_rfid.errors import RecordingError
from fg_rfid.recording import (
    COMMAND,
    DEVICE_POSE,
    READS,
    YAW,
    Setup,
    open_recording,
    summarize,
    write_recording,
)
from tests.recording.recordings import handheld, sample_reads


def test_summary(tmp_path):
    path = handheld(tmp_path)
    s = summarize(path)
    assert s.mode == "handheld"
    assert s.topics == {COMMAND: 2, READS: 50, YAW: 100}
    assert s.epcs == {"e200aa": 50}
    assert s.frequencies_hz == [866.9e6] and s.antennas == [1, 2]
    # Yaw (100 samples, 5 ms apart) spans the longest: 1_000 ns to 1_000 + 99 * 5 ms.
    assert s.duration_s == pytest.approx(99 * 5_000_000 * 1e-9)
    json.dumps(s.to_json())


def test_other_writer_without_summary_and_with_extra_fields(tmp_path):
    """A file written by another program: no summary section, foreign schema text, extra fields."""
    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        w = Writer(f, use_statistics=False, use_summary_offsets=False, index_types=IndexType.NONE, repeat_channels=False, repeat_schemas=False)
        w.start(profile="", library="someone-else")
        sid = w.register_schema("TagRead", "jsonschema", b"{}")
        ch = w.register_channel(READS, "json", sid)
        for i in range(5):
            msg = {"t_ns": i, "epc": "ABCD", "antenna": 1, "phase_rad": 1.0, "frequency_hz": 915e6, "reader": "R700"}
            w.add_message(ch, log_time=i, data=json.dumps(msg).encode(), publish_time=i)
        w.add_metadata("fg_rfid.setup", {"format_version": "1", "mode": "fixed", "phase_wrap_rad": "6.283185307179586"})
        w.finish()
    rec = open_recording(path)
    assert len(rec.reads()) == 5
    assert rec.resolve_epc("abcd") == "ABCD"  # EPCs match regardless of hex case
    assert summarize(path).topics == {READS: 5}


def _expect(path, match, action=lambda r: summarize(r)):
    with pytest.raises(RecordingError, match=match):
        action(path)


def test_not_mcap(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_text("t_ns,epc\n1,2\n")
    _expect(p, "not an MCAP file")


def test_missing_file(tmp_path):
    _expect(tmp_path / "nope.mcap", "no such file")


def test_truncated(tmp_path):
    path = handheld(tmp_path)
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 3, 12):
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        _expect(p, "truncated")


def test_no_setup_record(tmp_path):
    path = tmp_path / "nosetup.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    _expect(path, "no 'fg_rfid.setup' metadata")


def test_unknown_format_version(tmp_path):
    path = handheld(tmp_path, setup=Setup(mode="handheld", format_version="7"))
    _expect(path, "format_version '7' is not supported")


def test_missing_topic_for_mode(tmp_path):
    path = tmp_path / "kt.mcap"
    write_recording(path, Setup(mode="known_trajectory"), {READS: sample_reads()})
    with pytest.raises(RecordingError, match="needs the topic.*/device/pose"):
        open_recording(path).require_mode("known_trajectory")
    with pytest.raises(RecordingError, match="is a known_trajectory recording"):
        open_recording(path).require_mode("handheld")


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("phase_rad", float("nan"), "finite number"),
        ("phase_rad", 4095.0, r"outside \[0"),
        ("phase_rad", -0.5, r"outside \[0"),
        ("frequency_hz", 866.9, "outside 840-960 MHz"),
        ("frequency_hz", 2.4e9, "outside 840-960 MHz"),
        ("antenna", 0, "1-based"),
        ("epc", "not-hex!", "hex"),
        ("t_ns", 1.5, "integer"),
    ],
)
def test_bad_read_values(tmp_path, field, value, match):
    reads = sample_reads()
    reads[7][field] = value
    path = tmp_path / "bad.mcap"
    # Write bypassing nothing: the writer writes what it is given; the reader must catch it.
    write_recording(path, Setup(mode="fixed"), {READS: reads}) if field != "t_ns" else _write_raw(path, reads)
    _expect(path, match)


def _write_raw(path, reads):
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("fg_rfid.TagRead", "jsonschema", b"{}")
        ch = w.register_channel(READS, "json", sid)
        for i, m in enumerate(reads):
            w.add_message(ch, log_time=i, data=json.dumps(m).encode(), publish_time=i)
        w.add_metadata("fg_rfid.setup", {"format_version": "1", "mode": "fixed"})
        w.finish()


def test_missing_field_and_not_json(tmp_path):
    reads = sample_reads()
    del reads[3]["phase_rad"]
    p = tmp_path / "a.mcap"
    _write_raw(p, reads)
    _expect(p, "lacks the field 'phase_rad'")
    p2 = tmp_path / "b.mcap"
    with open(p2, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("fg_rfid.TagRead", "jsonschema", b"{}")
        ch = w.register_channel(READS, "json", sid)
        w.add_message(ch, log_time=0, data=b"\x00\x01 not json", publish_time=0)
        w.add_metadata("fg_rfid.setup", {"format_version": "1", "mode": "fixed"})
        w.finish()
    _expect(p2, "is not JSON")


def test_timestamps_out_of_order(tmp_path):
    reads = sample_reads()
    reads[10]["t_ns"], reads[11]["t_ns"] = reads[11]["t_ns"], reads[10]["t_ns"]
    p = tmp_path / "u.mcap"
    _write_raw(p, reads)
    _expect(p, "timestamps out of order on /rfid/reads: message 11")


def test_unknown_epc(tmp_path):
    path = handheld(tmp_path)
    rec = open_recording(path)
    with pytest.raises(RecordingError, match="EPC ffff is never read.*e200aa"):
        rec.reads("ffff")
    with pytest.raises(RecordingError, match="EPC ffff is never read"):
        rec.resolve_epc("ffff")


def test_several_epcs_need_a_choice(tmp_path):
    reads = sorted(sample_reads(epc="aa") + sample_reads(epc="bb", t0=2_000), key=lambda m: m["t_ns"])
    path = tmp_path / "two.mcap"
    write_recording(path, Setup(mode="fixed"), {READS: reads})
    with pytest.raises(RecordingError, match="choose one with --epc"):
        open_recording(path).resolve_epc(None)
    assert open_recording(path).resolve_epc("BB") == "bb"


def test_reads_stream_in_chunks(tmp_path):
    path = handheld(tmp_path, reads=sample_reads(n=1000))
    chunks = list(open_recording(path).read_chunks(chunk_size=300))
    assert [len(c) for c in chunks] == [300, 300, 300, 100]


def test_device_pose_interpolation(tmp_path):
    path = tmp_path / "kt.mcap"
    poses = [{"t_ns": 0, "x": 0.0, "y": 0.0, "z": 0.0}, {"t_ns": 1_000_000_000, "x": 1.0, "y": 0.0, "z": 0.0}]
    write_recording(path, Setup(mode="known_trajectory"), {READS: sample_reads(n=5), DEVICE_POSE: poses})
    rec = open_recording(path)
    rec.require_mode("known_trajectory")
    pos = rec.device_poses().position_at(np.array([500_000_000]))
    assert pos[0] == pytest.approx([0.5, 0.0, 0.0])
    assert np.isnan(rec.device_poses().yaw_rad).all()
