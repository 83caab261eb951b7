"""comparisons.museum scores what it is given: tracks made from the truth, shifted, or missing."""

import numpy as np
import pytest

from comparisons.museum import SITE_REAL_TIME_FACTOR, SITE_TAGS, projection, score
from fg_rfid.estimate import TrackPoint
from fg_rfid.fixed.all_tags import AllTagsTrackResult, TagTrack
from fg_rfid.recording import open_recording
from fg_rfid.sim import simulate_museum


@pytest.fixture(scope="module")
def museum(tmp_path_factory):
    path = tmp_path_factory.mktemp("museum") / "m.mcap"
    simulate_museum(4, 1001, path, duration_s=6.0, readers=1, reference_tags=1)
    return path


def _truth_tracks(path, shift_m=0.0, sigma_m=0.05, leave_out=0):
    rec = open_recording(path)
    refs = {t["epc"] for t in rec.setup.reference_tags}
    truth = rec.truth_tag_positions()
    epcs = sorted(set(truth.epc.tolist()) - refs)
    tracks = []
    for epc in epcs[leave_out:]:
        mine = truth.select(truth.epc == epc)
        points = [TrackPoint(int(t), float(x) + shift_m, float(y), sigma_m, sigma_m)
                  for t, x, y in zip(mine.t_ns[::10], mine.x[::10], mine.y[::10])]
        tracks.append(TagTrack(epc, 0, points, reads=10))
    return AllTagsTrackResult("fg", "inline", 1, 1.0, 0.0, 6.0, 40, tracks), epcs


def test_tracks_on_the_truth_score_zero(museum):
    result, epcs = _truth_tracks(museum)
    doc = score(museum, result)
    assert doc["visitors"] == len(epcs) == 4 and doc["tracked"] == 4
    assert doc["mean_error_m"] == pytest.approx(0.0, abs=1e-9)
    assert doc["coverage_1sigma"] == 1.0
    assert doc["reference_in_output"] is False
    assert all(r["two_pair_positions"] <= r["positions"] for r in doc["per_visitor"])


def test_a_shift_is_the_error_and_its_coverage(museum):
    result, _ = _truth_tracks(museum, shift_m=0.1, sigma_m=0.05)
    doc = score(museum, result)
    assert doc["mean_error_m"] == pytest.approx(0.1, abs=1e-9)
    assert doc["worst_visitor_error_m"] == pytest.approx(0.1, abs=1e-9)
    # x is off by two sigmas everywhere: no position inside its 1-sigma bounds on x, all on y
    assert doc["coverage_1sigma"] == pytest.approx(0.5)


def test_untracked_visitors_and_reference_tags_are_counted(museum):
    result, epcs = _truth_tracks(museum, leave_out=1)
    ref = open_recording(museum).setup.reference_tags[0]["epc"]
    result.tracks.append(TagTrack(ref, 0, [TrackPoint(0, 0.0, 0.0)], 1))
    doc = score(museum, result)
    assert doc["tracked"] == 3 and doc["visitors"] == 4
    assert doc["reference_in_output"] is True
    assert [r["tracked"] for r in doc["per_visitor"]] == [False, True, True, True]


def test_the_projection_is_the_measured_cost_scaled():
    speed = [{"engine": "ray", "workers": 2, "tags": 50, "reads": 50 * 100 * 12, "duration_s": 100.0,
              "tags_x_real_time_per_core": 40.0},
             {"engine": "local", "workers": 2, "tags": 200, "reads": 1, "duration_s": 1.0,
              "tags_x_real_time_per_core": 1.0}]
    doc = {"speed": speed, "memory": {"bytes_per_live_tag": 2e6},
           "driver": {"reads_per_s": 30000.0, "routed_bytes_per_read": 300.0}}
    p = projection(doc)
    assert p["tracker_cores"] == pytest.approx(SITE_TAGS / 40.0 * SITE_REAL_TIME_FACTOR)
    assert p["reads_per_tag_s"] == pytest.approx(12.0)
    assert p["drivers_needed"] == pytest.approx(SITE_TAGS * 12.0 * SITE_REAL_TIME_FACTOR / 30000.0)
    assert p["memory_gb"] == pytest.approx(SITE_TAGS * 2e6 / 1e9)
    assert "driver" in p["limit"]
    assert np.isclose(p["object_store_mb_s"], SITE_TAGS * 12.0 * 300.0 / 1e6)
