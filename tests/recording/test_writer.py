"""fg_rfid.recording.writer: what is written reads back the same."""


import numpy as np
import pytest

from fg_rfid.recording import (
    READS,
    open_recording,
)
from tests.recording.recordings import handheld, sample_reads


def test_round_trip_same_values(tmp_path):
    reads = sample_reads()
    path = handheld(tmp_path, reads=reads)
    rec = open_recording(path)
    assert rec.setup.mode == "handheld" and rec.setup.target_epc == "e200aa"
    got = rec.reads("e200aa")
    assert got.to_messages() == reads
    assert np.isnan(got.rssi_dbm[0]) and got.rssi_dbm[1] == -55.5
    yaw = rec.yaw()
    assert len(yaw) == 100 and yaw.yaw_rad[3] == pytest.approx(0.03)
    cmds = rec.commands()
    assert list(cmds.command) == ["SCAN", "SCAN"] and list(cmds.event) == ["start", "end"]
    rec.require_mode("handheld")
    assert rec.topic_counts()[READS] == 50
