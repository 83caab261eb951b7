"""``locate`` on handheld recordings (fg_rfid.handheld.locate): dispatch to the baselines and
the errors a user can cause."""

from __future__ import annotations

import json

import pytest

from fg_rfid.errors import EstimationError, RecordingError
from fg_rfid.handheld.locate import locate
from tests.handheld.synthetic import EPC, synthetic_handheld, write_synthetic


def _walk():
    return synthetic_handheld(target_xy=(0.6, 5.0), turns_deg=(-7.0, 0.0, 0.0, 0.0), steps_m=(1.0, 1.0, 1.0, 1.0),
                              phase_sigma=0.1, yaw_sigma_deg=1.0, seed=0)


def test_locate_dispatches_pf_and_scan(tmp_path):
    path = write_synthetic(tmp_path / "walk.mcap", _walk())
    for method in ("pf", "scan"):
        result = locate(path, method=method)
        doc = json.loads(json.dumps(result.to_json()))
        assert doc["method"] == method and doc["mode"] == "handheld" and doc["epc"] == EPC
        assert [e["scan"] for e in doc["estimates"]] == [0, 1, 2, 3, 4]
        assert doc["target"]["frame"] == "first_scan" and doc["runtime_s"] > 0
        assert (doc["estimates"][0]["sigma_bearing_deg"] is None) == (method == "scan")
    assert locate(path, method="pf", seed=3).to_json()["estimates"] == locate(path, method="pf", seed=3).to_json()["estimates"]
    with pytest.raises(EstimationError, match="unknown locate method"):
        locate(path, method="nn")
    with pytest.raises(RecordingError, match="never read"):
        locate(path, method="pf", epc="abcd")
