"""fg_rfid.recording.setup: the setup record, its round trip and its checks."""

import math

import pytest

from fg_rfid.errors import RecordingError
from fg_rfid.recording import (
    READS,
    Setup,
    open_recording,
    write_recording,
)
from tests.recording.recordings import sample_reads


def test_setup_round_trip_keeps_structured_and_extra_keys(tmp_path):
    setup = Setup(
        mode="fixed",
        phase_wrap_rad=math.pi,
        antennas=[{"port": 1, "x": 0.0, "y": 0.0, "z": 1.0}, {"port": 2, "x": 0.15, "y": 0.0, "z": 1.0}],
        antenna_pairs=[[1, 2]],
        area={"x_min": 0.0, "x_max": 3.0, "y_min": 0.0, "y_max": 6.0},
        tag_height_m=1.0,
        reference_tags=[{"epc": "ab", "x": 1.0, "y": 1.0, "z": 1.0}],
        hop_table_hz=[865.7e6, 866.3e6],
        extra={"site": "museum hall 3"},
    )
    path = tmp_path / "f.mcap"
    write_recording(path, setup, {READS: sample_reads(wrap=math.pi)})
    back = open_recording(path).setup
    assert back == setup
    assert back.antenna_positions()[2] == (0.15, 0.0, 1.0)


def test_bad_setup_values():
    with pytest.raises(RecordingError, match="mode"):
        Setup(mode="drone")
    with pytest.raises(RecordingError, match="phase_wrap_rad"):
        Setup(mode="fixed", phase_wrap_rad=4095)
    with pytest.raises(RecordingError, match="area"):
        Setup(mode="fixed", area={"x_min": 1, "x_max": 0, "y_min": 0, "y_max": 1})
    with pytest.raises(RecordingError, match="not valid JSON"):
        Setup.from_metadata({"format_version": "1", "mode": "fixed", "antennas": "[{"})
    with pytest.raises(RecordingError, match="no mode"):
        Setup.from_metadata({"format_version": "1"})
